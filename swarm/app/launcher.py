"""`swarm launch`: the whole swarm as separate OS processes, recorded from the wire.

Starts a Zenoh router, the plume server (plume scenarios), the simulated vehicles
(in fleet processes of up to 32; ``vehicles="each"``: one process each; ``"px4"``: one
PX4 SITL instance each, ``swarm.app.px4_sitl``) and one agent per graph node
(subprocess, never fork), shows live progress, stops everything at the end or on
Ctrl-C (agents first, so they land their vehicles and wait for the disarm), leaves no
process behind, and writes the same run directory as
`swarm simulate` from the states the agents published.

A launch is a plan and four steps (``run_launch``): ``prepare_launch`` decides what
runs (a ``LaunchPlan``: the ports, the credentials and each member's command line,
built by the pure ``plan_launch``; `swarm bench system` starts its swarm from one
too), ``start_swarm`` starts the members, ``fly`` supervises them to the end,
``land`` ends the recording and stops the agents, ``finish`` writes the run.

Trust: unless ``insecure``, each launch makes fresh credentials in
``RUN/credentials/`` (``swarm.app.credentials_cli``: a CA, a certificate per process,
the router's ACL from the scenario's graph, a MAVLink signing key per vehicle;
files mode 0600, passed to the children as paths, never as secrets on a command
line). The router then takes only mutual-TLS sessions of the swarm's CA and
lets each member put and read only its own keys; every MAVLink link is signed.

Faults: a member that exits before the end is logged, recorded in the summary
(``deaths``: which process, when, its exit code) and, with ``restart =
"on-failure"`` (the default), started again after a back-off (1 s, doubling to
8 s, at most 5 times); the rest of the swarm flies on. The launch fails (exit
1) only if a member stayed dead at the end.

All processes share one clock: an epoch a few seconds in the future (sim t = 0)
and a time scale. Scale 1.0 is real time (real vehicles); a larger scale runs
a simulated swarm faster, as long as the control loop still resolves the
dynamics (each process's loop rates are in sim Hz, so its wall rate grows).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import os
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import Field, ValidationError, model_validator

from swarm.app import px4_sitl, shell
from swarm.app.processes import (
    ProcessGroup,
    Supervisor,
    free_tcp_port,
    free_udp_base,
    stop_check,
    wait_for_members,
    wait_for_router,
)
from swarm.app.px4_sitl import Px4Instance, plan_instances
from swarm.app.recording import (
    STATE_ROWS_FILE,
    McapSink,
    Recorder,
    SwarmRecorder,
    foxglove_sink,
    subscribe_recording,
)
from swarm.app.report import print_summary
from swarm.app.rundir import offsets_of, run_result, write_run
from swarm.core.config import FrozenConfig, Scenario, evaluation_target, format_validation_error
from swarm.core.errors import ConfigError, SwarmError
from swarm.net.messages import AgentState, PlumeTruth
from swarm.runtime.clock import SimClock, wall_offset_s
from swarm.runtime.clock_beacon import ClockBeacon
from swarm.sim.simulator import RunResult

log = logging.getLogger("swarm.launch")

STARTUP_DELAY_S = 6.0  # wall s between starting processes and sim t = 0 (4 agents)
STARTUP_CPU_S = 1.5  # CPU s one more agent costs to start (imports, session), with a margin
STARTUP_GRACE_S = 10.0  # wall s after t = 0 to wait for every member's liveliness token
#: Sim s from a vehicle's boot to its altitude, beyond the highest altitude's climb at
#: PX4's take-off speed (MPC_TKO_SPEED 1.5 m/s): ready to arm (PX4 SITL ~5 s), the
#: arming and take-off commands, the motors' spool-up (~3.5 s on PX4) and a margin. The
#: agents take off before the launch's t = 0, so the mission starts on station.
TAKEOFF_OVERHEAD_S = 12.0
TAKEOFF_SPEED_M_S = 1.5
#: Wall s more a PX4 SITL launch waits before t = 0 than the take-off allowance: a PX4
#: instance costs more to boot than a simulated vehicle (ready to arm 7 s after its start
#: with four starting at once on two cores, where the allowance counts 5). Four agents
#: were on station in OFFBOARD 18-19 s after the start: 7 s before t = 0 with this.
PX4_BOOT_S = 5.0
#: How a child process runs a `swarm` command: the same interpreter, this package.
SWARM_COMMAND = ("-m", "swarm")
FOXGLOVE_DEFAULT = "127.0.0.1:8765"  # the Foxglove app's default WebSocket address


#: Niceness added to agent processes in swarms larger than this (see ``agent_niceness``).
NICE_ABOVE_AGENTS = 8
#: The niceness of each agent past NICE_ABOVE_AGENTS. The scheduler shares the cores
#: between sessions first (``processes.autogroup_nice``), and every agent is a session
#: of its own: a fleet process, one session among dozens of agents, gets its physics
#: rate only if each agent's share is far below its own. A mild niceness still lets a
#: crowd of agents stall the fleet; this one makes the agents the ones that wait.
AGENT_NICE = 10


#: Vehicles per fleet process. A fleet is one thread, so it gets one core at most, and
#: one scheduling share (its own session, nice 0) beside each agent's: the more
#: vehicles one fleet steps, the older the positions their agents fly on. Fleets of 32
#: keep a 64-agent launch's positions about as fresh as the telemetry's own 30 Hz
#: spacing (`swarm bench scale --agents 64` prints their age).
FLEET_SIZE = 32


def fleet_ranges(n_vehicles: int, size: int | None = None) -> list[tuple[int, int]]:
    """The ids (first, last), 1-based and inclusive, of each fleet process of a launch
    (size: vehicles per fleet, default FLEET_SIZE)."""
    size = FLEET_SIZE if size is None else size
    if size < 1:
        raise ValueError(f"fleet_ranges: size must be >= 1, got {size!r}")
    return [(lo, min(n_vehicles, lo + size - 1)) for lo in range(1, n_vehicles + 1, size)]


def fleet_processes(n_vehicles: int) -> list[tuple[str, str]]:
    """(process name, `--id` range) of each fleet process of a launch: one fleet keeps
    the plain name (logs/vehicles.log) it always had, several are vehicles{lo}-{hi}."""
    ranges = fleet_ranges(n_vehicles)
    return [("vehicles" if len(ranges) == 1 else f"vehicles{lo}-{hi}", f"{lo}-{hi}")
            for lo, hi in ranges]


def agent_niceness(n_agents: int) -> int:
    """Default niceness added to each agent process of an n-agent launch: 0 up to
    NICE_ABOVE_AGENTS agents (they never fill the cores), AGENT_NICE above, so that
    the router, the plume server and the vehicle fleet, which every agent waits on,
    keep their rate when the agents ask for more CPU than there is."""
    return AGENT_NICE if n_agents > NICE_ABOVE_AGENTS else 0


# -- the plan: every process of a launch, decided before one starts -------------------------


@dataclasses.dataclass(frozen=True)
class Member:
    """One process of a launch: its name (its log is logs/NAME.log), its command line
    after the interpreter (``python ARGS...``; ``PROGRAM ARGS...`` when program names
    another executable, a PX4 SITL binary), the niceness added to it, and the variables
    it adds to the launch's environment."""

    name: str
    args: tuple[str, ...]
    nice: int = 0
    program: str | None = None
    env: tuple[tuple[str, str], ...] = ()


