"""`swarm bench launch` runs real launches and reads what they wrote."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

pytestmark = [pytest.mark.integration, pytest.mark.system]


def test_one_short_launch_is_reported_with_its_estimate(tmp_path):
    out = tmp_path / "bench"
    proc = subprocess.run(
        [sys.executable, "-m", "swarm", "bench", "launch", "--repeat", "1", "--duration", "40",
         "--time-scale", "2", "--window", "5", "--out", str(out)],
        capture_output=True, text=True, timeout=300, check=False)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    report = json.loads((out / "launches.json").read_text())
    (row,) = report["launches"]
    assert row["exit"] == 0
    summary = json.loads((out / "launch-00" / "summary.json").read_text())
    assert row["located"] == summary["located"]
    assert row["estimate_error_m"] == summary["estimate_error_m"]
    # Every agent keeps an estimate: after 40 s the swarm has declared one.
    assert summary["source_estimate"] is not None
    assert "settled 0 of 1" in proc.stdout or "settled 1 of 1" in proc.stdout
