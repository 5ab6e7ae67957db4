"""The plume server's real-time loop, as an object the plume server process only wires.

``PlumeLoop`` runs a plume engine (``PlumeSource``: the plume server hands in
``swarm.sim.plume_engine.PlumeEngine``) against a clock and a transport. What
flows (docs/architecture.md, "Processes and data flow")::

    {swarm}/agent/*/state  --(latest position per agent)-->  plume server
    plume server  --SensorReading-->  {swarm}/agent/{id}/sensor   (rates.sensing_hz, sim)
    plume server  --PlumeTruth----->  {swarm}/plume/truth         (truth_hz, sim; evaluation)
    plume server  <--SampleRequest--  {swarm}/plume/sample        (queryable: true values)
    plume server  holds liveliness    {swarm}/alive/plume

Time: before sim t = 0 (an epoch in the future) the server only holds its
liveliness token: no readings, no truth, no queryable. From t = 0 on, each pass
(``step``) advances the plume to the clock's sim time, at the engine's grid (a
late pass catches up with several steps, so the plume's statistics do not depend
on how busy the host is), then serves what is due:

- sensing: at every tick t_k = k / rates.sensing_hz (sim s), each agent whose
  latest state is fresh (``transport.is_fresh`` with ``position_staleness_s``)
  gets one ``SensorReading`` stamped t_k, computed for all of them at once from
  the plume state at the latest step <= t_k. Ticks missed by a late pass are
  skipped (counted), not burst: readings at stale positions help nobody;
- truth: every 1 / truth_hz sim s, the filament centres (subsampled to
  ``max_filaments_published``, rounded to mm), the source and the wind;
- a status log line every ``status_interval_s`` wall s.

Threads: the transport's callbacks only store the latest position per agent
(``swarm.net.positions.AgentPositions``); the sample queryable reads the
engine's immutable snapshot, so the loop never waits for a large query.
Malformed messages are dropped and counted by the transport.
"""

from __future__ import annotations

import itertools
import logging
import math
import threading
import time
from collections.abc import Callable
from typing import Protocol

import numpy as np
from pydantic import Field, ValidationError

from swarm.core.config import Scenario
from swarm.core.configbase import FrozenConfig
from swarm.core.errors import MessageError
from swarm.net.messages import MAX_FILAMENTS, AgentState, PlumeTruth, SensorReading
from swarm.net.netconfig import NetworkConfig
from swarm.net.positions import AgentPositions
from swarm.net.transport import Transport

_log = logging.getLogger("swarm.plume")

SERVER_SENDER = 0
"""Sender id of every message the plume server writes."""

MAX_WAIT_S = 0.2
"""Longest single wait of ``run``, wall s: keeps it responsive to stop and signals."""

_FILAMENT_DECIMALS = 3
"""Filament centres in PlumeTruth are rounded to mm: halves the payload, loses nothing."""


class PlumeServerConfig(FrozenConfig):
    """Everything the plume server needs.

    scenario: built-in scenario name or TOML path (plume, wind, sensor, rates, seed).
    network: how to join the zenoh network; ``network.swarm`` is the key prefix.
    epoch: UNIX time, s, of sim t = 0 shared by the launch; None = when the server is
        ready (session open, plume warmed up).
    time_scale: sim seconds per wall second.
    truth_hz: PlumeTruth rate, sim Hz.
    seed: overrides the scenario's seed.
    max_filaments_published: cap on the filament centres in one PlumeTruth
        (evenly subsampled beyond it).
    position_staleness_s: an agent whose latest state stamp is more than this many
        sim s old gets no readings.
    status_interval_s: wall s between status log lines.
    """

    scenario: str = Field("plume-consensus", description="built-in scenario name (see `swarm "
                          "scenarios`) or a TOML file",
                          json_schema_extra={"env": "SCENARIO", "metavar": "NAME_OR_FILE"})
    epoch: float | None = Field(None, description="UNIX time of sim t = 0 shared by the launch "
                                "(default: when the server is ready); before it the server "
                                "only holds its liveliness token",
                                json_schema_extra={"env": "SWARM_EPOCH", "metavar": "UNIX_S"})
    time_scale: float = Field(1.0, gt=0.0, le=1000.0, description="sim seconds per wall second",
                              json_schema_extra={"env": "TIME_SCALE", "metavar": "X"})
    truth_hz: float = Field(1.0, gt=0.0, description="ground-truth publication rate, sim Hz")
    seed: int | None = Field(None, ge=0, description="override the scenario's seed (wind, "
                             "plume and sensor noise)")
    max_filaments_published: int = Field(
        MAX_FILAMENTS, ge=0, le=MAX_FILAMENTS, description="cap on the filament centres per "
        "truth message", json_schema_extra={"flag": "--max-filaments"})
    position_staleness_s: float = Field(
        2.0, gt=0.0, description="an agent whose latest state is older than this, sim s, "
        "gets no readings", json_schema_extra={"flag": "--position-staleness"})
    status_interval_s: float = Field(10.0, gt=0.0, description="wall s between status lines",
                                     json_schema_extra={"flag": "--status-interval"})
    network: NetworkConfig = NetworkConfig()


