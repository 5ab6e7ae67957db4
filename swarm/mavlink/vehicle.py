"""The simulated PX4-like quadrotor: its state machine, physics and MAVLink codec (no sockets).

It speaks the subset of PX4's MAVLink interface an offboard program or a ground
station needs (docs/architecture.md, "MAVLink facts the code relies on"), at a fixed
altitude, with the paper's 2-D dynamics (`swarm.core.dynamics.step`) integrated on
the launch's shared sim clock.

Layers, from pure to I/O::

    velocity_setpoint_accepted, ...   pure helpers
    VehicleModel                      PX4 state machine + physics; takes decoded
                                      messages and sim time, returns messages to send
    VehicleEndpoint                   bytes in / bytes out around a VehicleModel:
                                      MAVLink 2 codec, signing, malformed-packet counts

The UDP loop is ``swarm.mavlink.fleet``; the CLI around it is the vehicle process,
``agents/vehicle.py`` (``swarm vehicle``). ``swarm.mavlink.fake.InMemoryVehicleLink``
runs the same endpoint in-process for tests.

Ports follow PX4 SITL's offboard-API convention: instance i (default agent id - 1)
listens on udp 14580 + i and sends to 14540 + i, where the offboard program
(MAVSDK, MAVROS, `swarm.mavlink.link.MavlinkVehicleLink`) listens. Like PX4 it
also answers whoever sends it valid MAVLink, so a ground station that connects
to the listen port is served too.

Behaviour that mirrors PX4 (measured against PX4 SITL with its SIH simulator;
docs/architecture.md, "MAVLink facts the code relies on"), and where it is simpler:
- boots landed at ground level, disarmed, in AUTO.LOITER: EXTENDED_SYS_STATE
  ON_GROUND, LOCAL_POSITION_NED (0, 0, 0) (its local frame starts where it boots,
  `start` in the swarm's world frame), GLOBAL_POSITION_INT relative_alt 0;
- ready `ready_after_s` after boot: before it SYS_STATUS health lacks
  MAV_SYS_STATUS_PREARM_CHECK and an arm is TEMPORARILY_REJECTED with PX4's
  "Arming denied: Resolve system health failures first"; so is an arm in a mode that
  needs RC (POSCTL, ALTCTL, STABILIZED, MANUAL) or in OFFBOARD without a setpoint
  stream; HOME_POSITION (the boot point) at readiness, every 2 s and on request;
- flies 3-D: the paper's 2-D dynamics, drift and disturbance on the horizontal plane at
  the vehicle's world position; the vertical axis with PX4's limits (MPC_Z_VEL_MAX_UP /
  _DN, MPC_ACC_UP_MAX / _DOWN_MAX, the take-off ramp MPC_TKO_RAMP_T), the ground at
  z = 0; on the ground the horizontal dynamics do not run;
- OFFBOARD setpoints by type_mask as PX4's offboard flies them: per axis a position
  where given (MAV_FRAME_LOCAL_NED, the vehicle's local frame), else a velocity; e.g.
  3527 velocity, 3555 velocity north/east with an altitude, 3576 position;
- MAV_CMD_NAV_TAKEOFF (AUTO.TAKEOFF: up at MPC_TKO_SPEED to param7 AMSL, or NaN:
  MIS_TAKEOFF_ALT above home, then AUTO.LOITER there), MAV_CMD_NAV_LAND (AUTO.LAND:
  MPC_Z_V_AUTO_DN above MPC_LAND_ALT1 slowing to MPC_LAND_SPEED below MPC_LAND_ALT2),
  MAV_CMD_NAV_RETURN_TO_LAUNCH (AUTO.RTL: within RTL_MIN_DIST of home it lands there at
  once; else it climbs to RTL_RETURN_ALT, flies home at MPC_XY_CRUISE, then lands);
  DO_SET_MODE to those modes too; take-off and landing detection (STATUSTEXT as PX4);
- auto-disarm COM_DISARM_LAND after landing ("Disarmed by landing") and
  COM_DISARM_PRFLT after arming without taking off ("Disarmed by auto preflight
  disarming"); a disarm in the air is denied unless forced;
- armed, OFFBOARD is refused (TEMPORARILY_REJECTED) unless a valid setpoint arrived
  in the last 0.5 s (a > 2 Hz stream); disarmed it is accepted without one, and the
  arm is refused until the stream runs, as PX4 does;
- armed in OFFBOARD, COM_OF_LOSS_T (default 1 s) without a setpoint is PX4's failsafe
  "Failsafe activated" and the COM_OBL_RC_ACT action: 0 (PX4's default, Position mode,
  which without RC falls back to Return) or 3 AUTO.RTL, 4 AUTO.LAND, 5 AUTO.LOITER
  (hold); after a failsafe's landing and disarm the mode returns to the one chosen
  before it, as PX4's does;
- hold modes (AUTO.LOITER, the RC modes in the air) command v = hold_gain * (hold
  point - x), i.e. zero velocity at the hold point, and hold their altitude; hold_gain 0
  is a literal zero command, under which the paper's drift and disturbance would carry
  the vehicle away;
- parameters (PARAM_REQUEST_READ / _LIST, PARAM_SET -> PARAM_VALUE) under PX4's names
  and types (`PARAMETERS`); disarmed, the vehicle sits still.
Simpler than PX4: no estimator noise (positions are the truth), landing detection is
a fixed time on the ground (LAND_DETECT_S), and the RC modes are held, not failsafed,
in the air.
"""

from __future__ import annotations

import functools
import logging
import math
import re
import struct
from collections import Counter
from struct import error as struct_error
from typing import Any, NamedTuple

import numpy as np
from pydantic import Field, field_validator, model_validator
from pymavlink.dialects.v20 import common as mavlink

from swarm.core import geodesy
from swarm.core.config import DEFAULT_WORLD_ORIGIN, DynamicsConfig, FrozenConfig
from swarm.core.schedule import tick_phase
from swarm.mavlink.codec import (
    ATTITUDE,
    EXTENDED_SYS_STATE,
    GLOBAL_POSITION_INT,
    HEARTBEAT,
    LOCAL_POSITION_NED,
    SET_POSITION_TARGET_LOCAL_NED,
    SYS_STATUS,
    decode_datagram,
    new_codec,
    pack_fields,
    pack_message,
    read_frames,
    restore_signing_state,
    signing_state,
)
from swarm.mavlink.physics import FleetPhysics, Row
from swarm.mavlink.px4 import (
    DEFAULT_PORT_BASE,
    PX4_AUTO_LAND,
    PX4_AUTO_LOITER,
    PX4_AUTO_RTL,
    PX4_AUTO_TAKEOFF,
    PX4_OFFBOARD,
    PX4_POSCTL,
    Px4Mode,
    parse_udp_address,
    px4_sitl_ports,
)
from swarm.mavlink.signing_keys import SigningState, default_state_path

log = logging.getLogger("swarm.vehicle")

AUTOPILOT_COMPONENT = mavlink.MAV_COMP_ID_AUTOPILOT1
ARM_FORCE_MAGIC = 21196  # param2 of MAV_CMD_COMPONENT_ARM_DISARM that forces the action

# SET_POSITION_TARGET_*.type_mask bits (POSITION_TARGET_TYPEMASK in common.xml).
_POSITION_IGNORE = (
    mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE
)
_VELOCITY_XY_IGNORE = (
    mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE
)
_YAW_IGNORE = mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE
_YAW_RATE_IGNORE = mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE

# Frames a velocity setpoint may be given in; body frames are rotated by the yaw.
_WORLD_FRAMES = {mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_OFFSET_NED}
_BODY_FRAMES = {mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED}

PX4_ALTCTL = Px4Mode(2)
PX4_MANUAL = Px4Mode(1)
PX4_STABILIZED = Px4Mode(7)
#: Modes that need RC or MANUAL_CONTROL: PX4 selects them disarmed but refuses to arm.
RC_MODES = (PX4_POSCTL, PX4_ALTCTL, PX4_MANUAL, PX4_STABILIZED)
_SUPPORTED_MODES = (*RC_MODES, PX4_AUTO_LOITER, PX4_OFFBOARD, PX4_AUTO_TAKEOFF,
                    PX4_AUTO_LAND, PX4_AUTO_RTL)
_HOLD_MODES = (*RC_MODES, PX4_AUTO_LOITER)

# PX4's words (its STATUSTEXTs, without the TAB PX4 ends them with).
ARM_DENIED_TEXT = "Arming denied: Resolve system health failures first"
NOT_READY_TEXT = "Preflight Fail: heading estimate not stable"

TAKEOFF_DETECT_M = 0.3  # m above the ground at which PX4 reported "Takeoff detected"
LAND_DETECT_S = 2.5  # s on the ground before "Landing detected" (PX4 SIH: 2.5-3 s)
ALT_ACCEPT_M = 0.8  # PX4 NAV_MC_ALT_RAD: a take-off or climb is done this close, m

# Capabilities the simulated vehicle really has (MAV_PROTOCOL_CAPABILITY in standard.xml).
CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
)
# flight_sw_version: major.minor.patch.type, one byte each (type DEV = 0).
FLIGHT_SW_VERSION = (1 << 24) | (14 << 16) | (0 << 8) | mavlink.FIRMWARE_VERSION_TYPE_DEV

#: The telemetry kinds packed by their precomputed structs (`VehicleModel.telemetry_fields`);
#: HOME_POSITION (an array) and the rare replies go through pymavlink's message objects.
TELEMETRY_KINDS = {kind.msg_id: kind for kind in (
    LOCAL_POSITION_NED, ATTITUDE, HEARTBEAT, SYS_STATUS, EXTENDED_SYS_STATE, GLOBAL_POSITION_INT)}
#: What a vehicle reads by its precomputed struct when it passes every check
#: (`codec.read_frames`): the setpoint, 20-50 a second; the rest is decode_datagram's.
_FAST_INBOUND = {SET_POSITION_TARGET_LOCAL_NED.msg_id: SET_POSITION_TARGET_LOCAL_NED}

