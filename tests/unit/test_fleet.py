"""The fleet: many vehicles in one process, one endpoint each, physics stepped together.

A vehicle in a fleet must fly exactly as it would alone: the fleet's vectorised
step is checked against one FleetPhysics per vehicle on the same script of
messages (arming, OFFBOARD, setpoints in world and body frames, a yaw-rate
setpoint, MPC_ACC_HOR set on one vehicle, offboard loss on another, one never
armed). Then the command line of a fleet, and the resized scenarios it flies.
"""

from __future__ import annotations

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink
from vehicle_aloft import airborne as _airborne

from agents.vehicle import fleet_configs_from_args, parse_ids
from swarm.app.scenarios import load_scenario, with_agents
from swarm.core.config import DynamicsConfig
from swarm.core.errors import ConfigError
from swarm.core.graph import Graph
from swarm.mavlink.physics import FleetPhysics
from swarm.mavlink.px4 import PX4_AUTO_LOITER, PX4_OFFBOARD
from swarm.mavlink.vehicle import VehicleConfig, VehicleModel

GCS = (255, 190)
DYN = DynamicsConfig(velocity_lag_s=0.2)  # the paper's f and disturbance, a lag


def _command(cmd: int, *params: float, target: int) -> object:
    p = list(params) + [0.0] * (7 - len(params))
    return mavlink.MAVLink_command_long_message(target, 1, cmd, 0, *p)


def _setpoint(target: int, vn: float, ve: float, *, mask: int = 3527, frame: int = 1,
              yaw_rate: float = 0.0) -> object:
    return mavlink.MAVLink_set_position_target_local_ned_message(
        0, target, 1, frame, mask, 0.0, 0.0, 0.0, vn, ve, 0.0, 0.0, 0.0, 0.0, 0.0, yaw_rate)


def _script(i: int, t: float) -> list:
    """What vehicle i is sent at sim time t (20 Hz), different for each vehicle."""
    msgs = []
    if i == 4:
        return msgs  # never armed: stands still through everything
    if abs(t - 0.1) < 1e-9:
        msgs.append(_command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, target=i))
    if i == 2 and abs(t - 0.2) < 1e-9:  # MPC_ACC_HOR on vehicle 2 only
        msgs.append(mavlink.MAVLink_param_set_message(i, 1, b"MPC_ACC_HOR", 0.5,
                                                      mavlink.MAV_PARAM_TYPE_REAL32))
    stop_at = 2.0 if i == 3 else 9.0  # vehicle 3's program stops: offboard loss at 3 s
    if 0.1 <= t < stop_at:
        if i == 1:
            msgs.append(_setpoint(i, 1.0, 0.5 * np.sin(t)))
        elif i == 2:
            msgs.append(_setpoint(i, -2.0, 1.0, mask=1479, yaw_rate=0.4))  # yaw rate
        else:
            msgs.append(_setpoint(i, 0.5, 0.5, frame=mavlink.MAV_FRAME_BODY_NED))
    if abs(t - 0.3) < 1e-9:
        msgs.append(_command(mavlink.MAV_CMD_DO_SET_MODE, 1, PX4_OFFBOARD.main,
                             PX4_OFFBOARD.sub, target=i))
    return msgs


def _fly(models: list[VehicleModel], until: float = 5.0) -> None:
    for k in range(1, int(round(until / 0.05)) + 1):
        t = round(k * 0.05, 9)
        for i, model in enumerate(models, start=1):
            for msg in _script(i, t):
                model.handle(msg, t, GCS)
            if k == 1:
                _airborne(model)
            model.tick(t)


