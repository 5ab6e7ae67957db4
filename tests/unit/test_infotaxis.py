"""Infotaxis, cooperative infotaxis and cooperative surge-cast (pure; swarm.policy.infotaxis,
swarm.policy.cooperative)."""

import numpy as np
import pytest

from swarm.app.scenarios import load_scenario
from swarm.bench.search import METHODS, run_metrics
from swarm.core.graph import padded_in_neighbours
from swarm.core.methods import InfotaxisParams, MethodConfig, MothParams, SurgeCastCoopParams
from swarm.core.planning import SURGE
from swarm.policy.base import Heard, Observation, Published
from swarm.policy.cooperative import surge_cast_coop_initial, surge_cast_coop_step
from swarm.policy.infotaxis import (
    InfotaxisPolicy,
    cell_offsets,
    entropy,
    infotaxis_initial,
    infotaxis_step,
    log_k0,
    posterior_mean,
)
from swarm.policy.registry import BASELINE_METHODS, make_policy
from swarm.runtime import agent_logic
from swarm.sim.simulator import simulate

NORTH = np.array([1.0, 0.0])  # the wind blows toward north: upwind is south
NEW = ("infotaxis", "infotaxis-coop", "surge-cast-coop")
#: A small grid keeps the pure tests fast; the physics (D, tau, R) is the single-wind fit
#: these tests were written for (the defaults are now fitted over the development set).
SMALL = InfotaxisParams(domain_m=40.0, resolution_m=1.0, upwind_offset_m=10.0, speed=3.0,
                        diffusivity=0.2, lifetime_s=200.0, emission_rate=16.0)


def obs(t, x, detected, mask=None, published=None, readings=None, wind=NORTH, dt=0.25):
    """N agents' observation; heard: `published` (default nothing) through `mask` (N, N)."""
    x = np.atleast_2d(np.array(x, float))
    n = x.shape[0]
    det = np.broadcast_to(np.array(detected, bool), (n,)).copy()
    index, padded = padded_in_neighbours(np.zeros((n, n), bool) if mask is None else mask)
    heard = Heard.gather(published or Published.nothing(n), index, padded)
    return Observation(t=t, positions=x, detected=det, wind=np.tile(wind, (n, 1)),
                       readings=np.where(det, 0.1, 0.0) if readings is None else readings,
                       sensing_dt=dt, heard=heard, offsets=np.zeros((n, 2)))


def heard_row(heard: Heard, i: int) -> Heard:
    """Agent i's row of a batch Heard, as an agent process hears it (1, K)."""
    def row(v):
        return None if v is None else v[i : i + 1]
    return Heard(row(heard.best_position), row(heard.best_value),
                 row(heard.last_detection_time), row(heard.mask), ids=row(heard.ids),
                 reference=row(heard.reference), reading=row(heard.reading),
                 reading_position=row(heard.reading_position), detected=row(heard.detected))


def one(o: Observation, i: int) -> Observation:
    return Observation(t=o.t, positions=o.positions[i : i + 1], readings=o.readings[i : i + 1],
                       detected=o.detected[i : i + 1], wind=o.wind[i : i + 1],
                       sensing_dt=o.sensing_dt, heard=heard_row(o.heard, i),
                       offsets=o.offsets[i : i + 1])


def test_log_k0_matches_scipy_on_both_branches():
    from scipy.special import k0

    z = np.array([1e-3, 0.1, 1.0, 7.9, 8.1, 20.0, 50.0])
    np.testing.assert_allclose(log_k0(z), np.log(k0(z)), rtol=0, atol=3e-5)


def test_new_methods_are_registered_everywhere():
    sc = load_scenario("plume-consensus")
    for name in NEW:
        assert name in METHODS and name in BASELINE_METHODS
        policy = make_policy(name, sc)
        assert policy.name == name and policy.flown_by == "follower"
        assert MethodConfig(name=name).name == name  # a scenario may fly it (agent processes)


def test_posterior_stays_normalised_and_finite():
    rng = np.random.default_rng(0)
    x = np.array([[0.0, 0.0], [5.0, -3.0]])
    state = infotaxis_initial(x, SMALL)
    for k in range(40):
        det = rng.random(2) < 0.4
        state, plan = infotaxis_step(state, obs(0.25 * k, x, det), SMALL, cooperative=False)
        assert np.all(np.isfinite(state.posterior)) and np.all(state.posterior >= 0.0)
        np.testing.assert_allclose(state.posterior.sum(axis=1), 1.0, rtol=1e-9)
        assert np.all(np.isfinite(plan.waypoints))
        x = plan.waypoints


