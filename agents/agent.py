"""The agent process: `swarm agent --id N` (a thin shell over swarm.runtime.agent_logic).

It connects to its vehicle over MAVLink (waits for the heartbeat, streams
setpoints, arms, enters OFFBOARD, checks ACKs and the reported mode) and to
Zenoh. Every sensing instant it steps its scenario's [method] policy (the
batch simulator's policy objects, N = 1) on its latest sensor reading; every
control tick it runs the sliding-mode controller (or, for the baselines, the
waypoint follower) on its latest telemetry position and its in-neighbours'
latest fresh states, sends the velocity setpoint and publishes its state.
SIGINT/SIGTERM: hold, disarm, close, exit 0. Bad arguments or config: one clear
line, exit 2. Link failure: exit 1.
"""

from __future__ import annotations

import argparse
import logging
import sys
import threading
import time
from collections import deque
from dataclasses import replace
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from swarm.app import shell
from swarm.core.errors import ConfigError, LinkError, SwarmError
from swarm.core.membership import SilentMembers
from swarm.core.schedule import next_tick, tick_phase
from swarm.mavlink.keys import key_file_warning, refuse_key_on_argv, signing_key_from
from swarm.net.netconfig import NetworkConfig
from swarm.runtime import agent_logic
from swarm.runtime.clock import SimClock
from swarm.runtime.loopstats import BoundedStats

#: The default vehicle-loss timeout is never shorter than this, wall s (MAVSDK's 3 s):
#: on a busy 2-core host a simulated vehicle's telemetry pauses for over 1 s at times.
VEHICLE_LOSS_WALL_FLOOR_S = 3.0
#: A gap between two control ticks longer than this, wall s, is a stall of the agent itself.
STALL_WALL_S = 0.25
#: The stats file keeps the times of this many first and this many latest overruns
#: (the count is always whole).
MAX_OVERRUN_TIMES = 16
log = logging.getLogger("swarm.agent")


