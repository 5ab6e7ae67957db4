"""A whole flight of `swarm vehicle --id 1` flown by MAVSDK, a real SDK (issue 25).

MAVSDK-Python (the `mavsdk` package; its wheel ships `mavsdk_server`) is what a user
of a PX4 vehicle would fly it with: on the ground at boot, arm, take off to 5 m
(`action.set_takeoff_altitude`, a PARAM_SET of MIS_TAKEOFF_ALT), fly an OFFBOARD
velocity leg at a held altitude, land, and the vehicle disarms itself once landed.
"""

from __future__ import annotations

import asyncio
import math
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest

# The gRPC MAVSDK-Python (mavsdk < 4, the test extras' pin): mavsdk 4 is a native binding
# with another API, without mavsdk_server.
mavsdk = pytest.importorskip("mavsdk.offboard", reason="MAVSDK-Python (pip install "
                             "'mavsdk<4', in the test extras) is not installed")
from mavsdk.offboard import VelocityNedYaw  # noqa: E402

pytestmark = [
    pytest.mark.integration, pytest.mark.system, pytest.mark.timeout(240),
    # MAVSDK's own: its server lookup uses importlib.resources.path, and it warns of its
    # rename to mavsdk-grpc.
    pytest.mark.filterwarnings("ignore::DeprecationWarning"),
    pytest.mark.filterwarnings("ignore::FutureWarning"),
]

TIME_SCALE = 2.0  # sim s per wall s: the flight is ~45 sim s


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


async def _first(stream, predicate=lambda _: True, timeout: float = 60.0):
    """The first item of a MAVSDK telemetry stream that satisfies predicate."""
    async def scan():
        async for item in stream:
            if predicate(item):
                return item
        raise AssertionError("stream ended")
    return await asyncio.wait_for(scan(), timeout)


async def _fly(port: int, grpc_port: int) -> dict:
    from mavsdk import System

    drone = System(port=grpc_port)
    await drone.connect(system_address=f"udpin://0.0.0.0:{port}")
    await _first(drone.core.connection_state(), lambda s: s.is_connected)
    seen: dict = {}
    seen["boot_in_air"] = await _first(drone.telemetry.in_air())
    seen["boot_relative_alt"] = (await _first(drone.telemetry.position())).relative_altitude_m
    await _first(drone.telemetry.health(), lambda h: h.is_armable, timeout=60.0)
    await drone.action.set_takeoff_altitude(5.0)
    seen["takeoff_altitude"] = await drone.action.get_takeoff_altitude()
    await drone.action.arm()
    await drone.action.takeoff()
    top = await _first(drone.telemetry.position(), lambda p: p.relative_altitude_m > 4.5,
                       timeout=60.0)
    seen["reached"] = top.relative_altitude_m
    await _first(drone.telemetry.in_air(), lambda a: a)
    await asyncio.sleep(3.0 / TIME_SCALE)  # AUTO.LOITER settles at the take-off altitude
    start = await _first(drone.telemetry.position_velocity_ned())
    await drone.offboard.set_velocity_ned(VelocityNedYaw(1.0, 0.0, 0.0, 0.0))
    await drone.offboard.start()
    altitudes = []
    loop = asyncio.get_running_loop()
    end = loop.time() + 5.0 / TIME_SCALE
    async for p in drone.telemetry.position():
        altitudes.append(p.relative_altitude_m)
        if loop.time() >= end:
            break
    leg = await _first(drone.telemetry.position_velocity_ned())
    seen["leg_north_m"] = leg.position.north_m - start.position.north_m
    seen["leg_altitudes"] = altitudes
    await drone.offboard.stop()
    await drone.action.land()
    await _first(drone.telemetry.in_air(), lambda a: not a, timeout=90.0)
    await _first(drone.telemetry.armed(), lambda a: not a, timeout=60.0)  # by landing
    seen["end_relative_alt"] = (await _first(drone.telemetry.position())).relative_altitude_m
    return seen


def test_mavsdk_flies_a_whole_flight_against_the_simulated_vehicle(tmp_path: Path):
    port = _free_udp_port()
    log = open(tmp_path / "vehicle.log", "wb")
    proc = subprocess.Popen(
        [sys.executable, "-m", "agents.vehicle", "--id", "1", "--target", f"127.0.0.1:{port}",
         "--listen", "127.0.0.1:0", "--gcs", "None", "--time-scale", str(TIME_SCALE)],
        stdout=subprocess.DEVNULL, stderr=log, start_new_session=True)
    try:
        seen = asyncio.run(asyncio.wait_for(_fly(port, _free_tcp_port()), 200.0))
    finally:
        proc.send_signal(signal.SIGINT)
        code = proc.wait(15)
        log.close()
    text = (tmp_path / "vehicle.log").read_text(errors="replace")
    assert code == 0, text
    assert seen["boot_in_air"] is False
    assert abs(seen["boot_relative_alt"]) < 0.05
    assert seen["takeoff_altitude"] == pytest.approx(5.0)
    assert seen["reached"] > 4.5
    assert seen["leg_north_m"] > 1.5  # 5 sim s at up to 1 m/s
    # The leg at a held altitude: the take-off's 5 m within the acceptance.
    assert all(math.isfinite(a) and abs(a - 5.0) < 0.9 for a in seen["leg_altitudes"])
    assert abs(seen["end_relative_alt"]) < 0.05
