"""`swarm launch`: the whole swarm as separate OS processes, recorded from the wire.

Starts a Zenoh router, the plume server (plume scenarios), one simulated
vehicle and one agent per graph node (subprocess, never fork), shows live
progress, stops everything at the end or on Ctrl-C (agents first, so they hold
and disarm), leaves no process behind, and writes the same run directory as
`swarm simulate` from the states the agents published.

Trust: unless ``insecure``, each launch makes fresh credentials in
``RUN/credentials/`` (``swarm.app.credentials``: a CA, a certificate per process,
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
import logging
import os
import sys
import threading
import time
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import Field

from swarm.app import shell
from swarm.app.processes import (
    ProcessGroup,
    free_tcp_port,
    free_udp_base,
    stop_check,
    wait_for_members,
    wait_for_router,
)
from swarm.app.report import print_summary
from swarm.core.config import FrozenConfig
from swarm.core.errors import ConfigError, SwarmError
from swarm.net.messages import AgentState, PlumeTruth
from swarm.policy.methods import policy_of
from swarm.sim.simulator import RunResult

log = logging.getLogger("swarm.launch")

STARTUP_DELAY_S = 6.0  # wall s between starting processes and sim t = 0 (4 agents)
STARTUP_CPU_S = 1.5  # CPU s one more agent costs to start (measured: about 1.2)
STARTUP_GRACE_S = 10.0  # wall s after t = 0 to wait for every member's liveliness token
#: How a child process runs a `swarm` command: the same interpreter, this package.
SWARM_COMMAND = ("-m", "swarm")
MODE_CODES = {"idle": 0, "surge": 1, "cast": 2, "search": 3, "hold": 0}
FOXGLOVE_DEFAULT = "127.0.0.1:8765"  # the Foxglove app's default WebSocket address


#: Columns of a recorded state row (Recorder.rows): sim s, m, m, m, m, m/s, -, code.
ROW_FIELDS = ("stamp", "x_n", "x_e", "ref_n", "ref_e", "eps_n", "eps_e", "s_n", "s_e",
              "u_n", "u_e", "concentration", "mode")


def state_row(msg: AgentState) -> tuple[float, ...]:
    """One AgentState as a row of ROW_FIELDS (about 10x smaller than the message)."""
    return (msg.stamp, *msg.position, *msg.reference, *msg.eps, *msg.s, *msg.velocity,
            msg.concentration, float(MODE_CODES.get(msg.mode, 0)))


class Recorder:
    """Keeps every AgentState heard on the wire as a compact row (callbacks only append).

    Rows, not messages: a launch records every state of every agent (200 per
    second for 4 agents at 50 Hz), and a pydantic message per state grew the
    launcher by tens of MB a minute."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.rows: dict[int, list[tuple[float, ...]]] = {}
        self.last: dict[int, AgentState] = {}
        self.truth: PlumeTruth | None = None

    def on_state(self, msg: AgentState) -> None:
        row = state_row(msg)
        with self.lock:
            self.rows.setdefault(msg.agent_id, []).append(row)
            self.last[msg.agent_id] = msg

    def on_truth(self, msg: PlumeTruth) -> None:
        self.truth = msg

    def latest(self) -> dict[int, AgentState]:
        with self.lock:
            return dict(self.last)

    def arrays(self) -> dict[int, np.ndarray]:
        """{agent id: (K, len(ROW_FIELDS)) rows sorted by stamp}."""
        with self.lock:
            items = {i: list(v) for i, v in self.rows.items() if v}
        out = {}
        for i, rows in items.items():
            arr = np.array(rows, dtype=float)
            out[i] = arr[np.argsort(arr[:, 0], kind="stable")]
        return out


def resample(states: dict[int, np.ndarray], n: int, times: np.ndarray) -> dict:
    """Latest-before values of each agent on a uniform time grid; states from
    Recorder.arrays()."""
    out = {k: np.full((times.size, n, 2), np.nan) for k in ("x", "ref", "eps", "s", "u")}
    conc = np.zeros((times.size, n))
    modes = np.zeros((times.size, n), dtype=np.int8)
    cols = {"x": 1, "ref": 3, "eps": 5, "s": 7, "u": 9}
    for aid, rows in states.items():
        if not 1 <= aid <= n or rows.size == 0:
            continue
        idx = np.maximum(np.searchsorted(rows[:, 0], times, side="right") - 1, 0)
        picked = rows[idx]
        for k, c in cols.items():
            out[k][:, aid - 1] = picked[:, c:c + 2]
        conc[:, aid - 1] = picked[:, 11]
        modes[:, aid - 1] = picked[:, 12].astype(np.int8)
    return {**out, "conc": conc, "modes": modes}


