"""The flight around an agent's mission: ready, arm, take off, OFFBOARD, and the way down.

An autopilot (PX4, or the simulated vehicle that mirrors it) boots on the ground with
a local frame of its own. ``Flight`` takes one vehicle from there to the mission and
back, in this order, each step checked against what the vehicle reports:

1. ``prepare``: wait until the vehicle is ready to arm (SYS_STATUS's pre-arm check)
   and has a home position, and fix its ``WorldFrame``: the offset between its local
   frame and the swarm's, from its home (geodetic) and the scenario's world origin;
2. ``take_off``: arm (from a mode PX4 can arm in without a pilot: AUTO.LOITER), take
   off to home + the agent's altitude (MAV_CMD_NAV_TAKEOFF), and wait for the climb;
3. ``enter_offboard``: stream setpoints that hold that altitude, then OFFBOARD;
4. during the mission, ``setpoint`` sends each horizontal velocity with the altitude held;
5. ``end``: land (default), return to launch, or hold, and wait for the landing and the
   autopilot's own disarm.

A vehicle already flying when the agent starts (an agent restarted mid-flight) is
taken over where it is: no second arm or take-off. Each refusal raises ``FlightError``
naming the step and what the vehicle said. Times are the link's waiting time: wall
seconds over UDP, sim seconds for the in-memory vehicle.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Literal

from pymavlink.dialects.v20 import common as mavlink

from swarm.core.errors import LinkError
from swarm.core.geodesy import Geodetic, to_ned

log = logging.getLogger("swarm.agent")

OnEnd = Literal["land", "rtl", "hold"]
ON_END_CHOICES: tuple[str, ...] = ("land", "rtl", "hold")
#: Modes PX4 arms in without a pilot's stick (RC or MANUAL_CONTROL): its AUTO modes and
#: OFFBOARD (with a setpoint stream). From any other, the agent switches to AUTO.LOITER.
ARMABLE_MODES = ("AUTO.LOITER", "AUTO.TAKEOFF", "AUTO.READY")
_ON_GROUND = mavlink.MAV_LANDED_STATE_ON_GROUND
#: m: a landed vehicle's local z this close to its home's is its ground (PX4 SITL: 0.42 m)
_GROUND_FROM_HOME_MAX_M = 2.0
_IN_AIR = (mavlink.MAV_LANDED_STATE_IN_AIR, mavlink.MAV_LANDED_STATE_LANDING,
           mavlink.MAV_LANDED_STATE_TAKEOFF)


class FlightError(LinkError):
    """A step of the flight the vehicle refused or did not complete (its text says which
    step and what the vehicle said); the agent exits 1 with it."""


@dataclass(frozen=True)
class FlightOptions:
    """How the flight goes around the mission. Times are the link's (wall s over UDP)."""

    altitude_m: float = 5.0  # above the vehicle's home
    on_end: OnEnd = "land"
    ready_timeout_s: float = 60.0  # boot to ready to arm: PX4 SITL takes about 5 s
    climb_timeout_s: float = 60.0  # take-off command to the altitude: PX4 SITL ~11 s for 5 m
    landing_timeout_s: float = 90.0  # land / RTL command to the autopilot's own disarm
    altitude_tolerance_m: float = 0.5  # the climb is done this close to the altitude, or above
    #: Silence (the link's clock: sim s) that ends the wait for a landing: a vehicle gone
    #: (its process killed, its link cut) cannot be seen to land, so the agent stops
    #: waiting for it instead of for the whole landing timeout.
    vehicle_loss_s: float = 3.0


@dataclass(frozen=True)
class WorldFrame:
    """One vehicle's local frame against the swarm's: swarm = local + (north, east) m.

    home_down: the home's local z, m NED (the ground under the vehicle at boot)."""

    north: float
    east: float
    home_down: float

    @classmethod
    def from_home(cls, origin: Geodetic, home) -> WorldFrame:
        """The frame of a vehicle whose HOME_POSITION is home (geodetic and local), in the
        swarm frame anchored at origin."""
        north, east, _ = to_ned(origin, home.geodetic)
        return cls(north - home.north, east - home.east, home.down)

    def to_swarm(self, north: float, east: float) -> tuple[float, float]:
        return north + self.north, east + self.east

    def down_at(self, altitude_m: float) -> float:
        """The local z, m NED, of altitude_m above home."""
        return self.home_down - altitude_m


