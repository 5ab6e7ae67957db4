"""`swarm router`: the site's Zenoh router as a process (a thin shell over swarm.net.router).

Exit codes: 0 clean stop (SIGINT / SIGTERM), 1 the router could not open
(e.g. the port is taken), 2 bad arguments.
"""

from __future__ import annotations

import argparse
import sys
import threading
from collections.abc import Sequence

import zenoh

from swarm.app import shell
from swarm.net.netconfig import NetworkConfig
from swarm.net.router import DEFAULT_LISTEN, run_router


def build_parser(prog: str | None = None) -> tuple[argparse.ArgumentParser, list]:
    """The router's command line: NetworkConfig's options but mode and swarm."""
    parser = shell.OneLineParser(
        prog=prog or "swarm router",
        description=(
            "Run the swarm's zenoh router in this process until SIGINT/SIGTERM. "
            f"Listens on {DEFAULT_LISTEN[0]} unless --listen or a --cfg file says otherwise; "
            "--connect joins other sites' routers. Prints 'zenoh router listening on ...' "
            "once open. Exit 0 on a signal, 1 if it cannot open, 2 on bad arguments."
        ),
    )
    specs = shell.add_model_options(parser, NetworkConfig, skip=("mode", "swarm"))
    shell.add_log_option(parser)
    return parser, specs


def _as_router(data: dict, ns: argparse.Namespace) -> dict:
    return {**data, "mode": "router"}


def _serve(config: NetworkConfig, stop: threading.Event) -> int:
    zenoh.init_log_from_env_or("error")
    listen = config.listen or (None if config.config_file else list(DEFAULT_LISTEN))
    run_router(listen, stop, connect=config.connect, config_file=config.config_file,
               multicast_scouting=config.scouting_multicast)
    return 0


def main(argv: Sequence[str] | None = None, prog: str | None = None) -> int:
    parser, specs = build_parser(prog)
    return shell.run_process(
        parser.prog,
        lambda: shell.parse_model(NetworkConfig, parser, specs, argv, prepare=_as_router),
        _serve,
    )


__all__ = ["build_parser", "main"]


if __name__ == "__main__":
    sys.exit(main(prog="python -m swarm.app.router"))
