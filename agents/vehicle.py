"""The vehicle process: `swarm vehicle --id N`, a simulated PX4-like quadrotor on UDP.

A thin shell over ``swarm.mavlink.vehicle`` (the PX4 state machine, physics and
MAVLink codec): this module owns the socket, the loop on the launch's shared
sim clock, and the command line. See ``swarm.mavlink.vehicle`` for the
behaviour it mirrors from PX4.

Ports follow PX4 SITL's offboard-API convention: instance i (default agent id - 1)
listens on udp 14580 + i and sends to 14540 + i, where the offboard program
(MAVSDK, MAVROS, ``swarm.mavlink.link.MavlinkVehicleLink``) listens. Like PX4 it
also answers whoever sends it valid MAVLink, so a ground station that connects
to the listen port is served too.
"""

from __future__ import annotations

import argparse
import logging
import os
import re
import select
import socket
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable, Sequence

from swarm.app import shell
from swarm.core.errors import ConfigError, LinkError
from swarm.mavlink.keys import (
    SIGNING_KEY_ENV,
    SigningState,
    key_file_warning,
    load_signing_state,
    refuse_key_on_argv,
    save_signing_state,
    signing_key_from,
)
from swarm.mavlink.physics import FleetPhysics
from swarm.mavlink.px4 import parse_udp_address
from swarm.mavlink.vehicle import (
    _MAX_PEERS,
    _PEER_TIMEOUT_S,
    VehicleConfig,
    VehicleEndpoint,
)
from swarm.runtime.clock import SimClock

log = logging.getLogger("agents.vehicle")


# --------------------------------------------------------------------------- the UDP loop


def _resolve(address: tuple[str, int]) -> tuple[str, int]:
    host, port = address
    try:
        info = socket.getaddrinfo(host, port, socket.AF_INET, socket.SOCK_DGRAM)
    except socket.gaierror as err:
        raise LinkError(f"cannot resolve udp address {host}:{port}: {err}") from None
    return info[0][4][0], port


def run(
    config: VehicleConfig,
    stop_event: threading.Event | None = None,
    *,
    clock: SimClock | None = None,
) -> Counter[str]:
    """Run one vehicle until `stop_event` is set; return its counters.

    Raises LinkError if the listen address cannot be bound or the target resolved.
    """
    return run_fleet([config], stop_event, clock=clock)[config.agent_id]


class _Port:
    """One vehicle's UDP endpoint in the loop: socket, destinations, signing persistence."""

    def __init__(self, config: VehicleConfig, endpoint: VehicleEndpoint) -> None:
        self.config = config
        self.endpoint = endpoint
        self.target = _resolve(config.target_address())
        self.gcs = None if config.gcs is None else _resolve(parse_udp_address(config.gcs))
        self.peers: dict[tuple[str, int], float] = {}  # address -> wall time of last valid msg
        self.save: Callable[..., None] | None = None
        listen = config.listen_address()
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind(_resolve(listen))
        except OSError as err:
            self.sock.close()
            raise LinkError(
                f"vehicle {config.agent_id}: cannot bind udp {listen[0]}:{listen[1]}: "
                f"{err.strerror or err}") from None
        self.sock.setblocking(False)

    def send(self, packets: list[bytes]) -> None:
        if not packets:
            return
        wall = time.monotonic()
        peers = self.peers
        for addr in [a for a, seen in peers.items() if wall - seen > _PEER_TIMEOUT_S]:
            del peers[addr]
        destinations = {self.target, *peers} | ({self.gcs} if self.gcs is not None else set())
        counters = self.endpoint.counters
        for datagram in pack_datagrams(packets):
            for addr in destinations:
                try:
                    self.sock.sendto(datagram, addr)
                except OSError as err:  # e.g. ECONNREFUSED echoed from an earlier ICMP
                    counters["send_errors"] += 1
                    log.debug("send to %s failed: %s", addr, err)

    def receive(self, now: float) -> bool:
        """Handle what the socket holds, as received at sim time `now` (s); True if it
        held more than one call reads (a flood: the loop comes back without sleeping)."""
        for _ in range(256):  # bounded, so a flood cannot starve the physics
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return False
            except OSError as err:  # ICMP errors surface here on some systems
                self.endpoint.counters["receive_errors"] += 1
                log.debug("recvfrom failed: %s", err)
                continue
            inbound = self.endpoint.receive(data, now)
            if inbound.valid:
                self.peers.pop(addr, None)
                self.peers[addr] = time.monotonic()
                while len(self.peers) > _MAX_PEERS:
                    del self.peers[next(iter(self.peers))]
            self.send(inbound.replies)
        return True


