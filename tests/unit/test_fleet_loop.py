"""The fleet's real-time loop (`swarm.mavlink.fleet.Fleet`) on a fake clock, no sockets.

Each vehicle's port is an `InMemorySocket`; an offboard program and ground stations
are MAVLink codecs whose frames are delivered into it. The fake clock is the sim
clock, the monotonic clock and the sleep at once: time passes only in the loop's
sleeps, or when a test stalls the "process" (moves the clock without the loop).
"""

from __future__ import annotations

import threading
from collections.abc import Callable

import pytest
from pymavlink.dialects.v20 import common as mavlink

from swarm.core.config import DynamicsConfig
from swarm.mavlink.codec import decode_datagram, new_codec
from swarm.mavlink.fleet import (
    MAX_READS_PER_WAKE,
    STATE_SAVE_PERIOD_S,
    Fleet,
    InMemorySocket,
    SigningSaver,
    VehiclePort,
    per_vehicle_options,
)
from swarm.mavlink.physics import FleetPhysics
from swarm.mavlink.px4 import PX4_AUTO_LOITER, PX4_OFFBOARD, TYPE_MASK_VELOCITY
from swarm.mavlink.signing_keys import load_signing_state
from swarm.mavlink.vehicle import (
    MAX_PEERS,
    PEER_TIMEOUT_S,
    VehicleConfig,
    VehicleEndpoint,
)

STILL = DynamicsConfig(drift="zero", disturbance="zero")
PROGRAM = ("127.0.0.1", 14540)  # where vehicle 1's offboard program listens (its target)
SETPOINT_PERIOD_S = 0.05  # the program streams at 20 Hz
LOSS_S = 1.0  # COM_OF_LOSS_T (VehicleConfig's default)


class FakeTime:
    """Wall s on one fake clock; sim s = wall s * time_scale (epoch at wall 0).

    `sleep` moves the clock by what it is asked, plus an oversleep if one is set
    (a starved process wakes late); `on_time` hooks see every move."""

    def __init__(self, time_scale: float = 1.0) -> None:
        self.wall = 0.0
        self.time_scale = time_scale
        self.sleeps = 0
        self.oversleep_s = 0.0
        self.on_time: list[Callable[[float], None]] = []

    def now(self) -> float:
        return self.wall * self.time_scale

    def wall_seconds(self, sim_seconds: float) -> float:
        return sim_seconds / self.time_scale

    def monotonic(self) -> float:
        return self.wall

    def sleep(self, wall_s: float) -> None:
        assert wall_s >= 0.0
        self.sleeps += 1
        extra, self.oversleep_s = self.oversleep_s, 0.0
        self.move(wall_s + extra)

    def move(self, wall_s: float) -> None:
        self.wall += wall_s
        for hook in self.on_time:
            hook(self.wall)


class Sender:
    """A MAVLink peer (an offboard program, a ground station) at `address`."""

    def __init__(self, sock: InMemorySocket, address: tuple[str, int],
                 sysid: int = 255, compid: int = 190) -> None:
        self.sock = sock
        self.address = address
        self.mav = new_codec(sysid, compid)

    def send(self, msg: object) -> None:
        self.mav.send(msg)
        for frame in self.mav.file.take():
            self.sock.deliver(frame, self.address)

    def command(self, cmd: int, *params: float) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.send(mavlink.MAVLink_command_long_message(1, 1, cmd, 0, *p))

    def setpoint(self) -> None:
        self.send(mavlink.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, 1, TYPE_MASK_VELOCITY, 0, 0, 0, 0.5, 0.0, 0, 0, 0, 0, 0, 0))


class Stream:
    """The program's 20 Hz setpoints, sent on the fake clock whether the loop runs or
    not: while the fleet is stalled they queue in its socket, as on a real host."""

    def __init__(self, program: Sender, fake: FakeTime) -> None:
        self.program = program
        self.on = True
        self.next_t = fake.wall
        fake.on_time.append(self._at)

    def _at(self, wall: float) -> None:
        while self.next_t <= wall:
            if self.on:
                self.program.setpoint()
            self.next_t += SETPOINT_PERIOD_S


