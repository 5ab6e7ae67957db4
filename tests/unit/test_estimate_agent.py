"""The source estimate in the agent process's logic (swarm.runtime.agent_logic), no sockets.

Each agent keeps the particle posterior of swarm.policy.estimate for N = 1, hearing
its decision neighbours' published AgentStates (their readings and their declared
estimates), and publishes its declared estimate. Here the agents' states go through
the wire bytes (``state_payload`` then ``decode``) as over the network; their readings
are drawn from the estimator's own plume model about a source at the origin (a small
synthetic plume: the wind 1 m/s toward north, the agents downwind of it).
"""

from __future__ import annotations

import numpy as np
import pytest

from swarm.app.scenarios import load_scenario
from swarm.net.messages import AgentState, decode
from swarm.policy import estimate as est
from swarm.runtime import agent_logic

WIND = np.array([1.0, 0.0])  # m/s, toward north: downwind of the source is north of it
SOURCE = np.zeros(2)  # m


def _scenario(adjacency=None, **estimate):
    sc = load_scenario("plume-consensus")
    update = {}
    if adjacency is not None:
        update["graph"] = sc.graph.model_copy(update={"adjacency": adjacency})
    if estimate:
        update["estimate"] = sc.estimate.model_copy(update=estimate)
    return sc.model_copy(update=update)


def _ring(n: int) -> list[list[int]]:
    """Agent i + 1 hears agent i + 2 (and the last the first): every agent hears every
    other by a path."""
    return [[1 if j == (i + 1) % n else 0 for j in range(n)] for i in range(n)]


class SyntheticPlume:
    """Binary readings drawn from the estimator's own model: p(detection) at x for a
    source at SOURCE with emission multiplier 1, over one sensing interval."""

    def __init__(self, sc, seed: int = 5) -> None:
        self.model = sc.method.infotaxis
        self.dt = agent_logic.sensing_dt(sc)
        self.rng = np.random.default_rng(seed)

    def detected(self, x: np.ndarray) -> np.ndarray:
        """Detections (N,) at x (N, 2) m."""
        x = np.atleast_2d(x)
        n = x.shape[0]
        hit, _ = est.log_detection_likelihood(
            self.model, np.tile(WIND, (n, 1)), x[:, None, :],
            np.broadcast_to(SOURCE, (n, 1, 2)), np.zeros((n, 1)), self.dt)
        return self.rng.random(n) < np.exp(hit[:, 0, 0])


def _path(start: np.ndarray, t: float) -> np.ndarray:
    """(N, 2) m: the agents close on the source from downwind, weaving crosswind."""
    n = start.shape[0]
    north = np.maximum(3.0, start[:, 0] - 0.4 * t)
    return np.stack([north, start[:, 1] + 4.0 * np.sin(0.5 * t + np.arange(n))], axis=1)


def _published(sc, memory, seq: int, t: float, x: np.ndarray) -> dict[int, AgentState]:
    """Each agent's state as its neighbours receive it (the wire bytes, decoded)."""
    return {i: decode(AgentState, agent_logic.state_payload(sc, i, m, seq, t, x[i - 1]), i)
            for i, m in memory.items()}


def _heard_by(sc, i: int, published: dict[int, AgentState]) -> dict[int, AgentState]:
    return {j: published[j] for j in agent_logic.agent_context(sc, i).decision_neighbours
            if j in published}


def _padded_decision_rows(sc) -> tuple[np.ndarray, np.ndarray]:
    """The batch's heard rows (N, K) (0-based, padded) and mask: each agent's decision
    neighbours in the agent process's order."""
    rows = [[j - 1 for j in agent_logic.agent_context(sc, i).decision_neighbours]
            for i in range(1, sc.n_agents + 1)]
    k = max(1, max(len(r) for r in rows))
    index = np.zeros((sc.n_agents, k), int)
    mask = np.zeros((sc.n_agents, k), bool)
    for i, r in enumerate(rows):
        index[i, :len(r)], mask[i, :len(r)] = r, True
    return index, mask