class Supervisor:
    """Watches a ProcessGroup during a launch: records deaths, restarts on failure.

    policy "on-failure": a member that exits early is started again after a back-off
    of backoff_s * 2**k wall s (k = restarts so far, at most max_backoff_s), up to
    max_restarts times; "no": it stays dead. Never raises.
    """

    def __init__(self, group: ProcessGroup, policy: str = "on-failure",
                 backoff_s: float = 1.0, max_backoff_s: float = 8.0,
                 max_restarts: int = 5) -> None:
        self.group, self.policy = group, policy
        self.backoff_s, self.max_backoff_s, self.max_restarts = (
            backoff_s, max_backoff_s, max_restarts)
        self.deaths: list[dict] = []
        self._restarts: dict[str, int] = {}
        self._due: dict[str, tuple[float, dict]] = {}  # name -> (wall time, its death)

    def check(self, sim_t: float) -> None:
        """Record new deaths and start what is due (call every loop)."""
        now = time.monotonic()
        for name, proc in list(self.group.procs.items()):
            code = proc.poll()
            if code is None or name in self._due or self._recorded(name, proc):
                continue
            death = {"process": name, "at_s": round(sim_t, 2), "at_unix_s": time.time(),
                     "exit_code": code, "pid": proc.pid, "restarted_at_s": None}
            self.deaths.append(death)
            k = self._restarts.get(name, 0)
            if self.policy == "on-failure" and k < self.max_restarts:
                wait = min(self.backoff_s * 2**k, self.max_backoff_s)
                log.warning("%s exited with %s at t = %.1f s; restarting in %.0f s", name,
                            code, sim_t, wait)
                self._due[name] = (now + wait, death)
            else:
                log.error("%s exited with %s at t = %.1f s; not restarted (policy %s, %d "
                          "restarts)", name, code, sim_t, self.policy, k)
        for name, (when, death) in list(self._due.items()):
            if now >= when:
                del self._due[name]
                self._restarts[name] = self._restarts.get(name, 0) + 1
                self.group.restart(name)
                death["restarted_at_s"] = round(sim_t, 2)
                death["restarted_at_unix_s"] = time.time()
                log.info("%s restarted at t = %.1f s", name, sim_t)

    def _recorded(self, name: str, proc) -> bool:
        return any(d["process"] == name and d["pid"] == proc.pid for d in self.deaths)

    def dead_at_end(self) -> list[str]:
        """Members not running now (one waiting out its restart back-off counts too)."""
        return sorted(n for n, p in self.group.procs.items() if p.poll() is not None)


#: Niceness added to agent processes in swarms larger than this (see ``agent_niceness``).
NICE_ABOVE_AGENTS = 8
#: 10, not 5: with the niceness in force across sessions (processes.autogroup_nice),
#: 64 agents at nice 5 still stalled the fleet 38 times a minute on two cores; at 10 it
#: did not stall, and the agents overran instead (docs/benchmarks.md, seventh pass).
AGENT_NICE = 10


#: Vehicles per fleet process. A fleet is one thread, so one core at most, and one
#: scheduling entity (its own session, nice 0) beside each agent's: 64 vehicles in one
#: fleet got 21-26 % of a core beside 64 agents, and the positions the agents flew on
#: were up to 0.5 s old (p99 0.36 s); two fleets of 32 got 37-39 % together, and those
#: positions were at most 0.05 s old at p99 (docs/benchmarks.md, ninth pass).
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