def make_fleet(fake: FakeTime, ids: tuple[int, ...] = (1,),
               gcs: tuple[str, int] | None = None) -> Fleet:
    # Hold on an offboard loss (COM_OBL_RC_ACT 5): these tests time the loss, not its action.
    configs = [VehicleConfig(agent_id=i, dynamics=STILL, ready_after_s=0.0,
                             offboard_loss_action=5) for i in ids]
    t0 = fake.now()
    physics = FleetPhysics(STILL, configs[0].physics_hz, t0)
    ports = [VehiclePort(VehicleEndpoint(c, t0, physics),
                         InMemorySocket(("127.0.0.1", c.listen_address()[1])),
                         ("127.0.0.1", c.target_address()[1]), gcs=gcs,
                         monotonic=fake.monotonic)
             for c in configs]
    return Fleet(ports, physics, fake, monotonic=fake.monotonic, sleep=fake.sleep,
                 poll=InMemorySocket.poll)


def run_for(fleet: Fleet, fake: FakeTime, wall_s: float,
            until: Callable[[], bool] | None = None) -> None:
    """Step the fleet for wall_s on the fake clock (or until `until()` holds)."""
    end = fake.wall + wall_s
    while fake.wall < end:
        fleet.step()
        if until is not None and until():
            return


def held_spells(fleet: Fleet) -> list[float]:
    """Sim s handed to FleetPhysics.hold_loss_clocks from now on, one per call."""
    held: list[float] = []
    hold = fleet.physics.hold_loss_clocks

    def spy(sim_s: float) -> None:
        held.append(sim_s)
        hold(sim_s)

    fleet.physics.hold_loss_clocks = spy  # type: ignore[method-assign]
    return held


def offboard(fake: FakeTime) -> tuple[Fleet, Stream]:
    """Vehicle 1 armed and in OFFBOARD, its program streaming setpoints."""
    fleet = make_fleet(fake)
    port = fleet.ports[0]
    program = Sender(port.sock, PROGRAM)
    program.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    stream = Stream(program, fake)
    run_for(fleet, fake, 0.3)
    program.command(mavlink.MAV_CMD_DO_SET_MODE, 1, PX4_OFFBOARD.main, PX4_OFFBOARD.sub)
    run_for(fleet, fake, 0.2)
    assert port.endpoint.model.mode == PX4_OFFBOARD and port.endpoint.model.armed
    return fleet, stream


# --------------------------------------------------------------------------- stalls


def stall_in_next_read(fleet: Fleet, fake: FakeTime, wall_s: float) -> None:
    """The process stalls wall_s in the middle of its next read of vehicle 1's socket."""
    endpoint = fleet.ports[0].endpoint
    real = endpoint.receive

    def receive(data: bytes, now: float):
        endpoint.receive = real  # once
        fake.move(wall_s)
        return real(data, now)

    endpoint.receive = receive  # type: ignore[method-assign]


@pytest.mark.parametrize("where", ["in the sleep", "between wake-ups", "while reading"])
def test_a_stall_does_not_call_queued_setpoints_lost(where):
    """The process not scheduled for 1.5 s (> COM_OF_LOSS_T) while its program streams:
    the setpoints queue in the socket, unread, and are not lost. A stall is measured
    from the last read: one in the step's sleep (a starved sleeper wakes late, after
    the telemetry and before the read) is held before the read; one during a read is
    held at the next advance."""
    fake = FakeTime()
    fleet, _ = offboard(fake)
    model = fleet.ports[0].endpoint.model
    held = held_spells(fleet)
    for _ in range(3):
        if where == "in the sleep":
            fake.oversleep_s = 1.5
        elif where == "while reading":
            stall_in_next_read(fleet, fake, 1.5)
        else:
            fake.move(1.5)
        for _ in range(80):  # 0.4 s of steps after the stall, wherever it fell
            fleet.step()
        assert model.mode == PX4_OFFBOARD, model.counters
    assert model.counters["offboard_loss"] == 0
    # One hold per spell, the spell less the step's own sleep.
    assert held == pytest.approx([1.5 - fleet.wait_s] * 3, abs=fleet.wait_s + 1e-9)


