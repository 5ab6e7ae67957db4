"""`swarm bench scale` end to end: a small swarm of real processes against the batch."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import pytest

pytestmark = [pytest.mark.integration, pytest.mark.system]


def test_bench_scale_prints_both_runs_their_ratios_and_the_cpu_by_process(tmp_path):
    out = tmp_path / "bench"
    run = subprocess.run([sys.executable, "-m", "swarm", "bench", "scale", "--agents", "3",
                          "--duration", "12", "--out", str(out)],
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-3000:]
    for line in ("farthest agent's error at the end", "first all within the radius",
                 "control overruns:", "issue 9's target:"):
        assert line in run.stdout, run.stdout
    report = json.loads((out / "scale.json").read_text())
    assert report["agents"] == 3
    for run_name in ("batch", "processes"):
        figures = report[run_name]
        assert all(math.isfinite(figures[k]) for k in
                   ("final_m", "window_median_m", "window_rms_m")), figures
    # The same scenario, flown over processes: its steady error is of the batch's order.
    assert 0.2 < report["comparison"]["ratios"]["window_rms_m"] < 5.0, report
    # Every kind of process was sampled over the steady window, the agents one by one.
    assert report["cpu_processes"].get("agents") == 3, report["cpu_processes"]
    assert report["cpu_processes"].get("vehicles") == 1, report["cpu_processes"]
    assert report["cpu_processes"].get("router") == 1, report["cpu_processes"]
    assert 0 < report["cpu_share"]["agents"] < 3.0, report["cpu_share"]
    assert report["processes"]["agents"] == 3  # every agent flew to the end
    # Every agent timed the positions it flew on; 3 agents leave the fleet its core, so
    # the median tick flies on one at most about a telemetry period (33 ms) old.
    age = report["position_age"]
    assert age["agents"] == 3 and age["p50_ms"] <= 40.0, age
    assert "positions the agents flew on, age at the tick since read" in run.stdout
    assert (out / "scale.png").stat().st_size > 10_000
    assert (out / "launch" / "summary.json").exists()
