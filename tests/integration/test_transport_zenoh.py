"""ZenohTransport over a real zenoh router on 127.0.0.1, multicast scouting off.

Every transport test runs twice: against a router in this process (``run_router`` on
a thread; tier ``integration``) and against ``python -m swarm.app.router_cli`` started as a
real subprocess (tiers ``integration`` and ``system``), with two client sessions.
"""

from __future__ import annotations

import itertools
import json
import math
import os
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator

import pytest
import zenoh
from conftest import wait_until

from swarm.core.errors import LinkError, MessageError
from swarm.net.messages import AgentState, SensorReading, encode
from swarm.net.netconfig import NetworkConfig
from swarm.net.router import READY_PREFIX, run_router
from swarm.net.zenoh_transport import RECEIVE_STAMP, ZenohTransport, to_zenoh_config

pytestmark = pytest.mark.integration

DEADLINE_S = 5.0


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def make_state(agent_id: int = 2, seq: int = 0, **kw) -> AgentState:
    fields = dict(
        sender=agent_id,
        agent_id=agent_id,
        seq=seq,
        stamp=seq * 0.02,
        position=[float(seq), 1.0],
        velocity=[0.0, 0.5],
        reference=[0.0, 0.0],
        tracking_error=[float(seq), 1.0],
    )
    fields.update(kw)
    return AgentState(**fields)


def make_reading(agent_id: int, seq: int) -> SensorReading:
    return SensorReading(
        sender=0,
        seq=seq,
        stamp=seq * 0.5,
        agent_id=agent_id,
        concentration=0.02,
        detected=True,
        wind=[1.0, 0.0],
        sampled_at=[0.0, float(agent_id)],
    )


class RouterProcess:
    """``python -m swarm.app.router_cli`` in its own session, stdout read on a thread."""

    def __init__(self, port: int) -> None:
        self.endpoint = f"tcp/127.0.0.1:{port}"
        self.lines: queue.Queue[str] = queue.Queue()
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "swarm.app.router_cli", "--insecure", "--listen", self.endpoint],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            start_new_session=True,
            env=os.environ | {"RUST_LOG": "error"},
        )
        self.err_text = ""
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.put(line.rstrip("\n"))

    def wait_ready(self, timeout_s: float = 10.0) -> str:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                line = self.lines.get(timeout=0.1)
            except queue.Empty:
                if self.proc.poll() is not None:
                    break
                continue
            if line.startswith(READY_PREFIX):
                return line
        self.kill()
        raise AssertionError(f"router not ready; stderr: {self.err_text}")

    def stop(self, timeout_s: float = 10.0) -> int:
        """SIGINT, then the exit code."""
        self.proc.send_signal(signal.SIGINT)
        try:
            return self.proc.wait(timeout=timeout_s)
        finally:
            self.kill()

    def kill(self) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait()
        self._reader.join(timeout=2.0)
        if self.proc.stderr is not None and not self.proc.stderr.closed:
            self.err_text += self.proc.stderr.read()
        for stream in (self.proc.stdout, self.proc.stderr):
            if stream is not None and not stream.closed:
                stream.close()


@pytest.fixture(
    scope="module",
    params=[
        pytest.param("thread", id="router-thread"),
        pytest.param("process", id="router-process", marks=pytest.mark.system),
    ],
)
def router(request) -> Iterator[str]:
    """Endpoint of a running zenoh router."""
    port = free_port()
    if request.param == "thread":
        stop = threading.Event()
        ready = threading.Event()

        class _Ready:
            def write(self, text: str) -> None:
                if text.startswith(READY_PREFIX):
                    ready.set()

            def flush(self) -> None:
                pass

        endpoint = f"tcp/127.0.0.1:{port}"
        errors: list[Exception] = []

        def run() -> None:
            try:
                run_router([endpoint], stop, out=_Ready())
            except Exception as err:  # surfaced by the assertion below
                errors.append(err)
                ready.set()

        thread = threading.Thread(target=run, daemon=True)
        thread.start()
        assert ready.wait(10.0) and not errors, errors
        yield endpoint
        stop.set()
        thread.join(timeout=10.0)
        assert not thread.is_alive()
    else:
        proc = RouterProcess(port)
        line = proc.wait_ready()
        assert proc.endpoint in line
        yield proc.endpoint
        code = proc.stop()
        assert code == 0, proc.err_text


