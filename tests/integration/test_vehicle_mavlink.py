"""The simulated vehicle as a real process, flown over real UDP MAVLink 2.

A plain pymavlink client plays the ground station / offboard program (as QGC or
MAVSDK would), then `MavlinkVehicleLink` is used against the same kind of
process. Every vehicle is started with `start_new_session=True`, stopped with
SIGINT, and must exit 0; ports are chosen by binding to port 0.
"""

from __future__ import annotations

import math
import os
import re
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
from conftest import wait_until

os.environ.setdefault("MAVLINK20", "1")  # before mavutil is imported: speak MAVLink 2
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from swarm.core.config import DEFAULT_WORLD_ORIGIN  # noqa: E402
from swarm.core.errors import LinkError  # noqa: E402
from swarm.mavlink.link import MavlinkVehicleLink  # noqa: E402
from swarm.mavlink.px4 import PX4_AUTO_LOITER, PX4_OFFBOARD

# Every test starts the vehicle process (or its CLI) and talks to it over UDP.
pytestmark = [pytest.mark.integration, pytest.mark.system]

# No drift or disturbance, and ready to arm at once: these tests are about the protocol
# (readiness is test_vehicle_flight's and test_vehicle_mavsdk's).
STILL = ("--drift", "zero", "--disturbance", "zero", "--ready-after", "0")
KEY = bytes(range(100, 132))
STARTUP_S = 30.0  # generous: a loaded machine imports numpy/scipy/pydantic slowly


# --------------------------------------------------------------------------- processes


