"""The flight around the mission (swarm.runtime.flight.Flight) on the in-memory vehicle:
the simulated PX4-like vehicle's own state machine, in sim time, without a socket."""

from __future__ import annotations

import pytest

from swarm.core.config import DEFAULT_WORLD_ORIGIN
from swarm.core.geodesy import Geodetic
from swarm.mavlink.fake import InMemoryVehicleLink
from swarm.runtime.flight import Flight, FlightError, FlightOptions

ORIGIN = Geodetic(*DEFAULT_WORLD_ORIGIN)


class Never:
    def is_set(self) -> bool:
        return False


def _flight(start=(30.0, -20.0), ready_after_s=4.0,
            **options) -> tuple[Flight, InMemoryVehicleLink]:
    link = InMemoryVehicleLink(3, start=start, ready_after_s=ready_after_s).open()
    link.wait_heartbeat(5.0)
    return Flight(link, ORIGIN, FlightOptions(**options), agent_id=3), link


def _fly_leg(flight: Flight, link: InMemoryVehicleLink, vn: float, ve: float, seconds: float):
    for _ in range(int(seconds / 0.05)):
        flight.setpoint(vn, ve)
        link.step(0.05)


def test_the_vehicle_is_placed_in_the_swarm_frame_flown_at_its_altitude_and_landed():
    flight, link = _flight(altitude_m=4.0)
    assert flight.prepare(Never())
    local = link.latest_local_position()
    assert flight.to_swarm(local.north, local.east) == pytest.approx((30.0, -20.0), abs=0.05)
    assert flight.take_off(Never())
    assert link.armed and flight.altitude_of(link.latest_local_position().down) == \
        pytest.approx(4.0, abs=0.5)
    flight.enter_offboard()
    assert link.mode == "OFFBOARD"
    _fly_leg(flight, link, 1.0, 0.0, 5.0)
    local = link.latest_local_position()
    north, _ = flight.to_swarm(local.north, local.east)
    assert 33.0 < north < 36.0  # 5 s at 1 m/s north from 30 m
    assert flight.altitude_of(local.down) == pytest.approx(4.0, abs=0.2)
    flight.end()
    assert flight.landed_and_disarmed and not link.armed
    assert link.latest_local_position().down == pytest.approx(0.0, abs=0.1)


def test_return_to_launch_lands_at_home():
    flight, link = _flight(on_end="rtl")
    flight.prepare(Never())
    flight.take_off(Never())
    flight.enter_offboard()
    _fly_leg(flight, link, 3.0, 3.0, 8.0)
    away = link.latest_local_position()
    assert (away.north ** 2 + away.east ** 2) ** 0.5 > 20.0
    flight.end()
    home = link.latest_local_position()
    assert flight.landed_and_disarmed
    assert (home.north ** 2 + home.east ** 2) ** 0.5 < 1.5  # down where it took off


def test_hold_at_the_end_leaves_the_vehicle_armed_in_the_air():
    flight, link = _flight(on_end="hold")
    flight.prepare(Never())
    flight.take_off(Never())
    flight.enter_offboard()
    flight.end()
    link.step(3.0)
    assert link.armed and link.mode == "AUTO.LOITER" and not flight.landed_and_disarmed
    assert flight.altitude_of(link.latest_local_position().down) == pytest.approx(5.0, abs=0.5)


def test_a_vehicle_never_ready_is_refused_naming_the_step_and_never_armed():
    flight, link = _flight(ready_after_s=1000.0, ready_timeout_s=3.0)
    with pytest.raises(FlightError, match=r"^ready: vehicle 3 did not report its pre-arm "
                       r"checks passed within 3 s"):
        flight.prepare(Never())
    assert not link.armed


def test_a_take_off_that_cannot_reach_its_altitude_is_refused_naming_the_step():
    flight, link = _flight(altitude_m=50.0, climb_timeout_s=5.0)
    flight.prepare(Never())
    with pytest.raises(FlightError, match=r"^takeoff: vehicle 3 at .* m of 50 m after 5 s"):
        flight.take_off(Never())


