"""The `swarm` command: one entry point, one subcommand per job (the top layer).

Jobs that run here (simulate, scenarios, bench) are subcommands of this parser.
Process commands (agent, vehicle, plume-server, router, launch) are whole
programs with their own options; they are found by name in the entry-point
group ``swarm.commands`` (pyproject.toml), so this package never imports the
applications built on it (``agents``, ``plume_server``).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from importlib import metadata
from pathlib import Path

from swarm import __version__
from swarm.core.errors import ConfigError, GraphError, SwarmError

#: Entry-point group of the process commands.
COMMAND_GROUP = "swarm.commands"

#: One-line help of each process command, by name (the program is its entry point).
PROCESS_COMMANDS = {
    "agent": "run one agent process (Zenoh + MAVLink)",
    "vehicle": "run one simulated PX4-like vehicle (MAVLink over UDP)",
    "plume-server": "run the plume server (sensor readings over Zenoh)",
    "router": "run a Zenoh router (no zenohd binary needed)",
    "launch": "launch a whole swarm as separate processes",
    "credentials": "make a swarm's credentials (CA, certificates, ACL, MAVLink keys)",
    "view": "watch a running swarm live in Foxglove, and record it (run.mcap)",
    "replay": "rebuild a launch's run directory from its run.mcap",
}


def process_command(name: str):
    """The main(argv) of a process command, from its entry point; None if not installed."""
    found = metadata.entry_points(group=COMMAND_GROUP, name=name)
    return next(iter(found)).load() if found else None


def _cmd_simulate(ns: argparse.Namespace) -> int:
    from swarm.app.report import print_summary, progress_bar
    from swarm.app.rundir import require_writable, write_run
    from swarm.app.scenarios import load_scenario
    from swarm.sim.simulator import simulate

    sc = load_scenario(ns.scenario, agents=ns.agents, seed=ns.seed, duration_s=ns.duration)
    out = Path(ns.out) if ns.out else Path("runs") / f"{sc.name}-seed{sc.seed}"
    require_writable(out)  # before the run, not after it
    print(f"simulating {sc.name} ({sc.n_agents} agents, {sc.duration_s:g} s, seed {sc.seed})",
          flush=True)
    t0 = time.monotonic()
    with progress_bar(sc.duration_s, sc.name, unit="sim s",
                      bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.1f}/{total:g} sim s "
                      "[{elapsed}<{remaining}]") as bar:
        def progress(t: float, total: float) -> None:
            bar.update(t - bar.n)

        result = simulate(sc, progress=progress)
    summary = write_run(result, out, figures=not ns.no_figures,
                        extra={"shell": "batch", "wall_s": time.monotonic() - t0})
    print_summary(summary, out, figures=not ns.no_figures)
    return 0


def _cmd_scenarios(ns: argparse.Namespace) -> int:
    from swarm.app.scenarios import describe_builtins

    for name, desc in describe_builtins():
        print(f"{name:18} {desc}")
    return 0


def _cmd_bench(ns: argparse.Namespace) -> int:
    if ns.suite == "system":
        from swarm.bench.system import main as system_main

        return system_main(ns.rest)
    if ns.suite == "scale":
        from swarm.bench.scale import main as scale_main

        return scale_main(ns.rest)
    if ns.suite == "soak":
        from swarm.bench.soak import main as soak_main

        return soak_main(ns.rest)
    if ns.suite == "chaos":
        from swarm.bench.chaos import main as chaos_main

        return chaos_main(ns.rest)
    if ns.suite == "launch":
        from swarm.bench.launches import main as launches_main

        return launches_main(ns.rest)
    if ns.suite == "search":
        from swarm.bench.search import main_search

        return main_search(ns.rest)
    if ns.rest:  # core takes no options: `core --help` must not run the benchmark
        if ns.rest in (["--help"], ["-h"]):
            print("usage: swarm bench core\n\nThe core benchmark (no options): the plume "
                  "step and sampling, the simulator's agent-steps/s, a vehicle fleet's "
                  "MAVLink work and an agent tick's parts; it prints their tables.")
            return 0
        print(f"swarm bench: error: core takes no options, got {' '.join(ns.rest)}",
              file=sys.stderr)
        return 2
    from swarm.bench.core import print_core_bench

    print_core_bench()
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="swarm",
        description="Cooperative odor-source localization swarm (Sinha et al.): batch "
        "simulator, Zenoh agents, MAVLink vehicles.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    p = sub.add_parser("simulate", help="run a scenario in the batch simulator",
                       description="Run every agent, vehicle and the plume in one process "
                       "(deterministic for a seed) and write a run directory. Bad input "
                       "(scenario, --seed, an unwritable --out) exits 2 before simulating.")
    p.add_argument("scenario", nargs="?", default="plume-estimate",
                   help="built-in scenario name (see `swarm scenarios`) or a TOML file "
                   "(default: plume-estimate, the benchmark's best method)")
    p.add_argument("--out", help="run directory (default: runs/NAME-seedN)")
    p.add_argument("--seed", type=int, help="override the scenario's seed (>= 0)")
    p.add_argument("--duration", type=float, help="override the duration, seconds")
    p.add_argument("--agents", type=int, metavar="N",
                   help="resize the swarm to N agents (1-255): a random spanning-tree graph "
                   "from the scenario's seed, starts on a disc about the scenario's")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    p.set_defaults(func=_cmd_simulate)
    p = sub.add_parser("scenarios", help="list the built-in scenarios")
    p.set_defaults(func=_cmd_scenarios)
    p = sub.add_parser(
        "bench", help="benchmarks: core (default), search, system, scale, soak, chaos, launch",
        description="core: plume step time per filament at 100/1000/10000 filaments, sample "
        "throughput, simulator agent-steps/s at 4/64/1024 agents, a vehicle fleet's MAVLink "
        "work per sim second (1 and 64 vehicles, no sockets), an agent tick's parts hot and "
        "cold. search: localization "
        "benchmark of the paper's method against baselines (`swarm bench search --help`). "
        "system: Zenoh latency, control-loop jitter, CPU/memory per process, largest swarm "
        "(`swarm bench system --help`). scale: a swarm of processes (default 64 agents) "
        "against the batch simulator on the same scenario (`swarm bench scale --help`). "
        "soak: each process's memory over a long secure launch (`swarm bench soak --help`). "
        "chaos: a secure launch under a seeded schedule of kills and stops of its members "
        "(`swarm bench chaos --help`). launch: how often N launches of the main job settle "
        "on the source, and their source estimates (`swarm bench launch --help`).")
    p.add_argument("suite", nargs="?",
                   choices=["core", "search", "system", "scale", "soak", "chaos", "launch"],
                   default="core",
                   help="which benchmark (default core)")
    p.add_argument("rest", nargs=argparse.REMAINDER,
                   help="options of the search, system, scale, soak, chaos or launch suite")
    p.set_defaults(func=_cmd_bench)
    for name, help_text in PROCESS_COMMANDS.items():
        sub.add_parser(name, help=help_text + f" (see `swarm {name} --help`)", add_help=False)
    return parser


#: Exit status of a command whose reader went away (`swarm bench core | head`): what a
#: shell reports for a process ended by SIGPIPE (128 + 13), as for any Unix filter.
EXIT_BROKEN_PIPE = 141


def main(argv: list[str] | None = None) -> int:
    try:
        code = _main(argv)
        # Block-buffered into a pipe: the last write fails here, not at exit, where
        # Python would only report it ("Exception ignored ... BrokenPipeError").
        sys.stdout.flush()
        return code
    except BrokenPipeError:
        # The reader closed the pipe: stop quietly. Python would print a traceback here,
        # and again at exit when it flushes stdout, so stdout now points at /dev/null.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return EXIT_BROKEN_PIPE


def _main(argv: list[str] | None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in PROCESS_COMMANDS:
        program = process_command(argv[0])
        if program is None:
            print(f"swarm {argv[0]}: not available: no '{argv[0]}' entry point in group "
                  f"{COMMAND_GROUP} (install the package: pip install -e .)", file=sys.stderr)
            return 2
        return int(program(argv[1:]) or 0)
    parser = build_parser()
    ns = parser.parse_args(argv)
    try:
        return int(ns.func(ns) or 0)
    except (ConfigError, GraphError) as err:
        print(f"swarm {ns.command}: error: {' '.join(str(err).splitlines())}", file=sys.stderr)
        return 2
    except SwarmError as err:
        print(f"swarm {ns.command}: failed: {err}", file=sys.stderr)
        return 1
    except KeyboardInterrupt as err:  # its text, if any, says where (StartupStopped)
        print(f"interrupted{': ' + str(err) if str(err) else ''}", file=sys.stderr)
        return 130


__all__ = [
    "COMMAND_GROUP",
    "EXIT_BROKEN_PIPE",
    "PROCESS_COMMANDS",
    "build_parser",
    "main",
    "process_command",
]


if __name__ == "__main__":
    sys.exit(main())
