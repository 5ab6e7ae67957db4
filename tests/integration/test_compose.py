"""docker-compose.yml, run without Docker: every service's command as a local process.

Where no Docker engine runs (docs/architecture.md, "Containers"; with one,
``test_compose_docker.py`` runs the file for real), this test does what Compose
would do, with plain processes on 127.0.0.1:

- parse the file (PyYAML expands the anchors and the ``<<:`` merge keys) and
  interpolate ``${VAR...}`` from the variables this test chooses, as Compose
  does from the shell (``$$`` becomes ``$``);
- for each service run its ``sh -c`` command with /bin/sh, its ``environment``
  merged into this process's, in ``depends_on`` order, waiting for a dependency
  to pass its own ``healthcheck`` command where the file asks for
  ``service_healthy``, and to exit 0 where it asks for
  ``service_completed_successfully`` (the one-shot credentials service);
- give each named volume a local directory, and rewrite the container path of
  each mount (``creds:/app/creds``) to it in the service's command, environment
  and healthcheck, so the services share files as their containers would;
- then check that the swarm converges on the scenario's target, that every
  service passes its healthcheck, and that SIGINT (the file's stop_signal)
  stops every process with exit code 0, agents first as ``compose down`` does.

Not emulated: restart policies (any early exit fails the test), published
ports, init, read-only mounts (``:ro``; the files' owner and mode are checked
instead), and the image itself (the processes use this interpreter and its
installed ``swarm``).

Also checked: Compose interpolates the whole file for every command (``build``
and ``down`` included), so the file must interpolate with no run-time variable
set, while each service that keeps the swarm's clock refuses, in its own
container, to start without SWARM_EPOCH (its command exits non-zero naming it).
Where a ``docker-compose`` binary or ``docker`` with the compose plugin exists,
``config -q`` (which needs no engine) checks the same with Compose itself.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from graphlib import TopologicalSorter
from pathlib import Path
from typing import IO, Any

import numpy as np
import pytest
from conftest import free_tcp_port, wait_until
from docker_base import compose_command, engine_unavailable

from swarm.app.launcher import free_udp_base
from swarm.app.scenarios import load_scenario
from swarm.net.keys import KeySpace
from swarm.net.messages import AgentState
from swarm.net.netconfig import MESH_LEASE_MS, NetworkConfig
from swarm.net.router import READY_PREFIX
from swarm.net.zenoh_transport import ZenohTransport

yaml = pytest.importorskip("yaml")  # PyYAML: only this test needs it

COMPOSE_FILE = Path(__file__).resolve().parents[2] / "docker-compose.yml"

TIME_SCALE = 2.0  # sim s per wall s: the 170 s deadline is 85 s of wall time (at 3 the
# 10 processes of a busy 2-core VM fell behind their loops and the search with them)
STARTUP_S = 10.0  # wall s from launch to sim t = 0 (the test's SWARM_EPOCH)
DEADLINE_SIM_S = 170.0  # converged by this sim time (the scenario lasts 180 s; seen: 66-109 s)
HEALTHY_TIMEOUT_S = 30.0  # wall s for a dependency to pass its healthcheck

# Compose's interpolation: $$, ${VAR}, ${VAR:-default}, ${VAR-default},
# ${VAR:?error}, ${VAR?error}, ${VAR:+alt}, ${VAR+alt} and $VAR.
_INTERPOLATION = re.compile(
    r"\$(?:(?P<escaped>\$)"
    r"|\{(?P<braced>[A-Za-z_][A-Za-z0-9_]*)(?:(?P<op>:?[-?+])(?P<arg>[^}]*))?\}"
    r"|(?P<named>[A-Za-z_][A-Za-z0-9_]*)"
    r"|(?P<invalid>))"
)

# Service names used as host names ("tcp/router:7447", "vehicle${AGENT_ID}:14580").
# In Compose they resolve through Docker's embedded DNS on the project network;
# here no Docker DNS exists and every service runs on this host's loopback, so
# each such host becomes 127.0.0.1. The port numbers stay as the file computes
# them: one machine can hold them all because agent i and vehicle i use
# PORT_BASE+i-1 and PORT_BASE+40+i-1 (PX4 SITL's per-instance ports).
_SERVICE_HOST = re.compile(
    r"(?<![\w.$-])(?:router(?:-\d+)?|plume|(?:agent|vehicle)(?:\d+|\$\{AGENT_ID\}|\$AGENT_ID))(?=:)"
)
# Every host the commands name, to prove no service name escaped the mapping above.
_HOST_IN_COMMAND = re.compile(
    r"(?:tcp/|--(?:vehicle|target|listen|mavlink-listen)[ =][\"']?)([^\s:/\"']+):"
)
_LOCAL_HOSTS = {"127.0.0.1", "0.0.0.0"}


class ComposeError(ValueError):
    """The compose file uses something this emulation does not know, or lacks a variable."""


def interpolate(value: Any, variables: dict[str, str]) -> Any:
    """Compose's variable interpolation over every string of a parsed file."""
    if isinstance(value, dict):
        return {k: interpolate(v, variables) for k, v in value.items()}
    if isinstance(value, list):
        return [interpolate(v, variables) for v in value]
    if not isinstance(value, str):
        return value

    def substitute(m: re.Match[str]) -> str:
        if m["escaped"]:
            return "$"
        if m["invalid"] is not None:
            raise ComposeError(f"invalid interpolation format in {value!r} (use $$ for a $)")
        name = m["braced"] or m["named"]
        op, arg = m["op"], m["arg"] or ""
        current = variables.get(name)
        missing = current is None or (op is not None and op.startswith(":") and current == "")
        if op in ("-", ":-"):
            return arg if missing else current
        if op in ("?", ":?"):
            if missing:
                raise ComposeError(f"required variable {name} is missing a value: {arg}")
            return current
        if op in ("+", ":+"):
            return "" if missing else arg
        return current or ""

    return _INTERPOLATION.sub(substitute, value)


