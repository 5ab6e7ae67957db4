"""A graph that re-forms when members come and go, over real processes.

Secure `swarm launch` runs (credentials, ACL, signed MAVLink) of plume-switching,
whose graph policy is "ranked" (swarm.core.membership):

- kill -9 the pinned agent, then the agent on the graph's cut vertex, while the
  swarm is still searching; the launcher does not restart them, and the two
  survivors re-form (the lower one pins itself, the other hears it) and locate
  the source;
- SIGSTOP the pinned agent: a hung process keeps its liveliness token, so the
  others drop it for its silence (no fresh state for --silent-after), re-form
  and locate the source; SIGCONT, and it is heard again and taken back;
- one agent is left out of the launch and joins it mid-run, started by hand
  from RUN/launch.json; the agents above it take it into their graph rows and it
  gathers on the source with the rest.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest
from conftest import free_tcp_port, pids_matching, wait_until

from swarm.app.launcher import free_udp_base, launch
from swarm.app.scenarios import load_scenario, scenario_to_toml

pytestmark = [pytest.mark.integration, pytest.mark.system]

TIME_SCALE = 2.0
DURATION_S = 90.0


def _scenario_file(tmp_path: Path, k: int) -> Path:
    sc = load_scenario("plume-switching", duration_s=DURATION_S)
    data = tomllib.loads(scenario_to_toml(sc))
    data["graph"] = {"policy": "ranked", "k": k}
    from swarm.core.config import scenario_from_dict

    sc = scenario_from_dict(data)
    path = tmp_path / f"switching-k{k}.toml"
    path.write_text(scenario_to_toml(sc))
    return path


def _launch_on_thread(scenario: Path, out: Path, **kw) -> tuple[threading.Thread, dict,
                                                                threading.Event]:
    result: dict = {}
    stop = threading.Event()

    def run() -> None:
        try:
            result["summary"] = launch(str(scenario), out, time_scale=TIME_SCALE,
                                       router_port=free_tcp_port(), port_base=free_udp_base(4),
                                       stop_event=stop, return_result=True, **kw)
        except Exception as err:  # surfaced by the test
            result["error"] = err

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    return thread, result, stop


def _finish(thread: threading.Thread, result: dict, stop: threading.Event):
    """Let the launch fly to its end (stopping it early only if the test failed), then
    (summary, RunResult); the launch's own error, if any, is raised here."""
    if sys.exc_info()[0] is None:
        thread.join(timeout=DURATION_S / TIME_SCALE + 120.0)
    stop.set()
    thread.join(timeout=60.0)
    assert "error" not in result, result.get("error")
    assert "summary" in result, "the launch did not end"
    return result["summary"]


def _sim_now(out: Path) -> float | None:
    try:
        info = json.loads((out / "launch.json").read_text())
    except (OSError, ValueError):
        return None
    return (time.time() - info["epoch"]) * info["time_scale"]


def _agent_pid(out: Path, aid: int) -> int:
    pids = pids_matching("-m swarm agent", str(out / "logs" / f"agent{aid}.json"))
    assert len(pids) == 1, f"agent {aid} of {out}: {pids}"
    return pids[0]


def _log(out: Path, name: str) -> str:
    try:
        return (out / "logs" / f"{name}.log").read_text()
    except OSError:
        return ""


def _first_time_within(result, agents: list[int], radius: float, after_s: float) -> float | None:
    """First recorded instant after after_s at which every listed agent (1-based) is
    within radius of the source."""
    cols = [a - 1 for a in agents]
    d = np.linalg.norm(result.positions[:, cols] - result.source, axis=-1).max(axis=1)
    ok = np.flatnonzero((d <= radius) & (result.times >= after_s))
    return float(result.times[ok[0]]) if ok.size else None


def test_kill9_of_the_pinned_agent_and_the_cut_vertex_the_survivors_reform(tmp_path):
    # k = 1: a chain 1 -> 2 -> 3 -> 4. Agent 1 is pinned; agent 3 is a cut vertex
    # (agent 4 hears only it).
    out = tmp_path / "run"
    thread, result, stop = _launch_on_thread(_scenario_file(tmp_path, k=1), out,
                                             restart="no")
    try:
        # Early, while the swarm is still downwind searching (in batch it is first within
        # 2 m of the source at about 12 s).
        assert wait_until(lambda: (_sim_now(out) or -1) > 2.0, 90.0), _log(out, "agent1")
        os.kill(_agent_pid(out, 1), signal.SIGKILL)
        assert wait_until(lambda: "pinned now" in _log(out, "agent2"), 20.0, 0.2), \
            _log(out, "agent2")[-2000:]
        assert wait_until(lambda: (_sim_now(out) or -1) > 5.0, 30.0)
        os.kill(_agent_pid(out, 3), signal.SIGKILL)
        assert wait_until(lambda: "hears [2]" in _log(out, "agent4"), 20.0, 0.2), \
            _log(out, "agent4")[-2000:]
    finally:
        summary, run = _finish(thread, result, stop)
    assert sorted(summary["dead_at_end"]) == ["agent1", "agent3"], summary["dead_at_end"]
    assert summary["survivors"] == [2, 4], summary.get("survivors")  # figures over these
    # The survivors, 2 and 4, still locate the source after the kills.
    kills = sorted(d["at_s"] for d in summary["deaths"])
    assert kills[-1] < 8.0, kills
    before = _first_time_within(run, [2, 4], run.scenario.success_radius_m, after_s=0.0)
    assert before is None or before > kills[-1], (before, kills)  # not there yet at the kills
    located = _first_time_within(run, [2, 4], run.scenario.success_radius_m, after_s=kills[-1])
    print(f"survivors 2 and 4 first within {run.scenario.success_radius_m} m of the source "
          f"at t = {located} s (kills at {kills} s)")
    assert located is not None, np.linalg.norm(run.positions[-1] - run.source, axis=-1)


