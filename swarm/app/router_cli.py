"""`swarm router`: the site's Zenoh router as a process (a thin shell over swarm.net.router).

Exit codes: 0 clean stop (SIGINT / SIGTERM), 1 the router could not open
(e.g. the port is taken), 2 bad arguments.
"""

from __future__ import annotations

import argparse
import logging
import sys
import threading
from collections.abc import Sequence

import zenoh

from swarm.app import shell
from swarm.core.errors import ConfigError
from swarm.net.netconfig import NetworkConfig
from swarm.net.router import DEFAULT_LISTEN, DEFAULT_TLS_LISTEN, run_router

log = logging.getLogger("swarm.router")


def build_parser(prog: str | None = None) -> tuple[argparse.ArgumentParser, list]:
    """The router's command line: NetworkConfig's options but mode and swarm."""
    parser = shell.OneLineParser(
        prog=prog or "swarm router",
        description=(
            "Run the swarm's zenoh router in this process until SIGINT/SIGTERM. "
            f"Listens on {DEFAULT_TLS_LISTEN[0]} with --credentials (mutual TLS and the "
            f"swarm's access control), on {DEFAULT_LISTEN[0]} with --insecure, unless "
            "--listen or a --cfg file says otherwise; "
            "--connect joins other routers (other sites', or the others of a mesh, each "
            "with its own --identity router-K certificate). Prints 'zenoh router listening on ...' "
            "once open. Exit 0 on a signal, 1 if it cannot open, 2 on bad arguments."
        ),
    )
    specs = shell.add_model_options(parser, NetworkConfig, skip=("mode", "swarm"))
    parser.add_argument("--insecure", action="store_true",
                        help="run without --credentials: any process that reaches the router "
                        "may join, read and write everything (logged as a warning)")
    shell.add_log_option(parser)
    return parser, specs


def _as_router(data: dict, ns: argparse.Namespace) -> dict:
    if data.get("credentials") is None and not ns.insecure:
        raise ConfigError("--credentials: give the swarm's credentials directory (swarm "
                          "credentials make), or --insecure to run without authentication")
    if data.get("credentials") is not None and ns.insecure:
        raise ConfigError("--insecure: cannot be combined with --credentials")
    return {**data, "mode": "router"}


def _serve(config: NetworkConfig, stop: threading.Event) -> int:
    zenoh.init_log_from_env_or("error")
    default = DEFAULT_TLS_LISTEN if config.credentials is not None else DEFAULT_LISTEN
    listen = config.listen or (None if config.config_file else list(default))
    if config.credentials is None:
        log.warning("--insecure: no authentication; anyone who reaches this router may read "
                    "and write every key")
    run_router(listen, stop, connect=config.connect, config_file=config.config_file,
               multicast_scouting=config.scouting_multicast, credentials=config.credentials,
               identity=config.identity, lease_ms=config.lease_ms)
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
    sys.exit(main(prog="python -m swarm.app.router_cli"))
