"""The source estimate's core (swarm.policy.estimate): a posterior that finds a source it
is shown, a credible radius that holds it, agreement over the graph, both shells alike."""

from __future__ import annotations

import math

import numpy as np
import pytest

from swarm.core.methods import EstimateParams, InfotaxisParams
from swarm.core.metrics import estimate_summary, swarm_estimates
from swarm.policy.estimate import (
    Declared,
    EstimateHeard,
    declare,
    ellipse_axes,
    estimate_initial,
    estimate_step,
    log_detection_likelihood,
)

MODEL = InfotaxisParams()
WIND = np.array([1.0, 0.0])  # toward +north
DT = 0.25


def _draw(rng, sensor, source, log_rate=0.0):
    """A binary reading at sensor (2,) drawn from the model itself for a source (2,)."""
    hit, _ = log_detection_likelihood(MODEL, WIND[None], sensor[None, None], source[None, None],
                                      np.array([[log_rate]]), DT)
    return bool(rng.random() < math.exp(hit[0, 0, 0]))


def _path(source, k, approach=100, ring=1.0):
    """Where the agent is at sensing instant k: 25 m downwind, then upwind along the
    plume zigzagging 3 m crosswind for `approach` instants, then circling the source."""
    if k < approach:
        return source + np.array([25.0 * (1.0 - k / approach), 3.0 * math.sin(k / 4.0)])
    angle = 2.0 * math.pi * (k - approach) / 40.0
    return source + ring * np.array([math.cos(angle), math.sin(angle)])


def _fly(params, source, seed, steps=240):
    """One agent flying `_path`, a reading per sensing instant drawn from the model: its
    estimate at the end."""
    rng = np.random.default_rng(seed)
    state = estimate_initial(np.array([0]), params, seed)
    for k in range(steps):
        x = _path(source, k)
        det = _draw(rng, x, source)
        state = estimate_step(state, params, MODEL, k * DT, x[None], np.array([det]),
                              WIND[None], DT, EstimateHeard.nobody(1))
    return state


def test_the_posterior_finds_a_source_drawn_from_its_own_model():
    source = np.array([12.0, -7.0])
    params = EstimateParams(update_hz=4.0)
    state = _fly(params, source, seed=3)
    error = float(np.linalg.norm(state.mean[0] - source))
    assert error < 0.5, (error, state.radius[0])
    assert state.radius[0] < 3.0
    assert state.resamples[0] > 0


def test_the_credible_radius_holds_the_source_in_most_runs():
    params = EstimateParams(update_hz=4.0)
    source = np.array([0.0, 0.0])
    runs = [_fly(params, source, seed=s, steps=200) for s in range(12)]
    covered = [float(np.linalg.norm(r.mean[0] - source)) <= r.radius[0] for r in runs]
    assert sum(covered) >= 10, covered


def test_readings_are_weighed_only_at_the_update_rate():
    params = EstimateParams(update_hz=1.0)  # every 4th sensing instant at 4 Hz
    state = estimate_initial(np.array([0]), params, 0)
    weights = []
    for k in range(8):
        state = estimate_step(state, params, MODEL, k * DT, np.array([[5.0, 0.0]]),
                              np.array([True]), WIND[None], DT, EstimateHeard.nobody(1))
        weights.append(np.concatenate([state.log_weight.ravel(), state.particles.ravel()]))
    changed = [not np.array_equal(a, b) for a, b in zip(weights, weights[1:], strict=False)]
    assert changed == [False, False, False, True, False, False, False]