MAX_DATAGRAM_BYTES = 1200
"""Frames sent together are joined into datagrams of at most this size (as PX4 does),
below any path's MTU once the IP and UDP headers are added."""


def pack_datagrams(frames: list[bytes], limit: int = MAX_DATAGRAM_BYTES) -> list[bytes]:
    """frames (whole MAVLink frames, in order) joined into as few datagrams of at most
    `limit` bytes as keep their order; a frame larger than limit travels alone.

    One datagram per step instead of one per message: every datagram wakes its
    receiver, and a fleet's wake-ups were most of what its agents spent."""
    out: list[bytes] = []
    current = b""
    for frame in frames:
        if current and len(current) + len(frame) > limit:
            out.append(current)
            current = b""
        current += frame
    if current:
        out.append(current)
    return out


def run_fleet(
    configs: Sequence[VehicleConfig],
    stop_event: threading.Event | None = None,
    *,
    clock: SimClock | None = None,
) -> dict[int, Counter[str]]:
    """Run vehicles in this process until `stop_event` is set; their counters by id.

    Each vehicle is its own MAVLink endpoint (its UDP port, system id, signing
    key and state), exactly as in a process of its own; their physics is one
    `FleetPhysics`, stepped once per loop for all. Raises LinkError if a listen
    address cannot be bound or a target resolved, ConfigError if the vehicles'
    ids repeat or their dynamics, rate or clock differ.
    """
    if not configs:
        raise ConfigError("--id: no vehicles to run")
    ids = [c.agent_id for c in configs]
    if len(set(ids)) != len(ids):
        raise ConfigError(f"--id: repeated ids in {ids}")
    first = configs[0]
    if any((c.epoch, c.time_scale) != (first.epoch, first.time_scale) for c in configs):
        raise ConfigError("--epoch / --time-scale: the vehicles of one process share a clock")
    stop = stop_event if stop_event is not None else threading.Event()
    if clock is None:
        epoch = first.epoch if first.epoch is not None else time.time()
        clock = SimClock(epoch=epoch, time_scale=first.time_scale)
    t0 = clock.now()
    physics = FleetPhysics(first.dynamics, first.physics_hz, t0)
    ports: list[_Port] = []
    writer = StateWriter()
    try:
        for config in configs:
            endpoint = VehicleEndpoint(config, t0, physics)
            port = _Port(config, endpoint)
            ports.append(port)
            bound = port.sock.getsockname()
            log.info("vehicle %d listening on %s:%d, sending to %s:%d%s", config.agent_id,
                     bound[0], bound[1], port.target[0], port.target[1],
                     " (signed)" if endpoint.signed else "")
            port.save = _signing_persistence(config, endpoint, writer)
        try:
            shell.freeze_startup_objects()
            _loop(ports, physics, clock, stop)
        finally:
            writer.close()  # its last writes land before the final ones, never after
            for port in ports:
                if port.save is not None:
                    port.save(force=True)
    finally:
        writer.close()
        for port in ports:
            port.sock.close()
    for port in ports:
        counters = port.endpoint.counters
        log.info("vehicle %d stopped: %s", port.config.agent_id,
                 ", ".join(f"{k}={v}" for k, v in sorted(counters.items())) or "no traffic")
    return {port.config.agent_id: port.endpoint.counters for port in ports}