@pytest.fixture
def client_config(router) -> NetworkConfig:
    return NetworkConfig(mode="client", connect=[router])


@pytest.fixture
def pair(client_config) -> Iterator[tuple[ZenohTransport, ZenohTransport]]:
    with ZenohTransport(client_config) as a, ZenohTransport(client_config) as b:
        yield a, b


@pytest.fixture
def raw_session(client_config) -> Iterator[zenoh.Session]:
    with zenoh.open(to_zenoh_config(client_config)) as session:
        yield session


def publish_until_heard(
    publisher: ZenohTransport, listener: ZenohTransport, agent_id: int = 2
) -> int:
    """Put states with rising seq until the listener holds one; returns the next seq.

    A put right after a remote subscribe can be lost (docs/architecture.md, "Zenoh facts the
    code relies on").
    """
    assert publisher.wait_for_subscribers(publisher.keys.state(agent_id), DEADLINE_S)
    deadline = time.monotonic() + DEADLINE_S
    seq = 0
    while time.monotonic() < deadline:
        publisher.publish_state(make_state(agent_id, seq))
        seq += 1
        if wait_until(lambda: agent_id in listener.latest_states(0.0, math.inf), 0.05):
            return seq
    raise AssertionError(f"no state of agent {agent_id} arrived within {DEADLINE_S} s")


def test_state_reaches_the_subscriber_of_that_agent(pair):
    a, b = pair
    b.subscribe_states([2])
    seq = publish_until_heard(a, b)
    sent = make_state(2, seq, mode="cast", best_position=[3.0, 4.0], best_value=0.25)
    a.publish_state(sent)
    assert wait_until(lambda: b.latest_states(0.0, math.inf)[2].seq == seq, DEADLINE_S)
    assert b.latest_states(now=sent.stamp, staleness_s=0.5) == {2: sent}
    assert b.dropped == {}


def test_non_neighbour_does_not_receive(pair, client_config):
    a, b = pair
    with ZenohTransport(client_config) as c:
        c.subscribe_states([3])  # hears agent 3 only
        b.subscribe_states([2])  # control: proves agent 2's states were delivered
        seq = publish_until_heard(a, b)
        for s in range(seq, seq + 20):  # one at a time: a put that meets congestion is dropped
            a.publish_state(make_state(2, s))
            assert wait_until(lambda s=s: b.latest_states(0.0, math.inf)[2].seq == s, DEADLINE_S)
        assert c.latest_states(0.0, math.inf) == {}
        assert c.received == {} and c.dropped == {}


def test_sensor_reading_reaches_only_its_agent(pair):
    plume, agent = pair
    agent.subscribe_sensor(2)
    assert plume.wait_for_subscribers(plume.keys.sensor(2), DEADLINE_S)
    deadline = time.monotonic() + DEADLINE_S
    seq = 0
    while agent.latest_sensor() is None and time.monotonic() < deadline:
        plume.publish_sensor(make_reading(3, seq))  # another agent's reading: never heard
        plume.publish_sensor(make_reading(2, seq))
        seq += 1
        wait_until(lambda: agent.latest_sensor() is not None, 0.05)
    reading = agent.latest_sensor()
    assert reading is not None and reading.agent_id == 2
    assert agent.dropped == {}