def launch(scenario_name: str, out_dir: Path, time_scale: float = 1.0,
           duration_s: float | None = None, router_port: int | None = None,
           port_base: int | None = None, progress_every_s: float = 2.0,
           stop_event: threading.Event | None = None, extra_env: dict | None = None,
           return_result: bool = False, insecure: bool = False,
           restart: str = "on-failure",
           foxglove: str | None = None, vehicles: str = "fleet",
           agents: int | None = None,
           absent: str | None = None,
           agent_nice: int | None = None) -> dict | tuple[dict, RunResult]:
    """Run the swarm; returns the summary dict written to out_dir/summary.json (and the
    recorded RunResult with it when return_result). The summary counts each agent's
    control overruns (ticks that started a whole period late) from its stats file,
    and lists the members that died (``deaths``) and those dead at the end.

    Everything heard is recorded in out_dir/run.mcap (``swarm.app.recording``); with
    foxglove ("HOST:PORT") the same channels are served live to the Foxglove app.
    vehicles "fleet" simulates the vehicles in fleet processes of up to FLEET_SIZE
    (`swarm vehicle --id 1-32`, one MAVLink endpoint each, as PX4 SITL instances);
    "each" gives each its own.

    absent ("5" or "2,5-6"): agents whose process is not started (their vehicles
    are: powered, disarmed, at their starts); they may join mid-run with
    `swarm agent --id N` on the values in out_dir/launch.json (a graph of policy
    "ranked" takes them in). Everything a member needs to join is in that file.

    agent_nice: added to every agent process's niceness (None: ``agent_niceness(n)``).
    The vehicles stand for hardware, which never waits for a CPU: when the agents
    ask for more than the cores, the simulator must not be the one starved."""
    if vehicles not in ("fleet", "each"):
        raise ConfigError(f"--vehicles: 'fleet' or 'each', got {vehicles!r}")
    from swarm.app.credentials import make_swarm_credentials, vehicle_key_file
    from swarm.app.recording import McapSink, SwarmRecorder
    from swarm.app.rundir import write_run
    from swarm.app.scenarios import load_scenario, scenario_to_toml
    from swarm.net.acl import LAUNCHER
    from swarm.net.netconfig import NetworkConfig
    from swarm.net.zenoh_transport import ZenohTransport

    sc = load_scenario(scenario_name, agents=agents, duration_s=duration_s)
    from swarm.runtime.agent_logic import require_flyable

    require_flyable(sc)  # before anything starts
    n = sc.n_agents
    away = absent_ids(absent, n)
    present = [i for i in range(1, n + 1) if i not in away]
    out_dir = Path(out_dir)
    logs = out_dir / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    stop = stop_event or threading.Event()
    port = router_port or free_tcp_port()
    base = port_base or free_udp_base(n)
    if insecure:
        log.warning("--insecure: the router takes any session and MAVLink is unsigned; "
                    "anyone on this host's network can read and steer the swarm")
        cred = None
    else:
        cred = make_swarm_credentials(sc, out_dir / "credentials")
    endpoint = f"{'tcp' if insecure else 'tls'}/127.0.0.1:{port}"
    cred_args = [] if cred is None else ["--credentials", str(cred)]
    net = ["--mode", "client", "--connect", endpoint, *cred_args]

    def signing(aid: int) -> list[str]:
        return [] if cred is None else ["--signing-key-file", str(vehicle_key_file(cred, aid))]

    source = np.array(sc.reference if sc.mode == "fixed" else sc.plume.source, float)
    offsets = offsets_of(sc)
    sinks: list = [McapSink(out_dir / "run.mcap")]
    if foxglove is not None:
        sinks.append(foxglove_sink(foxglove))
    recorder = Recorder()
    wire = SwarmRecorder(sinks, np.array(sc.graph.adjacency, float), offsets, rows=recorder)
    group = ProcessGroup(logs)
    supervisor = Supervisor(group, restart)
    deaths_written = 0
    # Every member reads the scenario the launcher loaded (resized, durations overridden),
    # from the run directory, so they cannot disagree with it.
    scen_file = out_dir / "scenario.toml"
    scen_file.write_text(scenario_to_toml(sc))
    scen_arg = str(scen_file.resolve())
    t_wall0 = time.monotonic()
    summary: dict = {}
    # Each member's start-up (imports, session, arming) costs about a CPU second, and
    # they all start at once: t = 0 waits for them on this machine's cores.
    startup_delay_s = STARTUP_DELAY_S + STARTUP_CPU_S * max(0, n - 4) / (os.cpu_count() or 1)
    try:
        router = group.start("router", [*SWARM_COMMAND, "router", "--listen", endpoint,
                                        *(cred_args or ["--insecure"])])
        wait_for_router(endpoint, 15.0, router, logs / "router.log", cred, stop=stop)
        epoch = time.time() + startup_delay_s
        clock_args = ["--epoch", repr(epoch), "--time-scale", repr(time_scale)]
        wire.event("start", -startup_delay_s * time_scale, scenario_toml=scenario_to_toml(sc),
                   epoch=epoch, time_scale=time_scale, secure=not insecure)
        if sc.mode == "plume":
            stop_check(stop, "starting the swarm")
            group.start("plume", [*SWARM_COMMAND, "plume-server", "--scenario", scen_arg, *net,
                                  *clock_args], extra_env)
        stop_check(stop, "starting the swarm")
        if vehicles == "fleet":
            fleet_signing = [] if cred is None else [
                "--signing-key-file", str(vehicle_key_file(cred, "{id}"))]
            for name, ids in fleet_processes(n):
                group.start(name, [*SWARM_COMMAND, "vehicle", "--id", ids, "--scenario",
                                   scen_arg, "--port-base", str(base), *fleet_signing,
                                   *clock_args], extra_env)
        else:
            for aid in range(1, n + 1):
                stop_check(stop, "starting the swarm")
                group.start(f"vehicle{aid}", [*SWARM_COMMAND, "vehicle", "--id", str(aid),
                                              "--scenario", scen_arg, "--port-base", str(base),
                                              *signing(aid), *clock_args], extra_env)
        write_join_info(out_dir / "launch.json", endpoint=endpoint, epoch=epoch,
                        time_scale=time_scale, port_base=base, scenario=scen_arg,
                        credentials=cred, absent=sorted(away))
        nice = agent_niceness(n) if agent_nice is None else agent_nice
        for aid in present:
            # 64 agents take seconds to start, and waiting for them longer: a stop ends
            # the start-up here, not once every member is up and the run's loop reads it.
            stop_check(stop, "starting the swarm")
            group.start(f"agent{aid}", [*SWARM_COMMAND, "agent", "--id", str(aid),
                                        "--scenario", scen_arg, "--port-base", str(base),
                                        "--stats-file", str(logs / f"agent{aid}.json"),
                                        *signing(aid), *net, *clock_args], extra_env,
                        nice=nice)
        with ZenohTransport(NetworkConfig(mode="client", connect=[endpoint], swarm="swarm",
                                          credentials=cred), identity=LAUNCHER) as tr:
            tr.declare_alive_role("recorder")
            subscribe_recording(tr, wire)
            # Ready when every member holds its liveliness token (agents declare theirs
            # once their vehicle answers); a late one is reported, not fatal.
            roles = ["plume"] if sc.mode == "plume" else []
            try:
                wait_for_members(tr, present, roles,
                                 max(1.0, epoch - time.time()) + STARTUP_GRACE_S, group,
                                 stop=stop)
            except SwarmError as err:
                log.warning("%s; going on", err)
            last_print = 0.0
            reached_end = False
            print(f"launching {sc.name}: {n} agents + vehicles"
                  f"{' + plume server' if sc.mode == 'plume' else ''} + router at {endpoint}; "
                  f"time scale {time_scale:g}; logs in {logs}/", flush=True)
            while not stop.is_set():
                sim_t = (time.time() - epoch) * time_scale
                if sim_t >= sc.duration_s:
                    reached_end = True
                    break
                supervisor.check(sim_t)
                for death in public_deaths(supervisor.deaths[deaths_written:]):
                    wire.death(death)
                deaths_written = len(supervisor.deaths)
                if time.monotonic() - last_print >= progress_every_s:
                    last_print = time.monotonic()
                    latest = recorder.latest()
                    members = sorted(tr.alive_members())
                    if latest:
                        pos = np.array([latest[i].position for i in sorted(latest)])
                        off = offsets[[i - 1 for i in sorted(latest)]]
                        centred = pos - off
                        spread = np.linalg.norm(centred - centred.mean(0), axis=1).max()
                        dist = np.linalg.norm(centred - source, axis=1).max()
                        info = f"spread {spread:6.2f} m, max distance to source {dist:6.2f} m"
                    else:
                        info = "waiting for agents"
                    # A long list says nothing: past 12 agents, who is missing.
                    missing = sorted(set(range(1, n + 1)) - set(members))
                    who = (f"{members}" if n <= 12 else f"{len(members)}/{n}" +
                           (f" (missing {missing[:8]}{' ...' if len(missing) > 8 else ''})"
                            if missing else ""))
                    print(f"  t = {max(sim_t, 0):6.1f} / {sc.duration_s:g} s  connected "
                          f"{who}  {info}", flush=True)
                time.sleep(0.05)
            # Hear no more: from here on the recording and the rows are final. What
            # arrived before this instant and waits in a batch is taken first.
            tr.flush()
            wire.freeze()
            dead_at_end = supervisor.dead_at_end()
            # The run is over: the agents stop flying now, not once the rows are built
            # (for 64 agents that took half a second of CPU they overran in).
            group.interrupt([name for name in group.procs if name.startswith("agent")])
            states = recorder.arrays()
            truth = recorder.truth
            drops = tr.dropped
    except BaseException:
        wire.close()  # what was recorded stays readable
        raise
    finally:
        group.stop_all()
    sim_end = (time.time() - epoch) * time_scale
    codes = dict(group.exit_codes)
    loops = agent_loop_stats(logs, n)
    extras = {
        "shell": "processes", "time_scale": time_scale, "exit_codes": codes,
        "states_recorded": {str(i): len(v) for i, v in states.items()},
        "recorder_drops": drops, "wall_s": time.monotonic() - t_wall0,
        "stopped_early": not reached_end,
        "agent_overruns": {str(i): s.get("overruns") for i, s in loops.items()},
        "agent_overrun_times_s": {str(i): s["overrun_times_s"] for i, s in loops.items()
                                  if s.get("overrun_times_s")},
        "agent_overruns_after_end": sum(int(s.get("overruns_after_end") or 0)
                                        for s in loops.values()),
        "agent_jitter_ms_p99": {str(i): s.get("jitter_ms_p99") for i, s in loops.items()},
        "secure": not insecure, "restart_policy": restart,
        "deaths": public_deaths(supervisor.deaths),
        "dead_at_end": dead_at_end,
    }
    wire.event("end", sim_end, summary_extra=extras)
    wire.close()
    if not states:
        raise SwarmError(f"no agent state was recorded (see {logs}/)")
    result = run_result(sc, states, truth)
    failed = lost_agents(n, states, supervisor.deaths, dead_at_end)
    if failed:  # the figures are over the agents that flew to the end
        result = dataclasses.replace(result, failed_at=failed_times(n, failed))
    summary = write_run(result, out_dir, extra=extras)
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


