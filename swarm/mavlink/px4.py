"""PX4 conventions on MAVLink: flight modes, setpoint masks, SITL ports (pure).

Mode numbers are pymavlink's own tables (``mavutil.PX4_CUSTOM_MAIN_MODE_*``,
``PX4_CUSTOM_SUB_MODE_AUTO_*``, ``interpret_px4_mode``); names are QGroundControl's
("AUTO.LOITER", not pymavlink's bare "LOITER", so AUTO sub modes say they are AUTO).

Protocol facts (common.xml / PX4, checked against pymavlink 2.4.50):
- PX4 HEARTBEAT.custom_mode = main_mode << 16 | sub_mode << 24
  (px4_custom_mode.h: POSCTL 3, AUTO 4 with LOITER 3, OFFBOARD 6).
- SET_POSITION_TARGET_LOCAL_NED with frame MAV_FRAME_LOCAL_NED (1) and a
  velocity-only type_mask 3527 (2503 with yaw) is PX4's velocity setpoint.
- Ports: PX4 SITL's offboard API of instance i is udp 14540 + i, the vehicle
  itself 14580 + i.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

from pymavlink import mavutil

from swarm.core.errors import ConfigError

DEFAULT_PORT_BASE = 14540  # PX4 SITL: offboard API of instance i at 14540 + i
VEHICLE_PORT_OFFSET = 40  # ... and the vehicle itself at 14580 + i

# type_mask values of SET_POSITION_TARGET_LOCAL_NED (POSITION_TARGET_TYPEMASK bits).
TYPE_MASK_VELOCITY = 3527  # ignore position, acceleration, yaw, yaw rate
TYPE_MASK_VELOCITY_YAW = 2503  # ... but use yaw
TYPE_MASK_VELOCITY_YAW_RATE = 1479  # ... but use yaw rate
#: Velocity north and east with a position down (an altitude held while flying by velocity):
#: ignore x, y, vz, accelerations, yaw and yaw rate. PX4 flies each axis by what it is given.
TYPE_MASK_VELOCITY_XY_POSITION_Z = 3555


# --------------------------------------------------------------------------- PX4 modes


def encode_px4_custom_mode(main: int, sub: int = 0) -> int:
    """HEARTBEAT / SET_MODE custom_mode for a PX4 (main, sub) mode: main << 16 | sub << 24."""
    if not (0 <= main <= 255 and 0 <= sub <= 255):
        raise ValueError(f"PX4 main and sub modes are bytes, got main={main!r} sub={sub!r}")
    return (main << 16) | (sub << 24)


def decode_px4_custom_mode(custom_mode: int) -> tuple[int, int]:
    """(main, sub) from a PX4 custom_mode; the low 16 bits are reserved."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


@functools.lru_cache(maxsize=256)  # an agent asks for its vehicle's mode every tick
def px4_mode_name(main: int, sub: int = 0) -> str:
    """PX4's name of a mode: 'OFFBOARD', 'POSCTL', 'AUTO.LOITER', or 'UNKNOWN(m.s)'.

    pymavlink's interpret_px4_mode names it; a main mode that takes no sub mode
    but is given one, or one pymavlink does not know, is UNKNOWN(main.sub).
    """
    name = mavutil.interpret_px4_mode(0, encode_px4_custom_mode(main, sub))
    if name == "UNKNOWN" or (main != mavutil.PX4_CUSTOM_MAIN_MODE_AUTO and sub != 0):
        return f"UNKNOWN({main}.{sub})"
    return f"AUTO.{name}" if main == mavutil.PX4_CUSTOM_MAIN_MODE_AUTO else name


@dataclass(frozen=True)
class Px4Mode:
    """A PX4 flight mode as (main mode, sub mode)."""

    main: int
    sub: int = 0

    @property
    def custom_mode(self) -> int:
        return encode_px4_custom_mode(self.main, self.sub)

    @property
    def name(self) -> str:
        return px4_mode_name(self.main, self.sub)

    @classmethod
    def from_custom_mode(cls, custom_mode: int) -> Px4Mode:
        return cls(*decode_px4_custom_mode(custom_mode))


