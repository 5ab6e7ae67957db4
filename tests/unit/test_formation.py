"""One decision for a formation (graph.decision = "pinned"): the line forms, reaches the source."""

from __future__ import annotations

import numpy as np
import pytest

from swarm.app.scenarios import load_scenario
from swarm.core.errors import ConfigError
from swarm.net.messages import AgentState
from swarm.policy.formation import FormationPolicy, feeds
from swarm.policy.registry import policy_of
from swarm.runtime import agent_logic
from swarm.sim.simulator import simulate

PAPER_GRAPH = {"adjacency": [[0, 0, 1, 0], [0, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0]],
               "pinning": [1, 1, 0, 0], "decision": "each"}


def _formation_frame(r):
    return r.positions - r.offsets  # (T, N, 2): every agent's idea of the centre


def test_feeds_follow_the_nearest_in_neighbour_to_the_decider():
    star = np.array([[0, 1, 1, 1], [1, 0, 0, 0], [1, 0, 0, 0], [1, 0, 0, 0]])
    assert feeds(star, 0).tolist() == [-1, 0, 0, 0]
    # 0 -> 1 -> 2, and 3 hears both 2 and 1: it follows 1 (one hop nearer to 0)
    chain = np.array([[0, 1, 1, 1], [1, 0, 0, 0], [0, 1, 0, 0], [0, 1, 1, 0]])
    assert feeds(chain, 0).tolist() == [-1, 0, 1, 1]


@pytest.mark.parametrize(("graph", "needle"), [
    ({"pinning": [1, 1, 0, 0]}, "needs exactly one pinned agent, graph.pinning has 2"),
    ({"adjacency": [[0, 1, 0, 1], [1, 0, 0, 0], [1, 0, 0, 0], [1, 0, 0, 0]]},
     "'pinned' agent 1 must hear every other agent (graph.adjacency row 1); it does not "
     "hear [3]"),
])
def test_a_pinned_decision_the_graph_cannot_carry_is_refused(graph, needle):
    base = load_scenario("plume-formation").graph.model_dump()
    with pytest.raises(ConfigError, match="graph.decision") as err:
        load_scenario("plume-formation", graph={**base, **graph})
    assert needle in str(err.value)


def test_baselines_cannot_take_a_pinned_decision():
    sc = load_scenario("plume-formation")
    sc = sc.model_copy(update={"method": sc.method.model_copy(update={"name": "moth"})})
    with pytest.raises(ValueError, match="graph.decision: 'pinned' is for the sliding-mode"):
        policy_of(sc)


def test_plume_formation_forms_a_line_and_reaches_the_source():
    """The defect: each agent deciding for itself on the paper's graph, the references
    never agreed (7.5 m spread at the end) and the centre stayed > 10 m from the source.
    With one decision for the formation the line forms (members agree on the centre to
    within a metre) and reaches the success radius of the source in formation."""
    sc = load_scenario("plume-formation")
    assert isinstance(policy_of(sc), FormationPolicy)
    before = simulate(load_scenario("plume-formation", graph=PAPER_GRAPH))
    after = simulate(sc)
    centre_before, centre_after = _formation_frame(before), _formation_frame(after)
    spread = lambda c: float(np.ptp(c[-1], axis=0).max())  # noqa: E731
    assert spread(centre_before) > 3.0
    assert spread(centre_after) < 1.0
    dist = np.linalg.norm(centre_after - after.source, axis=2)  # (T, N)
    inside = (dist < sc.success_radius_m).all(axis=1)
    assert inside.any(), dist.max(axis=1).min()
    first = float(after.times[np.argmax(inside)])
    assert first < 90.0, first  # measured 68.4 s on the default seed
    # ... and stays around it: most of the last minute within the radius
    # (measured 0.89; the paper's search keeps moving the line a little).
    assert inside[after.times > sc.duration_s - 60.0].mean() > 0.7
    before_dist = np.linalg.norm(centre_before[-1] - before.source, axis=1)
    assert before_dist.max() > 2 * dist[-1].max()


def _neighbour(agent_id: int, **fields) -> AgentState:
    base = dict(sender=agent_id, seq=1, stamp=1.0, agent_id=agent_id, position=[5.0, 0.0],
                velocity=[0.0, 0.0], reference=[0.0, 0.0], tracking_error=[0.0, 0.0])
    return AgentState(**{**base, **fields})


def test_an_agent_process_follows_the_deciders_reference():
    sc = load_scenario("plume-formation")
    memory = agent_logic.initial_memory(sc, 3, np.array([15.0, 4.0]))
    decider = _neighbour(1, reference=[7.0, -2.0])
    after = agent_logic.sensing_step(sc, 3, memory, 1.0, np.array([15.0, 4.0]),
                                     (0.0, False, np.array([0.0, 1.0])), {1: decider},
                                     np.random.default_rng(0))
    assert after.reference.tolist() == [7.0, -2.0]
    # the decider silent (stale): hold the last reference
    held = agent_logic.sensing_step(sc, 3, after, 1.25, np.array([15.0, 4.0]),
                                    (0.0, False, np.array([0.0, 1.0])), {},
                                    np.random.default_rng(0))
    assert held.reference.tolist() == [7.0, -2.0]
    # and it publishes its own reading and where it took it, for the decider
    msg = agent_logic.state_message(sc, 3, held, 5, 1.25, np.array([15.0, 4.0]))
    assert msg.sampled_at == [15.0, 4.0] and msg.detected is False


def test_the_decider_decides_on_the_best_reading_of_its_members():
    sc = load_scenario("plume-formation")
    memory = agent_logic.initial_memory(sc, 1, np.array([18.0, -3.0]))
    strong = _neighbour(2, concentration=5.0, detected=True, sampled_at=[4.0, 1.0])
    weak = {j: _neighbour(j, concentration=0.0) for j in (3, 4)}
    after = agent_logic.sensing_step(sc, 1, memory, 1.0, np.array([18.0, -3.0]),
                                     (0.0, False, np.array([0.0, 1.0])), {2: strong, **weak},
                                     np.random.default_rng(0))
    inner = after.policy_state.inner
    # x_l is where member 2 read it (in the field), with its value; the decider surges.
    assert inner.best_position[0].tolist() == [4.0, 1.0] and inner.best_value[0] == 5.0
    assert after.mode == agent_logic.planning.SURGE