def write_join_info(path: Path, *, endpoint: str, epoch: float, time_scale: float,
                    port_base: int, scenario: str, credentials: Path | None,
                    absent: list[int]) -> None:
    """What a member started by hand needs to join this launch (JSON, no secret: the
    credentials are paths to files of mode 0600)."""
    import json

    from swarm.app.credentials import vehicle_key_file

    cred = None if credentials is None else str(Path(credentials).resolve())
    info = {
        "endpoint": endpoint, "epoch": epoch, "time_scale": time_scale,
        "port_base": port_base, "scenario": scenario, "credentials": cred, "absent": absent,
        "agent_command": ["swarm", "agent", "--id", "N", "--scenario", scenario,
                          "--port-base", str(port_base), "--mode", "client", "--connect",
                          endpoint, *(["--credentials", cred, "--signing-key-file",
                                       str(vehicle_key_file(cred, "N"))] if cred else []),
                          "--epoch", repr(epoch), "--time-scale", repr(time_scale)],
    }
    path.write_text(json.dumps(info, indent=1) + "\n")


def public_deaths(deaths: list[dict]) -> list[dict]:
    """Supervisor death records as the summary and the recording keep them (no pid)."""
    return [{k: v for k, v in d.items() if k != "pid"} for d in deaths]


def offsets_of(sc) -> np.ndarray:
    """The formation offsets (N, 2) m the scenario's method flies with (follower
    policies, the baselines, gather on the source: zeros)."""
    if policy_of(sc).flown_by == "sliding-mode":
        return np.array(sc.offsets(), float)
    return np.zeros((sc.n_agents, 2))


