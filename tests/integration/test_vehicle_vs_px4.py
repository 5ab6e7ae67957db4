"""The simulated vehicle and a real PX4 (SITL with SIH) flown by the same pymavlink script.

One flight each: an arm before ready, the wait for the pre-arm check, arm, take-off
with param7 NaN (MIS_TAKEOFF_ALT), land, the disarm by landing. The two must go
through the same modes and landed states and answer the arms alike. It needs a PX4
SITL build (a directory with `px4-sih` and `bin/px4`) in PX4_SITL_DIR; without it
the test is skipped.
"""

from __future__ import annotations

import math
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from swarm.mavlink.px4 import Px4Mode  # noqa: E402

pytestmark = [pytest.mark.integration, pytest.mark.system, pytest.mark.timeout(400)]

PX4_INSTANCE = 4  # PX4 SITL instance this test uses (its ports 14544 / 14584)


def _px4_dir() -> Path:
    where = os.environ.get("PX4_SITL_DIR")
    if not where:
        pytest.skip("PX4_SITL_DIR is not set: no PX4 SITL build to compare the vehicle with")
    path = Path(where)
    if not (path / "px4-sih").is_file() or not (path / "bin" / "px4").is_file():
        pytest.skip(f"PX4_SITL_DIR={where} holds no px4-sih and bin/px4")
    return path


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _fly(port: int, timeout_s: float = 150.0) -> dict:
    """The script, against whatever sends to 127.0.0.1:port; what it saw."""
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=245,
                                      source_component=190, dialect="common")
    seen = {"modes": [], "landed": [], "acks": {}, "texts": []}
    state = {"sysid": None, "armed": False, "prearm": False, "mode": None, "landed": None}
    acks: list = []
    last_hb = [0.0]
    end = time.monotonic() + timeout_s

    def pump(duration: float) -> None:
        until = time.monotonic() + duration
        while time.monotonic() < min(until, end):
            if time.monotonic() - last_hb[0] >= 1.0:
                conn.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID,
                                        0, 0, mavlink.MAV_STATE_ACTIVE)
                last_hb[0] = time.monotonic()
            m = conn.recv_match(blocking=True, timeout=0.02)
            while m is not None:
                handle(m)
                m = conn.recv_match(blocking=False)

    def handle(m) -> None:
        kind = m.get_type()
        if kind == "HEARTBEAT" and m.get_srcComponent() == 1 and m.type != mavlink.MAV_TYPE_GCS:
            state["sysid"] = m.get_srcSystem()
            state["armed"] = bool(m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            mode = Px4Mode.from_custom_mode(m.custom_mode).name
            if mode != state["mode"]:
                seen["modes"].append(mode)
            state["mode"] = mode
        elif kind == "SYS_STATUS":
            state["prearm"] = bool(m.onboard_control_sensors_health
                                   & mavlink.MAV_SYS_STATUS_PREARM_CHECK)
        elif kind == "EXTENDED_SYS_STATE":
            if m.landed_state != state["landed"]:
                seen["landed"].append(m.landed_state)
            state["landed"] = m.landed_state
        elif kind == "COMMAND_ACK":
            acks.append(m)
        elif kind == "STATUSTEXT":
            seen["texts"].append(m.text)

    def wait(predicate, timeout: float) -> bool:
        until = time.monotonic() + timeout
        while time.monotonic() < until and not predicate():
            pump(0.05)
        return predicate()

    def command(cmd: int, *params: float) -> int | None:
        p = list(params) + [0.0] * (7 - len(params))
        n = len(acks)
        conn.mav.command_long_send(state["sysid"], 1, cmd, 0, *p)
        wait(lambda: any(a.command == cmd for a in acks[n:]), 3.0)
        return next((a.result for a in acks[n:] if a.command == cmd), None)

    try:
        assert wait(lambda: state["sysid"] is not None, 60.0), "no heartbeat"
        assert wait(lambda: state["landed"] is not None, 10.0), "no EXTENDED_SYS_STATE"
        if not state["prearm"]:
            seen["acks"]["arm before ready"] = command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert wait(lambda: state["prearm"], 60.0), "never ready to arm"
        seen["acks"]["arm"] = command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        nan = math.nan
        seen["acks"]["takeoff"] = command(mavlink.MAV_CMD_NAV_TAKEOFF, nan, 0, 0, nan, nan, nan,
                                          nan)
        assert wait(lambda: state["mode"] == "AUTO.LOITER"
                    and state["landed"] == mavlink.MAV_LANDED_STATE_IN_AIR, 60.0), seen
        pump(3.0)
        seen["acks"]["land"] = command(mavlink.MAV_CMD_NAV_LAND, 0, 0, 0, nan, nan, nan, nan)
        assert wait(lambda: not state["armed"], 60.0), seen
        pump(2.0)
        return seen
    finally:
        conn.close()


def test_the_vehicle_flies_the_script_as_px4_sitl_does(tmp_path: Path):
    from swarm.app.px4_sitl import Px4Instance, runnable_copy
    from swarm.core.geodesy import Geodetic

    # The build as shipped may not run in place (read-only, its command aliases flattened):
    # the launcher's own runnable copy of it, in this test's directory, started as the
    # launcher starts an instance (SIH, the logger off, a fresh working directory).
    px4 = runnable_copy(_px4_dir(), tmp_path / "px4-cache")
    instance = Px4Instance(agent_id=PX4_INSTANCE + 1, instance=PX4_INSTANCE,
                           home=Geodetic(47.397742, 8.545594, 488.0),
                           workdir=tmp_path / "px4" / str(PX4_INSTANCE))
    instance.workdir.mkdir(parents=True)
    env = dict(os.environ, **instance.env())
    with open(tmp_path / "px4.log", "wb") as log:
        proc = subprocess.Popen([str(px4 / "bin" / "px4"), *instance.args(px4)], env=env,
                                cwd=instance.workdir, stdout=log, stderr=subprocess.STDOUT,
                                start_new_session=True)
    try:
        real = _fly(14540 + PX4_INSTANCE)
    finally:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(15)
    port = _free_udp_port()
    with open(tmp_path / "vehicle.log", "wb") as log:
        proc = subprocess.Popen(
            [sys.executable, "-m", "agents.vehicle", "--id", "1", "--listen", "127.0.0.1:0",
             "--target", f"127.0.0.1:{port}", "--gcs", "None"],
            stdout=subprocess.DEVNULL, stderr=log, start_new_session=True)
    try:
        ours = _fly(port)
    finally:
        proc.send_signal(signal.SIGINT)
        assert proc.wait(15) == 0
    assert ours["modes"] == real["modes"], (ours, real)
    assert ours["landed"] == real["landed"], (ours, real)
    assert ours["acks"] == real["acks"], (ours, real)
    for text in ("Takeoff detected", "Landing detected", "Disarmed by landing"):
        assert any(text in t for t in real["texts"]), real["texts"]
        assert any(text in t for t in ours["texts"]), ours["texts"]
