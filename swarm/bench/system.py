"""`swarm bench system`: middleware figures over real processes (a shell module).

- neighbour-state latency between agent processes over Zenoh (p50, p99: the age
  of a neighbour's state when the receiving agent's transport accepts it),
  beside a raw zenoh-python ping-pong between two processes (the floor), in
  one run through the same router;
- control-loop timing per agent process (achieved rate, lateness of each tick
  against its schedule as the jitter) at 20 Hz and 50 Hz, CPU and memory per
  agent and per vehicle process;
- the largest swarm of agent + vehicle processes this machine keeps at 20 Hz
  with p99 jitter under 10 ms.
Prints figures; asserts nothing. Figures depend on machine load: compare the
rows of one run.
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

from swarm.app.launcher import SWARM_COMMAND
from swarm.app.processes import (
    ProcessGroup,
    free_tcp_port,
    free_udp_base,
    wait_for_router,
    wait_until,
)

PONG_ALIVE_KEY = "bench/alive/pong"


def bench_scenario(n: int, control_hz: float):
    """A fixed-reference scenario of n agents on a random spanning-tree graph."""
    from swarm.app.scenarios import load_scenario
    from swarm.core.graph import spanning_tree_graph

    base = load_scenario("paper-consensus")
    g = spanning_tree_graph(n, np.random.default_rng(n))
    ang = np.linspace(0, 2 * np.pi, n, endpoint=False)
    starts = np.column_stack([20 * np.cos(ang), 20 * np.sin(ang)]).round(3).tolist()
    return base.model_copy(update={
        "name": f"bench-{n}", "initial_positions": starts,
        "graph": base.graph.model_copy(update={"adjacency": g.adjacency.tolist(),
                                               "pinning": g.pinning.tolist()}),
        "rates": base.rates.model_copy(update={"control_hz": control_hz, "physics_hz": 200.0}),
        "gains": base.gains.model_copy(update={"inverse": "distributed"}),
    })


def _proc_cpu_rss(pid: int) -> tuple[float, float]:
    """(CPU seconds, RSS MB) of a live process from /proc."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        ticks = os.sysconf("SC_CLK_TCK")
        cpu = (int(stat[11]) + int(stat[12])) / ticks
        rss = 0.0
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                rss = int(line.split()[1]) / 1024.0
        return cpu, rss
    except (OSError, IndexError, ValueError):
        return float("nan"), float("nan")