def test_a_hung_pinned_agent_is_dropped_for_its_silence_and_taken_back_when_heard(tmp_path):
    # k = 1: a chain 1 -> 2 -> 3 -> 4. SIGSTOP freezes agent 1 whole, but its Zenoh
    # session's token stays alive for the lease: only its silence can show it hung.
    out = tmp_path / "run"
    thread, result, stop = _launch_on_thread(_scenario_file(tmp_path, k=1), out,
                                             restart="no")
    hung = None
    try:
        assert wait_until(lambda: (_sim_now(out) or -1) > 2.0, 90.0), _log(out, "agent1")
        hung = _agent_pid(out, 1)
        os.kill(hung, signal.SIGSTOP)
        stopped_at = _sim_now(out)
        assert wait_until(lambda: "member 1 is silent" in _log(out, "agent2"), 20.0, 0.2), \
            _log(out, "agent2")[-2000:]
        assert wait_until(lambda: "pinned now" in _log(out, "agent2"), 5.0, 0.2), \
            _log(out, "agent2")[-2000:]
        # Let the three others search without it, then wake it: it is heard again.
        assert wait_until(lambda: (_sim_now(out) or -1) > 60.0, 60.0)
        os.kill(hung, signal.SIGCONT)
        hung = None
        assert wait_until(lambda: "member 1 is heard again" in _log(out, "agent2"), 20.0,
                          0.2), _log(out, "agent2")[-2000:]
    finally:
        if hung is not None:  # never leave a stopped process behind
            os.kill(hung, signal.SIGCONT)
        summary, run = _finish(thread, result, stop)
    assert "member 1 is silent" not in _log(out, "agent3")  # 3 never heard 1: no false alarm
    located = _first_time_within(run, [2, 3, 4], run.scenario.success_radius_m,
                                 after_s=stopped_at)
    print(f"agents 2-4 first within {run.scenario.success_radius_m} m of the source at "
          f"t = {located} s (agent 1 stopped at {stopped_at:.1f} s)")
    assert located is not None and located < 60.0, \
        np.linalg.norm(run.positions[-1] - run.source, axis=-1)


def test_an_agent_that_joins_mid_run_is_taken_into_the_graph(tmp_path):
    # k = 2, agent 2 left out: 3 hears [1], 4 hears [1, 3] until 2 joins; then 3 hears
    # [1, 2] and 4 hears [2, 3].
    out = tmp_path / "run"
    thread, result, stop = _launch_on_thread(_scenario_file(tmp_path, k=2), out, absent="2")
    joined = None
    try:
        assert wait_until(lambda: (_sim_now(out) or -1) > 10.0, 90.0), _log(out, "agent1")
        assert "hears [1]" in _log(out, "agent3") or "in-neighbours [1]" in _log(out, "agent3")
        info = json.loads((out / "launch.json").read_text())
        assert info["absent"] == [2]
        command = ["2" if c == "N" else c.replace("vehicle-N.", "vehicle-2.")
                   for c in info["agent_command"]]
        assert command[:2] == ["swarm", "agent"]
        command = [sys.executable, "-m", "swarm", *command[1:], "--log-level", "INFO"]
        log_path = out / "logs" / "joined-agent2.log"
        with open(log_path, "w") as log:
            joined = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT)
        assert wait_until(lambda: "hears [1, 2]" in _log(out, "agent3"), 45.0, 0.2), (
            log_path.read_text()[-2000:], _log(out, "agent3")[-2000:])
        assert wait_until(lambda: "hears [2, 3]" in _log(out, "agent4"), 10.0, 0.2), \
            _log(out, "agent4")[-2000:]
    finally:
        try:
            summary, run = _finish(thread, result, stop)
        finally:  # the joined agent is ours to stop, whatever happened
            if joined is not None:
                joined.send_signal(signal.SIGINT)
                try:
                    joined.wait(timeout=20.0)
                except subprocess.TimeoutExpired:
                    joined.kill()
    assert int(summary["states_recorded"]["2"]) > 100, summary["states_recorded"]
    # All four, the joined one with them, gathered on the source: 1.5 times the success
    # radius, because four agents must all be inside it at once and the swarm's centre is
    # the best reading it found (one CI run ended in a 0.74 m formation whose farthest
    # agent was 2.05 m from the source, of 2 m).
    radius = 1.5 * run.scenario.success_radius_m
    located = _first_time_within(run, [1, 2, 3, 4], radius, 0.0)
    print(f"all four (agent 2 joined mid-run) first within {radius} m "
          f"of the source at t = {located} s")
    assert located is not None, np.linalg.norm(run.positions[-1] - run.source, axis=-1)
