"""The site's Zenoh router, as a Python process (no zenohd binary needed; a shell module).

``python -m swarm.router`` (or ``swarm router``) opens a zenoh session in mode
"router" listening on ``tcp/0.0.0.0:7447`` by default (7447 is zenohd's port;
zenohd itself listens on ``tcp/[::]:7447``, which fails where IPv6 is off),
with multicast scouting off unless ``--multicast-scouting``. Agents, vehicles
and the plume server connect to it explicitly (``--connect tcp/HOST:7447``);
routers of other sites connect to each other with ``--connect``.

Once open it prints one line, ``zenoh router listening on ENDPOINT[, ...] (zid
ZID)``, and runs until SIGINT or SIGTERM, then closes and exits 0. Exit codes:
0 clean stop, 1 the router could not open (e.g. the port is taken), 2 bad
arguments.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import IO

import zenoh
from pydantic import ValidationError

from swarm.config import format_validation_error
from swarm.errors import ConfigError, LinkError
from swarm.transport import ZENOH_DEFAULT_PORT, NetworkConfig, _zenoh_text, to_zenoh_config

DEFAULT_LISTEN = (f"tcp/0.0.0.0:{ZENOH_DEFAULT_PORT}",)
READY_PREFIX = "zenoh router listening on"


def _listening(conf: zenoh.Config) -> list[str]:
    # listen/endpoints is either a list or a per-mode map such as {"router": [...]}.
    value = json.loads(conf.get_json("listen/endpoints"))
    if isinstance(value, dict):
        value = value.get("router", [])
    return [str(v) for v in value]


def run_router(
    listen: Sequence[str] | None = DEFAULT_LISTEN,
    stop_event: threading.Event | None = None,
    *,
    connect: Sequence[str] = (),
    config_file: str | Path | None = None,
    multicast_scouting: bool = False,
    out: IO[str] | None = None,
) -> None:
    """Run a zenoh router until ``stop_event`` is set (forever if None).

    listen: endpoints to listen on; None (or empty) leaves them to the config file,
        or to zenoh's router default when there is none.
    connect: other routers to connect to (multi-site).
    config_file: zenoh JSON5 config; the arguments above override it.
    out: where the ready line goes (default stdout), flushed.
    Raises ConfigError for a bad endpoint or file, LinkError if the router cannot open.
    """
    try:
        network = NetworkConfig(
            mode="router",
            listen=list(listen or []),
            connect=list(connect),
            scouting_multicast=multicast_scouting,
            config_file=config_file,
        )
    except ValidationError as err:
        raise ConfigError(format_validation_error(err, "router")) from None
    conf = to_zenoh_config(network)
    try:
        session = zenoh.open(conf)
    except zenoh.ZError as err:
        raise LinkError(
            f"zenoh router could not open on {_listening(conf)}: {_zenoh_text(err)}"
        ) from None
    stop = threading.Event() if stop_event is None else stop_event
    with session:
        stream = sys.stdout if out is None else out
        endpoints = ", ".join(_listening(conf))
        print(f"{READY_PREFIX} {endpoints} (zid {session.zid()})", file=stream, flush=True)
        # Short waits keep the main thread responsive to signals on every platform.
        while not stop.wait(0.2):
            pass


def build_parser(prog: str | None = None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=prog or "swarm router",
        description=(
            "Run the swarm's zenoh router in this process until SIGINT/SIGTERM. "
            "Prints 'zenoh router listening on ...' once open."
        ),
    )
    parser.add_argument(
        "--listen",
        metavar="ENDPOINT",
        action="append",
        default=None,
        help=(
            "endpoint to listen on (repeatable; default: "
            f"{DEFAULT_LISTEN[0]}, or the --cfg file's when one is given)"
        ),
    )
    parser.add_argument(
        "--connect",
        metavar="ENDPOINT",
        action="append",
        default=None,
        help="another router to connect to, e.g. tcp/10.0.0.2:7447 (repeatable)",
    )
    parser.add_argument(
        "--cfg",
        metavar="FILE",
        default=None,
        help="zenoh JSON5 config file; --listen/--connect/--multicast-scouting override it",
    )
    parser.add_argument(
        "--multicast-scouting",
        action="store_true",
        default=False,
        help="answer multicast scouting (default: off; clients connect explicitly)",
    )
    return parser


def main(argv: Sequence[str] | None = None, prog: str | None = None) -> int:
    """CLI entry: 0 on SIGINT/SIGTERM, 1 if the router cannot open, 2 on bad arguments."""
    parser = build_parser(prog)
    args = parser.parse_args(argv)
    listen = args.listen if args.listen else (None if args.cfg else list(DEFAULT_LISTEN))
    zenoh.init_log_from_env_or("error")
    stop = threading.Event()
    installed = {}
    for signum in (signal.SIGINT, signal.SIGTERM):
        try:
            installed[signum] = signal.signal(signum, lambda *_: stop.set())
        except ValueError:  # not the main thread: the caller handles signals
            pass
    try:
        run_router(
            listen,
            stop,
            connect=args.connect or (),
            config_file=args.cfg,
            multicast_scouting=args.multicast_scouting,
        )
    except ConfigError as err:
        parser.error(str(err))  # exits 2
    except LinkError as err:
        print(f"{parser.prog}: error: {err}", file=sys.stderr)
        return 1
    finally:
        for signum, previous in installed.items():
            signal.signal(signum, previous)
    return 0


__all__ = ["DEFAULT_LISTEN", "READY_PREFIX", "build_parser", "main", "run_router"]

if __name__ == "__main__":
    sys.exit(main(prog="python -m swarm.router"))
