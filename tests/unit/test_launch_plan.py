"""A launch's plan: every member's command line, decided before a process starts.

`swarm launch` and `swarm bench system` start their members from these command lines,
so they are checked here without starting anything: ids, ports, fleets, credentials.
"""

from __future__ import annotations

import numpy as np
import pytest

from swarm.app import launcher
from swarm.app.launcher import AGENT_NICE, LaunchOptions, Member, plan_launch
from swarm.app.scenarios import load_scenario
from swarm.core.errors import ConfigError
from swarm.net.messages import AgentState

ROUTER_PORT, PORT_BASE = 47001, 31000


def _plan(tmp_path, scenario="plume-consensus", agents=None, credentials=None, **options):
    sc = load_scenario(scenario, agents=agents)
    opts = LaunchOptions(scenario=scenario, agents=agents, insecure=credentials is None,
                         **options)
    return plan_launch(opts, sc, tmp_path / "run", router_port=ROUTER_PORT,
                       port_base=PORT_BASE, credentials=credentials, cpus=2)


def _flag(member: Member, flag: str) -> str:
    """The value after flag on member's command line (exactly one such flag)."""
    args = list(member.args)
    assert args.count(flag) == 1, (flag, args)
    return args[args.index(flag) + 1]


def test_an_insecure_plan_runs_an_open_router_and_every_member_connects_to_it(tmp_path):
    plan = _plan(tmp_path)
    assert plan.endpoint == f"tcp/127.0.0.1:{ROUTER_PORT}"
    router = plan.router()
    assert router.args[:3] == ("-m", "swarm", "router")
    assert _flag(router, "--listen") == plan.endpoint and "--insecure" in router.args
    epoch = 1.8e9 + 0.25
    members = [plan.plume_server(epoch), *plan.vehicle_members(epoch),
               *plan.agent_members(epoch)]
    assert [m.name for m in members] == ["plume", "vehicles", "agent1", "agent2", "agent3",
                                         "agent4"]
    scenario = str((tmp_path / "run" / "scenario.toml").resolve())
    for m in members:
        assert _flag(m, "--scenario") == scenario
        assert _flag(m, "--epoch") == repr(epoch) and _flag(m, "--time-scale") == "2.0"
        assert "--credentials" not in m.args and "--signing-key-file" not in m.args
    for m in [members[0], *members[2:]]:  # every Zenoh member, as a client of the router
        assert _flag(m, "--connect") == plan.endpoint and _flag(m, "--mode") == "client"
    assert _flag(members[1], "--id") == "1-4" and _flag(members[1], "--port-base") == "31000"
    for aid, agent in enumerate(members[2:], start=1):
        assert agent.args[2] == "agent" and _flag(agent, "--id") == str(aid)
        assert _flag(agent, "--port-base") == str(PORT_BASE)
        assert _flag(agent, "--stats-file") == str(tmp_path / "run" / "logs" /
                                                   f"agent{aid}.json")
        assert agent.nice == 0 and "--duration" not in agent.args


def test_a_secure_plan_passes_each_member_its_credentials_and_its_own_vehicle_key(tmp_path):
    cred = tmp_path / "run" / "credentials"
    plan = _plan(tmp_path, credentials=cred)
    assert plan.endpoint == f"tls/127.0.0.1:{ROUTER_PORT}"
    router = plan.router()
    assert _flag(router, "--credentials") == str(cred) and "--insecure" not in router.args
    fleet, = plan.vehicle_members(0.0)
    assert _flag(fleet, "--signing-key-file") == str(cred / "vehicle-{id}.key.hex")
    for aid in (1, 4):
        agent = plan.agent(aid, 0.0)
        assert _flag(agent, "--credentials") == str(cred)
        assert _flag(agent, "--signing-key-file") == str(cred / f"vehicle-{aid}.key.hex")
    assert _flag(plan.plume_server(0.0), "--credentials") == str(cred)
    each = _plan(tmp_path, credentials=cred, vehicles="each").vehicle_members(0.0)
    assert [_flag(v, "--signing-key-file") for v in each] == [
        str(cred / f"vehicle-{i}.key.hex") for i in range(1, 5)]


