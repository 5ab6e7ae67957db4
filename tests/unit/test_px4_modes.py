"""PX4 conventions of the simulated vehicle and the link, without sockets.

The vehicle's logic (`swarm.mavlink.vehicle.VehicleModel`) takes decoded pymavlink
messages and sim time and returns the messages it would send, so every PX4 rule
is checked here by feeding it messages directly.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydantic import ValidationError
from pymavlink.dialects.v20 import common as mavlink

from agents.vehicle import config_from_args, main
from swarm.core.config import DynamicsConfig
from swarm.core.errors import ConfigError, LinkError
from swarm.mavlink.codec import new_codec
from swarm.mavlink.fake import InMemoryVehicleLink
from swarm.mavlink.link import MavlinkVehicleLink, VehicleLink
from swarm.mavlink.px4 import (
    PX4_AUTO_LOITER,
    PX4_AUTO_RTL,
    PX4_OFFBOARD,
    PX4_POSCTL,
    TYPE_MASK_VELOCITY,
    TYPE_MASK_VELOCITY_YAW,
    TYPE_MASK_VELOCITY_YAW_RATE,
    Px4Mode,
    decode_px4_custom_mode,
    encode_px4_custom_mode,
    parse_udp_address,
    px4_mode_name,
    px4_sitl_ports,
)
from swarm.mavlink.vehicle import (
    ALT_ACCEPT_M,
    CAPABILITIES,
    VehicleConfig,
    VehicleEndpoint,
    VehicleModel,
    base_mode_flags,
    setpoint_axes,
)

GCS = (255, 190)  # (system, component) of the sender in these tests
STILL = DynamicsConfig(drift="zero", disturbance="zero")
KEY = bytes(range(32))


# --------------------------------------------------------------------------- helpers


def make_model(t0: float = 0.0, **kw) -> VehicleModel:
    """A vehicle ready to arm at once (readiness has tests of its own, test_vehicle_flight)."""
    kw.setdefault("dynamics", STILL)
    kw.setdefault("ready_after_s", 0.0)
    return VehicleModel(VehicleConfig(agent_id=1, **kw), t0)


def airborne(model: VehicleModel, altitude: float = 5.0) -> None:
    """Put an armed vehicle in the air at altitude m, as if it had taken off (the take-off
    itself is tested in test_vehicle_flight; these tests are about the protocol aloft)."""
    model.z = -altitude
    model.touchdown_t = math.nan  # off the ground
    model.landed = False
    model._took_off = True


def command(cmd: int, *params: float, target: int = 1) -> object:
    p = list(params) + [0.0] * (7 - len(params))
    return mavlink.MAVLink_command_long_message(target, 1, cmd, 0, *p)


def setpoint(
    vn: float,
    ve: float,
    *,
    mask: int = TYPE_MASK_VELOCITY,
    frame: int = 1,
    target: int = 1,
    yaw: float = 0.0,
) -> object:
    return mavlink.MAVLink_set_position_target_local_ned_message(
        0, target, 1, frame, mask, 0.0, 0.0, 0.0, vn, ve, 0.0, 0.0, 0.0, 0.0, yaw, 0.0
    )


def of_type(msgs: list, kind: str) -> list:
    return [m for m in msgs if m.get_type() == kind]


def text_of(msg) -> str:
    text = msg.text
    return text.decode("ascii") if isinstance(text, bytes) else str(text)


def ack_of(msgs: list, cmd: int):
    acks = [m for m in of_type(msgs, "COMMAND_ACK") if m.command == cmd]
    assert len(acks) == 1, msgs
    return acks[0]


def set_mode_cmd(mode: Px4Mode) -> object:
    return command(mavlink.MAV_CMD_DO_SET_MODE, 1, mode.main, mode.sub)


def arm(model: VehicleModel, now: float) -> list:
    return model.handle(command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1), now, GCS)


def fly_offboard(model: VehicleModel, now: float) -> float:
    """Arm, be in the air, stream one setpoint, enter OFFBOARD; return the time reached."""
    arm(model, now)
    airborne(model)
    model.handle(setpoint(0.0, 0.0), now, GCS)
    out = model.handle(set_mode_cmd(PX4_OFFBOARD), now, GCS)
    assert ack_of(out, mavlink.MAV_CMD_DO_SET_MODE).result == mavlink.MAV_RESULT_ACCEPTED
    return now


# --------------------------------------------------------------------------- custom_mode


def test_custom_mode_is_main_shifted_16_sub_shifted_24():
    assert encode_px4_custom_mode(6) == 6 << 16 == 393216
    assert encode_px4_custom_mode(4, 3) == (4 << 16) | (3 << 24) == 50593792
    assert encode_px4_custom_mode(3, 0) == 196608
    assert PX4_OFFBOARD.custom_mode == 393216
    assert PX4_AUTO_LOITER.custom_mode == 50593792


def test_custom_mode_round_trips_and_ignores_reserved_bits():
    for main_mode in range(256):
        for sub in (0, 1, 3, 255):
            cm = encode_px4_custom_mode(main_mode, sub)
            assert decode_px4_custom_mode(cm) == (main_mode, sub)
            assert decode_px4_custom_mode(cm | 0xBEEF) == (main_mode, sub)
    assert Px4Mode.from_custom_mode(50593792) == PX4_AUTO_LOITER


def test_custom_mode_rejects_values_that_are_not_bytes():
    with pytest.raises(ValueError, match="main=256"):
        encode_px4_custom_mode(256, 0)
    with pytest.raises(ValueError, match="sub=-1"):
        encode_px4_custom_mode(4, -1)


def test_mode_names_follow_px4():
    assert px4_mode_name(6) == "OFFBOARD"
    assert px4_mode_name(4, 3) == "AUTO.LOITER"
    assert px4_mode_name(3) == "POSCTL"
    assert px4_mode_name(4, 99).startswith("UNKNOWN")
    assert px4_mode_name(42).startswith("UNKNOWN")


# QGroundControl's names of pymavlink's px4_map modes: AUTO sub modes say they are AUTO.
QGC_NAMES = {
    "MANUAL": "MANUAL",
    "STABILIZED": "STABILIZED",
    "ACRO": "ACRO",
    "RATTITUDE": "RATTITUDE",
    "ALTCTL": "ALTCTL",
    "POSCTL": "POSCTL",
    "OFFBOARD": "OFFBOARD",
    "LOITER": "AUTO.LOITER",
    "MISSION": "AUTO.MISSION",
    "RTL": "AUTO.RTL",
    "LAND": "AUTO.LAND",
    "RTGS": "AUTO.RTGS",
    "FOLLOWME": "AUTO.FOLLOWME",
    "TAKEOFF": "AUTO.TAKEOFF",
}


def test_every_pymavlink_px4_mode_round_trips_through_our_encoding():
    from pymavlink import mavutil

    assert set(mavutil.px4_map) <= set(QGC_NAMES), "pymavlink has a PX4 mode this test lacks"
    for name, (base_mode, main_mode, sub) in mavutil.px4_map.items():
        custom_mode = encode_px4_custom_mode(main_mode, sub)
        assert mavutil.interpret_px4_mode(base_mode, custom_mode) == name, name
        assert decode_px4_custom_mode(custom_mode) == (main_mode, sub), name
        assert px4_mode_name(main_mode, sub) == QGC_NAMES[name], name
        assert Px4Mode(main_mode, sub).name == QGC_NAMES[name], name


def test_our_modes_and_base_mode_flags_match_pymavlink_px4_map():
    from pymavlink import mavutil

    for name, mode in (
        ("OFFBOARD", PX4_OFFBOARD),
        ("LOITER", PX4_AUTO_LOITER),
        ("POSCTL", PX4_POSCTL),
    ):
        base_mode, main_mode, sub = mavutil.px4_map[name]
        assert (mode.main, mode.sub) == (main_mode, sub), name
        # px4_map's base_mode is what PX4 reports disarmed in that mode, but for OFFBOARD,
        # where PX4 SITL reports CUSTOM_MODE | STABILIZE (17), not AUTO and GUIDED (29).
        expected = 17 if name == "OFFBOARD" else base_mode
        assert base_mode_flags(mode, False) == expected, name
    assert base_mode_flags(PX4_OFFBOARD, True) == 145  # measured, armed
    assert base_mode_flags(PX4_AUTO_LOITER, True) == 157


def test_vehicle_heartbeats_read_as_their_mode_to_pymavlink():
    from pymavlink import mavutil

    def as_pymavlink_sees_it(msgs: list) -> object:
        # Through the wire format, decoded by a plain pymavlink parser (not our codec).
        data = _packet(of_type(msgs, "HEARTBEAT")[-1], src=(1, 1))
        (hb,) = mavlink.MAVLink(None).parse_buffer(data)
        assert hb.get_type() == "HEARTBEAT" and hb.autopilot == mavlink.MAV_AUTOPILOT_PX4
        name = mavutil.interpret_px4_mode(hb.base_mode, hb.custom_mode)
        assert mavutil.mode_string_v10(hb) == name  # what mavlink_connection.flightmode says
        return name

    model = make_model()
    assert as_pymavlink_sees_it(model.tick(0.0)) == "LOITER"  # PX4 boots in AUTO.LOITER
    arm(model, 0.1)
    airborne(model)
    model.handle(setpoint(0.0, 0.0), 0.1, GCS)
    out = model.handle(set_mode_cmd(PX4_OFFBOARD), 0.2, GCS)
    assert as_pymavlink_sees_it(out) == "OFFBOARD"
    model.handle(setpoint(0.0, 0.0), 0.9, GCS)
    out = model.tick(1.2)  # the periodic heartbeat, still streaming
    assert model.mode == PX4_OFFBOARD
    assert as_pymavlink_sees_it(out) == "OFFBOARD"
    assert as_pymavlink_sees_it(model.tick(3.0)) == "RTL"  # setpoint loss: PX4's failsafe


# --------------------------------------------------------------------------- type_mask


@pytest.mark.parametrize(
    ("mask", "axes"),
    [
        # (position xy, velocity xy, position z, velocity z), as PX4's offboard reads them
        (3527, (False, True, False, True)),  # velocity
        (2503, (False, True, False, True)),  # ... with yaw
        (1479, (False, True, False, True)),  # ... with yaw rate
        (3527 | mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE, (False, True, False, False)),
        (3527 & ~mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE, (False, True, False, True)),
        (3555, (False, True, True, False)),  # velocity north and east, altitude
        (3576, (True, False, True, False)),  # position
        (0, (True, True, True, True)),  # position with velocity feed-forward
    ],
)
def test_type_masks_give_each_axis_a_position_or_a_velocity(mask, axes):
    assert setpoint_axes(mask) == axes


@pytest.mark.parametrize(
    "mask",
    [
        3527 | mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE,  # vy alone, no x or y
        3527 | mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE,
        1 | 2 | 8 | 16,  # neither x, y nor vx, vy
    ],
)
def test_masks_without_a_horizontal_position_or_velocity_are_refused(mask):
    assert setpoint_axes(mask) is None


def test_link_type_mask_constants_are_the_documented_values():
    assert (TYPE_MASK_VELOCITY, TYPE_MASK_VELOCITY_YAW, TYPE_MASK_VELOCITY_YAW_RATE) == (
        3527,
        2503,
        1479,
    )
    assert TYPE_MASK_VELOCITY & mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE
    assert not TYPE_MASK_VELOCITY_YAW & mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE
    assert not TYPE_MASK_VELOCITY_YAW_RATE & mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE


# --------------------------------------------------------------------------- ports, config


def test_px4_sitl_port_convention():
    assert px4_sitl_ports(0) == (14540, 14580)
    assert px4_sitl_ports(3) == (14543, 14583)
    cfg = VehicleConfig(agent_id=2)
    assert cfg.listen_address() == ("0.0.0.0", 14581)
    assert cfg.target_address() == ("127.0.0.1", 14541)
    cfg = VehicleConfig(agent_id=2, instance=5, port_base=20000)
    assert cfg.listen_address()[1] == 20045 and cfg.target_address()[1] == 20005
    with pytest.raises(ConfigError, match="outside 1..65535"):
        px4_sitl_ports(10, 65530)


def test_udp_addresses_are_validated():
    assert parse_udp_address("127.0.0.1:14540") == ("127.0.0.1", 14540)
    assert parse_udp_address(("localhost", 0)) == ("localhost", 0)
    for bad in ("14540", "host:port", ":14540", "h:70000"):
        with pytest.raises(ConfigError):
            parse_udp_address(bad)
    with pytest.raises(ValidationError, match="port 0"):
        VehicleConfig(target="127.0.0.1:0")


def test_config_is_frozen_and_forbids_unknown_fields():
    with pytest.raises(ValidationError, match="altitud"):
        VehicleConfig(altitud=5.0)
    cfg = VehicleConfig()
    with pytest.raises(ValidationError):
        cfg.agent_id = 3  # type: ignore[misc]
    with pytest.raises(ValidationError, match="64 hex"):
        VehicleConfig(signing_key="abcd")
    assert KEY.hex() not in repr(VehicleConfig(signing_key=KEY.hex()))


def test_bad_arguments_exit_2_with_a_message(capsys):
    assert main(["--id", "0"]) == 2
    err = capsys.readouterr().err
    assert "swarm vehicle: error: --id:" in err and "(got 0)" in err and "agent_id" not in err
    assert main(["--no-such-flag"]) == 2
    assert "unrecognized arguments" in capsys.readouterr().err
    assert main(["--start", "1"]) == 2
    assert main(["--time-scale", "-1"]) == 2
    capsys.readouterr()
    assert main(["--signing-key", "ab" * 32]) == 2  # never on argv: it shows in `ps`
    err = capsys.readouterr().err
    assert "--signing-key-file" in err and "MAVLINK_SIGNING_KEY" in err and "ab" * 32 not in err


def test_help_tells_the_flags(capsys):
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    for flag in (
        "--listen",
        "--target",
        "--port-base",
        "--start",
        "--scenario",
        "--signing-key",
        "--offboard-loss-timeout",
        "--drift",
        "--epoch",
    ):
        assert flag in out
    assert "14580" in out and "14540" in out


def test_flags_build_the_dynamics():
    cfg = config_from_args(
        [
            "--id",
            "4",
            "--drift",
            "zero",
            "--disturbance",
            "zero",
            "--velocity-lag",
            "0.2",
            "--max-speed",
            "3",
            "--start",
            "5",
            "-6",
            "--offboard-loss-timeout",
            "0.5",
        ]
    )
    assert cfg.agent_id == 4 and cfg.start == (5.0, -6.0)
    assert cfg.dynamics.drift == "zero" and cfg.dynamics.disturbance == "zero"
    assert cfg.dynamics.velocity_lag_s == 0.2 and cfg.dynamics.vehicle_max_speed == 3.0
    assert cfg.offboard_loss_timeout_s == 0.5


def test_scenario_supplies_dynamics_and_start():
    scenarios = pytest.importorskip("swarm.app.scenarios")
    if not hasattr(scenarios, "load_scenario") or not hasattr(scenarios, "builtin_names"):
        pytest.skip("swarm.app.scenarios.load_scenario is not there yet")
    names = scenarios.builtin_names()
    if not names:
        pytest.skip("no built-in scenarios yet")
    sc = scenarios.load_scenario(names[0])
    cfg = config_from_args(["--id", "2", "--scenario", names[0]])
    assert cfg.dynamics == sc.dynamics
    assert cfg.start == tuple(sc.initial_positions[1])
    cfg = config_from_args(
            ["--id", "2", "--scenario", names[0], "--drift", "zero", "--start", "1", "2"]

    )
    assert cfg.dynamics.drift == "zero" and cfg.start == (1.0, 2.0)
    with pytest.raises(ConfigError, match="--id 99"):
        config_from_args(["--id", "99", "--scenario", names[0]])


# --------------------------------------------------------------------------- the model


def test_boots_disarmed_in_auto_loiter_with_px4_heartbeat():
    model = make_model()
    hb = of_type(model.tick(0.0), "HEARTBEAT")[0]
    assert (hb.type, hb.autopilot) == (mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4)
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.custom_mode == PX4_AUTO_LOITER.custom_mode
    assert hb.system_status == mavlink.MAV_STATE_STANDBY


def test_arm_is_acked_and_the_next_heartbeat_is_armed():
    model = make_model()
    model.tick(0.0)
    out = arm(model, 0.1)
    ack = ack_of(out, mavlink.MAV_CMD_COMPONENT_ARM_DISARM)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    assert (ack.target_system, ack.target_component) == GCS
    kinds = [m.get_type() for m in out]
    hb = out[kinds.index("HEARTBEAT")]
    assert kinds.index("COMMAND_ACK") < kinds.index("HEARTBEAT")
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.system_status == mavlink.MAV_STATE_ACTIVE
    assert model.armed
    ess = model.telemetry(mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE)
    assert ess.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND  # armed, not taken off
    airborne(model)
    # A disarm in the air is denied; forced (param2 = 21196) is accepted too.
    out = model.handle(command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196), 0.2, GCS)
    assert ack_of(out, mavlink.MAV_CMD_COMPONENT_ARM_DISARM).result == mavlink.MAV_RESULT_ACCEPTED
    assert not model.armed
    assert not of_type(out, "HEARTBEAT")[0].base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED


def test_arm_with_a_bad_param_is_denied():
    model = make_model()
    out = model.handle(command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0.5), 0.0, GCS)
    assert ack_of(out, mavlink.MAV_CMD_COMPONENT_ARM_DISARM).result == mavlink.MAV_RESULT_DENIED
    out = model.handle(command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, math.nan), 0.0, GCS)
    assert ack_of(out, mavlink.MAV_CMD_COMPONENT_ARM_DISARM).result == mavlink.MAV_RESULT_DENIED
    assert not model.armed


def test_offboard_is_refused_without_a_setpoint_stream():
    model = make_model()
    arm(model, 0.0)
    out = model.handle(set_mode_cmd(PX4_OFFBOARD), 0.1, GCS)
    ack = ack_of(out, mavlink.MAV_CMD_DO_SET_MODE)
    assert ack.result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    assert model.mode == PX4_AUTO_LOITER
    assert not of_type(out, "HEARTBEAT")
    assert of_type(out, "STATUSTEXT")


def test_offboard_is_refused_when_the_last_setpoint_is_stale():
    model = make_model()
    arm(model, 0.0)
    model.handle(setpoint(0.0, 0.0), 0.0, GCS)
    out = model.handle(set_mode_cmd(PX4_OFFBOARD), 0.6, GCS)  # > 0.5 s: the stream is < 2 Hz
    assert ack_of(out, mavlink.MAV_CMD_DO_SET_MODE).result == (
        mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    )


def test_offboard_with_a_stream_is_accepted_and_reported_at_once():
    model = make_model()
    arm(model, 0.0)
    model.handle(setpoint(0.0, 0.0), 0.3, GCS)
    out = model.handle(set_mode_cmd(PX4_OFFBOARD), 0.5, GCS)
    assert ack_of(out, mavlink.MAV_CMD_DO_SET_MODE).result == mavlink.MAV_RESULT_ACCEPTED
    hb = of_type(out, "HEARTBEAT")[0]
    assert hb.custom_mode == PX4_OFFBOARD.custom_mode == 6 << 16
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED


def test_set_mode_needs_the_custom_flag_and_a_supported_mode():
    model = make_model()
    out = model.handle(command(mavlink.MAV_CMD_DO_SET_MODE, 0, 4, 3), 0.0, GCS)
    assert ack_of(out, mavlink.MAV_CMD_DO_SET_MODE).result == mavlink.MAV_RESULT_DENIED
    out = model.handle(command(mavlink.MAV_CMD_DO_SET_MODE, 1, 4, 4), 0.0, GCS)  # AUTO.MISSION
    assert ack_of(out, mavlink.MAV_CMD_DO_SET_MODE).result == mavlink.MAV_RESULT_DENIED
    out = model.handle(set_mode_cmd(PX4_AUTO_LOITER), 0.0, GCS)
    assert ack_of(out, mavlink.MAV_CMD_DO_SET_MODE).result == mavlink.MAV_RESULT_ACCEPTED
    assert model.mode == PX4_AUTO_LOITER


def test_set_mode_message_and_command_int_work_like_command_long():
    model = make_model()
    msg = mavlink.MAVLink_set_mode_message(1, 1, PX4_AUTO_LOITER.custom_mode)
    out = model.handle(msg, 0.0, GCS)
    assert ack_of(out, mavlink.MAV_CMD_DO_SET_MODE).result == mavlink.MAV_RESULT_ACCEPTED
    assert model.mode == PX4_AUTO_LOITER
    msg = mavlink.MAVLink_command_int_message(
        1, 1, 0, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 1.0, 0.0, 0.0, 0.0, 0, 0, 0.0
    )
    out = model.handle(msg, 0.1, GCS)
    assert ack_of(out, mavlink.MAV_CMD_COMPONENT_ARM_DISARM).result == mavlink.MAV_RESULT_ACCEPTED
    assert model.armed


def test_offboard_loss_is_px4s_failsafe_return_by_default():
    model = make_model()
    fly_offboard(model, 0.0)
    model.handle(setpoint(1.0, 0.0), 1.0, GCS)
    model.tick(1.9)
    assert model.mode == PX4_OFFBOARD
    out = model.tick(2.02)
    assert model.mode == PX4_AUTO_RTL  # COM_OBL_RC_ACT 0 without RC: Return, as PX4 SITL
    assert [text_of(m) for m in of_type(out, "STATUSTEXT")][0] == "Failsafe activated"
    assert of_type(out, "HEARTBEAT")[0].system_status == mavlink.MAV_STATE_CRITICAL


def test_offboard_loss_switches_to_hold_and_says_so():
    model = make_model(offboard_loss_action=5)  # COM_OBL_RC_ACT 5: Hold
    fly_offboard(model, 0.0)
    model.handle(setpoint(1.0, 0.0), 1.0, GCS)
    out = model.tick(1.9)  # 0.9 s without a setpoint: still OFFBOARD
    assert model.mode == PX4_OFFBOARD
    assert not [m for m in of_type(out, "HEARTBEAT") if m.custom_mode != PX4_OFFBOARD.custom_mode]
    out = model.tick(2.02)  # COM_OF_LOSS_T = 1.0 s has passed
    assert model.mode == PX4_AUTO_LOITER
    hb = of_type(out, "HEARTBEAT")[0]
    assert hb.custom_mode == PX4_AUTO_LOITER.custom_mode == (4 << 16) | (3 << 24)
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert any("Failsafe" in text_of(m) for m in of_type(out, "STATUSTEXT"))
    z = model.z  # holding its altitude too
    assert np.all(model.velocity_setpoint == 0.0)
    # Holding: the position stops changing.
    p = model.position.copy()
    model.tick(4.0)
    np.testing.assert_allclose(model.position, p, atol=1e-9)
    assert model.z == pytest.approx(z, abs=1e-6)
    assert model.counters["offboard_loss"] == 1


def test_offboard_loss_timeout_is_a_parameter():
    model = make_model(offboard_loss_timeout_s=0.3, offboard_loss_action=5)
    fly_offboard(model, 0.0)
    model.tick(0.4)
    assert model.mode == PX4_AUTO_LOITER
    model = make_model(offboard_loss_action=5)
    msg = mavlink.MAVLink_param_set_message(
        1, 1, b"COM_OF_LOSS_T", 2.5, mavlink.MAV_PARAM_TYPE_REAL32
    )
    out = model.handle(msg, 0.0, GCS)
    assert of_type(out, "PARAM_VALUE")[0].param_value == 2.5
    fly_offboard(model, 0.0)
    model.tick(2.4)
    assert model.mode == PX4_OFFBOARD
    model.tick(2.6)
    assert model.mode == PX4_AUTO_LOITER


def test_velocity_setpoints_fly_the_vehicle_only_armed_in_offboard():
    model = make_model()
    model.handle(setpoint(1.0, 0.0), 0.0, GCS)
    model.tick(1.0)  # disarmed: nothing moves
    np.testing.assert_allclose(model.position, [[0.0, 0.0]])
    arm(model, 1.0)
    model.tick(1.2)  # armed on the ground, in OFFBOARD or not: the ground holds it
    airborne(model)
    model.handle(setpoint(1.0, 0.0), 1.0, GCS)
    model.tick(1.4)  # armed but AUTO.LOITER: holds
    np.testing.assert_allclose(model.position, [[0.0, 0.0]], atol=1e-12)
    model.handle(set_mode_cmd(PX4_OFFBOARD), 1.4, GCS)
    t = 1.4
    for _ in range(40):  # 2 s at 20 Hz, 1 m/s north
        t += 0.05
        model.handle(setpoint(1.0, 0.0), t, GCS)
    lp = model.telemetry(mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED)
    assert lp.x == pytest.approx(2.0, abs=0.01)
    assert lp.y == pytest.approx(0.0, abs=1e-9)
    assert lp.z == pytest.approx(-5.0)
    assert lp.vx == pytest.approx(1.0)


def test_paper_dynamics_are_integrated_when_configured():
    model = make_model(dynamics=DynamicsConfig(), hold_gain=0.0)
    arm(model, 0.0)
    airborne(model)
    model.tick(0.25)  # forcing cos(2 pi t) moves it: its integral over [0, 0.25] is 1/(2 pi)
    assert model.position[0, 0] == pytest.approx(1.0 / (2.0 * math.pi), abs=0.02)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_setpoints_are_dropped_and_counted(bad):
    model = make_model()
    fly_offboard(model, 0.0)
    model.handle(setpoint(0.5, 0.0), 0.1, GCS)
    model.handle(setpoint(bad, 0.0), 0.2, GCS)
    model.handle(setpoint(0.0, bad), 0.3, GCS)
    assert model.counters["setpoint_nonfinite"] == 2
    np.testing.assert_allclose(model.velocity_setpoint, [[0.5, 0.0]])
    assert model.last_setpoint_t == 0.1  # a dropped setpoint does not keep OFFBOARD alive
    model.tick(1.15)
    assert model.mode == PX4_AUTO_RTL
    assert np.all(np.isfinite(model.position))


def test_setpoints_for_others_in_other_frames_or_masks_are_ignored():
    model = make_model()
    fly_offboard(model, 0.0)
    model.handle(setpoint(3.0, 0.0, target=2), 0.1, GCS)
    model.handle(setpoint(3.0, 0.0, frame=mavlink.MAV_FRAME_GLOBAL_INT), 0.1, GCS)
    # neither a position nor a velocity north and east (x, y, vx, vy ignored):
    model.handle(setpoint(3.0, 0.0, mask=1 | 2 | 8 | 16), 0.1, GCS)
    assert model.counters["setpoint_not_for_us"] == 1
    assert model.counters["setpoint_bad_frame"] == 1
    assert model.counters["setpoint_bad_type_mask"] == 1
    np.testing.assert_allclose(model.velocity_setpoint, [[0.0, 0.0]])


def test_yaw_setpoints_show_in_attitude():
    model = make_model()
    fly_offboard(model, 0.0)
    model.handle(setpoint(1.0, 0.0, mask=TYPE_MASK_VELOCITY_YAW, yaw=1.0), 0.1, GCS)
    model.tick(0.2)
    assert model.telemetry(mavlink.MAVLINK_MSG_ID_ATTITUDE).yaw == pytest.approx(1.0)


def test_unknown_commands_are_unsupported_and_others_ignored():
    model = make_model()
    out = model.handle(command(mavlink.MAV_CMD_NAV_WAYPOINT), 0.0, GCS)
    assert ack_of(out, mavlink.MAV_CMD_NAV_WAYPOINT).result == mavlink.MAV_RESULT_UNSUPPORTED
    out = model.handle(command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, target=7), 0.0, GCS)
    assert not of_type(out, "COMMAND_ACK") and not model.armed


def test_autopilot_version_on_request():
    model = make_model()
    for cmd, p1 in (
        (mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION),
        (mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1),
    ):
        out = model.handle(command(cmd, p1), 0.0, GCS)
        assert [m.get_type() for m in out] == ["COMMAND_ACK", "AUTOPILOT_VERSION"]
        assert out[0].result == mavlink.MAV_RESULT_ACCEPTED
        caps = out[1].capabilities
        assert caps == CAPABILITIES
        assert caps & mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        assert caps & mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    out = model.handle(command(mavlink.MAV_CMD_REQUEST_MESSAGE, 9999), 0.0, GCS)
    assert ack_of(out, mavlink.MAV_CMD_REQUEST_MESSAGE).result == mavlink.MAV_RESULT_DENIED


def _count(model: VehicleModel, t0: float, t1: float, step: float = 0.005) -> dict:
    counts: dict[str, int] = {}
    n = int(round((t1 - t0) / step))
    for k in range(1, n + 1):
        for m in model.tick(t0 + k * step):
            counts[m.get_type()] = counts.get(m.get_type(), 0) + 1
    return counts


def test_default_telemetry_rates():
    model = make_model()
    model.tick(0.0)
    counts = _count(model, 0.0, 2.0)
    assert counts["HEARTBEAT"] == 2
    assert counts["LOCAL_POSITION_NED"] in (59, 60, 61)
    assert counts["ATTITUDE"] in (19, 20, 21)
    assert counts["SYS_STATUS"] == 2 and counts["EXTENDED_SYS_STATE"] == 2
    assert counts["GLOBAL_POSITION_INT"] in (9, 10, 11)


def test_set_message_interval_changes_a_stream():
    model = make_model()
    model.tick(0.0)
    lpn = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
    out = model.handle(command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, lpn, 100_000), 0.0, GCS)
    assert ack_of(out, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL).result == mavlink.MAV_RESULT_ACCEPTED
    assert _count(model, 0.0, 1.0).get("LOCAL_POSITION_NED") in (9, 10, 11)
    model.handle(command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, lpn, -1), 1.0, GCS)
    assert "LOCAL_POSITION_NED" not in _count(model, 1.0, 2.0)
    model.handle(command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, lpn, 0), 2.0, GCS)  # default
    assert _count(model, 2.0, 3.0).get("LOCAL_POSITION_NED") in (29, 30, 31)
    out = model.handle(command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 100_000), 3.0, GCS)
    assert ack_of(out, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL).result == mavlink.MAV_RESULT_DENIED
    out = model.handle(command(mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, lpn), 3.0, GCS)
    assert of_type(out, "MESSAGE_INTERVAL")[0].interval_us == 33333


def test_time_boot_ms_is_shared_sim_time():
    model = make_model(t0=12.0)
    model.tick(12.5)
    assert model.telemetry(mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED).time_boot_ms == 12500


def test_base_mode_flags():
    assert base_mode_flags(PX4_OFFBOARD, True) & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert not base_mode_flags(PX4_POSCTL, False) & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    for mode in (PX4_POSCTL, PX4_AUTO_LOITER, PX4_OFFBOARD):
        assert base_mode_flags(mode, False) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED


# --------------------------------------------------------------------------- the endpoint (bytes)


def _packet(msg, src=(255, 190), key: bytes | None = None) -> bytes:
    mav = new_codec(*src, signing_key=key)
    mav.send(msg)
    return mav.file.take()[0]


def _decode(packets: list[bytes], key: bytes | None = None) -> list:
    mav = new_codec(255, 190, signing_key=key)
    return [m for p in packets for m in (mav.parse_buffer(p) or [])]


def test_malformed_datagrams_are_counted_and_dropped():
    ep = VehicleEndpoint(VehicleConfig(dynamics=STILL, ready_after_s=0.0), 0.0)
    good = _packet(command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1))
    corrupt = bytearray(good)
    corrupt[-1] ^= 0xFF
    for junk in (b"", b"\x00" * 40, bytes(corrupt), good[:7], b"\xfd\xff\xff" + b"x" * 30):
        inbound = ep.receive(junk, 0.0)
        assert not inbound.valid and not inbound.replies
    assert ep.counters["malformed"] >= 4
    assert not ep.model.armed
    inbound = ep.receive(good, 0.1)  # still alive and answering
    assert inbound.valid and ep.model.armed
    assert "COMMAND_ACK" in [m.get_type() for m in _decode(inbound.replies)]


def test_two_packets_in_one_datagram_are_both_handled():
    ep = VehicleEndpoint(VehicleConfig(dynamics=STILL, ready_after_s=0.0), 0.0)
    data = _packet(command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)) + _packet(setpoint(1, 0))
    assert ep.receive(data, 0.0).valid
    assert ep.model.armed and ep.counters["setpoints"] == 1


def test_signed_vehicle_rejects_unsigned_commands():
    config = VehicleConfig(dynamics=STILL, ready_after_s=0.0, signing_key=KEY.hex())
    ep = VehicleEndpoint(config, 0.0)
    inbound = ep.receive(_packet(command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)), 0.0)
    assert not inbound.valid and not inbound.replies and not ep.model.armed
    assert ep.counters["signature_rejected"] == 1
    wrong = bytes(32)
    inbound = ep.receive(_packet(command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1), key=wrong), 0.0)
    assert not inbound.valid and ep.counters["signature_rejected"] == 2
    inbound = ep.receive(_packet(command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1), key=KEY), 0.0)
    assert inbound.valid and ep.model.armed
    replies = _decode(inbound.replies, key=KEY)
    assert replies and all(m.get_signed() for m in replies)


# --------------------------------------------------------------------------- the in-memory link


def test_both_links_implement_the_interface():
    assert isinstance(InMemoryVehicleLink(1), VehicleLink)
    assert isinstance(MavlinkVehicleLink(1, listen="127.0.0.1:0"), VehicleLink)  # not opened


def test_in_memory_link_flies_like_the_real_vehicle():
    with InMemoryVehicleLink(2, start=(5.0, -3.0), dynamics=STILL) as link:
        hb = link.wait_heartbeat(timeout=2.0)
        assert hb.system == 2 and hb.mode == "AUTO.LOITER" and not hb.armed
        assert link.latest_position()[:2] == (0.0, 0.0)  # its local frame starts at its boot
        np.testing.assert_allclose(link.vehicle_model.position, [[5.0, -3.0]])  # world frame
        link.arm()
        assert link.armed
        ground = link.vehicle_model.config.origin[2]
        link.takeoff(ground + 4.0)
        assert link.wait_until(lambda: link.mode == "AUTO.LOITER", 15.0)
        assert -link.vehicle_model.z == pytest.approx(4.0, abs=ALT_ACCEPT_M)
        link.set_offboard(prestream_s=0.5, down=-4.0)
        assert link.mode == "OFFBOARD"
        t0, (n0, e0, _) = link.now(), link.latest_position()
        for _ in range(100):  # 2 s of 0.5 m/s east at 50 Hz
            link.send_velocity(0.0, 0.5, down=-4.0)
            link.step(0.02)
        n1, e1, stamp = link.latest_position()
        assert stamp == pytest.approx(link.now())
        assert (n1 - n0, e1 - e0) == (pytest.approx(0.0, abs=1e-6), pytest.approx(1.0, abs=0.02))
        assert link.vehicle_model.z == pytest.approx(-4.0, abs=0.1)  # the altitude held
        assert link.now() - t0 == pytest.approx(2.0)
        link.step(1.2)  # silence: COM_OF_LOSS_T, PX4's failsafe
        assert link.mode == "AUTO.RTL"
        assert any("Failsafe" in text for _, _, text in link.status_texts())
        link.set_offboard(prestream_s=0.0, down=-4.0)
        link.hold()
        assert link.mode == "AUTO.LOITER"
        link.land()
        assert link.wait_until(lambda: not link.armed, 30.0)  # landed, then disarmed by it
        assert link.vehicle_model.z == 0.0
        assert link.vehicle_model.counters["setpoint_nonfinite"] == 0


def test_in_memory_link_refuses_non_finite_velocities():
    with InMemoryVehicleLink(1) as link:
        with pytest.raises(ValueError, match="finite"):
            link.send_velocity(math.nan, 0.0)
        with pytest.raises(ValueError, match="finite"):
            link.send_velocity(0.0, 0.0, yaw=math.inf)


def test_in_memory_link_with_signing():
    with InMemoryVehicleLink(1, signing_key=KEY, dynamics=STILL) as link:
        link.arm()
        assert link.armed
        assert link.vehicle_model.counters["signature_rejected"] == 0


def test_in_memory_link_errors_name_what_failed():
    with InMemoryVehicleLink(1, dynamics=STILL) as link:
        link.arm()
        # Bypassing set_offboard's pre-stream: the vehicle refuses, and the error says so.
        with pytest.raises(LinkError, match="TEMPORARILY_REJECTED.*no setpoint stream"):
            link._set_mode("set_offboard", PX4_OFFBOARD)
        assert link.mode == "AUTO.LOITER"
    link = InMemoryVehicleLink(1)
    with pytest.raises(LinkError, match="not open"):
        link.step(0.1)


def test_all_is_complete():
    import agents.vehicle
    import swarm.mavlink.link

    for mod in (agents.vehicle, swarm.mavlink.link):
        public = {
            n
            for n, v in vars(mod).items()
            if not n.startswith("_") and getattr(v, "__module__", None) == mod.__name__
        }
        assert public <= set(mod.__all__), mod.__name__
        assert all(hasattr(mod, n) for n in mod.__all__)


def test_a_long_stall_is_skipped_not_replayed():
    model = make_model()
    fly_offboard(model, 0.0)
    model.handle(setpoint(1.0, 0.0), 0.0, GCS)
    model.tick(100.0)
    assert model.t == pytest.approx(100.0)
    assert model.counters["physics_steps_skipped"] > 0
    assert model.mode == PX4_AUTO_RTL  # the loss timeout still applied
