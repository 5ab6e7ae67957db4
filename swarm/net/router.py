"""The site's Zenoh router, as a Python process (no zenohd binary needed; a shell module).

``run_router`` (the command is ``swarm router``, ``swarm.app.router_cli``) opens a zenoh
session in mode "router" listening on ``tcp/0.0.0.0:7447`` by default (7447 is zenohd's port;
zenohd itself listens on ``tcp/[::]:7447``, which fails where IPv6 is off),
with multicast scouting off unless ``--multicast-scouting``. Agents, vehicles
and the plume server connect to it explicitly (``--connect tcp/HOST:7447``);
routers of other sites connect to each other with ``--connect``.

A mesh of redundant routers (``swarm launch --routers 2``, compose's ``router`` and
``router-2``): each router listens on its own endpoint and the k-th connects to the k - 1
before it (one link per pair; the connecting end retries it for as long as the
other is down, and a restarted router opens its own links at its start), each
presents its own certificate (``--identity router-2``) and enforces the same ACL, and
each member is given every router's endpoint: it holds a link to the first that
answers and, when that router dies, opens one to the next. A mesh's routers
announce a short lease (``MESH_LEASE_MS``) so a frozen one is dropped as surely as
a dead one.

With ``credentials`` (a ``swarm credentials make`` directory) it listens on
``tls/`` endpoints only, requires every session to present a certificate of the
swarm's CA (mutual TLS) and enforces the directory's ``acl.json5`` (who may put
and subscribe to what, generated from the scenario's graph: ``swarm.net.acl``).

Once open it prints one line, ``zenoh router listening on ENDPOINT[, ...] (zid
ZID)``, and runs until SIGINT or SIGTERM, then closes and exits 0. Exit codes:
0 clean stop, 1 the router could not open (e.g. the port is taken), 2 bad
arguments.
"""

from __future__ import annotations

import json
import sys
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import IO

import zenoh
from pydantic import ValidationError

from swarm.core.config import format_validation_error
from swarm.core.errors import ConfigError
from swarm.net.acl import ROUTER_PREFIX
from swarm.net.netconfig import NetworkConfig
from swarm.net.zenoh_transport import ZENOH_DEFAULT_PORT, open_session, to_zenoh_config

DEFAULT_LISTEN = (f"tcp/0.0.0.0:{ZENOH_DEFAULT_PORT}",)
DEFAULT_TLS_LISTEN = (f"tls/0.0.0.0:{ZENOH_DEFAULT_PORT}",)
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
    credentials: str | Path | None = None,
    identity: str | None = None,
    lease_ms: int | None = None,
    out: IO[str] | None = None,
) -> None:
    """Run a zenoh router until ``stop_event`` is set (forever if None).

    listen: endpoints to listen on; None (or empty) leaves them to the config file,
        or to zenoh's router default when there is none.
    connect: other routers to connect to (multi-site).
    config_file: zenoh JSON5 config; the arguments above override it.
    credentials: credentials directory: mutual TLS as identity (default ``router``,
        the first of a mesh; ``router-2`` ... the others) and its access control.
    lease_ms: the lease it announces, ms (None: zenoh's 10 s; a mesh's: MESH_LEASE_MS).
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
            credentials=credentials,
            identity=identity,
            lease_ms=lease_ms,
        )
    except ValidationError as err:
        raise ConfigError(format_validation_error(err, "router")) from None
    conf = to_zenoh_config(network, ROUTER_PREFIX)
    session = open_session(conf, f"zenoh router could not open on {_listening(conf)}")
    stop = threading.Event() if stop_event is None else stop_event
    with session:
        stream = sys.stdout if out is None else out
        endpoints = ", ".join(_listening(conf))
        print(f"{READY_PREFIX} {endpoints} (zid {session.zid()})", file=stream, flush=True)
        # Short waits keep the main thread responsive to signals on every platform.
        while not stop.wait(0.2):
            pass


__all__ = ["DEFAULT_LISTEN", "DEFAULT_TLS_LISTEN", "READY_PREFIX", "run_router"]
