"""`swarm bench scale`: a swarm of processes against the batch simulator, same scenario.

Runs ``swarm launch SCENARIO --agents N`` in real time (N agent processes, one fleet
process for their vehicles, the router, the recording launcher) and the batch
simulator on the same scenario, then prints how the two gathered, side by side:

- the farthest agent's tracking error at the end (the issue's "final error"), and
  its median, 90th percentile and the rms of every agent over the last
  ``--window`` seconds: a sliding-mode swarm chatters about its reference, so one
  instant is one sample of that chattering (the batch's own end value can be a
  fifth of its median over the last 10 s);
- when every agent was first within the scenario's success radius of the source;
- control overruns (ticks a whole period late) and when they happened, members
  that died, and the CPU of each kind of process over the steady part of the run
  (read from /proc), beside a fixed piece of Python timed on this machine.

Checks against issue 9's target (within 2x of the batch's final error and time to
the radius, no control overrun) are printed, not asserted: it is a benchmark.
Writes scale.json and scale.png (the farthest agent's error against time, both
runs) in --out.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import threading
import time
from pathlib import Path

import numpy as np

from swarm.app.procfs import child_processes
from swarm.core.errors import ConfigError, SwarmError
from swarm.core.metrics import summarize

WINDOW_S = 10.0
TARGET_RATIO = 2.0  # issue 9: within 2x of the batch's final error and time to the radius


def gathering_figures(times: np.ndarray, positions: np.ndarray, references: np.ndarray,
                      offsets: np.ndarray, source: np.ndarray, theta: float,
                      radius: float, window_s: float = WINDOW_S,
                      keep: np.ndarray | None = None) -> dict:
    """How a run gathered. times (T,) s; positions, references (T, N, 2) m; offsets (N, 2)
    m; source (2,) m; radius m; keep (N,) bool: the agents counted (a run's survivors, as
    summary.json counts them; None: all). The farthest agent's tracking error at the end
    (``final_m``, as summary.json's final_tracking_error_m) and over the last window_s
    (median, p90, max), the rms of every agent's error over that window, the first time
    every agent was within radius of the source (None if never), and ``agents``, how
    many were counted."""
    if keep is not None:
        positions, references, offsets = positions[:, keep], references[:, keep], offsets[keep]
    summary = summarize(times, positions, references, np.zeros_like(positions), offsets,
                        source, theta, radius)
    tracking = np.linalg.norm(positions - references - offsets[None], axis=-1)  # (T, N)
    worst = tracking.max(axis=1)
    tail = times >= times[-1] - window_s
    return {
        "final_m": summary["final_tracking_error_m"],
        "window_median_m": float(np.median(worst[tail])),
        "window_p90_m": float(np.percentile(worst[tail], 90)),
        "window_max_m": float(worst[tail].max()),
        "window_rms_m": float(np.sqrt(np.mean(tracking[tail] ** 2))),
        "first_all_within_radius_s": summary["first_time_all_within_radius_s"],
        "agents": int(positions.shape[1]),
    }


def _ratio(a: float | None, b: float | None) -> float | None:
    if a is None or b is None or not b > 0:
        return None
    return a / b


def position_ages(agent_stats: list[dict]) -> dict | None:
    """How old the positions the agents flew on were at their ticks, counted from the
    link's read of each (each agent's stats file): the median over agents of their p50
    and p99, and the worst agent's max, wall ms. None when no agent wrote them. The
    vehicles' telemetry is 30 Hz, so up to 33 ms is the stream's own spacing; more is
    the simulator lagging (a datagram's wait in the socket before the read does not
    show): a position 0.4 s old flown at 5 m/s is 2 m wrong."""
    rows = [r for r in agent_stats if r.get("position_age_ms_p99") is not None]
    if not rows:
        return None
    return {"p50_ms": float(np.median([r["position_age_ms_p50"] for r in rows])),
            "p99_ms": float(np.median([r["position_age_ms_p99"] for r in rows])),
            "max_ms": float(max(r["position_age_ms_max"] for r in rows)),
            "agents": len(rows)}


def compare(batch: dict, processes: dict, overruns: int, dead_at_end: list) -> dict:
    """Ratios processes / batch of `gathering_figures`, and issue 9's checks (None where a
    figure is missing: a run that never gathered has no time to the radius)."""
    ratios = {key: _ratio(processes[key], batch[key]) for key in batch if key != "agents"}
    time_ratio = ratios["first_all_within_radius_s"]
    return {
        "ratios": ratios,
        "final_within_target": ratios["final_m"] is not None
        and ratios["final_m"] <= TARGET_RATIO,
        "window_median_within_target": ratios["window_median_m"] is not None
        and ratios["window_median_m"] <= TARGET_RATIO,
        "time_within_target": time_ratio is not None and time_ratio <= TARGET_RATIO,
        "no_overruns": overruns == 0,
        "none_dead": not dead_at_end,
    }


def role_of(argv: list[str]) -> str:
    """The kind of swarm process a command line starts (`swarm agent ...` -> 'agents')."""
    words = set(argv)
    for word, role in (("agent", "agents"), ("vehicle", "vehicles"), ("router", "router"),
                       ("plume-server", "plume server")):
        if word in words:
            return role
    return "other"


def _children_cpu(parent: int) -> dict[int, tuple[str, float]]:
    """{pid: (role, CPU s)} of parent's direct children, from /proc."""
    return {pid: (role_of(argv), cpu) for pid, (argv, cpu) in child_processes(parent).items()}