@dataclasses.dataclass(frozen=True)
class LaunchPlan:
    """What a launch starts, decided once (``plan_launch``): its ports, its credentials
    and each member's command line. Building the command lines is pure: `swarm launch`
    and `swarm bench system` start their members from the same plan.

    scenario_file: the scenario every member reads (absolute path); logs: the members'
    logs and the agents' stats files; credentials: the directory of
    ``make_swarm_credentials`` (None: insecure); present / absent: agent ids started or
    not; agent_nice: niceness added to each agent; startup_delay_s: wall s from the
    router's readiness to sim t = 0; agent_duration_s: sim s after which each agent stops
    by itself (None: when the launcher stops it); vehicles "px4": one PX4 SITL instance
    per agent (``swarm.app.px4_sitl``) run from px4 (a runnable copy of a build), the
    first on instance px4_first, instead of simulated vehicles.
    """

    scenario: Scenario
    scenario_file: Path
    logs: Path
    router_port: int
    port_base: int
    credentials: Path | None
    time_scale: float
    vehicles: Literal["fleet", "each", "px4"]
    present: tuple[int, ...]
    absent: tuple[int, ...]
    agent_nice: int
    startup_delay_s: float
    agent_duration_s: float | None = None
    px4: Path | None = None
    px4_first: int = 0
    mesh_ports: tuple[int, ...] = ()

    @property
    def px4_instances(self) -> list[Px4Instance]:
        """The PX4 SITL instances of a px4 launch, every agent's (absent ones' too: their
        vehicles wait on the ground), each working in RUN/px4/<instance>; [] otherwise."""
        if self.vehicles != "px4":
            return []
        return plan_instances(self.scenario, self.px4_first, self.logs.parent / "px4")

    @property
    def endpoint(self) -> str:
        """The (first) router's Zenoh endpoint (TLS unless insecure), on this host."""
        return self.endpoints[0]

    @property
    def endpoints(self) -> list[str]:
        """Every router's endpoint, the first's first: router_port, then mesh_ports (a
        mesh of redundant routers, ``swarm.net.router``)."""
        scheme = "tcp" if self.credentials is None else "tls"
        return [f"{scheme}/127.0.0.1:{p}" for p in (self.router_port, *self.mesh_ports)]

    def _credential_args(self) -> list[str]:
        return [] if self.credentials is None else ["--credentials", str(self.credentials)]

    def _signing(self, vehicle: int | str) -> list[str]:
        """--signing-key-file of vehicle id ("{id}": each fleet vehicle's own); none for
        PX4 SITL, whose default configuration takes unsigned MAVLink (Zenoh's TLS and
        ACL stay as configured)."""
        from swarm.app.credentials_cli import vehicle_key_file

        if self.credentials is None or self.vehicles == "px4":
            return []
        return ["--signing-key-file", str(vehicle_key_file(self.credentials, vehicle))]

    def _clock(self, epoch: float) -> list[str]:
        return ["--epoch", repr(epoch), "--time-scale", repr(self.time_scale)]

    def _network(self, k: int = 0) -> list[str]:
        """A client's network options: every router, from the (k mod routers)-th on, so
        that the members spread over a mesh and each turns to the next when its own dies."""
        eps = self.endpoints
        rotated = eps[k % len(eps):] + eps[:k % len(eps)]
        connect = [a for ep in rotated for a in ("--connect", ep)]
        return ["--mode", "client", *connect, *self._credential_args()]

    def router(self) -> Member:
        """The first router (the only one without a mesh)."""
        return self.router_members()[0]

    def router_members(self) -> list[Member]:
        """Every router: router, router2 ...; the k-th listens on its own endpoint,
        connects to the ones before it, presents its own certificate (router-k) and, in
        a mesh, announces MESH_LEASE_MS."""
        from swarm.net.acl import router_name
        from swarm.net.netconfig import MESH_LEASE_MS

        eps = self.endpoints
        members = []
        for k, ep in enumerate(eps, start=1):
            args = [*SWARM_COMMAND, "router", "--listen", ep,
                    *(a for before in eps[:k - 1] for a in ("--connect", before)),
                    *(self._credential_args() or ["--insecure"])]
            if self.credentials is not None and k > 1:
                args += ["--identity", router_name(k)]
            if len(eps) > 1:
                args += ["--lease-ms", str(MESH_LEASE_MS)]
            members.append(Member("router" if k == 1 else f"router{k}", tuple(args)))
        return members

    def plume_server(self, epoch: float) -> Member | None:
        """The plume server of a plume scenario (None in fixed mode)."""
        if self.scenario.mode != "plume":
            return None
        return Member("plume", (*SWARM_COMMAND, "plume-server", "--scenario",
                                str(self.scenario_file), *self._network(), *self._clock(epoch)))

    def vehicle_members(self, epoch: float) -> list[Member]:
        """Every vehicle, powered at its start, of every agent (absent ones' too): in fleets
        of up to FLEET_SIZE, each in a process of its own, or PX4 SITL instances (the
        epoch is theirs to ignore: PX4 flies in real time from its boot)."""
        if self.vehicles == "px4":
            if self.px4 is None:
                raise ConfigError("vehicles px4: the plan has no PX4 SITL build (px4)")
            program = str(self.px4 / "bin" / "px4")
            return [Member(inst.name, inst.args(self.px4), program=program,
                           env=tuple(inst.env().items())) for inst in self.px4_instances]
        common = ["--scenario", str(self.scenario_file), "--port-base", str(self.port_base)]
        if self.vehicles == "fleet":
            return [Member(name, (*SWARM_COMMAND, "vehicle", "--id", ids, *common,
                                  *self._signing("{id}"), *self._clock(epoch)))
                    for name, ids in fleet_processes(self.scenario.n_agents)]
        return [Member(f"vehicle{aid}", (*SWARM_COMMAND, "vehicle", "--id", str(aid), *common,
                                         *self._signing(aid), *self._clock(epoch)))
                for aid in range(1, self.scenario.n_agents + 1)]

    def agent(self, aid: int, epoch: float) -> Member:
        duration = ([] if self.agent_duration_s is None
                    else ["--duration", repr(self.agent_duration_s)])
        # A PX4 instance's ports are its own (it listens on 14580 + N, sends to 14540 + N):
        # the agent binds that address on this host only and talks to that port.
        mavlink: list[str] = []
        if self.vehicles == "px4":
            inst = self.px4_instances[aid - 1]
            mavlink = ["--mavlink-listen", f"127.0.0.1:{inst.offboard_port}",
                       "--vehicle", f"127.0.0.1:{inst.vehicle_port}"]
        return Member(f"agent{aid}", (
            *SWARM_COMMAND, "agent", "--id", str(aid), "--scenario", str(self.scenario_file),
            "--port-base", str(self.port_base), *mavlink,
            "--stats-file", str(self.logs / f"agent{aid}.json"), *self._signing(aid),
            *self._network(aid - 1), *self._clock(epoch), *duration), self.agent_nice)

    def agent_members(self, epoch: float) -> list[Member]:
        return [self.agent(aid, epoch) for aid in self.present]

    def join_info(self, epoch: float) -> dict:
        """What a member started by hand needs to join this launch (launch.json; no
        secret: the credentials are paths to files of mode 0600)."""
        from swarm.app.credentials_cli import vehicle_key_file

        cred = None if self.credentials is None else str(Path(self.credentials).resolve())
        scenario = str(self.scenario_file)
        return {
            "endpoint": self.endpoint, "endpoints": self.endpoints,
            "epoch": epoch, "time_scale": self.time_scale,
            "port_base": self.port_base, "scenario": scenario, "credentials": cred,
            "absent": list(self.absent), "vehicles": self.vehicles,
            "agent_command": [
                "swarm", "agent", "--id", "N", "--scenario", scenario, "--port-base",
                str(self.port_base), "--mode", "client",
                *(a for ep in self.endpoints for a in ("--connect", ep)),
                *(["--credentials", cred] if cred else []),
                *(["--signing-key-file", str(vehicle_key_file(cred, "N"))]
                  if cred and self.vehicles != "px4" else []),
                "--epoch", repr(epoch), "--time-scale", repr(self.time_scale),
                # a member that joins ends its mission with the launch's, and lands
                "--duration", repr(self.scenario.duration_s)],
        }