def test_a_vehicle_in_a_fleet_flies_as_it_would_alone():
    configs = [VehicleConfig(agent_id=i, start=(3.0 * i, -i), dynamics=DYN, ready_after_s=0.0,
                             offboard_loss_action=5) for i in range(1, 5)]
    fleet = FleetPhysics(DYN, 200.0, 0.0)
    together = [VehicleModel(c, 0.0, fleet) for c in configs]
    alone = [VehicleModel(c, 0.0) for c in configs]
    _fly(together)
    _fly(alone)
    for a, b in zip(together, alone, strict=True):
        np.testing.assert_allclose(a.position, b.position, rtol=0, atol=1e-12)
        np.testing.assert_allclose(a.velocity, b.velocity, rtol=0, atol=1e-12)
        np.testing.assert_allclose(a.ground_velocity, b.ground_velocity, rtol=0, atol=1e-12)
        assert a.yaw == pytest.approx(b.yaw, abs=1e-12)
        assert (a.mode, a.armed, a.counters) == (b.mode, b.armed, b.counters)
    # The script did what it says: vehicles moved, 2 turned, 3 lost OFFBOARD, 4 stayed.
    assert together[0].position[0, 0] > 6.0 and together[0].mode == PX4_OFFBOARD
    assert together[1].yaw != 0.0 and together[1].max_xy_accel == 0.5
    assert together[2].mode == PX4_AUTO_LOITER and together[2].counters["offboard_loss"] == 1
    np.testing.assert_array_equal(together[3].position, [[12.0, -4.0]])


def test_a_fleet_refuses_vehicles_of_other_dynamics_or_rates():
    fleet = FleetPhysics(DYN, 200.0, 0.0)
    VehicleModel(VehicleConfig(agent_id=1, dynamics=DYN), 0.0, fleet)
    with pytest.raises(ConfigError, match="dynamics"):
        VehicleModel(VehicleConfig(agent_id=2, dynamics=DynamicsConfig()), 0.0, fleet)
    with pytest.raises(ConfigError, match="physics_hz"):
        VehicleModel(VehicleConfig(agent_id=3, dynamics=DYN, physics_hz=100.0), 0.0, fleet)


@pytest.mark.parametrize(("text", "ids"), [("3", [3]), ("1-4", [1, 2, 3, 4]),
                                           ("1,3,5-7", [1, 3, 5, 6, 7]), (" 2 - 3 ", [2, 3])])
def test_ids_of_a_fleet(text, ids):
    assert parse_ids(text) == ids


@pytest.mark.parametrize(("text", "says"), [("0-3", "within 1-255"), ("5-2", "within"),
                                            ("1-300", "within"), ("a-b", "not an id"),
                                            ("1-3,2", "repeat"), ("", "not an id")])
def test_bad_ids_name_the_flag(text, says):
    with pytest.raises(ConfigError, match=f"--id.*{says}"):
        parse_ids(text)


def test_a_fleet_takes_each_vehicles_key_and_ports_from_the_id(tmp_path):
    for i in (1, 2, 3):
        key = tmp_path / f"vehicle-{i}.key.hex"
        key.write_text(f"{i:02x}" * 32)
        key.chmod(0o600)
    configs, _ = fleet_configs_from_args([
        "--id", "1-3", "--scenario", "paper-consensus", "--port-base", "20000",
        "--signing-key-file", str(tmp_path / "vehicle-{id}.key.hex")])
    assert [c.agent_id for c in configs] == [1, 2, 3]
    assert [c.listen_address()[1] for c in configs] == [20040, 20041, 20042]
    assert [c.target_address()[1] for c in configs] == [20000, 20001, 20002]
    assert [c.signing_key for c in configs] == [f"{i:02x}" * 32 for i in (1, 2, 3)]
    sc = load_scenario("paper-consensus")
    assert [list(c.start) for c in configs] == sc.initial_positions[:3]


@pytest.mark.parametrize(("argv", "says"), [
    (["--listen", "127.0.0.1:9000"], "--listen: names one vehicle"),
    (["--start", "1", "2"], "--start: names one vehicle"),
    (["--signing-key-file", "/tmp/one.key"], "--signing-key-file: with several ids"),
])
def test_a_fleet_refuses_what_names_one_vehicle(argv, says):
    with pytest.raises(ConfigError, match=says):
        fleet_configs_from_args(["--id", "1-2", *argv])


