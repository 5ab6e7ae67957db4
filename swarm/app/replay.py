"""`swarm replay RUN`: the run directory rebuilt from RUN/run.mcap alone.

The recording is the source of truth of a launch: its ``/launcher/events``
start event holds the scenario as run, its ``/swarm/state`` channel every state
the launcher heard (in the order it heard them), ``/swarm/truth`` the plume, and
the end event the summary fields that no message carries (exit codes, deaths,
wall time). From these this writes summary.json, the time series and the
figures exactly as the launch did (by default into RUN itself; ``--out`` for
another directory). A recording its launcher never finished (killed, or its host
lost) is replayed up to its last message, and its summary says so
(``recording``). Exit 0 written, 2 bad input (no such file, not an MCAP recording,
a recording without its start event).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from swarm.app import shell
from swarm.core.errors import ConfigError


def replay(recording: Path, out_dir: Path, figures: bool = True) -> dict:
    """Rebuild the run directory from a run.mcap; returns the summary. ConfigError names
    the file when it cannot."""
    from swarm.app.recording import Recorder, read_recording
    from swarm.app.rundir import run_result, write_run
    from swarm.app.scenarios import load_scenario_text

    if not recording.is_file():
        raise ConfigError(f"RUN: no recording at {recording}")
    try:
        rec = read_recording(recording)
    except ValueError as err:
        raise ConfigError(f"RUN: {err}") from None
    if rec.start is None or "scenario_toml" not in rec.start.detail:
        raise ConfigError(f"RUN: {recording} has no start event with the scenario")
    sc = load_scenario_text(rec.start.detail["scenario_toml"], str(recording))
    rows = Recorder()
    for states in rec.states.values():
        for msg in states:
            rows.on_state(msg)
    if not rows.count:
        raise ConfigError(f"RUN: {recording} holds no agent state")
    result = run_result(sc, rows.arrays(), rec.truth)
    if rec.end is not None:
        extra = dict(rec.end.detail.get("summary_extra", {}))
    else:  # the launcher died (or was killed): what it recorded, to its last commit
        last = max(states[-1].stamp for states in rec.states.values())
        extra = {"recording": f"unfinished: the launch did not end it; states up to "
                              f"t = {last:.2f} s"
                              + (", read up to its last whole record" if rec.recovered
                                 else "")}
    return write_run(result, out_dir, figures=figures, extra=extra)


def build_parser(prog: str = "swarm replay") -> argparse.ArgumentParser:
    p = shell.OneLineParser(prog=prog, description=__doc__.splitlines()[0].split(": ", 1)[1])
    p.add_argument("run", type=Path, metavar="RUN",
                   help="a run directory holding run.mcap, or the .mcap file itself")
    p.add_argument("--out", type=Path, metavar="DIR",
                   help="where to write (default: the recording's directory)")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    shell.add_log_option(p)
    return p


def _run(ns: argparse.Namespace, stop: object) -> int:
    from swarm.app.report import print_summary
    from swarm.app.rundir import require_writable

    path = ns.run / "run.mcap" if ns.run.is_dir() else ns.run
    out = ns.out or path.parent
    require_writable(out)
    summary = replay(path, out, figures=not ns.no_figures)
    print(f"replayed {path}")
    print_summary(summary, out, figures=not ns.no_figures)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    return shell.run_plain(build_parser(), argv, _run)


__all__ = ["build_parser", "main", "replay"]


if __name__ == "__main__":
    sys.exit(main())