def startup_delay_s(n_agents: int, cpus: int) -> float:
    """Wall s from the router's readiness to sim t = 0 for n_agents on cpus cores: every
    member starts at once, and each one's start-up (imports, session, arming) costs CPU."""
    return STARTUP_DELAY_S + STARTUP_CPU_S * max(0, n_agents - 4) / max(1, cpus)


def takeoff_allowance_s(sc: Scenario) -> float:
    """Sim s the vehicles of sc take from boot to their altitudes (TAKEOFF_OVERHEAD_S)."""
    highest = max(sc.vehicle.altitude_of(i) for i in range(1, sc.n_agents + 1))
    return TAKEOFF_OVERHEAD_S + highest / TAKEOFF_SPEED_M_S


def plan_launch(opts: LaunchOptions, sc: Scenario, out_dir: Path, *, router_port: int,
                port_base: int, credentials: Path | None, cpus: int = 1,
                agent_duration_s: float | None = None, px4: Path | None = None,
                mesh_ports: Sequence[int] = ()) -> LaunchPlan:
    """The plan of a launch of sc (the scenario opts names, as loaded) into out_dir, on
    ports and credentials already chosen (``prepare_launch`` chooses them). Pure: it
    starts, opens and writes nothing. ConfigError names a bad --absent.

    px4: the runnable PX4 SITL build of a `--vehicles px4` launch (``px4_sitl.
    runnable_copy``); its port base is PX4's own, 14540 + opts.px4_instance, whatever
    port_base says, and its start-up delay has room for PX4's boot besides the take-off.
    mesh_ports: the TCP ports of routers 2 .. opts.routers (ConfigError if not as many)."""
    away = absent_ids(opts.absent, sc.n_agents)
    if len(mesh_ports) != opts.routers - 1:
        raise ConfigError(f"--routers {opts.routers}: {len(mesh_ports)} ports for the other "
                          f"routers, {opts.routers - 1} needed")
    out_dir = Path(out_dir)
    extra = {}
    if opts.vehicles == "px4":
        if px4 is None:
            raise ConfigError("--vehicles px4: no PX4 SITL build (--px4 DIR or PX4_SITL_DIR)")
        plan_instances(sc, opts.px4_instance, out_dir)  # instances beyond PX4's ports: refused
        port_base = px4_sitl.OFFBOARD_PORT + opts.px4_instance
        extra = {"px4": Path(px4), "px4_first": opts.px4_instance}
    return LaunchPlan(
        scenario=sc, scenario_file=(out_dir / "scenario.toml").resolve(),
        logs=out_dir / "logs", router_port=router_port, port_base=port_base,
        credentials=credentials, time_scale=opts.time_scale, vehicles=opts.vehicles,
        present=tuple(i for i in range(1, sc.n_agents + 1) if i not in away),
        absent=tuple(sorted(away)),
        agent_nice=agent_niceness(sc.n_agents) if opts.agent_nice is None else opts.agent_nice,
        startup_delay_s=(startup_delay_s(sc.n_agents, cpus)
                         + takeoff_allowance_s(sc) / opts.time_scale
                         + (PX4_BOOT_S if opts.vehicles == "px4" else 0.0)),
        agent_duration_s=agent_duration_s, mesh_ports=tuple(mesh_ports), **extra)


