"""`swarm bench system`: its per-node run is a launch's fleet of FLEET_SIZE with the agents
absent flown by the setpoint driver, its tick-logic floor does an agent's tick work, and
its figures (the agent's floor, the CPU per received state, the vehicle's share, the
verdict) are the arithmetic they name."""

from __future__ import annotations

import json
import os
import threading
import time

import pytest

from swarm.app.launcher import (
    FLEET_SIZE,
    LaunchOptions,
    plan_launch,
    startup_delay_s,
    takeoff_allowance_s,
)
from swarm.bench import system
from swarm.mavlink.codec import decode_datagram, new_codec
from swarm.mavlink.fake import InMemoryVehicleLink
from swarm.net.messages import AgentState
from swarm.runtime import agent_logic


def test_the_tick_logic_decodes_a_neighbour_and_packs_the_controllers_command():
    sc = system.bench_scenario(4, 50.0)
    heard = agent_logic.agent_context(sc, 2).heard_ids
    state, frame = system.tick_logic(sc, 2)()
    assert isinstance(state, AgentState) and state.agent_id == heard[0]
    msgs, dropped = decode_datagram(new_codec(1, 1), frame)
    assert not dropped and [m.get_type() for m in msgs] == ["SET_POSITION_TARGET_LOCAL_NED"]
    # The command the controller computed for agent 2 from that neighbour, not zeros.
    memory = agent_logic.initial_memory(sc, 2, [1.0, 2.0])
    _, out = agent_logic.control_step(sc, 2, memory, 0.2, (1.0, 2.0), {heard[0]: state})
    assert (msgs[0].vx, msgs[0].vy) == pytest.approx((out.ux, out.uy), rel=1e-6)
    assert abs(msgs[0].vx) + abs(msgs[0].vy) > 0.0
    assert msgs[0].z == -5.0  # at the held altitude, as the agent's setpoints fly


def test_the_logic_floor_writes_its_ticks_and_each_cost(tmp_path):
    out = tmp_path / "logic.json"
    # t = 0 after the floor's start-up (its scenario, its warm-up ticks): 0.6 s at 50 Hz.
    assert system._logic_floor(50.0, time.time() + 1.0, 0.6, str(out), back_to_back=200) == 0
    figures = json.loads(out.read_text())
    assert 29 <= figures["ticks"] <= 31
    assert figures["us_per_tick_back_to_back"] > 0.0
    # The logic between the clock's two reads is part of its loop's tick, never more.
    assert 0.0 < figures["us_per_tick_at_rate"] <= figures["us_per_loop_tick_at_rate"]
    assert 0.0 < figures["cpu_fraction"] < 1.0


def _row(**over):
    row = {"floor_put": {"cpu_fraction_steady": 0.0050},
           "floor_rx": {"cpu_fraction_steady": 0.0200, "received_per_s_steady": 200.0},
           "floor_rx_raw": {"cpu_fraction_steady": 0.0130, "received_per_s_steady": 200.0},
           "floor_logic": {"cpu_fraction_steady": 0.0110},
           "floor_loop": {"cpu_fraction_steady": 0.0035},
           "in_neighbours_by_id": {"1": 0, "2": 1, "3": 1},
           "states_per_s_by_id": {"1": 0.0, "2": 50.0, "3": 48.0}}
    row.update(over)
    return row


def test_a_state_costs_the_receiving_floor_less_its_twin_over_the_states_it_took():
    figures = system.floor_figures(_row())
    assert figures["state_us"] == pytest.approx((0.0200 - 0.0050) / 200.0 * 1e6)  # 75 us
    assert figures["state_us_raw"] == pytest.approx((0.0130 - 0.0050) / 200.0 * 1e6)
    # One put + the logic beyond the bare loop + the hearing agents' 49 states/s at 75 us.
    assert figures["agent_floor_fraction"] == pytest.approx(
        0.0050 + (0.0110 - 0.0035) + 49.0 * 75e-6)
    assert system.agent_floor_fraction(_row()) == figures["agent_floor_fraction"]


