"""Baselines and the search-benchmark core (pure: no processes, no files but tmp_path)."""

import math

import numpy as np
import pytest

from swarm.app.scenarios import load_scenario
from swarm.bench.search import (
    METHODS,
    bench_set_from_dict,
    builtin_sets,
    generate_scenarios,
    load_bench_set,
    main_search,
    run_metrics,
    wilson_interval,
)
from swarm.core import methods as params
from swarm.core.config import Scenario
from swarm.core.decision import initial_decision
from swarm.core.errors import ConfigError
from swarm.core.graph import Graph, padded_in_neighbours
from swarm.core.methods import FollowerParams, MothParams, PSOParams, RandomWalkParams
from swarm.core.planning import CAST, IDLE, SEARCH, SURGE
from swarm.policy import paper as baselines
from swarm.policy.base import Heard, Observation, Published, follow
from swarm.policy.baselines import (
    PSOState,
    moth_initial,
    moth_step,
    pso_step_plan,
    random_walk_initial,
    random_walk_step,
)
from swarm.policy.registry import BaselineParams, make_policy
from swarm.sim.simulator import RunResult, simulate

NORTH = np.array([1.0, 0.0])


def obs(t, x, detected, wind=NORTH, readings=None, mask=None, dt=0.25, published=None):
    """An observation of N agents; heard: what `published` (default: nothing) says, seen
    through `mask` (N, N) (default: nobody hears anybody)."""
    x = np.atleast_2d(np.array(x, dtype=float))
    n = x.shape[0]
    det = np.broadcast_to(np.array(detected, dtype=bool), (n,)).copy()
    index, padded_mask = padded_in_neighbours(np.zeros((n, n), bool) if mask is None else mask)
    heard = Heard.gather(published or Published.nothing(n), index, padded_mask)
    return Observation(
        t=t, positions=x,
        readings=np.where(det, 1.0, 0.0) if readings is None else np.array(readings, float),
        detected=det, wind=np.tile(wind, (n, 1)), sensing_dt=dt, heard=heard,
        offsets=np.zeros((n, 2)),
    )


def simulate_baseline(sc, method, params=None):
    return simulate(sc, make_policy(method, sc, params))


def unit(v):
    return v / np.linalg.norm(v)


# --------------------------------------------------------------------- follower


def test_follower_caps_at_cruise_then_max_speed_keeping_direction():
    x = np.zeros((3, 2))
    wp = np.array([[10.0, 0.0], [0.0, 0.1], [30.0, 40.0]])
    u = follow(FollowerParams(gain=2.0), x, wp, np.array([1.0, 1.0, np.inf]),
               np.zeros((3, 2)), max_speed=5.0)
    np.testing.assert_allclose(u[0], [1.0, 0.0])  # capped at cruise
    np.testing.assert_allclose(u[1], [0.0, 0.2])  # proportional inside the cap
    np.testing.assert_allclose(u[2], [3.0, 4.0])  # max_speed, same direction
    # the drift model is cancelled (the paper's controller cancels it too)
    u2 = follow(FollowerParams(gain=2.0), x[:1], wp[:1], np.array([1.0]),
                np.array([[0.0, 0.5]]), max_speed=5.0)
    np.testing.assert_allclose(u2[0], [1.0, -0.5])


# ------------------------------------------------------------------ random walk


def test_random_walk_walks_then_stops_for_good_at_a_detection():
    rng = np.random.default_rng(0)
    p = RandomWalkParams()
    st = random_walk_initial(2, rng)
    st, plan = random_walk_step(st, obs(0.0, [[0, 0], [5, 5]], False), p, rng)
    assert np.all(np.linalg.norm(plan.waypoints - [[0, 0], [5, 5]], axis=1) > 1.0)
    assert list(plan.modes) == [SEARCH, SEARCH]
    st, plan = random_walk_step(st, obs(0.25, [[1, 0], [5, 6]], [True, False]), p, rng)
    np.testing.assert_allclose(plan.waypoints[0], [1.0, 0.0])  # holds where it detected
    assert list(plan.modes) == [IDLE, SEARCH]
    # later: no detection, pushed off by a gust; it still holds the detection point
    st, plan = random_walk_step(st, obs(0.5, [[1.3, 0.2], [5, 7]], False), p, rng)
    np.testing.assert_allclose(plan.waypoints[0], [1.0, 0.0])
    assert st.stopped[0] and not st.stopped[1]