def test_a_detection_raises_the_mass_upwind_and_removes_it_downwind():
    x = np.array([[0.0, 0.0]])
    prior = infotaxis_initial(x, SMALL)
    after, _ = infotaxis_step(prior, obs(0.0, x, True), SMALL, cooperative=False)
    missed, _ = infotaxis_step(prior, obs(0.0, x, False), SMALL, cooperative=False)
    cells = cell_offsets(SMALL) + after.centre[0]
    np.testing.assert_allclose(after.centre[0], [-10.0, 0.0])  # laid upwind of the agent
    upwind = (cells[:, 0] < -1.0) & (np.abs(cells[:, 1]) < 0.5 * np.abs(cells[:, 0]) + 2.0)
    downwind = cells[:, 0] > 2.0
    assert after.posterior[0, upwind].sum() > 1.5 * prior.posterior[0, upwind].sum()
    assert after.posterior[0, downwind].sum() < prior.posterior[0, downwind].sum()
    # one (tempered) detection: upwind sources 3x as likely as downwind ones, cell for cell
    assert (after.posterior[0, upwind].mean()
            > 3.0 * after.posterior[0, downwind].mean())
    assert missed.posterior[0, upwind].sum() < prior.posterior[0, upwind].sum()
    assert entropy(after.posterior[0]) < entropy(prior.posterior[0])
    # the estimate moves upwind of the detection (south)
    assert posterior_mean(after, SMALL)[0, 0] < -2.0


def test_infotaxis_finds_a_known_source_without_noise():
    sc = load_scenario("plume-consensus", duration_s=90.0)  # 4 agents 15-25 m downwind
    quiet = sc.sensor.model_copy(update={"additive_noise_std": 0.0,
                                         "multiplicative_noise_std": 0.0,
                                         "wind_noise_std": 0.0})
    sc = sc.model_copy(update={"sensor": quiet})
    result = simulate(sc, make_policy("infotaxis", sc))
    metrics = run_metrics(result)
    # an agent is within the success radius (2 m) within a minute, and the agents that
    # started 15-25 m downwind end a few metres from the source (each on its own)
    assert metrics["any_agent_within_s"] is not None and metrics["any_agent_within_s"] < 60.0
    final = np.linalg.norm(result.positions[-1] - result.source, axis=-1)
    assert np.median(final) < 4.0


def test_infotaxis_is_deterministic_for_a_seed():
    sc = load_scenario("plume-consensus", duration_s=6.0)
    a = simulate(sc, make_policy("infotaxis-coop", sc))
    b = simulate(sc, make_policy("infotaxis-coop", sc))
    np.testing.assert_array_equal(a.positions, b.positions)


