"""Redundant routers: a mesh of two, mutual TLS and one ACL, through the loss of either.

The routers are the plan's own (``LaunchPlan.router_members``: the commands `swarm launch
--routers 2` starts), run by the launcher's ``ProcessGroup`` and restarted by its
``Supervisor``. Members are real sessions over TLS, each given both endpoints. A
viewer on the surviving router measures the gap in one agent's 50 Hz states while
the router its publisher is connected to is killed with -9 (then frozen with SIGSTOP);
each killed router (the first, then the second, the end that opens their link) is
restarted by the supervisor and rejoins the mesh. Then a whole `swarm launch
--routers 2` flies through the kill -9 of a router.

The scenario's graph is plume-consensus's: 3 hears 2; 1 and 4 hear 3; 2 hears no one.
"""

from __future__ import annotations

import itertools
import json
import os
import signal
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from conftest import free_tcp_port, pids_matching, wait_until

from swarm.app.launcher import LaunchOptions, free_udp_base, launch, plan_launch
from swarm.app.processes import ProcessGroup, Supervisor, wait_for_router
from swarm.app.scenarios import load_scenario
from swarm.net.acl import VIEWER, agent_name
from swarm.net.messages import AgentState
from swarm.net.netconfig import NetworkConfig
from swarm.net.router import READY_PREFIX
from swarm.net.zenoh_transport import ZenohTransport

pytestmark = [pytest.mark.integration, pytest.mark.system, pytest.mark.timeout(240)]

RATE_HZ = 50.0
MAX_GAP_S = 1.0  # the bound for a router kill, at a viewer on the surviving router


def _state(agent_id: int, seq: int) -> AgentState:
    return AgentState(agent_id=agent_id, sender=agent_id, seq=seq, stamp=0.02 * seq,
                      position=[float(agent_id), 0.0], velocity=[0.0, 0.0],
                      reference=[0.0, 0.0], tracking_error=[0.0, 0.0],
                      jacobi_term=[0.0, 0.0], eps=[0.0, 0.0], s=[0.0, 0.0], mode="idle")


def _member(endpoints: list[str], creds: Path, name: str, **kw) -> ZenohTransport:
    return ZenohTransport(NetworkConfig(connect=endpoints, credentials=creds), identity=name,
                          **kw)


class _Arrivals:
    """Monotonic arrival times of one agent's states at one session."""

    def __init__(self, tr: ZenohTransport) -> None:
        self.times: list[float] = []
        tr.subscribe(tr.keys.all_states(), AgentState,
                     lambda m: self.times.append(time.monotonic()), maxlen=1)

    def largest_gap_since(self, t0: float) -> float:
        """Largest interval between arrivals from the last one before t0 to now, now
        included (a stream that has not come back counts in full)."""
        before = [x for x in self.times if x <= t0][-1:]
        assert before, "no states before the fault"
        series = [*before, *(x for x in self.times if x > t0), time.monotonic()]
        return max(b - a for a, b in itertools.pairwise(series))


class _Publisher:
    """Agent agent_id's states at RATE_HZ from a thread of its own (as its loop would)."""

    def __init__(self, tr: ZenohTransport, agent_id: int) -> None:
        self.stop = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(tr, agent_id), daemon=True)
        self._thread.start()

    def _run(self, tr: ZenohTransport, agent_id: int) -> None:
        for seq in itertools.count(1):
            if self.stop.wait(1.0 / RATE_HZ):
                return
            tr.publish_state(_state(agent_id, seq))

    def close(self) -> None:
        self.stop.set()
        self._thread.join(timeout=5.0)


@pytest.fixture
def mesh(tmp_path) -> Iterator[tuple[ProcessGroup, Supervisor, list[str], Path]]:
    """Two meshed routers of a secure plan of plume-consensus, supervised; (group,
    supervisor, endpoints, credentials)."""
    from swarm.app.credentials_cli import make_swarm_credentials

    sc = load_scenario("plume-consensus")
    creds = make_swarm_credentials(sc, tmp_path / "credentials", routers=2)
    opts = LaunchOptions(scenario="plume-consensus", routers=2)
    plan = plan_launch(opts, sc, tmp_path, router_port=free_tcp_port(), port_base=31000,
                       credentials=creds, mesh_ports=[free_tcp_port()])
    (tmp_path / "logs").mkdir()
    group = ProcessGroup(plan.logs)
    routers = plan.router_members()
    assert [r.name for r in routers] == ["router", "router2"]
    for r in routers:
        group.start(r.name, list(r.args))
    try:
        for r, ep in zip(routers, plan.endpoints, strict=True):
            wait_for_router(ep, 20.0, group.procs[r.name], plan.logs / f"{r.name}.log", creds)
        yield group, Supervisor(group, backoff_s=0.5), plan.endpoints, creds
    finally:
        group.stop(list(group.procs))