class AgentConfig(BaseModel):
    """Everything one agent process needs; also its command line (``swarm.app.shell``)."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    agent_id: int = Field(ge=1, le=255, description="agent id, 1-based; also the MAVLink "
                          "system id", json_schema_extra={"flag": "--id", "env": "AGENT_ID",
                                                          "metavar": "N"})
    scenario: str = Field("plume-consensus", description="built-in scenario name or TOML file",
                          json_schema_extra={"env": "SCENARIO", "metavar": "NAME_OR_FILE"})
    mavlink_listen: str | None = Field(
        None, description="HOST:PORT this agent binds for MAVLink (default 0.0.0.0:"
        "PORT_BASE+id-1, the PX4 SITL offboard port)", json_schema_extra={"metavar": "HOST:PORT"})
    vehicle_address: str | None = Field(
        None, description="HOST:PORT of the vehicle (default: learned from its packets; with "
        "a signing key 127.0.0.1:PORT_BASE+40+id-1, and only that address is heard)",
        json_schema_extra={"flag": "--vehicle", "metavar": "HOST:PORT"})
    port_base: int = Field(14540, ge=1, le=65535 - 255, description="PX4 offboard port base",
                           json_schema_extra={"env": "PORT_BASE", "metavar": "P"})
    signing_key: str | None = Field(
        None, pattern=r"^[0-9A-Fa-f]{64}$", repr=False, description="MAVLink 2 signing key, 64 "
        "hex characters (never a command-line option: read from --signing-key-file or env "
        "MAVLINK_SIGNING_KEY)", json_schema_extra={"metavar": "HEX"})
    signing_key_file: str | None = Field(
        None, description="file holding the 32-byte MAVLink 2 signing key as 64 hex "
        "characters, mode 0600 (or set env MAVLINK_SIGNING_KEY to the hex); with a key the "
        "link talks only to --vehicle (default 127.0.0.1:PORT_BASE+40+id-1)",
        json_schema_extra={"metavar": "PATH"})
    epoch: float | None = Field(None, description="UNIX time of sim t = 0 shared by the launch "
                                "(default: now)", json_schema_extra={"env": "SWARM_EPOCH",
                                                                     "metavar": "UNIX_S"})
    time_scale: float = Field(1.0, gt=0.0, le=1000.0, description="sim seconds per wall second "
                              "(real vehicles need 1)",
                              json_schema_extra={"env": "TIME_SCALE", "metavar": "X"})
    staleness_s: float = Field(1.0, gt=0.0, description="ignore neighbour data older than this, "
                               "sim s", json_schema_extra={"metavar": "S"})
    silent_after_s: float = Field(
        3.0, gt=0.0, description="ranked graphs: a member heard before whose state has been "
        "stale this long is left out of the graph though its liveliness token remains (a "
        "hung process), until it is heard again; sim s", json_schema_extra={"metavar": "S"})
    inverse: Literal["local", "distributed"] | None = Field(
        None, description="form of (Lambda H)^-1 (default: the scenario's; centralised "
        "becomes distributed)")
    duration_s: float | None = Field(None, gt=0.0, description="stop after this sim time, s "
                                     "(default: run until signalled)",
                                     json_schema_extra={"metavar": "S"})
    reclaim_offboard: bool = Field(
        True, description="do not re-enter OFFBOARD when the vehicle leaves it (its "
        "offboard-loss failsafe, or a pilot taking over); default: retry",
        json_schema_extra={"flag": "--no-reclaim"})
    reclaim_offboard_s: float = Field(
        5.0, gt=0.0, description="re-enter OFFBOARD this often after the vehicle left it, sim s",
        json_schema_extra={"flag": "--reclaim-every", "metavar": "S"})
    spread_ticks: bool = Field(
        True, description="tick at t = k / control_hz like every other agent of the launch, "
        "all at once; default: at an offset of this agent's own within the period "
        "(golden-ratio spread by id), so that a host with fewer cores than agents is not "
        "asked for every tick at the same instant", json_schema_extra={"flag": "--aligned-ticks"})
    stats_file: str | None = Field(
        None, description="write loop timing, CPU, memory and neighbour latency as JSON here "
        "at exit (used by `swarm bench system`)", json_schema_extra={"metavar": "PATH"})
    heartbeat_timeout_s: float = Field(15.0, gt=0.0, description="wall s to wait for the "
                                       "vehicle's first heartbeat and position",
                                       json_schema_extra={"metavar": "S"})
    vehicle_timeout_s: float | None = Field(
        None, gt=0.0, description="sim s without a heartbeat or telemetry after which the "
        "vehicle is lost: the agent stops publishing its state (never a frozen position) "
        "and withdraws its liveliness until it returns; lost at exit = exit 1 (default: 1 s "
        "sim but never under 3 wall s, MAVSDK's timeout, since a busy host delays "
        "telemetry; a value given is used as it is)", json_schema_extra={"metavar": "S"})
    network: NetworkConfig = NetworkConfig()


def _validated(config: AgentConfig):
    from swarm.app.scenarios import load_scenario

    sc = load_scenario(config.scenario)
    if config.agent_id > sc.n_agents:
        raise ConfigError(f"--id: agent {config.agent_id} does not exist in scenario "
                          f"{sc.name!r} ({sc.n_agents} agents)")
    if config.inverse is not None:
        sc = sc.model_copy(update={"gains": sc.gains.model_copy(
            update={"inverse": config.inverse})})
    return sc


def run(config: AgentConfig, stop_event: threading.Event | None = None,
        transport=None, vehicle=None) -> int:
    """Fly one agent until stop_event, the scenario's duration, or a signal. Returns 0."""
    sc = _validated(config)
    stop = stop_event or threading.Event()
    clock = SimClock(config.epoch if config.epoch is not None else time.time(),
                     config.time_scale)
    aid = config.agent_id
    if transport is None:
        from swarm.net.acl import agent_name
        from swarm.net.zenoh_transport import ZenohTransport

        # Under access control an agent may watch only its in-neighbours' tokens.
        transport = ZenohTransport(config.network, identity=agent_name(aid),
                                   watch_all_alive=False)
    # Neighbour states stamped beyond the clock tolerance in the future are dropped.
    transport.sim_clock = clock.now
    if vehicle is None:
        from swarm.mavlink.link import MavlinkVehicleLink

        key = bytes.fromhex(config.signing_key) if config.signing_key else None
        if key is not None and config.signing_key_file is not None:
            warning = key_file_warning(config.signing_key_file)
            if warning is not None:
                log.warning("agent %d: %s", aid, warning)
        vehicle = MavlinkVehicleLink(
            aid, listen=config.mavlink_listen, vehicle=config.vehicle_address,
            port_base=config.port_base, signing_key=key, clock=clock.now,
        )
    rng = np.random.default_rng(np.random.SeedSequence([sc.seed, aid]))
    with transport:
        with vehicle:
            return _fly(sc, config, clock, transport, vehicle, stop, rng)


