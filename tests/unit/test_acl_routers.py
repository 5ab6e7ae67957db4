"""A mesh of routers in the ACL, the credentials, the network config and the plan (pure).

Every router of a mesh enforces the same ACL: the routers' subject names them all (so
each lets the others' links relay), and every member's rules are the graph's, as with
one router. Each router has its own certificate answering to its own name.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from cryptography import x509
from pydantic import ValidationError

from swarm.app.credentials_cli import make_swarm_credentials
from swarm.app.launcher import LaunchOptions, plan_launch
from swarm.app.scenarios import load_scenario
from swarm.core.errors import ConfigError
from swarm.net.acl import ROUTER_PREFIX, access_control, router_name, router_names
from swarm.net.credentials import load_access_control, member_names
from swarm.net.netconfig import FAILOVER_OPEN_TIMEOUT_MS, MESH_LEASE_MS, NetworkConfig
from swarm.net.zenoh_transport import to_zenoh_config

ADJACENCY = np.array([[0, 0, 1, 0], [0, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0]], float)


def test_router_names_keep_the_single_routers_name_first():
    assert router_names(1) == ["router"]
    assert router_names(3) == ["router", "router-2", "router-3"]
    assert router_name(2) == "router-2"
    with pytest.raises(ValueError, match="routers: must be >= 1, got 0"):
        router_names(0)
    with pytest.raises(ValueError, match="router number must be >= 1, got 0"):
        router_name(0)


def test_a_meshs_acl_lets_every_router_relay_and_keeps_each_members_rules():
    one, two = access_control("swarm", ADJACENCY), access_control("swarm", ADJACENCY, routers=2)
    subjects = {s["id"]: s["cert_common_names"] for s in two["subjects"]}
    assert subjects[ROUTER_PREFIX] == ["router", "router-2"]
    # Nothing else changes: the members' subjects, rules and policies are the graph's.
    assert two["rules"] == one["rules"] and two["policies"] == one["policies"]
    assert [s for s in two["subjects"] if s["id"] != ROUTER_PREFIX] == [
        s for s in one["subjects"] if s["id"] != ROUTER_PREFIX]
    assert two["default_permission"] == "deny"
    # No member may pass for a router: the relay rule's only subject is the routers'.
    relay = next(p for p in two["policies"] if "routers relay" in p["rules"])
    assert relay["subjects"] == [ROUTER_PREFIX]


def test_a_meshs_credentials_give_each_router_its_own_certificate_and_name(tmp_path):
    sc = load_scenario("plume-consensus")
    creds = make_swarm_credentials(sc, tmp_path / "c", router_hosts=("localhost", "10.0.0.5"),
                                   routers=2)
    assert member_names([1], routers=2)[:2] == ["router", "router-2"]
    for name in ("router", "router-2"):
        cert = x509.load_pem_x509_certificate((creds / f"{name}.pem").read_bytes())
        assert cert.subject.rfc4514_string() == f"CN={name}"
        sans = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        # The hosts clients use, and its own name (a compose service called so).
        assert sans.get_values_for_type(x509.DNSName) == ["localhost", name]
        assert [str(a) for a in sans.get_values_for_type(x509.IPAddress)] == ["10.0.0.5"]
        assert (creds / f"{name}.key").stat().st_mode & 0o077 == 0
    acl = load_access_control(creds)
    assert {s["id"]: s for s in acl["subjects"]}[ROUTER_PREFIX]["cert_common_names"] == [
        "router", "router-2"]
    assert not (creds / "router-3.pem").exists()


def test_a_client_given_several_routers_fails_over_quickly_and_a_meshs_router_leases_short():
    two = NetworkConfig(mode="client", connect=["tcp/127.0.0.1:1", "tcp/127.0.0.1:2"])
    assert two.link_settings() == [("connect", "transport/unicast/open_timeout",
                                    FAILOVER_OPEN_TIMEOUT_MS)]
    # One router, or a file of the user's own: zenoh's (or the file's) timing, as before.
    assert NetworkConfig(mode="client", connect=["tcp/127.0.0.1:1"]).link_settings() == []
    router = NetworkConfig(mode="router", listen=["tcp/127.0.0.1:1"], lease_ms=MESH_LEASE_MS)
    assert router.link_settings() == [("lease_ms", "transport/link/tx/lease", MESH_LEASE_MS)]
    conf = to_zenoh_config(router)
    assert json.loads(conf.get_json("transport/link/tx/lease")) == MESH_LEASE_MS
    conf = to_zenoh_config(two)
    assert json.loads(conf.get_json("transport/unicast/open_timeout")) == (
        FAILOVER_OPEN_TIMEOUT_MS)
    with pytest.raises(ValidationError, match="lease_ms"):
        NetworkConfig(mode="router", lease_ms=50)


def _flags(args: tuple[str, ...], flag: str) -> list[str]:
    return [args[i + 1] for i, a in enumerate(args) if a == flag]


def test_a_plan_of_two_routers_meshes_them_and_spreads_the_members(tmp_path):
    sc = load_scenario("plume-consensus")
    cred = tmp_path / "run" / "credentials"
    opts = LaunchOptions(scenario="plume-consensus", routers=2)
    plan = plan_launch(opts, sc, tmp_path / "run", router_port=47001, port_base=31000,
                       credentials=cred, mesh_ports=[47002])
    ep1, ep2 = "tls/127.0.0.1:47001", "tls/127.0.0.1:47002"
    assert plan.endpoints == [ep1, ep2] and plan.endpoint == ep1
    first, second = plan.router_members()
    assert (first.name, second.name) == ("router", "router2")
    assert _flags(first.args, "--listen") == [ep1] and _flags(first.args, "--connect") == []
    assert _flags(second.args, "--listen") == [ep2] and _flags(second.args, "--connect") == [ep1]
    assert _flags(first.args, "--identity") == [] and _flags(second.args, "--identity") == [
        "router-2"]
    for r in (first, second):
        assert _flags(r.args, "--lease-ms") == [str(MESH_LEASE_MS)]
        assert _flags(r.args, "--credentials") == [str(cred)]
    # Each agent is given both routers, agents alternating which they try first.
    assert _flags(plan.agent(1, 0.0).args, "--connect") == [ep1, ep2]
    assert _flags(plan.agent(2, 0.0).args, "--connect") == [ep2, ep1]
    assert _flags(plan.plume_server(0.0).args, "--connect") == [ep1, ep2]
    join = plan.join_info(0.0)
    assert join["endpoints"] == [ep1, ep2] and join["endpoint"] == ep1
    assert _flags(tuple(join["agent_command"]), "--connect") == [ep1, ep2]
    # One router: the plan of before (no lease, no identity, one endpoint each).
    single = plan_launch(LaunchOptions(scenario="plume-consensus"), sc, tmp_path / "run",
                         router_port=47001, port_base=31000, credentials=cred)
    only, = single.router_members()
    assert "--lease-ms" not in only.args and "--connect" not in only.args
    assert _flags(single.agent(2, 0.0).args, "--connect") == [ep1]
    with pytest.raises(ConfigError, match="--routers 2: 0 ports for the other routers"):
        plan_launch(opts, sc, tmp_path / "run", router_port=47001, port_base=31000,
                    credentials=cred)


def test_swarm_credentials_make_certifies_the_routers_it_is_told(tmp_path, capsys):
    from swarm.app import credentials_cli

    out = tmp_path / "c"
    assert credentials_cli.main(["make", "--scenario", "plume-consensus", "--out", str(out),
                                 "--routers", "0"]) == 2
    assert "--routers: must be >= 1, got 0" in capsys.readouterr().err
    assert not (out / "ca.pem").exists()
    assert credentials_cli.main(["make", "--scenario", "plume-consensus", "--out", str(out),
                                 "--routers", "2"]) == 0
    assert "4 agents, 2 routers" in capsys.readouterr().out
    assert (out / "router.pem").is_file() and (out / "router-2.pem").is_file()
    assert not (out / "router-3.pem").exists()
