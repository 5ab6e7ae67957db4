"""The app's process helpers in real child processes: a signal that lands while the
stop event is locked (StopOnSignals), ProcessGroup's niceness (the child's own and its
session's autogroup), and the /proc reader of children and their CPU time."""

import os
import subprocess
import sys

import pytest

from swarm.core.errors import ConfigError

pytestmark = pytest.mark.system


_SIGNAL_WHILE_LOCKED = """
import os, signal, sys, threading
from swarm.app.shell import StopOnSignals
with StopOnSignals() as stop:
    # The main thread holds the event's own lock, as it does for an instant inside
    # every Event.wait, when the signal's handler runs.
    with stop._cond:
        os.kill(os.getpid(), signal.SIGTERM)
        for _ in range(1000):  # bytecodes: the handler runs between two of them
            pass
    sys.exit(0 if stop.wait(5.0) else 3)
"""


def test_a_signal_while_the_event_is_locked_still_stops_and_never_hangs():
    # A handler that called stop.set() itself waited for that lock forever (a router
    # killed with its launcher hung so); run in a child so a regression fails, not hangs.
    done = subprocess.run([sys.executable, "-c", _SIGNAL_WHILE_LOCKED], timeout=30,
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-2000:]


def test_a_child_started_nice_runs_at_that_niceness_and_keeps_it_on_restart(tmp_path):
    from swarm.app.launcher import AGENT_NICE, NICE_ABOVE_AGENTS, agent_niceness
    from swarm.app.processes import ProcessGroup

    group = ProcessGroup(tmp_path)
    base = os.nice(0)
    script = ["-c", "import os; print('niceness', os.nice(0))"]
    # One after the other: a restart while the first still ran would write the same log
    # from two offsets (the first's "w", the second's append), and one line could be lost.
    assert group.start("niced", script, nice=3).wait(timeout=30) == 0
    assert group.restart("niced").wait(timeout=30) == 0
    assert (tmp_path / "niced.log").read_text().split() == ["niceness", str(base + 3)] * 2
    with pytest.raises(ConfigError, match="nice: must be >= 0"):
        group.start("greedy", script, nice=-1)
    assert agent_niceness(NICE_ABOVE_AGENTS) == 0
    assert agent_niceness(NICE_ABOVE_AGENTS + 1) == AGENT_NICE > 0


# Busy for 3 s on one CPU (given as argv[1]), then print how many loop passes it made.
_SPINNER = """
import os, sys, time
os.sched_setaffinity(0, {int(sys.argv[1])})
t0 = time.monotonic()
while time.monotonic() < t0 + 0.5:  # both on the CPU before counting
    pass
n, t1 = 0, time.monotonic()
while time.monotonic() < t1 + 3.0:
    n += 1
print('passes', n)
"""

# Wait up to 10 s for this process's autogroup to reach niceness argv[1]; say which.
_AUTOGROUP_WAITER = """
import sys, time
from swarm.app.processes import autogroup_nice
import os
wanted, deadline = int(sys.argv[1]), time.monotonic() + 10.0
while autogroup_nice(os.getpid()) != wanted and time.monotonic() < deadline:
    time.sleep(0.02)
print('autogroup', autogroup_nice(os.getpid()))
"""
_HAS_AUTOGROUPS = os.path.exists("/proc/self/autogroup")


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="needs CPU affinity")
def test_a_niced_child_yields_the_cpu_to_a_plain_one_though_each_has_a_session(tmp_path):
    # Each child starts a session of its own, and a kernel with autogroups shares a CPU
    # between sessions by the session group's niceness: a child whose process alone was
    # niced got as much CPU as a plain one (both groups at nice 0). Niced by 10, its
    # group's weight is a tenth of the plain one's.
    from swarm.app.processes import ProcessGroup

    cpu = str(min(os.sched_getaffinity(0)))
    group = ProcessGroup(tmp_path)
    plain = group.start("plain", ["-c", _SPINNER, cpu])
    niced = group.start("niced", ["-c", _SPINNER, cpu], nice=10)
    assert plain.wait(timeout=60) == 0 and niced.wait(timeout=60) == 0
    passes = {name: int((tmp_path / f"{name}.log").read_text().split()[-1])
              for name in ("plain", "niced")}
    assert passes["niced"] < 0.5 * passes["plain"], passes


@pytest.mark.skipif(not _HAS_AUTOGROUPS, reason="no autogroups in this kernel")
def test_every_niced_child_gets_its_autogroup_niced_though_the_kernel_paces_the_writes(
        tmp_path):
    # Without CAP_SYS_ADMIN the kernel takes one autogroup write per 100 ms: of children
    # started at once, only the first niced its group in its pre-exec. Run as a user
    # would (root without CAP_SYS_ADMIN, via setpriv), six children all get there.
    import shutil

    prefix: list[str] = []
    if os.geteuid() == 0:
        if shutil.which("setpriv") is None:
            pytest.skip("root, and no setpriv to drop CAP_SYS_ADMIN with")
        prefix = ["setpriv", "--bounding-set", "-sys_admin"]
    wanted = min(19, os.nice(0) + 3)
    script = f"""
import sys
from pathlib import Path
from swarm.app.processes import ProcessGroup
group = ProcessGroup(Path(sys.argv[1]))
procs = [group.start(f"c{{i}}", ["-c", {_AUTOGROUP_WAITER!r}, "{wanted}"], nice=3)
         for i in range(6)]
sys.exit(max(p.wait(timeout=60) for p in procs))
"""
    run = subprocess.run([*prefix, sys.executable, "-c", script, str(tmp_path)],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    seen = [(tmp_path / f"c{i}.log").read_text().split()[-1] for i in range(6)]
    assert seen == [str(wanted)] * 6, seen


# Busy until it has used 0.3 s of CPU, then say how much (s, user + system) and sleep.
_BUSY_THEN_ASLEEP = """
import time
while time.process_time() < 0.3:
    pass
print(time.process_time(), flush=True)
time.sleep(30)
"""


def test_child_processes_are_read_from_proc_with_their_command_and_cpu():
    from swarm.app.procfs import child_processes

    child = subprocess.Popen([sys.executable, "-c", _BUSY_THEN_ASLEEP, "swarm-agent-probe"],
                             stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout is not None
        own_cpu_s = float(child.stdout.readline())  # the child's own count, now asleep
        argv, cpu = child_processes(os.getpid())[child.pid]
        assert argv[0] == sys.executable and argv[-1] == "swarm-agent-probe"
        # /proc counts in clock ticks (10 ms): the same seconds, to a tick or two.
        assert abs(cpu - own_cpu_s) <= 0.03, (cpu, own_cpu_s)
        assert os.getpid() not in child_processes(os.getpid())
    finally:
        child.kill()
        child.wait()
        child.stdout.close()
