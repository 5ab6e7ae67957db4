"""ProcessGroup signals each member once: a member that restores the default SIGINT
handler while it exits (as every shell does on leaving StopOnSignals) keeps its exit code."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time

import pytest

from swarm.app.processes import ProcessGroup, StartupStopped, wait_until

# On SIGINT: note it, put the default handler back, take a while to exit, exit 0.
MEMBER = """
import signal, sys, time
stop = []
signal.signal(signal.SIGINT, lambda *a: stop.append(1))
print("ready", flush=True)
while not stop:
    time.sleep(0.01)
signal.signal(signal.SIGINT, signal.SIG_DFL)
print("exiting", flush=True)
time.sleep(0.5)
sys.exit(0)
"""


def _wait_ready(group: ProcessGroup, name: str) -> None:
    deadline = time.monotonic() + 20
    while "ready" not in (group.log_dir / f"{name}.log").read_text():
        assert time.monotonic() < deadline, "member never started"
        time.sleep(0.05)


@pytest.mark.system
def test_interrupt_then_stop_signals_once_and_keeps_the_exit_code(tmp_path):
    group = ProcessGroup(tmp_path)
    group.start("agent1", ["-c", MEMBER])
    _wait_ready(group, "agent1")
    group.interrupt(["agent1"])
    deadline = time.monotonic() + 20
    while "exiting" not in (group.log_dir / "agent1.log").read_text():  # handler gone
        assert time.monotonic() < deadline, "member never left its handler"
        time.sleep(0.02)
    group.stop(["agent1"])
    assert group.exit_codes["agent1"] == 0  # a second SIGINT would make it -2


@pytest.mark.system
def test_a_restarted_member_is_signalled_again(tmp_path):
    group = ProcessGroup(tmp_path)
    group.start("agent1", ["-c", MEMBER])
    _wait_ready(group, "agent1")
    group.stop(["agent1"])
    assert group.exit_codes["agent1"] == 0
    group.restart("agent1")
    deadline = time.monotonic() + 20
    while (group.log_dir / "agent1.log").read_text().count("ready") < 2:
        assert time.monotonic() < deadline, "restarted member never started"
        time.sleep(0.05)
    started = time.monotonic()
    group.stop(["agent1"], timeout_s=10.0)
    assert group.exit_codes["agent1"] == 0
    assert time.monotonic() - started < 5.0  # stopped by its SIGINT, not killed at 10 s


def test_waiting_stops_at_once_when_the_stop_is_set():
    stop = threading.Event()
    stop.set()
    t0 = time.monotonic()
    with pytest.raises(StartupStopped, match="waiting for the swarm's members"):
        wait_until(lambda: False, 30.0, "the swarm's members", stop=stop)
    assert time.monotonic() - t0 < 1.0


@pytest.mark.integration
@pytest.mark.system
def test_sigint_while_a_launch_starts_its_agents_stops_it_at_once(tmp_path):
    # 24 agents take seconds to start and to answer on this machine's two cores. The
    # SIGINT lands as soon as the first agent's log exists, i.e. while the launcher is
    # still starting agents or waiting for them: the launch stops there, not once all of
    # them are up and the run has begun (the stop event was only read by the run's loop).
    out = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "swarm", "launch", "scale-consensus", "--agents", "24",
         "--duration", "30", "--insecure", "--out", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        deadline = time.monotonic() + 60
        while not (out / "logs" / "agent1.log").exists():
            assert proc.poll() is None and time.monotonic() < deadline, "no agent started"
            time.sleep(0.01)
        # The members started so far (router, fleet, first agents): none may outlive it.
        members = [int(pid) for pid in subprocess.run(
            ["pgrep", "-P", str(proc.pid)], capture_output=True, text=True).stdout.split()]
        assert members
        t_signal = time.monotonic()
        proc.send_signal(signal.SIGINT)
        printed, err = proc.communicate(timeout=60)
        stopped_after_s = time.monotonic() - t_signal
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 130, err  # stopped before its work began
    assert "swarm launch: stopped while" in err and "the swarm" in err, err
    assert "launching scale-consensus" not in printed, printed  # the run never began
    # Its members were stopped (SIGINT, then SIGKILL after 10 s a kind), none left behind.
    assert stopped_after_s < 45.0, stopped_after_s
    left = [pid for pid in members if os.path.exists(f"/proc/{pid}")]
    assert not left, left