def test_random_walk_in_the_plume_holds_its_position_after_stopping():
    sc = load_scenario("plume-consensus", duration_s=20.0)  # starts inside the plume
    r = simulate_baseline(sc, "random-walk")
    stopped = [i for i in range(sc.n_agents) if np.any(r.modes[:, i] == IDLE)]
    assert len(stopped) >= 2
    for i in stopped:
        idle = np.flatnonzero(r.modes[:, i] == IDLE)
        assert np.all(np.diff(idle) == 1)  # never walks again
        moved = np.linalg.norm(r.positions[idle, i] - r.positions[idle[0], i], axis=-1)
        assert moved.max() < 0.5  # only the unmodelled chirp disturbance moves it


# -------------------------------------------------------------------------- moth


def test_moth_surges_upwind_while_detecting():
    rng = np.random.default_rng(1)
    st = moth_initial(1)
    st, plan = moth_step(st, obs(0.0, [[20.0, 3.0]], True), MothParams(), rng)
    assert plan.modes[0] == SURGE
    heading = unit(plan.waypoints[0] - [20.0, 3.0])
    assert heading @ -NORTH > 0.999  # wind blows toward north: upwind is south
    # within hold_s of the last detection it keeps surging
    st, plan = moth_step(st, obs(0.5, [[19.0, 3.0]], False), MothParams(hold_s=1.0), rng)
    assert plan.modes[0] == SURGE


def test_moth_casts_crosswind_with_growing_legs_then_spirals():
    rng = np.random.default_rng(2)
    p = MothParams(hold_s=1.0, cast_drift_m=0.0, lost_s=60.0)
    st, _ = moth_step(moth_initial(1), obs(0.0, [[20.0, 3.0]], True), p, rng)
    x = np.array([[18.0, 3.0]])
    ends, t = [], 1.25
    while len(ends) < 4:
        st, plan = moth_step(st, obs(t, x, False), p, rng)
        assert plan.modes[0] == CAST
        if not ends or not np.allclose(plan.waypoints[0], ends[-1]):
            ends.append(plan.waypoints[0].copy())
        x, t = plan.waypoints.copy(), t + 0.25  # fly there (the follower's job)
    offsets = np.array(ends) - [18.0, 3.0]
    np.testing.assert_allclose(offsets[:, 0], 0.0, atol=1e-9)  # purely crosswind (east-west)
    east = offsets[:, 1]
    assert np.all(np.sign(east[1:]) == -np.sign(east[:-1]))  # alternating sides
    assert np.all(np.abs(east[1:]) > np.abs(east[:-1]))  # growing amplitude
    st, plan = moth_step(st, obs(62.0, x, False), p, rng)
    assert plan.modes[0] == SEARCH  # a long loss: spiral


def test_moth_that_never_detected_casts_from_its_start():
    rng = np.random.default_rng(3)
    st, plan = moth_step(moth_initial(1), obs(0.0, [[0.0, 0.0]], False), MothParams(), rng)
    assert plan.modes[0] == CAST
    assert abs(unit(plan.waypoints[0]) @ NORTH) < 1e-9  # crosswind


# --------------------------------------------------------------------------- PSO


