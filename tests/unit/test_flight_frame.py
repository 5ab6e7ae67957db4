"""The world frame of a vehicle's flight (swarm.runtime.flight.WorldFrame), pure."""

from __future__ import annotations

import pytest

from swarm.core.geodesy import Geodetic, from_ned
from swarm.mavlink.link import HomePosition
from swarm.runtime.flight import WorldFrame

ORIGIN = Geodetic(30.7415, 76.7840, 350.0)


def _home(north: float, east: float, local=(0.0, 0.0, 0.0), ground_amsl: float = 350.0):
    """The HOME_POSITION of a vehicle that booted at (north, east) of the swarm frame, its
    home at `local` in its own frame."""
    where = from_ned(ORIGIN, north, east, 0.0)
    return HomePosition(where.lat, where.lon, ground_amsl, *local, stamp=0.0)


def test_a_vehicle_booted_away_from_the_origin_reports_swarm_positions_from_its_home():
    frame = WorldFrame.from_home(ORIGIN, _home(45.0, 50.0))
    assert frame.to_swarm(0.0, 0.0) == pytest.approx((45.0, 50.0), abs=1e-6)
    assert frame.to_swarm(-35.0, -45.0) == pytest.approx((10.0, 5.0), abs=1e-6)


def test_a_home_off_the_local_origin_is_accounted_for():
    """PX4's home is where it armed or was set, not always its local (0, 0): the local
    position of the home is subtracted, so the same ground point maps to the same place."""
    frame = WorldFrame.from_home(ORIGIN, _home(45.0, 50.0, local=(2.0, -1.0, 0.3)))
    assert frame.to_swarm(2.0, -1.0) == pytest.approx((45.0, 50.0), abs=1e-6)
    assert frame.home_down == 0.3
    assert frame.down_at(5.0) == pytest.approx(-4.7)


def test_two_vehicles_with_their_own_local_frames_agree_in_the_swarm_frame():
    a = WorldFrame.from_home(ORIGIN, _home(-40.0, 35.0))
    b = WorldFrame.from_home(ORIGIN, _home(30.0, -45.0))
    # the reference (10, 5) of paper-consensus, as each vehicle's local frame has it
    local_a, local_b = (50.0, -30.0), (-20.0, 50.0)
    assert a.to_swarm(*local_a) == pytest.approx((10.0, 5.0), abs=1e-3)
    assert b.to_swarm(*local_b) == pytest.approx((10.0, 5.0), abs=1e-3)