def prepare_launch(opts: LaunchOptions, out_dir: Path) -> LaunchPlan:
    """Load and check the scenario (before anything starts), choose free ports, make
    the credentials (unless insecure) and write the scenario every member reads, then
    plan the launch. With PX4 SITL vehicles: find the build (--px4, PX4_SITL_DIR), make
    its runnable copy and check that no PX4 of the instances' numbers runs already."""
    from swarm.app.credentials_cli import make_swarm_credentials
    from swarm.app.scenarios import load_scenario, scenario_to_toml
    from swarm.runtime.agent_logic import require_flyable

    sc = load_scenario(opts.scenario, agents=opts.agents, duration_s=opts.duration_s)
    require_flyable(sc)
    absent_ids(opts.absent, sc.n_agents)  # a bad --absent before a file is written
    wall_offset_s()  # a bad SWARM_CLOCK_OFFSET_S (every member inherits it) too
    px4 = None
    if opts.vehicles == "px4":
        px4 = px4_sitl.runnable_copy(px4_sitl.find_build(opts.px4))
        px4_sitl.require_free(plan_instances(sc, opts.px4_instance, Path(out_dir) / "px4"))
        log.info("PX4 SITL vehicles (%s, instances %d-%d): MAVLink unsigned, as PX4 SITL's "
                 "default configuration takes it; Zenoh's TLS and ACL as configured", px4,
                 opts.px4_instance, opts.px4_instance + sc.n_agents - 1)
    out_dir = Path(out_dir)
    (out_dir / "logs").mkdir(parents=True, exist_ok=True)
    if opts.insecure:
        log.warning("--insecure: the router takes any session and MAVLink is unsigned; "
                    "anyone on this host's network can read and steer the swarm")
        cred = None
    else:
        cred = make_swarm_credentials(sc, out_dir / "credentials", routers=opts.routers)
    port_base = (px4_sitl.OFFBOARD_PORT + opts.px4_instance if px4 is not None
                 else opts.port_base or free_udp_base(sc.n_agents))
    plan = plan_launch(opts, sc, out_dir, router_port=opts.router_port or free_tcp_port(),
                       port_base=port_base, credentials=cred, cpus=os.cpu_count() or 1,
                       px4=px4, mesh_ports=[free_tcp_port() for _ in range(opts.routers - 1)])
    # Every member reads the scenario the launcher loaded (resized, durations
    # overridden), so they cannot disagree with it.
    plan.scenario_file.write_text(scenario_to_toml(sc))
    return plan


# -- the steps: start, fly, land, finish --------------------------------------------------


def start_members(group: ProcessGroup, members: list[Member | None], env: dict | None = None,
                  stop: threading.Event | None = None) -> None:
    """Start each member (None: none to start) in group, in order, with env and its own
    variables; a set stop ends the start-up before the next one (64 agents take seconds
    to start)."""
    for member in members:
        if member is not None:
            stop_check(stop, "starting the swarm")
            group.start(member.name, list(member.args), {**(env or {}), **dict(member.env)},
                        nice=member.nice, program=member.program)


def start_swarm(plan: LaunchPlan, group: ProcessGroup, wire, stop: threading.Event,
                env: dict | None = None) -> float:
    """Start the router, then (once it accepts sessions) the plume server, the vehicles
    and the agents, and write launch.json beside the logs; returns the epoch (wall s of
    sim t = 0). env: added to every member's environment but the router's."""
    from swarm.app.scenarios import scenario_to_toml

    routers = plan.router_members()
    start_members(group, routers)
    for router, endpoint in zip(routers, plan.endpoints, strict=True):
        wait_for_router(endpoint, 15.0, group.procs[router.name],
                        plan.logs / f"{router.name}.log", plan.credentials, stop=stop)
    epoch = time.time() + plan.startup_delay_s
    wire.event("start", -plan.startup_delay_s * plan.time_scale,
               scenario_toml=scenario_to_toml(plan.scenario), epoch=epoch,
               time_scale=plan.time_scale, secure=plan.credentials is not None)
    px4_sitl.fresh_workdirs(plan.px4_instances)  # PX4 keeps its parameters there
    start_members(group, [plan.plume_server(epoch), *plan.vehicle_members(epoch)], env, stop)
    (plan.logs.parent / "launch.json").write_text(
        json.dumps(plan.join_info(epoch), indent=1) + "\n")
    start_members(group, plan.agent_members(epoch), env, stop)
    return epoch