def test_pso_moves_toward_the_bests_by_the_paper_equations():
    p = PSOParams(inertia=0.7, alpha1=0.25, alpha2=0.25)
    mask = np.array([[False, False], [True, False]])  # agent 2 hears agent 1
    st = PSOState(bests=initial_decision(2, 1), velocity=np.zeros((2, 2)))
    rng = np.random.default_rng(4)
    x = np.array([[10.0, 0.0], [0.0, 0.0]])
    st, plan = pso_step_plan(st, obs(0.0, x, [True, False], readings=[1.0, 0.0], mask=mask),
                             p, max_speed=100.0, rng=rng)
    np.testing.assert_allclose(st.bests.best_position[0], [10.0, 0.0])
    assert list(plan.modes) == [SURGE, SEARCH]  # agent 2 has no clue yet: explores
    v2_before = st.velocity[1].copy()
    x2 = np.array([[10.0, 0.0], [0.0, 4.0]])
    told = Published(st.bests.best_position, st.bests.best_value, st.bests.last_detection_time)
    st, plan = pso_step_plan(st, obs(0.25, x2, False, mask=mask, published=told), p,
                             max_speed=100.0, rng=rng)
    # upso = alpha2 (x_g - x) for agent 2 (no personal best): vpso, xpso
    expected_v = 0.7 * v2_before + 0.25 * (np.array([10.0, 0.0]) - x2[1])
    np.testing.assert_allclose(st.velocity[1], expected_v)
    np.testing.assert_allclose(plan.waypoints[1], x2[1] + expected_v)
    assert plan.modes[1] == SURGE
    # the PSO step is clamped to what the vehicle can fly in one sensing interval
    _, slow = pso_step_plan(st, obs(0.5, x2, False, mask=mask), p, max_speed=1.0, rng=rng)
    assert np.linalg.norm(slow.waypoints[1] - x2[1]) <= 0.25 + 1e-12


def test_baselines_are_deterministic_for_a_seed():
    sc = load_scenario("plume-consensus", duration_s=8.0)
    for method in ("pso", "moth"):
        a, b = simulate_baseline(sc, method), simulate_baseline(sc, method)
        np.testing.assert_array_equal(a.positions, b.positions)
    c = simulate_baseline(sc.model_copy(update={"seed": sc.seed + 1}), "moth")
    assert not np.array_equal(c.positions, a.positions)


def test_unknown_baseline_is_named():
    with pytest.raises(ValueError, match="levy-flight"):
        simulate_baseline(load_scenario("plume-consensus"), "levy-flight")


# ------------------------------------------------------------------- the set


def _bench(**changes):
    data = {"name": "t", "seed": 5, "n_scenarios": 6, "sizes": [4, 8, 16],
            "duration_s": 30.0, **changes}
    return bench_set_from_dict(data, "t.toml")


def test_generated_set_is_deterministic_and_prefix_stable():
    base = load_scenario("plume-consensus")
    a = generate_scenarios(_bench(), base)
    b = generate_scenarios(_bench(), base)
    assert [s.model_dump() for s in a] == [s.model_dump() for s in b]
    longer = generate_scenarios(_bench(n_scenarios=8), base)
    assert [s.model_dump() for s in longer[:6]] == [s.model_dump() for s in a]
    other = generate_scenarios(_bench(seed=6), base)
    assert [s.model_dump() for s in other] != [s.model_dump() for s in a]


def test_generated_scenarios_respect_the_ranges():
    bench = _bench(n_scenarios=12)
    r = bench.ranges
    for sc in generate_scenarios(bench, load_scenario("plume-consensus")):
        assert isinstance(sc, Scenario) and sc.n_agents in (4, 8, 16)
        g = Graph(np.array(sc.graph.adjacency), np.array(sc.graph.pinning))
        assert g.unreachable_from_leader() == []  # a spanning tree from the leader
        assert r.wind_speed_ms[0] <= sc.wind.speed <= r.wind_speed_ms[1] <= 1.0
        assert r.sensor_threshold[0] <= sc.sensor.threshold <= r.sensor_threshold[1]
        centre = np.mean(sc.initial_positions, axis=0)
        dist = np.linalg.norm(centre - sc.plume.source)
        assert r.start_distance_m[0] - r.start_spread_m[1] <= dist
        assert dist <= r.start_distance_m[1] + r.start_spread_m[1]
        assert sc.duration_s == 30.0 and sc.plume.warmup_s == bench.plume_warmup_s


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"n_scenarios": 0}, "n_scenarios"),
        ({"n_scenario": 3}, "n_scenario"),
        ({"ranges": {"wind_speed_ms": [0.5, 2.0]}}, "wind_speed_ms"),
        ({"ranges": {"meander_std_deg": [10.0, 5.0]}}, "ranges.meander_std_deg"),
        ({"methods": ["paper-consensus", "levy"]}, "methods"),
        ({"sizes": [4, 8], "size_weights": [1.0]}, "size_weights"),
        ({"baselines": {"moth": {"speeed": 2.0}}}, "baselines.moth.speeed"),
    ],
)
def test_set_validation_names_the_field(changes, field):
    with pytest.raises(ConfigError) as err:
        _bench(**changes)
    assert "t.toml" in str(err.value) and field in str(err.value)


