"""Zenoh access control for one swarm, generated from its communication graph (pure).

Who may do what, on the router(s) (subjects are certificate common names, see
``swarm.net.credentials``; ``{s}`` is the swarm's key prefix):

- ``agent-{i}`` puts only ``{s}/agent/{i}/state`` and its liveliness token
  ``{s}/alive/agent/{i}``; subscribes only to its in-neighbours' states
  (a_ij > 0) and liveliness, its own ``{s}/agent/{i}/sensor`` and
  ``{s}/launcher/command``;
- ``plume-server`` puts ``{s}/agent/*/sensor`` and ``{s}/plume/truth``,
  reads every state and the launcher's commands, serves ``{s}/plume/sample``;
- ``launcher`` reads everything under ``{s}`` and puts only
  ``{s}/launcher/command`` (and its liveliness tokens);
- ``viewer`` reads everything under ``{s}``, puts nothing;
- ``router`` (every router: ``router`` and, in a mesh of several, ``router-2``,
  ``router-3`` ...; ``router_names``) relays everything on the links routers open
  to each other. Only those links: a member's own rules are enforced by the router
  it is connected to, whichever of the mesh that is, so the graph holds on every one.

Everything else is denied (``default_permission: deny``), so a session with a
valid certificate but an unknown name can open and do nothing. The graph is thus
enforced by the network: an agent cannot even subscribe to a state that its row
of the adjacency matrix does not name, nor put on another agent's key.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np

ROUTER_PREFIX = "router"
LAUNCHER = "launcher"
PLUME_SERVER = "plume-server"
VIEWER = "viewer"


def router_name(k: int) -> str:
    """The certificate common name (and credential file stem) of the mesh's k-th router
    (1-based): ``router`` for the first (a single router's name), ``router-{k}`` after."""
    if k < 1:
        raise ValueError(f"router number must be >= 1, got {k}")
    return ROUTER_PREFIX if k == 1 else f"{ROUTER_PREFIX}-{k}"


def router_names(routers: int) -> list[str]:
    """The names of a mesh of routers routers (>= 1), the first first."""
    if routers < 1:
        raise ValueError(f"routers: must be >= 1, got {routers}")
    return [router_name(k) for k in range(1, routers + 1)]


def agent_name(agent_id: int) -> str:
    """The certificate common name (and credential file stem) of agent agent_id."""
    return f"agent-{agent_id}"


def in_neighbours(adjacency: np.ndarray, agent_id: int) -> list[int]:
    """1-based ids j with a_ij > 0 for agent agent_id (1-based); adjacency (N, N)."""
    row = np.asarray(adjacency, dtype=float)[agent_id - 1]
    return [int(j) + 1 for j in np.flatnonzero(row > 0)]


_PUBLISH = ["put", "delete"]
_INBOUND = ["put", "delete"]  # what the router sends on to a subscriber
_QUERYING = ["query"]


def _rule(rule_id: str, flows: list[str], messages: list[str], keys: Iterable[str]) -> dict:
    return {"id": rule_id, "permission": "allow", "flows": flows, "messages": messages,
            "key_exprs": sorted(set(keys))}


def _reader_rules(prefix: str, reads: list[str], alive: list[str]) -> list[dict]:
    """Rules for a subject that subscribes to reads and watches liveliness of alive."""
    rules = [
        _rule(f"{prefix} subscribes", ["ingress"], ["declare_subscriber"], reads),
        _rule(f"{prefix} receives", ["egress"], _INBOUND, reads),
    ]
    if alive:
        rules += [
            _rule(f"{prefix} watches", ["ingress"],
                  ["declare_liveliness_subscriber", "liveliness_query"], alive),
            _rule(f"{prefix} sees tokens", ["egress"], ["liveliness_token", "reply"], alive),
        ]
    return rules


def _swarm_of(key: str) -> str:
    """The swarm prefix of one of its keys ({s}/agent/..., {s}/plume/..., ...)."""
    for marker in ("/agent/", "/plume/", "/launcher/", "/alive/"):
        if marker in key:
            return key[: key.index(marker)]
    return key


def _writer_rules(prefix: str, writes: list[str], tokens: list[str]) -> list[dict]:
    """Rules for a subject that puts on writes and declares the liveliness tokens."""
    rules = [
        _rule(f"{prefix} publishes", ["ingress"], _PUBLISH, writes),
        # The router tells a publisher that subscribers exist, or it sends nothing; they
        # may subscribe with wildcards (a recorder's {s}/**), so any declaration in the
        # swarm may be told (it reveals a key expression, no data).
        _rule(f"{prefix} learns subscribers", ["egress"], ["declare_subscriber"],
              [_swarm_of(writes[0]) + "/**"]),
    ]
    if tokens:
        rules.append(_rule(f"{prefix} is alive", ["ingress"], ["liveliness_token"], tokens))
    return rules


def access_control(swarm: str, adjacency: np.ndarray,
                   agent_ids: Sequence[int] | None = None, routers: int = 1) -> dict:
    """The ``access_control`` section of the routers' zenoh config, as a dict (the same
    for every router of a mesh).

    swarm: the key prefix; adjacency (N, N): a_ij > 0 when agent i hears agent j
    (1-based ids are row numbers); agent_ids: the ids to grant (default 1..N);
    routers: how many routers mesh (``router_names``), each let relay to the others.
    """
    n = np.asarray(adjacency).shape[0]
    ids = list(range(1, n + 1)) if agent_ids is None else list(agent_ids)
    s = swarm
    rules: list[dict] = []
    subjects: list[dict] = []
    policies: list[dict] = []

    def grant(name: str, names: list[str], subject_rules: list[dict]) -> None:
        rules.extend(subject_rules)
        subjects.append({"id": name, "cert_common_names": names})
        policies.append({"id": f"{name} policy", "subjects": [name],
                         "rules": [r["id"] for r in subject_rules]})

    for i in ids:
        heard = in_neighbours(adjacency, i) if i <= n else []
        name = agent_name(i)
        reads = [f"{s}/agent/{j}/state" for j in heard] + [f"{s}/agent/{i}/sensor",
                                                              f"{s}/launcher/command"]
        alive = [f"{s}/alive/agent/{j}" for j in heard]
        grant(name, [name], _writer_rules(name, [f"{s}/agent/{i}/state"],
                                          [f"{s}/alive/agent/{i}"])
              + _reader_rules(name, reads, alive))
    plume_reads = [f"{s}/agent/*/state", f"{s}/launcher/command"]
    grant(PLUME_SERVER, [PLUME_SERVER],
          _writer_rules(PLUME_SERVER, [f"{s}/agent/*/sensor", f"{s}/plume/truth"],
                        [f"{s}/alive/plume"])
          + _reader_rules(PLUME_SERVER, plume_reads, [])
          + [_rule(f"{PLUME_SERVER} serves samples", ["ingress"], ["declare_queryable", "reply"],
                   [f"{s}/plume/sample"]),
             _rule(f"{PLUME_SERVER} is asked", ["egress"], ["query"], [f"{s}/plume/sample"])])
    everything = [f"{s}/**"]
    readers = _reader_rules(LAUNCHER, everything, [f"{s}/alive/**"]) + [
        _rule(f"{LAUNCHER} samples", ["ingress"], _QUERYING, [f"{s}/plume/sample"]),
        _rule(f"{LAUNCHER} gets replies", ["egress"], ["reply", "declare_queryable"],
              [f"{s}/plume/sample"])]
    grant(LAUNCHER, [LAUNCHER],
          _writer_rules(LAUNCHER, [f"{s}/launcher/command"],
                        [f"{s}/alive/launcher", f"{s}/alive/recorder"]) + readers)
    viewer = [dict(r, id=r["id"].replace(LAUNCHER, VIEWER)) for r in readers]
    grant(VIEWER, [VIEWER], viewer)
    grant(ROUTER_PREFIX, router_names(routers), [
        _rule("routers relay", ["ingress", "egress"], _ALL_MESSAGES, ["**"])])
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


_ALL_MESSAGES = ["put", "delete", "declare_subscriber", "query", "declare_queryable", "reply",
                 "liveliness_token", "declare_liveliness_subscriber", "liveliness_query"]


__all__ = [
    "LAUNCHER",
    "PLUME_SERVER",
    "ROUTER_PREFIX",
    "VIEWER",
    "access_control",
    "agent_name",
    "in_neighbours",
    "router_name",
    "router_names",
]