def test_a_vehicle_already_flying_is_taken_over_without_a_second_take_off():
    """An agent restarted mid-flight: its vehicle is armed in the air (held by its failsafe)."""
    first, link = _flight()
    first.prepare(Never())
    first.take_off(Never())
    height = first.altitude_of(link.latest_local_position().down)
    again = Flight(link, ORIGIN, FlightOptions(), agent_id=3)
    assert again.prepare(Never()) and again.take_off(Never())
    assert link.armed and again.took_off
    assert again.altitude_of(link.latest_local_position().down) == pytest.approx(height, abs=0.3)
    again.enter_offboard()
    assert link.mode == "OFFBOARD"


def test_a_flight_stopped_before_arming_never_arms():
    flight, link = _flight()
    flight.prepare(Never())

    class Stopped:
        def is_set(self) -> bool:
            return True

    assert flight.take_off(Stopped()) is False
    flight.end()
    assert not link.armed and not flight.took_off


class ReadsHigh:
    """The in-memory link, its local height read `over` m high (PX4 settles its take-off
    AMSL, and its local height can read about a metre over)."""

    def __init__(self, link: InMemoryVehicleLink, over: float) -> None:
        self._link, self._over = link, over

    def __getattr__(self, name):
        return getattr(self._link, name)

    def latest_local_position(self):
        import dataclasses

        local = self._link.latest_local_position()
        return None if local is None else dataclasses.replace(local, down=local.down - self._over)


class HomeReadEarly:
    """The in-memory link, its home read `off` m below the ground it stands on, in its
    local z and its AMSL altitude alike (PX4's first HOME_POSITION, sent before its
    estimator settled its height)."""

    def __init__(self, link: InMemoryVehicleLink, off: float) -> None:
        self._link, self._off = link, off

    def __getattr__(self, name):
        return getattr(self._link, name)

    @property
    def home(self):
        import dataclasses

        home = self._link.home
        return None if home is None else dataclasses.replace(
            home, down=home.down + self._off, alt=home.alt - self._off)


@pytest.mark.parametrize("off", [0.6, 1.5])
def test_the_altitude_is_held_above_the_ground_the_vehicle_armed_on_not_an_early_home(off):
    _, link = _flight()
    flight = Flight(HomeReadEarly(link, off), ORIGIN,
                    FlightOptions(altitude_m=4.0, climb_timeout_s=30.0), agent_id=3)
    assert flight.prepare(Never())
    ground = link.latest_local_position().down
    assert flight.take_off(Never())  # the climb reaches it (its target AMSL is the ground's)
    flight.enter_offboard()
    _fly_leg(flight, link, 1.0, 0.0, 5.0)
    assert ground - link.latest_local_position().down == pytest.approx(4.0, abs=0.2)


def test_a_local_z_far_from_the_home_is_not_taken_for_the_ground():
    # a position still from before the vehicle restarted (it was flying at 5 m)
    _, link = _flight()
    flight = Flight(ReadsHigh(link, 5.0), ORIGIN, FlightOptions(altitude_m=4.0), agent_id=3)
    assert flight.prepare(Never())
    home_hold = flight.hold_down
    flight._hold_above_the_ground()
    assert flight.hold_down == home_hold == link.home.down - 4.0


def test_a_take_off_that_settles_above_its_altitude_is_done():
    _, link = _flight()
    # 1.5 m over: past the 0.5 m tolerance wherever in it the vehicle ends its climb.
    flight = Flight(ReadsHigh(link, 1.5), ORIGIN, FlightOptions(climb_timeout_s=30.0),
                    agent_id=3)
    assert flight.prepare(Never())
    assert flight.take_off(Never())


def test_a_vehicle_gone_while_it_lands_ends_the_wait_at_its_loss_not_the_landing_timeout():
    # Its process killed (say with its launcher) after the land command was acked: the
    # agent cannot see it land, and says so after vehicle_loss_s, not 90 s.
    flight, link = _flight(altitude_m=4.0, vehicle_loss_s=3.0, landing_timeout_s=90.0)
    assert flight.prepare(Never()) and flight.take_off(Never())
    flight.enter_offboard()
    _fly_leg(flight, link, 0.0, 0.0, 1.0)
    land = link.land

    def land_then_vanish() -> None:
        land()
        link._deliver = lambda packets: None  # nothing heard from it again

    link.land = land_then_vanish
    started = link.now()
    with pytest.raises(FlightError, match="land: vehicle 3 went silent while coming down"):
        flight.end()
    assert link.now() - started < 5.0
    assert not flight.landed_and_disarmed
