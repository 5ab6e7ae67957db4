"""`swarm bench system`: middleware figures over real processes, each beside its floor.

Every figure is printed next to the floor it is measured against in the same run,
because these machines are shared VMs whose scheduling alone adds milliseconds:

- CPU per node (one agent + its share of the vehicles' fleet process) at 50 Hz
  control and 200 Hz physics, beside an I/O-floor process that does only an
  agent's network traffic (the same Zenoh puts and neighbour subscriptions, no
  work), a tick-logic floor that runs only an agent's tick work (control step,
  state encoding, a neighbour's state decoded, setpoint packed; no I/O) at the
  control rate and then back to back, and a bare Python loop sleeping at the
  control rate; from these, an agent's floor (I/O-only + the logic's cost beyond
  the bare loop's);
- neighbour-state latency between agent processes over Zenoh (p50, p99: the age
  of a neighbour's state when the receiving agent's transport accepts it), split
  into the sender's tick work before its put and put -> accepted (from the
  zenoh timestamp every put carries), beside two floors through the same
  router: raw zenoh puts at the control rate heard by a process that sleeps
  between them, as an agent does, and a raw zenoh-python ping-pong (both ends
  hot), as ratios;
- control-loop jitter (lateness of each tick against its schedule) beside the
  bare loop's, as a ratio;
- the largest swarm kept at rate: the largest size at which every agent keeps
  98 % of its rate and the median agent's p99 jitter stays within 2x the bare
  loop's p99 (+ 1 ms) in the same run.
Prints figures; asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from swarm.app.launcher import (
    LaunchOptions,
    LaunchPlan,
    Member,
    agent_loop_stats,
    fleet_processes,
    plan_launch,
    start_members,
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


def bench_scenario(n: int, control_hz: float):
    """`scale-consensus` with n agents (spanning tree) at control_hz, 200 Hz physics."""
    from swarm.app.scenarios import load_scenario

    base = load_scenario("scale-consensus", agents=n)
    return base.model_copy(update={
        "name": f"bench-{n}",
        "rates": base.rates.model_copy(update={"control_hz": control_hz, "physics_hz": 200.0}),
    })


def _proc_cpu_rss(pid: int) -> tuple[float, float]:
    """(CPU seconds, RSS MB) of a live process (NaN for one gone)."""
    cpu, rss = cpu_seconds(pid), rss_kb(pid)
    return (float("nan") if cpu is None else cpu,
            float("nan") if rss is None else rss / 1024.0)


#: The floor processes run beside a swarm: (name, the `swarm.bench.system` flag).
FLOORS = (("floor_loop", "--bare-loop"), ("floor_rx", "--cold-listener"),
          ("floor_io", "--io-floor"), ("floor_logic", "--logic-floor"))


def floor_members(sc, control_hz: float, epoch: float, duration_s: float, logs: Path,
                  endpoint: str) -> list[Member]:
    """The floors' processes, each writing its figures to logs/NAME.json: a bare sleep
    loop, a cold listener of raw zenoh puts, an I/O-floor process (agent 2's Zenoh
    traffic, no work) and the tick logic alone."""
    hz, times = repr(control_hz), (repr(epoch), repr(duration_s))
    heard = ([j + 1 for j in np.flatnonzero(np.array(sc.graph.adjacency)[1])]
             if sc.n_agents > 1 else [])
    extra = {"--bare-loop": (hz, *times), "--cold-listener": (*times,),
             "--io-floor": (hz, *times), "--logic-floor": (hz, *times)}
    tail = {"--cold-listener": (endpoint,), "--io-floor": (endpoint, ",".join(map(str, heard)))}
    return [Member(name, ("-m", "swarm.bench.system", flag, *extra[flag],
                          str(logs / f"{name}.json"), *tail.get(flag, ())))
            for name, flag in FLOORS]


def swarm_plan(n: int, control_hz: float, duration_s: float, work: Path,
               vehicles: str = "fleet") -> LaunchPlan:
    """The plan of a benchmark swarm in work: `swarm launch`'s members for
    ``bench_scenario(n, control_hz)`` in real time, insecure, agents at nice 0 that stop
    by themselves after duration_s (the scenario written to work/scenario.toml)."""
    from swarm.app.scenarios import scenario_to_toml

    sc = bench_scenario(n, control_hz)
    work.mkdir(parents=True, exist_ok=True)
    opts = LaunchOptions(scenario=str(work / "scenario.toml"), time_scale=1.0, insecure=True,
                         vehicles=vehicles, agent_nice=0)
    plan = plan_launch(opts, sc, work, router_port=free_tcp_port(), port_base=free_udp_base(n),
                       credentials=None, cpus=os.cpu_count() or 1,
                       agent_duration_s=duration_s)
    plan.logs.mkdir(exist_ok=True)
    plan.scenario_file.write_text(scenario_to_toml(sc))
    return plan


def _steady_cpu(group: ProcessGroup, epoch: float, duration_s: float, ping: bool,
                endpoint: str, logs: Path, result: dict) -> tuple[dict, dict, float]:
    """CPU and RSS of every member at the start and the end of the steady state: from 2 s
    after t = 0 (start-up, imports and arming are not the per-tick cost) to 1 s before
    the end; (before, after, wall s between). With ping, the raw ping runs first."""
    while time.time() < epoch + min(2.0, duration_s / 4):
        time.sleep(0.05)
    if ping:
        result["raw_ping"] = raw_ping(endpoint, logs)
    cpu0 = {name: _proc_cpu_rss(p.pid) for name, p in group.procs.items()}
    t0 = time.monotonic()
    while time.time() < epoch + duration_s - 1.0:
        time.sleep(0.2)
    cpu1 = {name: _proc_cpu_rss(p.pid) for name, p in group.procs.items()}
    return cpu0, cpu1, time.monotonic() - t0


def run_swarm(n: int, control_hz: float, duration_s: float, work: Path,
              ping: bool = False, vehicles: str = "fleet", floors: bool = True) -> dict:
    """Router + n vehicles + n agents for duration_s (real time); per-process figures.

    The members are `swarm launch`'s (``swarm_plan``), logs and stats in work/logs. With
    floors, a bare sleep loop and an I/O-floor process (agent 2's Zenoh traffic, no
    work) run beside the swarm, so they meet the same load.
    """
    plan = swarm_plan(n, control_hz, duration_s, work, vehicles)
    group = ProcessGroup(plan.logs)
    result: dict = {"agents": n, "control_hz": control_hz}
    # The launch's own delay: every member's start-up, then the vehicles' take-off, so
    # that t = 0 finds the agents on station in OFFBOARD (the steady state measured).
    startup_s = plan.startup_delay_s
    try:
        start_members(group, [plan.router()])
        wait_for_router(plan.endpoint, 15.0, group.procs["router"], plan.logs / "router.log")
        epoch = time.time() + startup_s
        start_members(group, [*plan.vehicle_members(epoch), *plan.agent_members(epoch)])
        if floors:
            start_members(group, floor_members(plan.scenario, control_hz, epoch, duration_s,
                                               plan.logs, plan.endpoint))
        cpu0, cpu1, wall = _steady_cpu(group, epoch, duration_s, ping, plan.endpoint,
                                       plan.logs, result)
        deadline = epoch + duration_s + 20.0
        for name in [m.name for m in plan.agent_members(epoch)] + (
                [name for name, _ in FLOORS] if floors else []):
            try:  # a late agent is stopped by stop_all; its stats are still written
                group.procs[name].wait(timeout=max(1.0, deadline - time.time()))
            except subprocess.TimeoutExpired:
                print(f"  ({name} still running after its duration; stopping it)",
                      file=sys.stderr)
    finally:
        group.stop_all()
    stats = [s for s in agent_loop_stats(plan.logs, n).values() if s]
    if len(stats) < n:
        raise RuntimeError(f"only {len(stats)} of {n} agents wrote stats (see {plan.logs})")

    def cpu_of(prefix):
        """(CPU fraction of one core summed over the processes of a kind, mean RSS MB)."""
        vals = [(cpu1[k][0] - cpu0[k][0]) / wall for k in cpu0 if k.startswith(prefix)]
        rss = [cpu1[k][1] for k in cpu1 if k.startswith(prefix)]
        return float(np.nansum(vals)), float(np.nanmean(rss)) if rss else float("nan")

    result.update(swarm_figures(stats, duration_s, control_hz, n, cpu_of))
    result["vehicles"] = vehicles
    result["exit_codes_ok"] = all(c == 0 for c in group.exit_codes.values())
    if floors:
        for name, _ in FLOORS:
            f = plan.logs / f"{name}.json"
            result[name] = json.loads(f.read_text()) if f.exists() else None
            if result[name] is not None:
                result[name]["cpu_fraction_steady"] = cpu_of(name)[0]
    return result


def swarm_figures(stats: list[dict], duration_s: float, control_hz: float, n: int,
                  cpu_of) -> dict:
    """A run's figures from its agents' stats files and cpu_of(prefix) -> (CPU fraction
    of a core summed over the processes named prefix..., their mean RSS MB)."""
    # An agent that flew less than half the run started late: its rate says nothing.
    flown = [s for s in stats if s["ticks"] >= 0.5 * duration_s * control_hz]
    lat = [s for s in stats if s["neighbour_latency_ms_p50"] is not None]
    put = [s for s in stats if s.get("put_latency_ms_p50") is not None]
    agent_cpu, vehicle_cpu = cpu_of("agent")[0] / n, cpu_of("vehicle")[0] / n
    return {
        "agents_flown": len(flown),
        "achieved_hz_mean": float(np.mean([s["achieved_hz_wall"] for s in flown]))
        if flown else 0.0,
        "achieved_hz_min": float(min(s["achieved_hz_wall"] for s in flown)) if flown else 0.0,
        "jitter_ms_p50": float(np.median([s["jitter_ms_p50"] for s in stats])),
        "jitter_ms_p99_worst": float(max(s["jitter_ms_p99"] for s in stats)),
        "jitter_ms_p99_median": float(np.median([s["jitter_ms_p99"] for s in stats])),
        "overruns": int(sum(s["overruns"] for s in stats)),
        "latency_ms_p50": float(np.median([s["neighbour_latency_ms_p50"] for s in lat]))
        if lat else None,
        "latency_ms_p99": float(max(s["neighbour_latency_ms_p99"] for s in lat)) if lat else None,
        # The two shares of that age: the sender's tick work before its put, and the
        # network's (put -> accepted by the receiver's transport).
        "publish_lag_ms_p50": float(np.median([s["publish_lag_ms_p50"] for s in stats])),
        "put_latency_ms_p50": float(np.median([s["put_latency_ms_p50"] for s in put]))
        if put else None,
        "put_latency_ms_p99": float(max(s["put_latency_ms_p99"] for s in put)) if put else None,
        "agent_cpu_fraction": agent_cpu,
        "agent_rss_mb": float(np.mean([s["max_rss_mb"] for s in stats])),
        "vehicle_cpu_fraction": vehicle_cpu,  # per vehicle: its share of its process
        "vehicle_rss_mb": cpu_of("vehicle")[1],
        "node_cpu_fraction": agent_cpu + vehicle_cpu,
        "router_cpu_fraction": cpu_of("router")[0],
    }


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
    from swarm.runtime.clock import SimClock
    from swarm.runtime.loopstats import BoundedStats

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
    from swarm.net import messages
    from swarm.runtime import agent_logic

    rng = np.random.default_rng(0)
    ctx = agent_logic.agent_context(sc, agent_id)
    heard = ctx.heard_ids[0] if ctx.heard_ids else agent_id
    position, other = np.array([1.0, 2.0]), np.array([3.0, 1.0])
    memory = agent_logic.initial_memory(sc, agent_id, position, rng)
    peer = agent_logic.initial_memory(sc, heard, other, rng)
    peer, _ = agent_logic.control_step(sc, heard, peer, 0.1, other, {})
    payload = agent_logic.state_payload(sc, heard, peer, 1, 0.1, other)
    neighbours = {heard: messages.decode(messages.AgentState, payload, key_sender=heard)}
    mav = new_codec(255, 190)
    seq = [0]

    def tick() -> tuple:
        state = messages.decode(messages.AgentState, payload, key_sender=heard)
        mem, out = agent_logic.control_step(sc, agent_id, memory, 0.2, position, neighbours)
        agent_logic.state_payload(sc, agent_id, mem, seq[0], 0.2, position)
        seq[0] += 1
        return state, pack_velocity_setpoint(mav, seq[0], 1, 1, 1, 3527, float(out.u[0, 0]),
                                              float(out.u[0, 1]), 0.0)

    return tick


def _logic_floor(hz: float, epoch: float, duration_s: float, out: str,
                 back_to_back: int = 2000) -> int:
    """The agent's tick logic alone (`tick_logic`), at the control rate between sleeps
    as an agent runs it, then `back_to_back` times in a row: CPU us per tick each way.
    The ratio is what this machine charges a tick for the caches it finds cold."""
    from swarm.runtime.clock import SimClock

    sc = bench_scenario(4, hz)
    tick = tick_logic(sc, 2)
    for _ in range(50):  # imports, first calls and specialisation are not the tick
        tick()
    clock = SimClock(epoch=epoch)
    clock.sleep_until(0.0)
    c0, t_next, ticks = time.process_time(), max(clock.now(), 0.0), 0
    w0 = time.monotonic()
    while t_next < duration_s:
        clock.sleep_until(t_next)
        tick()
        ticks += 1
        t_next += 1.0 / hz
    wall, cpu = time.monotonic() - w0, time.process_time() - c0
    c1 = time.process_time()
    for _ in range(back_to_back):
        tick()
    hot = (time.process_time() - c1) / back_to_back
    Path(out).write_text(json.dumps({
        "ticks": ticks, "cpu_fraction": cpu / wall if wall > 0 else 0.0,
        "us_per_tick_at_rate": cpu / ticks * 1e6 if ticks else None,
        "us_per_tick_back_to_back": hot * 1e6}))
    return 0


def _floor_session(endpoint: str):
    """A plain client session to endpoint (no TLS: the floors' router is insecure), on the
    runtime our processes use, so the floors compare like with like."""
    from swarm.net.netconfig import NetworkConfig
    from swarm.net.zenoh_transport import open_session, to_zenoh_config

    return open_session(to_zenoh_config(NetworkConfig(mode="client", connect=[endpoint])),
                        "bench floor: cannot open zenoh session")


def _io_floor(hz: float, epoch: float, duration_s: float, out: str, endpoint: str,
              heard: str) -> int:
    """The I/O floor of an agent: its Zenoh session, a put of a state-sized payload per
    tick and subscriptions to the states an agent hears; no decoding, no work."""
    from swarm.runtime.clock import SimClock

    clock = SimClock(epoch=epoch)
    received = [0]
    with _floor_session(endpoint) as session:
        subs = [session.declare_subscriber(f"swarm/agent/{j}/state",
                                           lambda _s: received.__setitem__(0, received[0] + 1))
                for j in (int(x) for x in heard.split(",") if x)]
        pub = session.declare_publisher("bench/floor/state")
        clock.sleep_until(0.0)
        c0, t_next = time.process_time(), max(clock.now(), 0.0)
        w0 = time.monotonic()
        while t_next < duration_s:
            clock.sleep_until(t_next)
            # About the size of an AgentState, stamped as the agents' puts are.
            pub.put(b"x" * 450, timestamp=session.new_timestamp())
            t_next += 1.0 / hz
        wall = time.monotonic() - w0
        for sub in subs:
            sub.undeclare()
        pub.undeclare()
    Path(out).write_text(json.dumps({
        "received": received[0], "subscriptions": len(subs),
        "cpu_fraction": (time.process_time() - c0) / wall if wall > 0 else 0.0}))
    return 0


def _cold_listener(epoch: float, duration_s: float, out: str, endpoint: str) -> int:
    """The latency floor at the agents' rate: the I/O-floor's timestamped puts, heard by a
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
        sub = session.declare_subscriber("bench/floor/state", on_sample)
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


def raw_ping(endpoint: str, work: Path, count: int = 500) -> dict:
    """One-way latency floor: zenoh-python ping-pong with a child process, RTT / 2."""
    group = ProcessGroup(work)
    pong = group.start("pong", ["-m", "swarm.bench.system", "--pong", endpoint])
    try:
        rtts = []
        with _floor_session(endpoint) as session:
            import threading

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
    finally:
        group.stop(["pong"])
    one_way = np.array(rtts) / 2 * 1e3
    return {"samples": int(one_way.size), "p50_ms": float(np.percentile(one_way, 50)),
            "p99_ms": float(np.percentile(one_way, 99))}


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
    return "n/a" if x is None else f"{100 * x:.2f} %"


def _ratio(x: float | None, floor: float | None) -> str:
    return "n/a" if not x or not floor else f"{x / floor:.1f}x"


def _print_latency(r: dict, ping: dict, cold: dict, loop: dict) -> None:
    age, put = r["latency_ms_p50"], r["put_latency_ms_p50"]
    print(f"  neighbour-state age p50 {age or 0:.3f} ms, p99 {r['latency_ms_p99'] or 0:.3f} ms "
          f"(tick -> accepted) = the sender's tick work before its put "
          f"{r['publish_lag_ms_p50']:.2f} ms + put -> accepted p50 {put or 0:.3f} ms, p99 "
          f"{r['put_latency_ms_p99'] or 0:.3f} ms", flush=True)
    print(f"  floors in the same run: raw zenoh one way at {r['control_hz']:g} Hz between "
          f"sleeping processes p50 {cold.get('p50_ms') or 0:.3f} ms, p99 "
          f"{cold.get('p99_ms') or 0:.3f} ms; raw zenoh ping-pong (both ends hot) one way "
          f"p50 {ping['p50_ms']:.3f} ms, p99 {ping['p99_ms']:.3f} ms", flush=True)
    print(f"  -> put -> accepted p50 {_ratio(put, cold.get('p50_ms'))} the sleeping floor, "
          f"{_ratio(put, ping['p50_ms'])} the ping; age p50 {_ratio(age, cold.get('p50_ms'))} "
          f"the sleeping floor, {_ratio(age, ping['p50_ms'])} the ping; age p99 against the "
          f"bare loop's p99 + 2 ms: {r['latency_ms_p99'] or 0:.2f} vs "
          f"{loop.get('jitter_ms_p99', 0) + 2:.2f} ms", flush=True)


def agent_floor_fraction(r: dict) -> float | None:
    """A lower bound on one agent's CPU (fraction of a core) in run r, from its floors:
    the I/O-only agent (sleeps, puts and receives as an agent does) plus the tick
    logic's own cost at the rate (the logic floor's CPU less the bare loop's, since
    both floors sleep as an agent does). An agent's MAVLink I/O and its vehicle come
    on top."""
    io, logic, loop = (r.get(k) or {} for k in ("floor_io", "floor_logic", "floor_loop"))
    parts = [f.get("cpu_fraction_steady") for f in (io, logic, loop)]
    if any(x is None or not np.isfinite(x) for x in parts):
        return None
    return parts[0] + max(0.0, parts[1] - parts[2])


def _print_logic_floor(r: dict) -> None:
    logic, loop = r.get("floor_logic") or {}, r.get("floor_loop") or {}
    hot, cold = logic.get("us_per_tick_back_to_back"), logic.get("us_per_tick_at_rate")
    if not hot or not cold:
        print("  tick logic floor: n/a (its process wrote no figures)", flush=True)
        return
    wake_us = (loop.get("cpu_fraction") or 0.0) / r["control_hz"] * 1e6
    floor = agent_floor_fraction(r)
    # The ratio leaves out the sleep and wake-up, which the bare loop pays too.
    print(f"  the agent's tick logic alone, no I/O (control step, state encoded, a "
          f"neighbour's state decoded, setpoint packed): {hot:.0f} us a tick back to back, "
          f"{cold:.0f} us a tick at {r['control_hz']:g} Hz between sleeps, of which the "
          f"bare loop's sleep and wake-up {wake_us:.0f} us ({(cold - wake_us) / hot:.1f}x "
          f"the work back to back), {_pct(logic.get('cpu_fraction_steady'))} of a core",
          flush=True)
    print(f"  -> an agent's floor in this run, before its MAVLink I/O and its vehicle: "
          f"I/O-only + tick logic - bare loop = {_pct(floor)}; the agent measured "
          f"{_pct(r['agent_cpu_fraction'])}", flush=True)


def print_system_bench(duration_s: float = 15.0, sizes=(8, 16, 32, 48, 64),
                       rate_hz: float = 20.0) -> list[dict]:
    from swarm.bench.scale import machine_speed_s

    rows = []
    # The same VM ran this Python 2x slower at some hours than at others: without this
    # figure, two runs' CPU cannot be compared.
    print(f"machine: sum(range(10**7)) takes {machine_speed_s():.3f} s of CPU", flush=True)
    with tempfile.TemporaryDirectory(prefix="swarm-bench-") as tmp:
        tmp = Path(tmp)
        print("per node at 50 Hz control, 200 Hz physics (4 agents; CPU in the steady state)",
              flush=True)
        for vehicles in ("fleet", "each"):
            r = run_swarm(4, 50.0, duration_s, tmp / f"n4-{vehicles}", ping=vehicles == "fleet",
                          vehicles=vehicles)
            rows.append(r)
            loop, io = r["floor_loop"] or {}, r["floor_io"] or {}
            print(f"  vehicles {vehicles:5s}: node {_pct(r['node_cpu_fraction'])} = agent "
                  f"{_pct(r['agent_cpu_fraction'])} + vehicle {_pct(r['vehicle_cpu_fraction'])}"
                  f"; floors beside it: I/O-only agent {_pct(io.get('cpu_fraction_steady'))}, "
                  f"bare loop {_pct(loop.get('cpu_fraction_steady'))}; router "
                  f"{_pct(r['router_cpu_fraction'])}", flush=True)
            _print_logic_floor(r)
            if "raw_ping" in r:
                _print_latency(r, r["raw_ping"], r["floor_rx"] or {}, loop)
                print(f"  loop jitter p99: agents median {r['jitter_ms_p99_median']:.2f} ms, "
                      f"worst {r['jitter_ms_p99_worst']:.2f} ms; bare loop "
                      f"{loop.get('jitter_ms_p99', float('nan')):.2f} ms", flush=True)
        print(f"largest swarm kept at {rate_hz:g} Hz (every agent >= 98 % of its rate, median "
              "p99 jitter <= 2x the bare loop's + 1 ms, in the same run)", flush=True)
        largest = 0
        for n in sizes:
            r = run_swarm(n, rate_hz, duration_s, tmp / f"ramp-{n}")
            rows.append(r)
            ok = kept_at_rate(r)
            loop = r["floor_loop"] or {}
            print(f"  {n:3d} agents: rate min {r['achieved_hz_min']:.1f} Hz "
                  f"({r['agents_flown']}/{n} flew), p99 jitter median "
                  f"{r['jitter_ms_p99_median']:.2f} ms (bare loop "
                  f"{loop.get('jitter_ms_p99', 0):.2f} ms), node CPU "
                  f"{_pct(r['node_cpu_fraction'])} (agent {_pct(r['agent_cpu_fraction'])}, "
                  f"its floor {_pct(agent_floor_fraction(r))}), latency p50 "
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
    return rows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="swarm bench system",
        description="CPU per node (agent + vehicle) beside an I/O-only agent, the agent's "
        "tick logic alone (at the rate and back to back) and a bare loop, neighbour-state "
        "latency over Zenoh beside a raw zenoh ping, loop jitter beside a bare sleep loop, "
        "and the largest swarm of processes kept at rate; every floor is measured in the "
        "same run. Prints figures; asserts nothing.")
    p.add_argument("--duration", type=float, default=15.0, help="seconds per run (default 15)")
    p.add_argument("--sizes", default="8,16,32,48,64",
                   help="swarm sizes to try for the largest-swarm search (default "
                   "8,16,32,48,64)")
    p.add_argument("--rate", type=float, default=20.0,
                   help="control rate of the largest-swarm search, Hz (default 20)")
    p.add_argument("--json", help="also write the rows to this JSON file")
    p.add_argument("--pong", help=argparse.SUPPRESS)
    p.add_argument("--bare-loop", nargs=4, help=argparse.SUPPRESS)
    p.add_argument("--io-floor", nargs=6, help=argparse.SUPPRESS)
    p.add_argument("--cold-listener", nargs=4, help=argparse.SUPPRESS)
    p.add_argument("--logic-floor", nargs=4, help=argparse.SUPPRESS)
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
    if ns.io_floor:
        hz, epoch, dur, out, endpoint, heard = ns.io_floor
        return _io_floor(float(hz), float(epoch), float(dur), out, endpoint, heard)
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
    rows = print_system_bench(ns.duration, sizes, ns.rate)
    if ns.json:
        Path(ns.json).write_text(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())


__all__ = ["FLOORS", "agent_floor_fraction", "bench_scenario", "floor_members", "kept_at_rate",
           "main", "print_system_bench", "raw_ping", "run_swarm", "swarm_figures",
           "swarm_plan", "tick_logic"]