def _fly(sc, seconds: float, path=_path, plume: SyntheticPlume | None = None,
         batch: bool = False, on_instant=None):
    """The scenario's agents through agent_logic for `seconds` of sensing instants, each
    hearing the states its decision neighbours published at the previous instant; with
    batch, the batch estimator stepped beside them on the same readings. on_instant(t,
    memory, belief) after each instant. Returns (memory, published, belief)."""
    plume = plume or SyntheticPlume(sc)
    dt = agent_logic.sensing_dt(sc)
    start = np.array(sc.initial_positions, float)
    memory = {i: agent_logic.initial_memory(sc, i, start[i - 1])
              for i in range(1, sc.n_agents + 1)}
    published = _published(sc, memory, 0, 0.0, start)
    belief = est.estimate_initial(np.arange(sc.n_agents), sc.estimate, sc.seed) if batch \
        else None
    index, mask = _padded_decision_rows(sc)
    plan_rng = np.random.default_rng(0)
    for k in range(int(round(seconds / dt))):
        t = k * dt
        x = path(start, t)
        detected = plume.detected(x)
        if belief is not None:
            belief = est.estimate_step(belief, sc.estimate, sc.method.infotaxis, t, x,
                                       detected, np.tile(WIND, (sc.n_agents, 1)), dt,
                                       est.heard_from(belief, index, mask))
        for i in memory:
            reading = (1.0 if detected[i - 1] else 0.0, bool(detected[i - 1]), WIND)
            memory[i] = agent_logic.sensing_step(sc, i, memory[i], t, x[i - 1], reading,
                                                 _heard_by(sc, i, published), plan_rng)
        published = _published(sc, memory, k + 1, t, x)
        if on_instant is not None:
            on_instant(t, memory, belief)
    return memory, published, belief


def test_each_agents_estimate_through_agent_logic_is_its_row_of_the_batch_estimate():
    sc = _scenario(adjacency=_ring(4))  # each agent hears one: the heard rows differ
    compared = []

    def compare(t, memory, belief):
        for i, m in memory.items():
            own, row = m.estimate, i - 1
            assert own.index.tolist() == [row] and own.instant == belief.instant
            np.testing.assert_allclose(own.particles[0], belief.particles[row], rtol=1e-9,
                                       atol=1e-9)
            np.testing.assert_allclose(own.log_weight[0], belief.log_weight[row], rtol=1e-9,
                                       atol=1e-9)
            np.testing.assert_allclose(own.mean[0], belief.mean[row], rtol=1e-9)
            assert own.resamples[0] == belief.resamples[row]
            d, b = own.declared, belief.declared
            assert d.origin[0] == b.origin[row] and d.stamp[0] == b.stamp[row]
            np.testing.assert_allclose(d.point[0], b.point[row], rtol=1e-9)
            np.testing.assert_allclose(d.radius[0], b.radius[row], rtol=1e-9)
        compared.append(t)

    memory, published, belief = _fly(sc, 12.0, batch=True, on_instant=compare)
    assert len(compared) == 48 and int(belief.resamples.sum()) > 0
    assert np.isfinite(belief.radius).all() and belief.radius.max() < 200.0
    # what they publish is the batch's declared estimate (origin 1-based)
    for i, state in published.items():
        assert state.estimate_origin == belief.declared.origin[i - 1] + 1
        assert state.credible_radius == pytest.approx(belief.declared.radius[i - 1], rel=1e-9)
        assert state.estimate == pytest.approx(belief.declared.point[i - 1].tolist(), rel=1e-9)