@pytest.mark.parametrize("name", ["scale-consensus", "plume-consensus", "plume-formation",
                                  "paper-formation"])
@pytest.mark.parametrize("n", [1, 7, 64])
def test_a_resized_scenario_keeps_every_agent_reachable(name, n):
    base = load_scenario(name)
    sc = with_agents(base, n)
    assert sc.n_agents == n and with_agents(base, n) == sc  # deterministic
    g = Graph(np.array(sc.graph.adjacency, float), np.array(sc.graph.pinning, float))
    g.require_leader_reaches_all()
    starts = np.array(sc.initial_positions)
    if n > 1:
        gaps = np.linalg.norm(starts[:, None] - starts[None], axis=2) + 1e9 * np.eye(n)
        assert gaps.min() > 0.5  # nobody starts on top of another
    assert (sc.formation_offsets is None) == (base.formation_offsets is None)


def test_resizing_refuses_more_agents_than_mavlink_has_ids():
    with pytest.raises(ConfigError, match="--agents"):
        with_agents(load_scenario("scale-consensus"), 256)


def test_a_scenario_gives_each_vehicle_its_start_dynamics_and_origin_options_winning():
    scenario = load_scenario("paper-consensus")
    configs, _ = fleet_configs_from_args(["--id", "1-3", "--scenario", "paper-consensus",
                                          "--velocity-lag", "0.3"])
    for config in configs:
        assert config.start == tuple(scenario.initial_positions[config.agent_id - 1])
        assert config.origin == tuple(scenario.world.origin)
        assert config.dynamics.velocity_lag_s == 0.3  # the option, not the scenario's
        assert config.dynamics.drift == scenario.dynamics.drift
    one, _ = fleet_configs_from_args(["--id", "2", "--scenario", "paper-consensus",
                                      "--start", "7", "8"])
    assert [c.start for c in one] == [(7.0, 8.0)]
    with pytest.raises(ConfigError, match=f"--id 99: scenario 'paper-consensus' has "
                                          f"{scenario.n_agents} agents"):
        fleet_configs_from_args(["--id", "99", "--scenario", "paper-consensus"])


def test_ports_keep_px4s_convention_and_never_collide_up_to_255_vehicles():
    from swarm.mavlink.px4 import px4_sitl_ports

    assert [px4_sitl_ports(i) for i in (0, 1, 39)] == [(14540, 14580), (14541, 14581),
                                                       (14579, 14619)]
    ports = [p for i in range(255) for p in px4_sitl_ports(i, 20000)]
    assert len(set(ports)) == len(ports)


def test_due_says_when_a_vehicle_has_nothing_to_send_and_never_hides_a_message():
    """Stepped every physics step for 3 s, a vehicle sends exactly what it sends when
    tick() is called only where due() is true; and due() is false most of the steps."""
    dt = 1.0 / 200.0
    for sysid in (1, 5, 37):
        config = VehicleConfig(agent_id=sysid, dynamics=DYN)
        every, skipping = VehicleModel(config, 0.0), VehicleModel(config, 0.0)
        sent_every, sent_skipping, skipped = [], [], 0
        for k in range(1, 601):
            t = round(k * dt, 9)
            if k == 300:  # a GCS asks for ATTITUDE at 50 Hz: due at once, then at the rate
                ask = _command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                               mavlink.MAVLINK_MSG_ID_ATTITUDE, 20_000, target=sysid)
                every.handle(ask, t, GCS)
                skipping.handle(ask, t, GCS)
            sent_every += [(t, m.get_type()) for m in every.tick(t)]
            skipping._advance(t)
            if skipping.due(t):
                sent_skipping += [(t, m.get_type()) for m in skipping.tick(t)]
            else:
                skipped += 1
        assert sent_skipping == sent_every
        # 10 Hz for 1.5 s, then 50 Hz for 1.5 s
        assert sum(1 for _, kind in sent_every if kind == "ATTITUDE") >= 10 * 1.4 + 50 * 1.4
        assert skipped > 400  # of 600 steps: the fleet passes over this vehicle in most
