"""The distributed agent logic (N = 1 per agent), wired in-process: same core as batch."""

import numpy as np
import pytest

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


def test_an_agent_flies_its_scenarios_method_with_the_batch_policy_objects():
    # The same policy objects: one agent stepping alone (N = 1) plans what the batch
    # policy plans for it. At t = 0 nobody has a clue, so paper-consensus+ sweeps
    # crosswind (no random draw), and the sweep side alternates by agent index.
    from swarm.policy.base import Heard, Members, Observation, Published
    from swarm.policy.registry import policy_of

    sc = load_scenario("plume-consensus+")
    x = np.array(sc.initial_positions, float)
    wind = np.array([1.0, 0.0])
    policy = policy_of(sc)
    assert policy.name == "paper-consensus+" and policy.flown_by == "sliding-mode"
    batch_state = policy.initial(x, 0.25, np.random.default_rng(0), Members.all(np.zeros((4, 2))))
    index, mask = agent_logic.graph_of(sc).padded_in_neighbours()
    obs = Observation(0.0, x, np.zeros(4), np.zeros(4, bool), np.tile(wind, (4, 1)), 0.25,
                      Heard.gather(Published.nothing(4), index, mask), np.zeros((4, 2)))
    _, plan = policy.step(batch_state, obs, np.random.default_rng(0))
    for i in range(1, 5):
        mem = agent_logic.initial_memory(sc, i, x[i - 1])
        mem = agent_logic.sensing_step(sc, i, mem, 0.0, x[i - 1], (0.0, False, wind), {},
                                       np.random.default_rng(i))
        np.testing.assert_allclose(mem.reference, plan.waypoints[i - 1], atol=1e-12)
        assert mem.mode == plan.modes[i - 1]


def test_a_baseline_scenario_is_flown_by_the_follower_in_the_agent():
    sc = load_scenario("plume-consensus")
    moth = sc.model_copy(update={"method": sc.method.model_copy(update={"name": "moth"})})
    mem = agent_logic.initial_memory(moth, 2, np.array([22.0, 2.0]))
    assert mem.context.policy.flown_by == "follower"
    mem = agent_logic.sensing_step(moth, 2, mem, 0.0, np.array([22.0, 2.0]),
                                   (0.1, True, np.array([1.0, 0.0])), {},
                                   np.random.default_rng(0))
    assert mem.mode == 1  # surge: upwind, i.e. against the measured wind (south)
    mem, out = agent_logic.control_step(moth, 2, mem, 0.0, np.array([22.0, 2.0]), {})
    assert out.u[0, 0] < -1.0  # flying south at the moth's cruise speed, minus the drift


def test_a_common_saturation_is_refused_over_processes_naming_the_field():
    from swarm.app.scenarios import load_scenario
    from swarm.core.errors import ConfigError

    sc = load_scenario("plume-consensus+")
    sc = sc.model_copy(update={"gains": sc.gains.model_copy(update={"saturation": "common"})})
    with pytest.raises(ConfigError, match="gains.saturation: 'common'"):
        agent_logic.agent_context(sc, 1)


@pytest.mark.parametrize("method", ["paper-consensus", "moth"])
def test_a_control_tick_runs_in_python_floats_without_numpy_or_dataclass_copies(method):
    # The tick's cost in an agent process is the code it touches with cold caches: the
    # control step and the state's fields call nothing in numpy, pydantic or dataclasses
    # (the profiler sees every Python function and builtin called), and what they hand
    # on is Python floats (a numpy scalar would have come from a ufunc it cannot see).
    import sys

    sc = load_scenario("plume-consensus")
    sc = sc.model_copy(update={"method": sc.method.model_copy(update={"name": method})})
    peer = agent_logic.initial_memory(sc, 2, np.array([20.0, 1.0]))
    peer, _ = agent_logic.control_step(sc, 2, peer, 0.5, (20.0, 1.0), {})
    heard = {2: agent_logic.state_message(sc, 2, peer, 3, 0.5, (20.0, 1.0))}
    memory = agent_logic.initial_memory(sc, 3, np.array([22.0, 2.0]))
    assert memory.context.neighbour_ids == (2,)  # agent 3 hears agent 2
    touched: set[str] = set()

    def profile(frame, event, arg):
        if event == "call":
            touched.add(frame.f_code.co_filename)
        elif event == "c_call":
            touched.add(f"{getattr(arg, '__module__', None)}.{arg.__qualname__}")

    sys.setprofile(profile)
    try:
        memory, out = agent_logic.control_step(sc, 3, memory, 0.52, (22.0, 2.0), heard)
        fields = agent_logic.state_fields(sc, 3, memory, 4, 0.52, (22.0, 2.0))
    finally:
        sys.setprofile(None)
    slow = sorted(m for m in touched if any(w in m for w in ("numpy", "pydantic", "dataclasses")))
    assert not slow, slow
    floats = [out.ux, out.uy, out.eps_x, out.eps_y, out.s_x, out.s_y, out.v_x, out.v_y]
    floats += [*fields["position"], *fields["velocity"], *fields["tracking_error"],
               *fields["jacobi_term"], *fields["eps"], *fields["s"], *fields["reference"]]
    assert all(type(v) is float for v in floats), [type(v) for v in floats]
    assert abs(out.ux) + abs(out.uy) > 0.0


@pytest.mark.parametrize("method", ["paper-consensus+", "moth"])
def test_the_tick_publishes_the_bytes_the_stepped_memory_would(method):
    # The loop flies control_tick and publishes with tick_payload, leaving its memory as
    # it is; the state on the wire is byte for byte the one the memory control_step
    # returns publishes (after a sensing step that set a reference, a mode and bests).
    sc = load_scenario("plume-consensus+")
    sc = sc.model_copy(update={"method": sc.method.model_copy(update={"name": method})})
    rng = np.random.default_rng(4)
    peer = agent_logic.initial_memory(sc, 2, np.array([20.0, 1.0]))
    peer, _ = agent_logic.control_step(sc, 2, peer, 0.5, (20.0, 1.0), {})
    heard = {2: agent_logic.state_message(sc, 2, peer, 3, 0.5, (20.0, 1.0))}
    memory = agent_logic.initial_memory(sc, 3, np.array([22.0, 2.0]))
    memory = agent_logic.sensing_step(sc, 3, memory, 0.5, (22.0, 2.0),
                                      (0.2, True, np.array([1.0, 0.3])), heard, rng)
    out = agent_logic.control_tick(memory, 0.52, (22.5, 2.25), heard)
    stepped, same = agent_logic.control_step(sc, 3, memory, 0.52, (22.5, 2.25), heard)
    assert (same.ux, same.uy, same.v_x, same.v_y) == (out.ux, out.uy, out.v_x, out.v_y)
    payload = agent_logic.tick_payload(3, memory, out, 9, 0.52, (22.5, 2.25), altitude=4.5)
    assert payload == agent_logic.state_payload(sc, 3, stepped, 9, 0.52, (22.5, 2.25),
                                                altitude=4.5)
    msg = agent_logic.state_message(sc, 3, stepped, 9, 0.52, (22.5, 2.25))
    assert msg.mode == "surge" and msg.concentration == 0.2 and msg.velocity == [out.ux, out.uy]
    assert memory.last_output is None  # the tick left the memory as it was
