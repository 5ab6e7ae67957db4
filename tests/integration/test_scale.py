"""Many agents over processes: `swarm launch scale-consensus --agents N` in real time.

N agent processes, fleet processes of up to 32 simulating their N vehicles (N
MAVLink endpoints, signed), the router with its ACL for an N-node spanning tree, and the
recording launcher, on this machine's cores, at the scenario's 20 Hz control and
200 Hz physics. The batch simulator runs the same scenario beside it; the test
prints both and asserts that every member flew to the end and that the swarm
gathered on the reference (bounds below; the measured figures are in
docs/benchmarks.md, "Scale").
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from swarm.app.rundir import summary_of
from swarm.app.scenarios import load_scenario
from swarm.sim.simulator import simulate

# Above the launch's own 600 s limit (subprocess.run below), so that one speaks first.
pytestmark = [pytest.mark.integration, pytest.mark.system, pytest.mark.timeout(900)]

# 32 in CI, as issue 9 asks. An earlier CI run of 32 starved the fleet process for
# 1-1.6 s at a time and the swarm did not gather; since then the launcher runs agents of
# swarms above 8 at a lower CPU priority (launcher.agent_niceness), so the vehicles and
# the router, which every agent waits on, keep their rate. Measured with two busy loops
# beside it: 0.029 m at the end (0.032 m without the lower priority). SWARM_SCALE_AGENTS
# sets another size.
AGENTS = int(os.environ.get("SWARM_SCALE_AGENTS", "32"))
DURATION_S = 60.0


def test_many_agents_over_processes_gather_on_the_reference(tmp_path):
    out = tmp_path / "run"
    run = subprocess.run([sys.executable, "-m", "swarm", "launch", "scale-consensus",
                          "--agents", str(AGENTS), "--duration", repr(DURATION_S),
                          "--time-scale", "1", "--out", str(out)],
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    # A member that dies is restarted (the launcher's supervisor); none may stay dead.
    assert summary["dead_at_end"] == [], summary["deaths"]
    assert len(summary["deaths"]) <= 2, summary["deaths"]
    recorded = summary["states_recorded"]
    assert len(recorded) == AGENTS and min(int(v) for v in recorded.values()) > 400, recorded
    # The fleet processes (one per launcher.FLEET_SIZE vehicles) carried every vehicle:
    # N endpoints answered their agents.
    fleet_log = "".join(p.read_text() for p in sorted((out / "logs").glob("vehicles*.log")))
    assert all(f"vehicle {i} stopped" in fleet_log for i in range(1, AGENTS + 1))

    sc = load_scenario("scale-consensus", agents=AGENTS, duration_s=DURATION_S)
    batch = summary_of(simulate(sc))
    z = np.load(out / "timeseries.npz")
    start = np.linalg.norm(np.array(sc.initial_positions) - np.array(sc.reference), axis=1)
    final = np.array(summary["final_distance_to_source_m"])
    last = z["t"] >= z["t"][-1] - 10.0
    err = np.linalg.norm(z["x"][last] - np.array(sc.reference), axis=2).max(axis=1)
    print(f"{AGENTS} agents over processes: final max distance {final.max():.3f} m "
          f"(median over the last 10 s {np.median(err):.3f} m), first all within "
          f"{sc.success_radius_m} m at {summary['first_time_all_within_radius_s']} s, control "
          f"overruns {sum(v or 0 for v in summary['agent_overruns'].values())}; batch of the "
          "same scenario: final "
          f"{batch['final_tracking_error_m']:.4f} m, first within "
          f"{batch['first_time_all_within_radius_s']} s")
    # From up to 12 m away, the whole swarm gathered: median over the last 10 s of the
    # farthest agent's distance under 2 m (measured: 16 agents 0.025 m, 32 agents 0.057 m
    # on a quiet machine; the batch ends at 0.009 m).
    assert start.max() > 8.0
    assert np.median(err) < 2.0, err