def test_real_silence_is_a_loss_stall_or_not():
    """The program stops: COM_OF_LOSS_T (1 s) later the vehicle falls back to
    AUTO.LOITER. Then, silent again, stalled 1.5 s: the loss comes late by the stall
    at most (it was not the program's silence), and the spell is held once."""
    fake = FakeTime()
    fleet, stream = offboard(fake)
    model = fleet.ports[0].endpoint.model
    stream.on = False
    stopped = fake.wall
    run_for(fleet, fake, 3.0, until=lambda: model.mode == PX4_AUTO_LOITER)
    assert model.mode == PX4_AUTO_LOITER and model.counters["offboard_loss"] == 1
    assert LOSS_S <= fake.wall - stopped <= LOSS_S + 2 * SETPOINT_PERIOD_S

    stream.on = True  # OFFBOARD again: it needs a stream first
    run_for(fleet, fake, 0.2)
    stream.program.command(mavlink.MAV_CMD_DO_SET_MODE, 1, PX4_OFFBOARD.main,
                           PX4_OFFBOARD.sub)
    run_for(fleet, fake, 0.3)
    assert model.mode == PX4_OFFBOARD
    held = held_spells(fleet)
    stream.on = False
    stopped = fake.wall
    run_for(fleet, fake, 0.3)
    fake.move(1.5)
    run_for(fleet, fake, 3.0, until=lambda: model.mode == PX4_AUTO_LOITER)
    assert model.mode == PX4_AUTO_LOITER and model.counters["offboard_loss"] == 2
    assert len(held) == 1
    late = fake.wall - stopped - LOSS_S
    assert held[0] - 2 * SETPOINT_PERIOD_S <= late <= held[0] + 2 * SETPOINT_PERIOD_S


def test_gaps_no_longer_than_a_stall_are_not_held():
    """The loop's own sleeps, and a late wake-up under STALL_WALL_S, hold nothing."""
    fake = FakeTime()
    fleet, _ = offboard(fake)
    held = held_spells(fleet)
    run_for(fleet, fake, 1.0)
    fake.oversleep_s = 0.2
    run_for(fleet, fake, 1.0)
    assert held == []


# --------------------------------------------------------------------------- telemetry


def test_telemetry_goes_only_to_vehicles_that_have_some_due():
    """Each step, only a vehicle whose endpoint says it is due is ticked (at most once
    a step), and what it sends reaches its own target only; most steps pass over
    most vehicles, and every vehicle's heartbeat still goes out each second."""
    fake = FakeTime()
    fleet = make_fleet(fake, ids=(1, 2, 3))
    ticked: list[tuple[int, int]] = []  # (vehicle, physics step)
    for port in fleet.ports:
        endpoint = port.endpoint

        def tick(now: float, endpoint=endpoint, real=endpoint.tick) -> list[bytes]:
            assert endpoint.due(now)
            ticked.append((endpoint.model.sysid, fleet.physics.steps))
            return real(now)

        endpoint.tick = tick  # type: ignore[method-assign]
    run_for(fleet, fake, 3.0)
    steps = fleet.physics.steps
    assert len(set(ticked)) == len(ticked)  # never twice in one step
    for port in fleet.ports:
        vid = port.agent_id
        n_ticks = sum(1 for v, _ in ticked if v == vid)
        assert 0 < n_ticks < steps / 4, (vid, n_ticks, steps)
        assert {addr for _, addr in port.sock.sent} == {port.target}
        rx = new_codec(255, 190)
        kinds = [m.get_type() for data, _ in port.sock.sent
                 for m in decode_datagram(rx, data)[0]]
        assert 3 <= kinds.count("HEARTBEAT") <= 4
        assert {m.get_srcSystem() for data, _ in port.sock.sent
                for m in decode_datagram(new_codec(255, 190), data)[0]} == {vid}