def test_set_files_load_and_name_the_file_on_error(tmp_path):
    assert {"default", "ci"} <= set(builtin_sets())
    for name in ("default", "ci"):
        bench = load_bench_set(name)
        assert set(bench.methods) <= set(METHODS)
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "b"\nn_scenarios = 2\n[ranges]\nwind_speed = [0.1, 0.2]\n')
    with pytest.raises(ConfigError, match=r"bad\.toml: ranges\.wind_speed"):
        load_bench_set(bad)
    with pytest.raises(ConfigError, match="built-ins"):
        load_bench_set(tmp_path / "missing.toml")


@pytest.mark.parametrize(
    "argv",
    [["--methods", "paper-consensus,levy"], ["--set", "no-such-set"], ["--workers", "0"],
     ["--quick", "--set", "default"], ["--scenarios", "0"]],
)
def test_bad_cli_input_exits_2_with_a_message(argv, capsys, tmp_path):
    assert main_search([*argv, "--out", str(tmp_path)]) == 2
    assert "error:" in capsys.readouterr().err


# -------------------------------------------------------------------- metrics


def test_wilson_interval_known_values():
    lo, hi = wilson_interval(0, 10)
    assert lo == 0.0 and hi == pytest.approx(0.2775, abs=1e-4)
    lo, hi = wilson_interval(5, 10)
    assert (lo, hi) == (pytest.approx(0.2366, abs=1e-4), pytest.approx(0.7634, abs=1e-4))
    lo, hi = wilson_interval(10, 10)
    assert lo == pytest.approx(0.7225, abs=1e-4) and hi == 1.0
    lo, hi = wilson_interval(81, 263)  # Newcombe (1998), example: 0.2553 .. 0.3662
    assert (lo, hi) == (pytest.approx(0.2553, abs=1e-4), pytest.approx(0.3662, abs=1e-4))
    assert wilson_interval(0, 0) == (0.0, 1.0)
    with pytest.raises(ValueError, match="successes"):
        wilson_interval(11, 10)


def _result(final_positions, source=(0.0, 0.0)):
    sc = load_scenario("plume-consensus")
    final = np.array(final_positions, float)
    n = final.shape[0]
    start = np.array(sc.initial_positions, float)[:n]
    pos = np.stack([start, final])
    z = np.zeros_like(pos)
    return RunResult(
        scenario=sc, times=np.array([0.0, 10.0]), positions=pos, references=pos, eps=z, s=z,
        u=z, concentration=np.zeros((2, n)), modes=np.zeros((2, n), int),
        source=np.array(source), offsets=np.zeros((n, 2)),
    )


def test_false_convergence_is_gathered_away_from_the_source():
    away = run_metrics(_result([[10.0, 0.0], [10.5, 0.0], [10.0, 0.5], [9.5, 0.0]]))
    assert away["false_convergence"] and not away["success"]
    assert away["final_error_m"] == pytest.approx(10.0, abs=0.6)
    there = run_metrics(_result([[0.5, 0.0], [-0.5, 0.0], [0.0, 0.5], [0.0, -0.5]]))
    assert there["success"] and there["time_to_locate_s"] == 10.0
    assert not there["false_convergence"]
    scattered = run_metrics(_result([[10.0, 0.0], [-10.0, 0.0], [0.0, 10.0], [0.0, -10.0]]))
    assert not scattered["false_convergence"] and not scattered["success"]
    starts = load_scenario("plume-consensus").initial_positions
    ends = [[0.5, 0.0], [-0.5, 0.0], [0.0, 0.5], [0.0, -0.5]]
    expected = np.mean([math.dist(a, b) for a, b in zip(starts, ends, strict=True)])
    assert there["path_length_m"] == pytest.approx(expected)


