"""The vehicle fleet's real-time loop: the vehicles of one process on their UDP ports.

A `Fleet` steps the `FleetPhysics` of its vehicles once per wake-up, sends the
telemetry that is due, reads what their sockets hold and saves their signing
states, one method per concern. Its clocks (the launch's sim clock, a monotonic
wall clock, a sleep) and its sockets are constructor arguments: `open_fleet` wires
real UDP sockets and the OS clocks (the vehicle process, ``agents/vehicle.py``);
tests drive a `Fleet` over `InMemorySocket`s on a fake clock.

Each vehicle is its own MAVLink endpoint (`VehiclePort`: its socket, system id,
signing key and state, destinations), exactly as in a process of its own.

Times: "sim" is the launch's shared clock (s); "wall" is monotonic seconds.
"""

from __future__ import annotations

import logging
import math
import re
import select
import socket
import threading
import time
from collections import Counter, deque
from collections.abc import Callable, Sequence
from typing import Any, Protocol

import numpy as np

from swarm.core.errors import ConfigError, LinkError
from swarm.core.schedule import STALL_WALL_S
from swarm.mavlink.physics import FleetPhysics
from swarm.mavlink.px4 import parse_udp_address
from swarm.mavlink.signing_keys import (
    SIGNING_KEY_ENV,
    SigningState,
    key_file_warning,
    load_signing_state,
    save_signing_state,
)
from swarm.mavlink.vehicle import MAX_PEERS, PEER_TIMEOUT_S, VehicleConfig, VehicleEndpoint

log = logging.getLogger("swarm.vehicle")

Address = tuple[str, int]

MAX_DATAGRAM_BYTES = 1200
"""Frames sent together are joined into datagrams of at most this size (as PX4 does),
below any path's MTU once the IP and UDP headers are added."""

MAX_READS_PER_WAKE = 256
"""Datagrams one socket gives per wake-up at most, so a flood cannot starve the physics."""

SAVE_EVERY_STEPS = 20
"""Physics steps between two looks at the signing states' save clocks."""

STATE_SAVE_PERIOD_S = 1.0
"""Wall s between two saves of a vehicle's signing state (what a kill -9 keeps)."""

MAX_WAIT_S = 0.02
"""Wall s the loop sleeps at most between two looks at its sockets."""


class SimTime(Protocol):
    """The launch's sim clock as the fleet reads it (``swarm.runtime.clock.SimClock``)."""

    time_scale: float

    def now(self) -> float:
        """Sim time, s."""
        ...

    def wall_seconds(self, sim_seconds: float) -> float:
        """How many wall seconds a sim interval lasts."""
        ...


class DatagramSocket(Protocol):
    """What the fleet needs of a non-blocking UDP socket (`socket.socket`, `InMemorySocket`).

    recvfrom raises BlockingIOError when nothing is queued."""

    def recvfrom(self, bufsize: int) -> tuple[bytes, Address]: ...

    def sendto(self, data: bytes, address: Address, /) -> int: ...

    def getsockname(self) -> Address: ...

    def close(self) -> None: ...


Poll = Callable[[list[DatagramSocket]], list[DatagramSocket]]
"""Of these sockets, those that hold datagrams now (never waits)."""


def select_readable(socks: list[DatagramSocket]) -> list[DatagramSocket]:
    """`Poll` for real sockets: one select(2) with a zero timeout over all of them."""
    return select.select(socks, [], [], 0.0)[0]


class EpollReadable:
    """`Poll` for the real sockets it is made with (Linux): one epoll that holds them
    all, so a look costs what is ready, not a scan of every socket (select(2) builds its
    fd sets from the list at each of a fleet's 200 looks a second: 5 us for 32 sockets,
    epoll 0.5 us). `close` releases the epoll."""

    def __init__(self, socks: Sequence[DatagramSocket]) -> None:
        self._epoll = select.epoll()
        self._by_fd: dict[int, DatagramSocket] = {}
        for sock in socks:
            fd = sock.fileno()  # type: ignore[attr-defined]
            self._epoll.register(fd, select.EPOLLIN)
            self._by_fd[fd] = sock

    def __call__(self, socks: list[DatagramSocket]) -> list[DatagramSocket]:
        return [self._by_fd[fd] for fd, _ in self._epoll.poll(0)]

    def close(self) -> None:
        self._epoll.close()