def test_vehicles_fly_in_fleets_of_up_to_32_or_each_in_its_own_process(tmp_path):
    fleets = _plan(tmp_path, "scale-consensus", agents=70).vehicle_members(0.0)
    assert [(m.name, _flag(m, "--id")) for m in fleets] == [
        ("vehicles1-32", "1-32"), ("vehicles33-64", "33-64"), ("vehicles65-70", "65-70")]
    each = _plan(tmp_path, "scale-consensus", agents=5, vehicles="each").vehicle_members(0.0)
    assert [(m.name, _flag(m, "--id")) for m in each] == [
        (f"vehicle{i}", str(i)) for i in range(1, 6)]
    assert all(m.nice == 0 for m in fleets + each)  # the simulated hardware never waits


def test_agents_of_a_large_swarm_are_niced_unless_told_otherwise(tmp_path):
    large = _plan(tmp_path, "scale-consensus", agents=16)
    assert {m.nice for m in large.agent_members(0.0)} == {AGENT_NICE}
    told = _plan(tmp_path, "scale-consensus", agents=16, agent_nice=3)
    assert {m.nice for m in told.agent_members(0.0)} == {3}
    assert {m.nice for m in _plan(tmp_path).agent_members(0.0)} == {0}


def test_absent_agents_get_no_process_but_their_vehicles_do_and_the_join_info_says_how(
        tmp_path):
    cred = tmp_path / "run" / "credentials"
    plan = _plan(tmp_path, credentials=cred, absent="2,4")
    assert plan.present == (1, 3) and plan.absent == (2, 4)
    assert [m.name for m in plan.agent_members(0.0)] == ["agent1", "agent3"]
    fleet, = plan.vehicle_members(0.0)
    assert _flag(fleet, "--id") == "1-4"
    info = plan.join_info(12.5)
    assert info["absent"] == [2, 4] and info["epoch"] == 12.5
    assert info["endpoint"] == plan.endpoint and info["port_base"] == PORT_BASE
    command = info["agent_command"]
    assert command[:4] == ["swarm", "agent", "--id", "N"]
    assert command[command.index("--credentials") + 1] == str(cred.resolve())
    assert command[command.index("--signing-key-file") + 1] == str(
        cred.resolve() / "vehicle-N.key.hex")
    # it ends with the launch (the launcher's own agents are stopped by the launcher)
    assert float(command[command.index("--duration") + 1]) == plan.scenario.duration_s
    open_info = _plan(tmp_path, absent="3").join_info(0.0)
    assert open_info["credentials"] is None and "--credentials" not in open_info["agent_command"]
    with pytest.raises(ConfigError, match="--absent"):
        _plan(tmp_path, absent="1-4")


def test_a_fixed_mode_plan_has_no_plume_server_and_bench_agents_stop_by_themselves(tmp_path):
    sc = load_scenario("paper-consensus")
    plan = plan_launch(LaunchOptions(scenario="paper-consensus", insecure=True), sc, tmp_path,
                       router_port=ROUTER_PORT, port_base=PORT_BASE, credentials=None,
                       agent_duration_s=15.0)
    assert plan.plume_server(0.0) is None
    assert _flag(plan.agent(2, 0.0), "--duration") == "15.0"


def test_the_start_waits_longer_for_a_larger_swarm_on_fewer_cores():
    assert launcher.startup_delay_s(4, 2) == launcher.STARTUP_DELAY_S
    assert launcher.startup_delay_s(64, 2) > launcher.startup_delay_s(64, 8) > \
        launcher.startup_delay_s(4, 8)


def _state(aid: int, position) -> AgentState:
    return AgentState(agent_id=aid, sender=aid, seq=1, stamp=1.0, position=position,
                      velocity=[0.0, 0.0], reference=[0.0, 0.0], tracking_error=[0.0, 0.0],
                      jacobi_term=[0.0, 0.0])


def test_the_progress_line_gives_the_spread_about_the_formation_and_who_is_missing():
    sc = load_scenario("plume-consensus")
    latest = {1: _state(1, [3.0, 4.0]), 2: _state(2, [3.0, -4.0])}
    line = launcher.progress_line(5.04, sc, [1, 2, 4], latest, np.zeros((4, 2)),
                                  np.zeros(2))
    assert "t =    5.0 / " in line and "connected [1, 2, 4]" in line
    assert "spread   4.00 m" in line and "max distance to source   5.00 m" in line
    assert "waiting for agents" in launcher.progress_line(-1.0, sc, [], {}, np.zeros((4, 2)),
                                                          np.zeros(2))
    big = load_scenario("scale-consensus", agents=20)
    line = launcher.progress_line(0.0, big, list(range(1, 11)), {}, np.zeros((20, 2)),
                                  np.zeros(2))
    assert "connected 10/20 (missing [11, 12, 13, 14, 15, 16, 17, 18] ...)" in line
