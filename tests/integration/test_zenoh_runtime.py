"""Our processes run zenoh on one runtime thread unless ZENOH_RUNTIME says otherwise.

Real zenoh in a real child process: the threads zenoh starts are named after its
runtimes (app-0, rx-0, tx-0, net-0, ...), read from /proc/self/task/*/comm after a
state has crossed a TCP link between two sessions.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from swarm.net.zenoh_transport import ONE_THREAD_RUNTIME, prefer_one_runtime_thread

pytestmark = pytest.mark.integration

_CHILD = r"""
import json, os, socket, threading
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
    for _ in range(100):
        sender.publish_state(state)
        if listener.latest_states(0.0, 10.0):
            heard = True
            break
        threading.Event().wait(0.05)
    names = sorted(open(f"/proc/self/task/{t}/comm").read().strip()
                   for t in os.listdir("/proc/self/task"))
print(json.dumps({"names": names, "heard": heard, "env": os.environ.get("ZENOH_RUNTIME")}))
"""


def _zenoh_threads(env_value: str | None) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "ZENOH_RUNTIME"}
    if env_value is not None:
        env["ZENOH_RUNTIME"] = env_value
    out = subprocess.run([sys.executable, "-c", _CHILD], env=env, capture_output=True,
                         text=True, timeout=60, check=True).stdout
    result = json.loads(out.strip().splitlines()[-1])
    result["zenoh"] = [n for n in result["names"]
                       if n.split("-")[0] in {"app", "rx", "tx", "net", "acc"}]
    return result


def test_a_session_runs_on_one_zenoh_thread_by_default_and_still_delivers():
    got = _zenoh_threads(None)
    assert got["heard"], "a state put on the one-thread runtime never came back"
    assert got["env"] == ONE_THREAD_RUNTIME
    # app-1.. are its blocking pool (tokio names them alike); no rx, tx, net or acc thread.
    assert {n.split("-")[0] for n in got["zenoh"]} == {"app"}, got["names"]


def test_a_users_zenoh_runtime_wins():
    got = _zenoh_threads("()")  # zenoh's own defaults: rx on two threads, tx, net, app
    assert got["heard"]
    assert got["env"] == "()"
    assert {"rx-0", "rx-1", "tx-0"} <= set(got["zenoh"]), got["names"]


def test_prefer_one_runtime_thread_keeps_a_value_already_set(monkeypatch):
    monkeypatch.setenv("ZENOH_RUNTIME", "(app: (worker_threads: 2))")
    assert prefer_one_runtime_thread() == "(app: (worker_threads: 2))"
    monkeypatch.delenv("ZENOH_RUNTIME")
    assert prefer_one_runtime_thread() == ONE_THREAD_RUNTIME
    assert os.environ["ZENOH_RUNTIME"] == ONE_THREAD_RUNTIME
