"""A ground station that only listens (QGroundControl on 14550) is sent telemetry."""

import signal
import socket
import subprocess
import sys
import time

import pytest

from swarm.core import geodesy
from swarm.core.config import DEFAULT_WORLD_ORIGIN
from swarm.mavlink.codec import new_codec
from swarm.mavlink.px4 import decode_px4_custom_mode

pytestmark = [pytest.mark.integration, pytest.mark.system]


def test_listening_ground_station_gets_heartbeat_and_position():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as gcs:
        gcs.bind(("127.0.0.1", 0))
        gcs.settimeout(0.5)
        port = gcs.getsockname()[1]
        proc = subprocess.Popen(
            [sys.executable, "-m", "agents.vehicle", "--id", "3", "--listen", "127.0.0.1:0",
             "--target", "127.0.0.1:9", "--gcs", f"127.0.0.1:{port}", "--start", "4", "5"],
            start_new_session=True, stderr=subprocess.DEVNULL)
        try:
            mav = new_codec(255, 190)
            seen = {}
            deadline = time.monotonic() + 30.0
            wanted = {"HEARTBEAT", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT"}
            while time.monotonic() < deadline and not wanted <= set(seen):
                try:
                    data, _ = gcs.recvfrom(4096)
                except TimeoutError:
                    continue
                for m in mav.parse_buffer(data) or []:
                    seen.setdefault(m.get_type(), m)
            hb, pos = seen["HEARTBEAT"], seen["LOCAL_POSITION_NED"]
            assert (hb.get_srcSystem(), hb.type, hb.autopilot) == (3, 2, 12)
            assert decode_px4_custom_mode(hb.custom_mode) == (4, 3)  # AUTO.LOITER, as PX4
            # On the ground at its boot point: (0, 0, 0) in its local frame, and (4, 5)
            # north-east of the world origin.
            assert (pos.x, pos.y, pos.z) == (0.0, 0.0, 0.0)
            gp = seen["GLOBAL_POSITION_INT"]
            where = geodesy.to_ned(geodesy.Geodetic(*DEFAULT_WORLD_ORIGIN), geodesy.Geodetic(
                gp.lat * 1e-7, gp.lon * 1e-7, gp.alt * 1e-3))
            assert where == (pytest.approx(4.0, abs=0.02), pytest.approx(5.0, abs=0.02),
                             pytest.approx(0.0, abs=1e-3))
            assert gp.relative_alt == 0
        finally:
            proc.send_signal(signal.SIGINT)
            assert proc.wait(15) == 0
