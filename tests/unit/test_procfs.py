"""The /proc reader, on this test's own process (Linux)."""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import pytest

from swarm.app import procfs

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="needs /proc")

#: Larger than any pid the kernel hands out (pid_max is at most 2**22).
NO_PID = 2**22 + 1


def test_cpu_seconds_grow_with_work_and_match_the_process_own_count():
    before = procfs.cpu_seconds(os.getpid())
    own = time.process_time()
    deadline = time.process_time() + 0.3
    while time.process_time() < deadline:
        sum(range(10_000))
    after = procfs.cpu_seconds(os.getpid())
    grown = after - before
    # /proc counts in clock ticks (1/100 s here): the same CPU time, to a few ticks.
    assert grown == pytest.approx(time.process_time() - own, abs=0.05)
    assert grown >= 0.25


def test_rss_is_this_process_resident_set_in_kb():
    rss = procfs.rss_kb(os.getpid())
    assert rss is not None and 1024 < rss < 64 * 1024 * 1024  # numpy and pydantic are in
    block = bytearray(64 * 1024 * 1024)  # touched (zeroed): resident
    assert procfs.rss_kb(os.getpid()) - rss > 32 * 1024
    del block


def test_a_process_that_is_gone_reads_as_none_and_has_no_children():
    assert procfs.cpu_seconds(NO_PID) is None
    assert procfs.rss_kb(NO_PID) is None
    assert procfs.autogroup_nice(NO_PID) is None
    assert procfs.child_processes(NO_PID) == {}
    with pytest.raises(OSError):
        procfs.write_autogroup_nice(NO_PID, 5)


@pytest.mark.skipif(not os.path.exists("/proc/self/autogroup"), reason="no autogroups")
def test_this_process_autogroup_niceness_is_read_from_its_file():
    # "/autogroup-ID nice N" where autogroups are on; a kernel booted with noautogroup
    # keeps the file but it reads empty, and the reader then says None.
    fields = Path("/proc/self/autogroup").read_text().split()
    expected = int(fields[-1]) if len(fields) == 3 and fields[1] == "nice" else None
    assert procfs.autogroup_nice("self") == expected
    assert procfs.autogroup_nice(os.getpid()) == expected
