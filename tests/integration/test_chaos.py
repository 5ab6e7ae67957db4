"""Chaos: `swarm bench chaos --check` passes its done criteria in a 5-minute run.

The benchmark (``swarm.bench.chaos``) launches plume-switching securely in real time
and kills or stops one member every 10-30 s from a fixed seed; with ``--check`` it
exits 1 when a done criterion fails (a killed member not restarted, a process left
behind, the source not located, a process's memory grown > 10 % after its first
minute, a router kill's gap > 1 s with two routers). SWARM_CHAOS_MINUTES runs it
shorter (at least 1.2) while developing; CI runs the 5 minutes.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest

MINUTES = float(os.environ.get("SWARM_CHAOS_MINUTES", "5"))
SEED = 1  # kills each router, agents, the fleet and the plume server in 5 min

pytestmark = [pytest.mark.integration, pytest.mark.system,
              pytest.mark.timeout(int(MINUTES * 60 + 480))]


def test_chaos_run_passes_its_done_criteria(tmp_path):
    out = tmp_path / "chaos"
    cmd = [sys.executable, "-m", "swarm", "bench", "chaos", "--minutes", str(MINUTES),
           "--seed", str(SEED), "--out", str(out), "--check"]
    t0 = time.monotonic()
    with open(tmp_path / "chaos.log", "w") as log:
        proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT,
                                start_new_session=True,
                                env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        code = proc.wait(timeout=MINUTES * 60 + 420)
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGINT)  # the bench stops its launch, which lands
        proc.wait(timeout=150)
        raise
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    text = (tmp_path / "chaos.log").read_text(errors="replace")
    print(text[-6000:], f"\nwall {time.monotonic() - t0:.0f} s")
    assert code == 0, text[-4000:]
    fig = json.loads((out / "chaos.json").read_text())
    # Not passed for want of chaos: members were killed, seen dead and restarted.
    assert fig["kills"] >= 1 and fig["restarts"] >= fig["kills"], fig["faults"]
    assert fig["located"] is True and fig["leaked"] == []
    assert all(v["ok"] is not False for v in fig["verdicts"]), fig["verdicts"]
