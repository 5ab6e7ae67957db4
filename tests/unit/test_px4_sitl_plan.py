"""PX4 SITL in a launch's plan, checked without a process: the build's discovery and its
runnable copy (on a fake build in a temporary directory), each instance's command line,
environment and ports (also from instance 10 on), homes from the world origin, and the
options `--vehicles px4` takes and refuses."""

from __future__ import annotations

import os
import stat
from pathlib import Path

import pytest
from pydantic import ValidationError

from swarm.app import px4_sitl
from swarm.app.launcher import PX4_BOOT_S, LaunchOptions, Member, build_parser, plan_launch
from swarm.app.px4_sitl import (
    Px4Instance,
    check_build,
    find_build,
    fresh_workdirs,
    patch_offboard_ports,
    plan_instances,
    runnable_copy,
)
from swarm.app.scenarios import load_scenario
from swarm.app.shell import parse_model
from swarm.core.errors import ConfigError
from swarm.core.geodesy import Geodetic, to_ned

# The lines of PX4's etc/init.d-posix/px4-rc.mavlink that choose the offboard ports
# (PX4 main 02e73e3b), as PX4 ships them.
MAVLINK_RC = """#!/bin/sh
# shellcheck disable=SC2154

udp_offboard_port_local=$((14580+px4_instance))
udp_offboard_port_remote=$((14540+px4_instance))
[ "$px4_instance" -gt 9 ] && udp_offboard_port_remote=14549 """ + (
    "# use the same ports for more than 10 instances to avoid port overlaps") + """
udp_gcs_port_local=$((18570+px4_instance))

# API/Offboard link
mavlink start -x -u $udp_offboard_port_local -r 4000000 -f -m onboard -o $udp_offboard_port_remote
"""
ROUTER_PORT = 47001


def _fake_build(root: Path, px4: bytes = b"\x7fELF px4 binary") -> Path:
    """A directory shaped like a PX4 SITL build, read-only as the shared one is, its
    aliases flattened into plain files saying px4."""
    (root / "bin").mkdir(parents=True)
    (root / "etc" / "init.d-posix").mkdir(parents=True)
    (root / "bin" / "px4").write_bytes(px4)
    for alias in ("px4-param", "px4-commander", "px4-shutdown"):
        (root / "bin" / alias).write_text("px4")
    (root / "bin" / "px4-alias.sh").write_text("#!/bin/sh\nalias param='px4-param'\n")
    (root / "etc" / "init.d-posix" / "rcS").write_text("#!/bin/sh\n. px4-rc.mavlink\n")
    (root / "etc" / "init.d-posix" / "px4-rc.mavlink").write_text(MAVLINK_RC)
    for path in root.rglob("*"):
        path.chmod(0o555 if path.is_dir() else 0o444)
    return root


def _plan(tmp_path, scenario="plume-consensus+", agents=None, credentials=None, **options):
    sc = load_scenario(scenario, agents=agents)
    opts = LaunchOptions(scenario=scenario, agents=agents, insecure=credentials is None,
                         vehicles="px4", **options)
    return plan_launch(opts, sc, tmp_path / "run", router_port=ROUTER_PORT, port_base=31000,
                       credentials=credentials, cpus=2, px4=tmp_path / "px4-copy")


def _flag(member: Member, flag: str) -> str:
    args = list(member.args)
    assert args.count(flag) == 1, (flag, args)
    return args[args.index(flag) + 1]


# -- the build --------------------------------------------------------------------------


def test_the_build_comes_from_the_option_else_the_environment_else_a_clear_error(tmp_path):
    build = _fake_build(tmp_path / "build")
    assert find_build(str(build), environ={}) == build.resolve()
    assert find_build(None, environ={px4_sitl.ENV_VAR: str(build)}) == build.resolve()
    with pytest.raises(ConfigError, match=r"--px4 DIR or set PX4_SITL_DIR"):
        find_build(None, environ={})
    with pytest.raises(ConfigError, match="not a directory"):
        find_build(tmp_path / "nowhere", environ={})


def test_a_build_without_its_binary_or_startup_scripts_is_named_with_what_is_missing(tmp_path):
    (tmp_path / "half" / "bin").mkdir(parents=True)
    (tmp_path / "half" / "bin" / "px4").write_bytes(b"px4")
    with pytest.raises(ConfigError) as err:
        check_build(tmp_path / "half")
    message = str(err.value)
    assert "etc/init.d-posix/rcS" in message and "etc/init.d-posix/px4-rc.mavlink" in message
    assert "bin/px4," not in message  # the binary is there


