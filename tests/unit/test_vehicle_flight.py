"""The simulated vehicle through a whole flight, as PX4 SITL flies one (pure: no sockets).

Ground, readiness, take-off, OFFBOARD setpoints by type_mask, landing, return to
launch and the auto-disarms, each against the numbers measured on PX4 SITL (SIH) that
docs/architecture.md ("MAVLink facts the code relies on") lists.
"""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from swarm.core import geodesy
from swarm.core.config import DEFAULT_WORLD_ORIGIN, DynamicsConfig
from swarm.mavlink.px4 import (
    PX4_AUTO_LAND,
    PX4_AUTO_LOITER,
    PX4_AUTO_RTL,
    PX4_AUTO_TAKEOFF,
    PX4_OFFBOARD,
    PX4_POSCTL,
)
from swarm.mavlink.vehicle import ARM_DENIED_TEXT, VehicleConfig, VehicleModel

GCS = (255, 190)
STILL = DynamicsConfig(drift="zero", disturbance="zero")
DT = 0.05  # s between the test's calls, as a 20 Hz offboard program


def make(**kw) -> VehicleModel:
    kw.setdefault("dynamics", STILL)
    return VehicleModel(VehicleConfig(agent_id=1, **kw), 0.0)


def command(cmd: int, *params: float) -> object:
    p = list(params) + [0.0] * (7 - len(params))
    return mavlink.MAVLink_command_long_message(1, 1, cmd, 0, *p)


def texts(msgs: list) -> list[str]:
    """The STATUSTEXTs, a chunked one (id != 0) joined back into one text."""
    out: list[str] = []
    last_id = 0
    for m in msgs:
        if m.get_type() != "STATUSTEXT":
            continue
        if m.id and m.id == last_id:
            out[-1] += m.text
        else:
            out.append(m.text)
        last_id = m.id
    return out


def ack(msgs: list, cmd: int) -> int:
    (result,) = [m.result for m in msgs if m.get_type() == "COMMAND_ACK" and m.command == cmd]
    return result


def arm(model: VehicleModel, t: float) -> list:
    return model.handle(command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1), t, GCS)


def takeoff(model: VehicleModel, t: float, altitude: float | None = None) -> list:
    p7 = math.nan if altitude is None else model.config.origin[2] + altitude
    nan = math.nan
    return model.handle(command(mavlink.MAV_CMD_NAV_TAKEOFF, nan, 0, 0, nan, nan, nan, p7),
                        t, GCS)


def setpoint(model: VehicleModel, t: float, mask: int, x=0.0, y=0.0, z=0.0, vx=0.0, vy=0.0,
             vz=0.0) -> None:
    model.handle(mavlink.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, mask, x, y, z, vx, vy, vz, 0, 0, 0, 0, 0), t, GCS)


def run(model: VehicleModel, t: float, until: float, every=None, stream=None) -> tuple[float,
                                                                                         list]:
    """Tick from t to until every DT (calling stream(t) first, if given); (t, messages)."""
    out: list = []
    while t < until - 1e-9:
        t = round(t + DT, 9)
        if stream is not None:
            stream(t)
        out += model.tick(t)
        if every is not None and every():
            break
    return t, out


def in_the_air(model: VehicleModel, altitude: float = 5.0) -> float:
    """Arm, take off to altitude m and wait for AUTO.LOITER; the time reached."""
    assert ack(arm(model, 0.0), mavlink.MAV_CMD_COMPONENT_ARM_DISARM) == 0
    takeoff(model, 0.0, altitude)
    t, _ = run(model, 0.0, 60.0, every=lambda: model.mode == PX4_AUTO_LOITER)
    return run(model, t, t + 5.0)[0]


# --------------------------------------------------------------------------- boot


def test_boots_on_the_ground_disarmed_with_its_local_frame_at_its_boot_point():
    model = make(start=(40.0, -25.0))
    out = model.tick(0.0)
    (ess,) = [m for m in out if m.get_type() == "EXTENDED_SYS_STATE"]
    assert ess.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND
    lp = model.telemetry(mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED)
    assert (lp.x, lp.y, lp.z) == (0.0, 0.0, 0.0)
    gp = model.telemetry(mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT)
    assert gp.relative_alt == 0
    home = model.telemetry(mavlink.MAVLINK_MSG_ID_HOME_POSITION)
    expect = geodesy.from_ned(geodesy.Geodetic(*DEFAULT_WORLD_ORIGIN), 40.0, -25.0, 0.0)
    assert (home.latitude, home.longitude) == (round(expect.lat * 1e7), round(expect.lon * 1e7))
    assert (home.x, home.y, home.z) == (0.0, 0.0, 0.0)
    assert (gp.lat, gp.lon, gp.alt) == (home.latitude, home.longitude, home.altitude)
    assert model.mode == PX4_AUTO_LOITER and not model.armed


