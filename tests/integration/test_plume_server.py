"""The plume server as a real process: ``python -m swarm.app.router_cli`` plus ``python -m
plume_server`` (both started with ``start_new_session=True`` and stopped with SIGINT),
and a client ``ZenohTransport`` on 127.0.0.1 with multicast scouting off playing two
fake agents: agent 1 on the plume centreline downwind of the source, agent 2 upwind.

The plume-consensus source is at [0, 0] and the wind blows toward +north, so [10, 0]
is 10 m downwind and [-30, 0] is 30 m upwind. The server is given the epoch, so the
fake agents stamp their states on the same sim clock.
"""

from __future__ import annotations

import io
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
from conftest import wait_until

from plume_server.server import READY_PREFIX, PlumeServerConfig, main, run
from swarm.app.processes import wait_for_router
from swarm.app.scenarios import load_scenario
from swarm.core.errors import LinkError, SwarmError
from swarm.net.messages import AgentState, PlumeTruth, SensorReading
from swarm.net.netconfig import NetworkConfig
from swarm.net.zenoh_transport import ZenohTransport

pytestmark = [pytest.mark.integration, pytest.mark.system]

SCENARIO = load_scenario("plume-consensus")
SENSING_HZ = SCENARIO.rates.sensing_hz
DOWNWIND = [10.0, 0.0]
UPWIND = [-30.0, 0.0]
DEADLINE_S = 10.0


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Process:
    """A subprocess in its own session; stdout and stderr read on threads."""

    def __init__(self, args: list[str]) -> None:
        self.lines: queue.Queue[str] = queue.Queue()
        self.stderr: list[str] = []
        self.proc = subprocess.Popen(
            [sys.executable, *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            start_new_session=True,
            env=os.environ | {"RUST_LOG": "error"},
        )
        self._threads = [
            threading.Thread(target=self._read_out, daemon=True),
            threading.Thread(target=self._read_err, daemon=True),
        ]
        for t in self._threads:
            t.start()

    def _read_out(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.put(line.rstrip("\n"))

    def _read_err(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            self.stderr.append(line.rstrip("\n"))

    def wait_line(self, prefix: str, timeout_s: float = 15.0) -> str:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                line = self.lines.get(timeout=0.1)
            except queue.Empty:
                if self.proc.poll() is not None:
                    break
                continue
            if line.startswith(prefix):
                return line
        self.kill()
        raise AssertionError(f"no line {prefix!r}; stderr: {self.stderr}")

    def interrupt(self, timeout_s: float = 10.0) -> int:
        """SIGINT, then the exit code (SIGKILL to the group if it does not stop)."""
        self.proc.send_signal(signal.SIGINT)
        try:
            return self.proc.wait(timeout=timeout_s)
        finally:
            self.kill()

    def group_alive(self) -> bool:
        try:
            os.killpg(self.proc.pid, 0)
        except ProcessLookupError:
            return False
        return True

    def kill(self) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait()
        for t in self._threads:
            t.join(timeout=2.0)
        for stream in (self.proc.stdout, self.proc.stderr):
            if stream is not None and not stream.closed:
                stream.close()


class FakeAgents:
    """Publishes AgentStates for fixed positions at 10 Hz wall, stamped on the sim clock."""

    def __init__(self, tr: ZenohTransport, epoch: float, positions: dict[int, list[float]]):
        self.tr, self.epoch, self.positions = tr, epoch, positions
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        for seq in range(1_000_000):
            stamp = time.time() - self.epoch
            for agent_id, pos in self.positions.items():
                self.tr.publish_state(
                    AgentState(
                        sender=agent_id,
                        agent_id=agent_id,
                        seq=seq,
                        stamp=stamp,
                        position=pos,
                        velocity=[0.0, 0.0],
                        reference=pos,
                        tracking_error=[0.0, 0.0],
                    )
                )
            if self.stop.wait(0.1):
                return


class Collector:
    """Thread-safe list of the messages a subscription callback delivers."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._items: list = []
        self.arrivals: list[float] = []  # time.monotonic()

    def __call__(self, msg) -> None:
        with self._lock:
            self._items.append(msg)
            self.arrivals.append(time.monotonic())

    def wall_rate(self) -> float:
        """Messages per wall second between the first and the last arrival."""
        with self._lock:
            return (len(self.arrivals) - 1) / (self.arrivals[-1] - self.arrivals[0])

    @property
    def items(self) -> list:
        with self._lock:
            return list(self._items)


@pytest.fixture(scope="module")
def router(tmp_path_factory) -> Iterator[str]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = Process(["-m", "swarm.app.router_cli", "--insecure", "--listen", endpoint])
    no_log = tmp_path_factory.mktemp("router") / "none.log"  # its output is on pipes
    try:
        # Ready when a client session opens (not when it prints its ready line).
        try:
            wait_for_router(endpoint, 15.0, proc.proc, no_log)
        except SwarmError as err:
            raise AssertionError(f"{err}; router stderr: {proc.stderr}") from None
        yield endpoint
    finally:
        assert proc.interrupt() == 0


def client(endpoint: str) -> ZenohTransport:
    return ZenohTransport(NetworkConfig(mode="client", connect=[endpoint]))


def test_plume_server_process(router: str) -> None:
    epoch = time.time()
    server = Process(
        [
            "-m",
            "plume_server",
            "--scenario",
            "plume-consensus",
            "--connect",
            router,
            "--mode",
            "client",
            "--epoch",
            repr(epoch),
            "--truth-hz",
            "2",
        ]
    )
    try:
        ready = server.wait_line(READY_PREFIX)
        assert "scenario plume-consensus" in ready and "swarm swarm" in ready
        with client(router) as tr:
            readings = {1: Collector(), 2: Collector()}
            for agent_id, sink in readings.items():
                tr.subscribe(tr.keys.sensor(agent_id), SensorReading, sink)
            truths = Collector()
            tr.subscribe(tr.keys.truth(), PlumeTruth, truths)
            assert wait_until(lambda: "plume" in tr.alive_roles(), DEADLINE_S)

            agents = FakeAgents(tr, epoch, {1: DOWNWIND, 2: UPWIND})
            agents.thread.start()
            try:
                _check_readings(readings)
                _check_truth(truths)
                _check_samples(tr)
                _check_malformed_dropped(tr, readings[1])
            finally:
                agents.stop.set()
                agents.thread.join(timeout=5.0)

            code = server.interrupt()
            assert code == 0, server.stderr
            assert not server.group_alive()
            assert wait_until(lambda: "plume" not in tr.alive_roles(), DEADLINE_S)
        assert any("dropped (not_json)" in line for line in server.stderr), server.stderr
    finally:
        server.kill()


def _check_readings(readings: dict[int, Collector]) -> None:
    # Meander can swing the plume off a point 10 m downwind for a few seconds; in
    # simulation (40 seeds) a detection came within 5 s in 95 % of runs, 15 s in all.
    assert wait_until(lambda: any(r.detected for r in readings[1].items), 15.0), [
        (r.stamp, r.concentration) for r in readings[1].items
    ]
    assert wait_until(
        lambda: len(readings[1].items) >= 8 and len(readings[2].items) >= 8, DEADLINE_S
    )
    for agent_id, pos in ((1, DOWNWIND), (2, UPWIND)):
        items = readings[agent_id].items
        assert all(r.agent_id == agent_id and r.sender == 0 for r in items)
        assert all(r.sampled_at == pos for r in items)
        stamps = [r.stamp for r in items]
        assert stamps == sorted(stamps)
        gaps = sorted(b - a for a, b in zip(stamps, stamps[1:], strict=False))
        median = gaps[len(gaps) // 2]
        assert median == pytest.approx(1.0 / SENSING_HZ, rel=0.05)
        assert readings[agent_id].wall_rate() == pytest.approx(SENSING_HZ, rel=0.25)
        seqs = [r.seq for r in items]
        assert seqs == sorted(set(seqs))
        # Measured wind: about 1 m/s toward north, with gusts and anemometer noise.
        assert all(0.3 < r.wind[0] < 1.7 and abs(r.wind[1]) < 0.7 for r in items)
    assert not any(r.detected for r in readings[2].items)
    assert all(r.concentration < SCENARIO.sensor.threshold for r in readings[2].items)


def _check_truth(truths: Collector) -> None:
    assert wait_until(lambda: len(truths.items) >= 2, DEADLINE_S)
    first = truths.items[0]
    assert first.source == [0.0, 0.0]
    assert 100 < len(first.filaments) <= 2000
    # Filaments are carried north by the wind: most of them lie downwind.
    assert sum(f[0] > 0 for f in first.filaments) > 0.9 * len(first.filaments)
    assert 0.5 < first.wind[0] < 1.5
    assert truths.items[1].seq > first.seq and truths.items[1].stamp > first.stamp


def _check_samples(tr: ZenohTransport) -> None:
    centre = [[2.0, 0.0], [5.0, 0.0], [10.0, 0.0]]
    crosswind = [[2.0, 30.0], [5.0, 30.0], [10.0, 30.0]]
    values = tr.query_samples(centre + crosswind, timeout_s=5.0)
    assert len(values) == 6 and all(v >= 0.0 for v in values)
    assert max(values[:3]) > SCENARIO.sensor.threshold
    assert max(values[:3]) > 100.0 * max(values[3:]) + 1e-12
    assert tr.query_samples([UPWIND], timeout_s=5.0) == [pytest.approx(0.0, abs=1e-9)]


def _check_malformed_dropped(tr: ZenohTransport, downwind: Collector) -> None:
    for payload in (b"{not json", b'{"schema_version": 1, "sender": 3}'):
        tr.session.put(tr.keys.state(3), payload)
    before = len(downwind.items)
    assert wait_until(lambda: len(downwind.items) >= before + 4, DEADLINE_S), (
        "server stopped publishing"
    )


def test_waits_before_epoch_then_stops(router: str) -> None:
    """Epoch in the future: liveliness only, no queryable; stop_event -> run returns 0."""
    out = io.StringIO()
    stop = threading.Event()
    config = PlumeServerConfig(
        network=NetworkConfig(mode="client", connect=[router], swarm="early"),
        epoch=time.time() + 60.0,
    )
    result: list[int] = []
    thread = threading.Thread(target=lambda: result.append(run(config, stop, out=out)))
    thread.start()
    try:
        with ZenohTransport(NetworkConfig(mode="client", connect=[router], swarm="early")) as tr:
            truths = Collector()
            tr.subscribe(tr.keys.truth(), PlumeTruth, truths)
            assert wait_until(lambda: "plume" in tr.alive_roles(), DEADLINE_S)
            # The token can be seen before the ready line is written: wait for both.
            assert wait_until(
                lambda: out.getvalue().startswith(f"{READY_PREFIX} (scenario plume-consensus"),
                DEADLINE_S)
            with pytest.raises(LinkError):
                tr.query_samples([[5.0, 0.0]], timeout_s=0.5)
            assert truths.items == []
            stop.set()
            thread.join(timeout=10.0)
            assert result == [0]
            assert wait_until(lambda: "plume" not in tr.alive_roles(), DEADLINE_S)
    finally:
        stop.set()
        thread.join(timeout=10.0)


def test_joins_a_launch_late(router: str) -> None:
    """Epoch long past: the plume is renewed, not stepped through hours of sim time."""
    stop = threading.Event()
    config = PlumeServerConfig(
        network=NetworkConfig(mode="client", connect=[router], swarm="late"),
        epoch=time.time() - 10_000.0,
        truth_hz=4.0,
    )
    thread = threading.Thread(target=run, args=(config, stop), kwargs={"out": io.StringIO()})
    with ZenohTransport(NetworkConfig(mode="client", connect=[router], swarm="late")) as tr:
        truths = Collector()
        tr.subscribe(tr.keys.truth(), PlumeTruth, truths)
        thread.start()
        try:
            assert wait_until(lambda: len(truths.items) >= 1, DEADLINE_S)
            assert truths.items[0].stamp == pytest.approx(10_000.0, abs=5.0)
            # A renewed plume is a grown one: max_age_s of filaments at the release rate.
            assert len(truths.items[0].filaments) > 1000
            assert max(tr.query_samples([[2.0, 0.0], [5.0, 0.0]], timeout_s=5.0)) > 0.003
        finally:
            stop.set()
            thread.join(timeout=10.0)
    assert not thread.is_alive()


def test_cli_errors(capsys: pytest.CaptureFixture[str]) -> None:
    """Bad arguments and bad scenarios: one line on stderr, exit 2; no session: exit 1."""
    cases = [
        ["--scenario", "no-such-scenario"],
        ["--time-scale", "0"],
        ["--epoch", "nan"],
        ["--connect", "not-an-endpoint"],
        ["--max-filaments", "9999"],
        ["--bogus"],
    ]
    for argv in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "error" in err[0], (argv, err)
    dead = f"tcp/127.0.0.1:{free_port()}"
    assert main(["--mode", "client", "--connect", dead, "--log-level", "ERROR"]) == 1
    err = capsys.readouterr().err
    assert "cannot open zenoh session" in err
    assert main(["--help"]) == 0
    assert "--truth-hz" in capsys.readouterr().out