class StateWriter:
    """Writes vehicles' signing states on a thread of its own, off the physics loop.

    A write (temp file, rename) can block for milliseconds on a busy disk, and 64
    vehicles saving each second in the loop stalled a fleet for 0.3-0.4 s at a time.
    The loop hands over a snapshot (`submit`); only the newest per path is written.
    """

    def __init__(self) -> None:
        self._pending: dict[str, tuple[SigningState, Callable[[OSError], None]]] = {}
        self._cond = threading.Condition()
        self._closed = False
        self._thread = threading.Thread(target=self._run, name="signing-state-writer",
                                        daemon=True)
        self._thread.start()

    def submit(self, path: str, state: SigningState,
               on_error: Callable[[OSError], None]) -> None:
        with self._cond:
            if not self._closed:
                self._pending[path] = (state, on_error)
                self._cond.notify()

    def _run(self) -> None:
        while True:
            with self._cond:
                while not self._pending and not self._closed:
                    self._cond.wait()
                if not self._pending:
                    return  # closed and drained
                batch, self._pending = self._pending, {}
            for path, (state, on_error) in batch.items():
                try:
                    save_signing_state(path, state, durable=False)
                except OSError as err:
                    on_error(err)

    def close(self) -> None:
        """Write what is pending, then stop (idempotent)."""
        with self._cond:
            self._closed = True
            self._cond.notify()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout=10.0)


def _signing_persistence(
    config: VehicleConfig, endpoint: VehicleEndpoint, writer: StateWriter | None = None,
) -> Callable[..., None] | None:
    """With signing on: warn about a readable key file, load the saved signing state
    into the endpoint, and return save(force=False), which writes the state at most
    once per _STATE_SAVE_PERIOD_S wall seconds (by ``writer``'s thread if given;
    always, durably and at once, when forced). None unsigned."""
    if not endpoint.signed:
        return None
    if config.signing_key_file is not None:
        warning = key_file_warning(config.signing_key_file)
        if warning is not None:
            log.warning("vehicle %d: %s", config.agent_id, warning)
    path = config.signing_state_path()
    if path is None:
        log.warning(
            "vehicle %d: signing key from %s and no --signing-state-file: replay protection "
            "does not survive a restart", config.agent_id, SIGNING_KEY_ENV)
        return None
    state = load_signing_state(path)
    if state is not None:
        endpoint.restore_signing_state(state)
        log.info("vehicle %d: signing state restored from %s (%d streams)", config.agent_id,
                 path, len(state.streams))
    last_save = -float("inf")
    last_saved: object = None

    def failed(err: OSError) -> None:
        endpoint.counters["signing_state_save_errors"] += 1
        if endpoint.counters["signing_state_save_errors"] == 1:  # once, not every second
            log.warning("vehicle %d: cannot save signing state to %s (its folder must be "
                        "writable): %s", config.agent_id, path, err)

    def save(force: bool = False) -> None:
        nonlocal last_save, last_saved
        now = time.monotonic()
        if not force and now - last_save < _STATE_SAVE_PERIOD_S:
            return
        last_save = now
        state = endpoint.signing_state()
        if state == last_saved and not force:
            return
        last_saved = state
        if writer is not None and not force:
            writer.submit(path, state, failed)
            return
        try:
            # Periodic saves skip the fsync that stalled the physics loop on a busy disk;
            # the final (forced) one is durable.
            save_signing_state(path, state, durable=force)
        except OSError as err:
            last_saved = None
            failed(err)

    save(force=True)  # the file exists (and is writable) from the start
    return save