def test_every_instance_sends_its_offboard_link_to_its_own_port_in_the_patched_rc():
    def code(text: str) -> list[str]:
        return [line for line in text.splitlines() if not line.lstrip().startswith("#")]

    patched = patch_offboard_ports(MAVLINK_RC)
    assert not any("14549" in line for line in code(patched))
    assert "udp_offboard_port_remote=$((14540+px4_instance))" in code(patched)
    # Only the line of 14549 went (a comment says why in its place).
    assert code(patched) == [line for line in code(MAVLINK_RC) if "14549" not in line]
    assert "odor-swarm" in patched
    assert patch_offboard_ports(patched) == patched  # patching twice changes nothing
    assert patch_offboard_ports("mavlink start -u 14580\n") == "mavlink start -u 14580\n"
    with pytest.raises(ConfigError, match="px4-rc.mavlink: .*14549"):
        patch_offboard_ports('udp_offboard_port_remote=14549\n')


def test_the_runnable_copy_restores_the_aliases_patches_the_ports_and_is_made_once(tmp_path):
    build = _fake_build(tmp_path / "build")
    cache = tmp_path / "cache"
    copy = runnable_copy(build, cache)
    assert copy.parent == cache
    for alias in ("px4-param", "px4-commander", "px4-shutdown"):
        assert (copy / "bin" / alias).is_symlink()
        assert os.readlink(copy / "bin" / alias) == "px4"
    assert not (copy / "bin" / "px4-alias.sh").is_symlink()  # a script, not an alias
    assert (copy / "bin" / "px4").stat().st_mode & stat.S_IXUSR
    rc = (copy / "etc" / "init.d-posix" / "px4-rc.mavlink").read_text()
    assert rc == patch_offboard_ports(MAVLINK_RC)
    assert (build / "bin" / "px4-param").read_text() == "px4"  # the build is left alone
    marker = next(copy.glob(".complete"))
    mtime = marker.stat().st_mtime_ns
    assert runnable_copy(build, cache) == copy and marker.stat().st_mtime_ns == mtime
    assert [p.name for p in cache.iterdir()] == [copy.name]  # no copy left aside


def test_a_changed_build_gets_a_copy_of_its_own(tmp_path):
    first = runnable_copy(_fake_build(tmp_path / "a"), tmp_path / "cache")
    second = runnable_copy(_fake_build(tmp_path / "b", px4=b"\x7fELF px4, rebuilt"),
                           tmp_path / "cache")
    assert first != second
    assert (second / "bin" / "px4").read_bytes() == b"\x7fELF px4, rebuilt"


def test_fresh_working_dirs_forget_the_last_runs_parameters(tmp_path):
    inst = Px4Instance(1, 0, Geodetic(30.0, 76.0, 350.0), tmp_path / "px4" / "0")
    inst.workdir.mkdir(parents=True)
    (inst.workdir / "parameters.bson").write_bytes(b"old")
    fresh_workdirs([inst])
    assert inst.workdir.is_dir() and not any(inst.workdir.iterdir())


# -- the instances in the plan ----------------------------------------------------------


def test_each_agent_gets_a_px4_instance_with_its_command_line_and_environment(tmp_path):
    plan = _plan(tmp_path)
    members = plan.vehicle_members(1.8e9)
    assert [m.name for m in members] == ["px4-1", "px4-2", "px4-3", "px4-4"]
    for n, member in enumerate(members):
        assert member.program == str(tmp_path / "px4-copy" / "bin" / "px4")
        workdir = tmp_path / "run" / "px4" / str(n)
        assert member.args == ("-d", "-i", str(n), "-w", str(workdir),
                               str(tmp_path / "px4-copy" / "etc"))
        env = dict(member.env)
        assert env["PX4_SIM_MODEL"] == "sihsim_quadx" and env["PX4_SIMULATOR"] == "sihsim"
        assert env["PX4_PARAM_SDLOG_BACKEND"] == "0"  # no ULog of every flight
        assert env["PX4_PARAM_MAV_SYS_ID"] == str(n + 1)
        assert "--epoch" not in member.args and member.nice == 0
    assert plan.time_scale == 1.0


def test_homes_are_the_agents_starts_carried_from_the_world_origin(tmp_path):
    plan = _plan(tmp_path)
    sc = plan.scenario
    origin = Geodetic(*sc.world.origin)
    for member, start in zip(plan.vehicle_members(0.0), sc.initial_positions, strict=True):
        env = dict(member.env)
        home = Geodetic(float(env["PX4_HOME_LAT"]), float(env["PX4_HOME_LON"]),
                        float(env["PX4_HOME_ALT"]))
        north, east, down = to_ned(origin, home)
        # 9 decimals of a degree are 0.1 mm: the home is the start, on the ground.
        assert north == pytest.approx(start[0], abs=1e-3)
        assert east == pytest.approx(start[1], abs=1e-3)
        assert down == pytest.approx(0.0, abs=1e-3)
    assert len({dict(m.env)["PX4_HOME_LAT"] for m in plan.vehicle_members(0.0)}) == 4


