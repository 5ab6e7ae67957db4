"""One agent's real-time loop, as an object the agent process only wires.

``AgentLoop`` flies one agent: it starts up (declares itself alive, subscribes to
the states it hears, waits for its vehicle to be ready and places its local frame in
the swarm's, does every slow one-off step), arms and takes off to the scenario's
altitude and enters OFFBOARD holding it (``swarm.runtime.flight``), then ticks at the
scenario's control rate until stopped or the duration ends, and finishes: land
(default), return to launch or hold, and wait for the autopilot's disarm. Each tick:

1. reads the telemetry queued while it slept (``vehicle.pump``);
2. judges the vehicle lost or back (``check_vehicle``);
3. takes its in-neighbours' fresh states, re-forms a ranked graph from who is alive
   and heard (``reform_graph``), notes neighbours heard and silent;
4. at each sensing instant, steps the policy on the latest sensor reading (``sense``);
5. re-enters OFFBOARD if the vehicle left it (``reclaim_offboard``);
6. runs the controller, publishes its state, sends the velocity setpoint at the held
   altitude (``control``);
7. schedules the next tick and counts an overrun (``schedule_next``).

Positions are in the swarm frame (the vehicle's local position plus its home's place
in the swarm frame); velocities are the same in both. Its edges come in through the
constructor (dependencies in constructors): a ``Transport`` (Zenoh, or
``InMemoryTransport`` in tests), a vehicle link (``MavlinkVehicleLink``, or
``InMemoryVehicleLink``), a clock with ``now`` / ``wall_seconds`` / ``sleep_until``
(``SimClock``, or a fake one that advances an in-memory vehicle when slept on) and a
seeded rng. All times are sim seconds unless a name says wall.
"""

from __future__ import annotations

import logging
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any, Protocol

import numpy as np

from swarm.core.config import Scenario
from swarm.core.errors import LinkError, SwarmError
from swarm.core.geodesy import Geodetic
from swarm.core.loopstats import BoundedStats
from swarm.core.membership import SilentMembers
from swarm.core.schedule import STALL_WALL_S, next_tick, tick_phase
from swarm.runtime import agent_logic
from swarm.runtime.flight import Flight, FlightOptions, OnEnd

#: The default vehicle-loss timeout is never shorter than this, wall s (MAVSDK's 3 s):
#: on a busy 2-core host a simulated vehicle's telemetry pauses for over 1 s at times.
VEHICLE_LOSS_WALL_FLOOR_S = 3.0
#: The stats keep the times of this many first and this many latest overruns (the
#: count is always whole).
MAX_OVERRUN_TIMES = 16
#: How often the dropped-message counters are looked at (and logged when they grew), sim s.
DROP_REPORT_PERIOD_S = 5.0
#: Sim s of telemetry silence that, followed within RESTART_WINDOW_S by a vehicle found
#: disarmed, means it restarted (its process or its autopilot) faster than the loss
#: timeout: a landing is seconds of descent heard all along, never a gap then the ground.
RESTART_GAP_S = 0.5
RESTART_WINDOW_S = 2.0
#: A sensor reading older than this many sensing periods is not fresh.
SENSOR_FRESH_PERIODS = 2.5

log = logging.getLogger("swarm.agent")


class LoopClock(Protocol):
    """The clock the loop runs on: sim seconds, and how long they last on the wall."""

    time_scale: float

    def now(self) -> float: ...
    def wall_seconds(self, sim_seconds: float) -> float: ...
    def sleep_until(self, sim_t: float) -> None: ...


class StopFlag(Protocol):
    """What tells the loop to stop (a ``threading.Event``)."""

    def is_set(self) -> bool: ...