def local_hosts(text: str) -> str:
    return _SERVICE_HOST.sub("127.0.0.1", text)


def parse_seconds(text: str | int | float) -> float:
    """A Compose duration ('1m30s', '2s', '500ms') in seconds."""
    if isinstance(text, int | float):
        return float(text)
    units = {"h": 3600.0, "m": 60.0, "s": 1.0, "ms": 1e-3, "us": 1e-6}
    parts = re.findall(r"(\d+(?:\.\d+)?)(ms|us|h|m|s)", text)
    if not parts or "".join(n + u for n, u in parts) != text:
        raise ComposeError(f"bad duration {text!r}")
    return sum(float(n) * units[u] for n, u in parts)


def load_services(variables: dict[str, str]) -> dict[str, dict[str, Any]]:
    """The interpolated services of docker-compose.yml, anchors and merge keys expanded."""
    document = yaml.safe_load(COMPOSE_FILE.read_text())
    return interpolate(document["services"], variables)


def environment(service: dict[str, Any]) -> dict[str, str]:
    env = service.get("environment") or {}
    if isinstance(env, list):
        env = dict(item.split("=", 1) if "=" in item else (item, None) for item in env)
    return {k: str(v) for k, v in env.items() if v is not None}


def shell_script(service: dict[str, Any]) -> str:
    """The script of a ``command: [sh, -c, SCRIPT]`` service (the only form used)."""
    command = service["command"]
    if not (isinstance(command, list) and len(command) == 3 and command[:2] == ["sh", "-c"]):
        raise ComposeError(f"command must be [sh, -c, SCRIPT], got {command!r}")
    return command[2]


def dependencies(service: dict[str, Any]) -> dict[str, str]:
    deps = service.get("depends_on") or {}
    if isinstance(deps, list):
        return dict.fromkeys(deps, "service_started")
    conditions = {name: spec.get("condition", "service_started") for name, spec in deps.items()}
    for name, condition in conditions.items():
        if condition not in ("service_started", "service_healthy",
                             "service_completed_successfully"):
            raise ComposeError(f"depends_on {name}: condition {condition!r} is not emulated")
    return conditions


