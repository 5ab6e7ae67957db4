"""`swarm view`: watch a running swarm live in Foxglove, and record it.

Joins any swarm's router as a member (over mutual TLS with read-only
credentials, the ``viewer`` certificate of ``swarm credentials make``; or
``--insecure`` for a plain-TCP swarm), subscribes to every message kind, and
serves the recording's channels (``swarm.app.recording``) live over the
Foxglove WebSocket protocol; ``--record DIR`` also writes DIR/run.mcap and, when
the run ends (the scenario's duration on ``--epoch``'s clock, or Ctrl-C), the
run directory replayed from it (summary.json, time series, figures). It is the
compose swarm's recorder service. Exit 0 done or stopped, 1 the router cannot
be reached, 2 bad input.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path

from swarm.app import shell
from swarm.core.errors import ConfigError

PROGRESS_EVERY_S = 5.0


def build_parser(prog: str = "swarm view") -> argparse.ArgumentParser:
    from swarm.app.launcher import FOXGLOVE_DEFAULT

    p = shell.OneLineParser(prog=prog, description=__doc__.split("\n\n")[1].replace("\n", " "))
    p.add_argument("--connect", action="append", metavar="ENDPOINT",
                   help="the swarm's router (repeatable; default tls/127.0.0.1:7447, or "
                   "tcp/127.0.0.1:7447 with --insecure)")
    p.add_argument("--credentials", type=Path, metavar="DIR",
                   help="credentials directory holding ca.pem and the identity's certificate "
                   "(env SWARM_CREDENTIALS)")
    p.add_argument("--identity", default="viewer",
                   help="certificate name to present (default viewer: reads all, puts nothing)")
    p.add_argument("--insecure", action="store_true",
                   help="connect without credentials (a swarm whose router runs --insecure)")
    p.add_argument("--swarm", default="swarm", metavar="NAME", help="key prefix (default swarm)")
    p.add_argument("--scenario", default=None,
                   help="the swarm's scenario, for the graph's edges, the offsets and the "
                   "summary (default: SCENARIO from the environment, else plume-estimate)")
    p.add_argument("--foxglove", default=FOXGLOVE_DEFAULT, metavar="HOST:PORT",
                   help=f"where to serve the Foxglove WebSocket (default {FOXGLOVE_DEFAULT})")
    p.add_argument("--no-foxglove", action="store_true", help="serve no live view")
    p.add_argument("--record", type=Path, metavar="DIR",
                   help="write DIR/run.mcap, and the run directory from it at the end")
    p.add_argument("--epoch", type=float, default=None, metavar="UNIX_S",
                   help="the swarm's sim t = 0 (env SWARM_EPOCH): stop at the scenario's end")
    p.add_argument("--time-scale", type=float, default=None, metavar="X",
                   help="sim s per wall s (env TIME_SCALE; default 1)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="stop after S wall seconds (default: at the scenario's end with "
                   "--epoch, else at Ctrl-C)")
    shell.add_log_option(p)
    return p


def _options(ns: argparse.Namespace, environ) -> argparse.Namespace:
    import math

    if ns.credentials is None and environ.get("SWARM_CREDENTIALS"):
        ns.credentials = Path(environ["SWARM_CREDENTIALS"])
    if ns.insecure and ns.credentials is not None:
        raise ConfigError("--insecure: given with --credentials; choose one")
    if not ns.insecure and ns.credentials is None:
        raise ConfigError("--credentials: required (the swarm's credentials directory, e.g. "
                          "from `swarm credentials make`), or --insecure for a plain swarm")
    ns.connect = ns.connect or [f"{'tcp' if ns.insecure else 'tls'}/127.0.0.1:7447"]
    ns.scenario = ns.scenario or environ.get("SCENARIO") or "plume-estimate"
    for name, env in (("epoch", "SWARM_EPOCH"), ("time_scale", "TIME_SCALE")):
        if getattr(ns, name) is None and environ.get(env):
            try:
                setattr(ns, name, float(environ[env]))
            except ValueError:
                raise ConfigError(f"{env}: not a number (got {environ[env]!r})") from None
    ns.time_scale = 1.0 if ns.time_scale is None else ns.time_scale
    if not (math.isfinite(ns.time_scale) and ns.time_scale > 0):
        raise ConfigError(f"--time-scale: must be a finite number > 0 (got {ns.time_scale})")
    if ns.epoch is not None and not math.isfinite(ns.epoch):
        raise ConfigError(f"--epoch: must be finite (got {ns.epoch})")
    if ns.duration is not None and not (math.isfinite(ns.duration) and ns.duration > 0):
        raise ConfigError(f"--duration: must be a finite number > 0 (got {ns.duration})")
    return ns


def view(ns: argparse.Namespace, stop: threading.Event) -> dict | None:
    """Watch (and record) until the end; returns the replayed summary when recording."""
    import numpy as np

    from swarm.app.recording import (
        McapSink,
        Recorder,
        SwarmRecorder,
        foxglove_sink,
        subscribe_recording,
    )
    from swarm.app.replay import replay
    from swarm.app.rundir import offsets_of, require_writable
    from swarm.app.scenarios import load_scenario, scenario_to_toml
    from swarm.net.netconfig import NetworkConfig
    from swarm.net.zenoh_transport import ZenohTransport

    sc = load_scenario(ns.scenario)
    try:
        network = NetworkConfig(mode="client", connect=ns.connect, swarm=ns.swarm,
                                credentials=ns.credentials, identity=ns.identity)
    except ValueError as err:
        raise ConfigError(f"--connect: {err}".splitlines()[0]) from None
    sinks: list = []
    if ns.record is not None:
        require_writable(ns.record)
        ns.record.mkdir(parents=True, exist_ok=True)
        sinks.append(McapSink(ns.record / "run.mcap"))
    if not ns.no_foxglove:
        sinks.append(foxglove_sink(ns.foxglove))
        print(f"Foxglove: open a Foxglove WebSocket connection to ws://{ns.foxglove}",
              flush=True)
    rows = Recorder()
    wire = SwarmRecorder(sinks, np.array(sc.graph.adjacency, float), offsets_of(sc), rows=rows)

    def sim_now() -> float:
        return 0.0 if ns.epoch is None else (time.time() - ns.epoch) * ns.time_scale

    wire.event("start", sim_now(), scenario_toml=scenario_to_toml(sc), epoch=ns.epoch,
               time_scale=ns.time_scale, recorded_by="swarm view")
    t0 = time.monotonic()
    try:
        with ZenohTransport(network, identity=ns.identity, watch_all_alive=False) as tr:
            subscribe_recording(tr, wire)
            print(f"watching {sc.name} at {', '.join(ns.connect)}"
                  + (f"; recording to {ns.record}/run.mcap" if ns.record else ""), flush=True)
            last = 0.0
            while not stop.is_set():
                if ns.duration is not None and time.monotonic() - t0 >= ns.duration:
                    break
                if ns.epoch is not None and sim_now() >= sc.duration_s:
                    break
                if time.monotonic() - last >= PROGRESS_EVERY_S:
                    last = time.monotonic()
                    print(f"  t = {sim_now():7.1f} s  states {wire.counts['/swarm/state']}"
                          f"  agents heard {sorted(wire.latest)}", flush=True)
                stop.wait(0.1)
            tr.flush()  # what arrived and waits in a batch is recorded, then no more
            wire.freeze()
            drops = tr.dropped
    except BaseException:
        wire.close()
        raise
    states = rows.arrays()
    wire.event("end", sim_now(), summary_extra={
        "shell": "processes", "recorded_by": "swarm view", "time_scale": ns.time_scale,
        "states_recorded": {str(i): len(v) for i, v in states.items()},
        "recorder_drops": drops, "wall_s": time.monotonic() - t0,
    })
    wire.close()
    if ns.record is None:
        return None
    if not states:
        print(f"no agent state was heard; {ns.record}/run.mcap holds what was", flush=True)
        return None
    return replay(ns.record / "run.mcap", ns.record)


def _run(ns: argparse.Namespace, stop: threading.Event) -> int:
    from swarm.app.report import print_summary

    summary = view(ns, stop)
    if summary is not None:
        print_summary(summary, ns.record)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    import os

    return shell.run_plain(build_parser(), argv, _run, lambda ns: _options(ns, os.environ))


__all__ = ["build_parser", "main", "view"]


if __name__ == "__main__":
    sys.exit(main())