class CpuShares:
    """CPU share of each kind of process between two instants (wall), sampled on a thread.

    The launcher and its recorder run in this process: they are 'launcher (recorder)'."""

    def __init__(self) -> None:
        self.shares: dict[str, float] = {}
        self.counts: dict[str, int] = {}
        self.window_s = 0.0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self, launch_json: Path, from_s: float, to_s: float) -> None:
        """Sample from wall epoch + from_s to epoch + to_s; the epoch is read from the
        launch's launch.json once one written by this launch appears (its epoch, the
        launch's t = 0, is after this call)."""
        self._thread = threading.Thread(target=self._run, args=(launch_json, from_s, to_s),
                                        daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)

    def _wait_until(self, wall: float) -> bool:
        return not self._stop.wait(max(0.0, wall - time.time()))

    def _run(self, launch_json: Path, from_s: float, to_s: float) -> None:
        started = time.time()
        epoch = None
        while epoch is None and not self._stop.wait(0.5):
            try:
                epoch = float(json.loads(launch_json.read_text())["epoch"])
            except (OSError, ValueError, KeyError, TypeError):
                continue
            if epoch < started:  # an earlier run's file in the same --out: not this launch
                epoch = None
        if epoch is None or not self._wait_until(epoch + from_s):
            return
        me = os.getpid()
        before, own_before, wall0 = _children_cpu(me), time.process_time(), time.monotonic()
        if not self._wait_until(epoch + to_s):
            return
        after, own_after = _children_cpu(me), time.process_time()
        self.window_s = time.monotonic() - wall0
        shares: dict[str, float] = {"launcher (recorder)": own_after - own_before}
        counts = {"launcher (recorder)": 1}
        for pid, (role, cpu) in after.items():
            if pid in before:  # alive through the whole window
                shares[role] = shares.get(role, 0.0) + cpu - before[pid][1]
                counts[role] = counts.get(role, 0) + 1
        self.shares = {r: c / self.window_s for r, c in shares.items()}
        self.counts = counts


def machine_speed_s() -> float:
    """CPU seconds of a fixed piece of Python (sum(range(10**7))): these VMs differ by 1.5x
    from one day to the next, and every figure here moves with it."""
    start = time.process_time()
    sum(range(10**7))
    return time.process_time() - start