def _loop(ports: list[_Port], physics: FleetPhysics, clock: SimClock,
          stop: threading.Event) -> None:
    """Step the fleet once per wake-up (one a physics step), emit what is due, and serve
    every socket that holds datagrams."""
    wait_s = min(clock.wall_seconds(physics.dt), 0.02)
    by_socket = {port.sock: port for port in ports}
    socks = list(by_socket)
    # Monotonic s when the sockets were last looked at, and up to when a deaf spell
    # has been held already (a spell is held once, however many steps follow it).
    listened = held_to = time.monotonic()

    def hold_while_deaf() -> None:
        """Before physics runs over a gap: the part of it this process was not reading
        its sockets (not scheduled: a busy host), beyond a step's sleep, is not the
        offboard program's silence. Its setpoints sit unread in the sockets, so
        COM_OF_LOSS_T counts only the time it listened, as PX4's would on a live link.
        Measured from the last read, not the last wake-up: an oversleep between the
        telemetry and the read (a starved sleeper wakes late) is a deaf spell too."""
        nonlocal held_to
        now_wall = time.monotonic()
        deaf = now_wall - max(listened, held_to) - wait_s
        if deaf > _STALL_WALL_S:
            held_to = now_wall
            physics.hold_loss_clocks(clock.time_scale * deaf)
            log.warning("vehicles %s: process stalled %.2f s; offboard-loss clocks held",
                        ",".join(str(p.config.agent_id) for p in ports), deaf)

    last_steps = -1
    next_save_step = 0
    flooded = False  # a socket held more than one read takes: no sleep before the next
    while not stop.is_set():
        hold_while_deaf()
        now = clock.now()
        physics.advance(now)
        if physics.steps != last_steps:  # telemetry and heartbeats: at most once a step
            last_steps = physics.steps
            # Most steps have nothing due for most vehicles: only those that do are called.
            for port in ports:
                if port.endpoint.due(now):
                    port.send(port.endpoint.tick(now))
            if physics.steps >= next_save_step:
                next_save_step = physics.steps + _SAVE_EVERY_STEPS
                for port in ports:
                    if port.save is not None:
                        port.save()
        until_step = clock.wall_seconds(physics.t + physics.dt - clock.now())
        # Asleep until the next physics step, not until the next datagram: what arrived
        # meanwhile is read at the step, as an autopilot reads its offboard setpoints at
        # its controller's rate. So the fleet wakes once a step, not also once per
        # setpoint (each agent's tick, spread over the period: 1280/s for 64 agents).
        if until_step > 0.0 and not flooded:
            time.sleep(min(until_step, wait_s))
        readable, _, _ = select.select(socks, [], [], 0.0)
        flooded = False
        if readable:
            hold_while_deaf()
            # From here on the datagrams are stamped `now`: a stall while they are read
            # is a deaf spell for the next hold, or the ones read after it would be
            # judged as sent before it.
            listened = time.monotonic()
            # One instant for the whole wake-up: the fleet steps once, not per datagram.
            now = clock.now()
            physics.advance(now)
            for sock in readable:
                flooded = by_socket[sock].receive(now) or flooded
        else:
            listened = time.monotonic()


# --------------------------------------------------------------------------- the CLI

#: VehicleConfig fields that mean nothing to the vehicle process's user, or that must
#: not be options: a key on the command line is visible to every user in `ps`.
_NOT_OPTIONS = ("dynamics.controller_drift", "signing_key")
_STALL_WALL_S = 0.25  # wall s between two wake-ups that mean the process was stalled
_SAVE_EVERY_STEPS = 20  # physics steps between looks at the signing states' save clocks
_STATE_SAVE_PERIOD_S = 1.0  # wall s between saves of the signing state (what kill -9 keeps)


def build_parser() -> tuple[argparse.ArgumentParser, list[shell.OptionSpec]]:
    """The vehicle's command line, built from VehicleConfig: (parser, option specs)."""
    p = shell.OneLineParser(
        prog="swarm vehicle",
        description=(
            "Simulated PX4-like quadrotor: a MAVLink 2 UDP endpoint flown by "
            "SET_POSITION_TARGET_LOCAL_NED velocity setpoints in OFFBOARD mode, at a fixed "
            "altitude, with the paper's 2-D dynamics. System id = --id, component 1. "
            "Ports follow PX4 SITL: instance i listens on PORT_BASE+40+i and sends to "
            "PORT_BASE+i (14580+i / 14540+i); it also answers any peer that sends it valid "
            "MAVLink. Times are sim seconds on the shared clock. SIGINT/SIGTERM stop it "
            "(exit 0); bad arguments exit 2; a port that cannot be bound exits 1."
        ),
    )
    p.add_argument(
        "--scenario", metavar="NAME_OR_FILE",
        help="take the dynamics and this agent's initial position from a scenario; the "
        "options below override it (env SCENARIO)",
    )
    specs = shell.add_model_options(p, VehicleConfig, skip=_NOT_OPTIONS)
    refuse_key_on_argv(p)
    shell.add_log_option(p)
    return p, specs