def test_an_arm_before_ready_is_refused_with_px4s_reason_then_accepted():
    model = make(ready_after_s=4.0)
    out = arm(model, 1.0)
    assert ack(out, mavlink.MAV_CMD_COMPONENT_ARM_DISARM) == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    # PX4's text is 51 characters: two chunks of one id, as PX4 sends it.
    chunks = [m for m in out if m.get_type() == "STATUSTEXT" and m.id]
    assert "".join(m.text for m in chunks) == ARM_DENIED_TEXT
    assert [m.chunk_seq for m in chunks] == [0, 1]
    sys_status = model.telemetry(mavlink.MAVLINK_MSG_ID_SYS_STATUS)
    assert not sys_status.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK
    assert model.heartbeat().system_status == mavlink.MAV_STATE_UNINIT
    t, out = run(model, 1.0, 4.05)
    assert [m.get_type() for m in out].count("HOME_POSITION") >= 1  # sent once it is ready
    sys_status = model.telemetry(mavlink.MAVLINK_MSG_ID_SYS_STATUS)
    assert sys_status.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK
    assert ack(arm(model, t), mavlink.MAV_CMD_COMPONENT_ARM_DISARM) == mavlink.MAV_RESULT_ACCEPTED


def test_a_mode_that_needs_rc_is_selected_but_not_armed():
    model = make(ready_after_s=0.0)
    out = model.handle(command(mavlink.MAV_CMD_DO_SET_MODE, 1, PX4_POSCTL.main), 0.0, GCS)
    assert ack(out, mavlink.MAV_CMD_DO_SET_MODE) == mavlink.MAV_RESULT_ACCEPTED
    out = arm(model, 0.1)
    assert ack(out, mavlink.MAV_CMD_COMPONENT_ARM_DISARM) == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    assert not model.armed and not model.prearm_ok()


# --------------------------------------------------------------------------- take-off


def test_takeoff_climbs_at_mpc_tko_speed_then_holds_in_auto_loiter():
    model = make(ready_after_s=0.0)
    arm(model, 0.0)
    out = takeoff(model, 0.0, 5.0)
    assert ack(out, mavlink.MAV_CMD_NAV_TAKEOFF) == 0 and model.mode == PX4_AUTO_TAKEOFF
    seen = set()
    t, out = run(model, 0.0, 30.0, every=lambda: seen.add(model.landed_state) or
                 model.mode == PX4_AUTO_LOITER)
    assert "Takeoff detected" in texts(out)
    # 5 m at 1.5 m/s after the spool-up and PX4's 3 s ramp, to within 0.8 m: about 6 s
    # (PX4 SIH, smoother, took 6.4 s to 2.5 m and 14 s to 12 m).
    assert 4.5 <= t <= 7.5
    assert seen >= {mavlink.MAV_LANDED_STATE_ON_GROUND, mavlink.MAV_LANDED_STATE_TAKEOFF}
    t, _ = run(model, t, t + 5.0)
    assert model.z == pytest.approx(-5.0, abs=0.05)
    assert model.landed_state == mavlink.MAV_LANDED_STATE_IN_AIR


def test_takeoff_without_param7_uses_mis_takeoff_alt():
    model = make(ready_after_s=0.0)
    arm(model, 0.0)
    assert "Using default takeoff altitude: 2.5 m" in texts(takeoff(model, 0.0))
    run(model, 0.0, 15.0)
    assert model.z == pytest.approx(-2.5, abs=0.05)


def test_armed_on_the_ground_without_taking_off_disarms_after_com_disarm_prflt():
    model = make(ready_after_s=0.0)
    arm(model, 0.0)
    t, out = run(model, 0.0, 9.9)
    assert model.armed
    t, out = run(model, t, 10.2)
    assert not model.armed and "Disarmed by auto preflight disarming" in texts(out)


# --------------------------------------------------------------------------- offboard


