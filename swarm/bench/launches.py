"""`swarm bench launch`: how often the README's main job settles, over N real launches.

Runs ``swarm launch SCENARIO`` (default: the launch's own default) ``--repeat``
times, one after another, each a fresh set of processes (router, plume server,
vehicles, agents) in its own run directory, and reads each run's summary.json.
A launch has settled when every agent stayed within the success radius for at
least ``--window`` sim seconds at the end of the run (the summary's
``stayed_within_radius_s``). Prints one row per launch (located, settled, the
declared source estimate's error and credible radius, when it stayed within
1 m) and the settle rate with its 95 % Wilson interval; writes the rows to
OUT/launches.csv and the whole report to OUT/launches.json.

``--vary-seed`` gives launch k the scenario seed + k (other wind, plume and
sensor noise); without it every launch flies the same seed and differs only by
the processes' timing, which is what a user re-running the main job sees.
"""

from __future__ import annotations

import argparse
import csv
import json
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from tabulate import tabulate

from swarm.app.report import progress_bar
from swarm.app.scenarios import DEFAULT_SCENARIO, load_scenario, scenario_to_toml
from swarm.bench.search import wilson_interval

#: The issue's settle window: every agent within the radius for the last minute.
DEFAULT_WINDOW_S = 60.0
COLUMNS = ("launch", "exit", "located", "settled", "stayed_within_radius_s", "time_to_locate_s",
           "estimate_error_m", "credible_radius_m", "estimate_covers", "estimate_time_s",
           "wall_s")


def launch_row(index: int, summary: dict | None, exit_code: int, wall_s: float,
               window_s: float) -> dict:
    """One launch's figures from its summary.json (None: the launch wrote none)."""
    s = summary or {}
    stayed = s.get("stayed_within_radius_s")
    return {
        "launch": index, "exit": exit_code, "located": bool(s.get("located", False)),
        "settled": stayed is not None and stayed >= window_s,
        "stayed_within_radius_s": stayed, "time_to_locate_s": s.get("time_to_locate_s"),
        "estimate_error_m": s.get("estimate_error_m"),
        "credible_radius_m": s.get("credible_radius_m"),
        "estimate_covers": s.get("estimate_covers"), "estimate_time_s": s.get("estimate_time_s"),
        "wall_s": wall_s,
    }


def settle_report(rows: Sequence[dict], window_s: float) -> dict:
    """The rate over the launches: settled / launches with its 95 % interval, and the
    estimate's error median / max over the launches that declared one."""
    n = len(rows)
    k = sum(bool(r["settled"]) for r in rows)
    lo, hi = wilson_interval(k, n)
    errors = sorted(r["estimate_error_m"] for r in rows if r["estimate_error_m"] is not None)
    covers = [bool(r["estimate_covers"]) for r in rows if r["estimate_covers"] is not None]
    return {
        "launches": n, "settled": k, "settle_rate": k / n if n else None,
        "settle_ci95": [lo, hi], "window_s": window_s,
        "located": sum(bool(r["located"]) for r in rows),
        "estimate_error_median_m": errors[len(errors) // 2] if errors else None,
        "estimate_error_max_m": errors[-1] if errors else None,
        "estimate_coverage": sum(covers) / len(covers) if covers else None,
    }


def _fmt(value) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:.2f}"
    return str(value)


def _one_launch(k: int, ns: argparse.Namespace, out: Path) -> dict:
    run = out / f"launch-{k:02d}"
    cmd = [sys.executable, "-m", "swarm", "launch"]
    scenario = ns.scenario or DEFAULT_SCENARIO
    if ns.vary_seed:  # the scenario as a file, with its seed moved on by k
        sc = load_scenario(scenario)
        path = out / f"launch-{k:02d}.toml"
        path.write_text(scenario_to_toml(sc.model_copy(update={"seed": sc.seed + k})))
        scenario = str(path)
    cmd += [scenario, "--out", str(run), "--time-scale", str(ns.time_scale)]
    if ns.duration is not None:
        cmd += ["--duration", str(ns.duration)]
    t0 = time.monotonic()
    with open(out / f"launch-{k:02d}.log", "w") as log:
        code = subprocess.run(cmd, stdout=log, stderr=subprocess.STDOUT, check=False).returncode
    wall = time.monotonic() - t0
    path = run / "summary.json"
    try:
        summary = json.loads(path.read_text())
    except (OSError, ValueError):
        summary = None
    return launch_row(k, summary, code, wall, ns.window)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="swarm bench launch",
        description="Run `swarm launch` N times and report how often the swarm settles "
        "(every agent within the success radius for the last --window s) and how far its "
        "declared source estimate is from the source.")
    p.add_argument("scenario", nargs="?", default=None,
                   help="scenario name or TOML file (default: swarm launch's default)")
    p.add_argument("--repeat", type=int, default=5, help="launches (default 5)")
    p.add_argument("--time-scale", type=float, default=2.0,
                   help="sim seconds per wall second of each launch (default 2, as swarm "
                        "launch)")
    p.add_argument("--duration", type=float, default=None,
                   help="override the scenario's duration, sim s")
    p.add_argument("--window", type=float, default=DEFAULT_WINDOW_S,
                   help=f"settled: within the radius this long at the end, sim s (default "
                        f"{DEFAULT_WINDOW_S:g})")
    p.add_argument("--vary-seed", action="store_true",
                   help="launch k flies the scenario's seed + k (default: the same seed)")
    p.add_argument("--out", type=Path, default=Path("runs/bench-launch"),
                   help="output directory (default runs/bench-launch)")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    ns = build_parser().parse_args(argv)
    if ns.repeat < 1:
        print(f"swarm bench launch: error: --repeat must be >= 1, got {ns.repeat}",
              file=sys.stderr)
        return 2
    if not ns.time_scale > 0.0:
        print(f"swarm bench launch: error: --time-scale must be > 0, got {ns.time_scale}",
              file=sys.stderr)
        return 2
    ns.out.mkdir(parents=True, exist_ok=True)
    rows = []
    bar = progress_bar(ns.repeat, "bench launch", unit="launch")
    for k in range(ns.repeat):
        row = _one_launch(k, ns, ns.out)
        rows.append(row)
        bar.set_postfix_str(f"launch {k}: {'settled' if row['settled'] else 'not settled'}")
        bar.update(1)
    bar.close()
    report = settle_report(rows, ns.window)
    print(tabulate([[_fmt(r[c]) for c in COLUMNS] for r in rows], headers=COLUMNS))
    lo, hi = report["settle_ci95"]
    print(f"\nsettled {report['settled']} of {report['launches']} "
          f"({report['settle_rate']:.2f}, 95 % CI [{lo:.2f}, {hi:.2f}]) with every agent "
          f"within the radius for the last {ns.window:g} s; located {report['located']}; "
          f"estimate error median {_fmt(report['estimate_error_median_m'])} m, max "
          f"{_fmt(report['estimate_error_max_m'])} m, region held the source in "
          f"{_fmt(report['estimate_coverage'])} of them")
    with open(ns.out / "launches.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(COLUMNS)
        writer.writerows([[r[c] for c in COLUMNS] for r in rows])
    (ns.out / "launches.json").write_text(json.dumps({"report": report, "launches": rows},
                                                     indent=2))
    print(f"wrote {ns.out / 'launches.csv'}, {ns.out / 'launches.json'}")
    return 0 if all(r["exit"] == 0 for r in rows) else 1


__all__ = ["COLUMNS", "build_parser", "launch_row", "main", "settle_report"]