def _supervise(supervisor: Supervisor, until) -> bool:
    """Run the supervisor's checks (as the launcher's loop does) until until() holds."""
    def checked() -> bool:
        supervisor.check(0.0)
        return until()

    return wait_until(checked, 30.0, step_s=0.05)


def _kill(group: ProcessGroup, name: str, sig: signal.Signals = signal.SIGKILL) -> float:
    os.kill(group.procs[name].pid, sig)
    return time.monotonic()


def test_states_cross_the_mesh_through_a_kill9_and_a_freeze_of_either_router(mesh):
    group, supervisor, (ep1, ep2), creds = mesh
    # Agent 3 starts on router 1 (its first endpoint); the viewer and agent 1 (who hears
    # 3) are on router 2 only; agent 2, who hears no one, is on router 2 and tries anyway.
    with (_member([ep1, ep2], creds, agent_name(3), watch_all_alive=False) as a3,
          _member([ep2], creds, VIEWER, watch_all_alive=False) as viewer,
          _member([ep2], creds, agent_name(1), watch_all_alive=False) as a1,
          _member([ep2], creds, agent_name(2), watch_all_alive=False) as a2):
        at_viewer = _Arrivals(viewer)
        a1.subscribe_states([3])
        a2.subscribe_states([3])
        publisher = _Publisher(a3, 3)
        try:
            assert wait_until(lambda: len(at_viewer.times) > 50, 15.0), (
                "agent 3's states on router 1 never reached the viewer on router 2")
            # The ACL lets an in-neighbour's states through from the other router.
            assert wait_until(lambda: set(a1.latest_states(now=10.0, staleness_s=1e9))
                              == {3}, 5.0)

            # kill -9 of router 1: agent 3 turns to router 2; the supervisor restarts it.
            t_kill = _kill(group, "router")
            assert _supervise(supervisor, lambda: group.procs["router"].poll() is None
                              and len(supervisor.deaths) == 1 and
                              supervisor.deaths[0]["restarted_at_s"] is not None), (
                supervisor.deaths)
            wait_for_router(ep1, 20.0, group.procs["router"], None, creds)
            assert wait_until(lambda: at_viewer.times[-1] > time.monotonic() - 0.2, 5.0)
            kill_gap = at_viewer.largest_gap_since(t_kill)
            # The restarted router rejoined: a session on it hears agent 3, now on router 2.
            with _member([ep1], creds, VIEWER, watch_all_alive=False) as back:
                at_back = _Arrivals(back)
                assert wait_until(lambda: len(at_back.times) > 20, 10.0), (
                    "the restarted router 1 never relayed router 2's states")

                # Router 2 (agent 3's now) frozen: its sockets stay open, so agent 3
                # drops it only after the mesh's lease, then turns to router 1.
                t_stop = _kill(group, "router2", signal.SIGSTOP)
                try:
                    assert wait_until(lambda: at_back.times[-1] > t_stop + 1.0, 10.0), (
                        "agent 3's states never reached router 1 after router 2 froze")
                finally:
                    os.kill(group.procs["router2"].pid, signal.SIGCONT)
                stop_gap = at_back.largest_gap_since(t_stop)
                # kill -9 of router 2, the end that opens the mesh's link: restarted, it
                # opens it again, and a session on it hears agent 3 (on router 1 now).
                _kill(group, "router2")
                assert _supervise(supervisor, lambda: len(supervisor.deaths) == 2 and
                                  supervisor.deaths[1]["restarted_at_s"] is not None), (
                    supervisor.deaths)
                wait_for_router(ep2, 20.0, group.procs["router2"], None, creds)
                with _member([ep2], creds, VIEWER, watch_all_alive=False) as again:
                    at_again = _Arrivals(again)
                    assert wait_until(lambda: len(at_again.times) > 20, 10.0), (
                        "the restarted router 2 never relayed router 1's states")
                assert at_back.largest_gap_since(t_stop + 1.0) <= MAX_GAP_S
        finally:
            publisher.close()
        # The graph held on both routers all along: agent 2, who hears no one, had
        # none of agent 3's states, wherever agent 3 was connected.
        assert a2.latest_states(now=10.0, staleness_s=1e9) == {}
    print(f"largest gap of 50 Hz states: kill -9 of their router {kill_gap * 1000:.0f} ms "
          f"(viewer on the other), SIGSTOP of it {stop_gap * 1000:.0f} ms")
    assert kill_gap <= MAX_GAP_S, kill_gap
    # zenoh's own lease (10 s) and open timeout (10 s) would leave it 10-20 s.
    assert stop_gap <= 2.0, stop_gap
    assert [d["process"] for d in supervisor.deaths] == ["router", "router2"], (
        supervisor.deaths)


