"""ProcessGroup signals each member once: a member that restores the default SIGINT
handler while it exits (as every shell does on leaving StopOnSignals) keeps its exit code."""

from __future__ import annotations

import time

import pytest

from swarm.app.processes import ProcessGroup

pytestmark = [pytest.mark.integration]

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
