"""Hosts whose clocks are off: 0.2 s flies as before, 3 s is said aloud at once.

A real launch of scale-consensus (20 Hz; agent 1 the root, 2 and 3 hear 1, 4 hears 2)
leaves agents 2 and 3 absent; they join as processes of hosts whose clocks run ahead
(``SWARM_CLOCK_OFFSET_S``: each process reads its wall clock that much ahead; the
equivalent of a host that NTP lost):

- agent 2 at +0.2 s: within tolerance, no state of anyone is dropped (agent 4 hears
  agent 2's states 0.2 s "from the future" and keeps them), no clock warning;
- agent 3 at +3 s: it says that its clock is off, by how much and against whom,
  within 5 s of joining the swarm (from the launcher's clock beacon, before any
  state flies), and the launcher's summary says agent 3's clock is off (and not
  agent 2's).
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from datetime import datetime

import pytest
from conftest import wait_until

from swarm.app.credentials_cli import vehicle_key_file

pytestmark = [pytest.mark.integration, pytest.mark.system]

SKEWS = {2: 0.2, 3: 3.0}  # agent id -> s its host's clock is ahead


def _join_command(info: dict, agent_id: int) -> list[str]:
    """launch.json's agent_command for agent_id, run by this Python."""
    fill = {"N": str(agent_id)}
    if info["credentials"] is not None:
        fill[str(vehicle_key_file(info["credentials"], "N"))] = str(
            vehicle_key_file(info["credentials"], agent_id))
    command = [fill.get(word, word) for word in info["agent_command"]]
    return [sys.executable, "-m", "swarm", *command[1:]]


def _log_time(line: str) -> float:
    """UNIX time of a log line "YYYY-MM-DD HH:MM:SS,mmm ..." (this host's local time)."""
    stamp = datetime.strptime(line[:23], "%Y-%m-%d %H:%M:%S,%f")
    return stamp.timestamp()


@pytest.mark.timeout(300)
def test_a_clock_off_by_0_2_s_flies_as_before_and_one_off_by_3_s_is_said_at_once(tmp_path):
    run = tmp_path / "run"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    launch_log = open(tmp_path / "launch.log", "w")  # noqa: SIM115 (closed below)
    launch = subprocess.Popen(
        [sys.executable, "-m", "swarm", "launch", "scale-consensus", "--duration", "20",
         "--absent", "2,3", "--out", str(run)], stdout=launch_log, stderr=subprocess.STDOUT,
        env=env, start_new_session=True)
    launch_log.close()
    agents: dict[int, subprocess.Popen] = {}
    started_at: dict[int, float] = {}
    try:
        assert wait_until(lambda: (run / "launch.json").exists(), 90.0, step_s=0.2), (
            (tmp_path / "launch.log").read_text()[-2000:])
        info = json.loads((run / "launch.json").read_text())
        for aid, skew in SKEWS.items():
            log = open(tmp_path / f"joined{aid}.log", "w")  # noqa: SIM115
            started_at[aid] = time.time()
            agents[aid] = subprocess.Popen(
                _join_command(info, aid), stdout=log, stderr=subprocess.STDOUT,
                env={**env, "SWARM_CLOCK_OFFSET_S": str(skew)}, start_new_session=True)
            log.close()
        assert launch.wait(timeout=240) == 0, (tmp_path / "launch.log").read_text()[-3000:]
        for proc in agents.values():  # their durations end with the launch's
            try:
                proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                proc.send_signal(signal.SIGINT)
                proc.wait(timeout=30)
    finally:
        for proc in [launch, *agents.values()]:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()

    logs = {aid: (tmp_path / f"joined{aid}.log").read_text() for aid in SKEWS}
    launched = {aid: (run / "logs" / f"agent{aid}.log").read_text() for aid in (1, 4)}
    # +3 s: said by the agent itself, naming its host, the amount and whom against,
    # within 5 s of its start.
    said = [line for line in logs[3].splitlines() if "agent 3: clock:" in line]
    assert said, logs[3][-3000:]
    assert re.search(r"this host's clock is ahead of|the launcher's clock is behind this",
                     said[0]), said[0]
    assert re.search(r"by 2\.9\d s|by 3\.0\d s|3\.0\d s behind|2\.9\d s behind", said[0]), said
    # From its joining the swarm (its first line, once its session is open): the
    # process's own start-up before that is the machine's (8 s seen under load 9).
    joined = _log_time(logs[3].splitlines()[0])
    assert _log_time(said[0]) - joined <= 5.0, (said[0], logs[3].splitlines()[0])
    assert _log_time(said[0]) - started_at[3] <= 30.0, (said[0], started_at[3])
    summary = json.loads((run / "summary.json").read_text())
    assert summary["clock"] is not None and "agent 3" in summary["clock"], summary["clock"]
    assert "agent 2" not in summary["clock"], summary["clock"]
    assert summary["clock_offsets_s"]["3"] == pytest.approx(3.0, abs=0.15)
    # +0.2 s: as before. No warning, and nobody dropped a state (agent 4 hears agent 2).
    assert summary["clock_offsets_s"]["2"] == pytest.approx(0.2, abs=0.1)
    for text in (logs[2], launched[4]):
        assert "clock:" not in text and "future_stamp" not in text, text[-3000:]
    assert "agent 4: neighbour 2 is heard" in launched[4], launched[4][-3000:]
