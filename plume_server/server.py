"""The plume server process: simulates the odor plume and the wind, and tells each
vehicle what its sensors read (a shell around the pure ``swarm.core.plume``).

Data flow (DESIGN.md section 2)::

    {swarm}/agent/*/state  --(latest position per agent)-->  plume server
    plume server  --SensorReading-->  {swarm}/agent/{id}/sensor   (rates.sensing_hz, sim)
    plume server  --PlumeTruth----->  {swarm}/plume/truth         (truth_hz, sim; evaluation)
    plume server  <--SampleRequest--  {swarm}/plume/sample        (queryable: true values)
    plume server  holds liveliness    {swarm}/alive/plume

Time: every process of a launch shares a ``SimClock`` (epoch, time scale). The
plume first develops for ``scenario.plume.warmup_s`` of sim time *before* sim
t = 0, computed as fast as possible at start-up, so agents meet a grown plume.
From t = 0 on, the wind and the plume step every ``scenario.plume.dt`` sim
seconds; a late loop catches up with several steps, so the plume's statistics do
not depend on how busy the host is. Before t = 0 (an epoch in the future) the
server only holds its liveliness token: no readings, no truth, no queryable.

Randomness: ``numpy.random.SeedSequence(scenario.seed).spawn(3)`` gives the wind,
plume and sensor generators, the first three streams ``swarm.sim.simulator`` uses,
so a seed means the same plume in both shells (up to the real-time schedule:
when a reading is taken depends on the host).

Sensing: at every sensing tick t_k = k / rates.sensing_hz (sim s) each agent
whose latest state is fresher than ``position_staleness_s`` (sim s) gets one
``SensorReading`` stamped t_k, computed for all such agents at once
(``plume.concentration`` + ``plume.wind_at`` + ``plume.sense``) from the plume
state at the latest step <= t_k. Ticks missed by a late loop are skipped (not
burst), since readings at stale positions help nobody.

Threads: zenoh callbacks only store the latest position per agent under a lock;
the sample queryable evaluates the concentration on a snapshot of the plume
state taken under the plume lock (``PlumeState`` arrays are read-only, so the
snapshot cannot change under it and the stepping loop is never blocked by a
large query). Malformed messages are dropped and counted by the transport.

Exit codes of ``main``: 0 after SIGINT/SIGTERM, 1 if the zenoh session cannot
open (or the link fails), 2 on bad arguments or a bad scenario.
"""

from __future__ import annotations

import argparse
import itertools
import logging
import math
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import IO

import numpy as np
import zenoh
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from swarm.app import shell
from swarm.app.scenarios import load_scenario
from swarm.core import plume
from swarm.core.config import Scenario
from swarm.core.errors import MessageError
from swarm.net.acl import PLUME_SERVER
from swarm.net.admission import Admission
from swarm.net.messages import MAX_FILAMENTS, AgentState, PlumeTruth, SensorReading
from swarm.net.netconfig import NetworkConfig
from swarm.net.transport import Transport
from swarm.net.zenoh_transport import ZenohTransport
from swarm.runtime.clock import SimClock

_log = logging.getLogger(__name__)

READY_PREFIX = "plume server running"
"""Start of the line printed (flushed) on stdout once the session is open."""

SERVER_SENDER = 0
"""Sender id of every message the plume server writes."""

_MAX_WAIT_S = 0.2
"""Longest single wait of the loop, wall s: keeps it responsive to stop and signals."""

_FILAMENT_DECIMALS = 3
"""Filament centres in PlumeTruth are rounded to mm: halves the payload, loses nothing."""


# --------------------------------------------------------------------------- config