class Flight:
    """The steps around one agent's mission over its vehicle link (see the module).

    origin: the swarm frame's geodetic anchor (scenario [world] origin); stop: what
    ends a wait early (False / None returned); options: FlightOptions."""

    def __init__(self, vehicle, origin: Geodetic, options: FlightOptions,
                 agent_id: int) -> None:
        self.vehicle = vehicle
        self.origin = origin
        self.options = options
        self.agent_id = agent_id
        self.frame: WorldFrame | None = None
        self.hold_down: float | None = None  # local z held in OFFBOARD, m NED
        self.took_off = False
        self.landed_and_disarmed = False

    # -- before the mission ----------------------------------------------------------

    def prepare(self, stop) -> bool:
        """Wait until the vehicle is ready to arm and has a home; fix the world frame.
        False if stopped first; FlightError after ready_timeout_s."""
        vehicle = self.vehicle
        waited = 0.0
        while not self._ready_and_homed():
            if stop.is_set():
                return False
            if waited >= self.options.ready_timeout_s:
                raise FlightError(self._not_ready_text())
            if vehicle.home is None:
                vehicle.request_message(mavlink.MAVLINK_MSG_ID_HOME_POSITION)
            vehicle.wait_until(self._ready_and_homed, 1.0)
            waited += 1.0
        home = vehicle.home
        self.frame = WorldFrame.from_home(self.origin, home)
        self.hold_down = self.frame.down_at(self.options.altitude_m)
        log.info("agent %d: vehicle ready; home %.6f, %.6f, %.1f m AMSL is (%.2f, %.2f) m "
                 "in the swarm frame", self.agent_id, home.lat, home.lon, home.alt,
                 *self.frame.to_swarm(home.north, home.east))
        return True

    def _ready_and_homed(self) -> bool:
        vehicle = self.vehicle
        flying = vehicle.armed and vehicle.landed_state in _IN_AIR
        return (bool(vehicle.ready) or flying) and vehicle.home is not None

    def _not_ready_text(self) -> str:
        vehicle = self.vehicle
        missing = [what for what, ok in (("its pre-arm checks passed", vehicle.ready),
                                         ("a home position", vehicle.home is not None)) if not ok]
        return (f"ready: vehicle {self.agent_id} did not report {' nor '.join(missing)} "
                f"within {self.options.ready_timeout_s:g} s{self._last_text()}")

    def _last_text(self) -> str:
        texts = self.vehicle.status_texts()
        return f" (last status text: {texts[-1][2]!r})" if texts else ""

    def take_off(self, stop) -> bool:
        """Arm and climb to the altitude; a vehicle already flying is taken as it is.
        False if stopped before arming; FlightError names a refused or unfinished step."""
        vehicle = self.vehicle
        if vehicle.armed and vehicle.landed_state in _IN_AIR:
            log.info("agent %d: vehicle already flying (mode %s): taken over in the air",
                     self.agent_id, vehicle.mode)
            self.took_off = True
            return True
        if stop.is_set():
            return False
        if vehicle.mode not in ARMABLE_MODES:
            self._step("hold before arming", vehicle.hold)
        self._hold_above_the_ground()
        self._step("arm", vehicle.arm)
        # AMSL of the ground it armed on (PX4's take-off altitude is AMSL), from the home
        # and the home's height over that ground in the local frame
        home = vehicle.home
        target = home.alt + (home.down - self.frame.home_down) + self.options.altitude_m
        self._step("takeoff", lambda: vehicle.takeoff(target))
        log.info("agent %d: armed, taking off to %.1f m", self.agent_id,
                 self.options.altitude_m)
        self.took_off = True
        if not vehicle.wait_until(self._at_altitude, self.options.climb_timeout_s):
            local = vehicle.latest_local_position()
            height = math.nan if local is None else self.frame.home_down - local.down
            raise FlightError(f"takeoff: vehicle {self.agent_id} at {height:.1f} m of "
                              f"{self.options.altitude_m:g} m after "
                              f"{self.options.climb_timeout_s:g} s (mode {vehicle.mode})"
                              f"{self._last_text()}")
        return True

    def _hold_above_the_ground(self) -> None:
        """Hold the altitude above the ground the vehicle stands on as it arms, where PX4
        sets its home. The home read while it booted can predate its estimator's settled
        height (0.42 m off in SITL: PX4 held 4.56 m above its ground), and HOME_POSITION's
        z wanders with the GPS by up to a metre, so the local z of the landed vehicle is
        the ground. A local z far from the home is not (one still from before a restart
        of the vehicle): the home stays."""
        local = self.vehicle.latest_local_position()
        if (local is None or self.vehicle.landed_state != _ON_GROUND
                or abs(local.down - self.frame.home_down) > _GROUND_FROM_HOME_MAX_M):
            return
        self.frame = replace(self.frame, home_down=local.down)
        self.hold_down = self.frame.down_at(self.options.altitude_m)

    def _at_altitude(self) -> bool:
        # Above the altitude counts too: PX4 holds its take-off altitude AMSL, and its
        # local height can read a metre over (5.9 m of 5 seen in SITL); OFFBOARD then
        # holds the altitude in the local frame.
        local = self.vehicle.latest_local_position()
        return (local is not None and self.vehicle.mode != "AUTO.TAKEOFF"
                and local.down - self.hold_down <= self.options.altitude_tolerance_m)

    def enter_offboard(self, prestream_s: float = 1.0) -> None:
        """OFFBOARD, streaming setpoints that hold the altitude; FlightError if refused."""
        self._step("offboard", lambda: self.vehicle.set_offboard(prestream_s,
                                                                 down=self.hold_down))

    def setpoint(self, vn: float, ve: float) -> None:
        """A horizontal velocity, m/s north and east, at the held altitude."""
        self.vehicle.send_velocity(vn, ve, down=self.hold_down)

    def to_swarm(self, north: float, east: float) -> tuple[float, float]:
        """A local position, m NED, in the swarm frame (as the vehicle's home places it)."""
        return self.frame.to_swarm(north, east)

    def altitude_of(self, down: float) -> float:
        """Height above home, m, of a local z (m NED)."""
        return self.frame.home_down - down

    # -- after the mission -----------------------------------------------------------

    def end(self) -> None:
        """Land, return to launch or hold (options.on_end) and wait for the landing and the
        disarm; a vehicle on the ground is disarmed. FlightError names what failed."""
        vehicle = self.vehicle
        on_end = self.options.on_end
        if vehicle.landed_state == _ON_GROUND or not self.took_off:
            if vehicle.armed:
                self._step("disarm", vehicle.disarm)
            self.landed_and_disarmed = not vehicle.armed
            return
        if on_end == "hold":
            self._step("hold", vehicle.hold)
            log.info("agent %d: vehicle holds in the air (--on-end hold); it stays armed",
                     self.agent_id)
            return
        step = vehicle.land if on_end == "land" else vehicle.return_to_launch
        self._step(on_end, step)
        log.info("agent %d: %s", self.agent_id,
                 "landing" if on_end == "land" else "returning to launch")
        if not vehicle.wait_until(self._down_disarmed_or_gone, self.options.landing_timeout_s):
            raise FlightError(f"{on_end}: vehicle {self.agent_id} not landed and disarmed "
                              f"after {self.options.landing_timeout_s:g} s (mode "
                              f"{vehicle.mode}, armed {vehicle.armed}){self._last_text()}")
        if not self._down_and_disarmed():
            raise FlightError(f"{on_end}: vehicle {self.agent_id} went silent while coming "
                              f"down (nothing heard for {vehicle.silence_s():.1f} s; mode "
                              f"{vehicle.mode}, armed {vehicle.armed})")
        self.landed_and_disarmed = True
        log.info("agent %d: landed and disarmed", self.agent_id)

    def _down_and_disarmed(self) -> bool:
        return not self.vehicle.armed and self.vehicle.landed_state == _ON_GROUND

    def _down_disarmed_or_gone(self) -> bool:
        return self._down_and_disarmed() or self.vehicle.silence_s() > self.options.vehicle_loss_s

    def _step(self, name: str, action: Callable[[], None]) -> None:
        try:
            action()
        except FlightError:
            raise
        except LinkError as err:
            text = str(err)  # the link's own text names its command already
            raise FlightError(text if text.startswith(f"{name}:") else f"{name}: {text}") \
                from None


__all__ = ["ARMABLE_MODES", "ON_END_CHOICES", "Flight", "FlightError", "FlightOptions",
           "OnEnd", "WorldFrame"]