def test_a_floor_that_wrote_nothing_or_received_nothing_gives_no_figure():
    assert system.floor_figures(_row(floor_rx=None))["state_us"] is None
    assert system.floor_figures(_row(floor_rx=None))["agent_floor_fraction"] is None
    silent = {"cpu_fraction_steady": 0.01, "received_per_s_steady": None}
    assert system.floor_figures(_row(floor_rx_raw=silent))["state_us_raw"] is None
    assert system.floor_figures(_row(floor_logic=None))["agent_floor_fraction"] is None


def _stats(ticks=400, hz=50.0, messages=0):
    return {"ticks": ticks, "achieved_hz_wall": hz, "neighbour_messages": messages,
            "jitter_ms_p50": 0.1, "jitter_ms_p99": 1.0, "overruns": 0,
            "neighbour_latency_ms_p50": 1.0 if messages else None,
            "neighbour_latency_ms_p99": 2.0 if messages else None,
            "put_latency_ms_p50": 0.8 if messages else None,
            "put_latency_ms_p99": 1.5 if messages else None,
            "publish_lag_ms_p50": 0.3, "max_rss_mb": 60.0,
            "position_age_ms_p50": 10.0 + messages / 100, "position_age_ms_p99": 30.0,
            **({"arrival_latency_ms_p50": 0.5, "arrival_latency_ms_p99": 0.9} if messages
               else {})}


def test_the_node_is_the_hearing_agents_cpu_and_the_fleets_cpu_over_its_vehicles():
    stats = {1: _stats(), 2: _stats(messages=400), 3: _stats(messages=400),
             4: _stats(messages=400)}
    cpu = {"agent1": 0.020, "agent2": 0.030, "agent3": 0.032, "agent4": 0.034,
           "vehicles": 0.32, "router": 0.02, "driver": 0.5, "floor_put": 0.005}
    rss = {"vehicles": 90.0}
    r = system.swarm_figures(stats, 8.0, 50.0, cpu, rss, 32, {1: 0, 2: 1, 3: 1, 4: 1})
    assert r["vehicle_cpu_fraction"] == pytest.approx(0.01)  # 32 vehicles, not 4 agents
    assert r["agent_cpu_fraction_hearing"] == pytest.approx(0.032)  # agents 2-4
    assert r["agent_cpu_fraction"] == pytest.approx(0.029)  # all four
    assert r["node_cpu_fraction"] == pytest.approx(0.042)
    assert r["states_per_s_by_id"] == {"1": 0.0, "2": 50.0, "3": 50.0, "4": 50.0}
    # (mean of the hearing - the deaf one) / the 50 states a second more.
    assert r["state_us_from_agents"] == pytest.approx((0.032 - 0.020) / 50.0 * 1e6)
    assert r["agents_flown"] == 4 and r["fleet_vehicles"] == 32
    assert (r["position_age_ms_p50"], r["position_age_ms_p99"]) == (14.0, 30.0)
    # put -> arrived from the agents that heard one (a stats file without it: None).
    assert (r["arrival_latency_ms_p50"], r["arrival_latency_ms_p99"]) == (0.5, 0.9)
    for s in stats.values():
        s.pop("arrival_latency_ms_p50", None)
    assert system.swarm_figures(stats, 8.0, 50.0, cpu, rss, 32, {1: 0, 2: 1, 3: 1, 4: 1})[
        "arrival_latency_ms_p50"] is None


def _steady_row(**over):
    row = {"control_hz": 50.0, "duration_s": 8.0, "fleet_vehicles": 32,
           "node_cpu_fraction": 0.031, "floor_logic": {"us_per_tick_at_rate": 150.0},
           "state_us": 80.0, "ticks_by_id": {"1": 300, "2": 299},
           "driver": {"vehicles": 28, "aloft": 28, "all_aloft_at_s": -1.0,
                      "flying_at_steady_end": 28, "failed": {}}}
    row.update(over)
    return row