def progress_line(sim_t: float, sc: Scenario, members: list[int],
                  latest: dict[int, AgentState], offsets: np.ndarray,
                  target: np.ndarray) -> str:
    """The live progress line at sim_t s: who is connected (past 12 agents a count and
    who is missing), and the spread of the latest positions about their formation and
    their largest distance to target (2,) m; offsets (N, 2) m."""
    n = sc.n_agents
    if latest:
        ids = sorted(latest)
        centred = np.array([latest[i].position for i in ids]) - offsets[[i - 1 for i in ids]]
        spread = np.linalg.norm(centred - centred.mean(0), axis=1).max()
        dist = np.linalg.norm(centred - target, axis=1).max()
        info = f"spread {spread:6.2f} m, max distance to source {dist:6.2f} m"
    else:
        info = "waiting for agents"
    # A long list says nothing: past 12 agents, who is missing.
    missing = sorted(set(range(1, n + 1)) - set(members))
    who = (f"{members}" if n <= 12 else f"{len(members)}/{n}" +
           (f" (missing {missing[:8]}{' ...' if len(missing) > 8 else ''})"
            if missing else ""))
    return f"  t = {max(sim_t, 0):6.1f} / {sc.duration_s:g} s  connected {who}  {info}"


def fly(plan: LaunchPlan, epoch: float, tr, recorder: Recorder, wire,
        supervisor: Supervisor, stop: threading.Event, progress_every_s: float) -> bool:
    """Until the scenario's end (True) or a stop (False): supervise the members, record
    their deaths (wire.death) and print progress every progress_every_s wall s."""
    sc = plan.scenario
    offsets, target = offsets_of(sc), evaluation_target(sc)
    written, last_print = 0, 0.0
    while not stop.is_set():
        sim_t = (time.time() - epoch) * plan.time_scale
        if sim_t >= sc.duration_s:
            return True
        supervisor.check(sim_t)
        for death in public_deaths(supervisor.deaths[written:]):
            wire.death(death)
        written = len(supervisor.deaths)
        if time.monotonic() - last_print >= progress_every_s:
            last_print = time.monotonic()
            print(progress_line(sim_t, sc, sorted(tr.alive_members()), recorder.latest(),
                                offsets, target), flush=True)
            with wire.lock:
                clock_line = wire.clock_skew.report()
            if clock_line is not None:
                log.warning("clock: %s", clock_line)
        time.sleep(0.05)
    return False


@dataclasses.dataclass(frozen=True)
class Flight:
    """What a launch's flight leaves for its summary: the state rows by agent
    (Recorder.arrays()), the last plume truth, the recorder's drops, the members dead at
    the end, and whether it reached the scenario's end (False: stopped)."""

    states: dict[int, np.ndarray]
    truth: PlumeTruth | None
    drops: int
    dead_at_end: list[str]
    reached_end: bool


def land(tr, wire, recorder: Recorder, supervisor: Supervisor, group: ProcessGroup,
         reached_end: bool) -> Flight:
    """End the recording and tell the agents to stop (they land: hold and disarm)."""
    # Hear no more: from here on the recording and the rows are final. What arrived
    # before this instant and waits in a batch is taken first.
    tr.flush()
    wire.freeze()
    dead_at_end = supervisor.dead_at_end()
    # The agents stop flying now, not once the rows are built: building them for 64
    # agents takes CPU they would overrun in.
    group.interrupt([name for name in group.procs if name.startswith("agent")])
    return Flight(recorder.arrays(), recorder.truth, tr.dropped, dead_at_end, reached_end)


def summary_extras(plan: LaunchPlan, flight: Flight, exit_codes: dict, loops: dict,
                   deaths: list[dict], restart: str, wall_s: float,
                   clock_offsets: dict[int, float] | None = None,
                   clock_verdict: str | None = None) -> dict:
    """The summary fields of a launch beyond the run's metrics: exit codes, states
    recorded, the agents' loop statistics (loops: agent_loop_stats), deaths, and the
    agents' clock offsets against the launcher's (wall s) with the verdict on them."""
    clock_offsets = clock_offsets or {}
    return {
        "shell": "processes", "time_scale": plan.time_scale, "exit_codes": exit_codes,
        "states_recorded": {str(i): len(v) for i, v in flight.states.items()},
        "recorder_drops": flight.drops, "wall_s": wall_s,
        "stopped_early": not flight.reached_end,
        "agent_overruns": {str(i): s.get("overruns") for i, s in loops.items()},
        "agent_overrun_times_s": {str(i): s["overrun_times_s"] for i, s in loops.items()
                                  if s.get("overrun_times_s")},
        "agent_overruns_after_end": sum(int(s.get("overruns_after_end") or 0)
                                        for s in loops.values()),
        "agent_jitter_ms_p99": {str(i): s.get("jitter_ms_p99") for i, s in loops.items()},
        # How each agent's flight ended: landed and disarmed, held, or failed (its text).
        "vehicles_landed_and_disarmed": {str(i): s.get("landed_and_disarmed")
                                         for i, s in loops.items()},
        "flights_failed": {str(i): s["flight_failed"] for i, s in loops.items()
                           if s.get("flight_failed")},
        "on_end": next((s["on_end"] for s in loops.values() if s.get("on_end")), None),
        "secure": plan.credentials is not None, "restart_policy": restart,
        "deaths": public_deaths(deaths),
        "dead_at_end": flight.dead_at_end,
        # Each agent's clock against the launcher's (wall s, + ahead), from its states'
        # stamps at receipt; "clock" says who is off beyond the tolerance, if any.
        "clock_offsets_s": {str(i): round(d, 3) for i, d in clock_offsets.items()},
        "clock": clock_verdict,
    }


