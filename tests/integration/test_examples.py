"""The scripts in examples/ still run as a user runs them: real processes, short durations.

Each example runs as its own process (``python examples/X.py --seconds S``) beside
what it needs, started as a user would start it: a vehicle (`swarm vehicle`), or
one secure launch (`swarm launch plume-switching --absent 2`) shared by the two
examples that need a running swarm. Each test checks the example's exit code and
what it printed: a position that moved as commanded, states heard from each agent,
a joined agent's states, final errors that are numbers.
"""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import Procs, wait_until

from swarm.app.processes import free_udp_base

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


def run_example(name: str, *args: str, timeout_s: float = 60.0) -> str:
    """Run examples/name with args to its end; its stdout (exit code 0 asserted)."""
    proc = subprocess.Popen([sys.executable, str(EXAMPLES / name), *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        out, err = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)  # with whatever the example started
        out, err = proc.communicate()
        raise AssertionError(
            f"{name} ran over {timeout_s} s:\n{out[-2000:]}\n{err[-2000:]}") from None
    print(out)  # shown with -s, and with a failure
    assert proc.returncode == 0, f"{name} exited {proc.returncode}:\n{out[-2000:]}\n{err[-3000:]}"
    return out


@pytest.mark.system
def test_new_policy_prints_the_final_error_of_each_method():
    out = run_example("new_policy.py", "--seconds", "120")
    errors = dict(re.findall(r"^\s*(\S+): final error\s+(\S+) m after 120 s", out, re.M))
    assert set(errors) == {"upwind-to-best", "paper-consensus+"}, out
    assert all(math.isfinite(float(e)) for e in errors.values()), out
    # The agents start 15-25 m from the source; the example's policy finds it.
    assert float(errors["upwind-to-best"]) < 5.0, out


@pytest.mark.integration
@pytest.mark.system
@pytest.mark.parametrize("who_starts", ["user", "example"])
def test_fly_one_vehicle_moves_it_as_commanded(tmp_path, who_starts):
    base = free_udp_base(1)
    procs = Procs(tmp_path)
    try:
        if who_starts == "user":
            procs.start("vehicle", "swarm", "vehicle", "--id", "1", "--port-base", str(base),
                        "--drift", "zero", "--disturbance", "zero", "--gcs", "None")
        extra = ["--start-vehicle"] if who_starts == "example" else []
        out = run_example("fly_one_vehicle.py", "--port-base", str(base), "--seconds", "2",
                          "--vn", "2", "--ve", "-1", *extra)
        if who_starts == "user":
            assert procs.interrupt("vehicle") == 0, procs.log("vehicle")
        else:  # the example stopped its vehicle with SIGINT
            assert "vehicle exited 0" in out, out
    finally:
        procs.cleanup()
    assert "mode OFFBOARD" in out and "landing, mode AUTO.LAND" in out, out
    climbed = re.search(r"took off: (\S+) m up", out)
    assert climbed and 4.5 <= float(climbed[1]) <= 5.5, out
    # the leg flies at the take-off altitude (5 m by default), held by the setpoints
    heights = [float(h) for h in re.findall(r"altitude\s+(\S+) m$", out, re.M)]
    assert len(heights) >= 3 and all(4.5 <= h <= 5.5 for h in heights), out
    moved = re.search(r"landed and disarmed; the leg moved (\S+) m north, (\S+) m east", out)
    assert moved, out
    north, east = float(moved[1]), float(moved[2])
    # 2 s at (2, -1) m/s, give or take the setpoint loop's last period.
    assert 3.0 < north < 5.0 and -2.5 < east < -1.4, out


@pytest.fixture(scope="module")
def launch(tmp_path_factory):
    """A secure plume-switching launch with agent 2 left out, flying once yielded: its
    run directory."""
    tmp = tmp_path_factory.mktemp("examples-launch")
    run = tmp / "run"
    procs = Procs(tmp)
    procs.start("launch", "swarm", "launch", "plume-switching", "--absent", "2",
                "--duration", "120", "--time-scale", "1", "--restart", "no",
                "--out", str(run))
    try:
        def join_info() -> dict | None:
            try:
                return json.loads((run / "launch.json").read_text())
            except (OSError, ValueError):  # not written yet, or half-written
                return None

        assert wait_until(lambda: join_info() is not None, 60.0, 0.2), procs.log("launch")
        epoch = join_info()["epoch"]
        # Past sim t = 1 s the agents that started are flying and publishing.
        assert wait_until(lambda: time.time() > epoch + 1.0, 60.0, 0.2)
        assert procs.procs["launch"].poll() is None, procs.log("launch")
        yield run
        assert procs.interrupt("launch", timeout_s=30.0) == 0, procs.log("launch")[-3000:]
    finally:
        procs.cleanup()


@pytest.mark.integration
@pytest.mark.system
def test_watch_swarm_prints_every_flying_agent(launch):
    out = run_example("watch_swarm.py", "--launch", str(launch), "--seconds", "5")
    counts = re.search(r"states received per agent: (.*); dropped", out)
    assert counts, out
    heard = {int(i): int(n) for i, n in re.findall(r"(\d+): (\d+)", counts[1])}
    assert set(heard) == {1, 3, 4} and min(heard.values()) > 10, out  # 2 is absent
    assert re.search(r"agent 3\s+t\s+\S+ s\s+north\s+\S+ m", out), out


@pytest.mark.integration
@pytest.mark.system
def test_join_agent_flies_the_absent_agent_with_the_launch(launch):
    out = run_example("join_agent.py", str(launch), "--id", "2", "--seconds", "6",
                      timeout_s=90.0)
    positions = [(float(n), float(e)) for n, e in
                 re.findall(r"agent 2\s+t\s+\S+ s\s+north\s+(\S+) m\s+east\s+(\S+) m", out)]
    assert len(positions) >= 3, out
    assert math.dist(positions[0], positions[-1]) > 0.5, out  # it flew, not sat
    heard = re.search(r"agent 2 exited 0; (\d+) of its states heard", out)
    assert heard and int(heard[1]) > 20, out