def test_bad_puts_are_dropped_counted_and_the_next_valid_one_arrives(pair, raw_session):
    _, b = pair
    b.subscribe_states([2])
    key = b.keys.state(2)
    # Make sure the subscription is live before the bad puts (docs/architecture.md, "Zenoh
    # facts the code relies on": a put right after a remote subscribe can be lost).
    deadline = time.monotonic() + DEADLINE_S
    while 2 not in b.latest_states(0.0, math.inf) and time.monotonic() < deadline:
        raw_session.put(key, encode(make_state(2, 0)))
        wait_until(lambda: 2 in b.latest_states(0.0, math.inf), 0.05)
    assert 2 in b.latest_states(0.0, math.inf)
    good = encode(make_state(2, 1))
    bad = {
        "not_json": b"\x00\x01 definitely not json",
        "non_finite": good.replace(b'"stamp":0.02', b'"stamp":NaN'),
        "too_large": good + b" " * 10_000,
        "spoofed": encode(make_state(3, 1)),  # agent 3's state on agent 2's key
        "agent_id_mismatch": json.dumps(json.loads(good) | {"agent_id": 4}).encode(),
        "invalid": json.dumps(json.loads(good) | {"position": [1.0, "x"]}).encode(),
        "schema_version": json.dumps(json.loads(good) | {"schema_version": 2}).encode(),
    }
    for payload in bad.values():
        raw_session.put(key, payload)
    raw_session.put(key, encode(make_state(2, 2)))
    assert wait_until(lambda: b.latest_states(0.0, math.inf)[2].seq == 2, DEADLINE_S)
    assert b.dropped == {reason: 1 for reason in bad}
    assert b.latest_states(0.0, math.inf)[2] == make_state(2, 2)


def test_liveliness_member_appears_and_disappears_on_close(client_config, pair):
    _, watcher = pair
    agent = ZenohTransport(client_config)
    try:
        agent.declare_alive(2)
        agent.declare_alive_role("plume")
        assert wait_until(lambda: 2 in watcher.alive_members(), DEADLINE_S)
        assert wait_until(lambda: "plume" in watcher.alive_roles(), DEADLINE_S)
        with ZenohTransport(client_config) as late:  # history: sees the existing token
            assert wait_until(lambda: late.alive_members() == {2}, DEADLINE_S)
    finally:
        agent.close()
    assert wait_until(lambda: 2 not in watcher.alive_members(), 2.0)
    assert "plume" not in watcher.alive_roles()


def test_sample_queryable_roundtrip(pair):
    server, client = pair

    def concentrations(points):
        if any(abs(n) > 1e3 for n, _ in points):
            raise ValueError("point outside the plume domain")
        return [max(0.0, 1.0 - 0.1 * abs(n) - 0.1 * abs(e)) for n, e in points]

    server.serve_samples(concentrations, clock=lambda: 3.5)
    points = [[0.0, 0.0], [2.0, 1.0], [20.0, 0.0]]
    deadline = time.monotonic() + DEADLINE_S
    while True:  # the queryable's declaration takes a moment to reach the client
        try:
            values = client.query_samples(points, timeout_s=1.0)
            break
        except LinkError:
            if time.monotonic() > deadline:
                raise
    assert values == pytest.approx([1.0, 0.7, 0.0])
    with pytest.raises(MessageError, match="outside the plume domain"):
        client.query_samples([[1e4, 0.0]], timeout_s=1.0)
    assert server.dropped == {"handler_error": 1}