def run_swarm(n: int, control_hz: float, duration_s: float, work: Path,
              ping: bool = False, vehicles: str = "fleet") -> dict:
    """Router + n vehicles + n agents for duration_s (real time); per-process figures."""
    from swarm.app.scenarios import scenario_to_toml

    work.mkdir(parents=True, exist_ok=True)
    sc = bench_scenario(n, control_hz)
    scen = work / "scenario.toml"
    scen.write_text(scenario_to_toml(sc))
    group = ProcessGroup(work)
    port = free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    base = free_udp_base(n)
    net = ["--mode", "client", "--connect", endpoint]
    result: dict = {"agents": n, "control_hz": control_hz}
    try:
        router = group.start("router", [*SWARM_COMMAND, "router", "--insecure",
                                        "--listen", endpoint])
        wait_for_router(endpoint, 15.0, router, work / "router.log")
        epoch = time.time() + 4.0 + 0.15 * n
        clock = ["--epoch", repr(epoch), "--time-scale", "1.0"]
        if vehicles == "fleet":
            group.start("vehicles", [*SWARM_COMMAND, "vehicle", "--id", f"1-{n}", "--scenario",
                                     str(scen), "--port-base", str(base), *clock])
        else:
            for i in range(1, n + 1):
                group.start(f"vehicle{i}", [*SWARM_COMMAND, "vehicle", "--id", str(i),
                                            "--scenario", str(scen), "--port-base", str(base),
                                            *clock])
        for i in range(1, n + 1):
            group.start(f"agent{i}", [*SWARM_COMMAND, "agent", "--id", str(i), "--scenario",
                                      str(scen), "--port-base", str(base), *net, *clock,
                                      "--duration", repr(duration_s),
                                      "--stats-file", str(work / f"agent{i}.json")])
        if ping:
            result["raw_ping"] = raw_ping(endpoint, work)
        # CPU is measured in the steady state: from 2 s after t = 0 (start-up, imports and
        # arming are not the per-tick cost) to 1 s before the end.
        while time.time() < epoch + min(2.0, duration_s / 4):
            time.sleep(0.05)
        cpu0 = {name: _proc_cpu_rss(p.pid) for name, p in group.procs.items()}
        t0 = time.monotonic()
        deadline = epoch + duration_s + 20.0
        while time.time() < epoch + duration_s - 1.0:
            time.sleep(0.2)
        cpu1 = {name: _proc_cpu_rss(p.pid) for name, p in group.procs.items()}
        wall = time.monotonic() - t0
        for i in range(1, n + 1):
            try:  # a late agent is stopped by stop_all; its stats are still written
                group.procs[f"agent{i}"].wait(timeout=max(1.0, deadline - time.time()))
            except subprocess.TimeoutExpired:
                print(f"  (agent {i} still running after its duration; stopping it)",
                      file=sys.stderr)
    finally:
        group.stop_all()
    stats = []
    for i in range(1, n + 1):
        f = work / f"agent{i}.json"
        if f.exists():
            stats.append(json.loads(f.read_text()))
    if len(stats) < n:
        raise RuntimeError(f"only {len(stats)} of {n} agents wrote stats (see {work})")

    def cpu_of(prefix):
        """(CPU fraction of one core summed over the processes of a kind, mean RSS MB)."""
        vals = [(cpu1[k][0] - cpu0[k][0]) / wall for k in cpu0 if k.startswith(prefix)]
        rss = [cpu1[k][1] for k in cpu1 if k.startswith(prefix)]
        return float(np.nansum(vals)), float(np.nanmean(rss))

    lat = [s for s in stats if s["neighbour_latency_ms_p50"] is not None]
    agent_cpu, vehicle_cpu = cpu_of("agent")[0] / n, cpu_of("vehicle")[0] / n
    result.update({
        "vehicles": vehicles,
        "achieved_hz_mean": float(np.mean([s["achieved_hz_wall"] for s in stats])),
        "achieved_hz_min": float(min(s["achieved_hz_wall"] for s in stats)),
        "jitter_ms_p50": float(np.median([s["jitter_ms_p50"] for s in stats])),
        "jitter_ms_p99_worst": float(max(s["jitter_ms_p99"] for s in stats)),
        "jitter_ms_p99_median": float(np.median([s["jitter_ms_p99"] for s in stats])),
        "overruns": int(sum(s["overruns"] for s in stats)),
        "latency_ms_p50": float(np.median([s["neighbour_latency_ms_p50"] for s in lat]))
        if lat else None,
        "latency_ms_p99": float(max(s["neighbour_latency_ms_p99"] for s in lat)) if lat else None,
        "agent_cpu_fraction": agent_cpu,
        "agent_rss_mb": float(np.mean([s["max_rss_mb"] for s in stats])),
        "vehicle_cpu_fraction": vehicle_cpu,  # per vehicle: its process's share
        "vehicle_rss_mb": cpu_of("vehicle")[1],
        "node_cpu_fraction": agent_cpu + vehicle_cpu,
        "router_cpu_fraction": cpu_of("router")[0],
        "exit_codes_ok": all(c == 0 for c in group.exit_codes.values()),
    })
    return result


def raw_ping(endpoint: str, work: Path, count: int = 500) -> dict:
    """One-way latency floor: zenoh-python ping-pong with a child process, RTT / 2."""
    import zenoh

    from swarm.net.netconfig import NetworkConfig
    from swarm.net.zenoh_transport import to_zenoh_config

    group = ProcessGroup(work)
    pong = group.start("pong", ["-m", "swarm.bench.system", "--pong", endpoint])
    try:
        conf = to_zenoh_config(NetworkConfig(mode="client", connect=[endpoint]))
        rtts = []
        with zenoh.open(conf) as session:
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
    import signal
    import threading

    import zenoh

    from swarm.net.netconfig import NetworkConfig
    from swarm.net.zenoh_transport import to_zenoh_config

    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    conf = to_zenoh_config(NetworkConfig(mode="client", connect=[endpoint]))
    with zenoh.open(conf) as session:
        pub = session.declare_publisher("bench/pong", express=True)
        sub = session.declare_subscriber("bench/ping",
                                         lambda s: pub.put(s.payload.to_bytes()))
        token = session.liveliness().declare_token(PONG_ALIVE_KEY)
        stop.wait()
        token.undeclare()
        sub.undeclare()
        pub.undeclare()
    return 0