class InMemorySocket:
    """A datagram socket in memory: `deliver` queues what `recvfrom` returns, `sendto`
    records in `sent`. Its `poll` is the fleet's `Poll` for these sockets."""

    def __init__(self, address: Address = ("127.0.0.1", 14580)) -> None:
        self.address = address
        self.inbox: deque[tuple[bytes, Address]] = deque()
        self.sent: list[tuple[bytes, Address]] = []
        self.closed = False

    def deliver(self, data: bytes, source: Address) -> None:
        self.inbox.append((data, source))

    def recvfrom(self, bufsize: int) -> tuple[bytes, Address]:
        if not self.inbox:
            raise BlockingIOError("nothing queued")
        data, source = self.inbox.popleft()
        return data[:bufsize], source

    def sendto(self, data: bytes, address: Address, /) -> int:
        self.sent.append((data, address))
        return len(data)

    def getsockname(self) -> Address:
        return self.address

    def close(self) -> None:
        self.closed = True

    @staticmethod
    def poll(socks: list[DatagramSocket]) -> list[DatagramSocket]:
        return [s for s in socks if isinstance(s, InMemorySocket) and s.inbox]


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


# --------------------------------------------------------------------------- signing state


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


class SigningSaver:
    """Saves one vehicle's signing state to `path`: at most once per STATE_SAVE_PERIOD_S
    wall seconds, and only when it changed (by `writer`'s thread if given); always,
    durably and at once, when forced."""

    def __init__(self, endpoint: VehicleEndpoint, path: str, *,
                 writer: StateWriter | None = None,
                 monotonic: Callable[[], float] = time.monotonic) -> None:
        self.endpoint = endpoint
        self.path = path
        self._writer = writer
        self._monotonic = monotonic
        self._last_save = -math.inf  # wall s
        self._last_saved: SigningState | None = None

    def save(self, force: bool = False) -> None:
        now = self._monotonic()
        if not force and now - self._last_save < STATE_SAVE_PERIOD_S:
            return
        self._last_save = now
        state = self.endpoint.signing_state()
        if state == self._last_saved and not force:
            return
        self._last_saved = state
        if self._writer is not None and not force:
            self._writer.submit(self.path, state, self._failed)
            return
        try:
            # Periodic saves skip the fsync that stalled the physics loop on a busy disk;
            # the final (forced) one is durable.
            save_signing_state(self.path, state, durable=force)
        except OSError as err:
            self._last_saved = None
            self._failed(err)

    def _failed(self, err: OSError) -> None:
        counters = self.endpoint.counters
        counters["signing_state_save_errors"] += 1
        if counters["signing_state_save_errors"] == 1:  # once, not every second
            log.warning("vehicle %d: cannot save signing state to %s (its folder must be "
                        "writable): %s", self.endpoint.model.sysid, self.path, err)


def signing_saver(config: VehicleConfig, endpoint: VehicleEndpoint,
                  writer: StateWriter | None = None) -> SigningSaver | None:
    """With signing on: warn about a readable key file, load the saved signing state
    into the endpoint, save it once (the file exists, and is writable, from the start)
    and return its saver. None unsigned, or signed with no state file."""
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
    saver = SigningSaver(endpoint, path, writer=writer)
    saver.save(force=True)
    return saver


# --------------------------------------------------------------------------- one vehicle's port


class VehiclePort:
    """One vehicle in the loop: its endpoint, socket, destinations and peers.

    Everything it sends goes to `target` (the offboard program), to `gcs` if given,
    and, as PX4 does, to every peer that sent valid MAVLink in the last PEER_TIMEOUT_S
    wall seconds (at most MAX_PEERS of them, the oldest dropped first).
    """

    def __init__(self, endpoint: VehicleEndpoint, sock: DatagramSocket, target: Address,
                 *, gcs: Address | None = None, saver: SigningSaver | None = None,
                 monotonic: Callable[[], float] = time.monotonic) -> None:
        self.endpoint = endpoint
        self.sock = sock
        self.target = target
        self.gcs = gcs
        self.saver = saver
        self.peers: dict[Address, float] = {}  # address -> wall s of its last valid message
        self._monotonic = monotonic

    @property
    def agent_id(self) -> int:
        return self.endpoint.model.sysid

    def destinations(self) -> set[Address]:
        """Where a packet goes now, after forgetting peers silent for PEER_TIMEOUT_S."""
        wall = self._monotonic()
        peers = self.peers
        for addr in [a for a, seen in peers.items() if wall - seen > PEER_TIMEOUT_S]:
            del peers[addr]
        return {self.target, *peers} | ({self.gcs} if self.gcs is not None else set())

    def send(self, packets: list[bytes]) -> None:
        """packets (whole frames, in order), in as few datagrams as fit, to every destination."""
        if not packets:
            return
        destinations = self.destinations()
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
        for _ in range(MAX_READS_PER_WAKE):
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
                self.peers[addr] = self._monotonic()
                while len(self.peers) > MAX_PEERS:
                    del self.peers[next(iter(self.peers))]
            self.send(inbound.replies)
        return True