def finish(plan: LaunchPlan, out_dir: Path, flight: Flight, extras: dict, wire,
           deaths: list[dict], sim_end: float) -> tuple[dict, RunResult]:
    """Close the recording with its end event, then write the run directory from the
    recorded rows; (summary, RunResult). SwarmError if no state was recorded."""
    wire.event("end", sim_end, summary_extra=extras)
    wire.close()
    if wire.recording_problem is not None:  # a full disk: the file ends where it stopped
        extras = {**extras, "recording": f"truncated: {wire.recording_problem}"}
    if not flight.states:
        raise SwarmError(f"no agent state was recorded (see {plan.logs}/)")
    sc = plan.scenario
    result = run_result(sc, flight.states, flight.truth)
    failed = lost_agents(sc.n_agents, flight.states, deaths, flight.dead_at_end)
    if failed:  # the figures are over the agents that flew to the end
        result = dataclasses.replace(result, failed_at=failed_times(sc.n_agents, failed))
    return write_run(result, out_dir, extra=extras), result


def open_recording(plan: LaunchPlan, out_dir: Path, foxglove: str | None):
    """(SwarmRecorder to out_dir/run.mcap, and to Foxglove on HOST:PORT if given; the
    Recorder of its state rows)."""
    sinks: list = [McapSink(Path(out_dir) / "run.mcap")]
    if foxglove is not None:
        sinks.append(foxglove_sink(foxglove))
    # the rows wait on disk, not in memory, however long the run (gone at its end)
    recorder = Recorder(spill=Path(out_dir) / STATE_ROWS_FILE)
    wire = SwarmRecorder(sinks, np.array(plan.scenario.graph.adjacency, float),
                         offsets_of(plan.scenario), rows=recorder)
    return wire, recorder


def run_launch(opts: LaunchOptions, out_dir: Path, *, stop_event: threading.Event | None = None,
               extra_env: dict | None = None, progress_every_s: float = 2.0
               ) -> tuple[dict, RunResult]:
    """Run the swarm of opts into out_dir: plan, start, fly, land, finish. Returns the
    summary written to out_dir/summary.json and the recorded RunResult. A stop_event set
    during the start-up raises StartupStopped; set later, the run ends early."""
    from swarm.net.acl import LAUNCHER
    from swarm.net.netconfig import NetworkConfig
    from swarm.net.zenoh_transport import ZenohTransport

    plan = prepare_launch(opts, out_dir)
    stop = stop_event or threading.Event()
    wire, recorder = open_recording(plan, out_dir, opts.foxglove)
    group = ProcessGroup(plan.logs)
    supervisor = Supervisor(group, opts.restart, logger=log)
    t_wall0 = time.monotonic()
    sc = plan.scenario
    try:
        epoch = start_swarm(plan, group, wire, stop, extra_env)
        network = NetworkConfig(mode="client", connect=plan.endpoints, swarm="swarm",
                                credentials=plan.credentials)
        with ZenohTransport(network, identity=LAUNCHER) as tr:
            tr.declare_alive_role("recorder")
            clock = SimClock(epoch, plan.time_scale)
            wire.sim_clock = clock.now
            wire.clock_skew.time_scale = plan.time_scale
            beacon = ClockBeacon(tr, clock).start()  # every member checks its clock on it
            subscribe_recording(tr, wire)
            # Ready when every member holds its liveliness token (agents declare theirs
            # once their vehicle answers); a late one is reported, not fatal.
            try:
                wait_for_members(tr, plan.present, ["plume"] if sc.mode == "plume" else [],
                                 max(1.0, epoch - time.time()) + STARTUP_GRACE_S, group,
                                 stop=stop)
            except SwarmError as err:
                log.warning("%s; going on", err)
            vehicles = "PX4 SITL instances" if plan.vehicles == "px4" else "vehicles"
            print(f"launching {sc.name}: {sc.n_agents} agents + {vehicles}"
                  f"{' + plume server' if sc.mode == 'plume' else ''} + "
                  f"{'router' if len(plan.endpoints) == 1 else f'{len(plan.endpoints)} routers'}"
                  f" at {', '.join(plan.endpoints)}; time scale {plan.time_scale:g}; "
                  f"logs in {plan.logs}/",
                  flush=True)
            reached_end = fly(plan, epoch, tr, recorder, wire, supervisor, stop,
                              progress_every_s)
            flight = land(tr, wire, recorder, supervisor, group, reached_end)
            beacon.stop()
    except BaseException:
        wire.close()  # what was recorded stays readable
        raise
    finally:
        group.stop_all()
        if recorder.spill_error is not None:
            log.warning("state rows kept in memory from then on: %s", recorder.spill_error)
        recorder.discard()  # its rows are in the flight by now, or the run failed
    extras = summary_extras(plan, flight, dict(group.exit_codes),
                            agent_loop_stats(plan.logs, sc.n_agents), supervisor.deaths,
                            opts.restart, time.monotonic() - t_wall0,
                            wire.clock_skew.wall_offsets(), wire.clock_skew.verdict())
    return finish(plan, out_dir, flight, extras, wire, supervisor.deaths,
                  (time.time() - epoch) * plan.time_scale)


def launch(scenario_name: str, out_dir: Path, time_scale: float = 1.0,
           duration_s: float | None = None, *, progress_every_s: float = 2.0,
           stop_event: threading.Event | None = None, extra_env: dict | None = None,
           return_result: bool = False, **options) -> dict | tuple[dict, RunResult]:
    """Run the swarm; returns the summary dict written to out_dir/summary.json (and the
    recorded RunResult with it when return_result). The summary counts each agent's
    control overruns (ticks that started a whole period late) from its stats file,
    and lists the members that died (``deaths``) and those dead at the end.

    options: the other fields of LaunchOptions, as `swarm launch` takes them
    (router_port, port_base, insecure, restart, agents, vehicles, agent_nice, absent,
    foxglove); ConfigError names a bad one. Everything heard is recorded in
    out_dir/run.mcap (``swarm.app.recording``); with foxglove ("HOST:PORT") the same
    channels are served live to the Foxglove app. vehicles "fleet" simulates the
    vehicles in fleet processes of up to FLEET_SIZE (`swarm vehicle --id 1-32`, one
    MAVLink endpoint each, as PX4 SITL instances); "each" gives each its own.

    absent ("5" or "2,5-6"): agents whose process is not started (their vehicles
    are: powered, disarmed, at their starts); they may join mid-run with
    `swarm agent --id N` on the values in out_dir/launch.json (a graph of policy
    "ranked" takes them in). Everything a member needs to join is in that file.

    agent_nice: added to every agent process's niceness (None: ``agent_niceness(n)``).
    The vehicles stand for hardware, which never waits for a CPU: when the agents
    ask for more than the cores, the simulator must not be the one starved."""
    try:
        opts = LaunchOptions(scenario=scenario_name, out=out_dir, time_scale=time_scale,
                             duration_s=duration_s, **options)
    except ValidationError as err:
        raise ConfigError(format_validation_error(err, "launch")) from None
    summary, result = run_launch(opts, Path(out_dir), stop_event=stop_event,
                                 extra_env=extra_env, progress_every_s=progress_every_s)
    return (summary, result) if return_result else summary


