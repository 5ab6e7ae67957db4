"""The vehicle's flight envelope, and a fuzz of its receive path (Hypothesis, no sockets).

Every message type the vehicle handles is generated with arbitrary field values
(NaN, inf, 3.4e38, every integer of the field's type), encoded with the project's
codec and fed to `VehicleEndpoint.receive`, as random byte strings are: no
exception may escape, the state stays finite and every reply encodes.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink
from vehicle_aloft import airborne as _airborne

from swarm.core.config import DynamicsConfig
from swarm.mavlink.codec import new_codec
from swarm.mavlink.px4 import PX4_OFFBOARD
from swarm.mavlink.vehicle import (
    _HANDLERS,
    PARAMETERS,
    VehicleConfig,
    VehicleEndpoint,
    clamp_xy_velocity,
)

STILL = DynamicsConfig(drift="zero", disturbance="zero")
SYSID = 1
FUZZ = settings(max_examples=120, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])

# --------------------------------------------------------------------------- helpers


def _packet(msg) -> bytes:
    mav = new_codec(255, 190)
    mav.send(msg)
    return mav.file.take()[0]


def _packet_or_nothing(msg) -> bytes:
    try:
        return _packet(msg)
    except (ValueError, TypeError, OverflowError, mavlink.MAVError):
        return b""


def _decode(packets: list[bytes]) -> list:
    mav = new_codec(255, 190)
    return [m for p in packets for m in (mav.parse_buffer(p) or [])]


def _command(command: int, *params: float):
    p = [float(x) for x in params] + [0.0] * (7 - len(params))
    return mavlink.MAVLink_command_long_message(SYSID, 1, command, 0, *p)


def _setpoint(vn: float, ve: float, mask: int = 3527):
    return mavlink.MAVLink_set_position_target_local_ned_message(
        0, SYSID, 1, mavlink.MAV_FRAME_LOCAL_NED, mask, 0, 0, 0, vn, ve, 0, 0, 0, 0, 0, 0
    )


def _flying(**overrides) -> tuple[VehicleEndpoint, float]:
    """An endpoint armed in OFFBOARD at sim time 0.1 (setpoints streaming)."""
    ep = VehicleEndpoint(VehicleConfig(dynamics=STILL, ready_after_s=0.0, **overrides), 0.0)
    ep.receive(_packet(_command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)), 0.0)
    _airborne(ep.model)
    ep.receive(_packet(_setpoint(0.0, 0.0)), 0.05)
    ep.receive(_packet(_command(mavlink.MAV_CMD_DO_SET_MODE, 1, PX4_OFFBOARD.main,
                                PX4_OFFBOARD.sub)), 0.1)
    assert ep.model.armed and ep.model.mode == PX4_OFFBOARD
    return ep, 0.1


def _params(replies: list[bytes]) -> dict[str, tuple[float, int, int, int]]:
    out = {}
    for m in _decode(replies):
        if m.get_type() == "PARAM_VALUE":
            name = m.param_id.rstrip("\x00") if isinstance(m.param_id, str) else m.param_id
            out[name] = (m.param_value, m.param_type, m.param_count, m.param_index)
    return out


# --------------------------------------------------------------------------- the envelope


def test_clamp_keeps_direction():
    assert clamp_xy_velocity(3.0, 4.0, 10.0) == (3.0, 4.0, False)
    vn, ve, clamped = clamp_xy_velocity(30.0, 40.0, 10.0)
    assert clamped and (vn, ve) == (pytest.approx(6.0), pytest.approx(8.0))


def test_params_read_by_name_index_and_list():
    ep = VehicleEndpoint(VehicleConfig(dynamics=STILL, ready_after_s=0.0), 0.0)
    listed = _params(ep.receive(_packet(mavlink.MAVLink_param_request_list_message(SYSID, 1)),
                                0.0).replies)
    n = len(PARAMETERS)
    assert list(listed) == [p.name for p in PARAMETERS]
    assert listed["COM_OF_LOSS_T"] == (1.0, mavlink.MAV_PARAM_TYPE_REAL32, n, 0)
    assert listed["MPC_XY_VEL_MAX"] == (12.0, mavlink.MAV_PARAM_TYPE_REAL32, n, 1)
    assert listed["MPC_ACC_HOR"] == (0.0, mavlink.MAV_PARAM_TYPE_REAL32, n, 2)  # 0: none
    # PX4's defaults, measured on PX4 SITL; INT32 sent bytewise, as PX4 does (0 is 0.0).
    assert listed["COM_OBL_RC_ACT"][:2] == (0.0, mavlink.MAV_PARAM_TYPE_INT32)
    for name, value in (("MPC_Z_VEL_MAX_UP", 3.0), ("MPC_Z_VEL_MAX_DN", 1.5),
                        ("MPC_TKO_SPEED", 1.5), ("MPC_LAND_SPEED", 0.7),
                        ("MIS_TAKEOFF_ALT", 2.5), ("RTL_RETURN_ALT", 30.0),
                        ("RTL_DESCEND_ALT", 10.0), ("COM_DISARM_LAND", 2.0),
                        ("COM_DISARM_PRFLT", 10.0)):
        assert listed[name][:2] == (pytest.approx(value), mavlink.MAV_PARAM_TYPE_REAL32), name
    by_name = mavlink.MAVLink_param_request_read_message(SYSID, 1, b"MPC_XY_VEL_MAX", -1)
    assert list(_params(ep.receive(_packet(by_name), 0.0).replies)) == ["MPC_XY_VEL_MAX"]
    by_index = mavlink.MAVLink_param_request_read_message(SYSID, 1, b"", 2)
    assert list(_params(ep.receive(_packet(by_index), 0.0).replies)) == ["MPC_ACC_HOR"]
    unknown = mavlink.MAVLink_param_request_read_message(SYSID, 1, b"NO_SUCH", -1)
    assert ep.receive(_packet(unknown), 0.0).replies == []
    assert ep.counters["param_unknown"] == 1
    limited = VehicleEndpoint(
        VehicleConfig(dynamics=STILL, ready_after_s=0.0, max_xy_accel=3.0), 0.0)
    assert _params(limited.receive(_packet(by_index), 0.0).replies)["MPC_ACC_HOR"][0] == 3.0


def test_param_set_accepts_sane_values_only():
    ep = VehicleEndpoint(VehicleConfig(dynamics=STILL, ready_after_s=0.0), 0.0)
    for value, expected in ((5.0, 5.0), (math.nan, 5.0), (-1.0, 5.0), (3.4e38, 5.0)):
        msg = mavlink.MAVLink_param_set_message(SYSID, 1, b"MPC_XY_VEL_MAX", value,
                                                mavlink.MAV_PARAM_TYPE_REAL32)
        assert _params(ep.receive(_packet(msg), 0.0).replies)["MPC_XY_VEL_MAX"][0] == expected
    assert ep.counters["param_rejected"] == 3


def test_fast_setpoints_are_clamped_to_mpc_xy_vel_max():
    ep, t = _flying()
    ep.receive(_packet(_setpoint(30.0, 40.0)), t)
    assert ep.counters["setpoint_clamped"] == 1
    assert np.allclose(ep.model.velocity_setpoint, [[7.2, 9.6]])
    ep.tick(t + 1.0)
    assert np.linalg.norm(ep.model.ground_velocity) == pytest.approx(12.0)


def test_mpc_acc_hor_limits_the_acceleration():
    ep, t = _flying(max_xy_accel=2.0)
    ep.receive(_packet(_setpoint(10.0, 0.0)), t)
    ep.tick(t + 1.0)
    assert ep.model.velocity[0, 0] == pytest.approx(2.0, abs=0.02)


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf, 3.4e38, -3.4e38, 1e4])
def test_absurd_setpoints_are_rejected_and_telemetry_still_packs(value):
    ep, t = _flying()
    ep.receive(_packet(_setpoint(value, 0.0)), t)
    assert ep.counters["setpoint_nonfinite"] + ep.counters["setpoint_absurd"] == 1
    packets = ep.tick(t + 2.0)
    assert ep.counters["encode_errors"] == 0 and ep.counters["handler_errors"] == 0
    assert any(m.get_type() == "LOCAL_POSITION_NED" for m in _decode(packets))
    assert np.all(np.isfinite(ep.model.position))


def test_telemetry_of_a_far_away_vehicle_packs():
    ep, t = _flying(start=(1e39, -1e39))
    packets = ep.tick(t + 0.5)
    assert ep.counters["encode_errors"] == 0
    assert any(m.get_type() == "LOCAL_POSITION_NED" for m in _decode(packets))


@pytest.mark.parametrize(
    ("interval_us", "expected_s"),
    [(1, 0.02), (10_000, 0.02), (100_000, 0.1), (-1, None)],
)
def test_set_message_interval_has_a_50_hz_floor(interval_us, expected_s):
    ep = VehicleEndpoint(VehicleConfig(dynamics=STILL, ready_after_s=0.0), 0.0)
    msg_id = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
    ep.receive(_packet(_command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, interval_us)), 0.0)
    assert ep.model.intervals[msg_id] == (None if expected_s is None
                                          else pytest.approx(expected_s))
    ep.receive(_packet(_command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 0)), 0.0)
    assert ep.model.intervals[msg_id] == pytest.approx(1 / 30)  # 0: back to the default
    ep.receive(_packet(_command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, -2)), 0.0)
    assert ep.counters["ack_mav_result_denied"] == 1


# --------------------------------------------------------------------------- the fuzz

_INT_RANGES = {
    "uint8_t": (0, 2**8 - 1),
    "int8_t": (-(2**7), 2**7 - 1),
    "uint16_t": (0, 2**16 - 1),
    "int16_t": (-(2**15), 2**15 - 1),
    "uint32_t": (0, 2**32 - 1),
    "int32_t": (-(2**31), 2**31 - 1),
}
_NASTY_FLOATS = [math.nan, math.inf, -math.inf, 3.4e38, -3.4e38, 1e30, -1e-45, 0.0, -0.0,
                 1.0, -1.0, 12.5, 1e4, 2**31, 21196.0]
_MEANINGFUL = {
    "target_system": [0, SYSID, 2, 255],
    "target_component": [0, 1, 190],
    "command": [400, 176, 511, 512, 510, 520, 0, 65535],
    "coordinate_frame": [1, 7, 8, 9, 0, 255],
    "type_mask": [3527, 2503, 1479, 0, 65535],
    "param_index": [-1, 0, 1, 2, 3, -32768, 32767],
    "param1": [0.0, 1.0, 32.0, 148.0, 30.0, 245.0, 33.0, 242.0],
    "param2": [0.0, 1.0, 21196.0, 6.0, -1.0, 20_000.0, 1e9],
    "param3": [0.0, 3.0],
    "custom_mode": [6 << 16, 3 << 16, (4 << 16) | (3 << 24), 0],
}
_PARAM_IDS = [b"COM_OF_LOSS_T", b"MPC_XY_VEL_MAX", b"MPC_ACC_HOR", b"", b"\xff" * 16]


def _field_strategy(name: str, kind: str) -> st.SearchStrategy:
    if kind == "char":
        return st.one_of(st.sampled_from(_PARAM_IDS), st.binary(max_size=16))
    if kind == "float":
        wide = st.one_of(st.sampled_from(_NASTY_FLOATS), st.floats(width=32))
        return st.one_of(st.sampled_from(_MEANINGFUL[name]), wide) if name in _MEANINGFUL else wide
    lo, hi = _INT_RANGES[kind]
    ints = st.integers(lo, hi)
    return st.one_of(st.sampled_from(_MEANINGFUL[name]), ints) if name in _MEANINGFUL else ints


def _message_strategy(msg_name: str) -> st.SearchStrategy:
    cls = mavlink.mavlink_map[getattr(mavlink, f"MAVLINK_MSG_ID_{msg_name}")]
    fields = [_field_strategy(n, k) for n, k in zip(cls.fieldnames, cls.fieldtypes, strict=True)]
    return st.tuples(*fields).map(lambda values: cls(*values))


ACCEPTED = sorted(_HANDLERS)
messages = st.one_of(*(_message_strategy(name) for name in ACCEPTED))


def _check_sane(ep: VehicleEndpoint, replies: list[bytes]) -> None:
    model = ep.model
    for value in (*model.position.ravel(), *model.velocity.ravel(),
                  *model.ground_velocity.ravel(), *model.velocity_setpoint.ravel(),
                  model.yaw, model.yaw_rate, model.offboard_loss_timeout_s,
                  model.max_xy_velocity, model.z, model.vz):
        assert math.isfinite(value)
    assert model.z <= 0.0  # never below the ground
    assert np.linalg.norm(model.velocity_setpoint) <= model.max_xy_velocity + 1e-9
    assert ep.counters["handler_errors"] == 0 and ep.counters["encode_errors"] == 0
    _decode(replies)  # every reply decodes


def test_every_accepted_type_is_fuzzed():
    assert {"SET_POSITION_TARGET_LOCAL_NED", "COMMAND_LONG", "COMMAND_INT", "SET_MODE",
            "PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET", "HEARTBEAT"} <= set(ACCEPTED)


@FUZZ
@given(st.lists(messages, min_size=1, max_size=12), st.floats(0.0, 3.0))
def test_arbitrary_messages_never_break_the_vehicle(msgs, gap_s):
    ep, t = _flying()
    for i, msg in enumerate(msgs):
        try:
            data = _packet(msg)
        except (ValueError, TypeError, OverflowError, mavlink.MAVError):
            continue  # pymavlink itself cannot encode it: nothing to send
        inbound = ep.receive(data, t + 0.01 * i)
        _check_sane(ep, inbound.replies)
    _check_sane(ep, ep.tick(t + 0.01 * len(msgs) + gap_s))


@FUZZ
@given(st.lists(st.one_of(st.binary(max_size=300), messages.map(_packet_or_nothing)), max_size=8),
       st.data())
def test_random_and_mutated_bytes_never_break_the_vehicle(chunks, data):
    ep, t = _flying()
    for chunk in chunks:
        raw = bytearray(chunk)
        if raw and data.draw(st.booleans()):
            raw[data.draw(st.integers(0, len(raw) - 1))] ^= data.draw(st.integers(1, 255))
        _check_sane(ep, ep.receive(bytes(raw), t).replies)
    _check_sane(ep, ep.tick(t + 1.0))