def run_result(sc, states: dict[int, np.ndarray], truth: PlumeTruth | None) -> RunResult:
    """The RunResult of a run over processes from its recorded state rows
    (Recorder.arrays()) and last plume truth: rows resampled latest-before on the
    scenario's record grid, from the first state heard."""
    dt = 1.0 / sc.rates.record_hz
    times = np.arange(0.0, sc.duration_s + 1e-9, dt)
    first = min(float(rows[0, 0]) for rows in states.values())
    times = times[times >= first]
    rs = resample(states, sc.n_agents, times)
    filaments = (np.array(truth.filaments, float).reshape(-1, 2) if truth is not None
                 else np.zeros((0, 2)))
    source = np.array(sc.reference if sc.mode == "fixed" else sc.plume.source, float)
    return RunResult(
        scenario=sc, times=times, positions=rs["x"], references=rs["ref"], eps=rs["eps"],
        s=rs["s"], u=rs["u"], concentration=rs["conc"], modes=rs["modes"], source=source,
        offsets=offsets_of(sc), final_filaments=filaments,
        wind_direction=float(np.deg2rad(sc.wind.direction_deg)),
    )


#: s a recording's messages may wait to be taken, many at once: one wake-up per period
#: instead of one per message (1280 a second at 64 agents); a file's log times are
#: when they were taken.
RECORD_BATCH_S = 0.05