def lost_agents(n: int, states: dict, deaths: list[dict], dead_at_end: list[str]
                ) -> dict[int, float]:
    """{agent id: sim s} of the agents that did not fly to the end of a launch: dead at
    the end (the time of their last death) or never heard (absent, 0.0)."""
    lost = {aid: 0.0 for aid in range(1, n + 1) if aid not in states}
    for d in deaths:
        name = d["process"]
        if name in dead_at_end and name.startswith("agent") and name[5:].isdigit():
            lost[int(name[5:])] = float(d["at_s"])
    return lost


def failed_times(n: int, lost: dict[int, float]) -> np.ndarray:
    """RunResult.failed_at (n,) from lost_agents: inf for the agents that flew on."""
    at = np.full(n, np.inf)
    for aid, t in lost.items():
        at[aid - 1] = t
    return at


def absent_ids(text: str | None, n: int) -> set[int]:
    """--absent as a set of ids within 1..n (ConfigError naming --absent otherwise)."""
    if text is None:
        return set()
    ids = set(shell.parse_id_list(text, "--absent"))
    outside = sorted(i for i in ids if i > n)
    if outside:
        raise ConfigError(f"--absent: agent(s) {outside} not in the scenario (1-{n})")
    if len(ids) >= n:
        raise ConfigError(f"--absent: {sorted(ids)} leaves no agent to launch")
    return ids


def public_deaths(deaths: list[dict]) -> list[dict]:
    """Supervisor death records as the summary and the recording keep them (no pid)."""
    return [{k: v for k, v in d.items() if k != "pid"} for d in deaths]


def agent_loop_stats(logs: Path, n: int) -> dict[int, dict]:
    """Each agent's loop statistics (its --stats-file), {} for one that wrote none."""
    stats = {}
    for aid in range(1, n + 1):
        try:
            stats[aid] = json.loads((logs / f"agent{aid}.json").read_text())
        except (OSError, ValueError):
            stats[aid] = {}
    return stats


class LaunchOptions(FrozenConfig):
    """The options of `swarm launch` (its command line, built by swarm.app.shell)."""

    scenario: str = Field("plume-estimate", description="built-in scenario or TOML file")
    out: Path | None = Field(None, description="run directory (default: runs/NAME-launch)",
                             json_schema_extra={"metavar": "DIR"})
    time_scale: float = Field(2.0, gt=0.0, le=1000.0, description="sim seconds per wall "
                              "second for the simulated vehicles (1.0 is real time; the "
                              "default with --vehicles px4, which needs it)",
                              json_schema_extra={"metavar": "X"})
    duration_s: float | None = Field(None, gt=0.0, description="override the scenario's "
                                     "duration, sim s")
    router_port: int | None = Field(None, ge=1, le=65535, description="TCP port of the router "
                                    "(default: a free one)", json_schema_extra={"metavar": "P"})
    routers: int = Field(1, ge=1, le=8, description="routers meshed with each other (each "
                         "member is given them all and stays connected through the loss of "
                         "any one; the others on free ports)", json_schema_extra={"metavar": "K"})
    port_base: int | None = Field(None, ge=1, le=65535 - 295, description="MAVLink port base "
                                  "(default: a free range; PX4 SITL uses 14540)",
                                  json_schema_extra={"metavar": "P"})
    insecure: bool = Field(False, description="no credentials: an open router and unsigned "
                           "MAVLink (logged as a warning)")
    restart: Literal["on-failure", "no"] = Field(
        "on-failure", description="what to do when a member exits early: start it again "
        "after a back-off, or leave it dead")
    agents: int | None = Field(None, ge=1, le=255, description="resize the swarm to N agents: "
                               "a random spanning-tree graph from the scenario's seed, starts "
                               "on a disc about the scenario's", json_schema_extra={"metavar": "N"})
    vehicles: Literal["fleet", "each", "px4"] = Field(
        "fleet", description=f"simulate the vehicles in fleet processes of up to "
        f"{FLEET_SIZE} (one MAVLink endpoint per vehicle, as PX4 SITL instances: "
        "agents and MAVSDK see no difference), each in a process of its own, or fly real "
        "PX4 SITL instances (SIH, one per agent, at time scale 1; see --px4)")
    px4: str | None = Field(
        None, description="the PX4 SITL build of --vehicles px4, a directory holding bin/px4 "
        f"and etc/ (default: ${px4_sitl.ENV_VAR})", json_schema_extra={"metavar": "DIR"})
    px4_instance: int = Field(
        0, ge=0, lt=px4_sitl.MAX_INSTANCES, description="--vehicles px4: agent k flies PX4 "
        "instance N = this + k - 1 (ports 14580 + N and 14540 + N); another number keeps "
        "clear of PX4 instances already running", json_schema_extra={"metavar": "N"})
    agent_nice: int | None = Field(
        None, ge=0, le=19, description="niceness added to each agent process (default: "
        f"{AGENT_NICE} above {NICE_ABOVE_AGENTS} agents, else 0), so that the router, plume "
        "server and vehicles keep their rate when the agents ask for more than the cores",
        json_schema_extra={"metavar": "N"})
    absent: str | None = Field(
        None, description="agents not started (e.g. 5 or 2,5-6): their vehicles wait on the "
        "ground, and each may join mid-run with the command in RUN/launch.json (a graph of "
        "policy 'ranked' takes it in)", json_schema_extra={"metavar": "IDS"})
    foxglove: str | None = Field(
        None, pattern=r"^[^\s:]+:[0-9]{1,5}$",
        description="serve the recording's channels live to the Foxglove app over the "
        f"Foxglove WebSocket protocol on HOST:PORT (the flag alone: {FOXGLOVE_DEFAULT})")

    @model_validator(mode="before")
    @classmethod
    def _px4_real_time(cls, data):
        # PX4 SITL flies in real time: time scale 1 unless one was asked for.
        if isinstance(data, dict) and data.get("vehicles") == "px4":
            data = {"time_scale": 1.0, **data}
        return data

    @model_validator(mode="after")
    def _px4_options(self) -> LaunchOptions:
        if self.vehicles == "px4":
            if self.time_scale != 1.0:
                raise ValueError(
                    f"--time-scale: --vehicles px4 flies PX4 SITL in real time, so the time "
                    f"scale must be 1 (got {self.time_scale:g}); PX4's PX4_SIM_SPEED_FACTOR "
                    "could run it faster, not supported yet")
            if self.port_base is not None:
                raise ValueError("--port-base: PX4 SITL's ports are its own (14540 + N, "
                                 "14580 + N); choose the instances N with --px4-instance")
        elif self.px4 is not None or self.px4_instance != 0:
            raise ValueError("--px4, --px4-instance: for --vehicles px4 only")
        return self


