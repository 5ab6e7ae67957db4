"""paper-consensus+'s relay_best: the best known position travels over the graph as far as
the detection time does (pure; swarm.policy.paper)."""

import numpy as np

from swarm.app.scenarios import load_scenario
from swarm.core.graph import padded_in_neighbours
from swarm.core.methods import PaperPlusParams
from swarm.policy.base import Heard, Members, Observation, Published
from swarm.policy.paper import PaperPlusPolicy, relayed_best

NORTH = np.array([1.0, 0.0])
#: A chain: agent 1 hears 0, 2 hears 1, 3 hears 2 (i hears j where CHAIN[i, j]).
CHAIN = np.array([[0, 0, 0, 0], [1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0]], bool)
X = np.array([[10.0, 0.0], [0.0, 0.0], [-10.0, 0.0], [-20.0, 0.0]])


def run_chain(relay: bool, steps: int = 12) -> PaperPlusPolicy:
    """Agent 0 reads a strong detection at (10, 0) at every instant, the others nothing;
    returns the policy's last published state."""
    sc = load_scenario("plume-consensus")
    policy = PaperPlusPolicy(sc, PaperPlusParams(relay_best=relay, best_memory_s=60.0))
    rng = np.random.default_rng(0)
    members = Members.all(np.zeros((4, 2)))
    state = policy.initial(X, 0.25, rng, members)
    index, mask = padded_in_neighbours(CHAIN)
    published = Published.nothing(4)
    for k in range(steps):
        heard = Heard.gather(published, index, mask)
        o = Observation(t=k * 0.25, positions=X, readings=np.array([1.0, 0.0, 0.0, 0.0]),
                        detected=np.array([True, False, False, False]),
                        wind=np.tile(NORTH, (4, 1)), sensing_dt=0.25, heard=heard,
                        offsets=np.zeros((4, 2)))
        state, _ = policy.step(state, o, rng)
        published = policy.published(state)
    return state, published


def test_with_relay_the_chains_end_learns_where_the_detection_was():
    state, published = run_chain(relay=True)
    # Three hops from agent 0: its neighbourhood best is agent 0's reading position.
    np.testing.assert_allclose(state.decision.neighbourhood_best_position[3], X[0])
    np.testing.assert_allclose(published.best_position[1:], np.tile(X[0], (3, 1)))


def test_without_relay_the_best_position_travels_one_hop_only():
    state, published = run_chain(relay=False)
    np.testing.assert_allclose(state.decision.neighbourhood_best_position[1], X[0])
    assert not np.allclose(state.decision.neighbourhood_best_position[2], X[0])
    assert not np.allclose(state.decision.neighbourhood_best_position[3], X[0])
    # ... while the detection's time reached the end of the chain.
    assert np.isfinite(state.decision.last_detection_time[3])


def test_relayed_best_takes_the_higher_of_own_and_neighbourhood_best():
    p = Published(best_position=np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]]),
                  best_value=np.array([0.5, 0.2, 0.3]),
                  last_detection_time=np.full(3, np.nan),
                  neighbourhood_best_position=np.array([[9.0, 9.0], [8.0, 8.0], [np.nan, np.nan]]),
                  neighbourhood_best_value=np.array([0.4, 0.7, np.inf]))
    out = relayed_best(p)
    np.testing.assert_allclose(out.best_position, [[0.0, 0.0], [8.0, 8.0], [2.0, 2.0]])
    np.testing.assert_allclose(out.best_value, [0.5, 0.7, 0.3])
