"""The agent's side of the vehicle link: MAVLink 2, PX4 offboard conventions (an edge module).

An agent flies its vehicle through the small `VehicleLink` interface. Two
implementations ship together (STYLE habit 3):

- `MavlinkVehicleLink`: pymavlink's MAVLink 2 codec over a UDP socket. Like an
  offboard program on PX4 SITL it binds udp 14540 + i (i = agent id - 1 by
  default) and talks to the vehicle at the address the vehicle's packets come
  from (PX4 SITL: 14580 + i), or at an explicit `vehicle=` address. A reader
  thread keeps the latest heartbeat, position, acks and status texts; every
  public method is thread-safe.
- `InMemoryVehicleLink` (``swarm.mavlink.fake``): the same protocol code wired
  to an in-process simulated vehicle (``swarm.mavlink.vehicle.VehicleEndpoint``,
  the state machine and dynamics the UDP vehicle process runs). Sim time passes
  only in `step()` / `advance_to()` or while a call waits, so agent-logic tests
  are deterministic and instant.

Protocol facts (common.xml / PX4, checked against pymavlink 2.4.50):
- PX4 HEARTBEAT.custom_mode = main_mode << 16 | sub_mode << 24
  (px4_custom_mode.h: POSCTL 3, AUTO 4 with LOITER 3, OFFBOARD 6).
- SET_POSITION_TARGET_LOCAL_NED with frame MAV_FRAME_LOCAL_NED (1) and a
  velocity-only type_mask 3527 (2503 with yaw) is PX4's velocity setpoint.
- OFFBOARD is only accepted while setpoints stream at > 2 Hz, so
  `set_offboard()` streams zero-velocity setpoints first, then sends
  MAV_CMD_DO_SET_MODE and checks both the COMMAND_ACK and the heartbeat. After
  it returns the caller must keep sending setpoints (> 2 Hz) or the vehicle
  falls back to AUTO.LOITER after COM_OF_LOSS_T.

Times: waits and timeouts of `MavlinkVehicleLink` are wall seconds; stamps are
the link's `clock()` (pass `SimClock(...).now` for the launch's sim time).
`InMemoryVehicleLink` uses its own sim time for both.
"""

from __future__ import annotations

import math
import select
import socket
import threading
import time
from abc import ABC, abstractmethod
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple, Protocol, runtime_checkable

from pymavlink.dialects.v20 import common as mavlink

from swarm.core.errors import ConfigError, LinkError
from swarm.core.geodesy import Geodetic
from swarm.mavlink.codec import (
    EXTENDED_SYS_STATE,
    HEARTBEAT,
    LOCAL_POSITION_NED,
    SYS_STATUS,
    decode_datagram,
    new_codec,
    pack_velocity_setpoint,
    read_frames,
)
from swarm.mavlink.px4 import (
    DEFAULT_PORT_BASE,
    PX4_AUTO_LAND,
    PX4_AUTO_LOITER,
    PX4_AUTO_RTL,
    PX4_AUTO_TAKEOFF,
    PX4_OFFBOARD,
    TYPE_MASK_VELOCITY,
    TYPE_MASK_VELOCITY_XY_POSITION_Z,
    TYPE_MASK_VELOCITY_YAW,
    Px4Mode,
    parse_udp_address,
    px4_sitl_ports,
)

STOP_POLL_S = 0.25  # s: how often a wait told it may be stopped looks at its stop event
#: What the link reads from its vehicle (`_on_message`); frames of other ids (ATTITUDE,
#: GLOBAL_POSITION_INT, SYS_STATUS, ...) are passed over undecoded.
_USED_MESSAGES = frozenset({
    mavlink.MAVLINK_MSG_ID_HEARTBEAT, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    mavlink.MAVLINK_MSG_ID_COMMAND_ACK, mavlink.MAVLINK_MSG_ID_STATUSTEXT,
    mavlink.MAVLINK_MSG_ID_SYS_STATUS, mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
    mavlink.MAVLINK_MSG_ID_HOME_POSITION})
#: Of those, the kinds read by their precomputed structs when they pass every check
#: (`codec.read_frames`): the position 30-50 times a second, the status once; the acks,
#: texts and home position (rare, or with arrays) go through pymavlink's decode.
_FAST_KINDS = {kind.msg_id: kind for kind in (
    LOCAL_POSITION_NED, HEARTBEAT, SYS_STATUS, EXTENDED_SYS_STATE)}
_AUTOPILOT = mavlink.MAV_COMP_ID_AUTOPILOT1
#: MAV_LANDED_STATE names, for messages.
LANDED_STATE_NAMES = {
    mavlink.MAV_LANDED_STATE_UNDEFINED: "undefined", mavlink.MAV_LANDED_STATE_ON_GROUND:
    "on the ground", mavlink.MAV_LANDED_STATE_IN_AIR: "in the air",
    mavlink.MAV_LANDED_STATE_TAKEOFF: "taking off", mavlink.MAV_LANDED_STATE_LANDING: "landing"}