# --------------------------------------------------------------------------- the loop


class Fleet:
    """The vehicles of one process, stepped once per wake-up (one a physics step).

    ports: one per vehicle, each on its own socket, all rows of `physics`.
    clock: the launch's sim clock. monotonic / sleep: the wall clock and its sleep
    (s). poll: which sockets hold datagrams (`select_readable` for real ones).
    writer: the signing states' writer thread, closed by `close`.
    """

    def __init__(self, ports: Sequence[VehiclePort], physics: FleetPhysics, clock: SimTime,
                 *, monotonic: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep, poll: Poll = select_readable,
                 writer: StateWriter | None = None) -> None:
        self.ports = list(ports)
        self.physics = physics
        self.clock = clock
        self.writer = writer
        self._monotonic = monotonic
        self._sleep = sleep
        self._poll = poll
        self.wait_s = min(clock.wall_seconds(physics.dt), MAX_WAIT_S)  # wall s
        self._by_socket = {port.sock: port for port in self.ports}
        # Each port's row of physics.next_emit, in port order (see send_due).
        self._rows = np.array([port.endpoint.model._row for port in self.ports], dtype=int)
        self._socks = list(self._by_socket)
        # Wall s when the sockets were last looked at, and up to when a deaf spell has
        # been held already (a spell is held once, however many steps follow it).
        self._listened = self._held_to = monotonic()
        self._last_steps = -1
        self._next_save_step = 0
        self._flooded = False  # a socket held more than one read takes: no sleep next

    def run(self, stop: threading.Event) -> None:
        """Step until `stop` is set."""
        while not stop.is_set():
            self.step()

    def step(self) -> None:
        """One wake-up: hold a stall, advance the physics, send what is due and save the
        signing states (once per physics step), sleep to the next step, read the sockets."""
        self.hold_while_deaf()
        now = self.advance()
        if self.physics.steps != self._last_steps:  # at most once a step
            self._last_steps = self.physics.steps
            self.send_due(now)
            self.save_signing_states()
        self.sleep_to_next_step()
        self.read_sockets()

    def hold_while_deaf(self) -> float:
        """Before physics runs over a gap: the part of it this process was not reading
        its sockets (not scheduled: a busy host), beyond a step's sleep, is not the
        offboard program's silence. Its setpoints sit unread in the sockets, so
        COM_OF_LOSS_T counts only the time it listened, as PX4's would on a live link.
        Measured from the last read, not the last wake-up: an oversleep between the
        telemetry and the read (a starved sleeper wakes late) is a deaf spell too.
        Returns the wall s held (0.0 if the gap was no stall)."""
        now_wall = self._monotonic()
        deaf = now_wall - max(self._listened, self._held_to) - self.wait_s
        if deaf <= STALL_WALL_S:
            return 0.0
        self._held_to = now_wall
        self.physics.hold_loss_clocks(self.clock.time_scale * deaf)
        log.warning("vehicles %s: process stalled %.2f s; offboard-loss clocks held",
                    ",".join(str(p.agent_id) for p in self.ports), deaf)
        return deaf

    def advance(self) -> float:
        """The physics of every vehicle up to now; returns now, sim s."""
        now = self.clock.now()
        self.physics.advance(now)
        return now

    def send_due(self, now: float) -> None:
        """Telemetry and heartbeats of the vehicles that have some due at sim time now
        (most steps have nothing due for most vehicles: only those that do are called,
        found by one comparison over physics.next_emit, not by asking each vehicle)."""
        ports = self.ports
        for index in np.flatnonzero(self.physics.next_emit[self._rows] <= now).tolist():
            port = ports[index]
            port.send(port.endpoint.tick(now))

    def save_signing_states(self) -> None:
        """Every SAVE_EVERY_STEPS physics steps, each saver saves if its period is up."""
        if self.physics.steps < self._next_save_step:
            return
        self._next_save_step = self.physics.steps + SAVE_EVERY_STEPS
        for port in self.ports:
            if port.saver is not None:
                port.saver.save()

    def sleep_to_next_step(self) -> None:
        """Asleep until the next physics step, not until the next datagram: what arrives
        meanwhile is read at the step, as an autopilot reads its offboard setpoints at its
        controller's rate. So the fleet wakes once a step, not also once per setpoint
        (each agent's tick, spread over the period: 1280/s for 64 agents). No sleep
        after a flood."""
        physics = self.physics
        until_step = self.clock.wall_seconds(physics.t + physics.dt - self.clock.now())
        if until_step > 0.0 and not self._flooded:
            self._sleep(min(until_step, self.wait_s))

    def read_sockets(self) -> None:
        """Serve every socket that holds datagrams, all stamped with one sim instant (the
        fleet steps once per wake-up, not per datagram)."""
        readable = self._poll(self._socks)
        self._flooded = False
        if not readable:
            self._listened = self._monotonic()
            return
        self.hold_while_deaf()
        # From here on the datagrams are stamped `now`: a stall while they are read is a
        # deaf spell for the next hold, or the ones read after it would be judged as
        # sent before it.
        self._listened = self._monotonic()
        now = self.advance()
        for sock in readable:
            self._flooded = self._by_socket[sock].receive(now) or self._flooded

    def counters(self) -> dict[int, Counter[str]]:
        """Each vehicle's counters, by id."""
        return {port.agent_id: port.endpoint.counters for port in self.ports}

    def close(self) -> None:
        """Land the signing states (the writer's pending ones, then a durable final save
        of each), then close the sockets."""
        try:
            if self.writer is not None:
                self.writer.close()  # its last writes land before the final ones, never after
            for port in self.ports:
                if port.saver is not None:
                    port.saver.save(force=True)
        finally:
            for port in self.ports:
                port.sock.close()
            if isinstance(self._poll, EpollReadable):
                self._poll.close()

    def __enter__(self) -> Fleet:
        return self

    def __exit__(self, exc_type: object, *exc: object) -> None:
        self.close()
        if exc_type is None:
            for port in self.ports:
                counters = port.endpoint.counters
                log.info("vehicle %d stopped: %s", port.agent_id, ", ".join(
                    f"{k}={v}" for k, v in sorted(counters.items())) or "no traffic")


