"""docker-compose.yml in a real Docker engine: build, up, locate the source, down.

Where an engine answers (``docker info``) and Compose is installed, this builds
the image (on the local base of ``docker_base.py`` when no registry is
reachable, or on ``$ODOR_SWARM_BASE_IMAGE``), starts the default swarm with
``up`` under a project name of its own, waits for the recorder service to end
the run (it exits when the scenario's time is up, having written
runs/compose-EPOCH from its recording), copies that run directory out of the
``runs`` volume and checks that every agent was within the success radius of
the source at some time and that run.mcap holds every agent's states; then
stops the services with Compose (SIGINT, the file's stop_signal), checks that
every container exited 0, and removes the project's containers, network,
volumes and image. Where it
runs, the emulation of the same (``test_compose.py::...converge``) is skipped.
"""

from __future__ import annotations

import json
import os
import subprocess
import time
import uuid

import pytest
from conftest import free_tcp_port
from docker_base import build_base_image, compose_command, engine_unavailable
from test_compose import COMPOSE_FILE, environment, load_services

from swarm.app.recording import read_recording
from swarm.app.scenarios import load_scenario

# Its own limits add up to about 40 min (the image build alone may take 20).
pytestmark = [pytest.mark.integration, pytest.mark.system, pytest.mark.timeout(3600)]

TIME_SCALE = 2.0
STARTUP_S = 30.0  # wall s from `up` to sim t = 0: containers start and arm first


def _run(argv: list[str], timeout: float, env: dict[str, str] | None = None) -> str:
    run = subprocess.run(argv, capture_output=True, text=True, timeout=timeout,
                         cwd=COMPOSE_FILE.parent, env=env, stdin=subprocess.DEVNULL)
    assert run.returncode == 0, f"{' '.join(argv)} ({run.returncode}):\n{run.stderr[-3000:]}"
    return run.stdout


def test_docker_compose_up_locates_the_source_and_stops_clean(tmp_path):
    reason = engine_unavailable()
    if reason is not None:
        pytest.skip(reason)
    base = os.environ.get("ODOR_SWARM_BASE_IMAGE") or build_base_image()
    project = f"odorswarmtest{uuid.uuid4().hex[:8]}"
    router_port = free_tcp_port()
    epoch = time.time() + STARTUP_S
    variables = {"SWARM_EPOCH": f"{epoch:.3f}", "TIME_SCALE": f"{TIME_SCALE:g}",
                 "ROUTER_PORT": str(router_port), "FOXGLOVE_PORT": str(free_tcp_port())}
    # An image of the test's own, so that removing it leaves a user's odor-swarm:latest be.
    image = {"SWARM_IMAGE": f"{project}:latest"}
    env = {**os.environ, **image, **variables}
    compose = [*compose_command(), "-f", str(COMPOSE_FILE), "-p", project]
    services = load_services(variables)
    sc = load_scenario(environment(services["agent1"])["SCENARIO"])
    ids = list(range(1, sc.n_agents + 1))
    try:
        t0 = time.monotonic()
        # `build` needs no run-time variable: run it without them.
        plain = {**{k: v for k, v in os.environ.items() if k not in variables}, **image}
        _run([*compose, "build", "--build-arg", f"BASE_IMAGE={base}"], 1200, plain)
        built_s = time.monotonic() - t0
        epoch = time.time() + STARTUP_S  # the build's time must not eat the start delay
        env["SWARM_EPOCH"] = f"{epoch:.3f}"
        _run([*compose, "up", "-d"], 300, env)
        # The recorder exits 0 once the scenario's time is up, its run directory written.
        recorder = _run([*compose, "ps", "-a", "-q", "recorder"], 60, env).strip()

        def recorder_state() -> dict:
            return json.loads(_run(["docker", "inspect", "-f", "{{json .State}}", recorder], 60))

        deadline = epoch + sc.duration_s / TIME_SCALE + 120.0
        while recorder_state()["Status"] != "exited" and time.time() < deadline:
            time.sleep(2.0)
        state = recorder_state()
        logs = _run([*compose, "logs", "--tail", "20"], 60, env)
        assert state["Status"] == "exited" and state["ExitCode"] == 0, (state, logs)
        run = tmp_path / "run"
        _run(["docker", "cp", f"{recorder}:/app/runs/compose-{epoch:.3f}", str(run)], 60)
        summary = json.loads((run / "summary.json").read_text())
        located_at = summary["first_time_all_within_radius_s"]
        print(f"docker compose: image built in {built_s:.0f} s; every agent within "
              f"{sc.success_radius_m} m of the source at sim t = {located_at} s; final "
              f"distances {summary['final_distance_to_source_m']}")
        assert located_at is not None, (summary, logs)
        rec = read_recording(run / "run.mcap")
        assert sorted(rec.states) == ids, sorted(rec.states)
        _run([*compose, "stop"], 120, env)
        codes = {}
        for container in _run([*compose, "ps", "-a", "-q"], 60, env).split():
            state = json.loads(_run(["docker", "inspect", "-f", "{{json .State}}", container], 60))
            name = _run(["docker", "inspect", "-f", "{{.Name}}", container], 60).strip()
            codes[name] = state["ExitCode"]
        assert len(codes) == len(services), codes
        assert all(code == 0 for code in codes.values()), codes
    finally:
        subprocess.run([*compose, "down", "-v", "--rmi", "all", "--remove-orphans"],
                       capture_output=True, cwd=COMPOSE_FILE.parent, env=env, timeout=300)