@pytest.mark.parametrize(("mask", "target", "check"), [
    # 3555: velocity north and east with an altitude: flies north at 1 m/s at 8 m.
    (3555, dict(z=-8.0, vx=1.0, vz=-3.0), lambda m: m.z == pytest.approx(-8.0, abs=0.05)
     and m.ground_velocity[0, 0] == pytest.approx(1.0, abs=0.01)),
    # 3527: velocities only, vz up 0.5 m/s.
    (3527, dict(vx=0.0, vy=1.0, vz=-0.5), lambda m: m.vz == pytest.approx(-0.5, abs=0.01)
     and m.ground_velocity[0, 1] == pytest.approx(1.0, abs=0.01)),
    # 3576: a position in the local frame, flown to and held.
    (3576, dict(x=6.0, y=-4.0, z=-3.0), lambda m: np.allclose(
        m.local_position(), (6.0, -4.0, -3.0), atol=0.05)),
])
def test_offboard_flies_each_axis_by_what_the_type_mask_gives(mask, target, check):
    model = make(ready_after_s=0.0, start=(100.0, 50.0))
    t = in_the_air(model)
    stream = lambda t: setpoint(model, t, mask, **target)  # noqa: E731
    stream(t)
    assert ack(model.handle(command(mavlink.MAV_CMD_DO_SET_MODE, 1, PX4_OFFBOARD.main), t,
                            GCS), mavlink.MAV_CMD_DO_SET_MODE) == 0
    run(model, t, t + 20.0, stream=stream)
    assert model.mode == PX4_OFFBOARD and check(model)


def test_offboard_on_the_ground_with_vz_zero_stays_there():
    model = make(ready_after_s=0.0)
    setpoint(model, 0.0, 3527, vx=2.0)
    model.handle(command(mavlink.MAV_CMD_DO_SET_MODE, 1, PX4_OFFBOARD.main), 0.0, GCS)
    arm(model, 0.0)
    run(model, 0.0, 5.0, stream=lambda t: setpoint(model, t, 3527, vx=2.0))
    assert model.z == 0.0 and model.landed
    np.testing.assert_array_equal(model.position, [[0.0, 0.0]])  # no horizontal dynamics


def test_world_frame_drift_does_not_depend_on_the_start():
    """The paper's drift acts at the world position: the same world trajectory from the
    same world point, whatever the local frame (two vehicles booted apart, one flown to
    the other's start, then both drift the same)."""
    dynamics = DynamicsConfig()
    a, b = make(ready_after_s=0.0, dynamics=dynamics, start=(3.0, 4.0)), make(
        ready_after_s=0.0, dynamics=dynamics, start=(0.0, 0.0))
    for model in (a, b):
        in_the_air(model, 3.0)
    # b flies by position to a's world point, local (3, 4) there.
    t = a.t
    stream_b = lambda t: setpoint(b, t, 3576, x=3.0, y=4.0, z=-3.0)  # noqa: E731
    stream_b(t)
    b.handle(command(mavlink.MAV_CMD_DO_SET_MODE, 1, PX4_OFFBOARD.main), t, GCS)
    run(b, t, t + 30.0, stream=stream_b)
    np.testing.assert_allclose(b.position, [[3.0, 4.0]], atol=0.3)
    np.testing.assert_allclose(a.position, [[3.0, 4.0]], atol=0.3)


# --------------------------------------------------------------------------- landing and RTL


def test_land_descends_at_mpc_land_speed_detects_the_landing_and_disarms():
    model = make(ready_after_s=0.0)
    t = in_the_air(model, 4.0)
    out = model.handle(command(mavlink.MAV_CMD_NAV_LAND), t, GCS)
    assert model.mode == PX4_AUTO_LAND and "Landing at current position" in texts(out)
    assert model.landed_state == mavlink.MAV_LANDED_STATE_LANDING
    t1, _ = run(model, t, t + 3.0)
    assert model.vz == pytest.approx(0.7, abs=0.01)  # MPC_LAND_SPEED below MPC_LAND_ALT2
    t2, out = run(model, t1, t1 + 30.0, every=lambda: not model.armed)
    found = texts(out)
    assert found.index("Landing detected") < found.index("Disarmed by landing")
    assert model.z == 0.0 and model.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND
    # about 4 m at 0.7 m/s, then LAND_DETECT_S on the ground and COM_DISARM_LAND 2 s
    assert 8.0 <= t2 - t <= 13.0


def test_rtl_from_far_climbs_flies_home_and_lands_there():
    model = make(ready_after_s=0.0, start=(10.0, 10.0))
    t = in_the_air(model, 5.0)
    stream = lambda t: setpoint(model, t, 3576, x=30.0, y=0.0, z=-5.0)  # noqa: E731
    stream(t)
    model.handle(command(mavlink.MAV_CMD_DO_SET_MODE, 1, PX4_OFFBOARD.main), t, GCS)
    t, _ = run(model, t, t + 20.0, stream=stream)
    out = model.handle(command(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH), t, GCS)
    assert model.mode == PX4_AUTO_RTL
    assert "RTL: start return at 380 m (30 m above destination)" in texts(out)
    top = [0.0]
    t, out = run(model, t, t + 200.0, every=lambda: top.append(-model.z) or not model.armed)
    assert max(top) == pytest.approx(30.0, abs=1.0)  # RTL_RETURN_ALT
    assert "RTL: land at destination" in texts(out) and "Disarmed by landing" in texts(out)
    np.testing.assert_allclose(model.position, [[10.0, 10.0]], atol=2.0)  # NAV_ACC_RAD
    assert model.z == 0.0


