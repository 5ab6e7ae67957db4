"""The world frame's geodetic conversions (swarm.core.geodesy)."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from swarm.core.geodesy import EARTH_RADIUS_M, Geodetic, check_geodetic, from_ned, to_ned

ORIGIN = Geodetic(30.7415, 76.7840, 350.0)


@given(st.floats(-5000, 5000), st.floats(-5000, 5000), st.floats(-200, 200),
       st.floats(-60, 60), st.floats(-179, 179))
def test_a_point_goes_to_latitude_and_longitude_and_back_within_a_micrometre(n, e, d, lat, lon):
    origin = Geodetic(lat, lon, 100.0)
    back = to_ned(origin, from_ned(origin, n, e, d))
    assert back == pytest.approx((n, e, d), abs=1e-6)


def test_north_and_east_are_great_circle_distances_from_the_origin():
    one_degree_of_latitude = EARTH_RADIUS_M * math.pi / 180.0  # 111 195 m
    north, east, down = to_ned(ORIGIN, Geodetic(ORIGIN.lat + 1.0, ORIGIN.lon, 340.0))
    assert north == pytest.approx(one_degree_of_latitude, rel=1e-9)
    assert east == pytest.approx(0.0, abs=1e-6) and down == pytest.approx(10.0)
    _, east, _ = to_ned(ORIGIN, Geodetic(ORIGIN.lat, ORIGIN.lon + 0.01, 350.0))
    # along a parallel, a degree of longitude is cos(lat) degrees of a great circle
    assert east == pytest.approx(0.01 * one_degree_of_latitude * math.cos(
        math.radians(ORIGIN.lat)), rel=1e-4)


def test_two_local_frames_agree_on_a_point_through_the_world_frame():
    """Vehicle A boots 40 m north of the world origin, vehicle B 30 m east: a point 10 m
    east of A is, in B's frame, 40 m north and 20 m west."""
    home_a, home_b = from_ned(ORIGIN, 40.0, 0.0), from_ned(ORIGIN, 0.0, 30.0)
    point = from_ned(home_a, 0.0, 10.0)
    assert to_ned(home_b, point) == pytest.approx((40.0, -20.0, 0.0), abs=1e-3)


@pytest.mark.parametrize("bad, word", [((90.0, 0.0, 0.0), "latitude"),
                                       ((0.0, 181.0, 0.0), "longitude"),
                                       ((0.0, 0.0, math.nan), "finite"),
                                       ((0.0, 0.0, 20_000.0), "altitude")])
def test_a_point_off_the_earth_is_refused_by_name(bad, word):
    with pytest.raises(ValueError, match=word):
        check_geodetic(bad, "world.origin")