def test_an_agent_alone_keeps_the_same_estimate_as_its_row_in_a_batch_of_four():
    """N = 1 against the same agent in a batch of N: agent 2 of plume-consensus hears
    nobody, so its heard rows are the same (none) in both."""
    sc = _scenario()
    assert agent_logic.agent_context(sc, 2).decision_neighbours == ()
    plume = SyntheticPlume(sc)
    dt = agent_logic.sensing_dt(sc)
    start = np.array(sc.initial_positions, float)
    memory = agent_logic.initial_memory(sc, 2, start[1])
    belief = est.estimate_initial(np.arange(4), sc.estimate, sc.seed)
    rng = np.random.default_rng(0)
    for k in range(40):
        t = k * dt
        x = _path(start, t)
        detected = plume.detected(x)
        belief = est.estimate_step(belief, sc.estimate, sc.method.infotaxis, t, x, detected,
                                   np.tile(WIND, (4, 1)), dt, est.EstimateHeard.nobody(4))
        memory = agent_logic.sensing_step(sc, 2, memory, t, x[1],
                                          (0.0, bool(detected[1]), WIND), {}, rng)
    np.testing.assert_allclose(memory.estimate.particles[0], belief.particles[1], rtol=1e-9)
    np.testing.assert_allclose(memory.estimate.mean[0], belief.mean[1], rtol=1e-9)
    assert memory.estimate.declared.origin[0] == 1  # its own (0-based index 1)
    state = agent_logic.state_message(sc, 2, memory, 1, t, x[1])
    assert state.estimate_origin == 2 and state.estimate_stamp == pytest.approx(9.0)
    assert state.sampled_at == x[1].tolist() and state.detected == bool(detected[1])


def test_agents_exchanging_states_agree_on_one_estimate_passed_on_unchanged():
    """A ring of four (agent 1 hears 2, 2 hears 3, ...): agent 1 hovers in the plume 4 m
    downwind of the source and detects, the other three fly 80 m crosswind and never do.
    At every update each agent declares an estimate no wider than its own, exactly some
    agent's own one as it was at its stamp, at most max_age_s old; and most of the time
    all four declare the same one. (Not always: an origin's older, narrower estimate
    echoed back around the ring is taken until it is max_age_s old.)"""
    sc = _scenario(adjacency=_ring(4))
    max_age = sc.estimate.max_age_s
    own: dict[tuple[int, float], tuple[list[float], float]] = {}  # (origin, stamp) -> own
    agreed: list[tuple[float, int]] = []  # (t, the origin all four declare)
    updates: list[float] = []

    def hover_and_away(start, t):
        x = _path(start, t)
        x[0] = [4.0, 0.5]
        x[1:, 1] += 80.0
        return x

    every = round(1.0 / (sc.estimate.update_hz * agent_logic.sensing_dt(sc)))

    def check(t, memory, belief):
        if (memory[1].estimate.instant - 1) % every:  # not an update instant
            return
        updates.append(t)
        for i, m in memory.items():
            b = m.estimate
            own[(i, t)] = (b.mean[0].tolist(), float(b.radius[0]))
        declared = {}
        for i, m in memory.items():
            d, b = m.estimate.declared, m.estimate
            origin, stamp = int(d.origin[0]) + 1, float(d.stamp[0])
            assert d.radius[0] <= b.radius[0] and 0.0 <= t - stamp <= max_age
            assert (d.point[0].tolist(), float(d.radius[0])) == own[(origin, stamp)]
            declared[i] = (origin, stamp)
        origins = {o for o, _ in declared.values()}
        if len(origins) == 1:
            agreed.append((t, origins.pop()))

    memory, published, _ = _fly(sc, 30.0, path=hover_and_away, on_instant=check)
    assert len(updates) == 30
    late = [(t, origin) for t, origin in agreed if t >= 10.0]
    assert len(late) >= 5, agreed  # of the 20 updates from t = 10 s (11 as written)
    # the agreed estimate came from where the readings were: agent 1, or agent 4, which
    # weighs agent 1's readings as well as its own
    assert {origin for _, origin in late} <= {1, 4}, late
    # what goes on the wire is the declared estimate
    for i, state in published.items():
        d = memory[i].estimate.declared
        assert (state.estimate, state.credible_radius, state.estimate_origin,
                state.estimate_stamp) == (d.point[0].tolist(), float(d.radius[0]),
                                          int(d.origin[0]) + 1, float(d.stamp[0]))