def _finite(value: object) -> bool:
    return isinstance(value, (int, float)) and math.isfinite(value)  # noqa: UP038 (faster)


# --------------------------------------------------------------------------- snapshots


@dataclass(frozen=True)
class Heartbeat:
    """The vehicle's last HEARTBEAT; stamp is the link's clock at receipt, s."""

    system: int
    component: int
    mav_type: int
    autopilot: int
    base_mode: int
    custom_mode: int
    system_status: int
    stamp: float

    @property
    def armed(self) -> bool:
        return bool(self.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)

    @property
    def px4_mode(self) -> Px4Mode:
        return Px4Mode.from_custom_mode(self.custom_mode)

    @property
    def mode(self) -> str:
        """PX4 mode name ('OFFBOARD', 'AUTO.LOITER', ...); custom_mode is PX4-encoded."""
        return self.px4_mode.name


class PositionFix(NamedTuple):
    """Horizontal position, m local NED, and the link's clock at receipt, s."""

    north: float
    east: float
    stamp: float


@dataclass(frozen=True)
class LocalPosition:
    """A whole LOCAL_POSITION_NED: m and m/s local NED, vehicle time_boot_ms, link stamp s."""

    north: float
    east: float
    down: float
    vn: float
    ve: float
    vd: float
    time_boot_ms: int
    stamp: float


@dataclass(frozen=True)
class HomePosition:
    """The vehicle's HOME_POSITION: where it will return to and land, geodetic (deg, deg,
    m AMSL) and in its own local frame (m NED); stamp is the link's clock at receipt, s."""

    lat: float
    lon: float
    alt: float
    north: float
    east: float
    down: float
    stamp: float

    @property
    def geodetic(self) -> Geodetic:
        return Geodetic(self.lat, self.lon, self.alt)


@dataclass(frozen=True)
class CommandAck:
    command: int
    result: int
    stamp: float
    heartbeats_before: int  # heartbeats received before this ack: "the next one" follows it

    @property
    def result_name(self) -> str:
        return _result_name(self.result)


def _result_name(result: int) -> str:
    entry = mavlink.enums["MAV_RESULT"].get(result)
    return entry.name if entry is not None else f"MAV_RESULT({result})"


def _command_name(command: int) -> str:
    entry = mavlink.enums["MAV_CMD"].get(command)
    return entry.name if entry is not None else f"MAV_CMD({command})"


# --------------------------------------------------------------------------- the interface


@runtime_checkable
class VehicleLink(Protocol):
    """What an agent needs from its vehicle. Positions m local NED, velocities m/s."""

    agent_id: int

    def open(self) -> VehicleLink: ...
    def close(self) -> None: ...
    def __enter__(self) -> VehicleLink: ...
    def __exit__(self, *exc: object) -> None: ...
    def wait_heartbeat(self, timeout: float = 5.0,
                       stop: threading.Event | None = None) -> Heartbeat | None: ...
    def arm(self) -> None: ...
    def disarm(self, force: bool = False) -> None: ...
    def set_offboard(self, prestream_s: float = 1.0, down: float | None = None) -> None: ...
    def hold(self) -> None: ...
    def takeoff(self, altitude_amsl: float) -> None: ...
    def land(self) -> None: ...
    def return_to_launch(self) -> None: ...
    def request_message(self, message_id: int) -> None: ...
    def wait_until(self, predicate: Callable[[], bool], timeout: float) -> bool: ...
    def send_velocity(self, vn: float, ve: float, yaw: float | None = None,
                      down: float | None = None) -> None: ...
    def latest_position(self) -> PositionFix | None: ...
    def latest_local_position(self) -> LocalPosition | None: ...
    def status_texts(self) -> list[tuple[float, int, str]]: ...
    def latest_heartbeat(self) -> Heartbeat | None: ...
    def silence_s(self) -> float: ...
    @property
    def ready(self) -> bool | None: ...
    @property
    def landed_state(self) -> int | None: ...
    @property
    def home(self) -> HomePosition | None: ...
    def pump(self) -> None: ...
    @property
    def mode(self) -> str | None: ...
    @property
    def armed(self) -> bool: ...


