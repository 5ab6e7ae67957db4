"""A launcher killed with -9 takes its swarm with it, and leaves its recording readable.

Every child of `swarm launch` asks the kernel for SIGTERM when its parent dies
(PR_SET_PDEATHSIG); SIGTERM stops each swarm process as Ctrl-C does. Checked
with a real launch: its children (router, plume server, vehicles, agents) are
read from /proc, the launcher is killed with SIGKILL at a random moment of the
flight, and every child must be gone within the time a process takes to stop.
Its run.mcap, never finished, must be read by the standard indexed reader up to
within 2 s of the kill, and `swarm replay` must rebuild the run from it.
"""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import wait_until
from mcap.exceptions import McapError
from mcap.reader import make_reader

pytestmark = [pytest.mark.integration, pytest.mark.system,
              pytest.mark.skipif(not sys.platform.startswith("linux"),
                                 reason="PR_SET_PDEATHSIG and /proc are Linux's")]


def _children(pid: int) -> list[int]:
    """Live (not zombie) processes whose parent is pid."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        fields = stat.rsplit(")", 1)[1].split()  # after "pid (comm)": state, ppid, ...
        if int(fields[1]) == pid and fields[0] != "Z":
            found.append(int(entry.name))
    return found


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()[:200]
    except OSError:
        return "?"


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


_STATUS_FIELDS = ("State", "SigCgt", "SigBlk", "SigPnd", "ShdPnd")


def _why_alive(pid: int, logs: Path) -> str:
    """What a process left running is doing: its state, each thread's wait channel, and
    the tail of its log (the launch names them plume.log, router.log, vehicles.log, agentN.log)."""
    parts = [f"{pid}: {_cmdline(pid)}"]
    try:
        status = Path(f"/proc/{pid}/status").read_text()
        parts.append(" ".join(line for line in status.splitlines()
                              if line.startswith(_STATUS_FIELDS)))
        for task in sorted(Path(f"/proc/{pid}/task").iterdir()):
            comm = (task / "comm").read_text().strip()
            parts.append(f"  thread {task.name} {comm}: {(task / 'wchan').read_text()}")
    except OSError as err:
        parts.append(f"  ({err})")
    words = _cmdline(pid).split()
    role = words[3] if len(words) > 3 else ""  # python3 -m swarm ROLE ...
    name = {"plume-server": "plume", "router": "router", "vehicle": "vehicles"}.get(role)
    if role == "agent" and "--id" in words:
        name = "agent" + words[words.index("--id") + 1]
    if name is not None and (logs / f"{name}.log").exists():
        parts.append(f"  {name}.log: " + (logs / f"{name}.log").read_text()[-1500:])
    return "\n".join(parts)


def _topics(path: Path) -> dict[str, int]:
    """Messages per topic of an MCAP file as the standard reader reads it now ({} while
    it does not exist, or while a commit is being written under the reader)."""
    counts: dict[str, int] = {}
    try:
        with open(path, "rb") as fh:
            for _, channel, _ in make_reader(fh).iter_messages(log_time_order=False):
                counts[channel.topic] = counts.get(channel.topic, 0) + 1
    except (FileNotFoundError, McapError):
        return {}
    return counts


def test_children_stop_and_the_recording_stays_readable_when_the_launcher_is_killed(
        tmp_path):
    log = open(tmp_path / "launch.log", "w")  # noqa: SIM115 (closed below)
    launcher = subprocess.Popen(
        [sys.executable, "-m", "swarm", "launch", "plume-consensus+", "--duration", "600",
         "--out", str(tmp_path / "run")], stdout=log, stderr=subprocess.STDOUT,
        start_new_session=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    log.close()
    children: list[int] = []
    try:
        started = wait_until(lambda: "launching plume-consensus+" in
                             (tmp_path / "launch.log").read_text(), 90.0, step_s=0.2)
        assert started, (tmp_path / "launch.log").read_text()[-2000:]
        children = _children(launcher.pid)
        # router, plume server, the vehicles' fleet process, 4 agents (on a loaded
        # machine one may have exited already, or been restarted by the supervisor)
        assert len(children) >= 6, children
        recording = tmp_path / "run" / "run.mcap"
        # Readable while it is written: the agents' states appear in it once they fly.
        flying = wait_until(lambda: _topics(recording).get("/swarm/state", 0) > 0, 90.0,
                            step_s=0.5)
        assert flying, (tmp_path / "launch.log").read_text()[-2000:]
        time.sleep(random.uniform(0.0, 4.0))  # a moment of the flight, any one
        killed_at_ns = time.time_ns()
        os.kill(launcher.pid, signal.SIGKILL)
        launcher.wait(10.0)
        gone = wait_until(lambda: not any(_alive(p) for p in children), 30.0, step_s=0.2)
        left = [p for p in children if _alive(p)]
        assert gone, "still running after the launcher died: " + "\n".join(
            _why_alive(p, tmp_path / "run" / "logs") for p in left)
        with open(recording, "rb") as fh:  # the standard reader, as Foxglove's would
            last_ns = max(m.log_time for _, _, m in make_reader(fh).iter_messages(
                log_time_order=False))
        assert killed_at_ns - last_ns <= 2e9, (killed_at_ns - last_ns) / 1e9
        replay = subprocess.run([sys.executable, "-m", "swarm", "replay", str(tmp_path / "run"),
                                 "--no-figures"], capture_output=True, text=True, timeout=120)
        assert replay.returncode == 0, replay.stderr[-2000:]
        summary = json.loads((tmp_path / "run" / "summary.json").read_text())
        assert summary["recording"].startswith("unfinished"), summary.get("recording")
    finally:
        for pid in [*children, launcher.pid]:
            try:
                os.killpg(pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
        launcher.wait()