# --------------------------------------------------------------------------- opening one


def check_fleet(configs: Sequence[VehicleConfig]) -> None:
    """Raise ConfigError unless configs can share one process: some, with distinct
    ids, on one clock (their dynamics and rate are checked by FleetPhysics)."""
    if not configs:
        raise ConfigError("--id: no vehicles to run")
    ids = [c.agent_id for c in configs]
    if len(set(ids)) != len(ids):
        raise ConfigError(f"--id: repeated ids in {ids}")
    first = configs[0]
    if any((c.epoch, c.time_scale) != (first.epoch, first.time_scale) for c in configs):
        raise ConfigError("--epoch / --time-scale: the vehicles of one process share a clock")


PER_VEHICLE_PATHS = ("signing_key_file", "signing_state_file")
"""VehicleConfig fields that, for a fleet, hold ``{id}``: one file per vehicle."""

ONE_VEHICLE_ONLY = ("listen", "target", "instance", "start")
"""VehicleConfig fields that name one vehicle's ports or start: refused for a fleet."""


def per_vehicle_options(options: dict, ids: Sequence[int],
                        flags: dict[str, str]) -> list[dict]:
    """One VehicleConfig's raw data per id of a fleet, from one set of options.

    ``{id}`` in PER_VEHICLE_PATHS is each vehicle's id (one key per vehicle, as
    `swarm credentials make` writes them); ONE_VEHICLE_ONLY fields are refused, each
    vehicle taking its PX4 SITL ports from its id and its start from a scenario.
    flags maps a field to the option that set it, for the ConfigError's text."""
    for field in ONE_VEHICLE_ONLY:
        if field in options:
            raise ConfigError(f"{flags[field]}: names one vehicle; with --id {ids[0]}-"
                              f"{ids[-1]} each vehicle takes it from --port-base / --scenario")
    for field in PER_VEHICLE_PATHS:
        if field in options and "{id}" not in str(options[field]):
            raise ConfigError(f"{flags[field]}: with several ids it must contain {{id}} "
                              f"(one file per vehicle), got {options[field]!r}")
    out = []
    for agent_id in ids:
        one = {**options, "agent_id": str(agent_id)}
        for field in PER_VEHICLE_PATHS:
            if field in one:
                one[field] = str(one[field]).replace("{id}", str(agent_id))
        out.append(one)
    return out


def fleet_options(options: dict, flags: dict[str, str],
                  parse_ids: Callable[[str], list[int]]) -> list[dict]:
    """The raw options of each vehicle options' --id names: one id, options as they are
    (the config judges the id); a list "1,3" or a range "1-64" (parse_ids reads it),
    one per id by `per_vehicle_options`."""
    raw_id = str(options.get("agent_id", "1"))
    if "," not in raw_id and not re.fullmatch(r"\s*\d+\s*-\s*\d+\s*", raw_id):
        return [options]
    return per_vehicle_options(options, parse_ids(raw_id), flags)


