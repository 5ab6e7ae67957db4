"""docker-compose.yml in a real Docker engine: build, up, locate the source, down.

Where an engine answers (``docker info``) and Compose is installed, this builds
the image (on the local base of ``docker_base.py`` when no registry is
reachable, or on ``$ODOR_SWARM_BASE_IMAGE``), starts the default swarm with
``up`` under a project name of its own, reads the swarm from the host over the
router's published port as the read-only ``viewer`` (its certificate copied out
of the ``creds`` volume that the credentials service wrote), waits until every
agent is within the success radius of the source, stops the services with
Compose (SIGINT, the file's stop_signal) and checks that every container exited
0, then removes the project's containers, network, volumes and image. Where it
runs, the emulation of the same (``test_compose.py::...converge``) is skipped.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import time
import uuid

import numpy as np
import pytest
from conftest import free_tcp_port
from docker_base import build_base_image, compose_command, engine_unavailable
from test_compose import COMPOSE_FILE, LatestStates, environment, load_services

from swarm.app.scenarios import load_scenario
from swarm.net.messages import AgentState
from swarm.net.netconfig import NetworkConfig
from swarm.net.zenoh_transport import ZenohTransport

pytestmark = [pytest.mark.integration, pytest.mark.system]

TIME_SCALE = 2.0
STARTUP_S = 30.0  # wall s from `up` to sim t = 0: containers start and arm first
DEADLINE_SIM_S = 170.0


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
                 "ROUTER_PORT": str(router_port)}
    # An image of the test's own, so that removing it leaves a user's odor-swarm:latest be.
    image = {"SWARM_IMAGE": f"{project}:latest"}
    env = {**os.environ, **image, **variables}
    compose = [*compose_command(), "-f", str(COMPOSE_FILE), "-p", project]
    services = load_services(variables)
    sc = load_scenario(environment(services["agent1"])["SCENARIO"])
    ids = list(range(1, sc.n_agents + 1))
    target = np.array(sc.plume.source, dtype=float)
    offsets = np.array(sc.offsets(), dtype=float)
    try:
        t0 = time.monotonic()
        # `build` needs no run-time variable: run it without them.
        plain = {**{k: v for k, v in os.environ.items() if k not in variables}, **image}
        _run([*compose, "build", "--build-arg", f"BASE_IMAGE={base}"], 1200, plain)
        built_s = time.monotonic() - t0
        epoch = time.time() + STARTUP_S  # the build's time must not eat the start delay
        env["SWARM_EPOCH"] = f"{epoch:.3f}"
        _run([*compose, "up", "-d"], 300, env)
        creds = tmp_path / "creds"
        cid = _run([*compose, "ps", "-a", "-q", "credentials"], 60, env).strip()
        _run(["docker", "cp", f"{cid}:/app/creds", str(creds)], 60)
        latest = LatestStates()

        def located() -> bool:
            states = latest.states
            if sorted(states) != ids:
                return False
            stamps = [states[i].stamp for i in ids]
            if max(stamps) - min(stamps) > 1.0:
                return False
            pos = np.array([states[i].position for i in ids]) - offsets
            return bool((np.linalg.norm(pos - target, axis=1) < sc.success_radius_m).all())

        network = NetworkConfig(mode="client", connect=[f"tls/127.0.0.1:{router_port}"],
                                credentials=creds, identity="viewer")
        with ZenohTransport(network, watch_all_alive=False) as transport:
            transport.subscribe(transport.keys.all_states(), AgentState, latest.on_state)
            deadline = epoch + DEADLINE_SIM_S / TIME_SCALE
            done = False
            while not done and time.time() < deadline:
                with latest.cond:
                    done = latest.cond.wait_for(located, timeout=1.0)
            stamp = max((s.stamp for s in latest.states.values()), default=float("nan"))
        logs = "" if done else _run([*compose, "logs", "--tail", "15"], 60, env)
        assert done, f"not located by sim t = {DEADLINE_SIM_S} s (latest {stamp:.1f} s)\n{logs}"
        print(f"docker compose: image built in {built_s:.0f} s; located at sim t = {stamp:.1f} s")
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
        shutil.rmtree(tmp_path / "creds", ignore_errors=True)
