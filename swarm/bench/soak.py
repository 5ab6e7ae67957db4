"""`swarm bench soak`: each process's memory over a long secure launch (a benchmark).

Runs ``swarm launch`` (default plume-estimate, real time) on a thread for
``--minutes`` and samples the resident set size (VmRSS, /proc) of every child
process and of the launcher itself every ``--every`` seconds. Prints, per
process, the RSS after the warm-up (the first sample after ``--warmup`` s), at the
end, and the growth in kB per minute between them: flat memory is a growth near 0
(a leak of one small object per control tick would be tens of kB/min).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import threading
import time
from pathlib import Path

from tabulate import tabulate

from swarm.app.procfs import child_processes, rss_kb


def _children(parent: int) -> dict[int, str]:
    """{pid: short name} of parent's direct children (from /proc)."""
    return {pid: " ".join(argv[3:6]) if len(argv) > 5 else " ".join(argv[-2:])
            for pid, (argv, _) in child_processes(parent).items()}


def soak(scenario: str, minutes: float, every_s: float, warmup_s: float,
         time_scale: float = 1.0) -> list[list]:
    """Rows (process, RSS after warm-up kB, RSS at end kB, growth kB/min)."""
    from swarm.app.launcher import launch

    out = Path(tempfile.mkdtemp(prefix="soak-"))
    stop = threading.Event()
    duration = minutes * 60.0 * time_scale + 20.0
    def run() -> None:
        try:
            launch(scenario, out / "run", time_scale, duration, stop_event=stop)
        except KeyboardInterrupt:  # stopped while it started (StartupStopped): no run
            pass

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    t0 = time.monotonic()
    samples: dict[str, list[tuple[float, int]]] = {}
    me = os.getpid()
    while thread.is_alive() and time.monotonic() - t0 < minutes * 60.0:
        time.sleep(every_s)
        now = time.monotonic() - t0
        procs = {me: "launcher (this process)", **_children(me)}
        for pid, name in procs.items():
            rss = rss_kb(pid)
            if rss is not None:
                samples.setdefault(f"{name} [{pid}]", []).append((now, rss))
        print(f"  {now:6.0f} s: {len(procs)} processes, "
              f"{sum(s[-1][1] for s in samples.values()) / 1024:.0f} MB in all", flush=True)
    stop.set()
    thread.join(timeout=120.0)
    rows = []
    for name, series in sorted(samples.items()):
        kept = [(t, r) for t, r in series if t >= warmup_s]
        if len(kept) < 2:
            continue
        (ta, ra), (tb, rb) = kept[0], kept[-1]
        rows.append([name, ra, rb, round((rb - ra) / max((tb - ta) / 60.0, 1e-9), 1)])
    return rows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="swarm bench soak", description=__doc__.split("\n\n")[1])
    p.add_argument("--scenario", default="plume-estimate")
    p.add_argument("--minutes", type=float, default=10.0, help="soak length, wall minutes")
    p.add_argument("--every", type=float, default=30.0, help="sampling period, s")
    p.add_argument("--warmup", type=float, default=60.0, help="s before the first counted sample")
    ns = p.parse_args(argv)
    rows = soak(ns.scenario, ns.minutes, ns.every, ns.warmup)
    print(tabulate(rows, headers=["process", "RSS after warm-up kB", "RSS at end kB",
                                  "growth kB/min"], tablefmt="github"))
    return 0


__all__ = ["main", "soak"]