def test_every_vehicle_its_endpoint_calls_due_is_ticked_and_no_other():
    """The fleet finds the due vehicles by one comparison over the physics rows: it
    ticks exactly those whose endpoint says they are due, streams, heartbeats and the
    messages an offboard loss queues between two steps alike."""
    fake = FakeTime()
    fleet, stream = offboard(fake)
    ticked: list[int] = []
    for port in fleet.ports:
        endpoint = port.endpoint

        def tick(now: float, endpoint=endpoint, real=endpoint.tick) -> list[bytes]:
            ticked.append(endpoint.model.sysid)
            return real(now)

        endpoint.tick = tick  # type: ignore[method-assign]
    real_send_due = fleet.send_due

    def send_due(now: float) -> None:
        expected = [p.agent_id for p in fleet.ports if p.endpoint.due(now)]
        ticked.clear()
        real_send_due(now)
        assert ticked == expected, now

    fleet.send_due = send_due  # type: ignore[method-assign]
    run_for(fleet, fake, 1.0)
    stream.on = False  # the program stops: COM_OF_LOSS_T later, the failsafe speaks
    port = fleet.ports[0]
    port.sock.sent.clear()
    run_for(fleet, fake, LOSS_S + 0.2,
            until=lambda: port.endpoint.counters["offboard_loss"] > 0)
    assert port.endpoint.counters["offboard_loss"] == 1
    texts = [m.text for data, _ in port.sock.sent for m in decode_datagram(
        new_codec(255, 190), data)[0] if m.get_type() == "STATUSTEXT"]
    assert "Failsafe activated" in texts  # sent at the step of the loss, not a stream's


def test_a_fixed_ground_station_gets_telemetry_beside_the_target():
    gcs = ("192.0.2.7", 14550)
    fake = FakeTime()
    fleet = make_fleet(fake, gcs=gcs)
    run_for(fleet, fake, 1.5)
    assert {addr for _, addr in fleet.ports[0].sock.sent} == {fleet.ports[0].target, gcs}


# --------------------------------------------------------------------------- peers


def _destinations_since(sock: InMemorySocket, start: int) -> set[tuple[str, int]]:
    return {addr for _, addr in sock.sent[start:]}


def test_peers_are_served_until_they_time_out():
    """A ground station that sends valid MAVLink is sent telemetry, for PEER_TIMEOUT_S
    wall seconds after its last message; garbage makes nobody a peer."""
    fake = FakeTime(time_scale=4.0)  # the timeout is wall seconds, not sim seconds
    fleet = make_fleet(fake)
    port = fleet.ports[0]
    station = Sender(port.sock, ("192.0.2.1", 14550))
    port.sock.deliver(b"\xfd garbage", ("192.0.2.66", 14550))
    station.send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
    run_for(fleet, fake, 2.0)
    assert _destinations_since(port.sock, 0) == {port.target, station.address}
    run_for(fleet, fake, PEER_TIMEOUT_S - 2.0 - 0.5)
    mark = len(port.sock.sent)
    run_for(fleet, fake, 0.4)
    assert station.address in _destinations_since(port.sock, mark)
    run_for(fleet, fake, 0.5)  # past the timeout since its heartbeat
    mark = len(port.sock.sent)
    run_for(fleet, fake, 2.0)
    assert _destinations_since(port.sock, mark) == {port.target}
    assert port.peers == {}


def test_at_most_max_peers_are_served_the_oldest_dropped():
    fake = FakeTime()
    fleet = make_fleet(fake)
    port = fleet.ports[0]
    stations = [Sender(port.sock, (f"192.0.2.{k}", 14550)) for k in range(MAX_PEERS + 3)]
    for station in stations:
        station.send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
        run_for(fleet, fake, 0.01)
    mark = len(port.sock.sent)
    run_for(fleet, fake, 1.5)
    served = _destinations_since(port.sock, mark)
    assert served == {port.target} | {s.address for s in stations[-MAX_PEERS:]}