@dataclass(frozen=True)
class AgentLoopOptions:
    """The loop's own settings (the agent process's options of the same names)."""

    staleness_s: float = 1.0  # neighbour states older than this are ignored, sim s
    silent_after_s: float = 3.0  # ranked graphs: stale this long = left out, sim s
    duration_s: float | None = None  # stop at this sim time; None: when stopped
    reclaim_offboard: bool = True  # re-enter OFFBOARD (and re-arm) after the vehicle left it
    reclaim_offboard_s: float = 5.0  # how often to try, sim s
    spread_ticks: bool = True  # tick at this agent's own phase within the period
    heartbeat_timeout_s: float = 15.0  # wait this long for the vehicle, wall s
    vehicle_timeout_s: float | None = None  # silence = lost, sim s; None: the default
    measure_latency: bool = False  # record neighbour-state latencies (for the stats)
    on_end: OnEnd = "land"  # at the mission's end: land, return to launch, or hold
    ready_timeout_s: float = 60.0  # the vehicle's boot to ready to arm, wall s
    climb_timeout_s: float = 60.0  # take-off command to the altitude, wall s
    landing_timeout_s: float = 90.0  # land / RTL command to the disarm, wall s

    def vehicle_loss_after_s(self, time_scale: float) -> float:
        """Sim s of vehicle silence that mean a lost vehicle: the option as given, else
        1 s sim but at least VEHICLE_LOSS_WALL_FLOOR_S of wall time."""
        if self.vehicle_timeout_s is not None:
            return self.vehicle_timeout_s
        return max(1.0, VEHICLE_LOSS_WALL_FLOOR_S * time_scale)


@dataclass
class AgentLoopStats:
    """What the loop measured: tick timing, overruns, the age of what it flew on."""

    lateness: BoundedStats = field(default_factory=BoundedStats)  # wall s a tick woke late
    publish_lag: BoundedStats = field(default_factory=BoundedStats)  # sim s, stamp -> put
    #: sim s since the link took in (read from its socket) the position each tick flew on:
    #: gaps in the vehicle's telemetry show, a datagram's wait in the socket does not.
    position_age: BoundedStats = field(
        default_factory=lambda: BoundedStats(bin_s=1e-3, max_s=5.0))
    ticks_flown: int = 0  # ticks that sent a setpoint
    overruns: int = 0
    #: Ticks at or past the scenario's end that overran: a launched swarm being stopped
    #: takes the CPU from the ticks still running, which is not a control overrun.
    overruns_after_end: int = 0
    first_overrun_times: list[float] = field(default_factory=list)  # sim s
    latest_overrun_times: deque[float] = field(
        default_factory=lambda: deque(maxlen=MAX_OVERRUN_TIMES))
    #: Wall (monotonic) and CPU s at the flight's start and end (``begin_flight``,
    #: ``end_flight``): the achieved rate and the CPU share are the ticking's, not the
    #: start-up's, take-off's or landing's. Until begin_flight, the loop's creation.
    wall_start: float = field(default_factory=time.monotonic)
    cpu_start: float = field(default_factory=time.process_time)
    wall_end: float | None = None
    cpu_end: float | None = None

    def begin_flight(self) -> None:
        """The first tick is next: the rate and CPU share count from here."""
        self.wall_start, self.cpu_start = time.monotonic(), time.process_time()

    def end_flight(self) -> None:
        """The ticking ended (stopped, or the duration reached)."""
        self.wall_end, self.cpu_end = time.monotonic(), time.process_time()

    def count_overrun(self, t: float) -> None:
        """One tick, at sim t, ended after the next one was due."""
        self.overruns += 1
        if len(self.first_overrun_times) < MAX_OVERRUN_TIMES:
            self.first_overrun_times.append(round(t, 3))
        else:
            self.latest_overrun_times.append(round(t, 3))

    @property
    def overrun_times(self) -> list[float]:
        """Sim s of the first and the latest MAX_OVERRUN_TIMES overruns."""
        return self.first_overrun_times + list(self.latest_overrun_times)

    def report(self, control_hz: float, time_scale: float,
               state_latencies: BoundedStats | None = None,
               put_latencies: BoundedStats | None = None,
               arrival_latencies: BoundedStats | None = None) -> dict[str, Any]:
        """The stats as JSON-ready numbers (``swarm bench system`` reads them).

        state_latencies: sim s from a neighbour's stamp to its acceptance here, at the tick
        that takes it in (``Transport.latest_states``); put_latencies: wall s from its put
        to that acceptance (the network's share and the wait for the tick);
        arrival_latencies: wall s from its put to its arrival in this process's session
        (the network's share alone); each the whole run's, in constant memory. Latencies
        are given in ms of wall time (to the histograms' 0.1 ms)."""
        import resource

        wall_end = time.monotonic() if self.wall_end is None else self.wall_end
        cpu_end = time.process_time() if self.cpu_end is None else self.cpu_end
        wall = wall_end - self.wall_start
        def ms(stats: BoundedStats | None, q: float, scale: float = 1.0) -> float | None:
            return None if stats is None or not stats.count else stats.percentile(q) * scale

        wall_ms = 1e3 / time_scale  # sim s -> wall ms
        ticks = self.lateness.count
        stats: dict[str, Any] = {
            "control_hz_sim": control_hz,
            "time_scale": time_scale,
            "ticks": ticks,
            "achieved_hz_wall": ticks / wall if wall > 0 else 0.0,
            "jitter_ms_p50": self.lateness.percentile(50) * 1e3,
            "jitter_ms_p99": self.lateness.percentile(99) * 1e3,
            "jitter_ms_max": self.lateness.max * 1e3,
            "overruns": self.overruns,
            "overrun_times_s": self.overrun_times,
            "overruns_after_end": self.overruns_after_end,
            "cpu_fraction": (cpu_end - self.cpu_start) / wall if wall > 0 else 0.0,
            "max_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
            "neighbour_latency_ms_p50": ms(state_latencies, 50, wall_ms),
            "neighbour_latency_ms_p99": ms(state_latencies, 99, wall_ms),
            "neighbour_messages": 0 if state_latencies is None else state_latencies.count,
            "put_latency_ms_p50": ms(put_latencies, 50, 1e3),
            "put_latency_ms_p99": ms(put_latencies, 99, 1e3),
            "arrival_latency_ms_p50": ms(arrival_latencies, 50, 1e3),
            "arrival_latency_ms_p99": ms(arrival_latencies, 99, 1e3),
            "publish_lag_ms_p50": self.publish_lag.percentile(50) / time_scale * 1e3,
            "publish_lag_ms_p99": self.publish_lag.percentile(99) / time_scale * 1e3,
        }
        if self.position_age.count:
            stats.update({
                "position_age_ms_p50": self.position_age.percentile(50) / time_scale * 1e3,
                "position_age_ms_p99": self.position_age.percentile(99) / time_scale * 1e3,
                "position_age_ms_max": self.position_age.max / time_scale * 1e3,
            })
        return stats


