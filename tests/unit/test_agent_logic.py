"""The distributed agent logic (N = 1 per agent), wired in-process: same core as batch."""

import numpy as np

from swarm.app.scenarios import load_scenario
from swarm.core import dynamics
from swarm.runtime import agent_logic


def _run_in_process(sc, steps_s: float, kill=None):
    """Four agents exchanging their published states through a dict (no network)."""
    n = sc.n_agents
    x = np.array(sc.initial_positions, float)
    v = np.zeros((n, 2))
    mem = {i: agent_logic.initial_memory(sc, i, x[i - 1]) for i in range(1, n + 1)}
    published: dict[int, object] = {}
    rng = np.random.default_rng(0)
    dt_ctrl = 1.0 / 100.0
    sub = 10
    u = np.zeros((n, 2))
    for k in range(int(steps_s / dt_ctrl)):
        t = k * dt_ctrl
        new_pub = {}
        for i in range(1, n + 1):
            if kill is not None and i == kill:
                continue
            nbrs = {j: published[j] for j in agent_logic.in_neighbour_ids(sc, i)
                    if j in published}
            mem[i] = agent_logic.sensing_step(sc, i, mem[i], t, x[i - 1], None, nbrs, rng)
            mem[i], out = agent_logic.control_step(sc, i, mem[i], t, x[i - 1], nbrs)
            u[i - 1] = out.u[0]
            new_pub[i] = agent_logic.state_message(sc, i, mem[i], k, t, x[i - 1])
        published = new_pub
        for s in range(sub):
            x, v = dynamics.step(sc.dynamics, x, v, u, t + s * dt_ctrl / sub, dt_ctrl / sub)
    return x


def test_distributed_agents_reach_consensus_in_process():
    sc = load_scenario("paper-consensus")
    x = _run_in_process(sc, 30.0)
    err = np.linalg.norm(x - np.array(sc.reference), axis=1)
    assert err.max() < 0.02, err


def test_agents_converge_without_a_dead_leaf():
    sc = load_scenario("paper-consensus")
    x = _run_in_process(sc, 30.0, kill=4)
    err = np.linalg.norm(x[:3] - np.array(sc.reference), axis=1)
    assert err.max() < 0.02, err
    assert np.linalg.norm(x[3] - np.array(sc.initial_positions[3])) > 1.0  # it drifted (f)


def test_state_message_round_trips_the_memory():
    sc = load_scenario("plume-consensus")
    mem = agent_logic.initial_memory(sc, 2, np.array([20.0, 1.0]))
    rng = np.random.default_rng(1)
    mem = agent_logic.sensing_step(sc, 2, mem, 0.5, np.array([20.0, 1.0]),
                                   (0.05, True, np.array([1.0, 0.0])), {}, rng)
    mem, out = agent_logic.control_step(sc, 2, mem, 0.5, np.array([20.0, 1.0]), {})
    msg = agent_logic.state_message(sc, 2, mem, 7, 0.5, np.array([20.0, 1.0]))
    assert msg.mode == "surge" and msg.best_value == 0.05
    assert msg.best_position == [20.0, 1.0] and msg.last_detection_time == 0.5
    np.testing.assert_allclose(msg.velocity, out.u[0])
