"""The plume server process: simulates the odor plume and the wind, and tells each
vehicle what its sensors read. A shell: it parses the command line, opens the zenoh
session, installs the signal handlers and wires the library's pieces together:

- ``swarm.sim.plume_engine.PlumeEngine``: the plume and wind (pure), with the batch
  simulator's step and random streams, so a seed means the same plume in both
  (up to the real-time schedule: when a reading is taken depends on the host);
- ``swarm.runtime.plume_loop.PlumeLoop``: the real-time loop (readings, truth,
  queryable), and what flows where (docs/architecture.md, "Processes and data flow").

Time: every process of a launch shares a ``SimClock`` (epoch, time scale). The
plume first develops for ``scenario.plume.warmup_s`` of sim time *before* sim
t = 0, computed as fast as possible at start-up, so agents meet a grown plume.

Exit codes of ``main``: 0 after SIGINT/SIGTERM, 1 if the zenoh session cannot
open (or the link fails), 2 on bad arguments or a bad scenario.
"""

from __future__ import annotations

import argparse
import logging
import sys
import threading
import time
from collections.abc import Sequence
from typing import IO

import zenoh

from swarm.app import shell
from swarm.app.scenarios import load_scenario
from swarm.core.config import Scenario
from swarm.net.acl import PLUME_SERVER
from swarm.net.zenoh_transport import ZenohTransport
from swarm.runtime.clock import SimClock
from swarm.runtime.plume_loop import SERVER_SENDER, PlumeLoop, PlumeServerConfig
from swarm.sim.plume_engine import PlumeEngine

_log = logging.getLogger("swarm.plume")

READY_PREFIX = "plume server running"
"""Start of the line printed (flushed) on stdout once the session is open."""


def load_server_scenario(config: PlumeServerConfig) -> Scenario:
    """The scenario of ``config`` with its seed override; ConfigError if it is bad."""
    return load_scenario(config.scenario, seed=config.seed)


def run(
    config: PlumeServerConfig,
    stop_event: threading.Event | None = None,
    *,
    out: IO[str] | None = None,
) -> int:
    """Run the plume server until ``stop_event`` is set (forever if None); returns 0.

    out: where the ready line goes (default stdout), flushed.
    Raises ConfigError for a bad scenario (before any connection), LinkError if the
    zenoh session cannot open or the link fails while running.
    """
    stop = threading.Event() if stop_event is None else stop_event
    scenario = load_server_scenario(config)
    engine = PlumeEngine(scenario)
    t0 = time.monotonic()
    n_warm = engine.warm_up()
    _log.info("plume warmed up: %d steps (%.0f s sim) in %.2f s wall, %d filaments",
              n_warm, n_warm * engine.dt, time.monotonic() - t0, engine.n_filaments())
    with ZenohTransport(config.network, identity=PLUME_SERVER, watch_all_alive=False) as tr:
        clock = SimClock(epoch=time.time() if config.epoch is None else config.epoch,
                         time_scale=config.time_scale)
        loop = PlumeLoop(config, engine, tr, clock)
        loop.listen()
        print(f"{READY_PREFIX} (scenario {scenario.name}, swarm {config.network.swarm})",
              file=sys.stdout if out is None else out, flush=True)
        _log.info(
            "epoch %.3f (sim t %.2f s now), time scale %g, seed %d, sensing %g Hz, truth %g Hz",
            clock.epoch, clock.now(), clock.time_scale, scenario.seed,
            scenario.rates.sensing_hz, config.truth_hz)
        shell.freeze_startup_objects()
        loop.run(stop)
        _log.info("stopping: %s", loop.status())
    return 0


def build_parser(prog: str | None = None) -> tuple[argparse.ArgumentParser, list]:
    """The plume server's command line, built from PlumeServerConfig: (parser, specs)."""
    parser = shell.OneLineParser(
        prog=prog or "swarm plume-server",
        description=(
            "Simulate the odor plume and the wind of a scenario and publish, over zenoh, "
            "what each agent's sensors read at its latest published position "
            "({swarm}/agent/{id}/sensor, at the scenario's sensing rate), the ground truth "
            "({swarm}/plume/truth) and a queryable of true concentrations "
            "({swarm}/plume/sample). The plume develops for the scenario's warm-up before "
            "sim t = 0. Prints 'plume server running (...)' once connected. "
            "SIGINT/SIGTERM stop it (exit 0); a session that cannot open exits 1; bad "
            "arguments or a bad scenario exit 2."
        ),
    )
    specs = shell.add_model_options(parser, PlumeServerConfig)
    shell.add_log_option(parser)
    return parser, specs


def main(argv: Sequence[str] | None = None, prog: str | None = None) -> int:
    """CLI entry (`swarm plume-server ...`, `python -m plume_server ...`): the exit code."""
    parser, specs = build_parser(prog)

    def parse():
        config, ns = shell.parse_model(PlumeServerConfig, parser, specs, argv)
        load_server_scenario(config)  # a bad scenario fails here, before connecting
        return config, ns

    def body(config: PlumeServerConfig, stop: threading.Event) -> int:
        zenoh.init_log_from_env_or("error")
        return run(config, stop)

    return shell.run_process(parser.prog, parse, body)


__all__ = [
    "READY_PREFIX",
    "SERVER_SENDER",
    "PlumeServerConfig",
    "build_parser",
    "load_server_scenario",
    "main",
    "run",
]