class _LinkBase(ABC):
    """Protocol logic shared by both links; subclasses supply transport and waiting."""

    def __init__(
        self,
        agent_id: int,
        *,
        source_system: int | None,
        source_component: int,
        signing_key: bytes | None,
        clock: Callable[[], float],
        command_timeout_s: float,
        command_retries: int,
        setpoint_hz: float,
        heartbeat_timeout_s: float,
    ) -> None:
        if not 1 <= int(agent_id) <= 255:
            raise ConfigError(f"agent_id must be a MAVLink system id 1..255, got {agent_id!r}")
        if setpoint_hz <= 2.0:
            raise ConfigError(f"setpoint_hz must exceed PX4's 2 Hz minimum, got {setpoint_hz!r}")
        self.agent_id = int(agent_id)
        # An onboard computer shares its vehicle's system id (MAVLink convention).
        self.source_system = self.agent_id if source_system is None else int(source_system)
        self.source_component = int(source_component)
        self._clock = clock
        self._signing_key = signing_key
        self._rx = new_codec(self.source_system, self.source_component, signing_key)
        self._tx = new_codec(self.source_system, self.source_component, signing_key)
        # Encoding and transmitting under one lock: signed frames must leave in the
        # order of their signing timestamps, or the receiver rejects the overtaken one
        # as a replay (the heartbeat thread and the control loop both send). RLock: a
        # fake transport may answer, and so send, from inside a transmit.
        self._tx_lock = threading.RLock()
        self._cond = threading.Condition(threading.RLock())
        self._heartbeat: Heartbeat | None = None
        self._heartbeats = 0
        self._local: LocalPosition | None = None
        self._last_heard: float | None = None  # link clock at the last valid vehicle message
        self._acks: dict[int, CommandAck] = {}
        self._ack_counts: Counter[int] = Counter()
        self._texts: deque[tuple[float, int, str]] = deque(maxlen=64)
        self._ready: bool | None = None  # SYS_STATUS's pre-arm check passed; None: unheard
        self._landed_state: int | None = None  # EXTENDED_SYS_STATE.landed_state
        self._home: HomePosition | None = None
        self.counters: Counter[str] = Counter()
        self.command_timeout_s = command_timeout_s
        self.command_retries = command_retries
        self.setpoint_period_s = 1.0 / setpoint_hz
        self.heartbeat_timeout_s = heartbeat_timeout_s
        self._boot = clock()

    # -- transport hooks ------------------------------------------------------------

    @abstractmethod
    def _transmit(self, packet: bytes) -> None:
        """Deliver one packed packet to the vehicle."""

    @abstractmethod
    def _wait_until(
        self,
        predicate: Callable[[], bool],
        timeout: float,
        keepalive: Callable[[], None] | None = None,
    ) -> bool:
        """Wait until predicate() (called with the state lock held) or timeout; call
        keepalive every setpoint period meanwhile. True if the predicate came true."""

    @abstractmethod
    def open(self) -> _LinkBase: ...

    @abstractmethod
    def close(self) -> None: ...

    def __enter__(self) -> _LinkBase:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- receiving --------------------------------------------------------------------

    def _ingest(self, data: bytes) -> bool:
        """Decode a datagram from the vehicle and update the state; True if it held a
        valid message from the vehicle's autopilot."""
        fast = read_frames(self._rx, data, _FAST_KINDS, _USED_MESSAGES)
        if fast is not None:  # hot frames that pass every check: no message objects
            frames, unused = fast
            from_vehicle = False
            with self._cond:
                if unused:
                    self.counters["not_used"] += unused
                now = self._clock()
                for frame in frames:
                    if frame.src_system != self.agent_id or frame.src_component != _AUTOPILOT:
                        self.counters["not_from_vehicle"] += 1
                        continue
                    from_vehicle = True
                    self._on_fields(frame.kind.msg_id, frame.src_system, frame.src_component,
                                    frame.fields, now)
                if from_vehicle:
                    self._last_heard = now
                self._cond.notify_all()
            return from_vehicle
        msgs, dropped = decode_datagram(self._rx, data, _USED_MESSAGES)
        from_vehicle = False
        with self._cond:
            if dropped:
                self.counters.update(dropped)
            now = self._clock()
            for msg in msgs:
                if (
                    msg.get_srcSystem() != self.agent_id
                    or msg.get_srcComponent() != _AUTOPILOT
                ):
                    self.counters["not_from_vehicle"] += 1
                    continue
                from_vehicle = True
                self._on_message(msg, now)
            if from_vehicle:
                self._last_heard = now
            self._cond.notify_all()
        return from_vehicle

    def _on_fields(self, msg_id: int, system: int, component: int, fields: tuple,
                   now: float) -> None:
        """One message of a `_FAST_KINDS` kind by its fields (declaration order), received
        at the link's clock `now`; called with the state lock held."""
        if msg_id == mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            time_boot_ms, x, y, z, vx, vy, vz = fields
            if (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)
                    and math.isfinite(vx) and math.isfinite(vy) and math.isfinite(vz)):
                self._local = LocalPosition(x, y, z, vx, vy, vz, time_boot_ms, now)
            else:
                self.counters["position_nonfinite"] += 1
        elif msg_id == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            mav_type, autopilot, base_mode, custom_mode, system_status, _ = fields
            self._heartbeat = Heartbeat(system, component, mav_type, autopilot, base_mode,
                                        custom_mode, system_status, now)
            self._heartbeats += 1
        elif msg_id == mavlink.MAVLINK_MSG_ID_SYS_STATUS:
            self._ready = bool(fields[2] & mavlink.MAV_SYS_STATUS_PREARM_CHECK)  # health
        elif msg_id == mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            self._landed_state = int(fields[1])  # landed_state

    def _on_message(self, msg: Any, now: float) -> None:
        """One decoded message received at the link's clock `now` (state lock held)."""
        msg_id = msg.get_msgId()
        kind = _FAST_KINDS.get(msg_id)
        if kind is not None:
            self._on_fields(msg_id, msg.get_srcSystem(), msg.get_srcComponent(),
                            kind.values(msg), now)
            return
        name = msg.get_type()
        if name == "COMMAND_ACK":
            # The vehicle copies every ack to every peer; take only those for us.
            target_system = getattr(msg, "target_system", 0)
            target_component = getattr(msg, "target_component", 0)
            if target_system not in (0, self.source_system) or target_component not in (
                0,
                self.source_component,
            ):
                return
            self._acks[msg.command] = CommandAck(msg.command, msg.result, now, self._heartbeats)
            self._ack_counts[msg.command] += 1
        elif name == "HOME_POSITION":
            values = (msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude * 1e-3,
                      msg.x, msg.y, msg.z)
            if all(math.isfinite(v) for v in values):
                self._home = HomePosition(*values, now)
            else:
                self.counters["home_nonfinite"] += 1
        elif name == "STATUSTEXT":
            text = msg.text
            if isinstance(text, bytes):
                text = text.decode("ascii", "replace")
            self._texts.append((now, msg.severity, str(text).rstrip("\x00")))

    # -- sending ----------------------------------------------------------------------

    def _send(self, msg: Any) -> None:
        with self._tx_lock:
            self._tx.send(msg)
            for packet in self._tx.file.take():
                self._transmit(packet)

    def _time_boot_ms(self) -> int:
        return int(max(self._clock() - self._boot, 0.0) * 1000.0) % (1 << 32)

    def send_velocity(self, vn: float, ve: float, yaw: float | None = None,
                      down: float | None = None) -> None:
        """One velocity setpoint, m/s north and east (yaw rad, optional). down: a local z
        to hold, m NED (the altitude flown while the velocity is), as PX4 flies each axis
        by what it is given; None: vertical velocity 0, no altitude held."""
        if not (_finite(vn) and _finite(ve) and (yaw is None or _finite(yaw))
                and (down is None or _finite(down))):
            raise ValueError(f"send_velocity: vn={vn!r} ve={ve!r} yaw={yaw!r} down={down!r} "
                             "must be finite")
        if down is None:
            mask = TYPE_MASK_VELOCITY if yaw is None else TYPE_MASK_VELOCITY_YAW
        else:
            mask = TYPE_MASK_VELOCITY_XY_POSITION_Z & ~(
                0 if yaw is None else mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE)
        # Packed as pymavlink would, without its message object: the control loop's path.
        with self._tx_lock:
            self._transmit(pack_velocity_setpoint(
                self._tx, self._time_boot_ms(), self.agent_id, mavlink.MAV_COMP_ID_AUTOPILOT1,
                mavlink.MAV_FRAME_LOCAL_NED, mask, float(vn), float(ve),
                0.0 if yaw is None else float(yaw), 0.0 if down is None else float(down)))

    def _command(
        self,
        what: str,
        command: int,
        params: tuple[float, ...],
        keepalive: Callable[[], None] | None = None,
    ) -> CommandAck:
        """COMMAND_LONG with retries (confirmation 0, 1, ...); return the final ack or raise."""
        p = tuple(float(x) for x in params) + (0.0,) * (7 - len(params))
        for attempt in range(self.command_retries):
            with self._cond:
                seen = self._ack_counts[command]

            def answered(seen: int = seen) -> bool:
                ack = self._acks.get(command)
                return (
                    self._ack_counts[command] > seen
                    and ack is not None
                    and ack.result != mavlink.MAV_RESULT_IN_PROGRESS
                )

            self._send(
                mavlink.MAVLink_command_long_message(
                    self.agent_id, mavlink.MAV_COMP_ID_AUTOPILOT1, command, attempt % 256, *p
                )
            )
            if self._wait_until(answered, self.command_timeout_s, keepalive):
                with self._cond:
                    return self._acks[command]
        raise LinkError(
            f"{what}: no COMMAND_ACK for {_command_name(command)} from vehicle {self.agent_id} "
            f"after {self.command_retries} tries of {self.command_timeout_s:g} s"
        )

    def _accepted(self, what: str, ack: CommandAck) -> None:
        if ack.result != mavlink.MAV_RESULT_ACCEPTED:
            raise LinkError(
                f"{what}: vehicle {self.agent_id} answered {_command_name(ack.command)} "
                f"with {ack.result_name}{self._recent_text_suffix()}"
            )

    def _recent_text_suffix(self) -> str:
        with self._cond:
            if not self._texts:
                return ""
            return f" (last status text: {self._texts[-1][2]!r})"

    def _confirm_heartbeat(
        self,
        what: str,
        ack: CommandAck,
        check: Callable[[Heartbeat], bool],
        expected: str,
        keepalive: Callable[[], None] | None = None,
    ) -> Heartbeat:
        """Wait for a heartbeat after `ack` that passes `check`; raise LinkError naming both."""

        def confirmed() -> bool:
            hb = self._heartbeat
            return self._heartbeats > ack.heartbeats_before and hb is not None and check(hb)

        if not self._wait_until(confirmed, self.heartbeat_timeout_s, keepalive):
            hb = self.latest_heartbeat()
            seen = "no heartbeat" if hb is None else f"mode {hb.mode}, armed={hb.armed}"
            raise LinkError(
                f"{what}: vehicle {self.agent_id} accepted {_command_name(ack.command)} but no "
                f"heartbeat within {self.heartbeat_timeout_s:g} s reported {expected} "
                f"(last: {seen})"
            )
        hb = self.latest_heartbeat()
        assert hb is not None
        return hb

    # -- the interface ---------------------------------------------------------------------

    def wait_heartbeat(self, timeout: float = 5.0,
                       stop: threading.Event | None = None) -> Heartbeat | None:
        """Wait for the vehicle's next heartbeat; raise LinkError if none comes in time.

        stop: looked at every STOP_POLL_S of the link's clock; once set, the wait ends
        and None is returned (a process told to stop does not wait out the timeout).
        """
        with self._cond:
            seen = self._heartbeats
        if stop is None:
            slices = [timeout]
        else:
            whole = int(timeout // STOP_POLL_S)
            slices = [STOP_POLL_S] * whole + [timeout - whole * STOP_POLL_S]
        for slice_s in slices:
            if stop is not None and stop.is_set():
                return None
            if self._wait_until(lambda: self._heartbeats > seen, slice_s):
                hb = self.latest_heartbeat()
                assert hb is not None
                return hb
        raise LinkError(
            f"wait_heartbeat: no heartbeat from vehicle {self.agent_id} within {timeout:g} s"
            f"{self._where()}"
        )

    def _where(self) -> str:
        return ""

    def arm(self) -> None:
        """Arm; check the ACK and that a following heartbeat has SAFETY_ARMED."""
        ack = self._command("arm", mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1.0, 0.0))
        self._accepted("arm", ack)
        self._confirm_heartbeat("arm", ack, lambda hb: hb.armed, "armed")

    def disarm(self, force: bool = False) -> None:
        """Disarm (force: param2 = 21196); check the ACK and the heartbeat."""
        ack = self._command(
            "disarm", mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (0.0, 21196.0 if force else 0.0)
        )
        self._accepted("disarm", ack)
        self._confirm_heartbeat("disarm", ack, lambda hb: not hb.armed, "disarmed")

    def _set_mode(
        self, what: str, mode: Px4Mode, keepalive: Callable[[], None] | None = None
    ) -> None:
        ack = self._command(
            what,
            mavlink.MAV_CMD_DO_SET_MODE,
            (float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(mode.main), float(mode.sub)),
            keepalive,
        )
        self._accepted(what, ack)
        self._confirm_heartbeat(
            what, ack, lambda hb: hb.px4_mode == mode, f"mode {mode.name}", keepalive
        )

    def set_offboard(self, prestream_s: float = 1.0, down: float | None = None) -> None:
        """Enter OFFBOARD as PX4 requires: stream zero-velocity setpoints for prestream_s
        (PX4 wants a live > 2 Hz stream; recent PX4 wants about 1 s of it), then
        MAV_CMD_DO_SET_MODE, checking the ACK and the next heartbeats' mode. Streaming
        continues throughout (holding local z = down, m NED, if given); afterwards the
        caller must keep sending setpoints."""
        if not (math.isfinite(prestream_s) and prestream_s >= 0.0):
            raise ValueError(f"set_offboard: prestream_s must be >= 0, got {prestream_s!r}")

        def keepalive() -> None:
            self.send_velocity(0.0, 0.0, down=down)

        keepalive()
        if prestream_s > 0.0:
            self._wait_until(lambda: False, prestream_s, keepalive)
        self._set_mode("set_offboard", PX4_OFFBOARD, keepalive)

    def hold(self) -> None:
        """Switch to AUTO.LOITER (hold position); check the ACK and the heartbeat."""
        self._set_mode("hold", PX4_AUTO_LOITER)

    def takeoff(self, altitude_amsl: float) -> None:
        """MAV_CMD_NAV_TAKEOFF to altitude_amsl, m above mean sea level (PX4's param7;
        latitude, longitude and yaw NaN: here, as it is). PX4 climbs in AUTO.TAKEOFF and
        then holds there (AUTO.LOITER). Checks the ACK and that a heartbeat reports one of
        the two; the climb itself is the caller's to watch."""
        if not math.isfinite(altitude_amsl):
            raise ValueError(f"takeoff: altitude_amsl must be finite, got {altitude_amsl!r}")
        nan = math.nan
        ack = self._command("takeoff", mavlink.MAV_CMD_NAV_TAKEOFF,
                            (nan, 0.0, 0.0, nan, nan, nan, float(altitude_amsl)))
        self._accepted("takeoff", ack)
        self._confirm_heartbeat("takeoff", ack, lambda hb: hb.px4_mode in (
            PX4_AUTO_TAKEOFF, PX4_AUTO_LOITER), "mode AUTO.TAKEOFF")

    def land(self) -> None:
        """MAV_CMD_NAV_LAND here (AUTO.LAND); checks the ACK and the heartbeat's mode."""
        nan = math.nan
        ack = self._command("land", mavlink.MAV_CMD_NAV_LAND,
                            (0.0, 0.0, 0.0, nan, nan, nan, nan))
        self._accepted("land", ack)
        self._confirm_heartbeat("land", ack, lambda hb: hb.px4_mode == PX4_AUTO_LAND
                                or not hb.armed, "mode AUTO.LAND")

    def return_to_launch(self) -> None:
        """MAV_CMD_NAV_RETURN_TO_LAUNCH (AUTO.RTL: home, then land there); checks the ACK
        and the heartbeat's mode."""
        ack = self._command("return to launch", mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, ())
        self._accepted("return to launch", ack)
        self._confirm_heartbeat("return to launch", ack, lambda hb: hb.px4_mode in (
            PX4_AUTO_RTL, PX4_AUTO_LAND) or not hb.armed, "mode AUTO.RTL")

    def request_message(self, message_id: int) -> None:
        """MAV_CMD_REQUEST_MESSAGE for one message (e.g. HOME_POSITION), not waited for:
        the message itself is the answer."""
        self._send(mavlink.MAVLink_command_long_message(
            self.agent_id, mavlink.MAV_COMP_ID_AUTOPILOT1, mavlink.MAV_CMD_REQUEST_MESSAGE,
            0, float(message_id), 0, 0, 0, 0, 0, 0))

    def wait_until(self, predicate: Callable[[], bool], timeout: float) -> bool:
        """Wait up to timeout (the link's waiting time: wall s over UDP, sim s in memory)
        for predicate() (called with the link's state lock held); True if it came true."""
        return self._wait_until(predicate, timeout)

    @property
    def ready(self) -> bool | None:
        """Whether the vehicle's last SYS_STATUS had the pre-arm check passed (PX4's
        "Ready for takeoff!"); None before the first SYS_STATUS."""
        with self._cond:
            return self._ready

    @property
    def landed_state(self) -> int | None:
        """EXTENDED_SYS_STATE.landed_state (MAV_LANDED_STATE_*), None before the first."""
        with self._cond:
            return self._landed_state

    @property
    def home(self) -> HomePosition | None:
        """The vehicle's last HOME_POSITION, None before the first."""
        with self._cond:
            return self._home

    def pump(self) -> None:
        """Take in what the vehicle has sent so far, in the caller's thread (a control loop
        calls it at the top of each tick). Links that deliver as messages arrive need
        nothing here."""
        return  # this base: messages are taken in as they arrive

    def latest_heartbeat(self) -> Heartbeat | None:
        with self._cond:
            return self._heartbeat

    def silence_s(self) -> float:
        """Seconds on the link's clock since the last valid message from the vehicle that
        the link reads (heartbeat, LOCAL_POSITION_NED, ack, status text); inf before the
        first."""
        with self._cond:
            heard = self._last_heard
        return math.inf if heard is None else max(self._clock() - heard, 0.0)

    def latest_position(self) -> PositionFix | None:
        """(north, east, stamp) from the last LOCAL_POSITION_NED, or None before the first."""
        with self._cond:
            lp = self._local
        return None if lp is None else PositionFix(lp.north, lp.east, lp.stamp)

    def latest_local_position(self) -> LocalPosition | None:
        with self._cond:
            return self._local

    def status_texts(self) -> list[tuple[float, int, str]]:
        """Recent STATUSTEXTs from the vehicle as (stamp, severity, text), oldest first."""
        with self._cond:
            return list(self._texts)

    @property
    def mode(self) -> str | None:
        hb = self.latest_heartbeat()
        return None if hb is None else hb.mode

    @property
    def armed(self) -> bool:
        hb = self.latest_heartbeat()
        return hb is not None and hb.armed