class VehicleProcess:
    def __init__(self, args: list[str], log_path: Path) -> None:
        self.log_path = log_path
        self._log = open(log_path, "wb")  # a file, not a pipe: a full pipe would block it
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "agents.vehicle", *args],
            stdout=subprocess.DEVNULL,
            stderr=self._log,
            start_new_session=True,
        )

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")

    def listen_port(self, timeout: float = STARTUP_S) -> int:
        """The port the vehicle bound (it logs it), waiting for the log line."""

        def port() -> re.Match | None:
            return re.search(r"listening on [\d.]+:(\d+)", self.log())

        # The log line is the only place the port bound to 0 is told; give up early if
        # the vehicle exits.
        wait_until(lambda: port() is not None or self.proc.poll() is not None, timeout)
        m = port()
        if m is None:
            pytest.fail(f"vehicle did not report its port; log:\n{self.log()}")
        return int(m.group(1))

    def stop(self, timeout: float = 10.0) -> int:
        """SIGINT, as a terminal would; return the exit code."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
        try:
            return self.proc.wait(timeout)
        finally:
            self.cleanup()

    def cleanup(self) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait(5)
        self._log.close()


@pytest.fixture
def start_vehicle(tmp_path: Path) -> Iterator[Callable[..., VehicleProcess]]:
    started: list[VehicleProcess] = []

    def start(*args: str) -> VehicleProcess:
        vp = VehicleProcess(list(args), tmp_path / f"vehicle-{len(started)}.log")
        started.append(vp)
        return vp

    yield start
    for vp in started:  # nothing is left running, whatever the test did
        vp.cleanup()


@contextmanager
def ground_station(device: str = "udpin:127.0.0.1:0") -> Iterator[mavutil.mavfile]:
    """A plain pymavlink connection, as a ground station or offboard script opens it."""
    conn = mavutil.mavlink_connection(
        device, source_system=255, source_component=190, dialect="common"
    )
    try:
        yield conn
    finally:
        conn.close()


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def recv_until(
    conn: mavutil.mavfile,
    accept: Callable[[object], bool],
    timeout: float,
    stream: tuple[float, float] | None = None,
    seen: list | None = None,
):
    """Receive until accept(msg) or timeout (None); meanwhile stream a velocity
    setpoint (vn, ve) at 20 Hz if asked; append every message to `seen`."""
    deadline = time.monotonic() + timeout
    next_sp = time.monotonic()
    while time.monotonic() < deadline:
        if stream is not None and time.monotonic() >= next_sp:
            next_sp += 0.05
            send_setpoint(conn, *stream)
        m = conn.recv_match(blocking=True, timeout=0.02)
        if m is None:
            continue
        if seen is not None:
            seen.append(m)
        if accept(m):
            return m
    return None


def send_setpoint(conn: mavutil.mavfile, vn: float, ve: float, target: int = 1) -> None:
    conn.mav.set_position_target_local_ned_send(
        0,
        target,
        1,
        mavlink.MAV_FRAME_LOCAL_NED,
        3527,
        0,
        0,
        0,
        vn,
        ve,
        0,
        0,
        0,
        0,
        0,
        0,
    )


def take_off(link: MavlinkVehicleLink, altitude: float = 3.0) -> None:
    """NAV_TAKEOFF to altitude m above the ground (the vehicle's origin altitude), then
    wait for AUTO.LOITER there: horizontal flight needs the vehicle off the ground."""
    link.takeoff(DEFAULT_WORLD_ORIGIN[2] + altitude)
    assert link.wait_until(lambda: link.mode == "AUTO.LOITER", 30.0), link.mode


def is_type(kind: str) -> Callable[[object], bool]:
    return lambda m: m.get_type() == kind


def is_ack(command: int) -> Callable[[object], bool]:
    return lambda m: m.get_type() == "COMMAND_ACK" and m.command == command


# --------------------------------------------------------------------------- tests


def test_plain_pymavlink_ground_station_flies_it(start_vehicle):
    with ground_station() as gcs:
        gcs_port = gcs.port.getsockname()[1]
        vp = start_vehicle(
            "--id", "1", "--listen", "127.0.0.1:0", "--target", f"127.0.0.1:{gcs_port}", *STILL,
            "--offboard-loss-action", "5",  # hold on a loss (PX4's default returns)
        )
        hb = gcs.wait_heartbeat(timeout=STARTUP_S)
        assert hb is not None, vp.log()
        assert (hb.type, hb.autopilot) == (mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4)
        assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 1)
        assert hb.get_msgbuf()[0] == mavlink.PROTOCOL_MARKER_V2  # MAVLink 2 on the wire
        assert gcs.flightmode == "LOITER" and not gcs.motors_armed()  # PX4 boots in it

        # AUTOPILOT_VERSION on request.
        gcs.mav.command_long_send(
            1,
            1,
            mavlink.MAV_CMD_REQUEST_MESSAGE,
            0,
            mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
            0,
            0,
            0,
            0,
            0,
            0,
        )
        ack = recv_until(gcs, is_ack(mavlink.MAV_CMD_REQUEST_MESSAGE), 3.0)
        assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED
        av = recv_until(gcs, is_type("AUTOPILOT_VERSION"), 3.0)
        assert av is not None
        assert av.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        assert av.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED

        # OFFBOARD without a setpoint stream: selected disarmed, then the arm is refused,
        # as PX4 does.
        gcs.set_mode("OFFBOARD")  # pymavlink's own PX4 helper (MAV_CMD_DO_SET_MODE)
        ack = recv_until(gcs, is_ack(mavlink.MAV_CMD_DO_SET_MODE), 3.0)
        assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED
        gcs.mav.command_long_send(
            1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0
        )
        ack = recv_until(gcs, is_ack(mavlink.MAV_CMD_COMPONENT_ARM_DISARM), 3.0)
        assert ack is not None and ack.result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        gcs.set_mode("LOITER")
        ack = recv_until(gcs, is_ack(mavlink.MAV_CMD_DO_SET_MODE), 3.0)
        assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED

        # Arm: ACK accepted, then a heartbeat with SAFETY_ARMED.
        gcs.mav.command_long_send(
            1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0
        )
        ack = recv_until(gcs, is_ack(mavlink.MAV_CMD_COMPONENT_ARM_DISARM), 3.0)
        assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED
        hb = recv_until(gcs, is_type("HEARTBEAT"), 3.0)
        assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        assert hb.system_status == mavlink.MAV_STATE_ACTIVE

        # Take off to 3 m: AUTO.TAKEOFF, then AUTO.LOITER there.
        nan = math.nan
        gcs.mav.command_long_send(1, 1, mavlink.MAV_CMD_NAV_TAKEOFF, 0, nan, 0, 0, nan, nan,
                                  nan, DEFAULT_WORLD_ORIGIN[2] + 3.0)
        ack = recv_until(gcs, is_ack(mavlink.MAV_CMD_NAV_TAKEOFF), 3.0)
        assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED
        hb = recv_until(gcs, lambda m: m.get_type() == "HEARTBEAT"
                        and m.custom_mode == PX4_AUTO_LOITER.custom_mode, 30.0)
        assert hb is not None, "no AUTO.LOITER after the take-off"

        # Stream setpoints, then OFFBOARD: ACK, and the very next heartbeat says so.
        north = (1.0, 0.0)
        recv_until(gcs, lambda m: False, 0.5, stream=north)
        gcs.set_mode("OFFBOARD")
        ack = recv_until(gcs, is_ack(mavlink.MAV_CMD_DO_SET_MODE), 3.0, stream=north)
        assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED
        hb = recv_until(gcs, is_type("HEARTBEAT"), 3.0, stream=north)
        assert hb.custom_mode == PX4_OFFBOARD.custom_mode
        assert gcs.flightmode == "OFFBOARD"

        # Fly 1 m/s north for 2 s of vehicle time.
        first = recv_until(gcs, is_type("LOCAL_POSITION_NED"), 1.0, stream=north)
        positions = [first]
        last = recv_until(
            gcs,
            lambda m: (
                m.get_type() == "LOCAL_POSITION_NED"
                and positions.append(m) is None
                and m.time_boot_ms - first.time_boot_ms >= 2000
            ),
            6.0,
            stream=north,
        )
        assert last is not None, "no 2 s of LOCAL_POSITION_NED"
        t_last_setpoint = time.monotonic()
        dt = (last.time_boot_ms - first.time_boot_ms) / 1000.0
        assert last.x - first.x == pytest.approx(dt * 1.0, abs=0.06)
        assert last.x - first.x == pytest.approx(2.0, abs=0.2)
        assert abs(last.y - first.y) < 1e-3 and last.z == pytest.approx(-3.0, abs=0.1)
        assert last.vx == pytest.approx(1.0, abs=1e-3)
        assert len(positions) / dt >= 20.0  # LOCAL_POSITION_NED at >= 20 Hz

        # Silence: within COM_OF_LOSS_T (1 s) + margin the vehicle holds (AUTO.LOITER).
        seen: list = []
        hb = recv_until(
            gcs,
            lambda m: m.get_type() == "HEARTBEAT" and m.custom_mode == PX4_AUTO_LOITER.custom_mode,
            4.0,
            seen=seen,
        )
        assert hb is not None, "no switch to AUTO.LOITER after setpoints stopped"
        elapsed = time.monotonic() - t_last_setpoint
        assert 0.7 <= elapsed <= 3.0, elapsed  # COM_OF_LOSS_T = 1 s, plus margin
        assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        assert gcs.flightmode == "LOITER"
        texts = [m.text for m in seen if m.get_type() == "STATUSTEXT"]
        texts += [m.text for m in [recv_until(gcs, is_type("STATUSTEXT"), 0.3)] if m]
        assert any("Failsafe" in str(t) for t in texts), texts

        # ... and the position stops changing.
        p1 = recv_until(gcs, is_type("LOCAL_POSITION_NED"), 1.0)
        recv_until(gcs, lambda m: False, 0.5)
        p2 = recv_until(gcs, is_type("LOCAL_POSITION_NED"), 1.0)
        assert p2.time_boot_ms - p1.time_boot_ms >= 400
        assert math.hypot(p2.x - p1.x, p2.y - p1.y) < 1e-3
        assert p2.vx == pytest.approx(0.0, abs=1e-6)

        # A disarm in the air is denied (PX4: "Disarming denied: not landed"); forced, it is
        # accepted.
        gcs.mav.command_long_send(
            1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0
        )
        ack = recv_until(gcs, is_ack(mavlink.MAV_CMD_COMPONENT_ARM_DISARM), 3.0)
        assert ack is not None and ack.result == mavlink.MAV_RESULT_DENIED
        gcs.mav.command_long_send(
            1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0, 0, 0, 0
        )
        ack = recv_until(gcs, is_ack(mavlink.MAV_CMD_COMPONENT_ARM_DISARM), 3.0)
        assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED
        assert vp.stop() == 0, vp.log()
    assert "offboard_loss=1" in vp.log()


def test_vehicle_link_as_offboard_program(start_vehicle):
    link = MavlinkVehicleLink(2, listen="127.0.0.1:0")
    with link:
        with pytest.raises(LinkError, match="vehicle address unknown"):
            link.send_velocity(0.0, 0.0)
        with pytest.raises(LinkError, match="no heartbeat from vehicle 2"):
            link.wait_heartbeat(timeout=0.2)
        port = link.local_address[1]
        vp = start_vehicle(
            "--id",
            "2",
            "--listen",
            "127.0.0.1:0",
            "--target",
            f"127.0.0.1:{port}",
            "--start",
            "3",
            "4",
            *STILL,
        )
        hb = link.wait_heartbeat(timeout=STARTUP_S)
        assert hb.system == 2 and hb.mode == "AUTO.LOITER" and not hb.armed
        n0, e0, _ = link.latest_position()
        assert (n0, e0) == (0.0, 0.0)  # the local frame starts where it booted, (3, 4)
        link.arm()
        assert link.armed
        take_off(link)
        link.set_offboard(prestream_s=0.3, down=-3.0)
        assert link.mode == "OFFBOARD"
        n0, e0, _ = link.latest_position()
        lp_mid = None
        t_start = time.monotonic()
        while time.monotonic() < t_start + 1.5:  # a 20 Hz stream, 1 m/s east at 3 m
            link.send_velocity(0.0, 1.0, down=-3.0)
            if lp_mid is None and time.monotonic() > t_start + 0.5:
                lp_mid = link.latest_local_position()
            time.sleep(0.05)  # pacing the stream, not waiting for an event
        link.send_velocity(0.0, 1.0, down=-3.0)
        lp = link.latest_local_position()
        assert time.monotonic() - lp.stamp < 1.0  # kept fresh by the reader thread
        assert lp.east - e0 > 0.8
        # Between two fixes the vehicle moved 1 m/s times its own elapsed time.
        elapsed = (lp.time_boot_ms - lp_mid.time_boot_ms) / 1000.0
        assert elapsed > 0.3
        assert lp.east - lp_mid.east == pytest.approx(elapsed, abs=0.02)
        assert lp.north == pytest.approx(n0, abs=1e-6)
        assert lp.ve == pytest.approx(1.0, abs=1e-3)
        link.hold()
        assert link.mode == "AUTO.LOITER" and link.armed
        link.disarm(force=True)  # in the air only forced (PX4: "Disarming denied")
        assert not link.armed
        assert vp.stop() == 0, vp.log()


def test_pumped_link_reads_in_the_callers_thread_and_hands_the_socket_back(
        start_vehicle, monkeypatch):
    """A control loop that pump()s each tick reads the telemetry itself: between pumps
    the reader thread leaves the socket alone; a command's wait hands it back at once
    (with a grace far beyond the command timeout, only that can bring the ack); a loop
    that stops pumping gets its reader back after the grace."""
    import swarm.mavlink.link as link_module

    monkeypatch.setattr(link_module, "_PUMP_GRACE_S", 30.0)
    link = MavlinkVehicleLink(3, listen="127.0.0.1:0")
    with link:
        vp = start_vehicle("--id", "3", "--listen", "127.0.0.1:0", "--target",
                           f"127.0.0.1:{link.local_address[1]}", *STILL)
        link.wait_heartbeat(timeout=STARTUP_S)
        link.arm()
        link.set_offboard(prestream_s=0.3)
        for _ in range(10):  # a 20 Hz loop that pumps
            link.pump()
            link.send_velocity(0.0, 0.5)
            time.sleep(0.05)
        link.pump()
        pumped = link.latest_local_position()
        time.sleep(0.3)  # about 9 fixes at 30 Hz arrive meanwhile, and wait in the socket
        assert link.latest_local_position() == pumped
        link.pump()
        newer = link.latest_local_position()
        assert newer.time_boot_ms > pumped.time_boot_ms
        link.hold()  # its ack is heard only if the wait handed the socket to the reader
        assert link.mode == "AUTO.LOITER"

        monkeypatch.setattr(link_module, "_PUMP_GRACE_S", 0.3)
        link.pump()
        stopped_at = link.latest_local_position()
        assert wait_until(lambda: link.latest_local_position().time_boot_ms
                          > stopped_at.time_boot_ms + 500, 5.0), "the reader never read again"
        link.disarm()
        assert vp.stop() == 0, vp.log()


def test_ground_station_connecting_to_the_listen_port_is_answered(start_vehicle):
    # The configured target is a port nobody listens on: the vehicle must not care.
    vp = start_vehicle(
        "--id", "3", "--listen", "127.0.0.1:0", "--target", f"127.0.0.1:{free_udp_port()}", *STILL
    )
    port = vp.listen_port()
    with ground_station(f"udpout:127.0.0.1:{port}") as gcs:

        def say_hello() -> None:
            gcs.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)

        say_hello()
        hb = recv_until(gcs, is_type("HEARTBEAT"), 3.0)
        assert hb is not None and hb.get_srcSystem() == 3, vp.log()

        # Garbage, truncated and corrupted datagrams are dropped; the vehicle keeps answering.
        for junk in (b"\x00garbage", b"\xfd\x09\x00\x00", bytes(300), b"\xfe" * 50):
            gcs.port.sendto(junk, ("127.0.0.1", port))
        gcs.mav.command_long_send(
            3,
            1,
            mavlink.MAV_CMD_REQUEST_MESSAGE,
            0,
            mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
            0,
            0,
            0,
            0,
            0,
            0,
        )
        assert recv_until(gcs, is_type("AUTOPILOT_VERSION"), 3.0) is not None

        # SET_MESSAGE_INTERVAL: LOCAL_POSITION_NED at 5 Hz.
        gcs.mav.command_long_send(
            3,
            1,
            mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
            0,
            mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
            200_000,
            0,
            0,
            0,
            0,
            0,
        )
        ack = recv_until(gcs, is_ack(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL), 3.0)
        assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED
        stamps: list[int] = []
        recv_until(
            gcs,
            lambda m: (
                m.get_type() == "LOCAL_POSITION_NED"
                and stamps.append(m.time_boot_ms) is None
                and len(stamps) >= 7
            ),
            5.0,
        )
        # The first may predate the change; the mean of the rest is the new interval
        # (single gaps jitter with the machine's load, the schedule does not drift).
        assert len(stamps) >= 7, stamps
        mean_gap = (stamps[-1] - stamps[1]) / (len(stamps) - 2)
        assert 180 <= mean_gap <= 220, stamps

        # The link, too, can connect to the vehicle's listen port and fly it.
        with MavlinkVehicleLink(3, listen="127.0.0.1:0", vehicle=f"127.0.0.1:{port}") as link:
            link.wait_heartbeat(timeout=5.0)
            link.arm()
            assert link.armed
        say_hello()
        hb = recv_until(  # the ground station sees it too (older heartbeats may be queued)
            gcs,
            lambda m: (
                m.get_type() == "HEARTBEAT"
                and bool(m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            ),
            3.0,
        )
        assert hb is not None
    assert vp.stop() == 0, vp.log()
    assert re.search(r"malformed=\d+", vp.log()), vp.log()


def test_signed_vehicle_rejects_unsigned_arm(start_vehicle, tmp_path):
    key_file = tmp_path / "key.hex"
    key_file.write_text(KEY.hex() + "\n")
    with ground_station() as gcs:
        vp = start_vehicle(
            "--id",
            "4",
            "--listen",
            "127.0.0.1:0",
            "--target",
            f"127.0.0.1:{gcs.port.getsockname()[1]}",
            "--signing-key-file",
            str(key_file),
            *STILL,
        )
        hb = gcs.wait_heartbeat(timeout=STARTUP_S)
        assert hb is not None, vp.log()
        assert hb.get_signed() is False  # the unsigned client cannot check it ...
        assert hb._header.incompat_flags & mavlink.MAVLINK_IFLAG_SIGNED  # ... but it is signed

        # Unsigned arm: no ACK, still disarmed.
        gcs.mav.command_long_send(
            4, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0
        )
        seen: list = []
        assert recv_until(gcs, is_ack(mavlink.MAV_CMD_COMPONENT_ARM_DISARM), 1.2, seen=seen) is None
        hbs = [m for m in seen if m.get_type() == "HEARTBEAT"]
        assert hbs and not any(m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED for m in hbs)

        # Signed with the right key: accepted.
        gcs.setup_signing(KEY, sign_outgoing=True)
        gcs.mav.command_long_send(
            4, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0
        )
        ack = recv_until(gcs, is_ack(mavlink.MAV_CMD_COMPONENT_ARM_DISARM), 3.0)
        assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED
        assert ack.get_signed()  # and the reply's signature checks out

        # The link with the key, connecting to the listen port, is served.
        port = vp.listen_port()
        with MavlinkVehicleLink(
            4, listen="127.0.0.1:0", vehicle=f"127.0.0.1:{port}", signing_key=KEY
        ) as link:
            assert link.wait_heartbeat(timeout=5.0).armed
            link.disarm()
        assert vp.stop() == 0, vp.log()
    assert "signature_rejected=1" in vp.log()


def test_cli_exit_codes(tmp_path):
    def run(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run(
            [sys.executable, "-m", "agents.vehicle", *args],
            capture_output=True,
            text=True,
            timeout=30,
            start_new_session=True,
        )

    r = run("--help")
    assert r.returncode == 0 and "--signing-key" in r.stdout and "14580" in r.stdout
    r = run("--id", "300")
    assert r.returncode == 2 and "--id" in r.stderr and "(got 300)" in r.stderr
    r = run("--target", "nowhere")
    assert r.returncode == 2 and "HOST:PORT" in r.stderr
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        r = run("--listen", f"127.0.0.1:{taken.getsockname()[1]}", "--target", "127.0.0.1:9")
    assert r.returncode == 1 and "cannot bind" in r.stderr


def _wakeups(pid: int) -> int:
    """Voluntary context switches of the process's main thread (its wake-ups)."""
    status = Path(f"/proc/{pid}/status").read_text()
    return int(re.search(r"voluntary_ctxt_switches:\s+(\d+)", status).group(1))


def test_the_vehicle_wakes_once_a_physics_step_however_fast_setpoints_come(start_vehicle):
    """1000 setpoints a second: the vehicle reads them at its 200 Hz steps (as an autopilot
    reads offboard setpoints at its controller's rate), not one wake-up per datagram, and
    still follows them."""
    link = MavlinkVehicleLink(3, listen="127.0.0.1:0")
    with link:
        vp = start_vehicle("--id", "3", "--listen", "127.0.0.1:0", "--target",
                           f"127.0.0.1:{link.local_address[1]}", "--physics-hz", "200",
                           *STILL)
        assert link.wait_heartbeat(timeout=STARTUP_S) is not None, vp.log()
        link.arm()
        take_off(link)
        link.set_offboard(prestream_s=0.3)
        w0, t0 = _wakeups(vp.proc.pid), time.monotonic()
        sent = 0
        while time.monotonic() < t0 + 2.0:
            link.send_velocity(0.0, 1.0)
            sent += 1
            time.sleep(0.001)  # pacing: about 1000 datagrams a second
        elapsed = time.monotonic() - t0
        rate, flood = (_wakeups(vp.proc.pid) - w0) / elapsed, sent / elapsed
        assert flood > 250, f"only {flood:.0f} setpoints/s sent: not a flood"
        # Woken per datagram it would be about 200 + flood a second.
        assert rate < 200 + 0.5 * flood, f"{rate:.0f} wake-ups/s for {flood:.0f} setpoints/s"
        link.pump()
        assert link.latest_local_position().ve == pytest.approx(1.0, abs=1e-3)
        assert vp.stop() == 0, vp.log()


def _stream(link: MavlinkVehicleLink, stop, hz: float = 20.0) -> None:
    while not stop.wait(1.0 / hz):
        link.send_velocity(0.0, 1.0)


def test_a_stalled_vehicle_does_not_call_queued_setpoints_lost_but_real_silence_is(
        start_vehicle):
    """The vehicle process not scheduled for 1.5 s (SIGSTOP: a busy host), while its
    offboard program keeps streaming: the setpoints sit in its socket, so COM_OF_LOSS_T
    (1 s) must not fire. It fired on the first step after the wake-up, before the read,
    whenever the stall fell in the step's sleep. Silence that is the program's own is
    still a loss, stall or not."""
    import threading

    link = MavlinkVehicleLink(4, listen="127.0.0.1:0")
    with link:
        vp = start_vehicle("--id", "4", "--listen", "127.0.0.1:0", "--target",
                           f"127.0.0.1:{link.local_address[1]}", *STILL,
                           "--offboard-loss-action", "5")  # a loss holds
        assert link.wait_heartbeat(timeout=STARTUP_S) is not None, vp.log()
        link.arm()
        take_off(link)  # in the air: on the ground it would disarm itself (COM_DISARM_PRFLT)
        link.set_offboard(prestream_s=0.3)
        stop = threading.Event()
        streamer = threading.Thread(target=_stream, args=(link, stop), daemon=True)
        streamer.start()
        try:
            for _ in range(3):  # three stalls, wherever in its loop each one falls
                time.sleep(0.4)
                os.kill(vp.proc.pid, signal.SIGSTOP)
                time.sleep(1.5)
                os.kill(vp.proc.pid, signal.SIGCONT)
            time.sleep(1.5)  # a heartbeat or two after the last wake-up
            assert "Offboard signal lost" not in vp.log(), vp.log()
            assert link.mode == "OFFBOARD", vp.log()
            assert "offboard-loss clocks held" in vp.log()
        finally:
            stop.set()
            streamer.join(2.0)
        # The program goes quiet, then the vehicle stalls: the loss comes, late by the
        # stall at most (held once: the spell is not held again at the next step).
        before = len(vp.log())
        os.kill(vp.proc.pid, signal.SIGSTOP)
        time.sleep(1.5)
        os.kill(vp.proc.pid, signal.SIGCONT)
        wait_until(lambda: link.mode == "AUTO.LOITER", 4.0)
        after = vp.log()[before:]
        assert "Offboard signal lost" in after, after
        held = [float(x) for x in re.findall(r"stalled ([\d.]+) s; offboard-loss", after)]
        assert 1.2 <= sum(held) <= 2.2, after
        assert vp.stop() == 0, vp.log()


def test_an_agent_slow_to_start_keeps_the_stream_from_the_moment_it_enters_offboard(
        start_vehicle, monkeypatch):
    """Whatever an agent does once at start-up (here its collection, slowed to 1.5 s as
    on a host whose cores 64 starting agents take) comes before it enters OFFBOARD:
    from then on every gap in its setpoints counts towards COM_OF_LOSS_T (1 s). The
    agent process's own code flies a real vehicle process over UDP; only the Zenoh
    side is in memory (agent 1 hears nobody)."""
    from agents import agent
    from swarm.app import shell
    from swarm.net.transport import InMemoryTransport

    real_freeze = shell.freeze_startup_objects

    def slow_freeze() -> None:
        time.sleep(1.5)
        real_freeze()

    monkeypatch.setattr(shell, "freeze_startup_objects", slow_freeze)
    agent_port = free_udp_port()
    vp = start_vehicle("--id", "1", "--listen", "127.0.0.1:0", "--target",
                       f"127.0.0.1:{agent_port}", *STILL)
    vp.listen_port()
    config = agent.AgentConfig(agent_id=1, scenario="scale-consensus",
                               mavlink_listen=f"127.0.0.1:{agent_port}", duration_s=2.5,
                               heartbeat_timeout_s=STARTUP_S)
    assert agent.run(config, transport=InMemoryTransport()) == 0
    log = vp.log()
    assert "mode OFFBOARD" in log, log
    assert "Offboard signal lost" not in log, log
    assert vp.stop() == 0, vp.log()


def test_an_agent_whose_vehicle_never_gets_ready_exits_1_naming_the_step(start_vehicle,
                                                                          tmp_path):
    """A vehicle that never passes its pre-arm checks (PX4 with a failing estimator): the
    agent process waits --ready-timeout, says which step and why on one line, exits 1,
    and never arms it."""
    agent_port = free_udp_port()
    vp = start_vehicle("--id", "1", "--listen", "127.0.0.1:0", "--target",
                       f"127.0.0.1:{agent_port}", "--ready-after", "1000")
    port = vp.listen_port()
    run = subprocess.run(
        [sys.executable, "-m", "swarm", "agent", "--id", "1", "--scenario", "paper-consensus",
         "--mavlink-listen", f"127.0.0.1:{agent_port}", "--vehicle", f"127.0.0.1:{port}",
         "--ready-timeout", "2", "--heartbeat-timeout", str(STARTUP_S)],
        capture_output=True, text=True, timeout=STARTUP_S + 30, start_new_session=True)
    assert run.returncode == 1, run.stderr[-2000:]
    last = run.stderr.strip().splitlines()[-1]
    assert last == ("swarm agent: link error: ready: vehicle 1 did not report its pre-arm "
                    "checks passed within 2 s"), run.stderr[-2000:]
    assert "armed" not in vp.log().replace("disarmed", ""), vp.log()
    assert vp.stop() == 0, vp.log()