def subscribe_recording(tr, wire) -> None:
    """Subscribe wire (a SwarmRecorder) to every message kind it records on transport tr."""
    from swarm.net.messages import LauncherCommand, SensorReading

    for key, kind, callback in (
            (tr.keys.all_states(), AgentState, wire.on_state),
            (tr.keys.truth(), PlumeTruth, wire.on_truth),
            (f"{tr.keys.swarm}/agent/*/sensor", SensorReading, wire.on_sensor),
            (tr.keys.command(), LauncherCommand, wire.on_command)):
        tr.subscribe(key, kind, callback, maxlen=1, with_payload=True,
                     batch_s=RECORD_BATCH_S)


def foxglove_sink(address: str):
    """A FoxgloveSink serving on "HOST:PORT" (ConfigError naming --foxglove if it cannot)."""
    from swarm.app.recording import FoxgloveSink

    host, _, port = address.rpartition(":")
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ConfigError(f"--foxglove: expected HOST:PORT, got {address!r}")
    try:
        return FoxgloveSink(host, int(port))
    except Exception as err:  # noqa: BLE001 (the SDK raises its own error types)
        raise ConfigError(f"--foxglove: cannot serve on {address}: {err}") from None


def agent_loop_stats(logs: Path, n: int) -> dict[int, dict]:
    """Each agent's loop statistics (its --stats-file), {} for one that wrote none."""
    import json

    stats = {}
    for aid in range(1, n + 1):
        try:
            stats[aid] = json.loads((logs / f"agent{aid}.json").read_text())
        except (OSError, ValueError):
            stats[aid] = {}
    return stats


class LaunchOptions(FrozenConfig):
    """The options of `swarm launch` (its command line, built by swarm.app.shell)."""

    scenario: str = Field("plume-consensus+", description="built-in scenario or TOML file")
    out: Path | None = Field(None, description="run directory (default: runs/NAME-launch)",
                             json_schema_extra={"metavar": "DIR"})
    time_scale: float = Field(2.0, gt=0.0, le=1000.0, description="sim seconds per wall "
                              "second for the simulated vehicles (1.0 is real time)",
                              json_schema_extra={"metavar": "X"})
    duration_s: float | None = Field(None, gt=0.0, description="override the scenario's "
                                     "duration, sim s")
    router_port: int | None = Field(None, ge=1, le=65535, description="TCP port of the router "
                                    "(default: a free one)", json_schema_extra={"metavar": "P"})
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
    vehicles: Literal["fleet", "each"] = Field(
        "fleet", description=f"simulate the vehicles in fleet processes of up to "
        f"{FLEET_SIZE} (one MAVLink endpoint per vehicle, as today's PX4 SITL instances: "
        "agents and MAVSDK see no difference), or each in a process of its own")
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


def build_parser(prog: str = "swarm launch") -> tuple[argparse.ArgumentParser, list]:
    p = shell.OneLineParser(
        prog=prog, description="Launch the swarm as separate processes (router, plume server, "
        "vehicles, agents), show progress, and write a run directory like `swarm simulate`. "
        "Exit 0 when the run is written, 1 when a process or link fails, 2 on bad input "
        "(a bad scenario is refused before anything starts).")
    p.add_argument("scenario", nargs="?", default=argparse.SUPPRESS,
                   help="built-in scenario or TOML file (default: plume-consensus+, the "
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
    summary = launch(opts.scenario, out, opts.time_scale, opts.duration_s, opts.router_port,
                     opts.port_base, stop_event=stop, insecure=opts.insecure,
                     restart=opts.restart, foxglove=opts.foxglove, vehicles=opts.vehicles,
                     agents=opts.agents, absent=opts.absent, agent_nice=opts.agent_nice)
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
    "NICE_ABOVE_AGENTS",
    "ROW_FIELDS",
    "LaunchOptions",
    "Recorder",
    "Supervisor",
    "absent_ids",
    "agent_loop_stats",
    "agent_niceness",
    "build_parser",
    "failed_times",
    "fleet_processes",
    "fleet_ranges",
    "foxglove_option",
    "foxglove_sink",
    "launch",
    "lost_agents",
    "offsets_of",
    "public_deaths",
    "run_result",
    "subscribe_recording",
    "write_join_info",
    "main",
    "resample",
    "state_row",
]


if __name__ == "__main__":
    sys.exit(main())