class PlumeServerConfig(BaseModel):
    """Everything ``run`` needs.

    scenario: built-in scenario name or TOML path (plume, wind, sensor, rates, seed).
    network: how to join the zenoh network; ``network.swarm`` is the key prefix.
    epoch: UNIX time, s, of sim t = 0 shared by the launch; None = when the server is
        ready (session open, plume warmed up).
    time_scale: sim seconds per wall second.
    truth_hz: PlumeTruth rate, sim Hz.
    seed: overrides the scenario's seed.
    max_filaments_published: cap on the filament centres in one PlumeTruth
        (evenly subsampled beyond it).
    position_staleness_s: an agent whose latest state stamp is this many sim s old
        (or more) gets no readings.
    status_interval_s: wall s between status log lines.
    """

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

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
        2.0, gt=0.0, description="an agent whose latest state is this old, sim s, gets no "
        "readings", json_schema_extra={"flag": "--position-staleness"})
    status_interval_s: float = Field(10.0, gt=0.0, description="wall s between status lines",
                                     json_schema_extra={"flag": "--status-interval"})
    network: NetworkConfig = NetworkConfig()


def load_server_scenario(config: PlumeServerConfig) -> Scenario:
    """The scenario of ``config`` with its seed override; ConfigError if it is bad."""
    return load_scenario(config.scenario, seed=config.seed)


# --------------------------------------------------------------------------- plume engine