def test_the_verdict_holds_each_figure_to_issue_26s_target():
    row = _steady_row()
    (node, tick, state) = system.verdict(row)
    assert node[1:] == (pytest.approx(3.1), 3.0, False) and "fleet of 32" in node[0]
    assert tick[1:] == (150.0, 200.0, True)
    assert state[1:] == (80.0, 80.0, True)
    assert [v[3] for v in system.verdict({**row, "state_us": None, "floor_logic": None})] \
        == [False, None, None]


def test_a_run_whose_take_offs_ran_into_its_window_is_not_judged():
    assert system.steady_faults(_steady_row()) == []
    # The window from t = 2 s of an 8 s run at 50 Hz needs 0.97 x 300 = 291 ticks.
    late = _steady_row(ticks_by_id={"1": 300, "2": 250, "3": 120})
    (fault,) = system.steady_faults(late)
    assert "agents 2, 3 ticked 120 times or fewer" in fault and "291" in fault
    assert [v[3] for v in system.verdict(late)] == [None, None, None]
    driver = _steady_row()["driver"]
    for bad, words in (({**driver, "all_aloft_at_s": 5.3}, "28/28 vehicles in OFFBOARD by t = 5.3"),
                       ({**driver, "aloft": 27, "all_aloft_at_s": None,
                         "failed": {"9": "arm: denied"}}, "arm: denied"),
                       ({**driver, "flying_at_steady_end": 26}, "26/28"),
                       (None, "wrote no figures")):
        (fault,) = system.steady_faults(_steady_row(driver=bad))
        assert words in fault
    no_driver = _steady_row()
    del no_driver["driver"]  # a swarm of its own size: nothing to drive
    assert system.steady_faults(no_driver) == []


def _plan(tmp_path, monkeypatch, fleet_of):
    monkeypatch.setattr(system, "free_tcp_port", lambda: 7447)
    monkeypatch.setattr(system, "free_udp_base", lambda n: 20000)
    return system.swarm_plan(system.NODE_AGENTS, 50.0, 8.0, tmp_path, fleet_of=fleet_of)


def test_the_per_node_run_is_a_launch_of_a_whole_fleet_with_the_other_vehicles_driven(
        tmp_path, monkeypatch):
    plan = _plan(tmp_path, monkeypatch, FLEET_SIZE)
    assert plan.scenario.n_agents == FLEET_SIZE
    assert plan.present == (1, 2, 3, 4) and plan.absent == tuple(range(5, FLEET_SIZE + 1))
    (fleet,) = plan.vehicle_members(0.0)  # one fleet process of every vehicle
    assert fleet.args[fleet.args.index("--id") + 1] == f"1-{FLEET_SIZE}"
    assert [m.name for m in plan.agent_members(0.0)] == ["agent1", "agent2", "agent3",
                                                         "agent4"]
    driver = system.driver_member(plan, 1.8e9, 8.0)
    assert driver.args[3:6] == (str(plan.scenario_file), "20000",
                                ",".join(map(str, range(5, FLEET_SIZE + 1))))
    # Its start-up allowance is the launch's rule for the processes it starts (4 agents,
    # the driver and the others named), not for 32 agents, and the settling asked for.
    cpus = os.cpu_count() or 1
    take_off = takeoff_allowance_s(plan.scenario)
    assert plan.startup_delay_s == pytest.approx(startup_delay_s(5, cpus) + take_off)
    busier = system.swarm_plan(4, 50.0, 8.0, tmp_path / "busy", fleet_of=FLEET_SIZE, others=9,
                               settle_s=4.0)
    assert busier.startup_delay_s == pytest.approx(startup_delay_s(14, cpus) + take_off + 4.0)
    whole = plan_launch(LaunchOptions(scenario=str(plan.scenario_file), insecure=True),
                        plan.scenario, tmp_path, router_port=7447, port_base=20000,
                        credentials=None, cpus=cpus)
    assert plan.startup_delay_s < whole.startup_delay_s  # the launch of 32 agents waits more
    # A swarm of its own size has no driver.
    assert system.driver_member(_plan(tmp_path / "own", monkeypatch, None), 0.0, 8.0) is None


