"""How a process joins the Zenoh network: ``NetworkConfig`` (no zenoh import)."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from swarm.net.keys import SWARM_NAME

_ENDPOINT = re.compile(r"^[a-z][a-z0-9+-]*/\S+$")

#: Lease of a mesh's routers, ms: a member (or another router) that hears nothing on
#: its link to a router for this long drops it and turns to the next router it was
#: given. zenoh's default is 10 s; a router killed outright is seen at once anyway (its
#: host closes its sockets), this bounds a frozen one (SIGSTOP, a hung host). Its cost:
#: a keep-alive every lease/4 on each idle link, and a router whose threads get no CPU
#: for this long is dropped by everyone (they move to another router; a gap of tens of
#: ms).
MESH_LEASE_MS = 500

#: How long a member given several routers waits for one to answer an open, ms, before
#: it tries the next (zenoh's default is 10 s): a frozen router accepts the TCP
#: connection and never answers, and members try their routers in order. An open
#: takes 2-10 ms on a loaded host, TLS included, but a process just started among
#: many others (compose's healthchecks, all at once) missed 300 ms, and a member
#: that opens no router exits.
FAILOVER_OPEN_TIMEOUT_MS = 1000


class NetworkConfig(BaseModel):
    """How a process joins the Zenoh network.

    mode: zenoh session mode (agents: "client" or "peer"; the site router: "router");
        "client" by default with credentials, where "peer" is refused.
    connect / listen: endpoints such as "tcp/127.0.0.1:7447".
    scouting_multicast: multicast discovery; off unless True (a config file cannot turn
        it on by itself: the flag always wins, so tests and containers stay explicit).
    config_file: a zenoh JSON5 config file loaded first; the fields set explicitly here
        (and non-empty endpoint lists) override its values.
    swarm: key prefix of every key this swarm uses (one or more chunks, no wildcards).
    credentials: a credentials directory (``swarm credentials make``): the session
        then speaks mutual TLS with the swarm's CA, presenting ``{identity}.pem``,
        and every endpoint must be ``tls/...``; a router also loads ``acl.json5``.
    identity: whose certificate to present; each process knows its own (agent i:
        ``agent-{i}``), so set it only to act as another member (e.g. ``viewer``).
    lease_ms: the lease this process announces on its links, ms (None: zenoh's 10 s):
        whoever hears nothing from it for that long drops the link (a mesh's routers:
        ``MESH_LEASE_MS``).

    A client given several connect endpoints (a mesh of routers) holds one link, to
    the first that answers, and on losing it turns to the others in order.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    mode: Literal["peer", "client", "router"] = Field(
        "peer", description="zenoh session mode", json_schema_extra={"flag": "--mode"})
    connect: list[str] = Field(
        default_factory=list, description="endpoint to connect to, e.g. tcp/127.0.0.1:7447 "
        "(repeatable)", json_schema_extra={"metavar": "ENDPOINT"})
    listen: list[str] = Field(
        default_factory=list, description="endpoint to listen on, e.g. tcp/0.0.0.0:7448 "
        "(repeatable)", json_schema_extra={"metavar": "ENDPOINT"})
    scouting_multicast: bool = Field(
        False, description="enable multicast scouting (off: connect explicitly)",
        json_schema_extra={"flag": "--multicast-scouting"})
    config_file: Path | None = Field(
        None, description="zenoh JSON5 config file; the options above override its values",
        json_schema_extra={"flag": "--cfg", "metavar": "FILE"})
    swarm: str = Field("swarm", description="key prefix of this swarm",
                       json_schema_extra={"metavar": "NAME"})
    credentials: Path | None = Field(
        None, description="credentials directory (swarm credentials make): mutual TLS "
        "with the swarm's CA and this process's certificate; endpoints must be tls/...",
        json_schema_extra={"metavar": "DIR", "env": "SWARM_CREDENTIALS"})
    identity: str | None = Field(
        None, pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]*$",
        description="certificate name to present from --credentials (default: this "
        "process's own, e.g. agent-3)", json_schema_extra={"metavar": "NAME"})
    lease_ms: int | None = Field(
        None, ge=100, le=3_600_000, description="lease of this process's links, ms: who "
        "hears nothing from it for that long drops it (default: zenoh's, 10000)",
        json_schema_extra={"metavar": "MS"})

    @model_validator(mode="before")
    @classmethod
    def _client_under_credentials(cls, data: object) -> object:
        # Peers connect to each other around the router and its access control: with
        # credentials a member is a client unless it says otherwise (and then is refused).
        if isinstance(data, dict) and data.get("credentials") is not None and "mode" not in data:
            return {**data, "mode": "client"}
        return data

    @model_validator(mode="after")
    def _tls_endpoints(self) -> NetworkConfig:
        if self.credentials is not None:
            if self.mode == "peer":
                raise ValueError("mode: peer with credentials would let members connect to "
                                 "each other around the router's access control; use client")
            for field, endpoints in (("connect", self.connect), ("listen", self.listen)):
                plain = [ep for ep in endpoints if not ep.startswith("tls/")]
                if plain:
                    raise ValueError(
                        f"{field}: {plain[0]!r} is not a tls/ endpoint; with credentials "
                        "every endpoint is TLS (e.g. tls/127.0.0.1:7447)")
        return self

    def link_settings(self) -> list[tuple[str, str, int]]:
        """(field, zenoh config key, value) of the link timing this config asks for, on
        top of the endpoints: its lease, and for a client given several endpoints (and
        no config file of its own) the open timeout after which it tries the next."""
        items: list[tuple[str, str, int]] = []
        if self.lease_ms is not None:
            items.append(("lease_ms", "transport/link/tx/lease", self.lease_ms))
        if self.mode == "client" and len(self.connect) > 1 and self.config_file is None:
            items.append(("connect", "transport/unicast/open_timeout",
                          FAILOVER_OPEN_TIMEOUT_MS))
        return items

    @field_validator("connect", "listen")
    @classmethod
    def _endpoints(cls, value: list[str]) -> list[str]:
        for ep in value:
            if not _ENDPOINT.match(ep):
                raise ValueError(
                    f"endpoint {ep!r} is not <protocol>/<address>, e.g. tcp/127.0.0.1:7447"
                )
        return value

    @field_validator("swarm")
    @classmethod
    def _swarm_name(cls, value: str) -> str:
        if not SWARM_NAME.match(value):
            raise ValueError(
                f"swarm name {value!r} must be key chunks of letters, digits, '_', '.', '-' "
                "separated by '/' (no wildcards, no leading or trailing '/')"
            )
        return value


__all__ = ["FAILOVER_OPEN_TIMEOUT_MS", "MESH_LEASE_MS", "NetworkConfig"]