def _await_vehicle(vehicle, timeout_s: float, stop: threading.Event) -> bool:
    """Wait up to timeout_s (wall) for the vehicle's heartbeat and first LOCAL_POSITION_NED.

    Waits in short slices so that SIGINT/SIGTERM (``stop``) ends the wait at once: a
    launcher killed while its agents wait must not leave them waiting. False if stopped;
    raises LinkError when the vehicle stays silent.
    """
    if vehicle.wait_heartbeat(timeout=timeout_s, stop=stop) is None:
        return False
    deadline = time.monotonic() + timeout_s
    while vehicle.latest_position() is None:
        if stop.is_set():
            return False
        if time.monotonic() > deadline:
            raise LinkError(f"vehicle {vehicle.agent_id} sends no LOCAL_POSITION_NED")
        stop.wait(0.02)
    return True


def _fly(sc, config, clock, transport, vehicle, stop, rng) -> int:
    aid = config.agent_id
    start_row = agent_logic.agent_context(sc, aid)
    nbr_ids = list(start_row.heard_ids)
    ranked = sc.graph.policy == "ranked"
    transport.declare_alive(aid)
    if ranked:  # the graph re-forms from who is alive among the lower ids
        transport.watch_alive(agent_logic.candidate_ids(sc, aid))
    transport.subscribe_states(nbr_ids)
    subscribed = set(nbr_ids)
    silence = SilentMembers(config.silent_after_s)
    silent: frozenset[int] = frozenset()
    plume_mode = sc.mode == "plume"
    if plume_mode:
        transport.subscribe_sensor(aid)
    log.info("agent %d: in-neighbours %s (states heard: %s); waiting for vehicle heartbeat",
             aid, list(start_row.neighbour_ids), nbr_ids)
    if not _await_vehicle(vehicle, config.heartbeat_timeout_s, stop):
        log.info("agent %d: stopped before the vehicle answered; it was never armed", aid)
        return 0
    # Everything slow comes before OFFBOARD: from then on the vehicle fails safe after
    # COM_OF_LOSS_T (1 s) without a setpoint. On a host whose cores are all taken (64
    # agents starting at once) the collection below took over a second of wall time,
    # and every vehicle of such a launch left OFFBOARD once, about 1 s after entering it.
    fix = vehicle.latest_position()  # disarmed, the vehicle stands still
    memory = agent_logic.initial_memory(sc, aid, np.array([fix.north, fix.east]), rng)
    _warm_up_tick(sc, aid, memory, np.array([fix.north, fix.east]))
    shell.freeze_startup_objects()
    if stop.is_set():  # a signal during that work: the vehicle was never armed
        log.info("agent %d: stopped before arming; the vehicle was never armed", aid)
        return 0
    vehicle.arm()
    if stop.is_set():  # a signal during arming: do not take OFFBOARD, land in the hold below
        log.info("agent %d: stopped while arming", aid)
    else:
        vehicle.set_offboard()
        log.info("agent %d: armed, OFFBOARD", aid)
    period = 1.0 / sc.rates.control_hz
    sense_period = 1.0 / sc.rates.sensing_hz
    phase = tick_phase(aid, period) if config.spread_ticks else 0.0
    t_next = next_tick(max(clock.now(), 0.0), period, phase)
    if clock.now() < 0:  # wait for the launch's t = 0 while holding still
        while clock.now() < 0 and not stop.is_set():
            vehicle.send_velocity(0.0, 0.0)
            # t = 0 may pass while the setpoint is sent: never a negative sleep.
            time.sleep(max(0.0, min(0.1, -clock.wall_seconds(clock.now()))))
    t_sense = clock.now()
    seq = 0
    heard: set[int] = set()
    sensor_ok: bool | None = None
    overruns = 0
    # Sim s of the first and of the latest overruns (MAX_OVERRUN_TIMES of each). Ticks past
    # the scenario's end overrun while a launched swarm is being stopped: counted apart.
    overruns_after_end = 0
    first_overrun_times: list[float] = []
    latest_overrun_times: deque[float] = deque(maxlen=MAX_OVERRUN_TIMES)
    t_report = 0.0
    last_drops: dict[str, int] = {}
    lateness = BoundedStats()  # wall s each tick woke after its schedule
    publish_lag = BoundedStats()  # sim s from a tick's stamp to its state's put
    # sim s since the link took in the position each tick flies on (read from the socket
    # by the tick's pump): gaps in the vehicle's 30 Hz telemetry show (up to 33 ms is its
    # spacing; more is a lagging simulator), a datagram's wait in the socket does not
    position_age = BoundedStats(bin_s=1e-3, max_s=5.0)
    t_reclaim = -np.inf
    left_offboard = False
    vehicle_lost = False
    # Sim s of silence that mean a lost vehicle: the option as given, else 1 s sim but at
    # least VEHICLE_LOSS_WALL_FLOOR_S of wall time.
    loss_after_s = (config.vehicle_timeout_s if config.vehicle_timeout_s is not None else
                    max(1.0, VEHICLE_LOSS_WALL_FLOOR_S * clock.time_scale))
    # The vehicle can be called silent only for as long as this process was listening:
    # after a stall of its own (a busy host deschedules it), the datagrams queued in the
    # socket are not read yet, and the silence clock restarts from the wake-up.
    stall_s = STALL_WALL_S * clock.time_scale
    listening_since = t_last_tick = clock.now()
    wall_start, cpu_start = time.monotonic(), time.process_time()
    if config.stats_file:
        transport.latency_clock = clock.now
    try:
        while not stop.is_set():
            clock.sleep_until(t_next)
            # Telemetry queued while asleep is read here, not by a thread woken per datagram.
            vehicle.pump()
            t = clock.now()
            lateness.add(clock.wall_seconds(t - t_next))
            if config.duration_s is not None and t >= config.duration_s:
                break
            if t - t_last_tick > stall_s:
                listening_since = t
            t_last_tick = t
            lost = min(vehicle.silence_s(), t - listening_since) > loss_after_s
            if lost != vehicle_lost:
                vehicle_lost = lost
                _report_vehicle(aid, vehicle, lost, config, loss_after_s)
                # Absent while the vehicle is: neighbours and the launcher see it go.
                if lost:
                    transport.withdraw_alive(aid)
                else:
                    transport.declare_alive(aid)
            if lost:
                # Nothing to publish but a frozen position; the vehicle, if it only lost
                # its downlink, is asked to stand still.
                _hold_still(vehicle)
                t_next = max(t_next + period, clock.now())
                continue
            neighbours = transport.latest_states(t, config.staleness_s)
            if ranked:
                now_silent = silence.update(t, set(memory.context.heard_ids) | silent,
                                            neighbours)
                if now_silent != silent:
                    _report_silent(aid, silent, now_silent, config.silent_after_s)
                silent = now_silent
                ctx = agent_logic.reformed_context(memory.context, sc,
                                                   transport.alive_members() - silent)
                if ctx is not memory.context or subscribed != set(ctx.heard_ids) | silent:
                    if ctx is not memory.context:
                        _report_graph(aid, memory.context, ctx)
                    # Silent members stay subscribed: a fresh state brings them back.
                    subscribed = set(ctx.heard_ids) | silent
                    transport.subscribe_states(subscribed)
                    memory = replace(memory, context=ctx)
            fix = vehicle.latest_position()
            position_age.add(t - fix.stamp)
            position = np.array([fix.north, fix.east])
            now_heard = set(neighbours)
            if now_heard != heard:
                for j in sorted(now_heard - heard):
                    log.info("agent %d: neighbour %d is heard", aid, j)
                for j in sorted(heard - now_heard):
                    log.warning("agent %d: neighbour %d is silent (stale > %.1f s); "
                                "treated as on target", aid, j, config.staleness_s)
                heard = now_heard
            if plume_mode and t >= t_sense:
                t_sense += sense_period
                if t_sense < t:
                    t_sense = t + sense_period
                msg = transport.latest_sensor()
                fresh = msg is not None and t - msg.stamp <= 2.5 * sense_period
                if fresh != sensor_ok:
                    if fresh:
                        log.info("agent %d: sensor readings arriving", aid)
                    else:
                        log.warning("agent %d: no fresh sensor reading; keeping reference",
                                    aid)
                    sensor_ok = fresh
                reading = ((msg.concentration, msg.detected, np.array(msg.wind))
                           if fresh else None)
                memory = agent_logic.sensing_step(sc, aid, memory, t, position, reading,
                                                  neighbours, rng)
            if t >= t_report:
                t_report = t + 5.0
                drops = transport.dropped
                if drops != last_drops:
                    log.warning("agent %d: dropped messages so far: %s", aid, drops)
                    last_drops = drops
            mode = vehicle.mode
            if mode is not None and mode != "OFFBOARD":
                if not left_offboard:
                    log.warning("agent %d: vehicle left OFFBOARD (now %s)", aid, mode)
                    left_offboard = True
                if config.reclaim_offboard and t - t_reclaim >= config.reclaim_offboard_s:
                    t_reclaim = t
                    try:
                        vehicle.set_offboard(prestream_s=0.3)
                        log.info("agent %d: back in OFFBOARD", aid)
                        left_offboard = False
                    except SwarmError as err:
                        log.warning("agent %d: could not re-enter OFFBOARD: %s", aid, err)
                    t_next = clock.now()
                    continue
            memory, out = agent_logic.control_step(sc, aid, memory, t, position, neighbours)
            # The state first: its out-neighbours' next ticks wait on it, the vehicle's
            # 200 Hz physics does not notice the tens of microseconds.
            transport.publish_state_payload(
                aid, agent_logic.state_payload(sc, aid, memory, seq, t, position))
            publish_lag.add(clock.now() - t)
            vehicle.send_velocity(float(out.u[0, 0]), float(out.u[0, 1]))
            seq += 1
            t_next += period
            if t_next < clock.now():
                # A tick past the scenario's end, or told to stop while it ran, is the run's
                # end, not a control overrun: a whole swarm stopping at once takes the CPU
                # from the ticks still running.
                if t >= sc.duration_s:
                    overruns_after_end += 1
                elif not stop.is_set():
                    overruns += 1
                    if len(first_overrun_times) < MAX_OVERRUN_TIMES:
                        first_overrun_times.append(round(t, 3))
                    else:
                        latest_overrun_times.append(round(t, 3))
                t_next = next_tick(clock.now(), period, phase)
    finally:
        vehicle_lost = vehicle_lost or (
            min(vehicle.silence_s(), clock.now() - listening_since) > loss_after_s)
        log.info("agent %d: stopping (%s); %d overruns; drops %s; vehicle link %s", aid,
                 "vehicle lost: not commanding it" if vehicle_lost else "hold, disarm",
                 overruns, transport.dropped, _link_counters(vehicle))
        if config.stats_file:
            _write_stats(config.stats_file, sc, lateness, overruns, wall_start, cpu_start,
                         list(transport.state_latencies), config.time_scale, publish_lag,
                         list(transport.put_latencies),
                         first_overrun_times + list(latest_overrun_times), overruns_after_end,
                         position_age)
        # A lost vehicle would only time out each command (seconds apiece).
        actions = () if vehicle_lost else (vehicle.hold, lambda: vehicle.disarm(force=True))
        for action in actions:
            try:
                action()
            except SwarmError as err:
                log.warning("agent %d: %s", aid, err)
    if vehicle_lost:
        log.error("agent %d: vehicle lost at exit (silent for > %.1f s)", aid, loss_after_s)
        return shell.EXIT_LINK_FAILURE
    return shell.EXIT_OK