def print_system_bench(duration_s: float = 12.0, sizes=(4, 8, 12, 16, 24)) -> list[dict]:
    rows = []
    with tempfile.TemporaryDirectory(prefix="swarm-bench-") as tmp:
        tmp = Path(tmp)
        print("latency and loop timing, 4 agents + 4 vehicles, real time", flush=True)
        for hz in (20.0, 50.0):
            r = run_swarm(4, hz, duration_s, tmp / f"n4-{hz:g}", ping=(hz == 20.0))
            rows.append(r)
            if "raw_ping" in r:
                rp = r["raw_ping"]
                print(f"  raw zenoh ping (floor), one way: p50 {rp['p50_ms']:.3f} ms, "
                      f"p99 {rp['p99_ms']:.3f} ms ({rp['samples']} samples)", flush=True)
            print(f"  {hz:4.0f} Hz: neighbour-state latency p50 {r['latency_ms_p50']:.3f} ms "
                  f"p99 {r['latency_ms_p99']:.3f} ms; loop {r['achieved_hz_mean']:.1f} Hz, "
                  f"jitter p50 {r['jitter_ms_p50']:.2f} ms, p99 (worst agent) "
                  f"{r['jitter_ms_p99_worst']:.2f} ms; agent CPU "
                  f"{100 * r['agent_cpu_fraction']:.1f} % RSS {r['agent_rss_mb']:.0f} MB; vehicle "
                  f"CPU {100 * r['vehicle_cpu_fraction']:.1f} % RSS {r['vehicle_rss_mb']:.0f} MB",
                  flush=True)
        print("largest swarm at 20 Hz with p99 jitter < 10 ms (agent + vehicle per node)",
              flush=True)
        largest = 0
        for n in sizes:
            r = run_swarm(n, 20.0, duration_s, tmp / f"ramp-{n}")
            rows.append(r)
            ok = r["jitter_ms_p99_worst"] < 10.0
            print(f"  {n:3d} agents: {r['achieved_hz_mean']:.1f} Hz, p99 jitter (worst) "
                  f"{r['jitter_ms_p99_worst']:.2f} ms, latency p99 {r['latency_ms_p99']:.2f} ms "
                  f"-> {'ok' if ok else 'over'}", flush=True)
            if not ok:
                break
            largest = n
        print(f"largest swarm kept at 20 Hz, p99 jitter < 10 ms: {largest} agents "
              f"({2 * largest} processes + router)", flush=True)
    return rows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="swarm bench system",
        description="Neighbour-state latency over Zenoh beside a raw zenoh ping, control-loop "
        "rate and jitter at 20 and 50 Hz, CPU and memory per agent and vehicle process, and "
        "the largest swarm of processes kept at 20 Hz with p99 jitter < 10 ms. Prints figures.")
    p.add_argument("--duration", type=float, default=12.0, help="seconds per run (default 12)")
    p.add_argument("--sizes", default="4,8,12,16,24",
                   help="swarm sizes to try for the largest-swarm search (default 4,8,12,16,24)")
    p.add_argument("--json", help="also write the rows to this JSON file")
    p.add_argument("--pong", help=argparse.SUPPRESS)
    ns = p.parse_args(argv)
    if ns.pong:
        return _pong(ns.pong)
    try:
        sizes = tuple(int(s) for s in ns.sizes.split(","))
    except ValueError:
        print(f"swarm bench system: error: --sizes: not a list of integers: {ns.sizes!r}",
              file=sys.stderr)
        return 2
    rows = print_system_bench(ns.duration, sizes)
    if ns.json:
        Path(ns.json).write_text(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())


__all__ = ["bench_scenario", "main", "print_system_bench", "raw_ping", "run_swarm"]