# --------------------------------------------------------------------------- UDP


class MavlinkVehicleLink(_LinkBase):
    """The vehicle over MAVLink 2 / UDP, PX4 SITL style.

    listen: 'HOST:PORT' to bind (default 0.0.0.0:14540 + instance; port 0 picks a
    free one, see `local_address`). vehicle: where to send; default None = learn it
    from the vehicle's own packets (as an offboard program on PX4 SITL does). A
    signing_key (32 bytes) signs every message sent and drops unsigned ones received,
    and pins the peer: the link then talks only to `vehicle` (default the SITL
    address 127.0.0.1:14580 + instance) and drops every datagram from another
    address (counted as 'wrong_source_address') before decoding it, so no packet,
    whatever system id it claims, moves where setpoints go.
    Source ids default to (agent id, MAV_COMP_ID_ONBOARD_COMPUTER = 191).
    """

    def __init__(
        self,
        agent_id: int,
        *,
        listen: str | tuple[str, int] | None = None,
        vehicle: str | tuple[str, int] | None = None,
        instance: int | None = None,
        port_base: int = DEFAULT_PORT_BASE,
        signing_key: bytes | None = None,
        source_system: int | None = None,
        source_component: int = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER,
        clock: Callable[[], float] = time.monotonic,
        command_timeout_s: float = 1.0,
        command_retries: int = 3,
        setpoint_hz: float = 20.0,
        heartbeat_timeout_s: float = 2.5,
        heartbeat_hz: float = 1.0,
    ) -> None:
        super().__init__(
            agent_id,
            source_system=source_system,
            source_component=source_component,
            signing_key=signing_key,
            clock=clock,
            command_timeout_s=command_timeout_s,
            command_retries=command_retries,
            setpoint_hz=setpoint_hz,
            heartbeat_timeout_s=heartbeat_timeout_s,
        )
        inst = self.agent_id - 1 if instance is None else int(instance)
        if listen is None:
            self._listen = ("0.0.0.0", px4_sitl_ports(inst, port_base)[0])
        else:
            self._listen = parse_udp_address(listen)
        if vehicle is None and signing_key is not None:
            vehicle = ("127.0.0.1", px4_sitl_ports(inst, port_base)[1])
        self._explicit_vehicle = None if vehicle is None else parse_udp_address(vehicle)
        self._pinned = signing_key is not None  # only the configured address is heard
        self._vehicle_addr: tuple[str, int] | None = None
        self._heartbeat_period = 1.0 / heartbeat_hz if heartbeat_hz > 0 else None
        self._sock: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._wake_r: socket.socket | None = None
        self._wake_w: socket.socket | None = None
        self._local_address: tuple[str, int] | None = None
        # Monotonic s of the caller's latest pump(); None: the reader reads the socket.
        self._pumped_at: float | None = None
        self._drain_lock = threading.Lock()  # one drainer at a time keeps arrival order

    def _where(self) -> str:
        return f" (listening on {self._local_address or self._listen})"

    @property
    def local_address(self) -> tuple[str, int] | None:
        """The bound (host, port) once open."""
        return self._local_address

    @property
    def vehicle_address(self) -> tuple[str, int] | None:
        with self._cond:
            return self._vehicle_addr

    def open(self) -> MavlinkVehicleLink:
        if self._sock is not None:
            return self
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            host, port = self._listen
            sock.bind((_resolve(host), port))
            if self._explicit_vehicle is not None:
                self._vehicle_addr = (
                    _resolve(self._explicit_vehicle[0]),
                    self._explicit_vehicle[1],
                )
        except (OSError, LinkError) as err:
            sock.close()
            detail = err.strerror if isinstance(err, OSError) and err.strerror else err
            raise LinkError(
                f"vehicle link {self.agent_id}: cannot open udp {self._listen[0]}:"
                f"{self._listen[1]}: {detail}"
            ) from None
        sock.setblocking(False)
        self._sock = sock
        self._local_address = sock.getsockname()
        # close() wakes the reader through this pair, so the reader can wait on its
        # socket until its next heartbeat is due rather than wake every 50 ms to look.
        self._wake_r, self._wake_w = socket.socketpair()
        self._stop.clear()
        self._thread = threading.Thread(
            target=self._reader, name=f"mavlink-link-{self.agent_id}", daemon=True
        )
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._wake_w is not None:
            try:
                self._wake_w.send(b"x")
            except OSError:
                pass
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        if self._sock is not None:
            self._sock.close()
            self._sock = None
        for end in (self._wake_r, self._wake_w):
            if end is not None:
                end.close()
        self._wake_r = self._wake_w = None

    def _transmit(self, packet: bytes) -> None:
        sock = self._sock
        if sock is None:
            raise LinkError(f"vehicle link {self.agent_id} is not open")
        with self._cond:
            addr = self._vehicle_addr
        if addr is None:
            raise LinkError(
                f"vehicle link {self.agent_id}: vehicle address unknown; wait_heartbeat() first "
                "or pass vehicle='HOST:PORT'"
            )
        try:
            sock.sendto(packet, addr)
        except OSError as err:
            raise LinkError(f"vehicle link {self.agent_id}: send to {addr} failed: {err}") from None

    def pump(self) -> None:
        """Read every datagram queued on the socket now, in the caller's thread.

        A control loop calls this at the top of each tick: the position it then reads is
        as fresh as the socket holds, and the reader thread, seeing the socket pumped,
        stops waking for each telemetry datagram (30-50 a second from a PX4-like vehicle,
        each a wake-up of the process) and wakes only for its own heartbeat. If pumping
        stops for `_PUMP_GRACE_S` (the loop stalled, or it waits for an ack in
        `_wait_until`, which hands back at once), the reader reads the socket again.
        """
        sock = self._sock
        if sock is None:
            raise LinkError(f"vehicle link {self.agent_id} is not open")
        self._pumped_at = time.monotonic()
        self._drain_locked(sock)

    def _unpump(self) -> None:
        """Give the socket back to the reader thread at once (before a blocking wait)."""
        if self._pumped_at is None:
            return
        self._pumped_at = None
        if self._wake_w is not None:
            try:
                self._wake_w.send(b"p")
            except OSError:
                pass

    def _reader(self) -> None:
        sock, wake = self._sock, self._wake_r
        assert sock is not None and wake is not None
        next_heartbeat = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            wait = (_READER_MAX_WAIT_S if self._heartbeat_period is None else
                    min(_READER_MAX_WAIT_S, max(0.0, next_heartbeat - now)))
            pumped_at = self._pumped_at
            watched = [sock, wake]
            if pumped_at is not None and now - pumped_at < _PUMP_GRACE_S:
                watched = [wake]  # the control loop reads the socket
                wait = min(wait, pumped_at + _PUMP_GRACE_S - now)
            try:
                readable, _, _ = select.select(watched, [], [], wait)
            except (OSError, ValueError):  # socket closed under us
                return
            if wake in readable:
                try:
                    wake.recv(64)  # close() or _unpump(): look again at once
                except OSError:
                    return
            if sock in readable:
                self._drain_locked(sock)
            if self._heartbeat_period is not None and time.monotonic() >= next_heartbeat:
                next_heartbeat = time.monotonic() + self._heartbeat_period
                self._send_own_heartbeat()

    def _drain_locked(self, sock: socket.socket) -> None:
        with self._drain_lock:
            self._drain(sock)

    def _drain(self, sock: socket.socket) -> None:
        for _ in range(256):
            try:
                data, addr = sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # ICMP port-unreachable echoes, or closed
                with self._cond:
                    self.counters["receive_errors"] += 1
                continue
            if self._pinned and addr != self._vehicle_addr:
                with self._cond:
                    self.counters["wrong_source_address"] += 1
                continue
            if self._ingest(data) and self._explicit_vehicle is None:
                with self._cond:
                    self._vehicle_addr = addr

    def _send_own_heartbeat(self) -> None:
        # Companion computers announce themselves; PX4 uses it for data-link loss.
        with self._cond:
            if self._vehicle_addr is None:
                return
        try:
            self._send(
                mavlink.MAVLink_heartbeat_message(
                    mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                    mavlink.MAV_AUTOPILOT_INVALID,
                    0,
                    0,
                    mavlink.MAV_STATE_ACTIVE,
                    3,
                )
            )
        except LinkError:
            with self._cond:
                self.counters["send_errors"] += 1

    def _wait_until(
        self,
        predicate: Callable[[], bool],
        timeout: float,
        keepalive: Callable[[], None] | None = None,
    ) -> bool:
        self._unpump()  # the reader hears the answer while this thread waits for it
        deadline = time.monotonic() + timeout
        next_keepalive = time.monotonic() + self.setpoint_period_s
        while True:
            with self._cond:
                if predicate():
                    return True
                now = time.monotonic()
                if now >= deadline:
                    return False
                wake = deadline if keepalive is None else min(deadline, next_keepalive)
                # a predicate on time (silence_s) comes true with no message to wake us
                self._cond.wait(min(max(wake - now, 0.0), _PREDICATE_RECHECK_S))
            if keepalive is not None and time.monotonic() >= next_keepalive:
                next_keepalive += self.setpoint_period_s
                keepalive()


#: Wall s between two checks of a waited predicate when no message arrives.
_PREDICATE_RECHECK_S = 0.25
_READER_MAX_WAIT_S = 1.0  # the reader's longest select (close() wakes it at once)
#: Wall s after the last pump() for which the reader leaves the socket to the pumping
#: loop (several control periods, so a late tick does not hand it back).
_PUMP_GRACE_S = 0.25


def _resolve(host: str) -> str:
    try:
        return socket.getaddrinfo(host, None, socket.AF_INET, socket.SOCK_DGRAM)[0][4][0]
    except socket.gaierror as err:
        raise LinkError(f"cannot resolve host {host!r}: {err}") from None




__all__ = [
    "LANDED_STATE_NAMES",
    "CommandAck",
    "Heartbeat",
    "HomePosition",
    "LocalPosition",
    "MavlinkVehicleLink",
    "PositionFix",
    "VehicleLink",
]