def test_state_latency(pair, capsys, request):
    a, b = pair
    b.subscribe_states([2])
    seq = publish_until_heard(a, b)
    arrived = threading.Event()
    sent_at: dict[int, float] = {}
    latency: list[float] = []

    def on_state(msg: AgentState) -> None:
        if msg.seq in sent_at:
            latency.append(time.perf_counter() - sent_at[msg.seq])
            arrived.set()

    b.subscribe(b.keys.state(2), AgentState, on_state)
    assert a.wait_for_subscribers(a.keys.state(2), DEADLINE_S)
    for s in range(seq, seq + 500):  # one in flight at a time: latency, not throughput
        arrived.clear()
        sent_at[s] = time.perf_counter()
        a.publish_state(make_state(2, s))
        arrived.wait(1.0)
    assert len(latency) >= 490, f"only {len(latency)} of 500 states arrived"
    latency.sort()
    p50 = latency[len(latency) // 2] * 1e6
    p99 = latency[int(len(latency) * 0.99)] * 1e6
    with capsys.disabled():
        print(
            f"\n[{request.node.callspec.id}] state latency, client -> router -> client, "
            f"decode+validate included: p50 {p50:.0f} us, p99 {p99:.0f} us (n={len(latency)})"
        )
    assert 0 < p50 < 50_000


def _delivery_bursts(times: list[float], gap_s: float = 0.005) -> int:
    """How many runs of callbacks, a new one wherever two came more than gap_s apart."""
    return 1 + sum(1 for a, b in itertools.pairwise(times) if b - a > gap_s) if times else 0


def test_a_batched_subscription_delivers_all_in_order_a_few_at_a_time(client_config):
    """40 states put 10 ms apart reach a batch_s=0.1 subscriber in order, from the one
    drain thread, in a few runs of callbacks, about one per 0.1 s of putting (a
    callback subscriber is called once per put); a callback that fails is counted and
    the next state still arrives; closing the transport stops the drain thread."""
    with ZenohTransport(client_config) as a, ZenohTransport(client_config) as b:
        got: list[tuple[int, str, float]] = []

        def on_state(msg: AgentState) -> None:
            got.append((msg.seq, threading.current_thread().name, time.monotonic()))
            if msg.seq == 7:
                raise RuntimeError("a recorder's bad moment")

        seen = _heard_by(a, b)
        b.subscribe(b.keys.all_states(), AgentState, on_state, batch_s=0.1)
        started = time.monotonic()
        _put_until_seen(a, seen, 40, gap_s=0.01)
        putting_s = time.monotonic() - started
        assert wait_until(lambda: len(got) == 40, DEADLINE_S), f"{len(got)} of 40"
        assert [seq for seq, _, _ in got] == list(range(40))
        assert {name for _, name, _ in got} == {"zenoh-drain"}
        assert _delivery_bursts([t for _, _, t in got]) <= putting_s / 0.1 + 3
        assert b.dropped == {"callback_error": 1}
    assert not any(t.name == "zenoh-drain" for t in threading.enumerate())


def _heard_by(a: ZenohTransport, b: ZenohTransport) -> list[int]:
    """A plain (callback) subscriber of b to agent 2's states, once a's puts reach it.

    A put right after a remote subscribe can be lost, even once a's publisher sees a
    matching subscriber: a puts warm-up states (seq 10_000 on) until b has heard the
    last one it put. Then b's session receives agent 2's states, and every subscription
    b declares afterwards (a ring too) gets all a puts from then on and none of the
    warm-up ones (a's puts arrive in order). Returns the list the subscriber appends
    each seq it hears to.
    """
    seen: list[int] = []
    b.subscribe(b.keys.state(2), AgentState, lambda m: seen.append(m.seq))
    assert a.wait_for_subscribers(a.keys.state(2), DEADLINE_S)
    deadline = time.monotonic() + DEADLINE_S
    for seq in itertools.count(10_000):
        a.publish_state(make_state(2, seq))
        if wait_until(lambda s=seq: bool(seen) and seen[-1] == s, 0.1):
            return seen
        assert time.monotonic() < deadline, f"b heard {seen} of a's warm-up states"
    raise AssertionError("unreachable")


def _put_until_seen(a: ZenohTransport, seen: list[int], n: int, gap_s: float = 0.0) -> None:
    """Put states 0..n-1 of agent 2, each once the subscriber of _heard_by (seen) has heard
    the one before, then gap_s more; return once it has heard all n: they have reached
    b's rings too. One at a time: a put that meets congestion is dropped, not queued
    (zenoh's default for puts), and back to back on a loaded machine 2 of 5 arrived."""
    for seq in range(n):
        a.publish_state(make_state(2, seq))
        assert wait_until(lambda s=seq: seen[-1] == s, DEADLINE_S), f"{seq} not in {seen}"
        if gap_s:
            time.sleep(gap_s)


def test_an_agents_subscriptions_start_no_thread_and_states_wait_until_read(client_config):
    """An agent's subscriptions (three neighbours' states and liveliness, two members
    watched, its sensor) start no thread; the states put wait in zenoh's rings until
    latest_states reads them, and are judged then, in order, on the reader's thread. Of
    their latencies, put -> accepted includes that wait and put -> arrived does not."""
    with ZenohTransport(client_config) as a, \
            ZenohTransport(client_config, watch_all_alive=False) as b:
        seen = _heard_by(a, b)  # a callback subscriber: its thread is counted before
        threads = threading.active_count()
        b.subscribe_states([2, 3, 4])
        b.watch_alive([5, 6])
        b.subscribe_sensor(2)
        assert threading.active_count() == threads
        judged: list[threading.Thread] = []
        b.sim_clock = lambda: judged.append(threading.current_thread()) or 10.0
        b.latency_clock = lambda: 1.0
        _put_until_seen(a, seen, 5)
        assert judged == []  # in b's ring, not yet admitted
        assert b.latest_states(0.0, math.inf)[2].seq == 4
        assert judged == [threading.current_thread()] * 5
        assert b.dropped == {}
        # 1.0 - stamp for stamps 0, 0.02 .. 0.08: mean 0.96, max 1.0
        assert b.state_latencies.count == 5
        assert b.state_latencies.mean == pytest.approx(0.96)
        assert b.state_latencies.max == pytest.approx(1.0)
        assert b.put_latencies.count == 5
        if RECEIVE_STAMP is not None:  # zenoh >= 1.10 stamps the arrival
            assert b.arrival_latencies.count == 5
            # arrived before accepted: the network's share is part of put -> accepted
            assert 0.0 <= b.arrival_latencies.max < b.put_latencies.max
        with ZenohTransport(client_config) as member:
            member.declare_alive(5)
            assert wait_until(lambda: b.alive_members() == {5}, DEADLINE_S)
        assert wait_until(lambda: b.alive_members() == set(), DEADLINE_S)


def test_a_restart_waiting_in_the_rings_with_the_new_states_is_taken_in_first(client_config):
    """A neighbour's token withdrawn and declared again, then its seq 0, all waiting in
    the reader's rings: the restart is taken in first, so seq 0 replaces the seq 29 held
    (not dropped as out of order; reset_after_s is a minute here)."""
    with ZenohTransport(client_config) as a, \
            ZenohTransport(client_config, reset_after_s=60.0) as b, \
            ZenohTransport(client_config) as watcher:
        a.declare_alive(2)
        seen = _heard_by(a, b)
        b.subscribe_states([2])
        _put_until_seen(a, seen, 30)
        assert b.latest_states(0.0, math.inf)[2].seq == 29
        a.withdraw_alive(2)
        assert wait_until(lambda: 2 not in watcher.alive_members(), DEADLINE_S)
        a.declare_alive(2)
        assert wait_until(lambda: 2 in watcher.alive_members(), DEADLINE_S)
        a.publish_state(make_state(2, 0))
        assert wait_until(lambda: seen[-1] == 0, DEADLINE_S)
        assert b.latest_states(0.0, math.inf) == {2: make_state(2, 0)}
        assert b.dropped == {}


def test_closing_a_batched_subscription_delivers_what_its_ring_holds(client_config):
    """States that reached the ring but not yet the drain (its period is 60 s here) are
    delivered when the subscription closes, and when the transport closes: not lost."""
    with ZenohTransport(client_config) as a, ZenohTransport(client_config) as b:
        seen = _heard_by(a, b)
        got: list[int] = []
        sub = b.subscribe(b.keys.all_states(), AgentState, lambda m: got.append(m.seq),
                          batch_s=60.0)
        at_close: list[int] = []
        b.subscribe(b.keys.all_states(), AgentState, lambda m: at_close.append(m.seq),
                    batch_s=60.0)
        _put_until_seen(a, seen, 5)
        assert got == [] and at_close == []  # the drain will not run for a minute
        sub.close()
        assert got == list(range(5))
        b.close()
        assert at_close == list(range(5))
        assert b.dropped == {}


def test_a_shorter_batch_period_takes_effect_at_once(client_config):
    """A batch_s=0.05 subscription declared after a batch_s=30 one gets its states
    within a second, not after the first one's 30 s period."""
    with ZenohTransport(client_config) as a, ZenohTransport(client_config) as b:
        seen = _heard_by(a, b)
        slow: list[int] = []
        fast: list[int] = []
        b.subscribe(b.keys.all_states(), AgentState, lambda m: slow.append(m.seq), batch_s=30.0)
        b.subscribe(b.keys.all_states(), AgentState, lambda m: fast.append(m.seq), batch_s=0.05)
        _put_until_seen(a, seen, 3)
        assert wait_until(lambda: fast == [0, 1, 2], 1.0), fast


def test_a_batched_subscription_closed_by_its_own_callback_stops_quietly(client_config):
    """A callback that closes its own subscription is not called again, and nothing is
    counted as an error."""
    with ZenohTransport(client_config) as a, ZenohTransport(client_config) as b:
        got: list[int] = []
        holder = {}

        def on_state(msg: AgentState) -> None:
            got.append(msg.seq)
            holder["sub"].close()

        seen = _heard_by(a, b)
        holder["sub"] = b.subscribe(b.keys.all_states(), AgentState, on_state, batch_s=0.05)
        _put_until_seen(a, seen, 5)
        time.sleep(0.3)  # several drain periods
        assert got == [0]
        assert b.dropped == {}


@pytest.mark.parametrize("batch_s", [0.0, -1.0, math.nan, math.inf])
def test_a_batch_period_that_is_not_a_positive_number_is_refused(pair, batch_s):
    _, b = pair
    with pytest.raises(ValueError, match="batch_s"):
        b.subscribe(b.keys.all_states(), AgentState, lambda m: None, batch_s=batch_s)
    assert not any(t.name == "zenoh-drain" for t in threading.enumerate())


_LEFT_OPEN = r"""
import sys
from swarm.net.messages import AgentState
from swarm.net.netconfig import NetworkConfig
from swarm.net.zenoh_transport import ZenohTransport

t = ZenohTransport(NetworkConfig(mode="client", connect=[sys.argv[1]]))
t.subscribe_states([2])
t.subscribe(t.keys.all_states(), AgentState, lambda m: None, batch_s=0.05)
print("open", flush=True)
"""


@pytest.mark.system
def test_a_script_that_never_closes_its_transport_still_exits(client_config):
    """A transport left open (callback subscribers, whose zenoh threads Python would
    wait for, and a batched one) is closed at exit: the script ends at once, rc 0. Before,
    it waited for ever."""
    started = time.monotonic()
    run = subprocess.run([sys.executable, "-c", _LEFT_OPEN, client_config.connect[0]],
                         capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stderr
    assert run.stdout.strip() == "open"
    assert time.monotonic() - started < 30.0


def test_open_fails_cleanly_without_a_router():
    with pytest.raises(LinkError, match="cannot open zenoh session"):
        ZenohTransport(NetworkConfig(mode="client", connect=[f"tcp/127.0.0.1:{free_port()}"]))


@pytest.mark.system
def test_router_process_cli():
    help_run = subprocess.run(
        [sys.executable, "-m", "swarm.app.router_cli", "--help"], capture_output=True, text=True
    )
    assert help_run.returncode == 0 and "--listen" in help_run.stdout
    for bad in (["--bogus"], ["--listen", "not-an-endpoint"]):
        run = subprocess.run(
            [sys.executable, "-m", "swarm.app.router_cli", *bad], capture_output=True, text=True
        )
        assert run.returncode == 2, run.stderr
    # Neither credentials nor an explicit --insecure: refused, naming the flag.
    bare = subprocess.run([sys.executable, "-m", "swarm.app.router_cli", "--listen",
                           f"tcp/127.0.0.1:{free_port()}"], capture_output=True, text=True)
    assert bare.returncode == 2 and "error: --credentials:" in bare.stderr, bare.stderr
    first = RouterProcess(free_port())
    try:
        first.wait_ready()
        busy = subprocess.run(
            [sys.executable, "-m", "swarm.app.router_cli", "--insecure", "--listen",
             first.endpoint],
            capture_output=True,
            text=True,
            timeout=30,
        )
        assert busy.returncode == 1 and "could not open" in busy.stderr
    finally:
        assert first.stop() == 0