def _link_counters(vehicle) -> dict[str, int]:
    """The vehicle link's counters (frames not used, rejected, ...), copied while its
    reader thread may still count."""
    for _ in range(3):
        try:
            return dict(sorted(getattr(vehicle, "counters", {}).items()))
        except RuntimeError:  # changed size during the copy: copy again
            continue
    return {}


def _warm_up_tick(sc, aid: int, memory, position: np.ndarray) -> None:
    """Run the control tick's pure steps once, results dropped, so that their first run
    (lazy imports, first calls) is not the first tick in OFFBOARD. Neither step draws
    on the planning rng: the flight is the same with or without this."""
    warm, _ = agent_logic.control_step(sc, aid, memory, 0.0, position, {})
    agent_logic.state_payload(sc, aid, warm, 0, 0.0, position)


def _report_vehicle(aid: int, vehicle, lost: bool, config: AgentConfig,
                    loss_after_s: float) -> None:
    """Log a vehicle loss once, and its return; a returning vehicle that restarted
    (disarmed) is armed again if the agent reclaims OFFBOARD."""
    if lost:
        log.warning("agent %d: vehicle silent for > %.1f s (no heartbeat or telemetry); "
                    "not publishing state until it returns", aid, loss_after_s)
        return
    log.info("agent %d: vehicle is back", aid)
    if config.reclaim_offboard and not vehicle.armed:
        try:
            vehicle.arm()
            log.info("agent %d: vehicle re-armed", aid)
        except SwarmError as err:
            log.warning("agent %d: could not re-arm the vehicle: %s", aid, err)


