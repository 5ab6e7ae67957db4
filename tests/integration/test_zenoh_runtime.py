"""Our processes run zenoh on its lean runtime unless ZENOH_RUNTIME says otherwise.

Real zenoh in real child processes. The threads zenoh starts are named after its
runtimes (app-0, rx-0, tx-0, net-0, ...), read from /proc/self/task/*/comm after a
state has crossed a TCP link between two sessions. And a burst of express messages
(the plume server's readings, all at once) goes through a router process whole.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys

import pytest

from swarm.net.router import READY_PREFIX
from swarm.net.zenoh_transport import LEAN_RUNTIME, prefer_lean_runtime

# Every test but one starts python processes that open zenoh sessions.
pytestmark = [pytest.mark.integration, pytest.mark.system]

_THREADS = r"""
import json, os, socket, time
from swarm.net.messages import AgentState
from swarm.net.netconfig import NetworkConfig
from swarm.net.zenoh_transport import ZenohTransport

with socket.socket() as s:
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
endpoint = f"tcp/127.0.0.1:{port}"
heard = False
# Two sessions of one process over TCP: the state crosses a real link (rx, tx, net).
with ZenohTransport(NetworkConfig(mode="peer", listen=[endpoint])) as listener, \
        ZenohTransport(NetworkConfig(mode="client", connect=[endpoint])) as sender:
    listener.subscribe_states([2])
    state = AgentState(sender=2, agent_id=2, seq=0, stamp=0.0, position=[1.0, 2.0],
                       velocity=[0.0, 0.0], reference=[0.0, 0.0], tracking_error=[1.0, 2.0])
    deadline = time.monotonic() + 20.0
    while not heard and time.monotonic() < deadline:
        sender.publish_state(state)
        time.sleep(0.05)
        heard = bool(listener.latest_states(0.0, 10.0))
    names = sorted(open(f"/proc/self/task/{t}/comm").read().strip()
                   for t in os.listdir("/proc/self/task"))
print(json.dumps({"names": names, "heard": heard, "env": os.environ.get("ZENOH_RUNTIME")}))
"""

_ZENOH_RUNTIMES = {"app", "rx", "tx", "net", "acc"}


def _clean_env(zenoh_runtime: str | None) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "ZENOH_RUNTIME"}
    if zenoh_runtime is not None:
        env["ZENOH_RUNTIME"] = zenoh_runtime
    return env


def _zenoh_threads(zenoh_runtime: str | None) -> dict:
    out = subprocess.run([sys.executable, "-c", _THREADS], env=_clean_env(zenoh_runtime),
                         capture_output=True, text=True, timeout=90, check=True).stdout
    result = json.loads(out.strip().splitlines()[-1])
    result["runtimes"] = {n.split("-")[0] for n in result["names"]
                          if n.split("-")[0] in _ZENOH_RUNTIMES}
    return result


def test_a_session_runs_on_the_lean_runtime_by_default_and_still_delivers():
    got = _zenoh_threads(None)
    assert got["heard"], "a state put on the lean runtime never came back"
    assert got["env"] == LEAN_RUNTIME
    # app (and its blocking pool, app-1..) and tx; no rx, net or acc thread.
    assert got["runtimes"] == {"app", "tx"}, got["names"]


def test_a_users_zenoh_runtime_wins():
    got = _zenoh_threads("()")  # zenoh's own defaults
    assert got["heard"]
    assert got["env"] == "()"
    assert {"rx", "tx", "net"} <= got["runtimes"], got["names"]


def test_prefer_lean_runtime_keeps_a_value_already_set(monkeypatch):
    monkeypatch.setenv("ZENOH_RUNTIME", "(app: (worker_threads: 2))")
    assert prefer_lean_runtime() == "(app: (worker_threads: 2))"
    monkeypatch.delenv("ZENOH_RUNTIME")
    assert prefer_lean_runtime() == LEAN_RUNTIME
    assert os.environ["ZENOH_RUNTIME"] == LEAN_RUNTIME


_BURST = r"""
import sys, threading, time
import zenoh
from swarm.net.netconfig import NetworkConfig
from swarm.net.zenoh_transport import open_session, to_zenoh_config