# Telemetry streams whose rate SET_MESSAGE_INTERVAL may change.
STREAM_IDS = {
    "local_position_hz": mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    "attitude_hz": mavlink.MAVLINK_MSG_ID_ATTITUDE,
    "sys_status_hz": mavlink.MAVLINK_MSG_ID_SYS_STATUS,
    "extended_sys_state_hz": mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
    "global_position_hz": mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    "home_position_hz": mavlink.MAVLINK_MSG_ID_HOME_POSITION,
}
HEARTBEAT_PERIOD_S = 1.0
PEER_TIMEOUT_S = 10.0  # wall seconds a ground station stays served after its last message
STREAM_SPREAD_S = 0.1
"""Vehicles' telemetry offsets spread over this much (s); see VehicleModel._spread."""
_MAX_INTERVAL_US = 2**31 - 1  # MESSAGE_INTERVAL.interval_us is an int32
MAX_PEERS = 8  # bound on reply destinations, so spoofed sources cannot amplify traffic
_MIN_INTERVAL_S = 0.02  # SET_MESSAGE_INTERVAL floor: no stream faster than 50 Hz
_ABSURD_VELOCITY = 1000.0  # m/s: a setpoint beyond this is an error, not a fast request
_MAX_YAW_RATE = math.radians(400.0)  # rad/s: yaw-rate setpoints are clamped to this
_FLOAT32_MAX = 3.4028234663852886e38
_ABSURD_DISTANCE = 1e6  # m: a position setpoint beyond this is an error
_MAX_ALTITUDE = 500.0  # m above home a take-off may ask for


# --------------------------------------------------------------------------- pure helpers


def setpoint_axes(type_mask: int) -> tuple[bool, bool, bool, bool] | None:
    """What a SET_POSITION_TARGET type_mask gives, as PX4's offboard reads it:
    (position xy, velocity xy, position z, velocity z), or None if it gives the
    horizontal axes neither a position (x and y) nor a velocity (vx and vy).

    Per axis a position where given, else a velocity (both: the velocity is a feed
    forward); neither z nor vz: vz = 0. 3527 gives velocities, 3555 velocity xy and
    position z, 3576 positions; the yaw, yaw-rate and acceleration bits may be either way.
    """
    m = mavlink
    pos_xy = not type_mask & (m.POSITION_TARGET_TYPEMASK_X_IGNORE
                              | m.POSITION_TARGET_TYPEMASK_Y_IGNORE)
    vel_xy = not type_mask & _VELOCITY_XY_IGNORE
    if not (pos_xy or vel_xy):
        return None
    pos_z = not type_mask & m.POSITION_TARGET_TYPEMASK_Z_IGNORE
    vel_z = not type_mask & m.POSITION_TARGET_TYPEMASK_VZ_IGNORE
    return pos_xy, vel_xy, pos_z, vel_z


#: setpoint_axes of a type_mask, remembered (at most 65536 masks; a stream sends one).
_axes_of = functools.cache(setpoint_axes)


def base_mode_flags(mode: Px4Mode, armed: bool) -> int:
    """HEARTBEAT.base_mode as PX4 reports it: CUSTOM_MODE and STABILIZE always, MANUAL_INPUT
    in the RC modes, AUTO and GUIDED in the AUTO modes (not in OFFBOARD), SAFETY_ARMED
    when armed (measured: POSCTL 81, AUTO.LOITER 29, OFFBOARD 17; armed + 128)."""
    flags = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
    if mode in RC_MODES:
        flags |= mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    elif mode.main == PX4_AUTO_LOITER.main:
        flags |= mavlink.MAV_MODE_FLAG_AUTO_ENABLED | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
    if armed:
        flags |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    return flags


def _finite(*values: float) -> bool:
    for v in values:  # a loop, not all(<generator>): a setpoint checks this 20-50 times a s
        if not isinstance(v, (int, float)) or not math.isfinite(v):  # noqa: UP038 (faster)
            return False
    return True


def _as_int(value: float) -> int | None:
    """A command parameter as an integer, or None when it is not a finite whole number."""
    if not _finite(value) or value != round(value):
        return None
    return int(value)


def _clamp_int(value: float, lo: int, hi: int) -> int:
    if not math.isfinite(value):
        return hi
    return int(min(max(round(value), lo), hi))


def _f32(value: float) -> float:
    """A float that packs as a finite float32: clamped to its range, NaN -> 0."""
    if math.isnan(value):
        return 0.0
    return min(max(float(value), -_FLOAT32_MAX), _FLOAT32_MAX)


def clamp_xy_velocity(vn: float, ve: float, max_speed: float) -> tuple[float, float, bool]:
    """Scale (vn, ve), m/s, down to norm max_speed keeping its direction; (vn, ve, clamped)."""
    speed = math.hypot(vn, ve)
    if speed <= max_speed:
        return vn, ve, False
    scale = max_speed / speed
    return vn * scale, ve * scale, True


def _wrap_pi(angle: float) -> float:
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def _text(s: str, size: int) -> bytes:
    return s.encode("ascii", "replace")[:size]


# --------------------------------------------------------------------------- parameters


#: COM_OBL_RC_ACT values the vehicle flies, and the mode each switches to.
OFFBOARD_LOSS_ACTIONS = {0: PX4_AUTO_RTL, 3: PX4_AUTO_RTL, 4: PX4_AUTO_LAND, 5: PX4_AUTO_LOITER}


class Param(NamedTuple):
    """One PX4 parameter the vehicle has: its PX4 name, default (PX4's, measured), the
    range PARAM_SET may set (inclusive), and whether it is an INT32 (else REAL32)."""

    name: str
    default: float
    lo: float
    hi: float
    integer: bool = False


#: The parameters, in PARAM_VALUE index order; defaults are PX4 SITL's, SI units.
PARAMETERS = (
    Param("COM_OF_LOSS_T", 1.0, 1e-3, 60.0),  # s of OFFBOARD silence before the failsafe
    Param("MPC_XY_VEL_MAX", 12.0, 1e-3, 100.0),  # m/s, horizontal speed limit
    Param("MPC_ACC_HOR", 0.0, 1e-3, 100.0),  # m/s^2, horizontal; 0 here = none (the paper's)
    Param("COM_OBL_RC_ACT", 0, 0, 5, True),  # offboard-loss action (OFFBOARD_LOSS_ACTIONS)
    Param("MPC_Z_VEL_MAX_UP", 3.0, 0.1, 20.0),  # m/s, climb limit
    Param("MPC_Z_VEL_MAX_DN", 1.5, 0.1, 20.0),  # m/s, descent limit
    Param("MPC_Z_V_AUTO_UP", 3.0, 0.1, 20.0),  # m/s, climb of the AUTO modes (RTL)
    Param("MPC_Z_V_AUTO_DN", 1.5, 0.1, 20.0),  # m/s, descent of the AUTO modes, landing high
    Param("MPC_ACC_UP_MAX", 4.0, 0.1, 50.0),  # m/s^2
    Param("MPC_ACC_DOWN_MAX", 3.0, 0.1, 50.0),  # m/s^2
    Param("MPC_TKO_SPEED", 1.5, 0.1, 20.0),  # m/s, take-off climb
    Param("MPC_TKO_RAMP_T", 3.0, 0.0, 10.0),  # s, climb limit ramp after leaving the ground
    Param("MPC_LAND_SPEED", 0.7, 0.1, 10.0),  # m/s, landing descent below MPC_LAND_ALT2
    Param("MPC_LAND_ALT1", 10.0, 0.0, 500.0),  # m, above it a landing descends at _Z_V_AUTO_DN
    Param("MPC_LAND_ALT2", 5.0, 0.0, 500.0),  # m, below it at MPC_LAND_SPEED
    Param("MPC_XY_CRUISE", 5.0, 0.1, 100.0),  # m/s, horizontal speed of the AUTO modes
    Param("MIS_TAKEOFF_ALT", 2.5, 0.0, 500.0),  # m above home, take-off without param7
    Param("RTL_RETURN_ALT", 30.0, 0.0, 500.0),  # m above home, RTL's return altitude
    Param("RTL_DESCEND_ALT", 10.0, 0.0, 500.0),  # m, PX4's loiter altitude (read only here)
    Param("RTL_MIN_DIST", 10.0, 0.0, 1000.0),  # m: nearer home, RTL lands at once
    Param("COM_DISARM_LAND", 2.0, -1.0, 20.0),  # s after landing to disarm; <= 0 never
    Param("COM_DISARM_PRFLT", 10.0, -1.0, 1000.0),  # s armed without take-off; <= 0 never
    Param("NAV_ACC_RAD", 2.0, 0.05, 200.0),  # m, horizontal acceptance (RTL arrives home)
)
_PARAM_INDEX = {p.name: i for i, p in enumerate(PARAMETERS)}


def param_wire_value(param: Param, value: float) -> float:
    """PARAM_VALUE.param_value as PX4 sends it: REAL32 as is, INT32 bytewise (the
    int's four bytes read as a float, MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE)."""
    if not param.integer:
        return _f32(value)
    return struct.unpack("<f", struct.pack("<i", int(value)))[0]


def param_from_wire(param: Param, raw: float) -> float:
    """The value a PARAM_SET carries, decoded as param_wire_value encodes it."""
    if not param.integer:
        return float(raw)
    return float(struct.unpack("<i", struct.pack("<f", raw))[0])


# --------------------------------------------------------------------------- configuration


def _check_address(value: str | None, *, allow_port_zero: bool) -> str | None:
    if value is not None:
        host, port = parse_udp_address(value)
        if port == 0 and not allow_port_zero:
            raise ValueError(f"port 0 is not a destination (got {value!r})")
    return value


class _Frozen(FrozenConfig):
    pass