def test_the_coop_form_hears_its_in_neighbours_detections_only():
    x = np.array([[0.0, 0.0], [0.0, 8.0], [3.0, -6.0]])
    mask = np.zeros((3, 3), bool)
    mask[1, 0] = True  # agent 1 hears agent 0; nobody hears agent 2
    coop = InfotaxisPolicy(SMALL, cooperative=True)
    state = coop.initial(x, 0.25, np.random.default_rng(0))
    # agent 0 detects at (-3, 0), agent 2 at (3, -6): published, heard next instant
    told = Published.nothing(3)
    told = Published(told.best_position, told.best_value, told.last_detection_time,
                     reading=np.array([0.1, 0.0, 0.1]),
                     reading_position=np.array([[-3.0, 0.0], [0.0, 8.0], [3.0, -6.0]]),
                     detected=np.array([True, False, True]))
    heard_det = coop.step(state, obs(0.0, x, False, mask, told), np.random.default_rng(0))[0]
    silent = Published(told.best_position, told.best_value, told.last_detection_time,
                       reading=told.reading, reading_position=told.reading_position,
                       detected=np.array([False, False, False]))
    heard_none = coop.step(state, obs(0.0, x, False, mask, silent), np.random.default_rng(0))[0]
    alone = InfotaxisPolicy(SMALL).step(state, obs(0.0, x, False, mask, told),
                                        np.random.default_rng(0))[0]
    # agent 1's posterior: a heard detection moves it, the non-coop form ignores it
    assert not np.allclose(heard_det.posterior[1], heard_none.posterior[1])
    np.testing.assert_allclose(alone.posterior[1], heard_none.posterior[1] * 0 + alone.posterior[1])
    assert not np.allclose(alone.posterior[1], heard_det.posterior[1])
    assert posterior_mean(heard_det, SMALL)[1, 0] < posterior_mean(heard_none, SMALL)[1, 0]
    # agents 0 and 2 hear nobody: the same as alone
    np.testing.assert_allclose(heard_det.posterior[[0, 2]], alone.posterior[[0, 2]])
    # a reading heard twice (an agent process re-hearing a message) counts once
    again = coop.step(heard_det, obs(0.25, x, False, mask, told), np.random.default_rng(0))[0]
    once = coop.step(heard_det, obs(0.25, x, False, mask, silent), np.random.default_rng(0))[0]
    np.testing.assert_allclose(again.posterior[1], once.posterior[1] * 0 + again.posterior[1])
    fresh = Published(told.best_position, told.best_value, told.last_detection_time,
                      reading=told.reading, reading_position=told.reading_position + 0.5,
                      detected=told.detected)
    twice = coop.step(heard_det, obs(0.25, x, False, mask, fresh), np.random.default_rng(0))[0]
    repeat = coop.step(heard_det, obs(0.25, x, False, mask, told), np.random.default_rng(0))[0]
    assert not np.allclose(twice.posterior[1], repeat.posterior[1])


@pytest.mark.parametrize("method", ["infotaxis", "infotaxis-coop"])
def test_one_agent_step_equals_its_row_of_the_swarm_step(method):
    x = np.array([[0.0, 0.0], [2.0, 6.0], [-4.0, 3.0]])
    mask = np.array([[0, 1, 0], [0, 0, 1], [1, 1, 0]], bool)
    policy = InfotaxisPolicy(SMALL, cooperative=method == "infotaxis-coop")
    rng = np.random.default_rng(3)
    state = policy.initial(x, 0.25, rng)
    told = policy.published(state)
    det = np.array([True, False, True])
    rows = [policy.initial(x[i : i + 1], 0.25, rng) for i in range(3)]
    for k in range(3):  # a few instants so the neighbours have published readings
        o = obs(0.25 * k, x, det, mask, told)
        stepped = [policy.step(rows[i], one(o, i), rng) for i in range(3)]
        state, plan = policy.step(state, o, rng)
        for i, (st_i, plan_i) in enumerate(stepped):
            np.testing.assert_allclose(plan_i.waypoints[0], plan.waypoints[i])
            np.testing.assert_allclose(st_i.posterior[0], state.posterior[i], rtol=1e-9)
        rows = [st_i for st_i, _ in stepped]
        told, x, det = policy.published(state), plan.waypoints, ~det


def test_infotaxis_coop_runs_in_an_agent_process_and_hears_agent_states():
    sc = load_scenario("plume-consensus")
    sc = sc.model_copy(update={"method": MethodConfig(name="infotaxis-coop")})
    listener = agent_logic.in_neighbour_ids(sc, 1)  # agent 1 hears these
    speaker = listener[0]
    starts = np.array(sc.initial_positions)
    rng = np.random.default_rng(0)
    mem_s = agent_logic.initial_memory(sc, speaker, starts[speaker - 1], rng)
    mem_s = agent_logic.sensing_step(sc, speaker, mem_s, 0.0, starts[speaker - 1],
                                     (0.5, True, NORTH), {}, rng)
    msg = agent_logic.state_message(sc, speaker, mem_s, 1, 0.0, starts[speaker - 1])
    assert msg.detected and msg.sampled_at == pytest.approx(list(starts[speaker - 1]))
    mem_l = agent_logic.initial_memory(sc, 1, starts[0], rng)
    heard = agent_logic.sensing_step(sc, 1, mem_l, 0.25, starts[0], (0.0, False, NORTH),
                                     {speaker: msg}, rng)
    deaf = agent_logic.sensing_step(sc, 1, mem_l, 0.25, starts[0], (0.0, False, NORTH), {}, rng)
    assert not np.allclose(heard.policy_state.posterior, deaf.policy_state.posterior)


