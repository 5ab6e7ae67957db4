"""Authenticated, authorised Zenoh: mutual TLS with the swarm's CA and the ACL of its graph.

Real router (``run_router`` with credentials, on a thread), real sessions over TLS.
The scenario is plume-consensus (the paper's graph: 3 hears 2; 1 and 4 hear 3).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator

import numpy as np
import pytest
from conftest import free_tcp_port, wait_until

from swarm.app.credentials_cli import make_swarm_credentials
from swarm.app.scenarios import load_scenario
from swarm.core.errors import ConfigError, LinkError
from swarm.net.acl import LAUNCHER, access_control, agent_name, in_neighbours
from swarm.net.credentials import make_credentials
from swarm.net.messages import AgentState
from swarm.net.netconfig import NetworkConfig
from swarm.net.router import READY_PREFIX, run_router
from swarm.net.zenoh_transport import ZenohTransport

pytestmark = pytest.mark.integration


class _Ready:
    def __init__(self) -> None:
        self.event = threading.Event()

    def write(self, text: str) -> None:
        if text.startswith(READY_PREFIX):
            self.event.set()

    def flush(self) -> None:
        pass


@pytest.fixture(scope="module")
def secure_router(tmp_path_factory) -> Iterator[tuple[str, object]]:
    """(endpoint, credentials dir) of a router with plume-consensus's credentials."""
    creds = make_swarm_credentials(load_scenario("plume-consensus"),
                                   tmp_path_factory.mktemp("creds") / "credentials")
    endpoint = f"tls/127.0.0.1:{free_tcp_port()}"
    stop, ready, errors = threading.Event(), _Ready(), []

    def run() -> None:
        try:
            run_router([endpoint], stop, credentials=creds, out=ready)
        except Exception as err:  # surfaced by the assertion below
            errors.append(err)
            ready.event.set()

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    assert ready.event.wait(15.0) and not errors, errors
    yield endpoint, creds
    stop.set()
    thread.join(timeout=10.0)


def _member(endpoint, creds, name, **kw) -> ZenohTransport:
    return ZenohTransport(NetworkConfig(connect=[endpoint], credentials=creds), identity=name,
                          **kw)


def _state(agent_id: int, seq: int, stamp: float, position=(1.0, 2.0)) -> AgentState:
    return AgentState(agent_id=agent_id, sender=agent_id, seq=seq, stamp=stamp,
                      position=list(position), velocity=[0.0, 0.0], reference=[0.0, 0.0],
                      tracking_error=[0.0, 0.0], jacobi_term=[0.0, 0.0],
                      eps=[0.0, 0.0], s=[0.0, 0.0], mode="idle")


def test_acl_of_the_graph_names_exactly_the_in_neighbours():
    sc = load_scenario("plume-consensus")
    adjacency = np.array(sc.graph.adjacency, float)
    acl = access_control("swarm", adjacency)
    rules = {r["id"]: r for r in acl["rules"]}
    for i in range(1, sc.n_agents + 1):
        subscribes = rules[f"{agent_name(i)} subscribes"]["key_exprs"]
        heard = sorted(k for k in subscribes if k.endswith("/state"))
        assert heard == sorted(f"swarm/agent/{j}/state" for j in in_neighbours(adjacency, i))
        assert rules[f"{agent_name(i)} publishes"]["key_exprs"] == [f"swarm/agent/{i}/state"]
    assert acl["default_permission"] == "deny"
    assert in_neighbours(adjacency, 3) == [2] and in_neighbours(adjacency, 2) == []


def test_sessions_without_the_swarms_certificate_cannot_open(secure_router, tmp_path):
    endpoint, creds = secure_router
    port = endpoint.rsplit(":", 1)[1]
    # Plain TCP to the TLS port, and TLS without a client certificate: refused.
    with pytest.raises(LinkError):
        ZenohTransport(NetworkConfig(mode="client", connect=[f"tcp/127.0.0.1:{port}"]))
    # A certificate of another CA with a member's name: refused by mutual TLS.
    other = tmp_path / "other"
    make_credentials(other, [1, 2, 3, 4], access_control("swarm", np.zeros((4, 4))))
    with pytest.raises(LinkError):
        _member(endpoint, other, agent_name(3))
    # The swarm's own certificate opens (the control for the two refusals).
    with _member(endpoint, creds, agent_name(3), watch_all_alive=False):
        pass


def test_credentials_need_tls_endpoints_and_a_private_key(secure_router, tmp_path):
    _, creds = secure_router
    with pytest.raises(Exception, match="connect: 'tcp/127.0.0.1:1' is not a tls/ endpoint"):
        NetworkConfig(connect=["tcp/127.0.0.1:1"], credentials=creds)
    with pytest.raises(ConfigError, match="no-such.pem not found"):
        _member("tls/127.0.0.1:1", creds, "no-such")


def test_an_agent_cannot_write_anothers_state_nor_read_a_non_neighbour(secure_router):
    endpoint, creds = secure_router
    seen: list[tuple[int, float]] = []
    with (_member(endpoint, creds, LAUNCHER) as recorder,
          _member(endpoint, creds, agent_name(1), watch_all_alive=False) as a1,
          _member(endpoint, creds, agent_name(2), watch_all_alive=False) as a2,
          _member(endpoint, creds, agent_name(3), watch_all_alive=False) as a3):
        recorder.subscribe(recorder.keys.all_states(), AgentState,
                           lambda m: seen.append((m.agent_id, m.position[0])), maxlen=1)
        a1.subscribe_states([3, 2])  # 3 is its in-neighbour, 2 is not

        def genuine_heard() -> bool:
            got = a1.latest_states(now=10.0, staleness_s=100.0)
            return (3, 3.0) in seen and (2, 2.0) in seen and 3 in got

        # Rounds until the genuine states have reached the recorder and agent 1 (a put
        # right after a remote subscribe can be lost), at least 20 of them.
        deadline = time.monotonic() + 10.0
        for k in range(1000):
            a3.publish_state(_state(3, k + 1, 0.01 * k, (3.0, 0.0)))
            a2.publish_state(_state(2, k + 1, 0.01 * k, (2.0, 0.0)))
            # Agent 2 forges agent 3's state (matching sender id): the router denies it.
            a2._raw_put(a2.keys.state(3), _encode(_state(3, 10**12, 0.01 * k, (-99.0, 0.0))))
            if k >= 20 and genuine_heard():
                break
            assert time.monotonic() < deadline, f"the recorder heard {set(seen)}"
            time.sleep(0.02)
        # A last genuine state of agent 2, put after every forgery on the same session
        # (again until heard: a put that meets congestion is dropped): once the recorder
        # has it, any forgery the router let through has arrived too.
        deadline = time.monotonic() + 5.0
        while not wait_until(lambda: (2, 2.5) in seen, 0.1):
            assert time.monotonic() < deadline, "agent 2's last state never arrived"
            a2.publish_state(_state(2, 5000, 0.01 * k, (2.5, 0.0)))
        assert not any(x == -99.0 for _, x in seen), "the forged state reached the recorder"
        heard = a1.latest_states(now=10.0, staleness_s=100.0)
        assert set(heard) == {3} and heard[3].position[0] == 3.0, heard


def _encode(msg) -> bytes:
    from swarm.net.messages import encode

    return encode(msg)
