"""The `swarm` command: one entry point, one subcommand per job."""

from __future__ import annotations

import argparse
import importlib
import sys
import time
from pathlib import Path

from swarm.errors import SwarmError

# Subcommands that are whole programs of their own: (module, one-line help).
DELEGATED = {
    "agent": ("agents.agent", "run one agent process (Zenoh + MAVLink)"),
    "vehicle": ("agents.vehicle", "run one simulated PX4-like vehicle (MAVLink over UDP)"),
    "plume-server": ("plume_server.server", "run the plume server (sensor readings over Zenoh)"),
    "router": ("swarm.router", "run a Zenoh router (no zenohd binary needed)"),
    "launch": ("swarm.launcher", "launch a whole swarm as separate processes"),
}


class _Progress:
    """Prints sim progress to stderr at most every `every_s` wall seconds."""

    def __init__(self, label: str, every_s: float = 2.0) -> None:
        self.label, self.every_s = label, every_s
        self.start = self.last = time.monotonic()

    def __call__(self, t: float, total: float) -> None:
        now = time.monotonic()
        if now - self.last >= self.every_s or t >= total:
            self.last = now
            pct = 100.0 * t / total if total else 100.0
            print(f"  {self.label}: t = {t:6.1f} / {total:.0f} s ({pct:3.0f}%), "
                  f"{now - self.start:.1f} s elapsed", file=sys.stderr, flush=True)


def _cmd_simulate(ns: argparse.Namespace) -> int:
    from swarm.rundir import write_run
    from swarm.scenarios import load_scenario
    from swarm.simulator import simulate

    overrides = {"seed": ns.seed, "duration_s": ns.duration}
    sc = load_scenario(ns.scenario, **overrides)
    out = Path(ns.out) if ns.out else Path("runs") / f"{sc.name}-seed{sc.seed}"
    print(f"simulating {sc.name} ({sc.n_agents} agents, {sc.duration_s:g} s, seed {sc.seed})",
          flush=True)
    t0 = time.monotonic()
    result = simulate(sc, progress=_Progress(sc.name))
    summary = write_run(result, out, figures=not ns.no_figures,
                        extra={"shell": "batch", "wall_s": time.monotonic() - t0})
    _print_summary(summary, out)
    return 0


def _print_summary(summary: dict, out: Path) -> None:
    def fmt(v):
        return "never" if v is None else f"{v:.2f} s"

    print(f"wrote {out}/ (summary.json, timeseries.npz/.csv, figures)")
    print(f"  final tracking error   {summary['final_tracking_error_m']:.3g} m "
          f"(steady rms {summary['steady_tracking_error_rms_m']:.3g} m)")
    print(f"  final consensus spread {summary['final_consensus_spread_m']:.3g} m")
    print(f"  time to consensus      {fmt(summary['time_to_consensus_s'])} "
          f"(theta = {summary['theta_m']:g} m); within 0.01 m: "
          f"{fmt(summary['time_to_within_s'].get('0.01'))}")
    dists = ", ".join(f"{d:.2f}" for d in summary["final_distance_to_source_m"][:8])
    print(f"  distance to source     [{dists}] m")
    print(f"  time to locate         {fmt(summary['time_to_locate_s'])} "
          f"(radius {summary['success_radius_m']:g} m)")


def _cmd_scenarios(ns: argparse.Namespace) -> int:
    from swarm.scenarios import describe_builtins

    for name, desc in describe_builtins():
        print(f"{name:18} {desc}")
    return 0


def _cmd_bench(ns: argparse.Namespace) -> int:
    if ns.suite == "system":
        from swarm.bench_system import main as system_main

        return system_main(ns.rest)
    if ns.suite == "search":
        from swarm.search_bench import main_search

        return main_search(ns.rest)
    from swarm.benchmarks import print_core_bench

    print_core_bench()
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="swarm",
        description="Cooperative odor-source localization swarm (Sinha et al.): batch "
        "simulator, Zenoh agents, MAVLink vehicles.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    p = sub.add_parser("simulate", help="run a scenario in the batch simulator",
                       description="Run every agent, vehicle and the plume in one process "
                       "(deterministic for a seed) and write a run directory.")
    p.add_argument("scenario", nargs="?", default="plume-consensus",
                   help="built-in scenario name (see `swarm scenarios`) or a TOML file "
                   "(default: plume-consensus)")
    p.add_argument("--out", help="run directory (default: runs/NAME-seedN)")
    p.add_argument("--seed", type=int, help="override the scenario's seed")
    p.add_argument("--duration", type=float, help="override the duration, seconds")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    p.set_defaults(func=_cmd_simulate)
    p = sub.add_parser("scenarios", help="list the built-in scenarios")
    p.set_defaults(func=_cmd_scenarios)
    p = sub.add_parser(
        "bench", help="benchmarks: core (default), search, system",
        description="core: plume step time per filament at 100/1000/10000 filaments, sample "
        "throughput, simulator agent-steps/s at 4/64/1024 agents. search: localization "
        "benchmark of the paper's method against baselines (`swarm bench search --help`). "
        "system: Zenoh latency, control-loop jitter, CPU/memory per process, largest swarm "
        "(`swarm bench system --help`).")
    p.add_argument("suite", nargs="?", choices=["core", "search", "system"], default="core",
                   help="which benchmark (default core)")
    p.add_argument("rest", nargs=argparse.REMAINDER, help="options of the search/system suite")
    p.set_defaults(func=_cmd_bench)
    for name, (_, help_text) in DELEGATED.items():
        sub.add_parser(name, help=help_text + f" (see `swarm {name} --help`)", add_help=False)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in DELEGATED:
        module_name = DELEGATED[argv[0]][0]
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as err:
            print(f"swarm {argv[0]}: not available in this build ({err})", file=sys.stderr)
            return 2
        return int(module.main(argv[1:]) or 0)
    parser = build_parser()
    ns = parser.parse_args(argv)
    try:
        return int(ns.func(ns) or 0)
    except SwarmError as err:
        print(f"swarm {ns.command}: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


__all__ = [
    "build_parser",
    "main",
]


if __name__ == "__main__":
    sys.exit(main())
