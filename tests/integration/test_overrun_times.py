"""A stalled agent's overruns are counted and timed (its stats file, the launch summary)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = [pytest.mark.integration, pytest.mark.system]


def _agent_pid(launcher: int, agent_id: int) -> int | None:
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            argv = (entry / "cmdline").read_bytes().split(b"\0")
        except (OSError, ValueError, IndexError):
            continue
        if ppid == launcher and b"agent" in argv and str(agent_id).encode() in argv:
            return int(entry.name)
    return None


def test_an_agent_stopped_for_half_a_second_reports_the_overrun_and_when(tmp_path):
    out = tmp_path / "run"
    # 20 Hz control: a tick overruns only when a whole 50 ms period is lost.
    launcher = subprocess.Popen([sys.executable, "-m", "swarm", "launch", "scale-consensus",
                                 "--agents", "3", "--duration", "9", "--time-scale", "1",
                                 "--out", str(out)],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        # launch.json is written before the agents start, and not atomically: both are
        # waited for.
        deadline = time.monotonic() + 60
        epoch = pid = None
        while (epoch is None or pid is None) and time.monotonic() < deadline:
            time.sleep(0.1)
            try:
                epoch = json.loads((out / "launch.json").read_text())["epoch"]
            except (OSError, ValueError, KeyError):
                continue
            pid = _agent_pid(launcher.pid, 2)
        assert epoch is not None and pid is not None, "agent 2 never started"
        time.sleep(max(0.0, epoch + 4.0 - time.time()))  # sim t = 4 s, flying
        os.kill(pid, signal.SIGSTOP)
        time.sleep(0.5)
        os.kill(pid, signal.SIGCONT)
        _, err = launcher.communicate(timeout=120)
    finally:
        if launcher.poll() is None:
            launcher.kill()
    assert launcher.returncode == 0, err[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["agent_overruns"]["2"] >= 1, summary["agent_overruns"]
    times = summary["agent_overrun_times_s"]["2"]
    # Its tick after the stop overran, stamped when it ran (sim s, just after the stop).
    assert any(4.0 <= t <= 5.5 for t in times), times
    stats = json.loads((out / "logs" / "agent2.json").read_text())
    assert stats["overrun_times_s"] == times
    assert len(times) == min(stats["overruns"], 32) and times == sorted(times)
    # Overruns at or past the end (9 s) are counted apart, never as control overruns;
    # the summary's count of them is the agents' own, added up.
    assert all(t < 9.0 for t in times), times
    after_end = [json.loads((out / "logs" / f"agent{i}.json").read_text())["overruns_after_end"]
                 for i in (1, 2, 3)]
    assert all(isinstance(n, int) and n >= 0 for n in after_end), after_end
    assert summary["agent_overruns_after_end"] == sum(after_end), (summary, after_end)