def _from_scenario(data: dict, ns: argparse.Namespace) -> dict:
    """Fill dynamics and start from --scenario (options win); the signing key from
    --signing-key-file, else from the environment variable MAVLINK_SIGNING_KEY."""
    name = ns.scenario or os.environ.get("SCENARIO") or None
    if name is not None:
        from swarm.app.scenarios import load_scenario

        scenario = load_scenario(name)
        agent_id = data.get("agent_id", 1)
        try:
            index = int(agent_id) - 1
        except ValueError:
            index = -1  # the model names the bad --id
        if 0 <= index < scenario.n_agents:
            data.setdefault("start", tuple(scenario.initial_positions[index]))
        elif index >= 0:
            raise ConfigError(f"--id {agent_id}: scenario {name!r} has {scenario.n_agents} "
                              "agents")
        data["dynamics"] = {**scenario.dynamics.model_dump(), **data.get("dynamics", {})}
    key = signing_key_from(data.get("signing_key_file"))
    if key is not None:
        data["signing_key"] = key.hex()
    return data


def config_from_args(argv: Sequence[str] | None = None) -> VehicleConfig:
    """Parse argv into a validated VehicleConfig; ConfigError names the flag and value."""
    parser, specs = build_parser()
    return shell.parse_model(VehicleConfig, parser, specs, argv, prepare=_from_scenario)[0]


def parse_ids(text: str) -> list[int]:
    """`--id` as ids: "3", a range "1-64", or a list "1,3,5-8" (ascending, no repeats).

    Raises ConfigError naming --id and the bad part (``shell.parse_id_list``).
    """
    return shell.parse_id_list(text, "--id")


_PER_VEHICLE_PATHS = ("signing_key_file", "signing_state_file")
_ONE_VEHICLE_ONLY = ("listen", "target", "instance", "start")


def fleet_configs_from_args(
    argv: Sequence[str] | None = None,
) -> tuple[list[VehicleConfig], argparse.Namespace]:
    """Parse argv into one validated VehicleConfig per id of --id (see `parse_ids`).

    With several ids, `{id}` in --signing-key-file and --signing-state-file is each
    vehicle's id (one key per vehicle, as `swarm credentials make` writes them), and
    options that name one vehicle's ports or start are refused: each vehicle takes
    its PX4 SITL ports from --port-base and its start from --scenario.
    """
    parser, specs = build_parser()
    ns = parser.parse_args(argv)
    data = shell.options_data(ns, specs)
    raw_id = str(data.get("agent_id", "1"))
    if "," not in raw_id and not re.fullmatch(r"\s*\d+\s*-\s*\d+\s*", raw_id):
        return [_validated(data, ns, specs, parser)], ns  # one id: the model checks it
    ids = parse_ids(raw_id)
    flag_of = {spec.path[0]: spec.flag for spec in specs if len(spec.path) == 1}
    for field in _ONE_VEHICLE_ONLY:
        if field in data:
            raise ConfigError(f"{flag_of[field]}: names one vehicle; with --id {ids[0]}-"
                              f"{ids[-1]} each vehicle takes it from --port-base / --scenario")
    for field in _PER_VEHICLE_PATHS:
        if field in data and "{id}" not in str(data[field]):
            raise ConfigError(f"{flag_of[field]}: with several ids it must contain {{id}} "
                              f"(one file per vehicle), got {data[field]!r}")
    configs = []
    for agent_id in ids:
        one = {**data, "agent_id": str(agent_id)}
        for field in _PER_VEHICLE_PATHS:
            if field in one:
                one[field] = str(one[field]).replace("{id}", str(agent_id))
        configs.append(_validated(one, ns, specs, parser))
    return configs, ns


def _validated(data: dict, ns: argparse.Namespace, specs: Sequence[shell.OptionSpec],
               parser: argparse.ArgumentParser) -> VehicleConfig:
    from pydantic import ValidationError

    data = _from_scenario(dict(data), ns)
    try:
        return VehicleConfig.model_validate(data)
    except ValidationError as err:
        raise ConfigError(shell.flag_error(err, specs, parser.prog)) from None


def main(argv: Sequence[str] | None = None) -> int:
    """CLI entry: `swarm vehicle ...` / `python -m agents.vehicle ...`. Returns the exit code."""
    return shell.run_process(
        "swarm vehicle",
        lambda: fleet_configs_from_args(argv),
        lambda configs, stop: (run_fleet(configs, stop), 0)[1],
    )


__all__ = ["MAX_DATAGRAM_BYTES", "StateWriter", "build_parser", "config_from_args",
           "fleet_configs_from_args", "main", "pack_datagrams", "parse_ids", "run", "run_fleet"]


if __name__ == "__main__":
    sys.exit(main())
