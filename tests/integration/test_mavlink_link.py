"""The agent's MAVLink link on a real UDP socket of 127.0.0.1, in this process."""

from __future__ import annotations

import threading
import time

import pytest

from swarm.core.errors import LinkError
from swarm.mavlink.link import MavlinkVehicleLink

pytestmark = pytest.mark.integration


def test_a_wait_for_a_silent_vehicle_ends_when_told_to_stop():
    # An agent told to stop (its launcher died) must not wait out the 15 s heartbeat
    # timeout; without the stop the same wait raises LinkError naming the vehicle.
    stop = threading.Event()
    with MavlinkVehicleLink(7, listen="127.0.0.1:0", vehicle="127.0.0.1:9") as link:
        threading.Timer(0.3, stop.set).start()
        t0 = time.monotonic()
        assert link.wait_heartbeat(timeout=15.0, stop=stop) is None
        assert time.monotonic() - t0 < 5.0
        with pytest.raises(LinkError, match="vehicle 7 within 0.3 s"):
            link.wait_heartbeat(timeout=0.3)


def test_a_wait_on_the_vehicle_s_silence_ends_when_it_falls_silent_not_at_the_timeout():
    # An agent waiting for its vehicle to land, whose vehicle died (its fleet killed with
    # the launcher), ends the wait at the loss; the link's condition is notified only by
    # messages, so a predicate on time must be checked again without one.
    from pymavlink import mavutil

    with MavlinkVehicleLink(7, listen="127.0.0.1:0", vehicle="127.0.0.1:9") as link:
        host, port = link.local_address
        vehicle = mavutil.mavlink_connection(f"udpout:{host}:{port}", source_system=7,
                                             source_component=1)
        try:
            vehicle.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_QUADROTOR,
                                       mavutil.mavlink.MAV_AUTOPILOT_PX4, 0, 0, 0)
            assert link.wait_until(lambda: link.latest_heartbeat() is not None, 5.0)
            t0 = time.monotonic()
            assert link.wait_until(lambda: link.silence_s() > 1.0, 30.0)
            assert time.monotonic() - t0 < 5.0
        finally:
            vehicle.close()
