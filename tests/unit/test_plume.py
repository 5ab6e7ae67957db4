"""Unit tests of swarm.core.plume: wind meander, filament plume, sensor, mean plume.

Statistical tests use fixed seeds; each tolerance is several standard errors
of the estimate it bounds (the standard error is given next to it), so a
correct model passes for any seed and a broken one (dt-dependent spread, lost
filaments, Euler OU, wrong normalisation) fails by far more.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest
from scipy.integrate import quad

import swarm.core.plume as plume
from swarm.core.config import PlumeConfig, SensorConfig, WindConfig
from swarm.core.errors import ConfigError
from swarm.core.plume import (
    concentration,
    filament_mean_concentration,
    filament_radius_sq,
    gaussian_plume,
    initial_plume,
    initial_wind,
    plume_capacity,
    puff_mass,
    sense,
    step_plume,
    step_wind,
    wind_at,
    wind_velocity,
)

# --------------------------------------------------------------------- helpers


def _frame(direction: float) -> tuple[np.ndarray, np.ndarray]:
    """Unit vectors (downwind, crosswind) in (north, east) for a wind heading."""
    return (
        np.array([math.cos(direction), math.sin(direction)]),
        np.array([-math.sin(direction), math.cos(direction)]),
    )


def _sigma2(cfg: PlumeConfig, x: float, speed: float) -> float:
    """The Gaussian-plume formula's sy^2 = sz^2 at downwind distance x (docs/architecture.md,
    "Plume model")."""
    t = x / speed
    return 2.0 * cfg.diffusivity * t + cfg.initial_radius**2 + cfg.growth_rate * t


def _brute_concentration(state, cfg, points, height):
    """Direct sum over live filaments, one at a time (reference for the vectorised code)."""
    out = np.zeros(len(points))
    for k in np.flatnonzero(state.active):
        r2 = cfg.initial_radius**2 + cfg.growth_rate * state.ages[k]
        d2 = (
            (points[:, 0] - state.positions[k, 0]) ** 2
            + (points[:, 1] - state.positions[k, 1]) ** 2
            + (height - state.positions[k, 2]) ** 2
        )
        out += puff_mass(cfg) / (2.0 * math.pi * r2) ** 1.5 * np.exp(-d2 / (2.0 * r2))
    return out


# ------------------------------------------- 1. the mean plume (meander off)


@dataclass
class _Developed:
    cfg: PlumeConfig
    speed: float
    direction: float
    points: np.ndarray  # (P, 2) check points
    labels: list[str]
    mean_c: np.ndarray  # (P,) time-averaged concentration at the check points
    flux: dict[float, float]  # x -> mean over snapshots of U * integral of C over y and z


# A steady wind at 30 deg and a source off the origin, so the frame handling
# is tested too. 50 filaments/s (same q) gives many independent filaments.
_MEAN_CFG = PlumeConfig(
    source=[3.0, -2.0],
    source_height=1.5,
    release_rate=2.0,
    filaments_per_second=50.0,
    initial_radius=0.2,
    growth_rate=0.02,
    diffusivity=0.05,
    max_age_s=30.0,
)
_MEAN_WIND = WindConfig(speed=1.0, direction_deg=30.0, meander=False)
_XS = (5.0, 10.0, 20.0)
_FLUX_XS = (5.0, 10.0)
_GRID = np.arange(-6.0, 6.0 + 1e-9, 0.3)  # y and z offsets, m (<= 0.6 puff radius)


@pytest.fixture(scope="module")
def developed() -> _Developed:
    """Run the plume 25 s to develop (x = 20 m is reached at age 20 s), then average 150 s."""
    cfg, wcfg = _MEAN_CFG, _MEAN_WIND
    rng = np.random.default_rng(12345)
    wind_state = initial_wind(wcfg)
    wind_state = step_wind(wind_state, wcfg, 0.1, rng)  # meander off: stays at the mean
    wind = wind_velocity(wind_state, wcfg)
    speed, direction = float(np.hypot(*wind)), math.atan2(wind[1], wind[0])
    e_x, e_y = _frame(direction)
    src = np.asarray(cfg.source)
    points, labels = [], []
    for x in _XS:
        s = math.sqrt(_sigma2(cfg, x, speed))
        for y, tag in ((0.0, "0"), (s, "+sy"), (-s, "-sy")):
            points.append(src + x * e_x + y * e_y)
            labels.append(f"x={x:g} y={tag}")
    points = np.array(points)
    grids = {
        x: src + x * e_x + _GRID[:, None] * e_y for x in _FLUX_XS
    }  # (n_y, 2) line across the wind at each x

    dt, warmup, n_avg = 0.1, 250, 1500
    state = initial_plume(cfg)
    for _ in range(warmup):
        state = step_plume(state, cfg, wind, dt, rng)
    total = np.zeros(len(points))
    flux = {x: [] for x in _FLUX_XS}
    for k in range(n_avg):
        state = step_plume(state, cfg, wind, dt, rng)
        total += concentration(state, cfg, points)
        if k % 40 == 0:  # 38 snapshots, 4 s apart: the filaments near x have moved on
            for x, line in grids.items():
                c_yz = np.array(
                    [concentration(state, cfg, line, height=cfg.source_height + z) for z in _GRID]
                )
                flux[x].append(speed * np.trapezoid(np.trapezoid(c_yz, _GRID, axis=1), _GRID))
    return _Developed(
        cfg=cfg,
        speed=speed,
        direction=direction,
        points=points,
        labels=labels,
        mean_c=total / n_avg,
        flux={x: float(np.mean(v)) for x, v in flux.items()},
    )


def test_time_averaged_concentration_matches_gaussian_plume(developed: _Developed) -> None:
    # 1500 samples (150 s) of ~7500 passing filaments: the standard error of each
    # mean is 2-4 % (estimated across seeds); the Gaussian-plume formula itself is exact
    # on the centreline and < 1 % low at y = sy. Tolerance 15 %.
    expected = gaussian_plume(developed.points, developed.cfg, developed.speed, developed.direction)
    ratio = developed.mean_c / expected
    bad = [f"{lab}: {r:.3f}" for lab, r in zip(developed.labels, ratio, strict=True)]
    assert np.all(np.abs(ratio - 1.0) < 0.15), "simulated / Gaussian plume: " + ", ".join(bad)


def test_time_averaged_concentration_matches_exact_filament_mean(developed: _Developed) -> None:
    expected = filament_mean_concentration(
        developed.points, developed.cfg, developed.speed, developed.direction
    )
    ratio = developed.mean_c / expected
    assert np.all(np.abs(ratio - 1.0) < 0.15), ratio


@pytest.mark.parametrize("x", _FLUX_XS)
def test_crosswind_integral_of_c_times_u_is_release_rate(developed: _Developed, x: float) -> None:
    # Each snapshot integral fluctuates ~10 % (Poisson count of filaments within
    # a puff length of x); 38 snapshots: standard error ~2 %. Tolerance 10 %.
    q = developed.cfg.release_rate
    assert developed.flux[x] == pytest.approx(q, rel=0.10)


def test_gaussian_plume_formula_integrates_to_release_rate_and_is_zero_upwind() -> None:
    cfg = _MEAN_CFG
    direction = math.radians(30.0)
    e_x, e_y = _frame(direction)
    src = np.asarray(cfg.source)
    grid = np.linspace(-8.0, 8.0, 321)
    line = src + 10.0 * e_x + grid[:, None] * e_y
    c_yz = np.array(
        [gaussian_plume(line, cfg, 0.8, direction, height=cfg.source_height + z) for z in grid]
    )
    flux = 0.8 * np.trapezoid(np.trapezoid(c_yz, grid, axis=1), grid)
    assert flux == pytest.approx(cfg.release_rate, rel=1e-6)
    upwind = src - np.array([1.0, 5.0, 20.0])[:, None] * e_x
    assert np.all(gaussian_plume(upwind, cfg, 0.8, direction) == 0.0)


@pytest.mark.parametrize("speed", [1.0, 0.3])
def test_exact_filament_mean_equals_age_integral_and_bounds_design_formula(speed: float) -> None:
    """The closed form is the age integral of the expected puff; the Gaussian-plume formula
    is its paraxial limit."""
    cfg = PlumeConfig(diffusivity=0.05, growth_rate=0.02, initial_radius=0.2, max_age_s=1e4)
    d = 2.0 * cfg.diffusivity + cfg.growth_rate

    def age_integral(x: float, y: float) -> float:
        def integrand(a: float) -> float:
            s2 = d * a + cfg.initial_radius**2
            return (2 * math.pi * s2) ** -1.5 * math.exp(-((x - speed * a) ** 2 + y * y) / (2 * s2))

        t = x / speed
        w = math.sqrt(d * t + cfg.initial_radius**2) / speed
        edges = sorted({0.0, max(0.0, t - 20 * w), max(0.0, t - 5 * w), t, t + 5 * w, t + 20 * w})
        edges.append(cfg.max_age_s)
        return cfg.release_rate * sum(
            quad(integrand, a, b, epsabs=0.0, epsrel=1e-11, limit=200)[0]
            for a, b in zip(edges[:-1], edges[1:], strict=True)
        )

    for x in (2.0, 5.0, 20.0):
        s = math.sqrt(_sigma2(cfg, x, speed))
        pts = np.array([[x, 0.0], [x, s], [x, 2.0 * s]])
        exact = filament_mean_concentration(pts, cfg, speed, 0.0)
        numeric = np.array([age_integral(x, y) for y in pts[:, 1]])
        np.testing.assert_allclose(exact, numeric, rtol=1e-6)
        design = gaussian_plume(pts, cfg, speed, 0.0)
        assert design[0] == pytest.approx(exact[0], rel=1e-9)  # exact on the centreline
        x_virtual = x + speed * cfg.initial_radius**2 / d
        predicted = -3.0 * d / (8.0 * speed * x_virtual)  # leading off-axis error at y = sy
        assert exact[1] / design[1] - 1.0 == pytest.approx(predicted, rel=0.3, abs=1e-3)


# ---------------------------------------------- 2. spread independent of dt


def _normalised_spread(dt: float, seed: int) -> np.ndarray:
    """Variance / (2 K age) per axis (along, cross, up) of filaments aged 2-4 s."""
    cfg = PlumeConfig(filaments_per_second=1000.0, max_age_s=4.0, diffusivity=0.1, growth_rate=0.0)
    wind = np.array([0.8, 0.6])
    rng = np.random.default_rng(seed)
    state = initial_plume(cfg)
    for _ in range(round(4.0 / dt)):
        state = step_plume(state, cfg, wind, dt, rng)
    sel = state.active & (state.ages >= 2.0)
    age = state.ages[sel]
    rel = state.positions[sel] - np.array([*cfg.source, cfg.source_height])
    rel[:, :2] -= age[:, None] * wind
    e_x, e_y = _frame(math.atan2(wind[1], wind[0]))
    comps = np.stack([rel[:, :2] @ e_x, rel[:, :2] @ e_y, rel[:, 2]])
    return np.mean(comps**2 / (2.0 * cfg.diffusivity * age), axis=1)


def test_spread_depends_on_age_not_on_dt() -> None:
    # ~2000 filaments per axis: standard error of each normalised variance 3 %;
    # crosswind and vertical pooled: 2.2 %, their ratio across dt 3.2 %.
    fine, coarse = _normalised_spread(0.01, seed=1), _normalised_spread(0.2, seed=2)
    for v in (fine, coarse):
        assert np.all(np.abs(v - 1.0) < 0.15), v
        assert np.mean(v[1:]) == pytest.approx(1.0, abs=0.10)
    assert np.mean(fine[1:]) / np.mean(coarse[1:]) == pytest.approx(1.0, abs=0.12)


def test_filaments_released_inside_a_step_get_their_sub_step_age() -> None:
    cfg = PlumeConfig(filaments_per_second=4.0, max_age_s=10.0, diffusivity=0.0)
    wind = np.array([2.0, 0.0])
    state = step_plume(initial_plume(cfg), cfg, wind, 1.0, np.random.default_rng(0))
    ages = np.sort(state.ages[state.active])
    np.testing.assert_allclose(ages, [0.0, 0.25, 0.5, 0.75], atol=1e-12)
    live = state.positions[state.active]
    np.testing.assert_allclose(np.sort(live[:, 0]), 2.0 * ages, atol=1e-12)


# ------------------------------------------------------------------ 3. seeding


def _seeded_run(seed: int):
    wcfg = WindConfig(meander=True)
    cfg = PlumeConfig(filaments_per_second=20.0, max_age_s=5.0)
    rng = np.random.default_rng(seed)
    w, p = initial_wind(wcfg), initial_plume(cfg)
    for _ in range(200):
        w = step_wind(w, wcfg, 0.1, rng)
        p = step_plume(p, cfg, wind_velocity(w, wcfg), 0.1, rng)
    c = concentration(p, cfg, np.array([[3.0, 0.0], [6.0, 0.5]]))
    return w, p, sense(c, wind_velocity(w, wcfg), SensorConfig(), rng)


def test_same_seed_gives_identical_states_and_different_seeds_differ() -> None:
    w1, p1, r1 = _seeded_run(7)
    w2, p2, r2 = _seeded_run(7)
    assert w1.direction == w2.direction
    np.testing.assert_array_equal(w1.gust, w2.gust)
    for name in ("positions", "ages", "active"):
        np.testing.assert_array_equal(getattr(p1, name), getattr(p2, name))
    assert (p1.next_slot, p1.release_debt, p1.time) == (p2.next_slot, p2.release_debt, p2.time)
    for a, b in zip(r1, r2, strict=True):
        np.testing.assert_array_equal(a, b)

    w3, p3, _ = _seeded_run(8)
    assert w3.direction != w1.direction
    assert not np.array_equal(p3.positions[p3.active], p1.positions[p1.active])


# -------------------------------------------------------------- 4. wind meander


def _direction_series(wcfg: WindConfig, dt: float, n: int, seed: int, **kw):
    rng = np.random.default_rng(seed)
    state = initial_wind(wcfg)
    dirs, gusts = np.empty(n), np.empty((n, 2))
    for k in range(n):
        state = step_wind(state, wcfg, dt, rng, **kw)
        dirs[k], gusts[k] = state.direction, state.gust
    return dirs, gusts


def test_meander_stays_near_the_mean_with_bounded_turn_rate() -> None:
    wcfg = WindConfig(
        direction_deg=40.0, meander_std_deg=10.0, meander_tau_s=1.0, gust_std=0.2, gust_tau_s=0.5
    )
    dt = 0.1
    dirs, gusts = _direction_series(wcfg, dt, 20_000, seed=3)  # 2000 correlation times
    dev = dirs - math.radians(wcfg.direction_deg)
    std = math.radians(wcfg.meander_std_deg)
    # standard error of the sample std over 2000 correlation times: ~2 %
    assert np.std(dev[100:]) == pytest.approx(std, rel=0.10)
    assert np.max(np.abs(dev)) < 5.0 * std
    rate = np.abs(np.diff(np.concatenate([[math.radians(wcfg.direction_deg)], dirs]))) / dt
    assert rate.max() <= 2.0 + 1e-12
    assert np.std(gusts[100:], axis=0) == pytest.approx([0.2, 0.2], rel=0.10)
    assert np.abs(np.mean(gusts, axis=0)).max() < 0.03


def test_meander_is_exact_ou_for_a_step_longer_than_tau() -> None:
    # dt = 2 tau: an Euler step would have lag-1 correlation 1 - dt/tau = -1; the
    # exact one exp(-2) = 0.135 (standard error 0.014 over 5000 steps).
    wcfg = WindConfig(meander_std_deg=10.0, meander_tau_s=1.0, gust_std=0.2, gust_tau_s=1.0)
    dirs, gusts = _direction_series(wcfg, 2.0, 5000, seed=4)
    dev = dirs - math.radians(wcfg.direction_deg)
    assert np.std(dev) == pytest.approx(math.radians(10.0), rel=0.06)
    assert np.corrcoef(dev[:-1], dev[1:])[0, 1] == pytest.approx(math.exp(-2.0), abs=0.06)
    assert np.corrcoef(gusts[:-1, 0], gusts[1:, 0])[0, 1] == pytest.approx(math.exp(-2.0), abs=0.06)


def test_turn_rate_clip_binds_at_small_steps() -> None:
    # OU increments ~ sqrt(dt): at dt = 0.01 s the unclipped rate is ~2.5 rad/s rms.
    wcfg = WindConfig(meander_std_deg=10.0, meander_tau_s=1.0)
    dt, omega_max = 0.01, 0.5
    dirs, _ = _direction_series(wcfg, dt, 3000, seed=5, omega_max=omega_max)
    rate = np.abs(np.diff(dirs)) / dt
    assert rate.max() <= omega_max * (1 + 1e-9)
    assert np.mean(rate > 0.999 * omega_max) > 0.5


def test_meander_off_fixes_direction_and_zeroes_gust() -> None:
    wcfg = WindConfig(meander=False, direction_deg=-70.0, speed=0.7, gust_std=0.5)
    rng = np.random.default_rng(0)
    state = initial_wind(wcfg)
    for _ in range(50):
        state = step_wind(state, wcfg, 0.1, rng)
    assert state.direction == math.radians(-70.0)
    np.testing.assert_array_equal(state.gust, [0.0, 0.0])
    v = wind_velocity(state, wcfg)
    heading = math.radians(-70.0)
    np.testing.assert_allclose(v, 0.7 * np.array([math.cos(heading), math.sin(heading)]))
    field = wind_at(state, wcfg, np.zeros((3, 2)))
    assert field.shape == (3, 2)
    np.testing.assert_array_equal(field, np.tile(v, (3, 1)))


def test_step_wind_rejects_bad_step_and_rate() -> None:
    wcfg = WindConfig()
    rng = np.random.default_rng(0)
    with pytest.raises(ConfigError, match="dt"):
        step_wind(initial_wind(wcfg), wcfg, 0.0, rng)
    with pytest.raises(ConfigError, match="omega_max"):
        step_wind(initial_wind(wcfg), wcfg, 0.1, rng, omega_max=-1.0)


# -------------------------------------------------------------------- 5. sensor


def test_sensor_without_noise_reads_truth_and_thresholds_strictly() -> None:
    cfg = SensorConfig(
        threshold=0.5, additive_noise_std=0.0, multiplicative_noise_std=0.0, wind_noise_std=0.0
    )
    c = np.array([0.0, 0.2, 0.5, 0.7, 3.0])
    reading, detected, wind = sense(c, np.array([0.3, -0.4]), cfg, np.random.default_rng(0))
    np.testing.assert_array_equal(reading, c)
    np.testing.assert_array_equal(detected, [False, False, False, True, True])
    np.testing.assert_array_equal(wind, np.tile([0.3, -0.4], (5, 1)))


def test_sensor_noise_statistics_and_non_negative_reading() -> None:
    cfg = SensorConfig(
        threshold=0.0, additive_noise_std=0.01, multiplicative_noise_std=0.1, wind_noise_std=0.05
    )
    rng = np.random.default_rng(9)
    n = 20_000
    reading, _, wind = sense(np.ones(n), np.tile([1.0, 0.0], (n, 1)), cfg, rng)
    assert np.mean(reading) == pytest.approx(1.0, abs=0.005)
    assert np.std(reading) == pytest.approx(math.hypot(0.1, 0.01), rel=0.05)
    assert np.std(wind - [1.0, 0.0], axis=0) == pytest.approx([0.05, 0.05], rel=0.05)
    zero_reading, zero_detected, _ = sense(np.zeros(n), np.zeros(2), cfg, rng)
    assert zero_reading.min() == 0.0
    assert 0.45 < np.mean(zero_reading == 0.0) < 0.55  # additive noise clipped at 0
    np.testing.assert_array_equal(zero_detected, zero_reading > 0.0)
    with pytest.raises(ValueError, match="true_wind"):
        sense(np.zeros(3), np.zeros((2, 2)), cfg, rng)


# --------------------------------------------- 6. retirement and the ring buffer


@pytest.mark.parametrize(("rate", "max_age", "dt"), [(7.3, 3.3, 0.07), (3.0, 2.0, 0.1)])
def test_filaments_retire_at_max_age_and_none_is_ever_lost(
    rate: float, max_age: float, dt: float
) -> None:
    cfg = PlumeConfig(filaments_per_second=rate, max_age_s=max_age, diffusivity=0.0)
    state = initial_plume(cfg)
    assert state.capacity == plume_capacity(cfg) == math.ceil(rate * max_age) + 2
    rng = np.random.default_rng(0)
    for _ in range(round(8 * max_age / dt)):  # eight buffer turnovers
        state = step_plume(state, cfg, np.array([1.0, 0.0]), dt, rng)
        # The n-th filament is released at n / rate: every one younger than
        # max_age must be live with exactly its age, and no other. An age within
        # rounding of 0 or max_age may go either way.
        t, eps = state.time, 1e-9
        n = np.arange(1, math.floor(rate * t) + 2)
        cand = t - n / rate
        allowed = cand[(cand >= -eps) & (cand <= max_age + eps)]
        sure = cand[(cand > eps) & (cand < max_age - eps)]
        got = state.ages[state.active]
        assert np.all(got <= max_age)
        assert all(np.any(np.abs(got - a) < eps) for a in sure), f"a filament lost at t={t}"
        assert all(np.any(np.abs(allowed - a) < eps) for a in got), f"a wrong age at t={t}"
        assert np.all(np.diff(np.sort(got)) > 0.5 / rate)  # no filament twice
        assert np.all(np.isinf(state.ages[~state.active]))


def test_step_longer_than_max_age_keeps_only_young_filaments() -> None:
    cfg = PlumeConfig(filaments_per_second=10.0, max_age_s=3.0, diffusivity=0.0)
    state = step_plume(
        initial_plume(cfg), cfg, np.array([1.0, 0.0]), 50.0, np.random.default_rng(0)
    )
    ages = np.sort(state.ages[state.active])
    np.testing.assert_allclose(ages, np.arange(31) * 0.1, atol=1e-9)
    assert state.release_debt == pytest.approx(0.0, abs=1e-9)


def test_step_rejects_a_state_too_small_for_the_config() -> None:
    small = initial_plume(PlumeConfig(filaments_per_second=1.0, max_age_s=10.0))
    cfg = PlumeConfig(filaments_per_second=10.0, max_age_s=10.0)
    with pytest.raises(ConfigError, match="capacity"):
        step_plume(small, cfg, np.zeros(2), 0.1, np.random.default_rng(0))
    with pytest.raises(ConfigError, match="dt"):
        step_plume(initial_plume(cfg), cfg, np.zeros(2), -0.1, np.random.default_rng(0))


# ---------------------------------------------------- concentration and purity


def test_concentration_matches_direct_sum_at_any_chunking_and_height() -> None:
    cfg = PlumeConfig(
        source=[10.0, -4.0], source_height=2.0, filaments_per_second=20.0, max_age_s=6.0
    )
    rng = np.random.default_rng(11)
    state = initial_plume(cfg)
    wind = np.array([0.6, 0.8])
    points = np.array(cfg.source) + rng.uniform(-2.0, 6.0, (37, 2))
    for n_steps in (8, 200):  # a young plume (gathered path) and a full one (dense path)
        for _ in range(n_steps):
            state = step_plume(state, cfg, wind, 0.1, rng)
        for height in (None, 1.0, 3.5):
            z = cfg.source_height if height is None else height
            ref = _brute_concentration(state, cfg, points, z)
            for chunk in (1, 7, 100, 1 << 17):
                got = concentration(state, cfg, points, height, chunk_elements=chunk)
                np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-14)
    assert ref.max() > 0.01  # the points do see the plume


def test_concentration_of_an_empty_plume_is_zero_and_shapes_are_checked() -> None:
    cfg = PlumeConfig()
    empty = initial_plume(cfg)
    np.testing.assert_array_equal(concentration(empty, cfg, np.zeros((4, 2))), np.zeros(4))
    with pytest.raises(ValueError, match="points"):
        concentration(empty, cfg, np.zeros((4, 3)))


def test_step_is_pure_and_state_arrays_are_read_only() -> None:
    cfg = PlumeConfig(filaments_per_second=10.0, max_age_s=2.0)
    state = initial_plume(cfg)
    for _ in range(30):
        state = step_plume(state, cfg, np.array([1.0, 0.0]), 0.1, np.random.default_rng(1))
    before = (state.positions.copy(), state.ages.copy(), state.active.copy())
    after = step_plume(state, cfg, np.array([1.0, 0.0]), 0.1, np.random.default_rng(2))
    for old, kept in zip(before, (state.positions, state.ages, state.active), strict=True):
        np.testing.assert_array_equal(old, kept)
    assert after.time == pytest.approx(state.time + 0.1)
    with pytest.raises(ValueError, match="read-only"):
        after.positions[0, 0] = 1.0
    np.testing.assert_allclose(
        filament_radius_sq(np.array([0.0, 10.0]), cfg),
        [cfg.initial_radius**2, cfg.initial_radius**2 + 10.0 * cfg.growth_rate],
    )


def test_all_is_complete() -> None:
    public = {
        n
        for n, v in vars(plume).items()
        if not n.startswith("_") and getattr(v, "__module__", None) == plume.__name__
    }
    assert public <= set(plume.__all__)
    assert all(hasattr(plume, n) for n in plume.__all__)
