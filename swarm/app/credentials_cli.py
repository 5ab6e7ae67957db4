"""`swarm credentials`: make a swarm's credentials (CA, certificates, ACL, MAVLink keys).

``swarm credentials make --scenario S --out DIR [--routers K]`` writes what
``swarm launch [--routers K]`` makes for itself on every run
(``swarm.net.credentials`` for the layout), plus one MAVLink 2 signing key per
vehicle (``vehicle-{i}.key.hex``, mode 0600), for deployments and the compose swarm.
``swarm credentials issue --out DIR --name agent-7`` adds one member's certificate
from the same CA (a member that joins; the routers' ACL must name it too, so re-make
the ACL with the new graph).
Nothing secret is ever printed or put on a command line.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from swarm.app import shell
from swarm.core.config import Scenario
from swarm.core.errors import ConfigError
from swarm.mavlink.signing_keys import new_signing_key, write_signing_key
from swarm.net.acl import access_control
from swarm.net.credentials import DEFAULT_ROUTER_HOSTS, issue_member, make_credentials

VEHICLE_KEY_FILE = "vehicle-{id}.key.hex"  # `swarm vehicle` puts each id in {id}


def vehicle_key_file(directory: Path, agent_id: int | str) -> Path:
    """Where vehicle agent_id's MAVLink signing key (hex) lives in a credentials directory
    (agent_id "{id}": the template a fleet's `--signing-key-file` takes)."""
    return Path(directory) / VEHICLE_KEY_FILE.replace("{id}", str(agent_id))


def acl_adjacency(sc: Scenario) -> np.ndarray:
    """(N, N): the edges the router lets flow, the scenario's graph or, under the
    ranked policy, every edge it can produce (``membership.candidate_adjacency``);
    both ways along each edge for a policy whose decision layer hears out-neighbours."""
    from swarm.core.membership import both_ways, candidate_adjacency
    from swarm.policy.base import hears_both_ways
    from swarm.policy.registry import policy_of

    both = hears_both_ways(policy_of(sc))  # a decision layer that hears out-neighbours
    if sc.graph.policy == "ranked":
        return candidate_adjacency(sc.n_agents, both_ways=both)
    adjacency = np.array(sc.graph.adjacency, float)
    return both_ways(adjacency).astype(float) if both else adjacency


def make_swarm_credentials(sc: Scenario, directory: Path, swarm: str = "swarm",
                           router_hosts: Sequence[str] = DEFAULT_ROUTER_HOSTS,
                           days: int = 30, routers: int = 1) -> Path:
    """Every credential of scenario sc's swarm in directory (fresh CA, certificates, the
    ACL from sc's graph, a signing key per vehicle). Returns directory. routers: how
    many routers mesh (a certificate each, ``router``, ``router-2`` ..., every one let
    relay to the others by the ACL).

    Under the ranked graph policy the ACL grants every edge the policy can produce
    (each agent may read the state and liveliness of every lower id): the graph it
    flies changes with membership, the router's rules cannot."""
    ids = list(range(1, sc.n_agents + 1))
    acl = access_control(swarm, acl_adjacency(sc), ids, routers=routers)
    make_credentials(Path(directory), ids, acl, router_hosts=router_hosts, days=days,
                     routers=routers)
    for i in ids:
        write_signing_key(vehicle_key_file(directory, i), new_signing_key())
    return Path(directory)


def build_parser(prog: str = "swarm credentials") -> argparse.ArgumentParser:
    p = shell.OneLineParser(prog=prog, description=(
        "Make a swarm's credentials: a fresh CA, one certificate per process (router "
        "and, with --routers K, router-2 ... router-K; launcher, plume-server, viewer, "
        "agent-N), the router's access control generated "
        "from the scenario's graph, and a MAVLink signing key per vehicle. Private files "
        "are mode 0600. Exit 0 when written, 2 on bad input."))
    sub = p.add_subparsers(dest="action", required=True)
    make = sub.add_parser("make", help="make every credential of a scenario's swarm")
    make.add_argument("--scenario", default="plume-estimate",
                      help="built-in scenario or TOML file (its graph makes the ACL)")
    make.add_argument("--out", required=True, type=Path, metavar="DIR",
                      help="directory to write (created, mode 0700)")
    make.add_argument("--swarm", default="swarm", metavar="NAME", help="key prefix")
    make.add_argument("--router-host", action="append", metavar="HOST",
                      help="a name or address clients use for the router (repeatable; "
                      f"default {', '.join(DEFAULT_ROUTER_HOSTS)})")
    make.add_argument("--days", type=int, default=30, help="validity, days (default 30)")
    make.add_argument("--routers", type=int, default=1, metavar="K",
                      help="routers of a mesh to certify (router, router-2 ...; default 1)")
    make.add_argument("--force", action="store_true", help="overwrite an existing set")
    issue = sub.add_parser("issue", help="add one member's certificate from DIR's CA")
    issue.add_argument("--out", required=True, type=Path, metavar="DIR")
    issue.add_argument("--name", required=True, help="common name, e.g. agent-7 or viewer")
    issue.add_argument("--days", type=int, default=30)
    shell.add_log_option(p)
    return p


def _run(ns: argparse.Namespace, stop: object) -> int:
    from swarm.app.scenarios import load_scenario

    if ns.days < 1:
        raise ConfigError(f"--days: must be >= 1, got {ns.days}")
    if ns.action == "make" and ns.routers < 1:
        raise ConfigError(f"--routers: must be >= 1, got {ns.routers}")
    if ns.action == "issue":
        issue_member(ns.out, ns.name, ns.days)
        print(f"issued {ns.name} in {ns.out}")
        return 0
    if (ns.out / "ca.pem").exists() and not ns.force:
        raise ConfigError(f"--out: {ns.out} already holds credentials (--force replaces them)")
    sc = load_scenario(ns.scenario)
    make_swarm_credentials(sc, ns.out, ns.swarm, ns.router_host or DEFAULT_ROUTER_HOSTS,
                           ns.days, routers=ns.routers)
    meshed = f", {ns.routers} routers" if ns.routers > 1 else ""
    print(f"wrote credentials for {sc.name} ({sc.n_agents} agents{meshed}) in {ns.out}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    return shell.run_plain(build_parser(), argv, _run)


__all__ = ["acl_adjacency", "build_parser", "main", "make_swarm_credentials", "vehicle_key_file"]


if __name__ == "__main__":
    sys.exit(main())