# ------------------------------------------------------------ paper-consensus+

ALL_OFF = params.PaperPlusParams(
    clueless_sweep=False, surge_upwind_m=0.0, centre="paper", cast_from="position"
)


def test_paper_plus_with_every_fix_off_is_exactly_the_paper_simulator():
    sc = load_scenario("plume-formation", duration_s=12.0)
    a = simulate(sc)
    b = simulate_baseline(sc, "paper-consensus+", BaselineParams(paper_plus=ALL_OFF))
    for field in ("positions", "references", "u", "eps", "s", "modes", "concentration"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field), err_msg=field)


def _plus_step(state, sc, t, x, detected, readings, params):
    o = obs(t, x, detected, readings=readings, mask=np.array(sc.graph.adjacency) > 0,
            published=baselines.decision_published(state.decision))
    return baselines.paper_plus_step(state, o, sc, params, np.random.default_rng(0))


def test_paper_plus_sweeps_crosswind_until_a_clue_then_surges_upwind_of_psi():
    sc = load_scenario("plume-consensus")
    x = np.array(sc.initial_positions)
    st = baselines.paper_plus_initial(4, x, 20)
    p = params.PaperPlusParams(surge_upwind_m=3.0, centre="paper")
    st, ref, modes = _plus_step(st, sc, 0.0, x, False, np.zeros(4), p)
    assert list(modes) == [CAST] * 4
    np.testing.assert_allclose((ref - x)[:, 0], 0.0, atol=1e-12)  # wind north: sweep east-west
    # the first leg's fixed end point, sides alternating by agent
    np.testing.assert_allclose(np.abs((ref - x)[:, 1]), p.sweep_initial_m)
    assert np.all(np.sign((ref - x)[1:, 1]) == -np.sign((ref - x)[:-1, 1]))
    # agent 2 detects: it surges to psi moved 3 m upwind (south); nobody heard it yet
    det = np.array([False, True, False, False])
    _, ref_plus, modes = _plus_step(st, sc, 0.25, x, det, np.where(det, 0.1, 0.0), p)
    _, ref_paper, _ = _plus_step(st, sc, 0.25, x, det, np.where(det, 0.1, 0.0),
                                 p.model_copy(update={"surge_upwind_m": 0.0}))
    assert modes[1] == SURGE and list(modes[[0, 2, 3]]) == [CAST] * 3
    np.testing.assert_allclose(ref_plus[1] - ref_paper[1], [-3.0, 0.0])


def test_paper_plus_sweep_stays_bounded_under_the_consensus_controller():
    # No plume anywhere near: every agent sweeps for the whole run. The sweep
    # references are fixed leg ends, so the coupled sliding-mode error can
    # vanish; a reference moving with the agent would fling followers away.
    sc = load_scenario("plume-consensus", duration_s=60.0)
    sc = sc.model_copy(update={"plume": sc.plume.model_copy(update={"source": [300.0, 300.0]})})
    r = simulate_baseline(sc, "paper-consensus+")
    assert np.all(r.modes[1:] == CAST)
    p = params.PaperPlusParams()
    away = np.linalg.norm(r.positions - r.positions[0], axis=-1).max()
    assert away < p.sweep_max_m + 10 * p.sweep_upwind_m + 5.0


def test_paper_plus_better_centre_follows_the_neighbours_better_best():
    sc = load_scenario("plume-consensus")  # agent 3 hears agent 2
    x = np.array(sc.initial_positions)
    refs = {}
    for centre in ("paper", "better"):
        p = params.PaperPlusParams(surge_upwind_m=0.0, centre=centre, clueless_sweep=False)
        st = baselines.paper_plus_initial(4, x, 20)
        det = np.array([False, True, True, False])
        st, _, _ = _plus_step(st, sc, 0.0, x, det, np.array([0, 0.5, 0.01, 0]), p)
        st, ref, modes = _plus_step(st, sc, 0.25, x, False, np.zeros(4), p)
        assert modes[2] == CAST  # a detection is known: the paper's cast (midpoint)
        refs[centre] = ref[2]
    # cast = (x + psi) / 2, psi = c1 p + (1 - c1) q: switching p from the mean of
    # x_l and x_g (agent 2's better best) to x_g moves the reference by c1 (x_g - x_l) / 4
    xg, xl = x[1], x[2]
    np.testing.assert_allclose(refs["better"] - refs["paper"], sc.gains.c1 * (xg - xl) / 4)