PX4_POSCTL = Px4Mode(mavutil.PX4_CUSTOM_MAIN_MODE_POSCTL)
PX4_AUTO_LOITER = Px4Mode(
    mavutil.PX4_CUSTOM_MAIN_MODE_AUTO, mavutil.PX4_CUSTOM_SUB_MODE_AUTO_LOITER
)
PX4_OFFBOARD = Px4Mode(mavutil.PX4_CUSTOM_MAIN_MODE_OFFBOARD)
PX4_AUTO_TAKEOFF = Px4Mode(
    mavutil.PX4_CUSTOM_MAIN_MODE_AUTO, mavutil.PX4_CUSTOM_SUB_MODE_AUTO_TAKEOFF
)
PX4_AUTO_LAND = Px4Mode(mavutil.PX4_CUSTOM_MAIN_MODE_AUTO, mavutil.PX4_CUSTOM_SUB_MODE_AUTO_LAND)
PX4_AUTO_RTL = Px4Mode(mavutil.PX4_CUSTOM_MAIN_MODE_AUTO, mavutil.PX4_CUSTOM_SUB_MODE_AUTO_RTL)


# --------------------------------------------------------------------------- addresses


def px4_sitl_ports(instance: int, port_base: int = DEFAULT_PORT_BASE) -> tuple[int, int]:
    """(offboard port, vehicle port) of PX4 SITL instance i: (base + i, base + 40 + i).

    PX4's convention has room for 40 instances before the two ranges overlap; beyond
    that it repeats every 80 ports (instance 40 + j: base + 80 + j, base + 120 + j), so a
    fleet of up to 255 vehicles keeps PX4's ports for its first 40.
    """
    block, j = divmod(instance, VEHICLE_PORT_OFFSET)
    offboard = port_base + 2 * VEHICLE_PORT_OFFSET * block + j
    vehicle = offboard + VEHICLE_PORT_OFFSET
    if instance < 0 or not (1 <= offboard <= 65535 and 1 <= vehicle <= 65535):
        raise ConfigError(
            f"instance {instance} with port base {port_base} gives ports {offboard}/{vehicle}, "
            "outside 1..65535"
        )
    return offboard, vehicle


def parse_udp_address(text: str | tuple[str, int]) -> tuple[str, int]:
    """'HOST:PORT' (or a (host, port) pair) -> (host, port); port 0..65535. Raises ConfigError."""
    if isinstance(text, tuple):
        host, port_text = text[0], str(text[1])
    else:
        host, sep, port_text = str(text).rpartition(":")
        if not sep:
            raise ConfigError(f"udp address must be HOST:PORT, got {text!r}")
    try:
        port = int(port_text)
    except ValueError:
        raise ConfigError(f"udp address {text!r}: port {port_text!r} is not a number") from None
    if not host or not 0 <= port <= 65535:
        raise ConfigError(f"udp address {text!r}: need a host and a port in 0..65535")
    return host, port


__all__ = [
    "DEFAULT_PORT_BASE",
    "PX4_AUTO_LAND",
    "PX4_AUTO_LOITER",
    "PX4_AUTO_RTL",
    "PX4_AUTO_TAKEOFF",
    "PX4_OFFBOARD",
    "PX4_POSCTL",
    "TYPE_MASK_VELOCITY",
    "TYPE_MASK_VELOCITY_YAW",
    "TYPE_MASK_VELOCITY_XY_POSITION_Z",
    "TYPE_MASK_VELOCITY_YAW_RATE",
    "VEHICLE_PORT_OFFSET",
    "Px4Mode",
    "decode_px4_custom_mode",
    "encode_px4_custom_mode",
    "parse_udp_address",
    "px4_mode_name",
    "px4_sitl_ports",
]