class StreamRates(_Frozen):
    """Default telemetry rates, Hz of sim time; 0 turns a stream off (SET_MESSAGE_INTERVAL can)."""

    local_position_hz: float = Field(30.0, ge=0.0, le=1000.0, description="LOCAL_POSITION_NED",
                                     json_schema_extra={"flag": "--position-hz"})
    attitude_hz: float = Field(10.0, ge=0.0, le=1000.0, description="ATTITUDE")
    sys_status_hz: float = Field(1.0, ge=0.0, le=1000.0, description="SYS_STATUS")
    extended_sys_state_hz: float = Field(1.0, ge=0.0, le=1000.0, description="EXTENDED_SYS_STATE")
    global_position_hz: float = Field(5.0, ge=0.0, le=1000.0, description="GLOBAL_POSITION_INT")
    home_position_hz: float = Field(0.5, ge=0.0, le=1000.0, description="HOME_POSITION "
                                    "(PX4 sends it every 2 s)")


class VehicleConfig(_Frozen):
    """Everything one simulated vehicle needs. Times are sim seconds; positions metres, NED."""

    agent_id: int = Field(1, ge=1, le=255, description="agent id = MAVLink system id; `swarm "
                          "vehicle` also takes a range 1-64 or a list 1,3,5-8: one endpoint "
                          "per id (its own port, system id and key), simulated in one process",
                          json_schema_extra={"flag": "--id", "env": "AGENT_ID", "metavar": "N"})
    instance: int | None = Field(None, ge=0, description="PX4 SITL instance; default agent_id - 1")
    port_base: int = Field(
        DEFAULT_PORT_BASE, ge=1, le=65535, description="offboard port of instance 0 (the "
        "vehicle listens 40 above)", json_schema_extra={"env": "PORT_BASE", "metavar": "P"}
    )
    listen: str | None = Field(
        None, description="HOST:PORT to bind; default 0.0.0.0:port_base+40+i"
    )
    target: str | None = Field(
        None, description="HOST:PORT to send to; default 127.0.0.1:port_base+i"
    )
    gcs: str | None = Field(
        "127.0.0.1:14550",
        description="HOST:PORT of a ground station that also gets telemetry, as PX4 SITL "
        "sends to QGroundControl's 14550; None = none",
    )
    start: tuple[float, float] = Field((0.0, 0.0), description="where the vehicle boots, "
                                       "(north, east) m in the swarm's world frame; its "
                                       "local frame and home start there",
                                       json_schema_extra={"metavars": ["N", "E"]})
    ready_after_s: float = Field(
        4.0, ge=0.0, le=3600.0, description="sim s from boot until the vehicle is ready to "
        "arm (PX4 SITL took 3.5-5 s: its estimator settles first)",
        json_schema_extra={"flag": "--ready-after", "metavar": "S"})
    offboard_loss_action: int = Field(
        0, description="PX4 COM_OBL_RC_ACT, what an armed vehicle does COM_OF_LOSS_T after "
        "its OFFBOARD setpoints stop: 0 PX4's default (without RC: return), 3 return, "
        "4 land, 5 hold", json_schema_extra={"metavar": "ACT"})
    dynamics: DynamicsConfig = DynamicsConfig()
    physics_hz: float = Field(200.0, gt=0.0, le=100_000.0, description="physics rate, sim Hz")
    epoch: float | None = Field(
        None, description="UNIX time of sim t = 0 shared by the launch; default: when run "
        "starts", json_schema_extra={"env": "SWARM_EPOCH", "metavar": "UNIX_S"}
    )
    time_scale: float = Field(1.0, gt=0.0, le=1000.0, description="sim seconds per wall second",
                              json_schema_extra={"env": "TIME_SCALE", "metavar": "X"})
    offboard_loss_timeout_s: float = Field(1.0, gt=0.0, le=60.0, description="PX4 COM_OF_LOSS_T")
    setpoint_fresh_s: float = Field(
        0.5, gt=0.0, description="OFFBOARD needs a setpoint this recent"
    )
    hold_gain: float = Field(1.0, ge=0.0, description="1/s, position hold in POSCTL / AUTO.LOITER")
    rates: StreamRates = StreamRates()
    origin: tuple[float, float, float] = Field(
        DEFAULT_WORLD_ORIGIN, description="lat deg, lon deg, alt m AMSL of the swarm's world "
        "frame's (0, 0, 0), the ground's altitude (the scenario's [world] origin); "
        "GLOBAL_POSITION_INT and HOME_POSITION are computed from it",
        json_schema_extra={"metavars": ["LAT", "LON", "ALT"]})
    signing_key: str | None = Field(
        None, repr=False, description="MAVLink 2 signing key, 64 hex (never a command-line "
        "option: the shell reads it from --signing-key-file or MAVLINK_SIGNING_KEY)")
    signing_key_file: str | None = Field(
        None, description="file holding the 32-byte MAVLink 2 signing key as 64 hex characters, "
        "mode 0600 (or set env MAVLINK_SIGNING_KEY to the hex); signing rejects unsigned, "
        "MAVLink 1, wrongly signed and replayed frames; with a range of ids, {id} in PATH is "
        "each vehicle's", json_schema_extra={"metavar": "PATH"})
    signing_state_file: str | None = Field(
        None, description="where the signing timestamps persist across restarts (replay "
        "protection); default KEYFILE.timestamps.json; {id} as for the key file",
        json_schema_extra={"metavar": "PATH"})
    max_xy_velocity: float = Field(
        12.0, gt=0.0, le=100.0, description="PX4 MPC_XY_VEL_MAX, m/s: faster velocity setpoints "
        "are clamped to it", json_schema_extra={"flag": "--max-xy-vel", "metavar": "M_S"})
    max_xy_accel: float | None = Field(
        None, gt=0.0, le=100.0, description="PX4 MPC_ACC_HOR, m/s^2: horizontal acceleration "
        "limit (the smaller of it and the dynamics' --max-accel applies); default none, as in "
        "the paper's first-order model, reported as MPC_ACC_HOR = 0",
        json_schema_extra={"flag": "--max-xy-accel", "metavar": "M_S2"})

    @field_validator("listen")
    @classmethod
    def _listen_ok(cls, v: str | None) -> str | None:
        return _check_address(v, allow_port_zero=True)

    @field_validator("target", "gcs")
    @classmethod
    def _target_ok(cls, v: str | None) -> str | None:
        return _check_address(v, allow_port_zero=False)

    @field_validator("origin")
    @classmethod
    def _origin_ok(cls, v: tuple[float, float, float]) -> tuple[float, float, float]:
        return tuple(geodesy.check_geodetic(v, "origin"))  # type: ignore[return-value]

    @field_validator("offboard_loss_action")
    @classmethod
    def _loss_action_ok(cls, v: int) -> int:
        if v not in OFFBOARD_LOSS_ACTIONS:
            raise ValueError(f"must be one of {sorted(OFFBOARD_LOSS_ACTIONS)} (PX4 "
                             f"COM_OBL_RC_ACT: 0 default, 3 return, 4 land, 5 hold), got {v}")
        return v

    @field_validator("signing_key")
    @classmethod
    def _key_ok(cls, v: str | None) -> str | None:
        if v is not None and not re.fullmatch(r"[0-9a-fA-F]{64}", v):
            raise ValueError(f"must be 64 hex digits (32 bytes), got {len(v)} characters")
        return v

    @model_validator(mode="after")
    def _ports_fit(self) -> VehicleConfig:
        if self.listen is None or self.target is None:
            px4_sitl_ports(self.sitl_instance, self.port_base)  # raises ConfigError if > 65535
        return self

    @property
    def sitl_instance(self) -> int:
        return self.agent_id - 1 if self.instance is None else self.instance

    def listen_address(self) -> tuple[str, int]:
        if self.listen is not None:
            return parse_udp_address(self.listen)
        return ("0.0.0.0", px4_sitl_ports(self.sitl_instance, self.port_base)[1])

    def target_address(self) -> tuple[str, int]:
        if self.target is not None:
            return parse_udp_address(self.target)
        return ("127.0.0.1", px4_sitl_ports(self.sitl_instance, self.port_base)[0])

    def signing_key_bytes(self) -> bytes | None:
        return None if self.signing_key is None else bytes.fromhex(self.signing_key)

    def signing_state_path(self) -> str | None:
        """The signing state file: explicit, else next to the key file, else None."""
        if self.signing_state_file is not None:
            return self.signing_state_file
        if self.signing_key is not None and self.signing_key_file is not None:
            return default_state_path(self.signing_key_file)
        return None


# --------------------------------------------------------------------------- the model


