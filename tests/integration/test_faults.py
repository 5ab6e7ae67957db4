"""Lose any part, keep flying: kill -9 of each kind of process during a secure launch.

One `swarm launch` of plume-consensus+ (credentials, ACL, signed MAVLink) runs on a
thread; the test kills, one after the other, an agent, a vehicle, the plume server
and the router, each with SIGKILL, and checks that the launcher recorded each death,
restarted the process, and that the whole swarm was flying again afterwards. The
figures (time to detect, time to resume) are printed for docs/reliability.md.
"""

from __future__ import annotations

import itertools
import json
import os
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import free_tcp_port, pids_matching, wait_until

from swarm.app.launcher import free_udp_base, launch
from swarm.core.errors import LinkError
from swarm.net.acl import VIEWER
from swarm.net.messages import AgentState
from swarm.net.netconfig import NetworkConfig
from swarm.net.zenoh_transport import ZenohTransport

# Its own waits add up to about 15 min at worst (the launch's join alone may take 5).
pytestmark = [pytest.mark.integration, pytest.mark.system, pytest.mark.timeout(1200)]

TIME_SCALE = 2.0


def _pids(*needles: str) -> list[int]:
    """PIDs of processes whose command line contains every needle."""
    return pids_matching(*needles)


def _kill9(*needles: str) -> tuple[float, float]:
    """SIGKILL the one process matching needles; (monotonic, UNIX) time of the kill."""
    pids = _pids(*needles)
    assert len(pids) == 1, (needles, pids)
    os.kill(pids[0], signal.SIGKILL)
    return time.monotonic(), time.time()


def test_kill9_of_each_kind_of_process_leaves_the_swarm_flying(tmp_path):
    out = tmp_path / "run"
    port, base = free_tcp_port(), free_udp_base(4)
    result: dict = {}
    stop = threading.Event()

    def run() -> None:
        try:
            result["summary"] = launch("plume-consensus+", out, time_scale=TIME_SCALE,
                                       duration_s=150.0, router_port=port, port_base=base,
                                       stop_event=stop)
        except Exception as err:  # surfaced below
            result["error"] = err

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    try:
        _kill_each_kind(out, port, base, result, thread, tmp_path)
    finally:  # a failed check must not leave the launch's processes behind
        stop.set()
        thread.join(timeout=120.0)