def _report_graph(aid: int, old, new) -> None:
    """Log a re-formed graph row; a pinning taken over says it may lead a split part."""
    was_pinned = old.h_ii > len(old.neighbour_ids)
    pinned = new.h_ii > len(new.neighbour_ids)
    decision = ("" if new.decision_ids is None else
                f"; its decision hears {list(new.decision_ids)} (was {list(old.decision_ids)})")
    log.info("agent %d: graph re-formed: hears %s (was %s)%s%s", aid, list(new.neighbour_ids),
             list(old.neighbour_ids), "; pinned" if pinned else "", decision)
    if pinned and not was_pinned and aid > 1:
        log.warning("agent %d: pinned now: no member below id %d is alive to it, so it "
                    "hears the virtual leader and leads the agents that hear it (if the "
                    "swarm is split, its part)", aid, aid)


def _report_silent(aid: int, old: frozenset[int], new: frozenset[int], after_s: float) -> None:
    for j in sorted(new - old):
        log.warning("agent %d: member %d is silent (no fresh state for %.1f s) though its "
                    "liveliness token remains: left out of the graph until it is heard again",
                    aid, j, after_s)
    for j in sorted(old - new):
        log.info("agent %d: member %d is heard again: back in the graph", aid, j)


def _hold_still(vehicle) -> None:
    try:
        vehicle.send_velocity(0.0, 0.0)
    except SwarmError:
        pass  # the link is what failed; its loss is already reported