def test_a_world_origin_elsewhere_moves_every_home(tmp_path):
    sc = load_scenario("plume-consensus+")
    moved = sc.model_copy(update={"world": sc.world.model_copy(
        update={"origin": (47.3977, 8.5456, 488.0)})})
    first, = plan_instances(moved, 0, tmp_path, agent_ids=[1])
    assert first.home.alt == 488.0
    assert to_ned(Geodetic(47.3977, 8.5456, 488.0), first.home)[:2] == pytest.approx(
        tuple(sc.initial_positions[0]), abs=1e-6)


def test_agents_talk_to_their_own_instances_ports_unsigned_but_over_zenoh_tls(tmp_path):
    cred = tmp_path / "run" / "credentials"
    plan = _plan(tmp_path, credentials=cred)
    for aid in range(1, 5):
        agent = plan.agent(aid, 0.0)
        assert _flag(agent, "--mavlink-listen") == f"127.0.0.1:{14540 + aid - 1}"
        assert _flag(agent, "--vehicle") == f"127.0.0.1:{14580 + aid - 1}"
        assert "--signing-key-file" not in agent.args
        assert _flag(agent, "--credentials") == str(cred)
        assert _flag(agent, "--connect") == plan.endpoint.replace("tcp/", "tls/")
    command = plan.join_info(0.0)["agent_command"]
    assert "--signing-key-file" not in command and "--credentials" in command
    assert command[command.index("--port-base") + 1] == "14540"


def test_agents_from_the_tenth_on_keep_ports_of_their_own(tmp_path):
    plan = _plan(tmp_path, "scale-consensus", agents=12)
    listen = [_flag(plan.agent(aid, 0.0), "--mavlink-listen") for aid in range(1, 13)]
    assert listen == [f"127.0.0.1:{14540 + n}" for n in range(12)]  # not 14549 from 10 on
    assert _flag(plan.agent(12, 0.0), "--vehicle") == "127.0.0.1:14591"
    assert [m.args[2] for m in plan.vehicle_members(0.0)] == [str(n) for n in range(12)]


def test_a_first_instance_shifts_every_instance_and_its_ports(tmp_path):
    plan = _plan(tmp_path, px4_instance=5)
    assert plan.port_base == 14545
    assert [m.args[2] for m in plan.vehicle_members(0.0)] == ["5", "6", "7", "8"]
    agent = plan.agent(2, 0.0)
    assert _flag(agent, "--mavlink-listen") == "127.0.0.1:14546"
    assert _flag(agent, "--vehicle") == "127.0.0.1:14586"
    # The vehicle answers to the agent's id whatever its instance.
    assert dict(plan.vehicle_members(0.0)[1].env)["PX4_PARAM_MAV_SYS_ID"] == "2"
    with pytest.raises(ConfigError, match="--px4-instance: instances 30..41"):
        _plan(tmp_path, "scale-consensus", agents=12, px4_instance=30)


def test_the_start_up_waits_for_px4s_boot_beside_the_take_off(tmp_path):
    sc = load_scenario("plume-consensus+")
    sim = plan_launch(LaunchOptions(insecure=True, time_scale=1.0), sc, tmp_path / "sim",
                      router_port=ROUTER_PORT, port_base=31000, credentials=None, cpus=2)
    assert _plan(tmp_path).startup_delay_s == pytest.approx(sim.startup_delay_s + PX4_BOOT_S)


def test_px4_vehicles_fly_at_time_scale_1_and_refuse_another(tmp_path):
    assert LaunchOptions(vehicles="px4").time_scale == 1.0
    assert LaunchOptions().time_scale == 2.0  # the simulated vehicles' default is kept
    with pytest.raises(ValidationError, match=r"--time-scale: .*must be 1 \(got 2\).*"
                       "PX4_SIM_SPEED_FACTOR"):
        LaunchOptions(vehicles="px4", time_scale=2.0)
    with pytest.raises(ValidationError, match="--port-base: PX4 SITL's ports"):
        LaunchOptions(vehicles="px4", port_base=20000)
    with pytest.raises(ValidationError, match="--px4, --px4-instance: for --vehicles px4 only"):
        LaunchOptions(px4="/somewhere")
    parser, specs = build_parser()
    opts, _ = parse_model(LaunchOptions, parser, specs, ["--vehicles", "px4", "--px4", "D"],
                          environ={})
    assert (opts.vehicles, opts.px4, opts.time_scale) == ("px4", "D", 1.0)
    with pytest.raises(ConfigError, match="--time-scale: .*got 4"):
        parse_model(LaunchOptions, parser, specs,
                    ["--vehicles", "px4", "--time-scale", "4"], environ={})


def test_a_px4_plan_needs_its_build():
    sc = load_scenario("plume-consensus+")
    with pytest.raises(ConfigError, match="--vehicles px4: no PX4 SITL build"):
        plan_launch(LaunchOptions(vehicles="px4", insecure=True), sc, Path("run"),
                    router_port=ROUTER_PORT, port_base=31000, credentials=None)