def _declaring(origin: int, radius: float, stamp: float, sender: int,
               point=(1.0, 2.0)) -> AgentState:
    """A neighbour's state with a declared estimate, read at (5, 5) without a detection."""
    return AgentState(sender=sender, agent_id=sender, seq=1, stamp=stamp + 0.1,
                      position=[5.0, 5.0], velocity=[0.0, 0.0], reference=[5.0, 5.0],
                      tracking_error=[0.0, 0.0], sampled_at=[5.0, 5.0], detected=False,
                      estimate=list(point), estimate_covariance=[radius, 0.0, radius],
                      credible_radius=radius, estimate_origin=origin, estimate_stamp=stamp)


@pytest.mark.parametrize(
    ("ages", "expected_origin"),
    [
        ((1.0, 1.0), 2),  # both fresh: the least radius (3's, from origin 2)
        ((9.0, 1.0), 4),  # the smaller one is older than max_age_s: the other
        ((9.0, 9.0), 1),  # both stale: its own, however wide
        ((-0.5, 1.0), 2),  # a stamp a little ahead (clocks): still counts
    ],
)
def test_the_declared_estimate_is_the_least_radius_among_the_fresh_ones(ages,
                                                                        expected_origin):
    sc = _scenario(adjacency=[[0, 1, 1, 0], [0, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0]])
    assert agent_logic.agent_context(sc, 1).decision_neighbours == (2, 3)
    t = 10.0
    heard = {2: _declaring(4, 8.0, t - ages[1], sender=2, point=(8.0, 8.0)),
             3: _declaring(2, 5.0, t - ages[0], sender=3, point=(3.0, 3.0))}
    memory = agent_logic.initial_memory(sc, 1, np.array([18.0, -3.0]))
    memory = agent_logic.sensing_step(sc, 1, memory, t, np.array([18.0, -3.0]),
                                      (0.0, False, WIND), heard,
                                      np.random.default_rng(0))
    state = agent_logic.state_message(sc, 1, memory, 1, t, np.array([18.0, -3.0]))
    assert state.estimate_origin == expected_origin
    if expected_origin == 1:  # its own: the first update's posterior, nearly the prior
        assert state.credible_radius > 50.0 and state.estimate_stamp == t
    else:
        source = heard[3] if expected_origin == 2 else heard[2]
        assert (state.estimate, state.credible_radius, state.estimate_stamp,
                state.estimate_covariance) == (source.estimate, source.credible_radius,
                                               source.estimate_stamp,
                                               source.estimate_covariance)
    # both neighbours' readings were weighed (they are real readings, not repeats)
    assert memory.estimate.heard_ids.tolist() == [[1, 2]]


def test_a_neighbour_without_a_reading_or_an_estimate_adds_nothing():
    sc = _scenario(adjacency=[[0, 1, 0, 0], [0, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0]])
    bare = AgentState(sender=2, agent_id=2, seq=1, stamp=0.0, position=[5.0, 5.0],
                      velocity=[0.0, 0.0], reference=[5.0, 5.0], tracking_error=[0.0, 0.0])
    heard = agent_logic.estimate_heard([2], {2: bare})
    assert np.isnan(heard.reading_position).all() and heard.declared.radius[0, 0] == np.inf
    assert heard.declared.origin[0, 0] == -1 and heard.ids.tolist() == [[1]]
    x = np.array([18.0, -3.0])
    alone = agent_logic.sensing_step(sc, 1, agent_logic.initial_memory(sc, 1, x), 0.0, x,
                                     (0.0, False, WIND), {}, np.random.default_rng(0))
    with_bare = agent_logic.sensing_step(sc, 1, agent_logic.initial_memory(sc, 1, x), 0.0, x,
                                         (0.0, False, WIND), {2: bare},
                                         np.random.default_rng(0))
    np.testing.assert_array_equal(alone.estimate.log_weight, with_bare.estimate.log_weight)
    assert with_bare.estimate.declared.origin[0] == 0