class PlumeEngine:
    """The plume and wind of one run on a sim-time grid of ``scenario.plume.dt``.

    No I/O and no clock: ``advance_to`` is told the sim time. Thread-safe: the state
    is swapped under a lock, and readers take immutable snapshots.
    """

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        self.dt = float(scenario.plume.dt)
        wind_seed, plume_seed, sensor_seed = np.random.SeedSequence(scenario.seed).spawn(3)
        self._wind_rng = np.random.default_rng(wind_seed)
        self._plume_rng = np.random.default_rng(plume_seed)
        self.sensor_rng = np.random.default_rng(sensor_seed)
        self._lock = threading.Lock()
        self._wind = plume.initial_wind(scenario.wind)
        self._plume = plume.initial_plume(scenario.plume)
        self._steps = 0  # steps since sim t = 0 (an int, so the grid never drifts)

    def _step(self, counted: bool) -> None:
        sc = self.scenario
        wind = plume.step_wind(self._wind, sc.wind, self.dt, self._wind_rng, sc.gains.omega_max)
        state = plume.step_plume(
            self._plume, sc.plume, plume.wind_velocity(wind, sc.wind), self.dt, self._plume_rng
        )
        with self._lock:
            self._wind, self._plume = wind, state
            if counted:
                self._steps += 1

    def warm_up(self) -> int:
        """Develop the plume for plume.warmup_s before sim t = 0; returns the steps taken."""
        n = int(round(self.scenario.plume.warmup_s / self.dt))
        for _ in range(n):
            self._step(counted=False)
        return n

    @property
    def time(self) -> float:
        """Sim time, s, of the current state (0 right after warm-up)."""
        return self._steps * self.dt

    def advance_to(self, sim_t: float) -> tuple[int, int]:
        """Step until the next step would pass sim_t; returns (steps taken, steps skipped).

        Steps are skipped only when the plume is more than ``renewal_steps`` behind
        (e.g. a server joining a launch long after its epoch): stepping the last
        ``renewal_steps`` retires every older filament, so the result is
        statistically the same plume at a bounded cost.
        """
        target = math.floor(sim_t / self.dt + 1e-9)
        skipped = max(0, target - self._steps - self.renewal_steps)
        if skipped:
            with self._lock:
                self._steps += skipped
        taken = 0
        while self._steps < target:
            self._step(counted=True)
            taken += 1
        return taken, skipped

    @property
    def renewal_steps(self) -> int:
        """Steps after which no filament of the current state is left (max_age_s + 1 step)."""
        return math.ceil(self.scenario.plume.max_age_s / self.dt) + 1

    def snapshot(self) -> tuple[plume.WindState, plume.PlumeState, float]:
        """(wind, plume, sim time) of the current state, consistent with each other."""
        with self._lock:
            return self._wind, self._plume, self.time

    def true_concentration(self, points: np.ndarray) -> np.ndarray:
        """True concentration at points (P, 2) m -> (P,) mass/m^3 (no sensor model)."""
        _, state, _ = self.snapshot()
        return plume.concentration(state, self.scenario.plume, np.asarray(points, float))

    def sense(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Sensor model at points (P, 2) m -> (reading (P,), detected (P,), wind (P, 2) m/s).

        Uses ``sensor_rng``: call from one thread only (the server loop).
        """
        wind, state, _ = self.snapshot()
        sc = self.scenario
        true_c = plume.concentration(state, sc.plume, points)
        true_w = plume.wind_at(wind, sc.wind, points)
        return plume.sense(true_c, true_w, sc.sensor, self.sensor_rng)

    def filaments(self, cap: int) -> np.ndarray:
        """(F, 2) m, centres of the live filaments, evenly subsampled to at most cap."""
        _, state, _ = self.snapshot()
        centres = state.positions[state.active, :2]
        if centres.shape[0] > cap:
            idx = np.linspace(0, centres.shape[0] - 1, cap).round().astype(int)
            centres = centres[idx]
        return centres

    def n_filaments(self) -> int:
        _, state, _ = self.snapshot()
        return state.n_active

    def wind_velocity(self) -> np.ndarray:
        """(2,) m/s, the true (uniform) wind of the current state."""
        wind, _, _ = self.snapshot()
        return plume.wind_velocity(wind, self.scenario.wind)


# --------------------------------------------------------------------------- agent positions


@dataclass(frozen=True)
class _Position:
    seq: int
    stamp: float  # sim s
    position: tuple[float, float]
    received_at: float  # time.monotonic()


class AgentPositions:
    """Latest position per agent id, fed from zenoh's threads (short, locked).

    A state replaces the held one by ``Admission``'s rule (seq order, restarts, no
    forged huge seq or future stamp), so a forger cannot freeze an agent's readings.
    """

    def __init__(self, reset_after_s: float, sim_clock=None) -> None:
        self._lock = threading.Lock()
        self._held: dict[int, _Position] = {}
        self._admission = Admission(reset_after_s=reset_after_s)
        self.sim_clock = sim_clock  # () -> sim s, for the future-stamp check
        self.dropped: dict[str, int] = {}

    def on_state(self, state: AgentState) -> None:
        """Transport callback: keep the state if Admission says so, else count why not."""
        now = time.monotonic()
        new = _Position(state.seq, state.stamp, (state.position[0], state.position[1]), now)
        sim_now = None if self.sim_clock is None else self.sim_clock()
        with self._lock:
            held = self._held.get(state.agent_id)
            reason = self._admission.verdict(
                state.seq, state.stamp,
                None if held is None else (held.seq, now - held.received_at), sim_now)
            if reason is None:
                self._held[state.agent_id] = new
            else:
                self.dropped[reason] = self.dropped.get(reason, 0) + 1

    def recent(self, now: float, staleness_s: float) -> tuple[list[int], np.ndarray]:
        """(ids, (P, 2) positions m) of agents whose stamp is within staleness_s of now."""
        with self._lock:
            items = sorted(
                (i, p.position) for i, p in self._held.items() if abs(now - p.stamp) < staleness_s
            )
        ids = [i for i, _ in items]
        return ids, np.array([p for _, p in items], dtype=float).reshape(-1, 2)


# --------------------------------------------------------------------------- server


class _Server:
    """The I/O around a PlumeEngine: one ZenohTransport, one loop thread (the caller's)."""

    def __init__(
        self, config: PlumeServerConfig, scenario: Scenario, engine: PlumeEngine, tr: Transport
    ) -> None:
        self.config = config
        self.scenario = scenario
        self.engine = engine
        self.tr = tr
        self.positions = AgentPositions(config.position_staleness_s / config.time_scale)
        self._sensor_seq: dict[int, itertools.count[int]] = {}
        self._truth_seq = itertools.count()
        self.readings_sent = 0
        self.ticks_skipped = 0
        self.publish_failures = 0

    def sample(self, points: list[list[float]]) -> list[float]:
        """Queryable handler: true concentrations at points (P, 2) m."""
        return self.engine.true_concentration(np.asarray(points, dtype=float)).tolist()

    def sense_and_publish(self, tick_t: float) -> int:
        """One SensorReading per recently heard agent, stamped tick_t; returns how many."""
        ids, pts = self.positions.recent(tick_t, self.config.position_staleness_s)
        if not ids:
            return 0
        reading, detected, wind = self.engine.sense(pts)
        for k, agent_id in enumerate(ids):
            seq = self._sensor_seq.setdefault(agent_id, itertools.count())
            msg = SensorReading(
                sender=SERVER_SENDER,
                seq=next(seq),
                stamp=tick_t,
                agent_id=agent_id,
                concentration=float(reading[k]),
                detected=bool(detected[k]),
                wind=wind[k].tolist(),
                sampled_at=pts[k].tolist(),
            )
            self.tr.publish_sensor(msg)
        self.readings_sent += len(ids)
        return len(ids)

    def publish_truth(self, tick_t: float) -> None:
        centres = self.engine.filaments(self.config.max_filaments_published)
        try:
            msg = PlumeTruth(
                sender=SERVER_SENDER,
                seq=next(self._truth_seq),
                stamp=tick_t,
                source=list(self.scenario.plume.source),
                filaments=np.round(centres, _FILAMENT_DECIMALS).tolist(),
                wind=self.engine.wind_velocity().tolist(),
            )
            self.tr.put(self.tr.keys.truth(), msg)
        except (MessageError, ValidationError) as err:  # e.g. too large: skip this one
            self.publish_failures += 1
            _log.warning("truth at t = %.2f not published: %s", tick_t, err)

    def status(self, sim_t: float) -> str:
        ids, _ = self.positions.recent(sim_t, self.config.position_staleness_s)
        return (
            f"sim t {sim_t:.1f} s: {len(ids)} agents heard, {self.engine.n_filaments()} "
            f"filaments, {self.readings_sent} readings sent, {self.ticks_skipped} ticks "
            f"skipped, {self.publish_failures} truths unpublished, dropped "
            f"{self.tr.dropped or 'none'}"
        )


class _Ticker:
    """Ticks k / hz on the sim-time axis; late ticks are skipped, not burst."""

    def __init__(self, hz: float) -> None:
        self.hz = hz
        self.k = 0

    @property
    def next_t(self) -> float:
        return self.k / self.hz

    def due(self, now: float) -> tuple[float, int] | None:
        """(tick time, ticks skipped) of the latest due tick, or None if none is due."""
        if now < self.next_t:
            return None
        latest = max(self.k, math.floor(now * self.hz + 1e-9))
        skipped = latest - self.k
        self.k = latest + 1
        return latest / self.hz, skipped


def run(
    config: PlumeServerConfig,
    stop_event: threading.Event | None = None,
    *,
    out: IO[str] | None = None,
) -> int:
    """Run the plume server until ``stop_event`` is set (forever if None); returns 0.

    out: where the ready line goes (default stdout), flushed.
    Raises ConfigError for a bad scenario (before any connection), LinkError if the
    zenoh session cannot open or the link fails while running.
    """
    stop = threading.Event() if stop_event is None else stop_event
    scenario = load_server_scenario(config)
    engine = PlumeEngine(scenario)
    t0 = time.monotonic()
    n_warm = engine.warm_up()
    _log.info(
        "plume warmed up: %d steps (%.0f s sim) in %.2f s wall, %d filaments",
        n_warm,
        n_warm * engine.dt,
        time.monotonic() - t0,
        engine.n_filaments(),
    )
    with ZenohTransport(config.network, identity=PLUME_SERVER, watch_all_alive=False) as tr:
        server = _Server(config, scenario, engine, tr)
        tr.declare_alive_role("plume")
        tr.subscribe(tr.keys.all_states(), AgentState, server.positions.on_state)
        stream = sys.stdout if out is None else out
        print(
            f"{READY_PREFIX} (scenario {scenario.name}, swarm {config.network.swarm})",
            file=stream,
            flush=True,
        )
        clock = SimClock(
            epoch=time.time() if config.epoch is None else config.epoch,
            time_scale=config.time_scale,
        )
        server.positions.sim_clock = clock.now
        _log.info(
            "epoch %.3f (sim t %.2f s now), time scale %g, seed %d, sensing %g Hz, truth %g Hz",
            clock.epoch,
            clock.now(),
            clock.time_scale,
            scenario.seed,
            scenario.rates.sensing_hz,
            config.truth_hz,
        )
        _loop(server, clock, stop)
        _log.info("stopping: %s", server.status(clock.now()))
    return 0


def _loop(server: _Server, clock: SimClock, stop: threading.Event) -> None:
    cfg, engine = server.config, server.engine
    sensing = _Ticker(server.scenario.rates.sensing_hz)
    truth = _Ticker(cfg.truth_hz)
    serving = False
    next_status = time.monotonic() + cfg.status_interval_s
    shell.freeze_startup_objects()
    while not stop.is_set():
        now = clock.now()
        if now < 0.0:  # before sim t = 0: liveliness only
            stop.wait(min(_MAX_WAIT_S, clock.wall_seconds(-now)))
            continue
        if not serving:
            server.tr.serve_samples(server.sample, clock=lambda: engine.snapshot()[2])
            serving = True
            _log.info("sim t = 0 reached: serving readings, truth and samples")
        taken, skipped = engine.advance_to(now)
        if skipped:
            _log.warning(
                "plume was %.0f s sim behind at sim t %.1f s: skipped %d steps, renewed the "
                "plume with the last %d",
                (skipped + taken) * engine.dt,
                now,
                skipped,
                taken,
            )
        elif taken > 10:
            _log.debug("caught up %d plume steps at sim t %.2f s", taken, now)
        tick = sensing.due(now)
        if tick is not None:
            server.ticks_skipped += tick[1]
            server.sense_and_publish(tick[0])
        tick = truth.due(now)
        if tick is not None:
            server.publish_truth(tick[0])
        wall = time.monotonic()
        if wall >= next_status:
            _log.info("%s", server.status(now))
            next_status = wall + cfg.status_interval_s
        next_sim = min(sensing.next_t, truth.next_t, (math.floor(now / engine.dt) + 1) * engine.dt)
        stop.wait(min(_MAX_WAIT_S, max(0.0, clock.wall_seconds(next_sim - clock.now()))))


# --------------------------------------------------------------------------- CLI


def build_parser(prog: str | None = None) -> tuple[argparse.ArgumentParser, list]:
    """The plume server's command line, built from PlumeServerConfig: (parser, specs)."""
    parser = shell.OneLineParser(
        prog=prog or "swarm plume-server",
        description=(
            "Simulate the odor plume and the wind of a scenario and publish, over zenoh, "
            "what each agent's sensors read at its latest published position "
            "({swarm}/agent/{id}/sensor, at the scenario's sensing rate), the ground truth "
            "({swarm}/plume/truth) and a queryable of true concentrations "
            "({swarm}/plume/sample). The plume develops for the scenario's warm-up before "
            "sim t = 0. Prints 'plume server running (...)' once connected. "
            "SIGINT/SIGTERM stop it (exit 0); a session that cannot open exits 1; bad "
            "arguments or a bad scenario exit 2."
        ),
    )
    specs = shell.add_model_options(parser, PlumeServerConfig)
    shell.add_log_option(parser)
    return parser, specs


def main(argv: Sequence[str] | None = None, prog: str | None = None) -> int:
    """CLI entry (`swarm plume-server ...`, `python -m plume_server ...`): the exit code."""
    parser, specs = build_parser(prog)

    def parse():
        config, ns = shell.parse_model(PlumeServerConfig, parser, specs, argv)
        load_server_scenario(config)  # a bad scenario fails here, before connecting
        return config, ns

    def body(config: PlumeServerConfig, stop: threading.Event) -> int:
        zenoh.init_log_from_env_or("error")
        return run(config, stop)

    return shell.run_process(parser.prog, parse, body)


__all__ = [
    "READY_PREFIX",
    "SERVER_SENDER",
    "AgentPositions",
    "PlumeEngine",
    "PlumeServerConfig",
    "build_parser",
    "load_server_scenario",
    "main",
    "run",
]