class VehicleModel:
    """PX4-like state machine and physics of one vehicle, without I/O.

    `handle(msg, now, source)` and `tick(now)` first integrate the physics up to
    sim time `now` (fixed steps of 1 / physics_hz), then return the pymavlink
    message objects to send (replies, heartbeats, due telemetry), in order.
    `now` is sim seconds on the launch's clock; it never goes backwards here
    (an earlier `now` is treated as the current time).

    State (read freely): position (1, 2) m in the world frame, velocity (1, 2) m/s,
    z m (NED down, local = world: 0 on the ground), vz m/s, armed, mode, landed,
    landed_state, params (PX4 name -> value), counters (setpoints accepted / dropped by
    reason, commands, ...). Flight events (take-off and landing detection, the
    auto-disarms, a take-off's or a return's next phase) are evaluated after each
    advance, so at the granularity of the calls (a fleet ticks at its telemetry rate).

    The physics state lives in a row of a `FleetPhysics` (see swarm.mavlink.physics):
    pass `physics` to simulate several vehicles in one process, stepped together
    on its clock (then `t0` is the fleet's); without it the model is a fleet of one.
    """

    # The fields the physics reads or writes at each step, stored in the fleet's row.
    position = Row("x", "pair")  # world frame (north, east), m
    velocity = Row("v", "pair")  # actuated velocity (dynamics state)
    ground_velocity = Row("ground_v", "pair")  # d position / dt over the last step, m/s
    armed = Row("armed", "bool")
    velocity_setpoint = Row("setpoint", "pair")
    position_target = Row("pos_target", "pair")  # world frame, NaN = fly the velocity
    hold_point = Row("hold", "pair")
    hold_speed = Row("hold_speed")
    last_setpoint_t = Row("last_setpoint_t")
    offboard_loss_timeout_s = Row("loss_timeout")  # settable: COM_OF_LOSS_T
    max_xy_velocity = Row("max_xy_velocity")  # settable: MPC_XY_VEL_MAX, m/s
    yaw = Row("yaw")
    yaw_rate = Row("yaw_rate")
    z = Row("z")
    vz = Row("vz")
    z_target = Row("z_target")
    vz_setpoint = Row("vz_setpoint")
    touchdown_t = Row("touchdown_t")
    # The earliest time tick() has anything to send (a stream or heartbeat due), so a
    # fleet can pass over its vehicles between their messages; never later than the
    # truth (a due time moved earlier sets it back to -inf).
    _next_emit = Row("next_emit")

    def __init__(self, config: VehicleConfig, t0: float,
                 physics: FleetPhysics | None = None) -> None:
        self.config = config
        self.sysid = config.agent_id
        self.counters: Counter[str] = Counter()
        if physics is None:
            physics = FleetPhysics(config.dynamics, config.physics_hz, t0)
        self._physics = physics
        self._row = physics.add(
            self, start=config.start, dynamics_config=config.dynamics,
            physics_hz=config.physics_hz, hold_gain=config.hold_gain,
            max_xy_velocity=config.max_xy_velocity,
            loss_timeout=config.offboard_loss_timeout_s)
        self.dt = physics.dt
        self.boot_t = float(t0)
        self.home = np.array(config.start, dtype=float)  # world frame, m: the boot point
        self.params: dict[str, float] = {p.name: float(p.default) for p in PARAMETERS}
        self.params["COM_OF_LOSS_T"] = config.offboard_loss_timeout_s
        self.params["MPC_XY_VEL_MAX"] = config.max_xy_velocity
        self.params["COM_OBL_RC_ACT"] = float(config.offboard_loss_action)
        self._mode: Px4Mode = PX4_AUTO_LOITER
        self._chosen_mode: Px4Mode = PX4_AUTO_LOITER  # the last one a command chose
        self._failsafe = False
        self.landed = True
        self._landed_t = self.boot_t
        self._armed_t = -math.inf
        self._took_off = False  # since the last arming
        self._ready = config.ready_after_s <= 0.0  # ready at boot: no event to send
        self._takeoff_z = -self.params["MIS_TAKEOFF_ALT"]
        self._hold_z: float | None = None  # the altitude a hold mode holds (None: ground)
        self._rtl_phase = ""  # "climb", "return" or "land" in AUTO.RTL
        self._rtl_z = 0.0
        # The last OFFBOARD setpoint: (vn, ve, world north, east target or NaN, z or NaN, vz).
        self._offboard_sp = (0.0, 0.0, math.nan, math.nan, math.nan, 0.0)
        self.max_xy_accel = config.max_xy_accel  # settable: MPC_ACC_HOR, m/s^2, None = none
        self._outbox: list[Any] = []
        self._text_id = 0  # STATUSTEXT.id of the last chunked text
        self.intervals: dict[int, float | None] = {}
        self._next_due: dict[int, float] = {}
        for field, msg_id in STREAM_IDS.items():
            interval = self.intervals[msg_id] = self._default_interval(field)
            if interval is not None:
                self._next_due[msg_id] = self._spread(interval)
        self._next_heartbeat = self._spread(HEARTBEAT_PERIOD_S)
        self._next_emit = -math.inf
        self._start = (float(config.start[0]), float(config.start[1]))
        self._fields_of = {
            LOCAL_POSITION_NED.msg_id: self._local_position_fields,
            ATTITUDE.msg_id: self._attitude_fields,
            HEARTBEAT.msg_id: self._heartbeat_fields,
            SYS_STATUS.msg_id: self._sys_status_fields,
            EXTENDED_SYS_STATE.msg_id: self._extended_sys_state_fields,
            GLOBAL_POSITION_INT.msg_id: self._global_position_fields,
        }
        self._apply_flight()

    def _spread(self, period_s: float) -> float:
        """A stream's first due time, on the grid t0 + offset + k period_s: the offset
        is this vehicle's own (by id, in [0, STREAM_SPREAD_S)) and common to its streams.

        Vehicles of one launch share t0, so with no offset a fleet would send every
        vehicle's message in the same step, and the burst wakes every agent at once
        (a 64-vehicle fleet then lost the CPU to them for 0.3 s at a time; a real
        fleet's clocks are never in phase either). One offset for all of a vehicle's
        streams keeps its messages due together, so they leave in one datagram."""
        offset = tick_phase(self.sysid, STREAM_SPREAD_S)
        return self.t0 + offset - period_s

    # -- time -----------------------------------------------------------------

    @property
    def t(self) -> float:
        """Sim time the physics has reached, s."""
        return self._physics.t

    @property
    def t0(self) -> float:
        """Sim time the physics started at (moved on by steps skipped after a stall), s."""
        return self._physics.t0

    @property
    def mode(self) -> Px4Mode:
        return self._mode

    @mode.setter
    def mode(self, mode: Px4Mode) -> None:
        self._mode = mode
        self._physics.offboard[self._row] = mode == PX4_OFFBOARD

    @property
    def max_xy_accel(self) -> float | None:
        return self._max_xy_accel

    @max_xy_accel.setter
    def max_xy_accel(self, value: float | None) -> None:
        # The dynamics' limit and MPC_ACC_HOR both apply: the smaller wins.
        self._max_xy_accel = value
        limits = [a for a in (self.config.dynamics.vehicle_max_accel, value) if a]
        self._physics.max_accel[self._row] = min(limits) if limits else np.inf

    def time_boot_ms(self) -> int:
        """Sim milliseconds since the launch epoch (sim t = 0), clamped at 0, uint32-wrapped.

        All vehicles of a launch 'boot' at the shared epoch, so their stamps agree.
        """
        return int(max(self.t, 0.0) * 1000.0) % (1 << 32)

    def _default_interval(self, field: str) -> float | None:
        hz = getattr(self.config.rates, field)
        return None if hz <= 0.0 else 1.0 / hz

    # -- entry points -----------------------------------------------------------

    def tick(self, now: float) -> list[Any]:
        """Advance to `now`; return due heartbeats, telemetry and state-change messages."""
        events, due = self.tick_due(now)
        return events + [self.telemetry(msg_id) for msg_id in due]

    def tick_due(self, now: float) -> tuple[list[Any], list[int]]:
        """`tick`, its messages in two parts: the state-change messages, then the ids of
        the heartbeat and streams due (in `tick`'s order), for the caller to read now
        (`telemetry` / `telemetry_fields`) and frame as it likes."""
        self._advance(now)
        self._update_flight()
        due = self._due_streams(now)
        return self._drain(), due

    def handle(self, msg: Any, now: float, source: tuple[int, int] = (255, 0)) -> list[Any]:
        """Process one decoded message from (system, component) `source` at sim time `now`."""
        self._advance(now)
        self._update_flight()
        kind = msg.get_type()
        handler = _HANDLERS.get(kind)
        if handler is None:
            self.counters["ignored_" + kind.lower()] += 1
        else:
            handler(self, msg, now, source)
        return self._drain()

    def due(self, now: float) -> bool:
        """True if tick(now) may send something: a message queued, a stream or heartbeat
        due; False means tick(now) would send nothing (the physics is stepped apart)."""
        return bool(self._outbox) or now >= self._next_emit

    def _drain(self) -> list[Any]:
        out, self._outbox = self._outbox, []
        return out

    # -- physics ------------------------------------------------------------------

    def _advance(self, now: float) -> None:
        self._physics.advance(now)  # every vehicle of the fleet, once per instant

    # -- readiness and the flight ------------------------------------------------------

    def ready(self) -> bool:
        """True once ready_after_s sim seconds have passed since boot (PX4's estimator)."""
        return self.t >= self.boot_t + self.config.ready_after_s - 1e-9

    def _arm_refusal(self) -> str | None:
        """Why PX4 would refuse to arm now (its STATUSTEXT), or None."""
        if not self.ready():
            return NOT_READY_TEXT
        if self.mode in RC_MODES:
            return "mode needs RC or MANUAL_CONTROL"
        if self.mode == PX4_OFFBOARD and not self._setpoints_fresh():
            return "no offboard setpoint stream"
        return None

    def _setpoints_fresh(self) -> bool:
        return self.t - self.last_setpoint_t <= self.config.setpoint_fresh_s

    def prearm_ok(self) -> bool:
        """SYS_STATUS's MAV_SYS_STATUS_PREARM_CHECK: the pre-arm checks pass (PX4 clears it
        in a mode it cannot arm in, as well as before it is ready)."""
        return self._arm_refusal() is None

    @property
    def landed_state(self) -> int:
        """EXTENDED_SYS_STATE.landed_state, as PX4 reports it."""
        if self.landed:
            return mavlink.MAV_LANDED_STATE_ON_GROUND
        if self.mode == PX4_AUTO_TAKEOFF:
            return mavlink.MAV_LANDED_STATE_TAKEOFF
        if self.mode == PX4_AUTO_LAND or (self.mode == PX4_AUTO_RTL and self._rtl_phase == "land"):
            return mavlink.MAV_LANDED_STATE_LANDING
        return mavlink.MAV_LANDED_STATE_IN_AIR

    def local_position(self) -> tuple[float, float, float]:
        """(x, y, z) in the vehicle's local NED frame (origin at its boot point), m."""
        north, east = (self.position[0] - self.home).tolist()
        return north, east, self.z

    def _update_flight(self) -> None:
        """Take-off and landing detection, the auto-disarms and the AUTO modes' phases."""
        if not self._ready and self.ready():
            self._ready = True
            self._queue(mavlink.MAVLINK_MSG_ID_HOME_POSITION)
            self._queue_heartbeat()  # system_status: STANDBY now
        if not self.armed:
            return
        t, z = self.t, self.z
        if self.landed and z < -TAKEOFF_DETECT_M:
            self.landed = False
            self._took_off = True
            self._statustext(mavlink.MAV_SEVERITY_INFO, "Takeoff detected")
        elif not self.landed and z >= 0.0 and t - self.touchdown_t >= LAND_DETECT_S:
            self.landed = True
            self._landed_t = t
            self._statustext(mavlink.MAV_SEVERITY_INFO, "Landing detected")
        if self.landed:
            land_s, preflight_s = self.params["COM_DISARM_LAND"], self.params["COM_DISARM_PRFLT"]
            if self._took_off and land_s > 0.0 and t - self._landed_t >= land_s:
                self._disarm("Disarmed by landing")
            elif not self._took_off and preflight_s > 0.0 and t - self._armed_t >= preflight_s:
                self._disarm("Disarmed by auto preflight disarming")
            return
        if self.mode == PX4_AUTO_TAKEOFF and abs(z - self._takeoff_z) <= ALT_ACCEPT_M:
            self._hold_z = self._takeoff_z
            self._switch(PX4_AUTO_LOITER, keep_hold_z=True)
        elif self.mode == PX4_AUTO_RTL:
            self._rtl_step()

    def _rtl_start(self) -> None:
        """PX4's RTL: near home (RTL_MIN_DIST) it lands there at once, at the altitude it
        has; else it climbs to RTL_RETURN_ALT (or keeps a higher one) and flies home."""
        home_alt = self.config.origin[2]
        distance = float(np.hypot(*(self.position[0] - self.home)))
        altitude = -self.z
        if distance <= self.params["RTL_MIN_DIST"] or self.landed:
            self._rtl_z = self.z
            self._rtl_text(home_alt, altitude)
            self._rtl_phase = "land"
            self._statustext(mavlink.MAV_SEVERITY_INFO, "RTL: land at destination")
            return
        return_alt = max(self.params["RTL_RETURN_ALT"], altitude)
        self._rtl_z = -return_alt
        self._rtl_text(home_alt, return_alt)
        self._rtl_phase = "climb" if altitude < return_alt - ALT_ACCEPT_M else "return"

    def _rtl_text(self, home_alt: float, altitude: float) -> None:
        self._statustext(mavlink.MAV_SEVERITY_INFO, f"RTL: start return at "
                         f"{home_alt + altitude:.0f} m ({altitude:.0f} m above destination)")

    def _rtl_step(self) -> None:
        if self._rtl_phase == "climb" and abs(self.z - self._rtl_z) <= ALT_ACCEPT_M:
            self._rtl_phase = "return"
            self._apply_flight()
        elif self._rtl_phase == "return" and float(np.hypot(
                *(self.position[0] - self.home))) <= self.params["NAV_ACC_RAD"]:
            self._rtl_phase = "land"
            self._statustext(mavlink.MAV_SEVERITY_INFO, "RTL: land at destination")
            self._apply_flight()

    def _apply_flight(self) -> None:
        """Write what the mode flies into the physics row: the horizontal hold point or
        OFFBOARD setpoint, the altitude target or vertical velocity, and the limits."""
        physics, row, p = self._physics, self._row, self.params
        mode = self.mode
        up, dn = p["MPC_Z_VEL_MAX_UP"], p["MPC_Z_VEL_MAX_DN"]
        z_target, vz_sp = math.nan, 0.0
        land = (math.inf, math.inf, 0.0)
        hold_speed = min(p["MPC_XY_CRUISE"], p["MPC_XY_VEL_MAX"])
        physics.pos_target[row] = np.nan
        if mode == PX4_OFFBOARD:
            vn, ve, pn, pe, z_target, vz_sp = self._offboard_sp
            physics.setpoint[row] = (vn, ve)
            physics.pos_target[row] = (pn, pe)
        elif mode == PX4_AUTO_TAKEOFF:
            z_target, up = self._takeoff_z, min(up, p["MPC_TKO_SPEED"])
        elif mode == PX4_AUTO_LAND or (mode == PX4_AUTO_RTL and self._rtl_phase == "land"):
            vz_sp = p["MPC_LAND_SPEED"]
            dn = max(p["MPC_Z_V_AUTO_DN"], vz_sp)
            land = (p["MPC_LAND_ALT1"], p["MPC_LAND_ALT2"], p["MPC_Z_V_AUTO_DN"])
            if mode == PX4_AUTO_RTL:
                self.hold_point = self.home
        elif mode == PX4_AUTO_RTL:
            z_target, up = self._rtl_z, p["MPC_Z_V_AUTO_UP"]
            if self._rtl_phase == "return":
                self.hold_point = self.home
        elif self._hold_z is not None:  # a hold mode in the air
            z_target = self._hold_z
        physics.z_target[row], physics.vz_setpoint[row] = z_target, vz_sp
        physics.up_limit[row], physics.dn_limit[row] = up, dn
        physics.acc_up[row], physics.acc_dn[row] = p["MPC_ACC_UP_MAX"], p["MPC_ACC_DOWN_MAX"]
        physics.ramp_s[row] = p["MPC_TKO_RAMP_T"]
        physics.land_alt1[row], physics.land_alt2[row], physics.land_fast[row] = land
        physics.hold_speed[row] = hold_speed
        physics.max_xy_velocity[row] = p["MPC_XY_VEL_MAX"]
        physics.loss_timeout[row] = p["COM_OF_LOSS_T"]

    def _apply_offboard_setpoint(self) -> None:
        """What a new OFFBOARD setpoint changes of what `_apply_flight` writes in OFFBOARD
        (the rest of the row follows the mode and the parameters): the velocity, the
        horizontal position target, the altitude target and the vertical velocity."""
        vn, ve, pn, pe, z_target, vz_sp = self._offboard_sp
        physics, row = self._physics, self._row
        setpoint, pos_target = physics.setpoint, physics.pos_target
        setpoint[row, 0], setpoint[row, 1] = vn, ve
        pos_target[row, 0], pos_target[row, 1] = pn, pe
        physics.z_target[row], physics.vz_setpoint[row] = z_target, vz_sp

    # -- state changes ------------------------------------------------------------

    def _switch(self, mode: Px4Mode, *, keep_hold_z: bool = False) -> None:
        """Enter mode: a hold point (and altitude) where the vehicle is, the mode's flight."""
        changed = mode != self.mode
        self.mode = mode
        if changed:
            self.hold_point = self.position.copy()
            if not keep_hold_z:
                self._hold_z = None if self.landed else self.z
            if mode == PX4_AUTO_RTL:
                self._rtl_start()
            log.info("vehicle %d: mode %s", self.sysid, mode.name)
        self._apply_flight()
        self._queue_heartbeat()

    def _set_mode(self, mode: Px4Mode, now: float) -> None:
        """A mode a command chose (not a failsafe's)."""
        self._chosen_mode = mode
        self._failsafe = False
        self._switch(mode)

    def _offboard_lost(self, ts: float) -> None:
        self.counters["offboard_loss"] += 1
        self.velocity_setpoint = np.zeros((1, 2))
        action = OFFBOARD_LOSS_ACTIONS[int(self.params["COM_OBL_RC_ACT"])]
        log.warning("vehicle %d: Offboard signal lost (no setpoint for %.2f s): failsafe %s",
                    self.sysid, ts - self.last_setpoint_t, action.name)
        self._statustext(mavlink.MAV_SEVERITY_CRITICAL, "Failsafe activated")
        self._failsafe = True
        self._switch(action)

    def _disarm(self, text: str | None) -> None:
        self.armed = False
        self.velocity[:] = 0.0
        self.ground_velocity[:] = 0.0
        self.vz = 0.0
        if self.z < 0.0:  # forced in the air: it falls
            self.z = 0.0
            self.touchdown_t = self.t
        self.landed = True
        self._landed_t = self.t
        if self._failsafe:  # PX4 goes back to the mode chosen before the failsafe
            self._failsafe = False
            self._switch(self._chosen_mode)
        elif self.mode in (PX4_AUTO_LAND, PX4_AUTO_RTL) and text == "Disarmed by landing":
            self._chosen_mode = PX4_AUTO_LOITER  # PX4, landed by AUTO.LAND: back to hold
            self._switch(PX4_AUTO_LOITER)
        else:
            self._hold_z = None
            self._apply_flight()
        self._queue_heartbeat()
        log.info("vehicle %d: disarmed (%s)", self.sysid, text or "command")
        if text:
            self._statustext(mavlink.MAV_SEVERITY_INFO, text)

    def _queue(self, msg_id: int) -> None:
        self._outbox.append(self.telemetry(msg_id))

    def _queue_heartbeat(self) -> None:
        # Reported at once, so a mode or arming change is in the very next heartbeat.
        self._outbox.append(self.heartbeat())
        self._next_heartbeat = self.t + HEARTBEAT_PERIOD_S

    def _statustext(self, severity: int, text: str) -> None:
        """A STATUSTEXT; over 50 characters in chunks of one id, as PX4 sends them."""
        data = _text(text, 50 * 8)
        if len(data) <= 50:
            self._outbox.append(mavlink.MAVLink_statustext_message(severity, data))
            return
        self._text_id = self._text_id % 65535 + 1
        for seq, start in enumerate(range(0, len(data) + 1, 50)):
            self._outbox.append(mavlink.MAVLink_statustext_message(
                severity, data[start:start + 50], self._text_id, seq))

    def _ack(self, command: int, result: int, source: tuple[int, int]) -> None:
        self.counters[f"ack_{mavlink.enums['MAV_RESULT'][result].name.lower()}"] += 1
        self._outbox.append(
            mavlink.MAVLink_command_ack_message(command, result, 0, 0, source[0], source[1])
        )

    # -- telemetry ----------------------------------------------------------------

    def _due_streams(self, now: float) -> list[int]:
        """The ids of the heartbeat and streams due at `now`, their next due times moved on."""
        due_ids = []
        if now >= self._next_heartbeat:
            due_ids.append(mavlink.MAVLINK_MSG_ID_HEARTBEAT)
            due = self._next_heartbeat + HEARTBEAT_PERIOD_S
            self._next_heartbeat = due if due > now else now + HEARTBEAT_PERIOD_S
        next_emit = self._next_heartbeat
        for msg_id, interval in self.intervals.items():
            if interval is None:
                continue
            due = self._next_due.get(msg_id, self.t0)
            if now >= due:
                due_ids.append(msg_id)
                due += interval
                due = self._next_due[msg_id] = due if due > now else now + interval
            if due < next_emit:
                next_emit = due
        self._next_emit = next_emit
        return due_ids

    def heartbeat(self) -> Any:
        return mavlink.MAVLink_heartbeat_message(*self._heartbeat_fields())

    def _heartbeat_fields(self) -> tuple:
        armed, mode = self.armed, self._mode
        if armed:
            status = mavlink.MAV_STATE_CRITICAL if self._failsafe else mavlink.MAV_STATE_ACTIVE
        else:  # PX4: UNINIT until its pre-arm checks pass
            status = mavlink.MAV_STATE_STANDBY if self.prearm_ok() else mavlink.MAV_STATE_UNINIT
        return (mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4,
                base_mode_flags(mode, armed), mode.custom_mode, status, 3)

    def _kinematics(self) -> tuple[float, float, float, float]:
        """(north, east, vn, ve): world position m and ground velocity m/s, as float32 can
        carry."""
        physics, row = self._physics, self._row
        north, east = physics.x[row].tolist()
        vn, ve = physics.ground_v[row].tolist()
        return _f32(north), _f32(east), _f32(vn), _f32(ve)

    def telemetry_fields(self, msg_id: int) -> tuple | None:
        """The current fields (declaration order, as pymavlink's constructor takes them)
        of a streamed kind of `TELEMETRY_KINDS` (its FrameKind packs them), else None.

        A fleet reads about 50 of these a second per vehicle: each reads only what it
        carries, with no message object built."""
        fields_of = self._fields_of.get(msg_id)
        return None if fields_of is None else fields_of()

    def _local_position_fields(self) -> tuple:
        physics, row = self._physics, self._row
        north, east = physics.x[row].tolist()
        vn, ve = physics.ground_v[row].tolist()
        z, vz = physics.z[row].item(), physics.vz[row].item()
        n0, e0 = self._start
        if (abs(north) + abs(east) + abs(n0) + abs(e0) + abs(vn) + abs(ve) + abs(z)
                + abs(vz) < _FLOAT32_MAX):
            # All finite, and each value and difference inside float32's range: what
            # _f32 would leave them (one test instead of nine calls).
            return (self.time_boot_ms(), north - n0, east - e0, z, vn, ve, vz)
        north, east, vn, ve = _f32(north), _f32(east), _f32(vn), _f32(ve)
        return (self.time_boot_ms(), _f32(north - n0), _f32(east - e0), _f32(z), vn, ve,
                _f32(vz))

    def _attitude_fields(self) -> tuple:
        return (self.time_boot_ms(), 0.0, 0.0, _f32(self.yaw), 0.0, 0.0, _f32(self.yaw_rate))

    def _sys_status_fields(self) -> tuple:
        sensors = (
            mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
            | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
            | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
            | mavlink.MAV_SYS_STATUS_SENSOR_GPS
        )
        # PX4 sets the pre-arm bit in health only, and only while it could arm.
        health = sensors | (mavlink.MAV_SYS_STATUS_PREARM_CHECK if self.prearm_ok() else 0)
        errors = _clamp_int(self.counters["malformed"], 0, 65535)
        # voltage UINT16_MAX, current -1, remaining -1: no battery is simulated; the
        # three extension fields (extended sensor bitmaps) 0, as pymavlink's default.
        return (sensors, sensors, health, 0, 65535, -1, -1, 0, errors, 0, 0, 0, 0, 0, 0, 0)

    def _extended_sys_state_fields(self) -> tuple:
        return (mavlink.MAV_VTOL_STATE_MC, self.landed_state)

    def _global_position_fields(self) -> tuple:
        north, east, vn, ve = self._kinematics()
        z, vz = self.z, self.vz
        lat, lon, alt = self.geodetic(north, east, -z)
        return (
            self.time_boot_ms(),
            _clamp_int(lat * 1e7, -900_000_000, 900_000_000),
            _clamp_int(lon * 1e7, -1_800_000_000, 1_800_000_000),
            _clamp_int(alt * 1000.0, -(2**31), 2**31 - 1),
            _clamp_int(-z * 1000.0, -(2**31), 2**31 - 1),
            _clamp_int(vn * 100.0, -32768, 32767),
            _clamp_int(ve * 100.0, -32768, 32767),
            _clamp_int(vz * 100.0, -32768, 32767),
            _clamp_int(math.degrees(self.yaw) % 360.0 * 100.0, 0, 35999),
        )

    def telemetry(self, msg_id: int) -> Any:
        """The current value of a producible message, or None."""
        fields_of = self._fields_of.get(msg_id)
        if fields_of is not None:
            return TELEMETRY_KINDS[msg_id].cls(*fields_of())
        if msg_id == mavlink.MAVLINK_MSG_ID_HOME_POSITION:
            n0, e0 = self.config.start
            lat, lon, alt = self.geodetic(n0, e0, 0.0)
            return mavlink.MAVLink_home_position_message(
                _clamp_int(lat * 1e7, -900_000_000, 900_000_000),
                _clamp_int(lon * 1e7, -1_800_000_000, 1_800_000_000),
                _clamp_int(alt * 1000.0, -(2**31), 2**31 - 1),
                0.0,  # home in the local frame: its origin, where the vehicle booted
                0.0,
                0.0,
                [1.0, 0.0, 0.0, 0.0],
                0.0,
                0.0,
                0.0,
            )
        if msg_id == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return mavlink.MAVLink_autopilot_version_message(
                CAPABILITIES,
                FLIGHT_SW_VERSION,
                0,
                0,
                0,
                list(b"odorswrm"),
                [0] * 8,
                [0] * 8,
                0,
                0,
                self.sysid,
            )
        return None

    def geodetic(self, north: float, east: float, up: float) -> tuple[float, float, float]:
        """World-frame (north, east) m and height up m above the origin -> (lat deg, lon deg,
        alt m AMSL), through swarm.core.geodesy (PX4's projection)."""
        point = geodesy.from_ned(geodesy.Geodetic(*self.config.origin), north, east, -up)
        return point.lat, point.lon, point.alt

    # -- message handlers -----------------------------------------------------------

    def handle_setpoint(self, fields: tuple, now: float,
                        source: tuple[int, int] = (255, 0)) -> list[Any]:
        """`handle` for a SET_POSITION_TARGET_LOCAL_NED given by its fields (declaration
        order, as ``codec.read_frames`` reads them), without a message object."""
        self._advance(now)
        self._update_flight()
        self._setpoint(fields, now)
        return self._drain()

    def _on_setpoint(self, msg: Any, now: float, source: tuple[int, int]) -> None:
        self._setpoint(SET_POSITION_TARGET_LOCAL_NED.values(msg), now)

    def _setpoint(self, fields: tuple, now: float) -> None:
        """A SET_POSITION_TARGET_LOCAL_NED's fields (declaration order): checked, counted
        by the reason it is dropped, or flown (see `setpoint_axes`)."""
        (_, target_system, _, frame, mask, x, y, z, vx, vy, vz, _, _, _, yaw,
         yaw_rate) = fields
        counters = self.counters
        if target_system != self.sysid:
            counters["setpoint_not_for_us"] += 1
            return
        if frame not in _WORLD_FRAMES and frame not in _BODY_FRAMES:
            counters["setpoint_bad_frame"] += 1
            return
        axes = _axes_of(mask) if type(mask) is int else setpoint_axes(mask)
        if axes is None:
            counters["setpoint_bad_type_mask"] += 1
            return
        pos_xy, vel_xy, pos_z, vel_z = axes
        if (pos_xy or pos_z) and frame != mavlink.MAV_FRAME_LOCAL_NED:
            counters["setpoint_bad_frame"] += 1  # positions only in the local frame
            return
        if not ((not pos_xy or _finite(x, y)) and (not pos_z or _finite(z))
                and (not vel_xy or _finite(vx, vy)) and (not vel_z or _finite(vz))):
            counters["setpoint_nonfinite"] += 1
            return
        vn, ve = (float(vx), float(vy)) if vel_xy else (0.0, 0.0)
        vz = float(vz) if vel_z else 0.0
        if math.hypot(vn, ve) > _ABSURD_VELOCITY or abs(vz) > _ABSURD_VELOCITY or (
                pos_xy and max(abs(x), abs(y)) > _ABSURD_DISTANCE) or (
                pos_z and abs(z) > _ABSURD_DISTANCE):
            counters["setpoint_absurd"] += 1
            return
        physics, row = self._physics, self._row
        if frame in _BODY_FRAMES:
            c, s = math.cos(self.yaw), math.sin(self.yaw)
            vn, ve = c * vn - s * ve, s * vn + c * ve
        vn, ve, clamped = clamp_xy_velocity(vn, ve, physics.max_xy_velocity[row].item())
        if clamped:
            counters["setpoint_clamped"] += 1
        n0, e0 = self._start  # local frame -> world frame
        pn, pe = (float(x) + n0, float(y) + e0) if pos_xy else (math.nan, math.nan)
        # z in the local frame is z in the world frame: both are 0 on the ground.
        self._offboard_sp = (vn, ve, pn, pe, min(float(z), 0.0) if pos_z else math.nan, vz)
        if self._mode == PX4_OFFBOARD:
            self._apply_offboard_setpoint()
        yaw_sp, yaw_rate_sp = math.nan, 0.0
        if not mask & _YAW_IGNORE and _finite(yaw):
            yaw_sp = _wrap_pi(float(yaw))
        elif not mask & _YAW_RATE_IGNORE and _finite(yaw_rate):
            yaw_rate_sp = min(max(float(yaw_rate), -_MAX_YAW_RATE), _MAX_YAW_RATE)
        physics.yaw_setpoint[row] = yaw_sp
        physics.yaw_rate_setpoint[row] = yaw_rate_sp
        physics.last_setpoint_t[row] = now
        counters["setpoints"] += 1

    def _addressed_to_us(self, target_system: int, target_component: int) -> bool:
        return target_system in (0, self.sysid) and target_component in (0, AUTOPILOT_COMPONENT)

    def _on_command_long(self, msg: Any, now: float, source: tuple[int, int]) -> None:
        if not self._addressed_to_us(msg.target_system, msg.target_component):
            self.counters["command_not_for_us"] += 1
            return
        params = (
            msg.param1,
            msg.param2,
            msg.param3,
            msg.param4,
            msg.param5,
            msg.param6,
            msg.param7,
        )
        self._command_dispatch(msg.command, params, now, source)

    def _on_command_int(self, msg: Any, now: float, source: tuple[int, int]) -> None:
        if not self._addressed_to_us(msg.target_system, msg.target_component):
            self.counters["command_not_for_us"] += 1
            return
        params = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)
        self._command_dispatch(msg.command, params, now, source)

    def _on_set_mode(self, msg: Any, now: float, source: tuple[int, int]) -> None:
        # SET_MODE (11) is deprecated but still sent by some tools; PX4 answers it
        # as if it were MAV_CMD_DO_SET_MODE.
        if msg.target_system != self.sysid:
            self.counters["command_not_for_us"] += 1
            return
        mode = Px4Mode.from_custom_mode(msg.custom_mode)
        self._do_set_mode(float(msg.base_mode), float(mode.main), float(mode.sub), now, source)

    # Parameter names, in index order (see PARAMETERS).
    PARAMS = tuple(p.name for p in PARAMETERS)

    def param(self, name: str) -> float:
        """The value in force of a parameter in PARAMS (SI units; MPC_ACC_HOR 0 = no limit)."""
        if name == "MPC_ACC_HOR":
            return self.max_xy_accel or 0.0
        return self.params[name]

    def _on_param_request_list(self, msg: Any, now: float, source: tuple[int, int]) -> None:
        if self._addressed_to_us(msg.target_system, msg.target_component):
            for index in range(len(PARAMETERS)):
                self._param_value(index)

    def _on_param_request_read(self, msg: Any, now: float, source: tuple[int, int]) -> None:
        if not self._addressed_to_us(msg.target_system, msg.target_component):
            return
        if msg.param_index == -1:
            name = _param_name(msg.param_id)
            if name in _PARAM_INDEX:
                self._param_value(_PARAM_INDEX[name])
            else:
                self.counters["param_unknown"] += 1
        elif 0 <= msg.param_index < len(PARAMETERS):
            self._param_value(msg.param_index)
        else:
            self.counters["param_unknown"] += 1

    def _on_param_set(self, msg: Any, now: float, source: tuple[int, int]) -> None:
        if not self._addressed_to_us(msg.target_system, msg.target_component):
            return
        name = _param_name(msg.param_id)
        if name not in _PARAM_INDEX:
            self.counters["param_unknown"] += 1
            return
        spec = PARAMETERS[_PARAM_INDEX[name]]
        value = param_from_wire(spec, msg.param_value) if _finite(msg.param_value) else math.nan
        if name == "COM_OBL_RC_ACT" and value not in OFFBOARD_LOSS_ACTIONS:
            value = math.nan
        if _finite(value) and spec.lo <= value <= spec.hi:
            if name == "MPC_ACC_HOR":
                self.max_xy_accel = float(value)
            else:
                self.params[name] = float(value)
            self._apply_flight()
        else:
            self.counters["param_rejected"] += 1
        self._param_value(_PARAM_INDEX[name])  # the value in force, accepted or not

    def _param_value(self, index: int) -> None:
        spec = PARAMETERS[index]
        kind = mavlink.MAV_PARAM_TYPE_INT32 if spec.integer else mavlink.MAV_PARAM_TYPE_REAL32
        self._outbox.append(
            mavlink.MAVLink_param_value_message(
                spec.name.encode("ascii"),
                param_wire_value(spec, self.param(spec.name)),
                kind,
                len(PARAMETERS),
                index,
            )
        )

    def _command_dispatch(
        self, command: int, p: tuple[float, ...], now: float, source: tuple[int, int]
    ) -> None:
        self.counters["commands"] += 1
        if command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            self._arm_disarm(p[0], p[1], source)
        elif command == mavlink.MAV_CMD_DO_SET_MODE:
            self._do_set_mode(p[0], p[1], p[2], now, source)
        elif command == mavlink.MAV_CMD_NAV_TAKEOFF:
            self._takeoff(p[6], now, source)
        elif command == mavlink.MAV_CMD_NAV_LAND:
            self._ack(command, mavlink.MAV_RESULT_ACCEPTED, source)
            self._statustext(mavlink.MAV_SEVERITY_INFO, "Landing at current position")
            self._set_mode(PX4_AUTO_LAND, now)
        elif command == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            self._ack(command, mavlink.MAV_RESULT_ACCEPTED, source)
            self._statustext(mavlink.MAV_SEVERITY_INFO, "Returning to launch")
            self._set_mode(PX4_AUTO_RTL, now)
        elif command == mavlink.MAV_CMD_REQUEST_MESSAGE:
            self._request_message(p[0], source)
        elif command == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            if _as_int(p[0]) == 1:
                self._ack(command, mavlink.MAV_RESULT_ACCEPTED, source)
                self._outbox.append(self.telemetry(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION))
            else:
                self._ack(command, mavlink.MAV_RESULT_DENIED, source)
        elif command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            self._set_message_interval(p[0], p[1], source)
        elif command == mavlink.MAV_CMD_GET_MESSAGE_INTERVAL:
            self._get_message_interval(p[0], source)
        else:
            self.counters["command_unsupported"] += 1
            self._ack(command, mavlink.MAV_RESULT_UNSUPPORTED, source)

    def _takeoff(self, p7: float, now: float, source: tuple[int, int]) -> None:
        """MAV_CMD_NAV_TAKEOFF: param7 the altitude AMSL, NaN for MIS_TAKEOFF_ALT above home.
        PX4 accepts it disarmed too (it selects AUTO.TAKEOFF and waits for an arm)."""
        cmd = mavlink.MAV_CMD_NAV_TAKEOFF
        if _finite(p7):
            altitude = float(p7) - self.config.origin[2]  # above home, m
            if not 0.0 < altitude <= _MAX_ALTITUDE:
                self._ack(cmd, mavlink.MAV_RESULT_DENIED, source)
                self._statustext(mavlink.MAV_SEVERITY_CRITICAL,
                                 f"Takeoff altitude {altitude:.1f} m above home out of range")
                return
        else:
            altitude = self.params["MIS_TAKEOFF_ALT"]
            self._statustext(mavlink.MAV_SEVERITY_INFO,
                             f"Using default takeoff altitude: {altitude:.1f} m")
        self._ack(cmd, mavlink.MAV_RESULT_ACCEPTED, source)
        self._takeoff_z = -altitude
        self._set_mode(PX4_AUTO_TAKEOFF, now)

    def _arm_disarm(self, p1: float, p2: float, source: tuple[int, int]) -> None:
        cmd = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
        want = _as_int(p1)
        if want not in (0, 1):
            self._ack(cmd, mavlink.MAV_RESULT_DENIED, source)
            return
        forced = _as_int(p2) == ARM_FORCE_MAGIC  # PX4: bypasses the checks
        if want == 1:
            refusal = None if forced or self.armed else self._arm_refusal()
            if refusal is not None:
                self.counters["arm_denied"] += 1
                log.warning("vehicle %d: arming denied: %s", self.sysid, refusal)
                self._ack(cmd, mavlink.MAV_RESULT_TEMPORARILY_REJECTED, source)
                self._statustext(mavlink.MAV_SEVERITY_CRITICAL, ARM_DENIED_TEXT)
                if refusal == NOT_READY_TEXT:
                    self._statustext(mavlink.MAV_SEVERITY_CRITICAL, NOT_READY_TEXT)
                return
            self._ack(cmd, mavlink.MAV_RESULT_ACCEPTED, source)
            if not self.armed:
                self.armed = True
                self._armed_t = self.t
                self._took_off = False
                self._landed_t = self.t
                self.hold_point = self.position.copy()
                self._apply_flight()
                log.info("vehicle %d: armed", self.sysid)
                self._statustext(mavlink.MAV_SEVERITY_INFO, "Armed by external command")
            self._queue_heartbeat()
            return
        if self.armed and not self.landed and not forced:
            self._ack(cmd, mavlink.MAV_RESULT_DENIED, source)
            self._statustext(mavlink.MAV_SEVERITY_CRITICAL, "Disarming denied: not landed")
            return
        self._ack(cmd, mavlink.MAV_RESULT_ACCEPTED, source)
        if self.armed:
            self._disarm("Disarmed by external command")
        else:
            self._queue_heartbeat()

    def _do_set_mode(
        self, p1: float, p2: float, p3: float, now: float, source: tuple[int, int]
    ) -> None:
        cmd = mavlink.MAV_CMD_DO_SET_MODE
        base, main, sub = _as_int(p1), _as_int(p2), _as_int(p3)
        if (
            base is None
            or main is None
            or sub is None
            or not base & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            or not (0 <= main <= 255 and 0 <= sub <= 255)
        ):
            self._ack(cmd, mavlink.MAV_RESULT_DENIED, source)
            return
        mode = Px4Mode(main, sub)
        if mode not in _SUPPORTED_MODES:
            self._ack(cmd, mavlink.MAV_RESULT_DENIED, source)
            self._statustext(mavlink.MAV_SEVERITY_WARNING, f"Mode {mode.name} not supported")
            return
        if mode == PX4_OFFBOARD and self.armed and not self._setpoints_fresh():
            # PX4 enters OFFBOARD armed only while a setpoint stream (> 2 Hz) is alive;
            # disarmed it accepts the mode and refuses the arm instead.
            self.counters["offboard_denied"] += 1
            self._ack(cmd, mavlink.MAV_RESULT_TEMPORARILY_REJECTED, source)
            self._statustext(mavlink.MAV_SEVERITY_WARNING, "Offboard denied: no setpoint stream")
            return
        if mode == PX4_AUTO_TAKEOFF and self.mode != PX4_AUTO_TAKEOFF:
            self._takeoff_z = -self.params["MIS_TAKEOFF_ALT"]
        self._ack(cmd, mavlink.MAV_RESULT_ACCEPTED, source)
        self._set_mode(mode, now)

    def _request_message(self, p1: float, source: tuple[int, int]) -> None:
        cmd = mavlink.MAV_CMD_REQUEST_MESSAGE
        msg_id = _as_int(p1)
        reply = None if msg_id is None else self.telemetry(msg_id)
        if reply is None:
            self._ack(cmd, mavlink.MAV_RESULT_DENIED, source)
            return
        self._ack(cmd, mavlink.MAV_RESULT_ACCEPTED, source)
        self._outbox.append(reply)

    def _set_message_interval(self, p1: float, p2: float, source: tuple[int, int]) -> None:
        cmd = mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
        msg_id, interval_us = _as_int(p1), _as_int(p2)
        if (
            msg_id not in self.intervals
            or interval_us is None
            or not -1 <= interval_us <= _MAX_INTERVAL_US
        ):
            self._ack(cmd, mavlink.MAV_RESULT_DENIED, source)
            return
        if interval_us == -1:
            self.intervals[msg_id] = None
        elif interval_us == 0:
            field = next(f for f, i in STREAM_IDS.items() if i == msg_id)
            self.intervals[msg_id] = self._default_interval(field)
        else:
            # Nothing faster than 50 Hz, nor than the physics loop ticks.
            self.intervals[msg_id] = max(interval_us * 1e-6, _MIN_INTERVAL_S, self.dt)
        self._next_due[msg_id] = self.t
        self._next_emit = -math.inf  # due now: the next tick sends it
        self._ack(cmd, mavlink.MAV_RESULT_ACCEPTED, source)

    def _get_message_interval(self, p1: float, source: tuple[int, int]) -> None:
        cmd = mavlink.MAV_CMD_GET_MESSAGE_INTERVAL
        msg_id = _as_int(p1)
        if msg_id is None or not 0 <= msg_id <= 0xFFFF:
            self._ack(cmd, mavlink.MAV_RESULT_DENIED, source)
            return
        if msg_id == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            interval_us = int(HEARTBEAT_PERIOD_S * 1e6)
        elif msg_id in self.intervals:
            interval = self.intervals[msg_id]
            interval_us = -1 if interval is None else int(round(interval * 1e6))
        else:
            interval_us = 0  # "not available" in MESSAGE_INTERVAL
        self._ack(cmd, mavlink.MAV_RESULT_ACCEPTED, source)
        self._outbox.append(mavlink.MAVLink_message_interval_message(msg_id, interval_us))