class AgentLoop:
    """One agent's start-up, control ticks and finish (see the module docstring).

    scenario: the validated Scenario (its agent_id exists); clock: a LoopClock;
    transport: a Transport, open; vehicle: a vehicle link, open; rng: the agent's
    seeded numpy Generator; before_arming: called once after the start-up's slow
    work and before arming (the process freezes its start-up objects out of the
    garbage collector there). Drive it from one thread.
    """

    def __init__(self, scenario: Scenario, agent_id: int, *, clock: LoopClock, transport,
                 vehicle, rng: np.random.Generator,
                 options: AgentLoopOptions = AgentLoopOptions(),
                 before_arming: Callable[[], None] | None = None) -> None:
        self.sc = scenario
        self.agent_id = agent_id
        self.clock = clock
        self.transport = transport
        self.vehicle = vehicle
        self.rng = rng
        self.options = options
        self.before_arming = before_arming
        self.stats = AgentLoopStats()
        self.period = 1.0 / scenario.rates.control_hz
        self.sense_period = 1.0 / scenario.rates.sensing_hz
        self.phase = tick_phase(agent_id, self.period) if options.spread_ticks else 0.0
        self.ranked = scenario.graph.policy == "ranked"
        self.plume_mode = scenario.mode == "plume"
        self.loss_after_s = options.vehicle_loss_after_s(clock.time_scale)
        # The vehicle can be called silent only for as long as this process was listening:
        # after a stall of its own the datagrams queued in the socket are not read yet, so
        # the silence clock restarts from the wake-up.
        self.stall_s = STALL_WALL_S * clock.time_scale
        start = agent_logic.agent_context(scenario, agent_id)
        self._start_context = start
        self.memory: Any = None  # agent_logic's memory, from the vehicle's first fix
        self.subscribed: set[int] = set(start.heard_ids)
        self.silence = SilentMembers(options.silent_after_s)
        self.silent: frozenset[int] = frozenset()
        self.heard: set[int] = set()
        self.sensor_ok: bool | None = None
        self.seq = 0
        self.t_next = 0.0
        self.t_first_tick: float | None = None  # sim s of the first control tick
        self.t_sense = 0.0
        self.t_report = 0.0
        self.last_drops: dict[str, int] = {}
        self.t_reclaim = -np.inf
        self.left_offboard = False
        self.grounded = False  # the vehicle was found landed and disarmed (said once)
        self.t_vehicle_gap = -np.inf  # sim s of the last telemetry gap > RESTART_GAP_S
        self.vehicle_lost = False
        self.listening_since = self.t_last_tick = clock.now()
        self.flight = Flight(vehicle, Geodetic(*scenario.world.origin), FlightOptions(
            altitude_m=scenario.vehicle.altitude_of(agent_id), on_end=options.on_end,
            ready_timeout_s=options.ready_timeout_s, climb_timeout_s=options.climb_timeout_s,
            landing_timeout_s=options.landing_timeout_s,
            vehicle_loss_s=options.vehicle_loss_after_s(clock.time_scale)), agent_id)
        self.flight_failed: str | None = None  # the flight step that failed at the end
        self._stop: StopFlag | None = None

    @property
    def context(self):
        """This agent's current graph row (agent_logic.AgentContext): its memory's, or the
        scenario's before the memory exists."""
        return self._start_context if self.memory is None else self.memory.context

    # -- the whole flight ------------------------------------------------------------

    def run(self, stop: StopFlag) -> bool:
        """Start up, take off, fly until stopped or the duration ends, come down.

        Returns True when the flight ended as it should (landed and disarmed, or held as
        asked; or stopped before the vehicle was armed); False when the vehicle was lost at
        exit or its landing failed. Raises LinkError when the vehicle never answers, and
        FlightError naming the step when arming, the take-off or OFFBOARD is refused."""
        self._stop = stop
        if not self.start_up(stop):
            return True
        try:
            if not self.arm_and_take_offboard(stop):
                return True
            self.wait_for_epoch(stop)
            self.fly(stop)
        finally:
            self.finish()
        return not self.vehicle_lost and self.flight_failed is None

    # -- start-up --------------------------------------------------------------------

    def start_up(self, stop: StopFlag) -> bool:
        """Join the swarm, wait for the vehicle, do every slow one-off step. False: stopped
        first (the vehicle was never armed)."""
        aid = self.agent_id
        self.transport.sim_clock = self.clock.now  # states stamped in the future are dropped
        # Whose clock is off (this host's, or a neighbour's), said once per change: from
        # the launcher's beacon at once, from the neighbours' states once they fly.
        self.transport.on_clock_report = lambda line: log.warning("agent %d: clock: %s",
                                                                   aid, line)
        self.transport.clock_skew.time_scale = self.clock.time_scale
        self.transport.watch_clock()
        self.transport.declare_alive(aid)
        if self.ranked:  # the graph re-forms from who is alive among the lower ids
            self.transport.watch_alive(agent_logic.candidate_ids(self.sc, aid))
        self.transport.subscribe_states(sorted(self.subscribed))
        if self.plume_mode:
            self.transport.subscribe_sensor(aid)
        log.info("agent %d: in-neighbours %s (states heard: %s); waiting for vehicle heartbeat",
                 aid, list(self.context.neighbour_ids), sorted(self.subscribed))
        if not self.await_vehicle(stop) or not self.flight.prepare(stop):
            log.info("agent %d: stopped before the vehicle answered; it was never armed", aid)
            return False
        # Everything slow comes before OFFBOARD: from then on the vehicle fails safe after
        # COM_OF_LOSS_T (1 s) without a setpoint, and a start-up's collection on a host
        # whose cores are all taken can last longer than that.
        position = self._position()  # disarmed, the vehicle stands still
        self.memory = agent_logic.initial_memory(self.sc, aid, position, self.rng)
        self.warm_up(position)
        if self.before_arming is not None:
            self.before_arming()
        if stop.is_set():
            log.info("agent %d: stopped before arming; the vehicle was never armed", aid)
            return False
        return True

    def await_vehicle(self, stop: StopFlag) -> bool:
        """Wait up to heartbeat_timeout_s (wall) for the vehicle's heartbeat and first
        position, in short slices so that a stop ends the wait at once. False if stopped;
        raises LinkError when the vehicle stays silent."""
        timeout_s = self.options.heartbeat_timeout_s
        if self.vehicle.wait_heartbeat(timeout=timeout_s, stop=stop) is None:
            return False
        deadline = self.clock.now() + timeout_s * self.clock.time_scale
        while self.vehicle.latest_position() is None:
            if stop.is_set():
                return False
            if self.clock.now() > deadline:
                raise LinkError(f"vehicle {self.agent_id} sends no LOCAL_POSITION_NED")
            self.clock.sleep_until(self.clock.now() + 0.02 * self.clock.time_scale)
        return True

    def warm_up(self, position: tuple[float, float]) -> None:
        """Run the control tick's pure steps once, results dropped, so that their first
        run (lazy imports, first calls) is not the first tick in OFFBOARD. Neither step
        draws on the planning rng: the flight is the same with or without this."""
        out = agent_logic.control_tick(self.memory, 0.0, position, {})
        agent_logic.tick_payload(self.agent_id, self.memory, out, 0, 0.0, position)

    def arm_and_take_offboard(self, stop: StopFlag) -> bool:
        """Arm, take off to the agent's altitude, then enter OFFBOARD holding it, unless
        told to stop meanwhile (False; the finish brings the vehicle down)."""
        if not self.flight.take_off(stop):
            log.info("agent %d: stopped before arming; the vehicle was never armed",
                     self.agent_id)
            return False
        if stop.is_set():
            log.info("agent %d: stopped while taking off", self.agent_id)
            return False
        self.flight.enter_offboard()
        log.info("agent %d: armed, OFFBOARD at %.1f m", self.agent_id,
                 self.flight.options.altitude_m)
        return True

    def wait_for_epoch(self, stop: StopFlag) -> None:
        """Hold still until the launch's t = 0, then schedule the first tick."""
        clock = self.clock
        self.t_next = next_tick(max(clock.now(), 0.0), self.period, self.phase)
        while clock.now() < 0 and not stop.is_set():
            self.flight.setpoint(0.0, 0.0)
            clock.sleep_until(min(0.0, clock.now() + 0.1 * clock.time_scale))
        self.t_sense = clock.now()
        self.listening_since = self.t_last_tick = clock.now()
        self.t_first_tick = self.t_next
        if self.options.measure_latency:
            self.transport.latency_clock = clock.now

    # -- the ticks -------------------------------------------------------------------

    def fly(self, stop: StopFlag) -> None:
        """Tick until stopped or the duration ends."""
        duration = self.options.duration_s
        self.stats.begin_flight()
        try:
            self._tick_until(duration, stop)
        finally:
            self.stats.end_flight()

    def _tick_until(self, duration: float | None, stop: StopFlag) -> None:
        while not stop.is_set():
            self.clock.sleep_until(self.t_next)
            # Telemetry queued while asleep is read here, not by a thread woken per datagram.
            self.vehicle.pump()
            t = self.clock.now()
            self.stats.lateness.add(self.clock.wall_seconds(t - self.t_next))
            if duration is not None and t >= duration:
                break
            self.tick(t, stop)

    def tick(self, t: float, stop: StopFlag) -> None:
        """One control tick at sim t (the vehicle's telemetry already pumped)."""
        if self.check_vehicle(t):
            # Nothing to publish but a frozen position; the vehicle, if it only lost its
            # downlink, is asked to stand still.
            self._hold_still()
            self.t_next = max(self.t_next + self.period, self.clock.now())
            return
        neighbours = self.transport.latest_states(t, self.options.staleness_s)
        if self.ranked:
            self.reform_graph(t, neighbours)
        fix = self.vehicle.latest_local_position()
        self.stats.position_age.add(t - fix.stamp)
        position = self.flight.to_swarm(fix.north, fix.east)  # (2,) floats: the tick's kind
        altitude = self.flight.altitude_of(fix.down)
        self.note_heard(neighbours)
        if self.plume_mode and t >= self.t_sense:
            self.sense(t, position, neighbours)
        self.report_drops(t)
        if self.reclaim_offboard(t):
            self.t_next = self.clock.now()
            return
        self.control(t, position, neighbours, altitude)
        self.schedule_next(t, stop)

    def check_vehicle(self, t: float) -> bool:
        """Judge the vehicle lost (silent beyond loss_after_s while this process listened)
        or back; on a change, log it and withdraw or re-declare liveliness. True: lost.
        A silence shorter than that but over RESTART_GAP_S is noted (t_vehicle_gap): a
        vehicle restarted that fast comes back disarmed on the ground without being
        judged lost (``reclaim_offboard`` tells it from a pilot's landing by that gap)."""
        if t - self.t_last_tick > self.stall_s:
            self.listening_since = t
        self.t_last_tick = t
        silence = min(self.vehicle.silence_s(), t - self.listening_since)
        if silence > RESTART_GAP_S:
            self.t_vehicle_gap = t
        lost = silence > self.loss_after_s
        if lost != self.vehicle_lost:
            self.vehicle_lost = lost
            # Absent while the vehicle is: neighbours and the launcher see it go.
            if lost:
                log.warning("agent %d: vehicle silent for > %.1f s (no heartbeat or "
                            "telemetry); not publishing state until it returns",
                            self.agent_id, self.loss_after_s)
                self.transport.withdraw_alive(self.agent_id)
            else:
                self._vehicle_back()
                self.transport.declare_alive(self.agent_id)
        return lost

    def _vehicle_back(self) -> None:
        """Log a vehicle's return; one that restarted (disarmed) is armed again if the
        agent reclaims OFFBOARD."""
        log.info("agent %d: vehicle is back", self.agent_id)
        if self.options.reclaim_offboard and not self.vehicle.armed:
            self._take_off_again()

    def _take_off_again(self) -> bool:
        """A vehicle on the ground again (it restarted, or its failsafe landed it): the
        whole take-off and OFFBOARD once more. True if it is back in OFFBOARD."""
        try:
            self.flight.took_off = False
            if self.flight.prepare(self._stop) and self.flight.take_off(self._stop):
                self.flight.enter_offboard()
                log.info("agent %d: vehicle re-armed, taken off and in OFFBOARD",
                         self.agent_id)
                return True
        except SwarmError as err:
            log.warning("agent %d: could not take the vehicle up again: %s",
                        self.agent_id, err)
        return False

    def reform_graph(self, t: float, neighbours: dict) -> None:
        """Ranked graphs: leave out members silent too long, re-form the row from who is
        alive, and subscribe to whom the new row hears (silent members stay subscribed:
        a fresh state brings them back)."""
        memory = self.memory
        now_silent = self.silence.update(t, set(memory.context.heard_ids) | self.silent,
                                         neighbours)
        if now_silent != self.silent:
            self._report_silent(self.silent, now_silent)
        self.silent = now_silent
        ctx = agent_logic.reformed_context(memory.context, self.sc,
                                           self.transport.alive_members() - self.silent)
        if ctx is not memory.context or self.subscribed != set(ctx.heard_ids) | self.silent:
            if ctx is not memory.context:
                self._report_graph(memory.context, ctx)
            self.subscribed = set(ctx.heard_ids) | self.silent
            self.transport.subscribe_states(sorted(self.subscribed))
            self.memory = replace(memory, context=ctx)

    def note_heard(self, neighbours: dict) -> None:
        """Log each neighbour that starts to be heard, or falls silent (stale)."""
        if neighbours.keys() == self.heard:
            return
        now_heard = set(neighbours)
        for j in sorted(now_heard - self.heard):
            log.info("agent %d: neighbour %d is heard", self.agent_id, j)
        for j in sorted(self.heard - now_heard):
            log.warning("agent %d: neighbour %d is silent (stale > %.1f s); treated as on "
                        "target", self.agent_id, j, self.options.staleness_s)
        self.heard = now_heard

    def sense(self, t: float, position: tuple[float, float], neighbours: dict) -> None:
        """A sensing instant: step the policy on the latest reading if it is fresh (else
        on none: the reference is kept), and schedule the next instant."""
        self.t_sense += self.sense_period
        if self.t_sense < t:
            self.t_sense = t + self.sense_period
        msg = self.transport.latest_sensor()
        fresh = msg is not None and t - msg.stamp <= SENSOR_FRESH_PERIODS * self.sense_period
        if fresh != self.sensor_ok:
            if fresh:
                log.info("agent %d: sensor readings arriving", self.agent_id)
            else:
                log.warning("agent %d: no fresh sensor reading; keeping reference",
                            self.agent_id)
            self.sensor_ok = fresh
        reading = (msg.concentration, msg.detected, np.array(msg.wind)) if fresh else None
        self.memory = agent_logic.sensing_step(self.sc, self.agent_id, self.memory, t,
                                               position, reading, neighbours, self.rng)

    def report_drops(self, t: float) -> None:
        """Every DROP_REPORT_PERIOD_S, log the transport's drop counters if they grew."""
        if t < self.t_report:
            return
        self.t_report = t + DROP_REPORT_PERIOD_S
        drops = self.transport.dropped
        if drops != self.last_drops:
            log.warning("agent %d: dropped messages so far: %s", self.agent_id, drops)
            self.last_drops = drops

    def reclaim_offboard(self, t: float) -> bool:
        """If the vehicle left OFFBOARD (its failsafe, or a pilot), say so once, and every
        reclaim_offboard_s try to enter it again. True: this tick was spent trying."""
        mode = self.vehicle.mode
        if not self.vehicle.armed:
            # Landed and disarmed by its failsafe or a pilot (PX4 then reports the mode
            # chosen before, OFFBOARD): a person's call to take it up again, not the
            # agent's. A vehicle that restarted is taken up again: judged lost and back
            # (_vehicle_back), or found disarmed right after a gap in its telemetry that
            # a landing, seconds of descent heard all along, never makes.
            if (not self.grounded and self.options.reclaim_offboard
                    and t - self.t_vehicle_gap <= RESTART_WINDOW_S):
                log.warning("agent %d: vehicle disarmed on the ground right after a gap in "
                            "its telemetry: it restarted; taking it up again", self.agent_id)
                self.t_vehicle_gap = -np.inf
                return self._take_off_again() or True
            if not self.grounded:
                log.warning("agent %d: vehicle landed and disarmed (mode %s): not taking it "
                            "up again", self.agent_id, mode)
                self.grounded = True
            return False
        self.grounded = False
        if mode is None or mode == "OFFBOARD":
            return False
        if not self.left_offboard:
            log.warning("agent %d: vehicle left OFFBOARD (now %s)", self.agent_id, mode)
            self.left_offboard = True
        options = self.options
        if not options.reclaim_offboard or t - self.t_reclaim < options.reclaim_offboard_s:
            return False
        self.t_reclaim = t
        try:
            self.flight.enter_offboard(prestream_s=0.3)
            log.info("agent %d: back in OFFBOARD", self.agent_id)
            self.left_offboard = False
        except SwarmError as err:
            log.warning("agent %d: could not re-enter OFFBOARD: %s", self.agent_id, err)
        return True

    def control(self, t: float, position: tuple[float, float], neighbours: dict,
                altitude: float = 0.0) -> None:
        """The controller's step; the state (with the altitude above home, m) published,
        then the setpoint sent. The memory is left as it is: a tick changes only what it
        publishes (``agent_logic.control_tick``)."""
        out = agent_logic.control_tick(self.memory, t, position, neighbours)
        # The state first: its out-neighbours' next ticks wait on it, the vehicle's 200 Hz
        # physics does not notice the tens of microseconds.
        self.transport.publish_state_payload(
            self.agent_id, agent_logic.tick_payload(self.agent_id, self.memory, out, self.seq,
                                                    t, position, altitude))
        self.stats.publish_lag.add(self.clock.now() - t)
        self.flight.setpoint(out.ux, out.uy)
        self.seq += 1
        self.stats.ticks_flown += 1

    def schedule_next(self, t: float, stop: StopFlag) -> None:
        """The next tick one period on; a tick that ended after it was due is an overrun
        (unless past the scenario's end or told to stop), and the schedule skips ahead."""
        self.t_next += self.period
        now = self.clock.now()
        if self.t_next >= now:
            return
        if t >= self.sc.duration_s:
            self.stats.overruns_after_end += 1
        elif not stop.is_set():
            self.stats.count_overrun(t)
        self.t_next = next_tick(now, self.period, self.phase)

    # -- the finish ------------------------------------------------------------------

    def finish(self) -> None:
        """Bring the vehicle down as options.on_end says (not a lost one: each command
        would only time out); a failed step is logged and kept in flight_failed."""
        aid = self.agent_id
        silent_for = min(self.vehicle.silence_s(), self.clock.now() - self.listening_since)
        self.vehicle_lost = self.vehicle_lost or silent_for > self.loss_after_s
        log.info("agent %d: stopping (%s); %d overruns; drops %s; vehicle link %s", aid,
                 "vehicle lost: not commanding it" if self.vehicle_lost
                 else f"on end: {self.options.on_end}",
                 self.stats.overruns, self.transport.dropped, self.link_counters())
        if self.vehicle_lost:
            log.error("agent %d: vehicle lost at exit (silent for > %.1f s)", aid,
                      self.loss_after_s)
            return
        try:
            self.flight.end()
        except SwarmError as err:
            self.flight_failed = str(err)
            log.error("agent %d: %s", aid, err)

    def link_counters(self) -> dict[str, int]:
        """The vehicle link's counters (frames not used, rejected, ...), copied while its
        reader thread may still count."""
        for _ in range(3):
            try:
                return dict(sorted(getattr(self.vehicle, "counters", {}).items()))
            except RuntimeError:  # changed size during the copy: copy again
                continue
        return {}

    def stats_report(self) -> dict[str, Any]:
        """The loop's stats with the transport's latencies (see AgentLoopStats.report)."""
        report = self.stats.report(self.sc.rates.control_hz, self.clock.time_scale,
                                   self.transport.state_latencies,
                                   self.transport.put_latencies,
                                   self.transport.arrival_latencies)
        report.update({"on_end": self.options.on_end,
                       "landed_and_disarmed": self.flight.landed_and_disarmed,
                       "flight_failed": self.flight_failed})
        return report

    # -- helpers ---------------------------------------------------------------------

    def _position(self) -> tuple[float, float]:
        """The vehicle's latest position in the swarm frame, (2,) m."""
        fix = self.vehicle.latest_position()
        return self.flight.to_swarm(fix.north, fix.east)

    def _hold_still(self) -> None:
        try:
            self.flight.setpoint(0.0, 0.0)
        except SwarmError:
            pass  # the link is what failed; its loss is already reported

    def _report_graph(self, old, new) -> None:
        """Log a re-formed graph row; a pinning taken over says it may lead a split part."""
        aid = self.agent_id
        was_pinned = old.h_ii > len(old.neighbour_ids)
        pinned = new.h_ii > len(new.neighbour_ids)
        decision = ("" if new.decision_ids is None else
                    f"; its decision hears {list(new.decision_ids)} "
                    f"(was {list(old.decision_ids)})")
        log.info("agent %d: graph re-formed: hears %s (was %s)%s%s", aid,
                 list(new.neighbour_ids), list(old.neighbour_ids),
                 "; pinned" if pinned else "", decision)
        if pinned and not was_pinned and aid > 1:
            log.warning("agent %d: pinned now: no member below id %d is alive to it, so it "
                        "hears the virtual leader and leads the agents that hear it (if the "
                        "swarm is split, its part)", aid, aid)

    def _report_silent(self, old: frozenset[int], new: frozenset[int]) -> None:
        for j in sorted(new - old):
            log.warning("agent %d: member %d is silent (no fresh state for %.1f s) though "
                        "its liveliness token remains: left out of the graph until it is "
                        "heard again", self.agent_id, j, self.options.silent_after_s)
        for j in sorted(old - new):
            log.info("agent %d: member %d is heard again: back in the graph", self.agent_id, j)


__all__ = [
    "MAX_OVERRUN_TIMES",
    "VEHICLE_LOSS_WALL_FLOOR_S",
    "AgentLoop",
    "AgentLoopOptions",
    "AgentLoopStats",
    "LoopClock",
    "StopFlag",
]