def test_paper_plus_lost_sweep_casts_about_psi_until_a_detection_is_known_again():
    # lost_sweep: an agent that knows a clue but has heard of no detection for
    # lost_after_s casts crosswind about psi (frozen where the sweep began).
    sc = load_scenario("plume-consensus")  # wind along north: crosswind is east-west
    x = np.array(sc.initial_positions)
    p = params.PaperPlusParams(lost_sweep=True, lost_after_s=5.0, clue_search_scale=1.0)
    st = baselines.paper_plus_initial(4, x, 20)
    det = np.array([True, True, True, True])
    st, _, _ = _plus_step(st, sc, 0.0, x, det, np.full(4, 0.5), p)
    st, _, modes = _plus_step(st, sc, 4.0, x, False, np.zeros(4), p)
    assert np.isnan(st.lost_origin).all()  # 4 s: not lost yet
    st, ref, modes = _plus_step(st, sc, 6.0, x, False, np.zeros(4), p)
    assert list(modes) == [CAST] * 4
    origin = st.lost_origin.copy()
    assert not np.isnan(origin).any()
    # the first leg's end: origin + half-width across the wind, sides alternating
    np.testing.assert_allclose(np.abs(ref - origin)[:, 1], p.sweep_initial_m, atol=1e-9)
    np.testing.assert_allclose((ref - origin)[:, 0], 0.0, atol=1e-9)
    # an agent that reaches its leg end turns: the next end is on the other side, wider
    st, ref2, _ = _plus_step(st, sc, 6.25, ref, False, np.zeros(4), p)
    np.testing.assert_array_equal(st.lost_origin, origin)  # psi moving does not re-anchor
    assert np.all(np.sign((ref2 - origin)[:, 1]) == -np.sign((ref - origin)[:, 1]))
    assert np.all(np.abs(ref2 - origin)[:, 1] > p.sweep_initial_m)
    # a detection ends the sweep: the paper's surge again, origin cleared
    st, _, modes = _plus_step(st, sc, 6.5, ref2, det, np.full(4, 0.5), p)
    assert np.isnan(st.lost_origin).all() and CAST not in list(modes)


def test_paper_plus_best_memory_decays_the_bests_so_a_fresher_weaker_detection_takes_over():
    # best_memory_s: g(x_l), g(x_g) decay by exp(-dt / tau) each sensing instant, and the
    # decayed values are what the agent publishes; the paper's running maximum never
    # forgets (default-029: a strong early reading holds psi far from the source).
    sc = load_scenario("plume-consensus")
    x = np.array(sc.initial_positions)
    det = np.array([True, False, False, False])
    far, near = x + np.array([30.0, 0.0]), x
    held = {}
    for tau in (None, 10.0):
        p = params.PaperPlusParams(best_memory_s=tau, clueless_sweep=False)
        st = baselines.paper_plus_initial(4, x, 20)
        st, _, _ = _plus_step(st, sc, 0.0, far, det, np.array([1.0, 0, 0, 0]), p)
        for k in range(1, 41):  # 10 s without a detection
            st, _, _ = _plus_step(st, sc, 0.25 * k, far, False, np.zeros(4), p)
        published = baselines.decision_published(st.decision).best_value[0]
        expected = 1.0 if tau is None else math.exp(-40 * 0.25 / tau)
        assert published == pytest.approx(expected, rel=1e-9)
        # Now a weaker detection (0.5) at another place: only a memory lets it take over.
        st, _, _ = _plus_step(st, sc, 10.25, near, det, np.array([0.5, 0, 0, 0]), p)
        held[tau] = st.decision.best_position[0]
    np.testing.assert_allclose(held[None], far[0])
    np.testing.assert_allclose(held[10.0], near[0])
