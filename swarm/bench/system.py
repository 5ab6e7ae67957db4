"""`swarm bench system`: the node as `swarm launch` runs it, each figure beside its floor.

Every figure is printed next to the floor it is measured against in the same run,
because these machines are shared VMs whose scheduling alone adds milliseconds. The
per-node run is NODE_AGENTS agent processes at 50 Hz control in a fleet process of
FLEET_SIZE vehicles at 200 Hz physics, the fleet `swarm launch` runs beyond a few
vehicles: the other vehicles of the fleet are flown by a setpoint driver (one process
that takes each one up through the agent's own take-off, ``Flight``, and then sends it a
velocity setpoint at the control rate and reads its telemetry, as an agent's link does,
without any agent logic), so that the fleet steps, streams and takes setpoints for
FLEET_SIZE vehicles in the air and each vehicle's share of it is the fleet's CPU over
FLEET_SIZE. Its figures:

1. the agent's CPU (the mean of the agents that hear 1-3 in-neighbours), beside its
   floors: a bare Python loop sleeping at the control rate, the same with an idle Zenoh
   session, and with one state-sized put a tick; from these an agent's floor (one put +
   the tick logic's cost beyond the bare loop's + its received states at the cost below);
2. the vehicle's share of the fleet of FLEET_SIZE (and the node: agent + vehicle), beside
   a bare loop sleeping at the physics rate, over FLEET_SIZE;
3. the CPU per received neighbour state: a process running the project's transport as an
   agent does (a put a tick, states read at the tick) subscribed to every agent's states,
   less its twin with no subscription, over the states it accepted a second; beside raw
   zenoh's (a ring channel drained at the tick, less the same twin), and a cross-check from
   the agents themselves (those that hear a neighbour less the one that hears none);
4. the agent's tick logic alone (``tick_logic``) at the control rate between sleeps, CPU
   between the two reads of the clock, beside the same back to back and the bare loop's
   sleep and wake-up;
5. neighbour-state latency between agent processes over Zenoh (p50, p99: the age of a
   neighbour's state when the receiving agent's transport accepts it), split into the
   sender's tick work before its put, put -> arrived in the receiver's session (the
   network's share) and the state's wait there for the receiver's tick, beside raw zenoh
   puts heard by a process that sleeps between them, and a raw zenoh-python ping-pong
   (both ends hot); control-loop jitter beside the bare loop's;

then the largest swarm kept at rate (every agent at 98 % of its rate and the median
agent's p99 jitter within 2x the bare loop's p99 + 1 ms, in the same run; swarms launched
whole, as `swarm launch` does), and a verdict against issue 26's targets. CPU is the
fraction of one core from /proc (each thread's run time, ns), between 2 s after t = 0 and
1 s before the end. Prints figures; asserts nothing.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from swarm.app.launcher import (
    FLEET_SIZE,
    LaunchOptions,
    LaunchPlan,
    Member,
    agent_loop_stats,
    fleet_processes,
    plan_launch,
    start_members,
    startup_delay_s,
    takeoff_allowance_s,
)
from swarm.app.processes import (
    ProcessGroup,
    free_tcp_port,
    free_udp_base,
    wait_for_router,
    wait_until,
)
from swarm.app.procfs import cpu_seconds, rss_kb

PONG_ALIVE_KEY = "bench/alive/pong"
#: Agents of the per-node run; the rest of its fleet of FLEET_SIZE is the driver's.
NODE_AGENTS = 4
#: Issue 26's targets: node CPU (fraction of a core) at 50 Hz, the tick logic at 50 Hz
#: (us), the CPU per received neighbour state (us).
TARGET_NODE_FRACTION = 0.030
TARGET_TICK_US = 200.0
TARGET_STATE_US = 80.0
#: The put of the floors: a state-sized payload, stamped as the agents' puts are.
FLOOR_KEY = "bench/floor/state"
FLOOR_PAYLOAD = b"x" * 450


def bench_scenario(n: int, control_hz: float):
    """`scale-consensus` with n agents (spanning tree) at control_hz, 200 Hz physics."""
    from swarm.app.scenarios import load_scenario

    base = load_scenario("scale-consensus", agents=n)
    return base.model_copy(update={
        "name": f"bench-{n}",
        "rates": base.rates.model_copy(update={"control_hz": control_hz, "physics_hz": 200.0}),
    })


def process_cpu_s(pid: int) -> float | None:
    """CPU s process pid has run so far, to the nanosecond: the sum of its threads' run
    times (/proc/PID/task/*/schedstat). /proc/PID/stat counts in 10 ms ticks, which over
    a steady state of 5 s is +-0.2 % of a core, the size of the differences measured
    here. A thread running as it is read is booked up to its last scheduler tick (a
    process asleep, as these are 95 % of the time, is exact); a thread that ends in
    between takes its time with it (none of ours does in the steady state). Falls back
    on /proc/PID/stat where schedstat is not kept; None: gone."""
    total, seen = 0, False
    try:
        tasks = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return None
    for tid in tasks:
        try:
            with open(f"/proc/{pid}/task/{tid}/schedstat") as fh:
                total += int(fh.read().split()[0])
            seen = True
        except (OSError, ValueError, IndexError):
            continue  # the thread ended meanwhile
    return total * 1e-9 if seen else cpu_seconds(pid)


def _proc_cpu_rss(pid: int) -> tuple[float, float]:
    """(CPU seconds, RSS MB) of a live process (NaN for one gone)."""
    cpu, rss = process_cpu_s(pid), rss_kb(pid)
    return (float("nan") if cpu is None else cpu,
            float("nan") if rss is None else rss / 1024.0)


#: The floor processes: (name, the `swarm.bench.system` flag, its variant).
FLOORS = (
    ("floor_loop", "--bare-loop", "control"),  # sleeps at the control rate, nothing else
    ("floor_loop_physics", "--bare-loop", "physics"),  # ... at the fleet's physics rate
    ("floor_session", "--zenoh-floor", "idle"),  # + an idle Zenoh session (our transport)
    ("floor_put", "--zenoh-floor", "put"),  # + one stamped put a tick
    ("floor_rx", "--zenoh-floor", "receive"),  # + every agent's states, read at the tick
    ("floor_rx_raw", "--zenoh-floor", "raw-receive"),  # + the same by raw zenoh rings
    ("floor_listener", "--cold-listener", ""),  # hears floor_put's puts: the latency floor
    ("floor_logic", "--logic-floor", ""),  # the tick logic alone, no I/O
)
#: The floors of the per-node run (all) and of the largest-swarm search (its jitter's).
NODE_FLOORS = tuple(name for name, _, _ in FLOORS)
SEARCH_FLOORS = ("floor_loop",)


def floor_members(plan: LaunchPlan, epoch: float, duration_s: float,
                  names: Sequence[str] = NODE_FLOORS) -> list[Member]:
    """The floors named (see FLOORS) as processes of plan's run, each writing its figures
    to plan.logs/NAME.json; the receiving floors hear every agent the plan starts."""
    rates = plan.scenario.rates
    hz = {"control": repr(rates.control_hz), "physics": repr(rates.physics_hz)}
    times = (repr(epoch), repr(duration_s))
    heard = ",".join(map(str, plan.present))
    members = []
    for name, flag, variant in FLOORS:
        if name not in names:
            continue
        out = str(plan.logs / f"{name}.json")
        if flag == "--bare-loop":
            args = (hz[variant], *times, out)
        elif flag == "--zenoh-floor":
            args = (variant, hz["control"], *times, out, plan.endpoint, heard)
        elif flag == "--cold-listener":
            args = (*times, out, plan.endpoint)
        else:
            args = (hz["control"], *times, out)
        members.append(Member(name, ("-m", "swarm.bench.system", flag, *args)))
    return members


def driver_member(plan: LaunchPlan, epoch: float, duration_s: float) -> Member | None:
    """The setpoint driver of the plan's absent agents' vehicles (None: none absent)."""
    if not plan.absent:
        return None
    return Member("driver", (
        "-m", "swarm.bench.system", "--setpoint-driver", str(plan.scenario_file),
        str(plan.port_base), ",".join(map(str, plan.absent)), repr(epoch), repr(duration_s),
        str(plan.logs / "driver.json")))


def swarm_plan(n: int, control_hz: float, duration_s: float, work: Path,
               vehicles: str = "fleet", fleet_of: int | None = None, others: int = 0,
               settle_s: float = 0.0) -> LaunchPlan:
    """The plan of a benchmark swarm in work: `swarm launch`'s members for n agents of
    ``bench_scenario(fleet_of or n, control_hz)`` (the agents past n absent: their
    vehicles are the setpoint driver's) in real time, insecure, agents at nice 0 that stop
    by themselves after duration_s (the scenario written to work/scenario.toml).

    Its start-up allowance is the launch's rule for the processes started (n agents, the
    driver if any, and `others` more: the floors, the pong), the vehicles' take-off, and
    settle_s wall s more for a loaded machine."""
    from swarm.app.scenarios import scenario_to_toml

    total = n if fleet_of is None else max(n, fleet_of)
    sc = bench_scenario(total, control_hz)
    work.mkdir(parents=True, exist_ok=True)
    opts = LaunchOptions(scenario=str(work / "scenario.toml"), time_scale=1.0, insecure=True,
                         vehicles=vehicles, agent_nice=0,
                         absent=f"{n + 1}-{total}" if total > n else None)
    cpus = os.cpu_count() or 1
    plan = plan_launch(opts, sc, work, router_port=free_tcp_port(), port_base=free_udp_base(total),
                       credentials=None, cpus=cpus, agent_duration_s=duration_s)
    # The launch's rule counts every agent of the scenario (most of them absent here) and
    # none of the bench's own processes, each of which costs a start-up as an agent does.
    started = n + (1 if total > n else 0) + others
    plan = dataclasses.replace(plan, startup_delay_s=startup_delay_s(started, cpus)
                               + takeoff_allowance_s(sc) + settle_s)
    plan.logs.mkdir(exist_ok=True)
    plan.scenario_file.write_text(scenario_to_toml(sc))
    return plan


def _steady_cpu(group: ProcessGroup, epoch: float, duration_s: float
                ) -> tuple[dict, dict, float]:
    """CPU and RSS of every member at the start and the end of the steady state: from 2 s
    after t = 0 (start-up, imports and arming are not the per-tick cost) to 1 s before
    the end; (before, after, wall s between)."""
    while time.time() < epoch + steady_window(duration_s)[0]:
        time.sleep(0.05)
    cpu0 = {name: _proc_cpu_rss(p.pid) for name, p in group.procs.items()}
    t0 = time.monotonic()
    while time.time() < epoch + steady_window(duration_s)[1]:
        time.sleep(0.2)
    cpu1 = {name: _proc_cpu_rss(p.pid) for name, p in group.procs.items()}
    return cpu0, cpu1, time.monotonic() - t0


def steady_window(duration_s: float) -> tuple[float, float]:
    """Sim s (t0, t1) of a run's steady state: CPU and rates are counted in between."""
    return min(2.0, duration_s / 4), duration_s - 1.0


def run_swarm(n: int, control_hz: float, duration_s: float, work: Path,
              ping: bool = False, vehicles: str = "fleet",
              floors: Sequence[str] = SEARCH_FLOORS, fleet_of: int | None = None,
              settle_s: float = 0.0) -> dict:
    """Router + vehicles + n agents (+ the setpoint driver of a fleet_of larger than n)
    for duration_s (real time); per-process figures.

    The members are `swarm launch`'s (``swarm_plan``), logs and stats in work/logs. The
    floors named run beside the swarm, so they meet the same load; with ping, a raw
    zenoh ping-pong runs in the last second of the steady state.
    """
    plan = swarm_plan(n, control_hz, duration_s, work, vehicles, fleet_of,
                      others=len(floors) + (1 if ping else 0), settle_s=settle_s)
    group = ProcessGroup(plan.logs)
    result: dict = {"agents": n, "control_hz": control_hz, "duration_s": duration_s}
    # The launch's own delay: every member's start-up, then the vehicles' take-off, so
    # that t = 0 finds the agents on station in OFFBOARD (the steady state measured).
    startup_s = plan.startup_delay_s
    try:
        start_members(group, [plan.router()])
        wait_for_router(plan.endpoint, 15.0, group.procs["router"], plan.logs / "router.log")
        epoch = time.time() + startup_s
        start_members(group, [*plan.vehicle_members(epoch), *plan.agent_members(epoch),
                              driver_member(plan, epoch, duration_s),
                              *floor_members(plan, epoch, duration_s, floors)])
        if ping:
            start_members(group, [Member("pong", ("-m", "swarm.bench.system", "--pong",
                                                  plan.endpoint))])
        cpu0, cpu1, wall = _steady_cpu(group, epoch, duration_s)
        if ping:  # while the agents still tick, after the CPU window
            result["raw_ping"] = ping_pong(plan.endpoint, group.procs["pong"])
            group.stop(["pong"])
        deadline = epoch + duration_s + 20.0
        waited = [m.name for m in plan.agent_members(epoch)] + list(floors) + (
            ["driver"] if plan.absent else [])
        for name in waited:
            try:  # a late member is stopped by stop_all; an agent's stats are still written
                group.procs[name].wait(timeout=max(1.0, deadline - time.time()))
            except subprocess.TimeoutExpired:
                print(f"  ({name} still running after its duration; stopping it)",
                      file=sys.stderr)
    finally:
        group.stop_all()
    every = agent_loop_stats(plan.logs, plan.scenario.n_agents)
    stats = {aid: every[aid] for aid in plan.present if every.get(aid)}
    if len(stats) < n:
        raise RuntimeError(f"only {len(stats)} of {n} agents wrote stats (see {plan.logs})")
    cpu = {k: (cpu1[k][0] - cpu0[k][0]) / wall for k in cpu0 if k in cpu1}
    rss = {k: v[1] for k, v in cpu1.items()}
    a = np.array(plan.scenario.graph.adjacency)
    in_neighbours = {aid: int(np.count_nonzero(a[aid - 1])) for aid in plan.present}
    result.update(swarm_figures(stats, duration_s, control_hz, cpu, rss,
                                plan.scenario.n_agents, in_neighbours))
    result["vehicles"] = vehicles
    result["exit_codes_ok"] = all(c == 0 for c in group.exit_codes.values())
    for name in [*floors, *(["driver"] if plan.absent else [])]:
        f = plan.logs / f"{name}.json"
        result[name] = json.loads(f.read_text()) if f.exists() else None
        if result[name] is not None:
            result[name]["cpu_fraction_steady"] = cpu.get(name, float("nan"))
    result.update(floor_figures(result))
    return result


def _mean(values) -> float | None:
    """The mean of the finite values (None: none; a process gone reads NaN)."""
    finite = [float(v) for v in values if v is not None and math.isfinite(v)]
    return sum(finite) / len(finite) if finite else None


def swarm_figures(stats: dict[int, dict], duration_s: float, control_hz: float,
                  cpu: dict[str, float], rss: dict[str, float], n_vehicles: int,
                  in_neighbours: dict[int, int]) -> dict:
    """A run's figures from its agents' stats files (by agent id), each process's CPU
    (fraction of a core in the steady state) and RSS (MB) by name, the vehicles its fleet
    processes simulate and each agent's in-neighbours (a_ij > 0)."""
    ss = list(stats.values())
    # An agent that flew less than half the run started late: its rate says nothing.
    flown = [s for s in ss if s["ticks"] >= 0.5 * duration_s * control_hz]
    lat = [s for s in ss if s["neighbour_latency_ms_p50"] is not None]
    put = [s for s in ss if s.get("put_latency_ms_p50") is not None]
    arrived = [s for s in ss if s.get("arrival_latency_ms_p50") is not None]
    aged = [s for s in ss if s.get("position_age_ms_p50") is not None]
    agent_cpu = {aid: cpu.get(f"agent{aid}", float("nan")) for aid in stats}
    # Accepted neighbour states a second of its ticking (its latencies count them).
    states_per_s = {aid: s.get("neighbour_messages", 0) * s["achieved_hz_wall"] / s["ticks"]
                    if s["ticks"] else 0.0 for aid, s in stats.items()}
    hearing = [aid for aid in stats if 1 <= in_neighbours.get(aid, 0) <= 3]
    deaf = [aid for aid in stats if in_neighbours.get(aid, 0) == 0]
    agent_mean = _mean(agent_cpu.values())
    agent_hearing = _mean(agent_cpu[a] for a in hearing)
    fleets = [k for k in cpu if k.startswith("vehicle")]
    # Every fleet process's, or none (one gone in the steady state reads NaN).
    fleet_cpu = (sum(cpu[k] for k in fleets) if fleets
                 and all(math.isfinite(cpu[k]) for k in fleets) else None)
    vehicle_cpu = None if fleet_cpu is None else fleet_cpu / n_vehicles
    node_agent = agent_mean if agent_hearing is None else agent_hearing
    cross = None
    deaf_cpu = _mean(agent_cpu[a] for a in deaf)
    if agent_hearing is not None and deaf_cpu is not None:
        extra = (np.mean([states_per_s[a] for a in hearing])
                 - np.mean([states_per_s[a] for a in deaf]))
        if extra > 0:
            cross = (agent_hearing - deaf_cpu) / extra * 1e6
    return {
        "agents_flown": len(flown),
        "achieved_hz_mean": float(np.mean([s["achieved_hz_wall"] for s in flown]))
        if flown else 0.0,
        "achieved_hz_min": float(min(s["achieved_hz_wall"] for s in flown)) if flown else 0.0,
        "jitter_ms_p50": float(np.median([s["jitter_ms_p50"] for s in ss])),
        "jitter_ms_p99_worst": float(max(s["jitter_ms_p99"] for s in ss)),
        "jitter_ms_p99_median": float(np.median([s["jitter_ms_p99"] for s in ss])),
        "overruns": int(sum(s["overruns"] for s in ss)),
        "latency_ms_p50": float(np.median([s["neighbour_latency_ms_p50"] for s in lat]))
        if lat else None,
        "latency_ms_p99": float(max(s["neighbour_latency_ms_p99"] for s in lat)) if lat else None,
        # The two shares of that age: the sender's tick work before its put, and the
        # network's (put -> accepted by the receiver's transport).
        "publish_lag_ms_p50": float(np.median([s["publish_lag_ms_p50"] for s in ss])),
        "put_latency_ms_p50": float(np.median([s["put_latency_ms_p50"] for s in put]))
        if put else None,
        "put_latency_ms_p99": float(max(s["put_latency_ms_p99"] for s in put)) if put else None,
        # ... of which the network's: put -> arrived in the receiver's session (the rest
        # is the state's wait there for the receiver's tick).
        "arrival_latency_ms_p50": float(np.median([s["arrival_latency_ms_p50"]
                                                   for s in arrived])) if arrived else None,
        "arrival_latency_ms_p99": float(max(s["arrival_latency_ms_p99"] for s in arrived))
        if arrived else None,
        # How old the position each tick flew on was: a fleet behind its rate shows here.
        "position_age_ms_p50": float(np.median([s["position_age_ms_p50"] for s in aged]))
        if aged else None,
        "position_age_ms_p99": float(max(s["position_age_ms_p99"] for s in aged))
        if aged else None,
        "ticks_by_id": {str(a): s["ticks"] for a, s in stats.items()},
        "agent_cpu_by_id": {str(a): c for a, c in agent_cpu.items()},
        "in_neighbours_by_id": {str(a): in_neighbours.get(a, 0) for a in stats},
        "states_per_s_by_id": {str(a): r for a, r in states_per_s.items()},
        "agent_cpu_fraction": agent_mean,
        "agent_cpu_fraction_hearing": agent_hearing,  # the agents with 1-3 in-neighbours
        "agent_rss_mb": float(np.mean([s["max_rss_mb"] for s in ss])),
        "fleet_vehicles": n_vehicles,
        "fleet_cpu_fraction": fleet_cpu,
        "vehicle_cpu_fraction": vehicle_cpu,  # per vehicle: its share of its process
        "vehicle_rss_mb": _mean(rss.get(k) for k in fleets),
        "node_cpu_fraction": None if None in (node_agent, vehicle_cpu)
        else node_agent + vehicle_cpu,
        "state_us_from_agents": cross,
        "router_cpu_fraction": cpu.get("router", float("nan")),
    }


def _steady(row: dict, name: str) -> float | None:
    """The floor's CPU fraction in the steady state (None: it wrote nothing or was gone)."""
    x = (row.get(name) or {}).get("cpu_fraction_steady")
    return x if x is not None and math.isfinite(x) else None


def floor_figures(row: dict) -> dict:
    """What the floors of a run say together: the CPU per received state by our transport
    and by raw zenoh (each less the put floor, its twin without subscriptions), us; the
    tick logic's cost beyond the bare loop's (fraction); the agent's floor (fraction: one
    put + that + the states a hearing agent accepts a second at our cost; the state the
    tick logic decodes is counted in both, a few us a tick)."""
    put, loop, logic = (_steady(row, k) for k in ("floor_put", "floor_loop", "floor_logic"))
    per_state = {}
    for key, name in (("state_us", "floor_rx"), ("state_us_raw", "floor_rx_raw")):
        rx, rate = _steady(row, name), (row.get(name) or {}).get("received_per_s_steady")
        per_state[key] = ((rx - put) / rate * 1e6 if None not in (rx, put) and rate
                          else None)
    logic_share = None if None in (logic, loop) else max(0.0, logic - loop)
    rates = [r for a, r in (row.get("states_per_s_by_id") or {}).items()
             if 1 <= (row.get("in_neighbours_by_id") or {}).get(a, 0) <= 3]
    agent_floor = None
    if None not in (put, logic_share, per_state["state_us"]) and rates:
        agent_floor = put + logic_share + float(np.mean(rates)) * per_state["state_us"] * 1e-6
    return {**per_state, "logic_fraction_beyond_loop": logic_share,
            "agent_floor_fraction": agent_floor}


def agent_floor_fraction(r: dict) -> float | None:
    """A lower bound on one agent's CPU (fraction of a core) in run r, from its floors
    (``floor_figures``): one put a tick, the tick logic's cost beyond the bare loop's and
    its received states. An agent's MAVLink I/O and its vehicle come on top."""
    return floor_figures(r)["agent_floor_fraction"]


def steady_faults(r: dict) -> list[str]:
    """Why run r did not measure a steady state (empty: it did): an agent that did not
    tick through the whole window (it started late: its take-off ran into the window),
    a driven vehicle not in the air in OFFBOARD through it, a driver that wrote nothing."""
    t0, _ = steady_window(r["duration_s"])
    need = 0.97 * (r["duration_s"] - t0) * r["control_hz"]
    faults = []
    ticks = r.get("ticks_by_id") or {}
    late = sorted((a for a, k in ticks.items() if k < need), key=int)
    if late:
        faults.append(f"{_ids(late)} ticked {min(ticks[a] for a in late)} times or fewer "
                      f"where the window from t = {t0:g} s needs {need:.0f}: a take-off ran "
                      "into it")
    if "driver" in r:
        drv = r["driver"]
        if drv is None:
            faults.append("the setpoint driver wrote no figures (see its log)")
        elif drv.get("all_aloft_at_s") is None or drv["all_aloft_at_s"] > t0:
            failed = drv.get("failed") or {}
            faults.append(f"the driver had {drv.get('aloft')}/{drv.get('vehicles')} vehicles in "
                          f"OFFBOARD by t = {drv.get('all_aloft_at_s')}, after t = {t0:g} s"
                          f"{'; ' + next(iter(failed.values())) if failed else ''}")
        elif drv.get("flying_at_steady_end") != drv.get("vehicles"):
            faults.append(f"{drv.get('flying_at_steady_end')}/{drv.get('vehicles')} of the "
                          "driver's vehicles were in the air in OFFBOARD at the window's end")
    return faults


def kept_at_rate(row: dict) -> bool:
    """Every agent at >= 98 % of its rate, the median agent's p99 jitter within 2x the
    bare loop's p99 (+ 1 ms, the histogram's and the VM's grain) in the same run."""
    floor = (row.get("floor_loop") or {}).get("jitter_ms_p99")
    if floor is None or row["agents_flown"] < row["agents"]:
        return False
    return (row["achieved_hz_min"] >= 0.98 * row["control_hz"]
            and row["jitter_ms_p99_median"] <= 2.0 * floor + 1.0)


def _bare_loop(hz: float, epoch: float, duration_s: float, out: str) -> int:
    """The jitter floor: a loop that only sleeps to its schedule, as an agent's does."""
    from swarm.core.loopstats import BoundedStats
    from swarm.runtime.clock import SimClock

    clock = SimClock(epoch=epoch)
    lateness = BoundedStats()
    clock.sleep_until(0.0)
    c0, t_next = time.process_time(), max(clock.now(), 0.0)
    w0 = time.monotonic()
    while t_next < duration_s:
        clock.sleep_until(t_next)
        lateness.add(clock.now() - t_next)
        t_next += 1.0 / hz
    wall = time.monotonic() - w0
    Path(out).write_text(json.dumps({
        "jitter_ms_p50": lateness.percentile(50) * 1e3,
        "jitter_ms_p99": lateness.percentile(99) * 1e3, "ticks": lateness.count,
        "cpu_fraction": (time.process_time() - c0) / wall if wall > 0 else 0.0}))
    return 0


def tick_logic(sc, agent_id: int):
    """One control tick of agent agent_id's pure logic, as a zero-argument callable.

    What every tick of an agent computes, without its I/O: the control step from one
    fresh neighbour's state, the state's encoding, a neighbour's state decoded with
    every check the transport makes, and the velocity setpoint packed. Its telemetry
    decoding and the sockets are left out, so this is a lower bound on the tick.
    """
    from swarm.mavlink.codec import new_codec, pack_velocity_setpoint
    from swarm.mavlink.px4 import TYPE_MASK_VELOCITY_XY_POSITION_Z
    from swarm.net import messages
    from swarm.runtime import agent_logic

    rng = np.random.default_rng(0)
    ctx = agent_logic.agent_context(sc, agent_id)
    heard = ctx.heard_ids[0] if ctx.heard_ids else agent_id
    # The loop's own kinds: the position is the frame's two floats, the altitude one.
    position, other, altitude = (1.0, 2.0), (3.0, 1.0), 5.0
    memory = agent_logic.initial_memory(sc, agent_id, np.array(position), rng)
    peer = agent_logic.initial_memory(sc, heard, np.array(other), rng)
    peer, _ = agent_logic.control_step(sc, heard, peer, 0.1, other, {})
    payload = agent_logic.state_payload(sc, heard, peer, 1, 0.1, other, altitude=altitude)
    neighbours = {heard: messages.decode(messages.AgentState, payload, key_sender=heard)}
    mav = new_codec(255, 190)
    seq = [0]

    def tick() -> tuple:  # the calls AgentLoop.control makes
        state = messages.decode(messages.AgentState, payload, key_sender=heard)
        out = agent_logic.control_tick(memory, 0.2, position, neighbours)
        agent_logic.tick_payload(agent_id, memory, out, seq[0], 0.2, position, altitude)
        seq[0] += 1
        # As Flight.setpoint sends it: the velocity at a held altitude (m NED).
        return state, pack_velocity_setpoint(mav, seq[0], 1, 1, 1,
                                             TYPE_MASK_VELOCITY_XY_POSITION_Z, out.ux, out.uy,
                                             0.0, -altitude)

    return tick


def _logic_floor(hz: float, epoch: float, duration_s: float, out: str,
                 back_to_back: int = 2000) -> int:
    """The agent's tick logic alone (`tick_logic`), at the control rate between sleeps
    as an agent runs it, then `back_to_back` times in a row. CPU us per tick: at the rate
    between the two reads of the clock around each tick (the logic's own, with the
    caches the sleep left cold), the whole loop's at the rate (with its sleep and
    wake-up) and back to back; the first over the last is what this machine charges a
    tick for the caches it finds cold."""
    from swarm.runtime.clock import SimClock

    sc = bench_scenario(4, hz)
    tick = tick_logic(sc, 2)
    for _ in range(50):  # imports, first calls and specialisation are not the tick
        tick()
    clock = SimClock(epoch=epoch)
    clock.sleep_until(0.0)
    c0, t_next, ticks, inside = time.process_time(), max(clock.now(), 0.0), 0, 0.0
    w0 = time.monotonic()
    while t_next < duration_s:
        clock.sleep_until(t_next)
        c = time.thread_time()
        tick()
        inside += time.thread_time() - c
        ticks += 1
        t_next += 1.0 / hz
    wall, cpu = time.monotonic() - w0, time.process_time() - c0
    c1 = time.process_time()
    for _ in range(back_to_back):
        tick()
    hot = (time.process_time() - c1) / back_to_back
    Path(out).write_text(json.dumps({
        "ticks": ticks, "cpu_fraction": cpu / wall if wall > 0 else 0.0,
        "us_per_tick_at_rate": inside / ticks * 1e6 if ticks else None,
        "us_per_loop_tick_at_rate": cpu / ticks * 1e6 if ticks else None,
        "us_per_tick_back_to_back": hot * 1e6}))
    return 0


#: What each --zenoh-floor variant does beyond sleeping at the rate with a session open.
ZENOH_FLOOR_VARIANTS = ("idle", "put", "receive", "raw-receive")


def _zenoh_floor(variant: str, hz: float, epoch: float, duration_s: float, out: str,
                 endpoint: str, heard: str) -> int:
    """A Zenoh floor: our transport's session (a ``ZenohTransport``, as an agent opens it)
    and a loop sleeping at hz; "put": + a stamped state-sized put a tick; "receive": + the
    states of the agents heard (comma-separated ids) through the transport, read at each
    tick as an agent reads them; "raw-receive": the put + the same states by raw zenoh
    ring channels drained at each tick (what zenoh-python itself costs). Writes the states
    accepted a second in the steady state (``steady_window``)."""
    import zenoh

    from swarm.net.netconfig import NetworkConfig
    from swarm.net.zenoh_transport import ZenohTransport
    from swarm.runtime.clock import SimClock

    if variant not in ZENOH_FLOOR_VARIANTS:
        raise ValueError(f"--zenoh-floor: variant must be one of {ZENOH_FLOOR_VARIANTS}, "
                         f"got {variant!r}")
    ids = [int(x) for x in heard.split(",") if x]
    clock = SimClock(epoch=epoch)
    network = NetworkConfig(mode="client", connect=[endpoint])
    rings: list = []
    raw = [0]
    with ZenohTransport(network, watch_all_alive=False) as transport:
        session = transport.session
        transport.sim_clock = transport.latency_clock = clock.now  # as an agent's is
        pub = None if variant == "idle" else session.declare_publisher(FLOOR_KEY, express=True)
        if variant == "receive":
            transport.subscribe_states(ids)
        elif variant == "raw-receive":
            rings = [session.declare_subscriber(transport.keys.state(j),
                                                zenoh.handlers.RingChannel(256)) for j in ids]

        def received() -> int:
            return transport.received.get("state", 0) if variant == "receive" else raw[0]

        def tick(t: float) -> None:
            if pub is not None:
                pub.put(FLOOR_PAYLOAD, timestamp=session.new_timestamp())
            if variant == "receive":
                transport.latest_states(t, 1.0)
            for ring in rings:
                while (sample := ring.try_recv()) is not None:
                    sample.payload.to_bytes()
                    raw[0] += 1

        marks = _steady_loop(clock, hz, duration_s, tick, received)
        for ring in rings:
            ring.undeclare()
        if pub is not None:
            pub.undeclare()
    Path(out).write_text(json.dumps({"variant": variant, "subscriptions": len(ids)
                                     if variant in ("receive", "raw-receive") else 0,
                                     **marks}))
    return 0


def _steady_loop(clock, hz: float, duration_s: float, tick, count) -> dict:
    """Run tick(t) at hz from sim t = 0 to duration_s; count() (a running total) read at
    the steady window's ends gives its rate a second; and the loop's own CPU share."""
    t_steady = steady_window(duration_s)
    clock.sleep_until(0.0)
    c0, t_next, w0 = time.process_time(), max(clock.now(), 0.0), time.monotonic()
    marks: list[tuple[float, int]] = []
    while t_next < duration_s:
        clock.sleep_until(t_next)
        tick(clock.now())
        if len(marks) < 2 and t_next >= t_steady[len(marks)]:
            marks.append((time.monotonic(), count()))
        t_next += 1.0 / hz
    wall = time.monotonic() - w0
    rate = ((marks[1][1] - marks[0][1]) / (marks[1][0] - marks[0][0])
            if len(marks) == 2 and marks[1][0] > marks[0][0] else None)
    return {"received": count(), "received_per_s_steady": rate,
            "cpu_fraction": (time.process_time() - c0) / wall if wall > 0 else 0.0}


class SetpointDriver:
    """Flies the vehicles of agents that are not there, as their agents' links would and
    no more: each one taken up through the agent's own steps (``Flight``: ready, arm,
    take-off, OFFBOARD), then a velocity setpoint each tick at the held altitude (a slow
    circle) and its telemetry read, so that the fleet's every vehicle is in the air,
    streaming and taking setpoints. links: {vehicle id: its open ``VehicleLink``}."""

    def __init__(self, sc, links: dict, heartbeat_timeout_s: float = 30.0) -> None:
        from swarm.core.geodesy import Geodetic
        from swarm.runtime.flight import Flight, FlightOptions

        origin = Geodetic(*sc.world.origin)
        self.links = links
        self.flights = {aid: Flight(link, origin, FlightOptions(
            altitude_m=sc.vehicle.altitude_of(aid)), aid) for aid, link in links.items()}
        self.heartbeat_timeout_s = heartbeat_timeout_s
        self.aloft: list[int] = []  # in OFFBOARD, taken from here on by tick()
        self.failed: dict[int, str] = {}
        self.setpoints = 0

    def take_off(self, aid: int, stop: threading.Event) -> None:
        """Vehicle aid from its boot to OFFBOARD (a thread each: they climb together)."""
        from swarm.core.errors import LinkError

        link, flight = self.links[aid], self.flights[aid]
        try:
            if (link.wait_heartbeat(timeout=self.heartbeat_timeout_s, stop=stop) is None
                    or not flight.prepare(stop) or not flight.take_off(stop)):
                return
            flight.enter_offboard()
        except LinkError as err:
            self.failed[aid] = str(err)
            return
        self.aloft.append(aid)  # one append: the ticking thread reads the list

    def tick(self, t: float) -> None:
        """One setpoint to each vehicle in OFFBOARD at sim t, its telemetry read first."""
        vn, ve = math.cos(0.3 * t), math.sin(0.3 * t)  # 1 m/s around a 3.3 m circle
        for aid in list(self.aloft):
            self.links[aid].pump()
            self.flights[aid].setpoint(vn, ve)
            self.setpoints += 1

    def flying(self) -> list[int]:
        """The vehicles now armed in OFFBOARD and in the air (by their telemetry)."""
        from pymavlink.dialects.v20 import common as mavlink

        return [aid for aid in self.aloft if self.links[aid].armed
                and self.links[aid].mode == "OFFBOARD"
                and self.links[aid].landed_state == mavlink.MAV_LANDED_STATE_IN_AIR]


def _setpoint_driver(scenario: str, port_base: int, ids: str, epoch: float,
                     duration_s: float, out: str) -> int:
    """The setpoint driver's process: vehicles ids (comma-separated) of the scenario file,
    flown at its control rate until sim duration_s (see SetpointDriver)."""
    from swarm.app.scenarios import load_scenario
    from swarm.app.shell import StopOnSignals
    from swarm.mavlink.link import MavlinkVehicleLink
    from swarm.runtime.clock import SimClock

    sc = load_scenario(scenario)
    clock = SimClock(epoch=epoch)
    wanted = [int(x) for x in ids.split(",") if x]
    links = {aid: MavlinkVehicleLink(aid, port_base=port_base, clock=clock.now)
             for aid in wanted}
    driver = SetpointDriver(sc, links)
    flying: list[int] | None = None  # those in the air at the steady state's end
    all_aloft_s: float | None = None  # sim s when the last one entered OFFBOARD
    period = 1.0 / sc.rates.control_hz
    with StopOnSignals() as stop:
        for link in links.values():
            link.open()
        try:
            for aid in wanted:
                threading.Thread(target=driver.take_off, args=(aid, stop), daemon=True).start()
            t_next = clock.now()
            while not stop.is_set() and t_next < duration_s:
                clock.sleep_until(t_next)
                driver.tick(clock.now())
                if all_aloft_s is None and len(driver.aloft) == len(wanted):
                    all_aloft_s = clock.now()
                if flying is None and clock.now() >= steady_window(duration_s)[1]:
                    flying = driver.flying()
                # On schedule, as an agent's ticks; after a stall, from now (no burst).
                t_next = max(t_next + period, clock.now() - period)
        finally:
            for link in links.values():
                link.close()
    Path(out).write_text(json.dumps({
        "vehicles": len(wanted), "aloft": len(driver.aloft), "all_aloft_at_s": all_aloft_s,
        "flying_at_steady_end": None if flying is None else len(flying),
        "setpoints": driver.setpoints, "failed": {str(a): e for a, e in driver.failed.items()}}))
    return 0


def _floor_session(endpoint: str):
    """A plain client session to endpoint (no TLS: the floors' router is insecure), on the
    runtime our processes use, so the floors compare like with like."""
    from swarm.net.netconfig import NetworkConfig
    from swarm.net.zenoh_transport import open_session, to_zenoh_config

    return open_session(to_zenoh_config(NetworkConfig(mode="client", connect=[endpoint])),
                        "bench floor: cannot open zenoh session")


def _cold_listener(epoch: float, duration_s: float, out: str, endpoint: str) -> int:
    """The latency floor at the agents' rate: floor_put's timestamped puts, heard by a
    process that sleeps between them as an agent does (a ping-pong keeps both ends hot,
    which a 50 Hz loop never is); one way, time.time() - the put's stamp."""
    import zenoh

    from swarm.net.zenoh_transport import put_wall_time

    ages: list[float] = []

    def on_sample(sample: zenoh.Sample) -> None:
        sent = put_wall_time(sample.timestamp)
        if sent is not None:
            ages.append(time.time() - sent)

    with _floor_session(endpoint) as session:
        sub = session.declare_subscriber(FLOOR_KEY, on_sample)
        # Figures from the steady state only, as the CPU figures.
        while time.time() < epoch + min(2.0, duration_s / 4):
            time.sleep(0.05)
        del ages[:]
        while time.time() < epoch + duration_s + 0.5:
            time.sleep(0.1)
        sub.undeclare()
    a = np.array(ages) * 1e3
    Path(out).write_text(json.dumps({
        "samples": int(a.size),
        "p50_ms": float(np.percentile(a, 50)) if a.size else None,
        "p99_ms": float(np.percentile(a, 99)) if a.size else None}))
    return 0


def ping_pong(endpoint: str, pong: subprocess.Popen, count: int = 500) -> dict:
    """One-way latency floor: zenoh-python ping-pong with the running pong process (its
    ``--pong``), RTT / 2, ms."""
    import threading

    rtts = []
    with _floor_session(endpoint) as session:
        # Ready when the pong's liveliness token is seen (declared after its subscriber).
        wait_until(lambda: any(r.ok is not None for r in
                               session.liveliness().get(PONG_ALIVE_KEY, timeout=1.0)),
                   15.0, "the pong process", alive=lambda: None if pong.poll() is None
                   else f"pong exited with {pong.returncode}")
        got = threading.Event()
        sub = session.declare_subscriber("bench/pong", lambda _s: got.set())
        pub = session.declare_publisher("bench/ping", express=True)
        for k in range(count + 50):
            got.clear()
            t0 = time.perf_counter()
            pub.put(b"x" * 400)  # about the size of an AgentState
            if got.wait(1.0) and k >= 50:  # first 50: warm-up and route discovery
                rtts.append(time.perf_counter() - t0)
        sub.undeclare()
        pub.undeclare()
    one_way = np.array(rtts) / 2 * 1e3
    if not one_way.size:
        return {"samples": 0, "p50_ms": None, "p99_ms": None}
    return {"samples": int(one_way.size), "p50_ms": float(np.percentile(one_way, 50)),
            "p99_ms": float(np.percentile(one_way, 99))}


def raw_ping(endpoint: str, work: Path, count: int = 500) -> dict:
    """``ping_pong`` with a pong process of its own, started and stopped here."""
    group = ProcessGroup(work)
    pong = group.start("pong", ["-m", "swarm.bench.system", "--pong", endpoint])
    try:
        return ping_pong(endpoint, pong, count)
    finally:
        group.stop(["pong"])


def _pong(endpoint: str) -> int:
    from swarm.app.shell import StopOnSignals

    with StopOnSignals() as stop, _floor_session(endpoint) as session:
        pub = session.declare_publisher("bench/pong", express=True)
        sub = session.declare_subscriber("bench/ping",
                                         lambda s: pub.put(s.payload.to_bytes()))
        token = session.liveliness().declare_token(PONG_ALIVE_KEY)
        stop.wait()
        token.undeclare()
        sub.undeclare()
        pub.undeclare()
    return 0


def _pct(x: float | None) -> str:
    return "n/a" if x is None or not math.isfinite(x) else f"{100 * x:.2f} %"


def _us(x: float | None) -> str:
    return "n/a" if x is None or not math.isfinite(x) else f"{x:.0f} us"


def _ratio(x: float | None, floor: float | None) -> str:
    return "n/a" if not x or not floor else f"{x / floor:.1f}x"


def _ms(x: float | None) -> str:
    return "n/a" if x is None else f"{x:.3f} ms"


def _ids(ids: Sequence) -> str:
    ids = [int(a) for a in ids]
    return "agent " + str(ids[0]) if len(ids) == 1 else "agents " + ", ".join(map(str, ids))


def _print_agent(r: dict) -> None:
    """Block 1: the agent's CPU beside its floors."""
    hz, hears, cpu = r["control_hz"], r["in_neighbours_by_id"], r["agent_cpu_by_id"]
    hearing = [a for a, k in hears.items() if 1 <= k <= 3]
    deaf = "".join(f"; {_ids([a])}, none: {_pct(cpu[a])}" for a, k in hears.items() if k == 0)
    print(f"1. agent at {hz:g} Hz: {_pct(r['agent_cpu_fraction_hearing'])} of a core (mean of "
          f"{_ids(hearing)}: 1-3 in-neighbours{deaf})", flush=True)
    loop, session, put, logic = (_steady(r, k) for k in
                                 ("floor_loop", "floor_session", "floor_put", "floor_logic"))
    rates = [r["states_per_s_by_id"][a] for a in hearing]
    print(f"   floors: bare loop {_pct(loop)}; with an idle Zenoh session {_pct(session)}; with "
          f"one put a tick too {_pct(put)}; the tick logic alone {_pct(logic)}", flush=True)
    print(f"   -> its floor = put + (logic - bare loop) + "
          f"{float(np.mean(rates)) if rates else 0.0:.0f} states/s x {_us(r['state_us'])} = "
          f"{_pct(r['agent_floor_fraction'])}; the agent "
          f"{_ratio(r['agent_cpu_fraction_hearing'], r['agent_floor_fraction'])} it (the rest: "
          "its MAVLink I/O, the loop's own work)", flush=True)


def _print_vehicle(r: dict) -> None:
    """Block 2: the vehicle's share of its fleet, and the node."""
    drv, n = r.get("driver") or {}, r["fleet_vehicles"]
    driven = (f"; {drv.get('vehicles', 0)} by the setpoint driver at {r['control_hz']:g} Hz, "
              f"{drv.get('flying_at_steady_end')}/{drv.get('vehicles', 0)} in the air in "
              "OFFBOARD at the end" if drv else "")
    print(f"2. vehicle: {_pct(r['vehicle_cpu_fraction'])} of a core = the fleet process "
          f"{_pct(r['fleet_cpu_fraction'])} / {n} vehicles ({r['agents']} flown by agents"
          f"{driven})", flush=True)
    physics = _steady(r, "floor_loop_physics")
    print(f"   floor: a bare loop at the physics rate {_pct(physics)} / {n} = "
          f"{_pct(None if physics is None else physics / n)}; the positions the agents flew "
          f"on were p50 {_ms(r.get('position_age_ms_p50'))}, p99 "
          f"{_ms(r.get('position_age_ms_p99'))} old (30 Hz telemetry: about 33 ms at most "
          "while the fleet keeps its rate)", flush=True)
    print(f"   -> node = agent + vehicle = {_pct(r['agent_cpu_fraction_hearing'])} + "
          f"{_pct(r['vehicle_cpu_fraction'])} = {_pct(r['node_cpu_fraction'])} (router "
          f"{_pct(r['router_cpu_fraction'])} for {r['agents']} agents)", flush=True)


def _print_states(r: dict) -> None:
    """Block 3: the CPU per received neighbour state."""
    rx = r.get("floor_rx") or {}
    print(f"3. a received neighbour state: {_us(r['state_us'])} of CPU (our transport, "
          f"{rx.get('received_per_s_steady') or 0:.0f} states/s read at each "
          f"{r['control_hz']:g} Hz tick, less its twin that hears none)", flush=True)
    print(f"   floor: raw zenoh rings drained at the tick {_us(r['state_us_raw'])} (ours "
          f"{_ratio(r['state_us'], r['state_us_raw'])} it); cross-check, the agents "
          f"themselves (hearing one less hearing none; noisy): "
          f"{_us(r['state_us_from_agents'])}", flush=True)


def _print_logic(r: dict) -> None:
    """Block 4: the tick logic alone."""
    logic, loop = r.get("floor_logic") or {}, r.get("floor_loop") or {}
    cold, hot = logic.get("us_per_tick_at_rate"), logic.get("us_per_tick_back_to_back")
    wake = (loop.get("cpu_fraction") or 0.0) / r["control_hz"] * 1e6
    print(f"4. tick logic at {r['control_hz']:g} Hz between sleeps: {_us(cold)} a tick "
          "(control step, state encoded, a neighbour's state decoded, setpoint packed; no I/O)",
          flush=True)
    print(f"   floors: back to back {_us(hot)} ({_ratio(cold, hot)}: the cold caches' price); "
          f"the bare loop's sleep and wake-up {_us(wake)} a tick, left out (with it: "
          f"{_us(logic.get('us_per_loop_tick_at_rate'))})", flush=True)


def _print_latency(r: dict) -> None:
    """Block 5: neighbour-state latency and loop jitter."""
    ping, cold, loop = (r.get(k) or {} for k in ("raw_ping", "floor_listener", "floor_loop"))
    age, put, net = r["latency_ms_p50"], r["put_latency_ms_p50"], r.get("arrival_latency_ms_p50")
    print(f"5. neighbour-state age (tick -> accepted) p50 {_ms(age)}, p99 "
          f"{_ms(r['latency_ms_p99'])}: the sender's work before its put p50 "
          f"{r['publish_lag_ms_p50']:.2f} ms, then put -> accepted p50 {_ms(put)}, p99 "
          f"{_ms(r['put_latency_ms_p99'])}", flush=True)
    print(f"   of which the network (put -> arrived) p50 {_ms(net)}, p99 "
          f"{_ms(r.get('arrival_latency_ms_p99'))}, the rest the wait for the receiver's tick",
          flush=True)
    print(f"   floors: raw zenoh one way at {r['control_hz']:g} Hz between sleeping processes "
          f"p50 {_ms(cold.get('p50_ms'))}, p99 {_ms(cold.get('p99_ms'))}; raw ping-pong (both "
          f"ends hot) one way p50 {_ms(ping.get('p50_ms'))}, p99 {_ms(ping.get('p99_ms'))}",
          flush=True)
    print(f"   -> put -> arrived p50 {_ratio(net, cold.get('p50_ms'))} the sleeping floor, "
          f"{_ratio(net, ping.get('p50_ms'))} the ping; loop jitter p99: agents median "
          f"{r['jitter_ms_p99_median']:.2f} ms, worst {r['jitter_ms_p99_worst']:.2f} ms, bare "
          f"loop {loop.get('jitter_ms_p99', float('nan')):.2f} ms", flush=True)


def verdict(r: dict) -> list[tuple[str, float | None, float, bool | None]]:
    """Issue 26's three targets against per-node run r: (what, figure, target, met; None:
    not measured, or not judged: the run measured no steady state, ``steady_faults``),
    the figures in the targets' units (% of a core, us, us)."""
    judged = not steady_faults(r)
    node = r.get("node_cpu_fraction")
    tick = (r.get("floor_logic") or {}).get("us_per_tick_at_rate")
    state = r.get("state_us")
    rows = [("node (agent + vehicle share in a fleet of "
             f"{r.get('fleet_vehicles')}) at {r['control_hz']:g} Hz, % of a core",
             None if node is None else 100 * node, 100 * TARGET_NODE_FRACTION),
            (f"the agent's tick logic at {r['control_hz']:g} Hz, us", tick, TARGET_TICK_US),
            ("CPU per received neighbour state, us", state, TARGET_STATE_US)]
    return [(what, x, target, None if not judged or x is None or not math.isfinite(x)
             else x <= target) for what, x, target in rows]


def print_system_bench(duration_s: float = 15.0, sizes=(8, 16, 32, 48, 64),
                       rate_hz: float = 20.0, settle_s: float = 0.0) -> list[dict]:
    from swarm.bench.scale import machine_speed_s

    rows = []
    # The same VM ran this Python 2x slower at some hours than at others: without this
    # figure, two runs' CPU cannot be compared; the load says whether the machine was quiet.
    load = os.getloadavg()[0]
    print(f"machine: sum(range(10**7)) takes {machine_speed_s():.3f} s of CPU; load average "
          f"{load:.2f} over the last minute ({os.cpu_count()} cores)", flush=True)
    with tempfile.TemporaryDirectory(prefix="swarm-bench-") as tmp:
        tmp = Path(tmp)
        t0, t1 = steady_window(duration_s)
        print(f"per node: {NODE_AGENTS} agents at 50 Hz control in a fleet of {FLEET_SIZE} "
              f"vehicles at 200 Hz physics, as `swarm launch` runs it; CPU from {t0:g} s to "
              f"{t1:g} s of the run, every floor beside it in the same run", flush=True)
        node = run_swarm(NODE_AGENTS, 50.0, duration_s, tmp / "node", ping=True,
                         floors=NODE_FLOORS, fleet_of=FLEET_SIZE, settle_s=settle_s)
        node["steady_faults"] = steady_faults(node)
        rows.append(node)
        for fault in node["steady_faults"]:
            print(f"   NOT A STEADY STATE: {fault} (a loaded machine: --settle S waits S s "
                  "more before t = 0)", flush=True)
        for block in (_print_agent, _print_vehicle, _print_states, _print_logic,
                      _print_latency):
            block(node)
        print(f"largest swarm kept at {rate_hz:g} Hz (launched whole; every agent >= 98 % of "
              "its rate, median p99 jitter <= 2x the bare loop's + 1 ms, in the same run)",
              flush=True)
        largest = 0
        for n in sizes:
            r = run_swarm(n, rate_hz, duration_s, tmp / f"ramp-{n}", settle_s=settle_s)
            rows.append(r)
            ok = kept_at_rate(r)
            loop = r["floor_loop"] or {}
            print(f"  {n:3d} agents: rate min {r['achieved_hz_min']:.1f} Hz "
                  f"({r['agents_flown']}/{n} flew), p99 jitter median "
                  f"{r['jitter_ms_p99_median']:.2f} ms (bare loop "
                  f"{loop.get('jitter_ms_p99', 0):.2f} ms), node CPU "
                  f"{_pct(r['node_cpu_fraction'])} (agent {_pct(r['agent_cpu_fraction'])}, "
                  f"fleets of up to {FLEET_SIZE}), latency p50 "
                  f"{r['latency_ms_p50'] or 0:.2f} ms -> {'kept' if ok else 'not kept'}",
                  flush=True)
            if not ok:
                break
            largest = n
        fleets = len(fleet_processes(largest))
        layout = (f" ({largest} agent processes + {fleets} fleet process"
                  f"{'es' if fleets > 1 else ''} + router)" if largest else "")
        print(f"largest swarm kept at {rate_hz:g} Hz on this machine: {largest} agents{layout}",
              flush=True)
    print(f"verdict against issue 26's targets (they ask a quiet machine: load average "
          f"{load:.2f} before, {os.getloadavg()[0]:.2f} after):", flush=True)
    unjudged = "not judged (no steady state)" if node["steady_faults"] else "not measured"
    for what, x, target, met in verdict(node):
        word = {True: "met", False: "not met", None: unjudged}[met]
        print(f"  {what}: {'n/a' if x is None else f'{x:.2f}'} (target <= {target:g}): {word}",
              flush=True)
    return rows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="swarm bench system",
        description=f"The node as `swarm launch` runs it ({NODE_AGENTS} agents at 50 Hz in a "
        f"fleet of {FLEET_SIZE} vehicles, the rest flown by a setpoint driver): the agent's "
        "CPU beside a bare loop, an idle Zenoh session and one put; the vehicle's share of "
        "the fleet; the CPU per received neighbour state beside raw zenoh's; the tick logic "
        "alone; neighbour-state latency beside raw zenoh; then the largest swarm of "
        "processes kept at rate, and a verdict against issue 26's targets. Every floor is "
        "measured in the same run. Prints figures; asserts nothing.")
    p.add_argument("--duration", type=float, default=15.0, help="seconds per run (default 15)")
    p.add_argument("--sizes", default="8,16,32,48,64",
                   help="swarm sizes to try for the largest-swarm search (default "
                   "8,16,32,48,64)")
    p.add_argument("--rate", type=float, default=20.0,
                   help="control rate of the largest-swarm search, Hz (default 20)")
    p.add_argument("--settle", type=float, default=0.0,
                   help="wall s more before t = 0 than the launch's allowance, for a loaded "
                   "machine whose take-offs run into the measured window (default 0)")
    p.add_argument("--json", help="also write the rows to this JSON file")
    p.add_argument("--pong", help=argparse.SUPPRESS)
    p.add_argument("--bare-loop", nargs=4, help=argparse.SUPPRESS)
    p.add_argument("--zenoh-floor", nargs=7, help=argparse.SUPPRESS)
    p.add_argument("--cold-listener", nargs=4, help=argparse.SUPPRESS)
    p.add_argument("--logic-floor", nargs=4, help=argparse.SUPPRESS)
    p.add_argument("--setpoint-driver", nargs=6, help=argparse.SUPPRESS)
    ns = p.parse_args(argv)
    if ns.pong:
        return _pong(ns.pong)
    if ns.bare_loop:
        hz, epoch, dur, out = ns.bare_loop
        return _bare_loop(float(hz), float(epoch), float(dur), out)
    if ns.cold_listener:
        epoch, dur, out, endpoint = ns.cold_listener
        return _cold_listener(float(epoch), float(dur), out, endpoint)
    if ns.logic_floor:
        hz, epoch, dur, out = ns.logic_floor
        return _logic_floor(float(hz), float(epoch), float(dur), out)
    if ns.zenoh_floor:
        variant, hz, epoch, dur, out, endpoint, heard = ns.zenoh_floor
        return _zenoh_floor(variant, float(hz), float(epoch), float(dur), out, endpoint, heard)
    if ns.setpoint_driver:
        scenario, port_base, ids, epoch, dur, out = ns.setpoint_driver
        return _setpoint_driver(scenario, int(port_base), ids, float(epoch), float(dur), out)
    if ns.duration <= 2.0:
        print(f"swarm bench system: error: --duration: more than 2 s (its steady state "
              f"starts at min(2, duration/4) and ends 1 s before the end), got "
              f"{ns.duration!r}", file=sys.stderr)
        return 2
    try:
        sizes = tuple(int(s) for s in ns.sizes.split(","))
    except ValueError:
        print(f"swarm bench system: error: --sizes: not a list of integers: {ns.sizes!r}",
              file=sys.stderr)
        return 2
    if any(not 1 <= n <= 255 for n in sizes):
        print(f"swarm bench system: error: --sizes: each in 1..255, got {ns.sizes!r}",
              file=sys.stderr)
        return 2
    if not 0.0 <= ns.settle <= 600.0:
        print(f"swarm bench system: error: --settle: 0..600 s, got {ns.settle!r}",
              file=sys.stderr)
        return 2
    rows = print_system_bench(ns.duration, sizes, ns.rate, ns.settle)
    if ns.json:
        Path(ns.json).write_text(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())


__all__ = ["FLOORS", "NODE_AGENTS", "NODE_FLOORS", "SEARCH_FLOORS", "SetpointDriver",
           "agent_floor_fraction", "bench_scenario", "driver_member", "floor_figures",
           "floor_members", "kept_at_rate", "main", "ping_pong", "print_system_bench",
           "process_cpu_s", "raw_ping", "run_swarm", "steady_faults", "steady_window",
           "swarm_figures", "swarm_plan", "tick_logic", "verdict"]