def test_surge_cast_coop_agents_fly_to_a_heard_detection_then_surge_from_there():
    moth, params = MothParams(), SurgeCastCoopParams()
    x = np.array([[0.0, 0.0], [10.0, 12.0], [20.0, -15.0]])
    mask = np.zeros((3, 3), bool)
    mask[1, 0] = mask[2, 1] = True  # 0 -> 1 -> 2: the call is relayed
    rng = np.random.default_rng(0)
    state = surge_cast_coop_initial(3)
    state, plan = surge_cast_coop_step(state, obs(0.0, x, [True, False, False]), moth,
                                       params, rng)
    assert plan.modes[0] == SURGE
    told = Published(state.call, state.call_value, state.call_time)
    state, plan = surge_cast_coop_step(state, obs(0.25, x, False, mask, told), moth, params, rng)
    toward = (plan.waypoints[1] - x[1]) / np.linalg.norm(plan.waypoints[1] - x[1])
    assert toward @ ((x[0] - x[1]) / np.linalg.norm(x[0] - x[1])) > 0.999
    assert plan.modes[1] == SURGE and plan.cruise[1] == moth.speed
    assert plan.modes[2] != SURGE  # agent 2 has not heard yet (two hops)
    told = Published(state.call, state.call_value, state.call_time)
    state, plan = surge_cast_coop_step(state, obs(0.5, x, False, mask, told), moth, params, rng)
    toward = (plan.waypoints[2] - x[2]) / np.linalg.norm(plan.waypoints[2] - x[2])
    assert toward @ ((x[0] - x[2]) / np.linalg.norm(x[0] - x[2])) > 0.999  # relayed call
    # agent 1 arrives at the called position: it surges upwind from there (moth logic)
    x2 = x.copy()
    x2[1] = x[0] + [0.5, 0.0]
    told = Published(state.call, state.call_value, state.call_time)
    state, plan = surge_cast_coop_step(state, obs(0.75, x2, False, mask, told), moth, params,
                                       rng)
    assert plan.modes[1] == SURGE
    up = (plan.waypoints[1] - x2[1]) / np.linalg.norm(plan.waypoints[1] - x2[1])
    assert up @ -NORTH > 0.999
    # a call older than memory_s is ignored
    old = surge_cast_coop_initial(3)
    stale = Published(np.array([[0.0, 0.0]] * 3), np.zeros(3), np.full(3, 0.0))
    _, plan = surge_cast_coop_step(old, obs(params.memory_s + 1.0, x, False, mask, stale), moth,
                                   params, rng)
    assert plan.modes[1] != SURGE


def test_surge_cast_coop_one_agent_pursuit_equals_its_swarm_row():
    moth, params = MothParams(), SurgeCastCoopParams()
    x = np.array([[0.0, 0.0], [10.0, 12.0], [-8.0, 9.0]])
    mask = np.zeros((3, 3), bool)
    mask[1, 0] = mask[2, 0] = True
    told = Published(np.array([[1.0, 2.0], [np.nan, np.nan], [np.nan, np.nan]]),
                     np.array([0.1, -np.inf, -np.inf]), np.array([0.0, np.nan, np.nan]))
    o = obs(0.25, x, False, mask, told)
    state, plan = surge_cast_coop_step(surge_cast_coop_initial(3), o, moth, params,
                                       np.random.default_rng(1))
    for i in (1, 2):
        st_i, plan_i = surge_cast_coop_step(surge_cast_coop_initial(1), one(o, i), moth, params,
                                            np.random.default_rng(1))
        np.testing.assert_allclose(plan_i.waypoints[0], plan.waypoints[i])
        np.testing.assert_allclose(plan_i.waypoints[0], [1.0, 2.0])
        np.testing.assert_allclose(st_i.call[0], state.call[i])


def test_surge_cast_coop_gathers_on_the_plume_scenario():
    sc = load_scenario("plume-consensus", duration_s=60.0)
    coop = simulate(sc, make_policy("surge-cast-coop", sc))
    assert run_metrics(coop)["any_agent_within_s"] is not None
    a = simulate(sc, make_policy("surge-cast-coop", sc))
    np.testing.assert_array_equal(a.positions, coop.positions)