def test_offboard_loss_returns_and_lands_nearby_and_the_chosen_mode_comes_back():
    model = make(ready_after_s=0.0)
    t = in_the_air(model, 3.0)
    setpoint(model, t, 3555, z=-3.0)
    model.handle(command(mavlink.MAV_CMD_DO_SET_MODE, 1, PX4_OFFBOARD.main), t, GCS)
    t, out = run(model, t, t + 40.0, every=lambda: not model.armed)
    assert texts(out)[0] == "Failsafe activated" and "RTL: land at destination" in texts(out)
    assert not model.armed and model.mode == PX4_OFFBOARD  # as PX4: back to the chosen mode


def test_parameters_are_settable_and_change_the_flight():
    model = make(ready_after_s=0.0)
    msg = mavlink.MAVLink_param_set_message(1, 1, b"MIS_TAKEOFF_ALT", 4.0,
                                            mavlink.MAV_PARAM_TYPE_REAL32)
    (value,) = [m for m in model.handle(msg, 0.0, GCS) if m.get_type() == "PARAM_VALUE"]
    assert value.param_value == 4.0
    arm(model, 0.0)
    takeoff(model, 0.0)
    run(model, 0.0, 15.0)
    assert model.z == pytest.approx(-4.0, abs=0.05)


def test_home_position_is_answered_on_request_even_before_ready():
    model = make(ready_after_s=4.0, start=(2.0, 1.0))
    out = model.handle(command(mavlink.MAV_CMD_REQUEST_MESSAGE,
                               mavlink.MAVLINK_MSG_ID_HOME_POSITION), 0.5, GCS)
    assert ack(out, mavlink.MAV_CMD_REQUEST_MESSAGE) == mavlink.MAV_RESULT_ACCEPTED
    (home,) = [m for m in out if m.get_type() == "HOME_POSITION"]
    assert (home.x, home.y, home.z) == (0.0, 0.0, 0.0)
    assert home.altitude == round(DEFAULT_WORLD_ORIGIN[2] * 1000)


def test_the_offboard_loss_action_is_an_int32_parameter_sent_bytewise():
    model = make(ready_after_s=0.0)
    hold = struct.unpack("<f", struct.pack("<i", 5))[0]  # 5 (Hold), as PX4 encodes an INT32
    msg = mavlink.MAVLink_param_set_message(1, 1, b"COM_OBL_RC_ACT", hold,
                                            mavlink.MAV_PARAM_TYPE_INT32)
    (value,) = [m for m in model.handle(msg, 0.0, GCS) if m.get_type() == "PARAM_VALUE"]
    assert value.param_type == mavlink.MAV_PARAM_TYPE_INT32
    assert struct.unpack("<i", struct.pack("<f", value.param_value))[0] == 5
    t = in_the_air(model, 3.0)
    setpoint(model, t, 3555, z=-3.0)
    model.handle(command(mavlink.MAV_CMD_DO_SET_MODE, 1, PX4_OFFBOARD.main), t, GCS)
    run(model, t, t + 3.0)
    assert model.mode == PX4_AUTO_LOITER and model.armed  # held, not returned
    assert model.z == pytest.approx(-3.0, abs=0.05)
    bad = struct.unpack("<f", struct.pack("<i", 2))[0]  # 2 (Manual): not flown here
    model.handle(mavlink.MAVLink_param_set_message(1, 1, b"COM_OBL_RC_ACT", bad,
                                                   mavlink.MAV_PARAM_TYPE_INT32), t, GCS)
    assert model.params["COM_OBL_RC_ACT"] == 5 and model.counters["param_rejected"] == 1


def test_a_takeoff_sent_disarmed_waits_on_the_ground_for_the_arm():
    model = make(ready_after_s=0.0)
    out = takeoff(model, 0.0, 3.0)
    assert ack(out, mavlink.MAV_CMD_NAV_TAKEOFF) == 0 and model.mode == PX4_AUTO_TAKEOFF
    t, _ = run(model, 0.0, 5.0)
    assert model.z == 0.0 and model.landed and not model.armed
    arm(model, t)
    t1, _ = run(model, t, t + 0.9)
    assert model.z == 0.0  # the motors' spool-up after the arm, as on any take-off
    run(model, t1, t + 20.0, every=lambda: model.mode == PX4_AUTO_LOITER)
    assert model.mode == PX4_AUTO_LOITER and model.z == pytest.approx(-3.0, abs=0.8)