def test_no_estimate_in_fixed_mode_when_disabled_or_before_the_first_reading():
    fixed = load_scenario("paper-consensus")
    x = np.array(fixed.initial_positions[0], float)
    assert agent_logic.initial_memory(fixed, 1, x).estimate is None
    off = _scenario(enabled=False)
    memory = agent_logic.initial_memory(off, 1, np.array([18.0, -3.0]))
    assert memory.estimate is None
    memory = agent_logic.sensing_step(off, 1, memory, 0.0, np.array([18.0, -3.0]),
                                      (0.0, True, WIND), {}, np.random.default_rng(0))
    assert memory.estimate is None
    state = agent_logic.state_message(off, 1, memory, 1, 0.0, np.array([18.0, -3.0]))
    assert state.estimate is None and state.credible_radius is None
    assert state.sampled_at is None  # paper-consensus publishes no reading of its own
    on = _scenario()
    first = agent_logic.initial_memory(on, 1, np.array([18.0, -3.0]))
    before = agent_logic.state_message(on, 1, first, 0, 0.0, np.array([18.0, -3.0]))
    assert (before.estimate, before.estimate_covariance, before.credible_radius,
            before.estimate_origin, before.estimate_stamp) == (None,) * 5
    assert before.sampled_at is None
    # no reading (the plume server silent): the estimate is kept as it was
    assert agent_logic.sensing_step(on, 1, first, 0.0, np.array([18.0, -3.0]), None, {},
                                    np.random.default_rng(0)) is first


def test_the_tick_publishes_the_estimate_set_at_the_sensing_instant():
    """The per-tick path reads the told fields; a tick's bytes are state_payload's."""
    sc = _scenario()
    x = np.array([18.0, -3.0])
    memory = agent_logic.initial_memory(sc, 1, x)
    memory = agent_logic.sensing_step(sc, 1, memory, 0.0, x, (0.2, True, WIND), {},
                                      np.random.default_rng(0))
    out = agent_logic.control_tick(memory, 0.02, (18.1, -3.0), {})
    ticked, _ = agent_logic.control_step(sc, 1, memory, 0.02, (18.1, -3.0), {})
    payload = agent_logic.tick_payload(1, memory, out, 7, 0.02, (18.1, -3.0))
    assert payload == agent_logic.state_payload(sc, 1, ticked, 7, 0.02, (18.1, -3.0))
    state = decode(AgentState, payload, 1)
    assert state.estimate_origin == 1 and state.estimate_stamp == 0.0
    assert state.sampled_at == [18.0, -3.0] and state.detected is True
    assert state.estimate == memory.estimate.declared.point[0].tolist()
    fields = agent_logic.state_fields(sc, 1, memory, 7, 0.02, (18.1, -3.0))
    fields["estimate"][0] = 1e9  # each call's lists are its own
    assert memory.told["estimate"][0] != 1e9


def test_a_covariance_rounded_off_semi_definite_is_still_published():
    """ne held within +-sqrt(nn ee): a receiver's check cannot refuse the agent's own."""
    sc = _scenario()
    memory = agent_logic.initial_memory(sc, 1, np.array([18.0, -3.0]))
    memory = agent_logic.sensing_step(sc, 1, memory, 0.0, np.array([18.0, -3.0]),
                                      (0.0, False, WIND), {}, np.random.default_rng(0))
    belief = memory.estimate
    d = belief.declared
    off = est.Declared(d.point, np.array([[4.0, 2.0 * (1 + 1e-6), 1.0]]), d.radius, d.origin,
                       d.stamp)
    fields = agent_logic.declared_fields(est._replace(belief, declared=off))
    nn, ne, ee = fields["estimate_covariance"]
    assert (nn, ee) == (4.0, 1.0) and ne == pytest.approx(2.0) and ne * ne <= nn * ee
    nan = est.Declared(np.full((1, 2), np.nan), d.covariance, d.radius, d.origin, d.stamp)
    assert agent_logic.declared_fields(est._replace(belief, declared=nan))["estimate"] is None