def _json_safe(value):
    """value with every non-finite float as None (JSON has no NaN)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    return value


def _fmt(value: float | None, unit: str = "", digits: int = 3) -> str:
    return "-" if value is None else f"{value:.{digits}f}{unit}"


def plot(times_b, worst_b, times_p, worst_p, radius: float, title: str, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4.5))
    ax.semilogy(times_b, np.maximum(worst_b, 1e-4), label="batch simulator", lw=1.2)
    ax.semilogy(times_p, np.maximum(worst_p, 1e-4), label="processes (real time)", lw=1.2)
    ax.axhline(radius, color="grey", ls="--", lw=0.8, label=f"success radius {radius:g} m")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("farthest agent's tracking error (m)")
    ax.set_title(title)
    ax.legend()
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def run_scale(scenario: str, agents: int | None, duration_s: float | None, out: Path,
              window_s: float = WINDOW_S, agent_nice: int | None = None) -> dict:
    """Launch the swarm of processes and simulate the batch on the same scenario; the
    figures of both, their comparison, overruns, deaths and the CPU budget (scale.json)."""
    from swarm.app import shell
    from swarm.app.launcher import agent_loop_stats, agent_niceness, launch
    from swarm.app.rundir import require_writable
    from swarm.app.scenarios import load_scenario
    from swarm.sim.simulator import simulate

    sc = load_scenario(scenario, agents=agents, duration_s=duration_s)
    require_writable(out)
    speed = machine_speed_s()
    print(f"{sc.name}: {sc.n_agents} agents, {sc.duration_s:g} s at {sc.rates.control_hz:g} Hz "
          f"control; machine: sum(range(10**7)) takes {speed:.3f} s of CPU", flush=True)
    batch_run = simulate(sc)
    batch = gathering_figures(batch_run.times, batch_run.positions, batch_run.references,
                              batch_run.offsets, batch_run.source, sc.theta,
                              sc.success_radius_m, window_s, batch_run.survivors)
    print("batch simulated; launching the processes (real time)", flush=True)
    budget = CpuShares()
    run_dir = out / "launch"
    budget.start(run_dir / "launch.json", 0.25 * sc.duration_s, 0.9 * sc.duration_s)
    # SIGINT / SIGTERM stop the launch through its event, as `swarm launch`'s do: a
    # KeyboardInterrupt can be lost while the launcher forks (processes.StartupStopped).
    try:
        with shell.StopOnSignals() as stop:
            summary, result = launch(scenario, run_dir, 1.0, sc.duration_s, agents=agents,
                                     return_result=True, stop_event=stop,
                                     agent_nice=agent_nice)
    finally:
        budget.stop()
    if summary.get("stopped_early"):  # a partial run says nothing of the target
        raise KeyboardInterrupt(f"stopped before the run's end (run directory {run_dir})")
    procs = gathering_figures(result.times, result.positions, result.references,
                              result.offsets, result.source, sc.theta, sc.success_radius_m,
                              window_s, result.survivors)
    overruns = sum(int(v or 0) for v in summary.get("agent_overruns", {}).values())
    after_end = int(summary.get("agent_overruns_after_end") or 0)
    times = sorted(t for ts in summary.get("agent_overrun_times_s", {}).values() for t in ts)
    dead = list(summary.get("dead_at_end", []))
    # The stats files the launcher read for its summary ({} for an agent that wrote none).
    agent_stats = list(agent_loop_stats(run_dir / "logs", sc.n_agents).values())
    report = {
        "scenario": sc.name, "agents": sc.n_agents, "duration_s": sc.duration_s,
        "control_hz": sc.rates.control_hz, "window_s": window_s,
        "machine_sum_range_1e7_cpu_s": speed,
        "agent_nice": agent_niceness(sc.n_agents) if agent_nice is None else agent_nice,
        "batch": batch, "processes": procs,
        "comparison": compare(batch, procs, overruns, dead),
        "overruns": overruns, "overrun_times_s": times, "overruns_after_end": after_end,
        "deaths": summary.get("deaths", []), "dead_at_end": dead,
        "position_age": position_ages(agent_stats),
        "cpu_share": budget.shares, "cpu_processes": budget.counts,
        "cpu_window_s": budget.window_s, "run_dir": str(run_dir),
    }
    (out / "scale.json").write_text(json.dumps(_json_safe(report), indent=2,
                                               allow_nan=False))
    tb = batch_run.times
    tp = result.times
    plot(tb, np.linalg.norm(batch_run.positions - batch_run.references
                            - batch_run.offsets[None], axis=-1).max(axis=1),
         tp, np.linalg.norm(result.positions - result.references - result.offsets[None],
                            axis=-1).max(axis=1),
         sc.success_radius_m, f"{sc.name}: {sc.n_agents} agents, batch against processes",
         out / "scale.png")
    return report


def print_report(r: dict) -> None:
    b, p, c = r["batch"], r["processes"], r["comparison"]
    ratios = c["ratios"]
    w = r["window_s"]
    rows = [
        ("farthest agent's error at the end", "final_m", " m"),
        (f"  its median over the last {w:g} s", "window_median_m", " m"),
        (f"  its p90 over the last {w:g} s", "window_p90_m", " m"),
        (f"every agent's rms over the last {w:g} s", "window_rms_m", " m"),
        ("first all within the radius", "first_all_within_radius_s", " s"),
    ]
    print(f"\n{'':42s} {'batch':>10s} {'processes':>10s} {'ratio':>7s}")
    for label, key, unit in rows:
        digits = 1 if unit == " s" else 4
        print(f"{label:42s} {_fmt(b[key], unit, digits):>10s} {_fmt(p[key], unit, digits):>10s} "
              f"{_fmt(ratios[key], 'x', 2):>7s}")
    early = sum(1 for t in r["overrun_times_s"] if t < 2.0)
    print(f"control overruns: {r['overruns']} (times kept: {len(r['overrun_times_s'])}, "
          f"{early} of them in the first 2 s); {r['overruns_after_end']} more after the "
          "run's end, while the swarm was stopped (not counted)")
    age = r.get("position_age")
    if age:
        print(f"positions the agents flew on, age at the tick since read: p50 "
              f"{age['p50_ms']:.0f} ms, "
              f"p99 {age['p99_ms']:.0f} ms (median of {age['agents']} agents), worst "
              f"{age['max_ms']:.0f} ms (telemetry at 30 Hz: up to 33 ms is its spacing)")
    print(f"deaths: {len(r['deaths'])}, dead at the end: {r['dead_at_end'] or 'none'}; "
          f"agents counted (survivors): {p['agents']} of {r['agents']}")
    if r["cpu_share"]:
        total = sum(r["cpu_share"].values())
        cores = os.cpu_count() or 1
        parts = ", ".join(f"{role} {100 * share:.1f} %"
                          + (f" ({r['cpu_processes'][role]} x "
                             f"{100 * share / r['cpu_processes'][role]:.2f} %)"
                             if r["cpu_processes"].get(role, 1) > 1 else "")
                          for role, share in sorted(r["cpu_share"].items(),
                                                    key=lambda kv: -kv[1]))
        print(f"CPU over {r['cpu_window_s']:.0f} s of the steady run, of one core: {parts}; "
              f"in all {100 * total:.0f} % of {cores} cores' {100 * cores} %")
    verdict = [
        ("final error within 2x of the batch's", c["final_within_target"]),
        ("(median over the window within 2x)", c["window_median_within_target"]),
        ("time to the radius within 2x", c["time_within_target"]),
        ("no control overrun", c["no_overruns"]),
        ("no member dead at the end", c["none_dead"]),
    ]
    print("issue 9's target: " + "; ".join(f"{k}: {'yes' if v else 'NO'}" for k, v in verdict))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="swarm bench scale",
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                description=__doc__.split("\n", 2)[2])
    p.add_argument("scenario", nargs="?", default="scale-consensus",
                   help="built-in scenario or TOML file (default scale-consensus)")
    p.add_argument("--agents", type=int, default=64, metavar="N",
                   help="swarm size, 1-255 (default 64; a random spanning tree from the "
                   "scenario's seed)")
    p.add_argument("--duration", type=float, default=60.0,
                   help="sim seconds, run in real time (default 60)")
    p.add_argument("--window", type=float, default=None,
                   help=f"seconds at the end the steady figures are taken over (default "
                   f"{WINDOW_S:g}, or half the duration if shorter)")
    p.add_argument("--out", type=Path, default=None,
                   help="directory for scale.json, scale.png and the launch's run "
                   "directory (default runs/bench-scale-N)")
    p.add_argument("--agent-nice", type=int, default=None, metavar="N",
                   help="niceness added to each agent process, 0-19, as `swarm launch "
                   "--agent-nice` (default: the launch's own choice for N agents)")
    ns = p.parse_args(argv)
    if ns.agent_nice is not None and not 0 <= ns.agent_nice <= 19:
        p.error(f"--agent-nice: 0-19, got {ns.agent_nice}")
    if not 1 <= ns.agents <= 255:
        p.error(f"--agents: 1-255, got {ns.agents}")
    if not (math.isfinite(ns.duration) and ns.duration > 0):
        p.error(f"--duration: a positive number of seconds, got {ns.duration}")
    if ns.window is None:
        ns.window = min(WINDOW_S, ns.duration / 2)
    if not (math.isfinite(ns.window) and 0 < ns.window <= ns.duration):
        p.error(f"--window: in (0, --duration], got {ns.window}")
    out = ns.out or Path("runs") / f"bench-scale-{ns.agents}"
    try:
        report = run_scale(ns.scenario, ns.agents, ns.duration, out, ns.window,
                           agent_nice=ns.agent_nice)
    except SwarmError as err:
        print(f"swarm bench scale: error: {err}", file=sys.stderr)
        return 2 if isinstance(err, ConfigError) else 1
    print_report(report)
    print(f"wrote {out}/scale.json, {out}/scale.png (run directory {report['run_dir']})")
    return 0


__all__ = ["CpuShares", "compare", "gathering_figures", "machine_speed_s", "main", "plot",
           "position_ages",
           "print_report", "role_of", "run_scale"]