def _write_stats(path, sc, lateness: BoundedStats, overruns, wall_start, cpu_start,
                 latencies, scale, publish_lag: BoundedStats, put_latencies=(),
                 overrun_times=(), overruns_after_end: int = 0,
                 position_age: BoundedStats | None = None):
    """Loop timing, CPU and memory of this process, neighbour-state latency (JSON).

    publish_lag: sim s from each tick's stamp to its state's put (the sender's share
    of a neighbour's latency); put_latencies: wall s from a neighbour's put to its
    acceptance here (the network's and this receiver's share); overrun_times: sim s of
    the ticks that overran (the first and the latest MAX_OVERRUN_TIMES), to tell a
    start-up's overruns from the steady run's; overruns_after_end: ticks at or past the
    scenario's duration that overran (not in overruns); position_age: sim s from the
    link's taking in of the position each tick used (its read from the socket) to the
    tick."""
    import json
    import resource

    wall = time.monotonic() - wall_start
    lat = np.array(latencies) / scale * 1e3 if latencies else np.zeros(0)
    put = np.array(put_latencies) * 1e3 if len(put_latencies) else np.zeros(0)
    stats = {
        "control_hz_sim": sc.rates.control_hz,
        "time_scale": scale,
        "ticks": lateness.count,
        "achieved_hz_wall": lateness.count / wall if wall > 0 else 0.0,
        "jitter_ms_p50": lateness.percentile(50) * 1e3,
        "jitter_ms_p99": lateness.percentile(99) * 1e3,
        "jitter_ms_max": lateness.max * 1e3,
        "overruns": overruns,
        "overrun_times_s": list(overrun_times),
        "overruns_after_end": overruns_after_end,
        "cpu_fraction": (time.process_time() - cpu_start) / wall if wall > 0 else 0.0,
        "max_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
        "neighbour_latency_ms_p50": float(np.percentile(lat, 50)) if lat.size else None,
        "neighbour_latency_ms_p99": float(np.percentile(lat, 99)) if lat.size else None,
        "neighbour_messages": int(lat.size),
        "put_latency_ms_p50": float(np.percentile(put, 50)) if put.size else None,
        "put_latency_ms_p99": float(np.percentile(put, 99)) if put.size else None,
        "publish_lag_ms_p50": publish_lag.percentile(50) / scale * 1e3,
        "publish_lag_ms_p99": publish_lag.percentile(99) / scale * 1e3,
    }
    if position_age is not None and position_age.count:
        stats.update({
            "position_age_ms_p50": position_age.percentile(50) / scale * 1e3,
            "position_age_ms_p99": position_age.percentile(99) / scale * 1e3,
            "position_age_ms_max": position_age.max / scale * 1e3,
        })
    with open(path, "w") as fh:
        json.dump(stats, fh, indent=2)


