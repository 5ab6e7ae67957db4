"""Unit tests of swarm.sim.plume_engine: the plume server's environment is the batch
simulator's, step for step, for one seed; its grid, skipping and snapshots."""

from __future__ import annotations

import math

import numpy as np
import pytest

from swarm.app.scenarios import load_scenario
from swarm.core import plume
from swarm.sim.plume_engine import PlumeEngine
from swarm.sim.simulator import random_streams, simulate, timing_of


def _engine_after_simulate(sc) -> PlumeEngine:
    """An engine stepped as often as ``simulate(sc)`` steps the plume: its warm-up, then
    one step at every plume_every-th physics step k = 0, ..., steps."""
    tm = timing_of(sc)
    engine = PlumeEngine(sc)
    engine.warm_up()
    n = tm.steps // tm.plume_every + 1
    assert engine.advance_to(n * engine.dt) == (n, 0)
    return engine


def _same_plume(a: plume.PlumeState, b: plume.PlumeState, sc) -> None:
    assert a.n_active == b.n_active > 100
    np.testing.assert_array_equal(a.active, b.active)
    np.testing.assert_array_equal(a.positions[a.active], b.positions[b.active])
    # A filament's size is its radius, a function of its age.
    np.testing.assert_array_equal(plume.filament_radius_sq(a.ages[a.active], sc.plume),
                                  plume.filament_radius_sq(b.ages[b.active], sc.plume))
    assert (a.next_slot, a.release_debt, a.time) == (b.next_slot, b.release_debt, b.time)


@pytest.mark.parametrize(("name", "seed", "duration_s"), [
    ("plume-consensus", 7, 0.01),
    ("plume-consensus", 7, 1.5),
    ("plume-formation", 12, 3.0),
])
def test_engine_and_simulate_make_the_same_filaments_for_a_seed(name, seed, duration_s):
    sc = load_scenario(name, seed=seed, duration_s=duration_s)
    result = simulate(sc)
    engine = _engine_after_simulate(sc)
    snap = engine.snapshot()
    assert result.final_plume is not None
    _same_plume(snap.plume, result.final_plume, sc)
    np.testing.assert_array_equal(engine.filaments(10**9), result.final_filaments)
    assert float(snap.wind.direction) == result.wind_direction


def test_another_seed_makes_other_filaments():
    # The check above can fail: a different seed moves the filaments (all but those
    # released at the source at the very end of the last step).
    sc = load_scenario("plume-consensus", seed=7, duration_s=1.0)
    other = simulate(load_scenario("plume-consensus", seed=8, duration_s=1.0)).final_plume
    mine = _engine_after_simulate(sc).snapshot().plume
    assert other is not None
    live = mine.active & other.active
    assert live.sum() > 100
    same = np.all(mine.positions[live] == other.positions[live], axis=1)
    assert same.mean() < 0.01


def test_readings_draw_from_the_simulators_sensor_stream():
    sc = load_scenario("plume-consensus", seed=5)
    engine = PlumeEngine(sc)
    engine.warm_up()
    points = np.array([[5.0, 0.0], [10.0, 1.0], [-30.0, 0.0]])
    reading, detected, wind = engine.sense(points)
    snap = engine.snapshot()
    sensor_rng = random_streams(sc.seed)[2]
    expect = plume.sense(plume.concentration(snap.plume, sc.plume, points),
                         plume.wind_at(snap.wind, sc.wind, points), sc.sensor, sensor_rng)
    for got, want in zip((reading, detected, wind), expect, strict=True):
        np.testing.assert_array_equal(got, want)


def test_advance_to_steps_on_the_grid_and_renews_a_plume_far_behind():
    sc = load_scenario("plume-consensus")
    engine = PlumeEngine(sc)
    assert engine.dt == timing_of(sc).plume_dt
    assert engine.warm_up() == round(sc.plume.warmup_s / engine.dt)
    assert engine.time == 0.0
    assert engine.advance_to(0.35) == (3, 0)  # steps at 0.1, 0.2, 0.3; not 0.4
    assert engine.advance_to(0.35) == (0, 0)
    assert engine.time == pytest.approx(0.3)
    far = 10_000.0
    taken, skipped = engine.advance_to(far)
    assert taken == engine.renewal_steps
    assert taken + skipped == math.floor(far / engine.dt + 1e-9) - 3
    assert engine.time == pytest.approx(far)
    # A renewed plume is a grown one: its filaments span max_age_s of releases.
    assert engine.n_filaments() > 0.9 * sc.plume.filaments_per_second * sc.plume.max_age_s


def test_a_snapshot_does_not_change_when_the_engine_steps():
    sc = load_scenario("plume-consensus")
    engine = PlumeEngine(sc)
    engine.warm_up()
    before = engine.snapshot()
    positions = before.plume.positions.copy()
    engine.advance_to(1.0)
    after = engine.snapshot()
    assert (before.steps, after.steps) == (0, 10)
    np.testing.assert_array_equal(before.plume.positions, positions)
    assert not np.array_equal(after.plume.positions, positions)
    assert after.time == pytest.approx(1.0) and before.time == 0.0