def build_parser(prog: str = "swarm launch") -> tuple[argparse.ArgumentParser, list]:
    p = shell.OneLineParser(
        prog=prog, description="Launch the swarm as separate processes (router, plume server, "
        "vehicles, agents), show progress, and write a run directory like `swarm simulate`. "
        "Exit 0 when the run is written, 1 when a process or link fails, 2 on bad input "
        "(a bad scenario is refused before anything starts).")
    p.add_argument("scenario", nargs="?", default=argparse.SUPPRESS,
                   help="built-in scenario or TOML file (default: plume-estimate, the "
                   "benchmark's best method)")
    specs = shell.add_model_options(p, LaunchOptions, skip=("scenario", "foxglove"))
    specs.append(foxglove_option(p, LaunchOptions.model_fields["foxglove"].description))
    p.set_defaults(log_level="INFO")
    return p, specs


def foxglove_option(p: argparse.ArgumentParser, help_text: str | None) -> shell.OptionSpec:
    """--foxglove [HOST:PORT]: a value that may be left out (then FOXGLOVE_DEFAULT)."""
    spec = shell.OptionSpec(("foxglove",), "--foxglove", None, "value", 1)
    p.add_argument("--foxglove", nargs="?", const=FOXGLOVE_DEFAULT, default=argparse.SUPPRESS,
                   dest=spec.dest, metavar="HOST:PORT", help=help_text)
    return spec


def _positional(data: dict, ns: argparse.Namespace) -> dict:
    if hasattr(ns, "scenario"):
        data["scenario"] = ns.scenario
    return data


def _launch(opts: LaunchOptions, stop: threading.Event) -> int:
    from swarm.app.rundir import require_writable
    from swarm.app.scenarios import load_scenario

    sc = load_scenario(opts.scenario, agents=opts.agents,  # refuses a bad graph
                       duration_s=opts.duration_s)
    out = opts.out or Path("runs") / f"{sc.name}-launch"
    require_writable(out)
    summary, _ = run_launch(opts, out, stop_event=stop)
    print_summary(summary, out)
    bad = {k: v for k, v in summary["exit_codes"].items() if v != 0}
    if bad:
        print(f"warning: non-zero exit codes {bad}", file=sys.stderr)
    for d in summary["deaths"]:
        back = (f"restarted at {d['restarted_at_s']:.1f} s" if d["restarted_at_s"] is not None
                else "not restarted")
        print(f"  {d['process']} died at t = {d['at_s']:.1f} s (exit {d['exit_code']}), {back}")
    if summary["dead_at_end"]:
        print(f"{'swarm launch'}: failed: dead at the end: {', '.join(summary['dead_at_end'])}",
              file=sys.stderr)
        return shell.EXIT_LINK_FAILURE
    return 0


def main(argv: list[str] | None = None) -> int:
    parser, specs = build_parser()
    return shell.run_process(
        parser.prog,
        lambda: shell.parse_model(LaunchOptions, parser, specs, argv, prepare=_positional),
        _launch,
    )


__all__ = [
    "AGENT_NICE",
    "FLEET_SIZE",
    "FOXGLOVE_DEFAULT",
    "NICE_ABOVE_AGENTS",
    "PX4_BOOT_S",
    "STARTUP_CPU_S",
    "STARTUP_DELAY_S",
    "STARTUP_GRACE_S",
    "TAKEOFF_OVERHEAD_S",
    "SWARM_COMMAND",
    "Flight",
    "LaunchOptions",
    "LaunchPlan",
    "Member",
    "absent_ids",
    "agent_loop_stats",
    "agent_niceness",
    "build_parser",
    "failed_times",
    "finish",
    "fleet_processes",
    "fleet_ranges",
    "fly",
    "foxglove_option",
    "land",
    "launch",
    "lost_agents",
    "main",
    "open_recording",
    "plan_launch",
    "prepare_launch",
    "progress_line",
    "public_deaths",
    "run_launch",
    "start_members",
    "start_swarm",
    "startup_delay_s",
    "summary_extras",
    "takeoff_allowance_s",
]


if __name__ == "__main__":
    sys.exit(main())