def build_parser(prog: str = "swarm agent") -> tuple[argparse.ArgumentParser, list]:
    """The agent's command line, built from AgentConfig: (parser, option specs)."""
    p = shell.OneLineParser(
        prog=prog, description="Run one agent: decision, planning and sliding-mode control; "
        "neighbour states over Zenoh, velocity setpoints to its vehicle over MAVLink. "
        "SIGINT/SIGTERM: hold, disarm, exit 0; link failure: exit 1; bad input: exit 2.")
    specs = shell.add_model_options(p, AgentConfig, skip=_NOT_OPTIONS)
    refuse_key_on_argv(p)
    shell.add_log_option(p)
    return p, specs


#: AgentConfig fields that must not be options: a key on argv is visible in `ps`.
_NOT_OPTIONS = ("signing_key",)


def _signing_key_from_file_or_env(data: dict, ns: argparse.Namespace) -> dict:
    """Fill signing_key from --signing-key-file, else from env MAVLINK_SIGNING_KEY."""
    key = signing_key_from(data.get("signing_key_file"))
    if key is not None:
        data["signing_key"] = key.hex()
    return data


def main(argv: list[str] | None = None) -> int:
    parser, specs = build_parser()

    def parse():
        config, ns = shell.parse_model(AgentConfig, parser, specs, argv,
                                       prepare=_signing_key_from_file_or_env)
        _validated(config)  # the scenario exists, has this agent, and its graph is sound
        return config, ns

    return shell.run_process(parser.prog, parse, lambda config, stop: run(config, stop))


__all__ = ["AgentConfig", "build_parser", "main", "run"]


if __name__ == "__main__":
    sys.exit(main())