def test_one_agent_alone_steps_as_its_row_in_a_batch():
    """Each agent draws from its own generator: the agent process (N = 1) and the batch
    simulator (N = 3) give agent 1 the same particles for the same readings."""
    params = EstimateParams(particles=300, update_hz=4.0, resample_below=0.9)
    batch = estimate_initial(np.arange(3), params, seed=11)
    alone = estimate_initial(np.array([1]), params, seed=11)
    rng = np.random.default_rng(0)
    for k in range(30):
        x = rng.normal(0.0, 3.0, (3, 2))
        det = rng.random(3) < 0.5
        batch = estimate_step(batch, params, MODEL, k * DT, x, det, np.tile(WIND, (3, 1)), DT,
                              EstimateHeard.nobody(3))
        alone = estimate_step(alone, params, MODEL, k * DT, x[1:2], det[1:2], WIND[None], DT,
                              EstimateHeard.nobody(1))
    assert batch.resamples[1] > 0
    np.testing.assert_allclose(alone.particles[0], batch.particles[1], rtol=0, atol=1e-9)
    np.testing.assert_allclose(alone.mean[0], batch.mean[1], rtol=0, atol=1e-9)


def _declared(points, radii, origins, stamps):
    n = len(radii)
    return Declared(np.array(points, float), np.zeros((n, 3)), np.array(radii, float),
                    np.array(origins, int), np.array(stamps, float))


def test_an_agent_declares_the_least_radius_it_hears_while_fresh():
    own = _declared([[0.0, 0.0]], [5.0], [0], [10.0])
    heard = Declared(np.array([[[1.0, 1.0], [2.0, 2.0], [3.0, 3.0]]]), np.zeros((1, 3, 3)),
                     np.array([[4.0, 1.0, 0.5]]), np.array([[1, 2, 3]]),
                     np.array([[10.0, 9.0, 2.0]]))
    mask = np.array([[True, True, True]])
    out = declare(own, heard, mask, t=10.0, max_age_s=5.0)
    # The 0.5 m one is 8 s old: it no longer counts; the 1.0 m one (1 s old) does.
    assert out.origin[0] == 2 and out.radius[0] == 1.0
    assert np.array_equal(out.point[0], [2.0, 2.0])
    out = declare(own, heard, np.array([[True, False, True]]), t=10.0, max_age_s=5.0)
    assert out.origin[0] == 1  # a silent neighbour's estimate is not heard
    out = declare(own, heard, np.zeros((1, 3), bool), t=10.0, max_age_s=5.0)
    assert out.origin[0] == 0 and out.radius[0] == 5.0


def test_heard_readings_count_once_and_sharpen_the_posterior():
    """A neighbour's reading heard at two updates from the same place counts once; a
    swarm hearing three readings a step knows more than an agent alone."""
    params = EstimateParams(update_hz=4.0, particles=800)
    source = np.array([0.0, 0.0])
    rng = np.random.default_rng(5)

    def run(hearing: bool, seed: int) -> float:
        state = estimate_initial(np.array([0]), params, seed)
        for k in range(200):
            x = _path(source, k)
            others = np.array([_path(source, k + lag) + shift for lag, shift in
                               ((7, [0.0, 1.0]), (13, [0.0, -1.0]), (29, [1.0, 0.0]))])
            det = np.array([_draw(rng, p, source) for p in others])
            heard = EstimateHeard(np.full((1, 3), hearing), np.array([[1, 2, 3]]),
                                  others[None], det[None], Declared.none((1, 3)))
            state = estimate_step(state, params, MODEL, k * DT, x[None],
                                  np.array([_draw(rng, x, source)]), WIND[None], DT, heard)
        return float(state.radius[0])

    together = [run(True, seed) for seed in range(3)]
    alone = [run(False, seed) for seed in range(3)]
    assert sum(together) < sum(alone), (together, alone)
    # The same heard reading twice in a row is skipped the second time.
    state = estimate_initial(np.array([0]), params, 1)
    same = EstimateHeard(np.ones((1, 1), bool), np.array([[2]]), np.array([[[3.0, 0.0]]]),
                         np.array([[True]]), Declared.none((1, 1)))
    state = estimate_step(state, params, MODEL, 0.0, np.zeros((1, 2)), np.array([False]),
                          WIND[None], DT, same)
    before = state.log_weight.copy()
    state = estimate_step(state, params, MODEL, DT, np.zeros((1, 2)), np.array([False]),
                          WIND[None], DT, same)
    alone = estimate_initial(np.array([0]), params, 1)
    alone = estimate_step(alone, params, MODEL, 0.0, np.zeros((1, 2)), np.array([False]),
                          WIND[None], DT, same)
    alone = estimate_step(alone, params, MODEL, DT, np.zeros((1, 2)), np.array([False]),
                          WIND[None], DT, EstimateHeard.nobody(1))
    assert state.resamples[0] == alone.resamples[0]
    np.testing.assert_allclose(state.log_weight, alone.log_weight)
    np.testing.assert_allclose(state.particles, alone.particles)
    assert not np.array_equal(before, state.log_weight) or state.resamples[0] > 0


