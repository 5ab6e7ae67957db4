"""MAVLink 2 signing over real UDP: rejected frames, replay after a restart, a pinned link.

Vehicles are real `agents.vehicle` processes (started in their own session); the
attacker and the ground station are raw UDP sockets sending bytes made by the
project's codec, so what is tested is what crosses the wire.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import time
from pathlib import Path

import pytest
from conftest import wait_until
from pymavlink.dialects.v20 import common as mavlink
from test_vehicle_mavlink import (  # noqa: F401  (start_vehicle: the shared fixture)
    STARTUP_S,
    STILL,
    VehicleProcess,
    start_vehicle,
)

from swarm.mavlink.codec import decode_datagram, new_codec
from swarm.mavlink.link import MavlinkVehicleLink
from swarm.mavlink.signing_keys import default_state_path, write_signing_key

pytestmark = pytest.mark.integration

KEY = bytes(range(7, 39))
ARM_DISARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
SYSID = 5


def _command(arm: bool) -> mavlink.MAVLink_command_long_message:
    return mavlink.MAVLink_command_long_message(
        SYSID, 1, ARM_DISARM, 0, 1.0 if arm else 0.0, 0, 0, 0, 0, 0, 0
    )


def _encode(msg, key: bytes | None, *, mavlink1: bool = False, src=(255, 190)) -> bytes:
    mav = new_codec(*src, signing_key=key)
    mav.send(msg, force_mavlink1=mavlink1)
    return mav.file.take()[0]


class Station:
    """A raw UDP ground station: sends bytes, decodes what the vehicle sends back."""

    def __init__(self, key: bytes | None = KEY) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.port = self.sock.getsockname()[1]
        self.rx = new_codec(255, 190, signing_key=key)
        self.tx = new_codec(255, 190, signing_key=key)
        self.vehicle: tuple[str, int] | None = None

    def send_bytes(self, data: bytes) -> None:
        assert self.vehicle is not None
        self.sock.sendto(data, self.vehicle)

    def send(self, msg) -> bytes:
        """Sign (with the station's key) and send msg; return the bytes sent."""
        self.tx.send(msg)
        data = self.tx.file.take()[0]
        self.send_bytes(data)
        return data

    def receive(self, seconds: float) -> list:
        """Every message decoded (and, with a key, correctly signed) for `seconds`."""
        out, deadline = [], time.monotonic() + seconds
        while time.monotonic() < deadline:
            try:
                data, addr = self.sock.recvfrom(65535)
            except TimeoutError:
                continue
            out += decode_datagram(self.rx, data)[0]
        return out

    def armed_after(self, seconds: float) -> tuple[bool | None, list[int]]:
        """(armed in the last heartbeat or None, ARM_DISARM ack results) over `seconds`."""
        msgs = self.receive(seconds)
        hbs = [m for m in msgs if m.get_type() == "HEARTBEAT"]
        acks = [m.result for m in msgs if m.get_type() == "COMMAND_ACK" and m.command == ARM_DISARM]
        armed = None if not hbs else bool(hbs[-1].base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        return armed, acks

    def close(self) -> None:
        self.sock.close()


@pytest.fixture
def station():
    st = Station()
    yield st
    st.close()


def _start_signed(start_vehicle, key_file, station: Station, *extra: str):
    vp = start_vehicle("--id", str(SYSID), "--listen", "127.0.0.1:0", "--target",
                       f"127.0.0.1:{station.port}", "--gcs", "None", "--signing-key-file",
                       str(key_file), *STILL, *extra)
    station.vehicle = ("127.0.0.1", vp.listen_port())
    assert wait_until(lambda: any(m.get_type() == "HEARTBEAT" for m in station.receive(0.3)),
                      STARTUP_S), vp.log()
    return vp


def _counter(log: str, name: str) -> int:
    stop_line = [line for line in log.splitlines() if "stopped:" in line]
    assert stop_line, log
    for part in stop_line[-1].split("stopped:")[1].split(","):
        key, _, value = part.strip().partition("=")
        if key == name:
            return int(value)
    return 0


@pytest.fixture
def key_file(tmp_path):
    path = tmp_path / "mavlink.key"
    write_signing_key(path, KEY)
    return path


@pytest.mark.system
def test_unsigned_mavlink1_and_wrongly_signed_arms_are_rejected_and_counted(
    start_vehicle, key_file, station
):
    vp = _start_signed(start_vehicle, key_file, station)
    station.send_bytes(_encode(_command(True), None))  # MAVLink 2, unsigned
    station.send_bytes(_encode(_command(True), None, mavlink1=True))  # MAVLink 1
    station.send_bytes(_encode(_command(True), KEY, mavlink1=True))  # v1 from a key holder
    station.send_bytes(_encode(_command(True), bytes(32)))  # signed with the wrong key
    armed, acks = station.armed_after(1.5)
    assert armed is False and acks == [], vp.log()
    station.send(_command(True))  # correctly signed: accepted
    armed, acks = station.armed_after(1.5)
    assert armed is True and acks == [mavlink.MAV_RESULT_ACCEPTED]
    assert vp.stop() == 0, vp.log()
    log = vp.log()
    assert _counter(log, "rejected_unsigned") == 1
    assert _counter(log, "rejected_mavlink1") == 2
    assert _counter(log, "rejected_bad_signature") == 1
    assert _counter(log, "signature_rejected") == 4
    assert "rejected a frame by its signature" in log
    assert "accessible by group/others" not in log  # the key file is 0600


@pytest.mark.system
def test_a_group_readable_key_file_is_warned_about(start_vehicle, key_file, station):
    os.chmod(key_file, 0o640)
    vp = _start_signed(start_vehicle, key_file, station)
    assert vp.stop() == 0
    assert "accessible by group/others (mode 0640); chmod 600 it" in vp.log()


@pytest.mark.system
@pytest.mark.parametrize("kill", ["SIGTERM", "SIGKILL"])
def test_a_captured_arm_replayed_after_a_restart_is_rejected(start_vehicle, key_file, station,
                                                             kill):
    vp = _start_signed(start_vehicle, key_file, station)
    captured = station.send(_command(True))
    assert station.armed_after(1.0) == (True, [mavlink.MAV_RESULT_ACCEPTED]), vp.log()
    station.send(_command(False))
    assert station.armed_after(1.0)[0] is False
    # > 1 s after the last command: the periodic save (each second) has the stream's
    # timestamp, which is what survives a kill -9.
    time.sleep(1.3)
    state_file = default_state_path(key_file)
    if kill == "SIGTERM":
        vp.proc.send_signal(signal.SIGTERM)
        assert vp.proc.wait(10) == 0, vp.log()
    else:
        os.killpg(vp.proc.pid, signal.SIGKILL)
        vp.proc.wait(10)
    saved = json.loads(Path(state_file).read_text())
    assert [0, 255, 190] in [row[:3] for row in saved["streams"]]
    assert os.stat(state_file).st_mode & 0o077 == 0

    again = _start_signed(start_vehicle, key_file, station)
    assert "signing state restored" in again.log()
    station.send_bytes(captured)  # the replay
    armed, acks = station.armed_after(1.5)
    assert armed is False and acks == [], again.log()
    station.send(_command(True))  # fresh, signed now: the vehicle still obeys its owner
    assert station.armed_after(1.0) == (True, [mavlink.MAV_RESULT_ACCEPTED])
    assert again.stop() == 0, again.log()
    assert _counter(again.log(), "rejected_replay") == 1, again.log()


@pytest.mark.system
def test_without_the_saved_state_the_replay_would_pass(start_vehicle, key_file, station):
    # The control experiment: the same replay against a vehicle that forgot its state.
    vp = _start_signed(start_vehicle, key_file, station)
    captured = station.send(_command(True))
    assert station.armed_after(1.0)[0] is True
    station.send(_command(False))
    assert station.armed_after(1.0)[0] is False
    assert vp.stop() == 0
    os.unlink(default_state_path(key_file))
    again = _start_signed(start_vehicle, key_file, station)
    station.send_bytes(captured)
    assert station.armed_after(1.0)[0] is True
    assert again.stop() == 0


# --------------------------------------------------------------------------- the agent's link


def test_signed_link_ignores_a_spoofer_on_another_port():
    vehicle_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    spoofer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    vehicle_sock.bind(("127.0.0.1", 0))
    spoofer.bind(("127.0.0.1", 0))
    vehicle_sock.settimeout(0.05)
    spoofer.settimeout(0.05)
    vehicle_codec = new_codec(SYSID, 1, signing_key=KEY)

    def from_vehicle(msg, key: bytes | None = KEY) -> bytes:
        codec = vehicle_codec if key is KEY else new_codec(SYSID, 1, signing_key=key)
        codec.send(msg)
        return codec.file.take()[0]

    def heartbeat():
        return mavlink.MAVLink_heartbeat_message(2, 12, 1, 0, 3, 3)

    def position(north: float):
        return mavlink.MAVLink_local_position_ned_message(0, north, 0.0, -10.0, 0.0, 0.0, 0.0)

    addr = vehicle_sock.getsockname()
    try:
        with MavlinkVehicleLink(SYSID, listen="127.0.0.1:0", vehicle=f"127.0.0.1:{addr[1]}",
                                signing_key=KEY, heartbeat_hz=0.0) as link:
            link_addr = link.local_address
            vehicle_sock.sendto(from_vehicle(heartbeat()), link_addr)
            vehicle_sock.sendto(from_vehicle(position(1.0)), link_addr)
            assert wait_until(lambda: link.latest_position() is not None, 5.0)
            # The spoofer claims the vehicle's system id, unsigned, from another port ...
            for _ in range(5):
                spoofer.sendto(from_vehicle(heartbeat(), key=None), link_addr)
                spoofer.sendto(from_vehicle(position(999.0), key=None), link_addr)
            # ... and even correctly signed (a key holder elsewhere): not the vehicle.
            spoofer.sendto(from_vehicle(position(555.0)), link_addr)
            assert wait_until(lambda: link.counters["wrong_source_address"] >= 11, 5.0)
            assert link.latest_position().north == 1.0
            assert link.vehicle_address == ("127.0.0.1", addr[1])
            link.send_velocity(0.5, 0.0)
            got, _ = vehicle_sock.recvfrom(65535)
            msgs = decode_datagram(new_codec(SYSID, 1, signing_key=KEY), got)[0]
            assert [m.get_type() for m in msgs] == ["SET_POSITION_TARGET_LOCAL_NED"]
            with pytest.raises(TimeoutError):
                spoofer.recvfrom(65535)
    finally:
        vehicle_sock.close()
        spoofer.close()


def test_signed_link_defaults_to_the_sitl_vehicle_address():
    link = MavlinkVehicleLink(3, listen="127.0.0.1:0", port_base=20000, signing_key=KEY)
    with link:
        assert link.vehicle_address == ("127.0.0.1", 20042)  # PORT_BASE + 40 + id - 1
    unsigned = MavlinkVehicleLink(3, listen="127.0.0.1:0", port_base=20000)
    with unsigned:
        assert unsigned.vehicle_address is None  # learned from the vehicle's packets