def test_a_launch_with_two_routers_flies_through_the_kill9_of_one(tmp_path):
    """`swarm launch --routers 2` (secure), kill -9 of the first router mid-flight: every
    agent's states reach a viewer on the second with no gap over 1 s, no member dies or
    restarts, and the killed router is restarted and rejoins the mesh."""
    out = tmp_path / "run"
    port, base = free_tcp_port(), free_udp_base(4)
    result: dict = {}
    stop = threading.Event()

    def run() -> None:
        try:
            result["summary"] = launch("scale-consensus", out, time_scale=2.0, duration_s=24.0,
                                       agents=4, routers=2, router_port=port, port_base=base,
                                       stop_event=stop, progress_every_s=60.0)
        except Exception as err:  # surfaced below
            result["error"] = err

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    try:
        _kill_a_router_mid_flight(out, port, result, thread)
    finally:  # a failed check must not leave the launch's processes behind
        stop.set()
        thread.join(timeout=120.0)


def _kill_a_router_mid_flight(out: Path, port: int, result: dict, thread) -> None:
    assert wait_until(lambda: (out / "launch.json").exists(), 60.0), result
    join = json.loads((out / "launch.json").read_text())
    ep1, ep2 = join["endpoints"]
    assert ep1 == f"tls/127.0.0.1:{port}" and join["endpoint"] == ep1
    creds = out / "credentials"
    arrivals: dict[int, list[float]] = {i: [] for i in range(1, 5)}
    viewer = _member([ep2], creds, VIEWER, watch_all_alive=False)
    viewer.subscribe(viewer.keys.all_states(), AgentState,
                     lambda m: arrivals[m.agent_id].append(time.monotonic()), maxlen=1)
    try:
        epoch = join["epoch"]
        assert wait_until(lambda: time.time() > epoch + 2.0 and
                          all(v and v[-1] > time.monotonic() - 0.2 for v in arrivals.values()),
                          90.0), {i: len(v) for i, v in arrivals.items()}
        router = pids_matching("-m swarm router", f"--listen {ep1}")
        assert len(router) == 1, router
        os.kill(router[0], signal.SIGKILL)
        t_kill = time.monotonic()
        # Restarted by the launcher's supervisor (1 s back-off; its log is appended), and
        # back in the mesh: a session on it hears every agent (all on router 2 by now).
        # The session opens 1.5 s after the restarted router listens, once router 2 has
        # opened their link again (it retries every 0.5 s at most). Opened at once, ~0.1
        # s before that link, it heard nothing for 15 s in 2 runs of 5 on a host loaded
        # to 9 (the restart took 8.6 s); not reproduced since in 25 restarts, the
        # session opened as soon as the router listened: an open question, not covered.
        log = out / "logs" / "router.log"
        assert wait_until(lambda: log.read_text().count(READY_PREFIX) == 2, 30.0), (
            log.read_text()[-1500:])
        time.sleep(1.5)
        back: dict[int, int] = {}
        with _member([ep1], creds, VIEWER, watch_all_alive=False) as tr:
            tr.subscribe(tr.keys.all_states(), AgentState,
                         lambda m: back.__setitem__(m.agent_id, back.get(m.agent_id, 0) + 1),
                         maxlen=1)
            assert wait_until(lambda: len(back) == 4 and min(back.values()) > 10, 15.0), back
        t_end = time.monotonic()
    finally:
        viewer.close()
    thread.join(timeout=120.0)
    assert "error" not in result, result.get("error")
    summary = result["summary"]
    gaps = {}
    for i, times in arrivals.items():
        around = [t for t in times if t_kill - 1.0 <= t <= t_end]
        assert around and around[0] < t_kill and around[-1] > t_kill + 2.0, (i, len(around))
        gaps[i] = max(b - a for a, b in itertools.pairwise(around))
    print(f"largest gap of each agent's states at the viewer on router 2 after the kill "
          f"-9 of router 1: { {i: round(g, 3) for i, g in gaps.items()} } s")
    assert max(gaps.values()) <= MAX_GAP_S, gaps
    assert [d["process"] for d in summary["deaths"]] == ["router"], summary["deaths"]
    assert summary["deaths"][0]["restarted_at_s"] is not None
    assert summary["dead_at_end"] == []
    assert all(int(n) > 100 for n in summary["states_recorded"].values()), (
        summary["states_recorded"])