def test_ellipse_axes_of_a_covariance():
    major, minor, heading = ellipse_axes(np.array([4.0, 0.0, 1.0]), 0.95)
    scale = math.sqrt(-2.0 * math.log(0.05))
    assert major == pytest.approx(2.0 * scale) and minor == pytest.approx(1.0 * scale)
    assert abs(math.sin(heading)) < 1e-12  # along north
    _, _, heading = ellipse_axes(np.array([1.0, 0.0, 9.0]), 0.95)
    assert abs(math.cos(heading)) < 1e-12  # along east


def test_the_swarm_estimate_is_the_least_radius_and_its_settle_time():
    times = np.arange(5.0)
    est = np.zeros((5, 2, 2))
    est[:, 0] = [[5.0, 0.0], [3.0, 0.0], [0.5, 0.0], [2.0, 0.0], [0.2, 0.0]]
    est[:, 1] = [[9.0, 0.0]] * 5
    radius = np.array([[3.0, 1.0], [2.0, 9.0], [1.0, 9.0], [0.5, 9.0], [0.4, 9.0]])
    points, radii = swarm_estimates(est, radius)
    assert np.array_equal(points[:, 0], [9.0, 3.0, 0.5, 2.0, 0.2])
    out = estimate_summary(times, est, radius, np.zeros(2))
    assert out["estimate_error_m"] == pytest.approx(0.2)
    assert out["estimate_covers"] is True and out["credible_radius_m"] == pytest.approx(0.4)
    assert out["estimate_time_s"] == 4.0  # 2.0 m off at t = 3
    # An agent that failed does not speak for the swarm.
    points, _ = swarm_estimates(est, radius, alive=np.array([True, False]))
    assert points[0, 0] == 5.0
    none = estimate_summary(times, est, np.full((5, 2), np.inf), np.zeros(2))
    assert none["source_estimate"] is None and none["estimate_time_s"] is None


def test_bad_estimate_parameters_are_refused_by_name():
    with pytest.raises(ValueError, match="rate_range"):
        EstimateParams(rate_range=(2.0, 1.0))
    with pytest.raises(ValueError, match="particles"):
        EstimateParams(particles=3)


def test_an_origins_older_estimate_echoed_back_does_not_beat_its_newer_one():
    """Agent 0's own estimate now is 2 m wide; a 0.5 m one of its own, 3 s old, comes
    back through a neighbour: the newer counts. So does agent 2's newer, wider one."""
    own = _declared([[0.0, 0.0]], [2.0], [0], [10.0])
    heard = Declared(np.array([[[1.0, 1.0], [2.0, 2.0], [3.0, 3.0]]]), np.zeros((1, 3, 3)),
                     np.array([[0.5, 1.5, 0.8]]), np.array([[0, 2, 2]]),
                     np.array([[7.0, 9.5, 8.0]]))
    out = declare(own, heard, np.ones((1, 3), bool), t=10.0, max_age_s=5.0)
    assert out.origin[0] == 2 and out.radius[0] == 1.5 and out.stamp[0] == 9.5
