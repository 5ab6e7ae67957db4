"""The plume and wind of one real-time run, stepped on a sim-time grid (pure).

The plume server's environment, with the batch simulator's rules: the step is
``simulator.step_environment`` with the simulator's plume step
(``timing_of(scenario).plume_dt``), the generators are ``simulator.random_streams``
(wind, plume, sensor; the planning stream is not used), and the warm-up is
``simulator.warmup_steps``. So one seed gives the same wind and filaments here
and in ``simulate``, step for step; only when a reading is taken (and so the
sensor noise drawn) depends on the real-time schedule.

No I/O and no clock: ``advance_to`` is told the sim time. One thread steps
(the server's loop); any thread may read: the state is one immutable snapshot
replaced by a single assignment, so a reader never sees a wind of one step
with the plume of another and never waits for a step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from swarm.core import plume
from swarm.core.config import Scenario
from swarm.sim.simulator import random_streams, step_environment, timing_of, warmup_steps


@dataclass(frozen=True)
class EnvironmentSnapshot:
    """The environment at one grid time: wind, plume, and steps since sim t = 0.

    steps is an int, so the grid never drifts; ``time`` = steps * dt, sim s.
    """

    wind: plume.WindState
    plume: plume.PlumeState
    steps: int
    dt: float

    @property
    def time(self) -> float:
        """Sim time, s, of this state (0 right after warm-up)."""
        return self.steps * self.dt


class PlumeEngine:
    """The plume and wind of one run on the grid of the simulator's plume step, ``dt`` s."""

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        self.dt = timing_of(scenario).plume_dt
        self._wind_rng, self._plume_rng, self.sensor_rng, _ = random_streams(scenario.seed)
        self._now = EnvironmentSnapshot(
            plume.initial_wind(scenario.wind), plume.initial_plume(scenario.plume), 0, self.dt)

    def _step(self, counted: bool) -> None:
        now = self._now
        wind, state = step_environment(now.wind, now.plume, self.scenario, self.dt,
                                       self._wind_rng, self._plume_rng)
        self._now = EnvironmentSnapshot(wind, state, now.steps + int(counted), self.dt)

    def warm_up(self) -> int:
        """Develop the plume for plume.warmup_s before sim t = 0; returns the steps taken."""
        n = warmup_steps(self.scenario, self.dt)
        for _ in range(n):
            self._step(counted=False)
        return n

    @property
    def time(self) -> float:
        """Sim time, s, of the current state (0 right after warm-up)."""
        return self._now.time

    @property
    def renewal_steps(self) -> int:
        """Steps after which no filament of the current state is left (max_age_s + 1 step)."""
        return math.ceil(self.scenario.plume.max_age_s / self.dt) + 1

    def advance_to(self, sim_t: float) -> tuple[int, int]:
        """Step until the next step would pass sim_t (s); returns (steps taken, skipped).

        Steps are skipped only when the plume is more than ``renewal_steps`` behind
        (e.g. a server joining a launch long after its epoch): stepping the last
        ``renewal_steps`` retires every older filament, so the result is
        statistically the same plume at a bounded cost.
        """
        target = math.floor(sim_t / self.dt + 1e-9)
        now = self._now
        skipped = max(0, target - now.steps - self.renewal_steps)
        if skipped:
            self._now = EnvironmentSnapshot(now.wind, now.plume, now.steps + skipped, self.dt)
        taken = 0
        while self._now.steps < target:
            self._step(counted=True)
            taken += 1
        return taken, skipped

    def snapshot(self) -> EnvironmentSnapshot:
        """The current state: wind, plume and sim time consistent with each other."""
        return self._now

    def true_concentration(self, points: np.ndarray) -> np.ndarray:
        """True concentration at points (P, 2) m -> (P,) mass/m^3 (no sensor model)."""
        state = self._now.plume
        return plume.concentration(state, self.scenario.plume, np.asarray(points, float))

    def sense(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Sensor model at points (P, 2) m -> (reading (P,), detected (P,), wind (P, 2) m/s).

        Draws from ``sensor_rng``: call from one thread only (the server's loop).
        """
        now, sc = self._now, self.scenario
        pts = np.asarray(points, float)
        true_c = plume.concentration(now.plume, sc.plume, pts)
        true_w = plume.wind_at(now.wind, sc.wind, pts)
        return plume.sense(true_c, true_w, sc.sensor, self.sensor_rng)

    def filaments(self, cap: int) -> np.ndarray:
        """(F, 2) m, centres of the live filaments, evenly subsampled to at most cap."""
        state = self._now.plume
        centres = state.positions[state.active, :2]
        if centres.shape[0] > cap:
            idx = np.linspace(0, centres.shape[0] - 1, cap).round().astype(int)
            centres = centres[idx]
        return centres

    def n_filaments(self) -> int:
        """How many filaments are live."""
        return self._now.plume.n_active

    def wind_velocity(self) -> np.ndarray:
        """(2,) m/s, the true (uniform) wind of the current state."""
        return plume.wind_velocity(self._now.wind, self.scenario.wind)


__all__ = ["EnvironmentSnapshot", "PlumeEngine"]