# --------------------------------------------------------------------------- the loop


def test_the_stop_event_ends_the_loop():
    fake = FakeTime()
    fleet = make_fleet(fake)
    stop = threading.Event()
    stop.set()
    fleet.run(stop)  # set before it starts: not one step
    assert fake.sleeps == 0 and fleet.physics.steps == 0
    stop.clear()
    fake.on_time.append(lambda wall: stop.set() if wall >= 0.5 else None)
    fleet.run(stop)
    assert stop.is_set() and fake.wall == pytest.approx(0.5, abs=fleet.wait_s + 1e-9)
    assert fleet.physics.steps == pytest.approx(0.5 * 200, abs=2)


def test_the_loop_wakes_once_a_physics_step_and_not_after_a_flood():
    """Asleep until the next step whatever arrives; a socket holding more datagrams than
    one wake-up reads (a flood) is read again at once, without a sleep."""
    fake = FakeTime()
    fleet = make_fleet(fake)
    run_for(fleet, fake, 1.0)
    assert fake.sleeps == pytest.approx(200, abs=2)
    assert fleet.physics.steps == pytest.approx(200, abs=2)
    station = Sender(fleet.ports[0].sock, ("192.0.2.1", 14550))
    for _ in range(MAX_READS_PER_WAKE + 10):
        station.send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
    sleeps = fake.sleeps
    fleet.step()  # reads MAX_READS_PER_WAKE of them
    assert len(fleet.ports[0].sock.inbox) == 10
    fleet.step()  # no sleep first
    assert fake.sleeps == sleeps + 1 and not fleet.ports[0].sock.inbox


# --------------------------------------------------------------------------- signing state


def test_a_signing_state_is_saved_once_a_period_when_it_changed_and_always_when_forced(
        tmp_path):
    fake = FakeTime()
    key = bytes(range(32))
    config = VehicleConfig(agent_id=1, dynamics=STILL, ready_after_s=0.0, signing_key=key.hex())
    endpoint = VehicleEndpoint(config, 0.0)
    path = tmp_path / "v1.signing.json"
    saver = SigningSaver(endpoint, str(path), monotonic=fake.monotonic)
    saver.save(force=True)
    first = load_signing_state(path)
    signer = new_codec(255, 190, key)
    signer.send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
    endpoint.receive(b"".join(signer.file.take()), 0.0)
    fake.move(STATE_SAVE_PERIOD_S / 2)
    saver.save()  # within the period: not yet
    assert load_signing_state(path) == first
    fake.move(STATE_SAVE_PERIOD_S / 2)
    saver.save()
    changed = load_signing_state(path)
    assert changed != first and changed == endpoint.signing_state()
    path.unlink()
    fake.move(STATE_SAVE_PERIOD_S)
    saver.save()  # unchanged: no write
    assert not path.exists()
    saver.save(force=True)
    assert load_signing_state(path) == changed


def test_close_lands_the_signing_states_and_closes_the_sockets(tmp_path):
    fake = FakeTime()
    fleet = make_fleet(fake, ids=(1, 2))
    written = []

    class Saver:
        def save(self, force: bool = False) -> None:
            written.append(force)

    fleet.ports[0].saver = Saver()  # type: ignore[assignment]
    with fleet:
        run_for(fleet, fake, 0.2)
    assert written[-1] is True and all(p.sock.closed for p in fleet.ports)


# --------------------------------------------------------------------------- a fleet's options


def test_a_fleets_options_give_each_vehicle_its_files():
    options = {"signing_key_file": "/k/v-{id}.hex", "port_base": 20000}
    flags = {"signing_key_file": "--signing-key-file"}
    assert per_vehicle_options(options, [2, 5], flags) == [
        {"signing_key_file": "/k/v-2.hex", "port_base": 20000, "agent_id": "2"},
        {"signing_key_file": "/k/v-5.hex", "port_base": 20000, "agent_id": "5"}]