class PlumeSource(Protocol):
    """The environment the loop serves: ``swarm.sim.plume_engine.PlumeEngine`` (the
    runtime does not import the simulator's package, so the loop names only this)."""

    scenario: Scenario
    dt: float  # sim s, the plume's grid step

    @property
    def time(self) -> float:
        """Sim time, s, of the current state."""
        ...

    def advance_to(self, sim_t: float) -> tuple[int, int]:
        """Step to sim_t (s): (steps taken, steps skipped)."""
        ...

    def sense(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Sensor model at points (P, 2) m: (reading (P,), detected (P,), wind (P, 2) m/s)."""
        ...

    def true_concentration(self, points: np.ndarray) -> np.ndarray:
        """True concentration at points (P, 2) m -> (P,)."""
        ...

    def filaments(self, cap: int) -> np.ndarray:
        """(F, 2) m, live filament centres, at most cap."""
        ...

    def n_filaments(self) -> int: ...

    def wind_velocity(self) -> np.ndarray:
        """(2,) m/s, the true wind."""
        ...


class PlumeClock(Protocol):
    """The clock the loop runs on (``SimClock``, or a fake one in tests)."""

    def now(self) -> float:
        """Sim time, s (negative before the epoch)."""
        ...

    def wall_seconds(self, sim_seconds: float) -> float:
        """How many wall seconds a sim interval lasts."""
        ...


class Ticker:
    """Ticks k / hz on the sim-time axis (s); late ticks are skipped, not burst."""

    def __init__(self, hz: float) -> None:
        self.hz = hz
        self.k = 0

    @property
    def next_t(self) -> float:
        """Sim time, s, of the next tick."""
        return self.k / self.hz

    def due(self, now: float) -> tuple[float, int] | None:
        """(tick time s, ticks skipped) of the latest tick due at now, or None if none is."""
        if now < self.next_t:
            return None
        latest = max(self.k, math.floor(now * self.hz + 1e-9))
        skipped = latest - self.k
        self.k = latest + 1
        return latest / self.hz, skipped


class PlumeLoop:
    """The plume server's loop: one pass per ``step``, ``run`` until stopped.

    engine: warmed up (or not) by the caller; transport: open; clock: the launch's;
    wall_clock: () -> monotonic wall s, for the status interval and the admission of
    states. Counters: readings_sent, ticks_skipped (sensing ticks missed by a late
    pass), publish_failures (truths not published, e.g. too large).
    """

    def __init__(self, config: PlumeServerConfig, engine: PlumeSource, transport: Transport,
                 clock: PlumeClock, *,
                 wall_clock: Callable[[], float] = time.monotonic) -> None:
        self.config = config
        self.scenario: Scenario = engine.scenario
        self.engine = engine
        self.tr = transport
        self.clock = clock
        self._wall_clock = wall_clock
        self.positions = AgentPositions(config.position_staleness_s / config.time_scale,
                                        sim_clock=clock.now, wall_clock=wall_clock)
        self._sensing = Ticker(self.scenario.rates.sensing_hz)
        self._truth = Ticker(config.truth_hz)
        self._sensor_seq: dict[int, itertools.count[int]] = {}
        self._truth_seq = itertools.count()
        self._next_status = wall_clock() + config.status_interval_s
        self.serving = False
        self.readings_sent = 0
        self.ticks_skipped = 0
        self.publish_failures = 0

    # -- start-up ------------------------------------------------------------------------

    def listen(self) -> None:
        """Hold the plume's liveliness token and hear every agent's state."""
        self.tr.declare_alive_role("plume")
        self.tr.subscribe(self.tr.keys.all_states(), AgentState, self.positions.on_state)
        # Its clock against the launcher's beacon: a plume server on a host whose clock
        # is off says so (its readings would be stamped off by as much).
        self.tr.sim_clock = self.clock.now
        self.tr.on_clock_report = lambda line: _log.warning("plume server: clock: %s", line)
        self.tr.clock_skew.time_scale = self.config.time_scale
        self.tr.watch_clock()

    def _start_serving(self) -> None:
        if not self.serving:
            self.tr.serve_samples(self.sample, clock=lambda: self.engine.time)
            self.serving = True
            _log.info("sim t = 0 reached: serving readings, truth and samples")

    # -- one pass ------------------------------------------------------------------------

    def run(self, stop: threading.Event) -> None:
        """Pass after pass until ``stop`` is set, each wait at most MAX_WAIT_S wall s."""
        while not stop.is_set():
            stop.wait(min(MAX_WAIT_S, self.step()))

    def step(self) -> float:
        """One pass at the clock's time; returns the wall s until something is next due."""
        now = self.clock.now()
        if now < 0.0:  # before sim t = 0: liveliness only
            return self.clock.wall_seconds(-now)
        self._start_serving()
        self._advance(now)
        tick = self._sensing.due(now)
        if tick is not None:
            self.ticks_skipped += tick[1]
            self.sense_and_publish(tick[0])
        tick = self._truth.due(now)
        if tick is not None:
            self.publish_truth(tick[0])
        self._log_status(now)
        dt = self.engine.dt
        next_sim = min(self._sensing.next_t, self._truth.next_t,
                       (math.floor(now / dt) + 1) * dt)
        return max(0.0, self.clock.wall_seconds(next_sim - self.clock.now()))

    def _advance(self, now: float) -> None:
        taken, skipped = self.engine.advance_to(now)
        if skipped:
            _log.warning(
                "plume was %.0f s sim behind at sim t %.1f s: skipped %d steps, renewed the "
                "plume with the last %d", (skipped + taken) * self.engine.dt, now, skipped, taken)
        elif taken > 10:
            _log.debug("caught up %d plume steps at sim t %.2f s", taken, now)

    def _log_status(self, now: float) -> None:
        wall = self._wall_clock()
        if wall >= self._next_status:
            _log.info("%s", self.status(now))
            self._next_status = wall + self.config.status_interval_s

    # -- what is served ------------------------------------------------------------------

    def sample(self, points: list[list[float]]) -> list[float]:
        """Queryable handler: true concentrations at points (P, 2) m."""
        return self.engine.true_concentration(np.asarray(points, dtype=float)).tolist()

    def sense_and_publish(self, tick_t: float) -> int:
        """One SensorReading per agent fresh at tick_t (sim s), stamped tick_t; how many."""
        ids, pts = self.positions.recent(tick_t, self.config.position_staleness_s)
        if not ids:
            return 0
        reading, detected, wind = self.engine.sense(pts)
        for k, agent_id in enumerate(ids):
            seq = self._sensor_seq.setdefault(agent_id, itertools.count())
            self.tr.publish_sensor(SensorReading(
                sender=SERVER_SENDER, seq=next(seq), stamp=tick_t, agent_id=agent_id,
                concentration=float(reading[k]), detected=bool(detected[k]),
                wind=wind[k].tolist(), sampled_at=pts[k].tolist(),
            ))
        self.readings_sent += len(ids)
        return len(ids)

    def publish_truth(self, tick_t: float) -> None:
        """One PlumeTruth stamped tick_t (sim s); a truth that fails to encode is counted."""
        centres = self.engine.filaments(self.config.max_filaments_published)
        try:
            msg = PlumeTruth(
                sender=SERVER_SENDER, seq=next(self._truth_seq), stamp=tick_t,
                source=list(self.scenario.plume.source),
                filaments=np.round(centres, _FILAMENT_DECIMALS).tolist(),
                wind=self.engine.wind_velocity().tolist(),
            )
            self.tr.put(self.tr.keys.truth(), msg)
        except (MessageError, ValidationError) as err:  # e.g. too large: skip this one
            self.publish_failures += 1
            _log.warning("truth at t = %.2f not published: %s", tick_t, err)

    def status(self, sim_t: float | None = None) -> str:
        """One status line at sim_t (default: the clock's now)."""
        sim_t = self.clock.now() if sim_t is None else sim_t
        ids, _ = self.positions.recent(sim_t, self.config.position_staleness_s)
        return (
            f"sim t {sim_t:.1f} s: {len(ids)} agents heard, {self.engine.n_filaments()} "
            f"filaments, {self.readings_sent} readings sent, {self.ticks_skipped} ticks "
            f"skipped, {self.publish_failures} truths unpublished, dropped "
            f"{self.tr.dropped or 'none'}, states not kept {self.positions.dropped or 'none'}"
        )


__all__ = ["MAX_WAIT_S", "SERVER_SENDER", "PlumeClock", "PlumeLoop", "PlumeServerConfig",
           "PlumeSource", "Ticker"]