def _kill_each_kind(out: Path, port: int, base: int, result: dict, thread,
                    tmp_dir: Path) -> None:
    stats = out / "logs" / "agent2.json"
    # The agents start once the router accepts sessions.
    assert wait_until(lambda: (out / "logs" / "agent1.log").exists(), 60.0)
    arrivals: dict[int, list[float]] = {i: [] for i in range(1, 5)}
    viewer = ZenohTransport(NetworkConfig(connect=[f"tls/127.0.0.1:{port}"],
                                          credentials=out / "credentials"), identity=VIEWER,
                            watch_all_alive=False)
    viewer.subscribe(viewer.keys.all_states(), AgentState,
                     lambda m: arrivals[m.agent_id].append(time.monotonic()), maxlen=1)
    assert wait_until(lambda: all(len(v) > 50 for v in arrivals.values()), 90.0), (
        {i: len(v) for i, v in arrivals.items()})
    # The default launch's router takes no session without the swarm's certificate.
    with pytest.raises(LinkError):
        ZenohTransport(NetworkConfig(mode="client", connect=[f"tcp/127.0.0.1:{port}"]))
    with pytest.raises(LinkError):
        ZenohTransport(NetworkConfig(mode="client", connect=[f"tls/127.0.0.1:{port}"],
                                     config_file=_tls_without_certificate(out, tmp_dir)))
    # The launcher supervises (records deaths, restarts) from the mission's start, sim t = 0;
    # the first kill comes once every agent has flown steadily for 5 s of it.
    epoch = json.loads((out / "launch.json").read_text())["epoch"]
    assert wait_until(lambda: time.time() > epoch and _steady(arrivals, 5.0), 120.0), (
        "the agents never flew steadily once the mission began")
    victims = [
        ("agent2", ("-m swarm agent", "--id 2", str(stats))),
        ("vehicles", ("-m swarm vehicle", "--id 1-4", f"--port-base {base}")),  # the fleet
        ("plume", ("-m swarm plume-server", f"127.0.0.1:{port}")),
        ("router", ("-m swarm router", f"tls/127.0.0.1:{port}")),
    ]
    killed_at = {}
    for name, needles in victims:
        killed_at[name] = _kill9(*needles)
        # Back when a process with the same command line runs again.
        assert wait_until(lambda n=needles: len(_pids(*n)) == 1, 30.0), f"{name} not restarted"
        t_kill = killed_at[name][0]
        # Flying again (3 s of every agent's states), and past the 5 s after the kill in
        # which _resumed_after looks for its pause (the next kill's must not fall in them).
        assert wait_until(lambda t=t_kill: time.monotonic() > t + 5.3 and _steady(arrivals, 3.0),
                          45.0), (
            f"the agents' states did not flow again after the kill of {name}: "
            f"{ {i: [round(x - t_kill, 2) for x in v[-5:]] for i, v in arrivals.items()} }")
    thread.join(timeout=300.0)
    viewer.close()
    assert "error" not in result, result.get("error")
    summary = result["summary"]
    # The first death of each victim is the kill (a member may die again of a kill:
    # a plume server that opens its session while the router is down exits 1).
    deaths: dict[str, dict] = {}
    for d in summary["deaths"]:
        deaths.setdefault(d["process"], d)
    assert set(deaths) == {name for name, _ in victims}, summary["deaths"]
    assert all(d["restarted_at_s"] is not None for d in summary["deaths"]), summary["deaths"]
    assert summary["dead_at_end"] == []
    # Every agent kept publishing to the end (the recorder heard all four lately).
    series = np.load(out / "timeseries.npz")
    assert np.isfinite(series["x"][-1]).all()
    end = summary["states_recorded"]
    assert all(int(end[str(i)]) > 100 for i in range(1, 5)), end
    # Time to resume (wall s): from the kill to the end of the first gap > 0.3 s in
    # each agent's states; 0 where no agent's states paused.
    for name, d in deaths.items():
        mono, unix = killed_at[name]
        resume = max(_resumed_after(arrivals[i], mono) for i in range(1, 5))
        print(f"{name}: killed at t = {d['at_s']:.1f} s sim, death seen "
              f"{d['at_unix_s'] - unix:.2f} s wall after, restarted at "
              f"{d['restarted_at_s']:.1f} s sim; states flowing again {resume:.2f} s wall "
              f"after the kill, {resume - (d['restarted_at_unix_s'] - unix):.2f} s after "
              "the restart")
        assert resume < 15.0, (name, resume)
    assert all(v[-1] > killed_at["router"][0] + 5.0 for v in arrivals.values())


def _tls_without_certificate(out: Path, tmp_dir: Path) -> Path:
    """A zenoh config that trusts the swarm's CA but presents no client certificate."""
    path = tmp_dir / "no-cert.json5"
    ca = out / "credentials" / "ca.pem"
    path.write_text(json.dumps({"transport": {"link": {"tls": {"root_ca_certificate":
                                                                    str(ca)}}}}))
    return path


def _steady(arrivals: dict[int, list[float]], steady_s: float, gap_s: float = 0.3) -> bool:
    """True if every agent's states (arrival wall times) came for the last steady_s
    without a pause > gap_s."""
    now = time.monotonic()
    for times in arrivals.values():
        recent = [t for t in times[-2000:] if t >= now - steady_s]
        if not recent or now - recent[-1] > gap_s or recent[0] - (now - steady_s) > gap_s:
            return False
        if any(b - a > gap_s for a, b in itertools.pairwise(recent)):
            return False
    return True


def _resumed_after(times: list[float], t_kill: float, gap_s: float = 0.3) -> float:
    """Wall s from t_kill to the end of the first pause > gap_s in times that starts
    within 5 s after it; 0.0 if the stream did not pause."""
    t = np.array(times)
    t = t[t >= t_kill - gap_s]
    gaps = np.flatnonzero((np.diff(t) > gap_s) & (t[:-1] < t_kill + 5.0))
    return float(t[gaps[0] + 1] - t_kill) if gaps.size else 0.0