role, endpoint, n, bursts = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
session = open_session(to_zenoh_config(NetworkConfig(mode="client", connect=[endpoint])),
                       "burst test")


def until_answered(key):
    # Put on key ("ping", or "done" after the bursts) until the subscriber answers (a put
    # right after a remote subscribe can be lost). Once it has, it has also received all
    # that this session put before (one link, in order).
    answered = threading.Event()
    listener = session.declare_subscriber(f"{key}-answer", lambda s: answered.set())
    deadline = time.monotonic() + 30.0
    while not answered.wait(0.1):
        if time.monotonic() > deadline:
            sys.exit(f"the subscriber never answered {key!r}")
        session.put(key, b"")
    listener.undeclare()


try:
    if role == "sub":
        got = [0]
        done = threading.Event()
        sub = session.declare_subscriber("burst/**", lambda s: got.__setitem__(0, got[0] + 1))
        ping = session.declare_subscriber("ping", lambda s: session.put("ping-answer", b""))
        last = session.declare_subscriber(
            "done", lambda s: (done.set(), session.put("done-answer", b"")))
        print("ready", flush=True)
        if not done.wait(60.0):
            sys.exit("the publisher never said it was done")
        print(got[0], flush=True)
        sys.stdin.read()  # answer each "done" until the test closes stdin: the pub has ended
    else:
        # As our transport puts: express, dropped rather than blocked under congestion.
        pubs = [session.declare_publisher(f"burst/{i}/sensor", express=True,
                                          congestion_control=zenoh.CongestionControl.DROP)
                for i in range(n)]
        deadline = time.monotonic() + 30.0
        while not all(pub.matching_status.matching for pub in pubs):
            if time.monotonic() > deadline:
                sys.exit("the publishers never matched the subscriber")
            time.sleep(0.01)
        until_answered("ping")
        for _ in range(bursts):
            for pub in pubs:
                pub.put(b"x" * 200)
            time.sleep(0.25)
        until_answered("done")  # the bursts have arrived, or were dropped
finally:
    session.close()
"""


def test_a_burst_of_express_messages_crosses_a_router_whole():
    """64 readings put back to back, 10 times, through a router process. On a runtime
    whose tx shared app's one thread, the router dropped most of each burst (76 of 640
    arrived). With tx on its own thread all 640 arrive on a quiet machine; under the
    load of a whole test run, zenoh drops express messages whatever its runtime (606 and
    448 of 640 seen in CI runs), so the bound is half: still four times the old
    runtime's count."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    endpoint = f"tcp/127.0.0.1:{port}"
    env = _clean_env(None) | {"RUST_LOG": "error"}
    router = subprocess.Popen([sys.executable, "-m", "swarm.app.router_cli", "--insecure",
                               "--listen", endpoint], stdout=subprocess.PIPE,
                              stderr=subprocess.DEVNULL, text=True, env=env,
                              start_new_session=True)
    sub = None
    try:
        assert router.stdout is not None
        for line in router.stdout:  # it says when it listens
            if line.startswith(READY_PREFIX):
                break
        else:
            pytest.fail("the router exited before it listened")
        sub = subprocess.Popen([sys.executable, "-c", _BURST, "sub", endpoint, "64", "10"],
                               stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
                               env=env)
        assert sub.stdout is not None
        assert sub.stdout.readline().strip() == "ready"
        subprocess.run([sys.executable, "-c", _BURST, "pub", endpoint, "64", "10"], env=env,
                       timeout=60, check=True)
        received = int(sub.communicate(timeout=60)[0].strip().splitlines()[-1])
        assert received >= 320, f"only {received} of 640 express messages arrived"
    finally:
        if sub is not None and sub.poll() is None:  # the pub failed: it waits on stdin
            sub.kill()
            sub.communicate(timeout=10)
        router.kill()
        router.wait(10)
        if router.stdout is not None:
            router.stdout.close()