def test_each_process_of_the_run_gets_the_arguments_its_flag_takes(tmp_path, monkeypatch):
    plan = _plan(tmp_path, monkeypatch, FLEET_SIZE)
    members = [*system.floor_members(plan, 1.8e9, 8.0), system.driver_member(plan, 1.8e9, 8.0)]
    assert [m.name for m in members] == [*system.NODE_FLOORS, "driver"]
    targets = {"--bare-loop": "_bare_loop", "--cold-listener": "_cold_listener",
               "--zenoh-floor": "_zenoh_floor", "--logic-floor": "_logic_floor",
               "--setpoint-driver": "_setpoint_driver"}
    seen = {}
    for member in members:
        assert member.args[:2] == ("-m", "swarm.bench.system") and member.nice == 0
        flag = member.args[2]

        def run(*args, _name=member.name):
            seen[_name] = args
            return 0

        monkeypatch.setattr(system, targets[flag], run)
        assert system.main(list(member.args[2:])) == 0
    logs = plan.logs
    assert seen["floor_loop"] == (50.0, 1.8e9, 8.0, str(logs / "floor_loop.json"))
    assert seen["floor_loop_physics"][0] == 200.0
    heard = "1,2,3,4"
    for name, variant in (("floor_session", "idle"), ("floor_put", "put"),
                          ("floor_rx", "receive"), ("floor_rx_raw", "raw-receive")):
        assert seen[name] == (variant, 50.0, 1.8e9, 8.0, str(logs / f"{name}.json"),
                              plan.endpoint, heard)
    assert seen["floor_listener"][-1] == plan.endpoint
    assert seen["driver"][1:3] == (20000, ",".join(map(str, plan.absent)))
    assert system.floor_members(plan, 0.0, 8.0, system.SEARCH_FLOORS)[0].name == "floor_loop"


def test_a_run_too_short_for_its_steady_state_or_a_bad_settling_is_refused(capsys):
    assert system.main(["--duration", "2"]) == 2
    assert "--duration" in capsys.readouterr().err
    assert system.main(["--settle", "-1"]) == 2
    assert "--settle" in capsys.readouterr().err


def test_the_driver_takes_a_vehicle_up_and_keeps_it_flying_in_offboard():
    sc = system.bench_scenario(FLEET_SIZE, 50.0)
    aid = 7
    link = InMemoryVehicleLink(aid, start=tuple(sc.initial_positions[aid - 1])).open()
    driver = system.SetpointDriver(sc, {aid: link}, heartbeat_timeout_s=5.0)
    driver.take_off(aid, threading.Event())
    assert driver.aloft == [aid] and not driver.failed
    flight, before = driver.flights[aid], link.latest_local_position()
    for _ in range(100):  # 2 s at 50 Hz: the vehicle flies on the driver's setpoints alone
        link.step(0.02)
        driver.tick(link.now())
    assert driver.setpoints == 100 and driver.flying() == [aid]
    after = link.latest_local_position()
    assert flight.altitude_of(after.down) == pytest.approx(sc.vehicle.altitude_of(aid), abs=0.5)
    assert abs(after.north - before.north) + abs(after.east - before.east) > 0.5  # it moved