def scenario_options(data: dict, scenario: Any, name: str) -> dict:
    """One vehicle's raw options filled from a loaded scenario `name` (options win): its
    dynamics, the vehicle's start (the scenario's initial position of agent id data's
    agent_id, default 1) and the world origin the start is in, as the agents place it.
    Raises ConfigError if the scenario has no such agent."""
    data = dict(data)
    agent_id = data.get("agent_id", 1)
    try:
        index = int(agent_id) - 1
    except ValueError:
        index = -1  # the model names the bad --id
    if 0 <= index < scenario.n_agents:
        data.setdefault("start", tuple(scenario.initial_positions[index]))
    elif index >= 0:
        raise ConfigError(f"--id {agent_id}: scenario {name!r} has {scenario.n_agents} agents")
    data["dynamics"] = {**scenario.dynamics.model_dump(), **data.get("dynamics", {})}
    data.setdefault("origin", tuple(scenario.world.origin))
    return data


def resolve_udp(address: Address) -> Address:
    """(host, port) with host resolved to an IPv4 address; LinkError if it cannot be."""
    host, port = address
    try:
        info = socket.getaddrinfo(host, port, socket.AF_INET, socket.SOCK_DGRAM)
    except socket.gaierror as err:
        raise LinkError(f"cannot resolve udp address {host}:{port}: {err}") from None
    return info[0][4][0], port


def open_udp_port(config: VehicleConfig, endpoint: VehicleEndpoint) -> VehiclePort:
    """endpoint on a non-blocking UDP socket bound to config's listen address.

    Raises LinkError if the address cannot be bound or a destination resolved."""
    target = resolve_udp(config.target_address())
    gcs = None if config.gcs is None else resolve_udp(parse_udp_address(config.gcs))
    listen = config.listen_address()
    address = resolve_udp(listen)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.bind(address)
    except OSError as err:
        sock.close()
        raise LinkError(
            f"vehicle {config.agent_id}: cannot bind udp {listen[0]}:{listen[1]}: "
            f"{err.strerror or err}") from None
    sock.setblocking(False)
    return VehiclePort(endpoint, sock, target, gcs=gcs)


def open_fleet(configs: Sequence[VehicleConfig], clock: SimTime) -> Fleet:
    """The vehicles of configs on their UDP ports, their physics starting at clock's now,
    their signing states loaded and saved by one writer thread. All or nothing: if one
    port fails to open, those open are closed and the LinkError re-raised; ConfigError
    if the configs cannot share a process (`check_fleet`, `FleetPhysics.add`)."""
    check_fleet(configs)
    t0 = clock.now()
    physics = FleetPhysics(configs[0].dynamics, configs[0].physics_hz, t0)
    writer = StateWriter()
    ports: list[VehiclePort] = []
    try:
        for config in configs:
            endpoint = VehicleEndpoint(config, t0, physics)
            port = open_udp_port(config, endpoint)
            ports.append(port)
            bound = port.sock.getsockname()
            log.info("vehicle %d listening on %s:%d, sending to %s:%d%s", config.agent_id,
                     bound[0], bound[1], port.target[0], port.target[1],
                     " (signed)" if endpoint.signed else "")
            port.saver = signing_saver(config, endpoint, writer)
        poll: Poll = select_readable
        if hasattr(select, "epoll"):
            poll = EpollReadable([port.sock for port in ports])
    except BaseException:
        writer.close()
        for port in ports:
            port.sock.close()
        raise
    return Fleet(ports, physics, clock, writer=writer, poll=poll)


__all__ = [
    "MAX_DATAGRAM_BYTES",
    "MAX_READS_PER_WAKE",
    "MAX_WAIT_S",
    "ONE_VEHICLE_ONLY",
    "PER_VEHICLE_PATHS",
    "SAVE_EVERY_STEPS",
    "STATE_SAVE_PERIOD_S",
    "Address",
    "DatagramSocket",
    "EpollReadable",
    "Fleet",
    "InMemorySocket",
    "Poll",
    "SigningSaver",
    "SimTime",
    "StateWriter",
    "VehiclePort",
    "check_fleet",
    "fleet_options",
    "open_fleet",
    "open_udp_port",
    "pack_datagrams",
    "per_vehicle_options",
    "resolve_udp",
    "scenario_options",
    "select_readable",
    "signing_saver",
]
