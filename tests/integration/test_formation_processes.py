"""plume-formation over processes: one decision for the formation, the line at the source.

The pinned agent decides from every member's readings (carried in their
AgentState: concentration, sampled_at, detected), the others fly the reference
it publishes, each agent in its own process with its own vehicle, over a secure
launch. Checked on the run directory the launch writes: the members agree on the
formation's centre (a line abreast), and the whole line came within the success
radius of the source.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

pytestmark = [pytest.mark.integration, pytest.mark.system]


def test_plume_formation_over_processes_forms_a_line_at_the_source(tmp_path):
    out = tmp_path / "run"
    run = subprocess.run([sys.executable, "-m", "swarm", "launch", "plume-formation",
                          "--duration", "150", "--time-scale", "2", "--out", str(out)],
                         capture_output=True, text=True, timeout=400)
    assert run.returncode == 0, run.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    z = np.load(out / "timeseries.npz")
    centre = z["x"] - z["offsets"]  # (T, N, 2): each member's idea of the centre
    # Median over the last 20 s: a reference jump moves the line for a moment (up to
    # 3.7 m of spread seen under CI load), a line that never forms stays apart (7.5 m).
    last = z["t"] >= z["t"][-1] - 20.0
    spread = float(np.median(np.ptp(centre[last], axis=1).max(axis=1)))
    print(f"plume-formation over processes: median spread (last 20 s) {spread:.2f} m, "
          "first all within "
          f"{summary['success_radius_m']} m at {summary['first_time_all_within_radius_s']} s, "
          f"final distances {summary['final_distance_to_source_m']}")
    assert spread < 2.0, spread  # measured 0.04-0.09 m at the end, 0.93 m under CI load
    # Measured 39.7-49.1 s on a quiet machine; in one CI run the line surged slowly and
    # was 6.1 m out at 95 s: 150 s leaves room for a slow search, as the batch's 68.4 s.
    assert summary["first_time_all_within_radius_s"] is not None, summary
    assert max(summary["final_distance_to_source_m"]) < 2 * summary["success_radius_m"]
