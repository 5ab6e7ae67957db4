"""A recording on a disk that fills up: stopped whole at its last commit, with a reason.

A real tmpfs of 256 KiB (root only: it is mounted and unmounted here) takes a
recording until the kernel refuses a write with ENOSPC (or writes it short); the
sink must say so, drop what follows without raising, and leave a file that the
standard reader reads.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys

import pytest
from mcap.reader import make_reader

from swarm.app.recording import TOPIC_STATE, McapSink

pytestmark = [pytest.mark.integration, pytest.mark.system,
              pytest.mark.skipif(not sys.platform.startswith("linux") or os.geteuid() != 0
                                 or shutil.which("mount") is None,
                                 reason="mounts a tmpfs: needs root on Linux")]


@pytest.fixture
def small_disk(tmp_path):
    mount = tmp_path / "disk"
    mount.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(mount)],
                          capture_output=True, text=True)
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {done.stderr.strip()}")
    try:
        yield mount
    finally:
        subprocess.run(["umount", "-l", str(mount)], check=False)


def test_a_full_disk_stops_the_recording_with_a_reason_and_a_readable_file(small_disk):
    sink = McapSink(small_disk / "run.mcap")
    sink.add_channel(TOPIC_STATE, "swarm.AgentState", {})
    payload = b'{"agent_id": 1, "pad": "' + b"x" * 400 + b'"}'
    written = 0
    for i in range(4000):  # ~1.7 MB at once: far more than the disk holds
        sink.write(TOPIC_STATE, payload, log_ns=i, publish_ns=i)  # never raises
        written += 1
    sink.close()
    assert written == 4000
    assert sink.problem is not None and "No space left on device" in sink.problem, sink.problem
    with open(small_disk / "run.mcap", "rb") as fh:
        seen = [m.log_time for _, _, m in make_reader(fh).iter_messages(log_time_order=False)]
    assert 100 < len(seen) < 4000
    assert seen == list(range(len(seen)))  # every message up to the stop, in order