def _param_name(raw: Any) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return str(raw).rstrip("\x00")


_HANDLERS = {
    "SET_POSITION_TARGET_LOCAL_NED": VehicleModel._on_setpoint,
    "COMMAND_LONG": VehicleModel._on_command_long,
    "COMMAND_INT": VehicleModel._on_command_int,
    "SET_MODE": VehicleModel._on_set_mode,
    "PARAM_REQUEST_LIST": VehicleModel._on_param_request_list,
    "PARAM_REQUEST_READ": VehicleModel._on_param_request_read,
    "PARAM_SET": VehicleModel._on_param_set,
    "HEARTBEAT": lambda self, msg, now, source: None,  # a peer's heartbeat needs no answer
}


# --------------------------------------------------------------------------- the codec


class Inbound(NamedTuple):
    """What a datagram produced: packets to send, and whether it held any valid message."""

    replies: list[bytes]
    valid: bool


class VehicleEndpoint:
    """A VehicleModel behind a MAVLink 2 codec: datagrams in, packed packets out.

    Each UDP datagram is parsed on its own (a packet never spans datagrams);
    bad CRCs, truncated packets, garbage and, with a signing key, unsigned or
    badly signed packets are counted in `counters` and dropped.
    """

    def __init__(self, config: VehicleConfig, t0: float,
                 physics: FleetPhysics | None = None) -> None:
        self.model = VehicleModel(config, t0, physics)
        self._mav = new_codec(config.agent_id, AUTOPILOT_COMPONENT, config.signing_key_bytes())
        self.signed = config.signing_key is not None

    @property
    def counters(self) -> Counter[str]:
        return self.model.counters

    def signing_state(self) -> SigningState:
        """The codec's replay-protection timestamps, to save across restarts."""
        return signing_state(self._mav)

    def restore_signing_state(self, state: SigningState) -> None:
        """Resume replay protection from a saved state (see codec.restore_signing_state)."""
        restore_signing_state(self._mav, state)

    def tick(self, now: float) -> list[bytes]:
        """Advance the model to sim time `now`; the packets it wants sent (the same frames
        as packing `model.tick(now)`'s messages; the streams without message objects)."""
        model = self.model
        events, due = model.tick_due(now)
        frames = self._pack(events) if events else []
        mav = self._mav
        for msg_id in due:
            kind = TELEMETRY_KINDS.get(msg_id)
            if kind is None:
                frames += self._pack([model.telemetry(msg_id)])
                continue
            try:
                frames.append(pack_fields(mav, kind, model.telemetry_fields(msg_id)))
            except (struct_error, ValueError, TypeError) as err:
                self._encode_error(kind.name, err)
        return frames

    def due(self, now: float) -> bool:
        """False if tick(now) would send nothing (see VehicleModel.due)."""
        return self.model.due(now)

    def receive(self, data: bytes, now: float) -> Inbound:
        """Handle one datagram received at sim time `now`."""
        counters = self.model.counters
        counters["datagrams"] += 1
        fast = read_frames(self._mav, data, _FAST_INBOUND)
        if fast is not None:  # setpoints that pass every check: no message objects
            model = self.model
            replies: list[Any] = []
            for frame in fast[0]:
                try:
                    replies += model.handle_setpoint(frame.fields, now,
                                                     (frame.src_system, frame.src_component))
                except (ValueError, TypeError, OverflowError, AttributeError) as err:
                    counters["handler_errors"] += 1  # as for a decoded message, below
                    log.warning("vehicle %d: dropped %s: %s", model.sysid, frame.kind.name, err)
            return Inbound(self._pack(replies), True)
        msgs, dropped = decode_datagram(self._mav, data)
        counters.update(dropped)
        if dropped["malformed"]:
            n = counters["malformed"]
            if n <= 3 or n % 1000 == 0:  # rate-limited: a flood must not flood the log
                log.warning("vehicle %d: dropped malformed packet (%d so far)", self.model.sysid, n)
        if dropped["signature_rejected"]:
            n = counters["signature_rejected"]
            if n <= 3 or n % 1000 == 0:  # rate-limited, as above
                reasons = ", ".join(
                    f"{k.removeprefix('rejected_')}={v}"
                    for k, v in sorted(counters.items())
                    if k.startswith("rejected_")
                )
                log.warning(
                    "vehicle %d: rejected a frame by its signature (%d so far: %s)",
                    self.model.sysid,
                    n,
                    reasons,
                )
        replies = []
        for msg in msgs:
            source = (msg.get_srcSystem(), msg.get_srcComponent())
            try:
                replies.extend(self.model.handle(msg, now, source))
            except (ValueError, TypeError, OverflowError, AttributeError) as err:
                # A message that decodes but carries values the handlers cannot
                # use must not stop the vehicle; it is counted and dropped.
                counters["handler_errors"] += 1
                log.warning("vehicle %d: dropped %s: %s", self.model.sysid, msg.get_type(), err)
        return Inbound(self._pack(replies), bool(msgs))

    def _pack(self, msgs: list[Any]) -> list[bytes]:
        mav = self._mav
        for msg in msgs:
            if msg is None:
                continue
            try:
                frame = pack_message(mav, msg)  # the same bytes as mav.send, faster
                if frame is None:
                    mav.send(msg)
                else:
                    mav.file.write(frame)
            except (struct_error, ValueError, TypeError) as err:
                self._encode_error(msg.get_type(), err)
        return self._mav.file.take()

    def _encode_error(self, kind: str, err: Exception) -> None:
        self.model.counters["encode_errors"] += 1
        log.warning("vehicle %d: could not encode %s: %s", self.model.sysid, kind, err)


__all__ = [
    "ALT_ACCEPT_M",
    "ARM_DENIED_TEXT",
    "ARM_FORCE_MAGIC",
    "AUTOPILOT_COMPONENT",
    "CAPABILITIES",
    "FLIGHT_SW_VERSION",
    "HEARTBEAT_PERIOD_S",
    "LAND_DETECT_S",
    "MAX_PEERS",
    "NOT_READY_TEXT",
    "OFFBOARD_LOSS_ACTIONS",
    "PARAMETERS",
    "PEER_TIMEOUT_S",
    "PX4_ALTCTL",
    "PX4_MANUAL",
    "PX4_STABILIZED",
    "RC_MODES",
    "STREAM_IDS",
    "TAKEOFF_DETECT_M",
    "TELEMETRY_KINDS",
    "Inbound",
    "Param",
    "StreamRates",
    "VehicleConfig",
    "VehicleEndpoint",
    "VehicleModel",
    "base_mode_flags",
    "clamp_xy_velocity",
    "param_from_wire",
    "param_wire_value",
    "setpoint_axes",
]