def test_a_process_cpu_counts_a_thread_that_ran_a_few_ms_to_well_under_a_proc_tick():
    burnt, done, release = [], threading.Event(), threading.Event()

    def burn():  # about 4 ms, then the thread sleeps (alive): its run time is booked
        c = time.thread_time()
        while time.thread_time() - c < 0.004:
            pass
        burnt.append(time.thread_time() - c)
        done.set()
        release.wait(10.0)

    worker = threading.Thread(target=burn)
    # Each read just after a sleep: a thread's time is booked when it is switched out,
    # so the reading thread's own is then up to date too.
    time.sleep(0.01)
    before = system.process_cpu_s(os.getpid())
    worker.start()
    done.wait(10.0)
    time.sleep(0.01)  # the worker is asleep in release.wait
    after = system.process_cpu_s(os.getpid())
    release.set()
    worker.join()
    # /proc/PID/stat would read 0 or 10 ms; the main thread's own few 100 us come on top.
    assert burnt[0] - 5e-4 <= after - before <= burnt[0] + 3e-3
    assert system.process_cpu_s(2**22 + 7) is None  # above the kernel's pid_max: never a pid


def _node_row(floors: bool):
    stats = {1: _stats(), 2: _stats(messages=400)}
    cpu = {"agent1": 0.02, "agent2": 0.03, "vehicles": 0.32}
    row = {"agents": 2, "control_hz": 50.0, "duration_s": 8.0,
           **system.swarm_figures(stats, 8.0, 50.0, cpu, {}, 32, {1: 0, 2: 1})}
    names = ["floor_loop", "floor_loop_physics", "floor_session", "floor_put", "floor_rx",
             "floor_rx_raw", "floor_logic", "floor_listener", "raw_ping", "driver"]
    row.update(dict.fromkeys(names))
    if floors:
        row.update(_row(), floor_loop_physics={"cpu_fraction_steady": 0.016},
                   floor_session={"cpu_fraction_steady": 0.004},
                   driver={"vehicles": 30, "aloft": 30, "all_aloft_at_s": -3.0,
                           "flying_at_steady_end": 30, "failed": {}})
        row["floor_logic"].update(us_per_tick_at_rate=150.0, us_per_tick_back_to_back=20.0,
                                  us_per_loop_tick_at_rate=220.0)
    return {**row, **system.floor_figures(row)}


def test_every_block_prints_its_figures_and_a_missing_floor_as_n_a(capsys):
    blocks = (system._print_agent, system._print_vehicle, system._print_states,
              system._print_logic, system._print_latency)
    for block in blocks:
        block(_node_row(floors=True))
    out = capsys.readouterr().out
    assert "the fleet process 32.00 % / 32 vehicles" in out
    assert "30/30 in the air in OFFBOARD" in out and "not all in OFFBOARD" not in out
    assert "75 us of CPU" in out and "150 us a tick" in out
    for block in blocks:  # no floor wrote anything, no driver: said, not raised
        block(_node_row(floors=False))
    out = capsys.readouterr().out
    assert "n/a" in out and "4. tick logic at 50 Hz between sleeps: n/a" in out


def test_the_bench_prints_every_block_the_search_and_a_three_line_verdict(monkeypatch, capsys):
    def run_swarm(n, hz, duration_s, work, **kw):
        row = _node_row(floors=True)
        row.update(agents=n, control_hz=hz, duration_s=duration_s,
                   ticks_by_id={"1": 300, "2": 120 if kw.get("fleet_of") else 300})
        row["floor_loop"].update(jitter_ms_p99=1.5)
        return row

    monkeypatch.setattr(system, "run_swarm", run_swarm)
    rows = system.print_system_bench(8.0, sizes=(8,), rate_hz=20.0)
    out = capsys.readouterr().out
    assert len(rows) == 2 and rows[0]["steady_faults"]
    assert "NOT A STEADY STATE: agent 2 ticked 120 times" in out
    for n in range(1, 6):
        assert f"\n{n}. " in out
    assert "8 agents: rate min" in out and "largest swarm kept at 20 Hz on this machine" in out
    verdict = out.split("verdict against issue 26's targets")[1].strip().splitlines()[1:]
    assert len(verdict) == 3 and all("not judged (no steady state)" in v for v in verdict)