def mounts(service: dict[str, Any]) -> list[tuple[str, str]]:
    """(volume name, container path) of a service's named-volume mounts, longest path first."""
    found = []
    for spec in service.get("volumes") or []:
        if not isinstance(spec, str) or spec.count(":") not in (1, 2):
            raise ComposeError(f"volume {spec!r}: only NAME:PATH[:MODE] is emulated")
        name, path = spec.split(":")[:2]
        if name.startswith((".", "/")):
            raise ComposeError(f"volume {spec!r}: bind mounts are not emulated")
        found.append((name, path))
    return sorted(found, key=lambda m: -len(m[1]))


class LocalCompose:
    """The services of the file as local processes, each in its own session."""

    def __init__(self, services: dict[str, dict[str, Any]], log_dir: Path) -> None:
        self.services = services
        self.log_dir = log_dir
        self.volume_dir = log_dir / "volumes"
        self.procs: dict[str, subprocess.Popen[bytes]] = {}
        bindir = str(Path(sys.executable).parent)
        self.base_env = {
            **os.environ,
            # `swarm` and `python` of the interpreter running the tests, as the
            # image has them on its PATH.
            "PATH": bindir + os.pathsep + os.environ.get("PATH", ""),
            "PYTHONUNBUFFERED": "1",  # the image's ENV
        }

    def local_paths(self, name: str, text: str) -> str:
        """text with service name's mount points rewritten to the volumes' local directories."""
        for volume, path in mounts(self.services[name]):
            local = self.volume_dir / volume
            local.mkdir(parents=True, exist_ok=True, mode=0o700)
            text = re.sub(re.escape(path) + r"(?=/|\b|$)", str(local), text)
        return text

    def env(self, name: str) -> dict[str, str]:
        own = {k: self.local_paths(name, v) for k, v in environment(self.services[name]).items()}
        return {**self.base_env, **own}

    def log(self, name: str) -> str:
        path = self.log_dir / f"{name}.log"
        return path.read_text(errors="replace") if path.exists() else ""

    def tail(self, name: str, chars: int = 1500) -> str:
        return f"--- {name} ---\n{self.log(name)[-chars:]}"

    def start(self, name: str) -> None:
        script = self.local_paths(name, local_hosts(shell_script(self.services[name])))
        strays = set(_HOST_IN_COMMAND.findall(script)) - _LOCAL_HOSTS
        assert not strays, f"{name}: hosts {strays} not mapped to loopback in {script!r}"
        log: IO[bytes] = open(self.log_dir / f"{name}.log", "wb")  # noqa: SIM115
        with log:
            self.procs[name] = subprocess.Popen(
                ["/bin/sh", "-c", script], stdout=log, stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL, env=self.env(name), start_new_session=True,
            )

    def _healthcheck_argv(self, name: str) -> list[str]:
        test = self.services[name]["healthcheck"]["test"]
        if isinstance(test, str):
            test = ["CMD-SHELL", test]
        if test[0] == "CMD":
            return [self.local_paths(name, local_hosts(arg)) for arg in test[1:]]
        if test[0] == "CMD-SHELL":
            return ["/bin/sh", "-c", self.local_paths(name, local_hosts(test[1]))]
        raise ComposeError(f"{name}: healthcheck test {test!r} is not emulated")

    def healthchecks(self, names: list[str]) -> dict[str, tuple[int, str]]:
        """Run the services' healthcheck tests once, concurrently, as Docker would in
        each container: name -> (exit code, output)."""
        running = {
            name: subprocess.Popen(self._healthcheck_argv(name), env=self.env(name),
                                   stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                   stdin=subprocess.DEVNULL)
            for name in names
        }
        results = {}
        for name, proc in running.items():
            timeout = parse_seconds(self.services[name]["healthcheck"].get("timeout", "30s"))
            try:
                out, _ = proc.communicate(timeout=timeout + 5.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                out, _ = proc.communicate()
            results[name] = (proc.returncode, out.decode(errors="replace"))
        return results

    def wait_healthy(self, name: str, timeout_s: float) -> None:
        proc = self.procs[name]
        last: dict[str, tuple[int, str]] = {}

        def healthy() -> bool:
            assert proc.poll() is None, f"{name} exited with {proc.returncode}\n{self.tail(name)}"
            last.update(self.healthchecks([name]))
            return last[name][0] == 0

        if not wait_until(healthy, timeout_s, step_s=0.2):
            raise AssertionError(f"{name} not healthy in {timeout_s} s: {last.get(name)}\n"
                                 f"{self.tail(name)}")

    def wait_completed(self, name: str, timeout_s: float) -> None:
        try:
            code = self.procs[name].wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            raise AssertionError(f"{name} still running after {timeout_s} s\n"
                                 f"{self.tail(name)}") from None
        assert code == 0, f"{name} exited with {code}\n{self.tail(name)}"

    def one_shots(self) -> set[str]:
        """Services others wait on to complete: their exit is not a failure."""
        return {dep for s in self.services.values() for dep, condition in dependencies(s).items()
                if condition == "service_completed_successfully"}

    def up(self) -> None:
        """Start every service after its dependencies, as `docker compose up` does."""
        graph = {name: dependencies(s) for name, s in self.services.items()}
        for name in TopologicalSorter({n: set(d) for n, d in graph.items()}).static_order():
            for dep, condition in graph[name].items():
                if condition == "service_healthy":
                    self.wait_healthy(dep, HEALTHY_TIMEOUT_S)
                elif condition == "service_completed_successfully":
                    self.wait_completed(dep, HEALTHY_TIMEOUT_S)
            self.start(name)
            if name.startswith("router"):
                ok = wait_until(lambda n=name: READY_PREFIX in self.log(n), HEALTHY_TIMEOUT_S)
                assert ok, f"{name} never said it was listening\n{self.tail(name)}"

    def exited(self) -> dict[str, int]:
        """Services that stopped (one-shots that completed with 0 do not count)."""
        return {n: p.returncode for n, p in self.procs.items() if p.poll() is not None
                and not (n in self.one_shots() and p.returncode == 0)}

    def stop(self, names: list[str]) -> dict[str, int | None]:
        """Each one's stop_signal, then its exit code within its stop_grace_period
        (None if it is still running then: cleanup() kills it)."""
        for name in names:
            if self.procs[name].poll() is None:
                sig = getattr(signal, self.services[name].get("stop_signal", "SIGTERM"))
                os.killpg(self.procs[name].pid, sig)
        codes: dict[str, int | None] = {}
        for name in names:
            grace = parse_seconds(self.services[name].get("stop_grace_period", "10s"))
            try:
                codes[name] = self.procs[name].wait(timeout=grace)
            except subprocess.TimeoutExpired:
                codes[name] = None
        return codes

    def cleanup(self) -> None:
        for proc in self.procs.values():
            try:
                os.killpg(proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            proc.wait()

    def leftovers(self) -> list[str]:
        """Names whose process group still has a member (start_new_session: pgid = pid)."""
        left = []
        for name, proc in self.procs.items():
            try:
                os.killpg(proc.pid, 0)
            except ProcessLookupError:
                continue
            left.append(name)
        return left


class LatestStates:
    """The newest AgentState of each agent, and a condition to wait on (zenoh threads write)."""

    def __init__(self) -> None:
        self.cond = threading.Condition()
        self.states: dict[int, AgentState] = {}

    def on_state(self, state: AgentState) -> None:
        with self.cond:
            held = self.states.get(state.agent_id)
            if held is None or state.stamp >= held.stamp:
                self.states[state.agent_id] = state
            self.cond.notify_all()


def _variables(router_port: int, port_base: int, epoch: float,
               foxglove_port: int = 8765, router2_port: int = 7448) -> dict[str, str]:
    """What a user would export before `docker compose up`; SCENARIO keeps the file's default."""
    return {
        "SWARM_EPOCH": f"{epoch:.3f}",
        "TIME_SCALE": f"{TIME_SCALE:g}",
        "ROUTER_PORT": str(router_port),
        "ROUTER2_PORT": str(router2_port),
        "PORT_BASE": str(port_base),
        "FOXGLOVE_PORT": str(foxglove_port),
    }


# The services that keep the swarm's clock (all but the router) and the check
# each one's command starts with, after Compose's interpolation ($$ -> $).
EPOCH_SERVICES = ["plume", "recorder",
                  *(f"{kind}{i}" for kind in ("vehicle", "agent") for i in range(1, 5))]
EPOCH_CHECK = (': "${SWARM_EPOCH:?set SWARM_EPOCH to the UNIX time of sim t = 0, '
               'e.g. \\$(date +%s)}";')


def _without_run_variables() -> dict[str, str]:
    """This process's environment minus the file's variables, as a shell would have it
    before `docker compose build`."""
    names = {"SWARM_EPOCH", "TIME_SCALE", "SCENARIO", "ROUTER_PORT", "ROUTER2_PORT", "PORT_BASE",
             "FOXGLOVE_PORT", "SWARM_IMAGE"}
    return {k: v for k, v in os.environ.items() if k not in names}


@pytest.mark.parametrize(
    ("text", "variables", "expected"),
    [
        ("a$$b $${X}", {}, "a$b ${X}"),
        ("${X}|$X", {"X": "1"}, "1|1"),
        ("${X}|$X", {}, "|"),
        ("${X:-d}|${X-d}", {}, "d|d"),
        ("${X:-d}|${X-d}", {"X": ""}, "d|"),
        ("${X:-d}|${X-d}", {"X": "v"}, "v|v"),
        ("${X?e}", {"X": ""}, ""),
        ("${X:+a}|${X+a}", {"X": ""}, "|a"),
        ("${X:?}", {"X": "v"}, "v"),
    ],
)
def test_interpolation_rules(text, variables, expected):
    """The emulation's interpolation follows Compose's (compose-spec, "Interpolation")."""
    assert interpolate(text, variables) == expected


@pytest.mark.parametrize(
    ("text", "variables"),
    [("${X:?need X}", {}), ("${X:?need X}", {"X": ""}), ("${X?need X}", {}),
     ("$(date)", {}), ("print $0", {})],
)
def test_interpolation_errors(text, variables):
    with pytest.raises(ComposeError):
        interpolate(text, variables)


def test_whole_file_interpolates_without_run_variables():
    """`docker compose build`, `config` and `down` interpolate every value of the
    file, extension fields included, before doing anything: with no SWARM_EPOCH
    (nor any other variable of the file) that must work."""
    document = yaml.safe_load(COMPOSE_FILE.read_text())
    for variables in ({}, _without_run_variables()):
        interpolated = interpolate(document, variables)  # raises ComposeError if it cannot
        for name, service in interpolated["services"].items():
            assert environment(service)["SWARM_EPOCH"] == "", name
            assert environment(service)["TIME_SCALE"] == "1", name


@pytest.mark.system
def test_docker_compose_config_without_run_variables():
    """The same with Compose itself (`config` parses and interpolates; no engine needed)."""
    command = compose_command()
    if command is None:
        pytest.skip("no docker-compose binary and no docker with the compose plugin on PATH "
                    "(docker exists but `docker compose version` fails)" if shutil.which("docker")
                    else "no docker-compose or docker binary on PATH")
    result = subprocess.run(
        [*command, "-f", str(COMPOSE_FILE), "config", "-q"], cwd=COMPOSE_FILE.parent,
        env=_without_run_variables(), capture_output=True, text=True,
        stdin=subprocess.DEVNULL, timeout=120,
    )
    assert result.returncode == 0, f"{' '.join(command)} config -q: {result.stderr}"


@pytest.mark.system
@pytest.mark.parametrize("unset", [False, True], ids=["empty", "unset"])
@pytest.mark.parametrize("name", EPOCH_SERVICES)
def test_service_without_epoch_fails_naming_it(name, unset, tmp_path):
    """Run without SWARM_EPOCH (Compose passes it on empty), a service's command must
    stop at once with one line naming SWARM_EPOCH, not start on a clock of its own."""
    sc = load_scenario("plume-consensus")
    variables = {"ROUTER_PORT": str(free_tcp_port()), "PORT_BASE": str(free_udp_base(sc.n_agents))}
    services = load_services(variables)
    compose = LocalCompose(services, tmp_path)
    env = compose.env(name)
    assert env["SWARM_EPOCH"] == ""
    if unset:
        del env["SWARM_EPOCH"]
    proc = subprocess.Popen(
        ["/bin/sh", "-c", local_hosts(shell_script(services[name]))], env=env,
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL,
        start_new_session=True, text=True,
    )
    try:
        out, err = proc.communicate(timeout=10.0)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, err = proc.communicate()
        pytest.fail(f"{name} ran without SWARM_EPOCH (killed after 10 s): {err[-1500:]}")
    assert proc.returncode != 0, name
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "SWARM_EPOCH" in lines[0], f"{name}: stderr {err!r}"
    assert "$(date +%s)" in lines[0], lines[0]
    assert out == "", name


def test_compose_file_layout():
    """The file's contract, without running anything."""
    services = load_services(_variables(7447, 14540, 0.0))
    agents = sorted(n for n in services if re.fullmatch(r"agent\d+", n))
    vehicles = sorted(n for n in services if re.fullmatch(r"vehicle\d+", n))
    assert set(services) == {"credentials", "router", "router-2", "plume", "recorder", *agents,
                             *vehicles}
    sc = load_scenario(environment(services["agent1"])["SCENARIO"])
    assert agents == [f"agent{i}" for i in range(1, sc.n_agents + 1)]
    assert vehicles == [f"vehicle{i}" for i in range(1, sc.n_agents + 1)]
    for name, service in services.items():
        env = environment(service)
        assert env["SWARM_EPOCH"] == "0.000" and env["TIME_SCALE"] == f"{TIME_SCALE:g}", name
        if name.startswith(("agent", "vehicle")):
            assert env["AGENT_ID"] == name.removeprefix("agent").removeprefix("vehicle"), name
        script = shell_script(service)
        # One command, the swarm process (exec: signals reach it), after the
        # epoch check in each service that keeps the swarm's clock.
        if name in EPOCH_SERVICES:
            assert script.startswith(EPOCH_CHECK + " exec swarm "), name
        else:
            assert script.startswith("exec swarm "), name
        assert "--multicast-scouting" not in script, name
        # Trust: no plain session, no unsigned link, credentials from the one-shot.
        assert "--insecure" not in script and "tcp/" not in script, name
        if name == "credentials":
            assert service["volumes"] == ["creds:/app/creds"], name  # the only writer
            assert service["restart"] == "no" and "healthcheck" not in service
            continue
        assert dependencies(service)["credentials"] == "service_completed_successfully", name
        assert "creds:/app/creds:ro" in service["volumes"], name
        # A mesh of two routers: router-2 connects to router, each with its own
        # certificate and the mesh's lease; every member is given both.
        if name == "router":
            assert '--credentials "${SWARM_CREDENTIALS}"' in script
            assert '--listen "tls/0.0.0.0:${ROUTER_PORT}"' in script
            assert "--connect" not in script and "--identity" not in script
        if name == "router-2":
            assert '--credentials "${SWARM_CREDENTIALS}" --identity router-2' in script
            assert ('--listen "tls/0.0.0.0:${ROUTER2_PORT}" --connect "tls/router:${ROUTER_PORT}"'
                    in script)
        if name.startswith("router"):
            assert f"--lease-ms {MESH_LEASE_MS}" in script, name
            assert service["restart"] == "on-failure", name
        both = '--connect "tls/router:${ROUTER_PORT}" --connect "tls/router-2:${ROUTER2_PORT}" '
        if name == "recorder":
            assert f'swarm view {both}--credentials "${{SWARM_CREDENTIALS}}"' in script
            assert '--record "/app/runs/compose-${SWARM_EPOCH}"' in script
        elif not name.startswith(("router", "vehicle")):
            assert f'--mode client {both}--credentials "${{SWARM_CREDENTIALS}}"' in script, name
        if name in ("plume", "recorder") or name.startswith("agent"):
            deps = dependencies(service)
            assert deps["router"] == deps["router-2"] == "service_healthy", name
        if name.startswith(("agent", "vehicle")):
            key = '--signing-key-file "${SWARM_CREDENTIALS}/vehicle-${AGENT_ID}.key.hex"'
            assert key in script, name
        if name.startswith("vehicle"):
            assert "vehicle-state:/app/state" in service["volumes"], name
            assert '--signing-state-file "/app/state/' in script, name
        assert "healthcheck" in service, name
        assert service.get("stop_signal") == "SIGINT", name
        assert "runs:/app/runs" in service.get("volumes", []), name
    for name in agents:
        assert services[name]["restart"] == "on-failure", name
        assert dependencies(services[name])["router"] == "service_healthy", name
    # The liveliness healthchecks spell their keys out (they import zenoh alone):
    # they must stay the keys swarm.net.transport declares.
    keys = KeySpace()
    expected = {"plume": keys.alive_role("plume"),
                **{f"agent{i}": keys.alive_agent(i) for i in range(1, sc.n_agents + 1)}}
    for name, key in expected.items():
        test = services[name]["healthcheck"]["test"]
        assert test[-1].format(**environment(services[name])) == key, name
    assert sorted(EPOCH_SERVICES) == sorted(["plume", "recorder", *agents, *vehicles])


@pytest.mark.system
def test_credentials_service_writes_a_set_every_member_can_use(tmp_path):
    """The one-shot's command, run as Compose would: certificates for every member the
    other services name, the router's ACL, a signing key per vehicle, private files 0600."""
    services = load_services(_variables(7447, 14540, 0.0))
    compose = LocalCompose(services, tmp_path)
    compose.start("credentials")
    compose.wait_completed("credentials", 60.0)
    creds = compose.volume_dir / "creds"
    sc = load_scenario(environment(services["agent1"])["SCENARIO"])
    names = ["router", "plume-server", "viewer", *(f"agent-{i}" for i in range(1, sc.n_agents + 1))]
    for name in names:
        assert (creds / f"{name}.pem").is_file(), name
        assert (creds / f"{name}.key").stat().st_mode & 0o777 == 0o600, name
    for i in range(1, sc.n_agents + 1):
        assert (creds / f"vehicle-{i}.key.hex").stat().st_mode & 0o777 == 0o600, i
    assert (creds / "acl.json5").is_file() and (creds / "ca.pem").is_file()
    from cryptography import x509

    router = x509.load_pem_x509_certificate((creds / "router.pem").read_bytes())
    sans = router.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert "router" in sans.get_values_for_type(x509.DNSName)  # the service name agents dial
    # The mesh's second router: its own certificate, named for its service.
    router2 = x509.load_pem_x509_certificate((creds / "router-2.pem").read_bytes())
    assert router2.subject.rfc4514_string() == "CN=router-2"
    sans = router2.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert "router-2" in sans.get_values_for_type(x509.DNSName)
    acl = json.loads((creds / "acl.json5").read_text())
    routers = {s["id"]: s for s in acl["subjects"]}["router"]["cert_common_names"]
    assert routers == ["router", "router-2"]


@pytest.mark.system
def test_compose_services_as_local_processes_converge(tmp_path):
    if engine_unavailable() is None:
        pytest.skip("a Docker engine runs here: test_compose_docker.py runs the real thing")
    # The scenario (the file's default) tells how many MAVLink port pairs to find.
    sc = load_scenario(environment(load_services(_variables(0, 0, 0.0))["agent1"])["SCENARIO"])
    router_port = free_tcp_port()
    port_base = free_udp_base(sc.n_agents)
    epoch = time.time() + STARTUP_S
    services = load_services(_variables(router_port, port_base, epoch, free_tcp_port(),
                                        free_tcp_port()))
    target = np.array(sc.plume.source if sc.mode == "plume" else sc.reference, dtype=float)
    offsets = np.array(sc.offsets(), dtype=float)
    ids = list(range(1, sc.n_agents + 1))
    assert shutil.which("swarm", path=str(Path(sys.executable).parent)), (
        "the swarm console script is not installed beside this python: pip install -e ."
    )

    compose = LocalCompose(services, tmp_path)
    latest = LatestStates()

    def converged() -> bool:
        states = latest.states
        if sorted(states) != ids:
            return False
        stamps = [states[i].stamp for i in ids]
        if max(stamps) - min(stamps) > 1.0:  # compare positions of one moment
            return False
        pos = np.array([states[i].position for i in ids]) - offsets
        return bool((np.linalg.norm(pos - target, axis=1) < sc.success_radius_m).all())

    try:
        compose.up()
        # Read as the viewer, the read-only member the credentials service certifies.
        network = NetworkConfig(mode="client", connect=[f"tls/127.0.0.1:{router_port}"],
                                credentials=compose.volume_dir / "creds", identity="viewer")
        with ZenohTransport(network) as transport:
            transport.subscribe(transport.keys.all_states(), AgentState, latest.on_state)
            wall_deadline = epoch + DEADLINE_SIM_S / TIME_SCALE
            done = False
            while not done and time.time() < wall_deadline:
                exited = compose.exited()
                assert not exited, f"exited early: {exited}\n" + "\n".join(
                    compose.tail(n) for n in exited)
                with latest.cond:
                    done = latest.cond.wait_for(converged, timeout=1.0)
            with latest.cond:
                final = {i: (s.stamp, [round(x, 2) for x in s.position])
                         for i, s in latest.states.items()}
            print(f"{sc.name}: {'converged' if done else 'not converged'} at sim t = "
                  f"{max((st for st, _ in final.values()), default=float('nan')):.1f} s "
                  f"({time.time() - epoch:.1f} s wall after the epoch, time scale {TIME_SCALE:g})")
            assert done, (
                f"not all agents within {sc.success_radius_m} m of {target.tolist()} by sim "
                f"t = {DEADLINE_SIM_S} s; latest (stamp, position): {final}\n"
                + "\n".join(compose.tail(f"agent{i}", 600) for i in ids)
            )
        t_check = time.monotonic()
        checked = [n for n in services if "healthcheck" in services[n]]
        unhealthy = {n: r for n, r in compose.healthchecks(checked).items() if r[0] != 0}
        print(f"healthchecks of all services: {time.monotonic() - t_check:.1f} s")
        assert not unhealthy, f"unhealthy (exit code, output): {unhealthy}"

        # `compose down` stops dependents first: agents (they hold and disarm
        # their vehicles), then vehicles and the plume server, then the router.
        codes: dict[str, int | None] = {}
        for group in (["recorder", *(f"agent{i}" for i in ids)], [f"vehicle{i}" for i in ids],
                      ["plume"], ["router-2", "router"]):
            codes.update(compose.stop(group))
        bad = {n: c for n, c in codes.items() if c != 0}
        assert not bad, f"exit codes {bad}\n" + "\n".join(compose.tail(n) for n in bad)
        assert compose.leftovers() == []
        # The recorder wrote the run directory from its recording when it was stopped.
        epoch_text = environment(services["recorder"])["SWARM_EPOCH"]
        run = compose.volume_dir / "runs" / f"compose-{epoch_text}"
        summary = json.loads((run / "summary.json").read_text())
        assert summary["recorded_by"] == "swarm view" and (run / "run.mcap").is_file()
        assert summary["first_time_all_within_radius_s"] is not None, summary
    finally:
        compose.cleanup()
