"""`swarm launch`: the whole swarm as separate OS processes, recorded from the wire.

Starts a Zenoh router, the plume server (plume scenarios), one simulated
vehicle and one agent per graph node (subprocess, never fork), shows live
progress, stops everything at the end or on Ctrl-C (agents first, so they hold
and disarm), leaves no process behind, and writes the same run directory as
`swarm simulate` from the states the agents published.

All processes share one clock: an epoch a few seconds in the future (sim t = 0)
and a time scale. Scale 1.0 is real time (real vehicles); a larger scale runs
a simulated swarm faster, as long as the control loop still resolves the
dynamics (each process's loop rates are in sim Hz, so its wall rate grows).
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

from swarm.errors import ConfigError, SwarmError
from swarm.messages import AgentState, PlumeTruth

log = logging.getLogger("swarm.launch")

STARTUP_DELAY_S = 6.0  # wall s between starting processes and sim t = 0
MODE_CODES = {"idle": 0, "surge": 1, "cast": 2, "search": 3, "hold": 0}


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def free_udp_base(count: int) -> int:
    """A port base p such that p+i and p+40+i (i < count) are free UDP ports now."""
    for _ in range(200):
        base = int(np.random.default_rng().integers(20000, 60000))
        ok = True
        for port in [base + i for i in range(count)] + [base + 40 + i for i in range(count)]:
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                try:
                    s.bind(("127.0.0.1", port))
                except OSError:
                    ok = False
                    break
        if ok and count <= 40:
            return base
    raise SwarmError("no free UDP port range for the vehicles")


class ProcessGroup:
    """Child processes in their own sessions; stopped by signal, exit codes kept."""

    def __init__(self, log_dir: Path) -> None:
        self.log_dir = log_dir
        self.procs: dict[str, subprocess.Popen] = {}
        self.exit_codes: dict[str, int | None] = {}

    def start(self, name: str, args: list[str], env: dict | None = None) -> subprocess.Popen:
        with open(self.log_dir / f"{name}.log", "w") as out:  # the child keeps its own copy
            proc = subprocess.Popen(
                [sys.executable, *args], stdout=out, stderr=subprocess.STDOUT,
                start_new_session=True,
                env={**os.environ, **(env or {}), "PYTHONUNBUFFERED": "1"},
            )
        self.procs[name] = proc
        return proc

    def alive(self) -> list[str]:
        return [n for n, p in self.procs.items() if p.poll() is None]

    def stop(self, names: list[str], timeout_s: float = 10.0) -> None:
        for n in names:
            p = self.procs.get(n)
            if p is not None and p.poll() is None:
                p.send_signal(signal.SIGINT)
        deadline = time.monotonic() + timeout_s
        for n in names:
            p = self.procs.get(n)
            if p is None:
                continue
            try:
                p.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                log.warning("%s did not stop on SIGINT; killing it", n)
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
            self.exit_codes[n] = p.returncode

    def stop_all(self) -> None:
        # Agents first (they hold and disarm their vehicles), then the rest.
        agents = [n for n in self.procs if n.startswith("agent")]
        vehicles = [n for n in self.procs if n.startswith("vehicle")]
        others = [n for n in self.procs if n not in agents + vehicles and n != "router"]
        for names in (agents, vehicles, others, ["router"]):
            self.stop(names)


def wait_for_line(path: Path, text: str, timeout_s: float, proc: subprocess.Popen) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if path.exists() and text in path.read_text(errors="replace"):
            return
        if proc.poll() is not None:
            raise SwarmError(f"{path.stem} exited with {proc.returncode}: "
                             f"{path.read_text(errors='replace')[-500:]}")
        time.sleep(0.05)
    raise SwarmError(f"{path.stem} did not print {text!r} within {timeout_s} s")


class Recorder:
    """Keeps every AgentState heard on the wire (callbacks only append)."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.states: dict[int, list[AgentState]] = {}
        self.truth: PlumeTruth | None = None

    def on_state(self, msg: AgentState) -> None:
        with self.lock:
            self.states.setdefault(msg.agent_id, []).append(msg)

    def on_truth(self, msg: PlumeTruth) -> None:
        self.truth = msg

    def latest(self) -> dict[int, AgentState]:
        with self.lock:
            return {i: v[-1] for i, v in self.states.items() if v}


def resample(states: dict[int, list[AgentState]], n: int, times: np.ndarray) -> dict:
    """Latest-before values of each agent on a uniform time grid."""
    out = {k: np.full((times.size, n, 2), np.nan) for k in ("x", "ref", "eps", "s", "u")}
    conc = np.zeros((times.size, n))
    modes = np.zeros((times.size, n), dtype=np.int8)
    for aid, seq in states.items():
        if not 1 <= aid <= n or not seq:
            continue
        seq = sorted(seq, key=lambda m: m.stamp)
        stamps = np.array([m.stamp for m in seq])
        idx = np.searchsorted(stamps, times, side="right") - 1
        i = aid - 1
        for k, j in enumerate(idx):
            m = seq[max(j, 0)]
            out["x"][k, i] = m.position
            out["ref"][k, i] = m.reference
            out["eps"][k, i] = m.eps
            out["s"][k, i] = m.s
            out["u"][k, i] = m.velocity
            conc[k, i] = m.concentration
            modes[k, i] = MODE_CODES.get(m.mode, 0)
    return {**out, "conc": conc, "modes": modes}


def launch(scenario_name: str, out_dir: Path, time_scale: float = 1.0,
           duration_s: float | None = None, router_port: int | None = None,
           port_base: int | None = None, progress_every_s: float = 2.0,
           stop_event: threading.Event | None = None, extra_env: dict | None = None) -> dict:
    """Run the swarm; returns the summary dict written to out_dir/summary.json."""
    from swarm.rundir import write_run
    from swarm.scenarios import load_scenario
    from swarm.simulator import RunResult
    from swarm.transport import NetworkConfig, ZenohTransport

    sc = load_scenario(scenario_name, duration_s=duration_s)
    n = sc.n_agents
    out_dir = Path(out_dir)
    logs = out_dir / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    stop = stop_event or threading.Event()
    port = router_port or free_tcp_port()
    base = port_base or free_udp_base(n)
    endpoint = f"tcp/127.0.0.1:{port}"
    net = ["--mode", "client", "--connect", endpoint]
    group = ProcessGroup(logs)
    scen_arg = scenario_name if not Path(scenario_name).is_file() else str(
        Path(scenario_name).resolve())
    t_wall0 = time.monotonic()
    summary: dict = {}
    try:
        router = group.start("router", ["-m", "swarm.router", "--listen", endpoint])
        wait_for_line(logs / "router.log", "listening", 15.0, router)
        epoch = time.time() + STARTUP_DELAY_S
        clock_args = ["--epoch", repr(epoch), "--time-scale", repr(time_scale)]
        if sc.mode == "plume":
            group.start("plume", ["-m", "plume_server", "--scenario", scen_arg, *net,
                                  *clock_args], extra_env)
        for aid in range(1, n + 1):
            group.start(f"vehicle{aid}", ["-m", "agents.vehicle", "--id", str(aid),
                                          "--scenario", scen_arg, "--port-base", str(base),
                                          *clock_args], extra_env)
        for aid in range(1, n + 1):
            group.start(f"agent{aid}", ["-m", "agents.agent", "--id", str(aid),
                                        "--scenario", scen_arg, "--port-base", str(base),
                                        *net, *clock_args], extra_env)
        recorder = Recorder()
        with ZenohTransport(NetworkConfig(mode="client", connect=[endpoint],
                                          swarm="swarm")) as tr:
            tr.declare_alive_role("recorder")
            tr.subscribe(tr.keys.all_states(), AgentState, recorder.on_state, maxlen=1)
            tr.subscribe(tr.keys.truth(), PlumeTruth, recorder.on_truth, maxlen=1)
            source = np.array(sc.reference if sc.mode == "fixed" else sc.plume.source, float)
            offsets = np.array(sc.offsets(), float)
            last_print = 0.0
            print(f"launching {sc.name}: {n} agents + vehicles"
                  f"{' + plume server' if sc.mode == 'plume' else ''} + router at {endpoint}; "
                  f"time scale {time_scale:g}; logs in {logs}/", flush=True)
            while not stop.is_set():
                sim_t = (time.time() - epoch) * time_scale
                if sim_t >= sc.duration_s:
                    break
                dead = [name for name in group.procs if group.procs[name].poll() is not None]
                if dead:
                    raise SwarmError(f"process(es) exited early: {', '.join(dead)} "
                                     f"(see {logs}/)")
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
                    print(f"  t = {max(sim_t, 0):6.1f} / {sc.duration_s:g} s  connected "
                          f"{members}  {info}", flush=True)
                time.sleep(0.05)
            states = {i: list(v) for i, v in recorder.states.items()}
            truth = recorder.truth
            drops = tr.dropped
    finally:
        group.stop_all()
    codes = dict(group.exit_codes)
    if not states:
        raise SwarmError(f"no agent state was recorded (see {logs}/)")
    dt = 1.0 / sc.rates.record_hz
    times = np.arange(0.0, sc.duration_s + 1e-9, dt)
    first = min(s[0].stamp for s in states.values() if s)
    times = times[times >= first]
    rs = resample(states, n, times)
    filaments = (np.array(truth.filaments, float).reshape(-1, 2) if truth is not None
                 else np.zeros((0, 2)))
    result = RunResult(
        scenario=sc, times=times, positions=rs["x"], references=rs["ref"], eps=rs["eps"],
        s=rs["s"], u=rs["u"], concentration=rs["conc"], modes=rs["modes"], source=source,
        offsets=offsets, final_filaments=filaments,
        wind_direction=float(np.deg2rad(sc.wind.direction_deg)),
    )
    summary = write_run(result, out_dir, extra={
        "shell": "processes", "time_scale": time_scale, "exit_codes": codes,
        "states_recorded": {str(i): len(v) for i, v in states.items()},
        "recorder_drops": drops, "wall_s": time.monotonic() - t_wall0,
    })
    return summary


def build_parser(prog: str = "swarm launch") -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=prog, description="Launch the swarm as separate processes (router, plume server, "
        "vehicles, agents), show progress, and write a run directory like `swarm simulate`.")
    p.add_argument("scenario", nargs="?", default="plume-consensus",
                   help="built-in scenario or TOML file (default: plume-consensus)")
    p.add_argument("--out", help="run directory (default: runs/NAME-launch)")
    p.add_argument("--time-scale", type=float, default=2.0,
                   help="sim seconds per wall second for the simulated vehicles (default 2.0; "
                   "1.0 is real time)")
    p.add_argument("--duration", type=float, help="override the scenario's duration, sim s")
    p.add_argument("--router-port", type=int, help="TCP port of the router (default: a free one)")
    p.add_argument("--port-base", type=int,
                   help="MAVLink port base (default: a free range; PX4 SITL uses 14540)")
    return p


def main(argv: list[str] | None = None) -> int:
    ns = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(message)s")
    if ns.time_scale <= 0:
        print("swarm launch: error: --time-scale must be > 0", file=sys.stderr)
        return 2
    stop = threading.Event()

    def handler(signum, frame):
        print("\nstopping the swarm ...", flush=True)
        stop.set()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
    try:
        from swarm.scenarios import load_scenario

        name = load_scenario(ns.scenario).name
        out = Path(ns.out) if ns.out else Path("runs") / f"{name}-launch"
        summary = launch(ns.scenario, out, ns.time_scale, ns.duration, ns.router_port,
                         ns.port_base, stop_event=stop)
    except ConfigError as err:
        print(f"swarm launch: error: {err}", file=sys.stderr)
        return 2
    except SwarmError as err:
        print(f"swarm launch: failed: {err}", file=sys.stderr)
        return 1
    from swarm.cli import _print_summary

    _print_summary(summary, out)
    bad = {k: v for k, v in summary["exit_codes"].items() if v != 0}
    if bad:
        print(f"warning: non-zero exit codes {bad}", file=sys.stderr)
    return 0


__all__ = [
    "ProcessGroup",
    "Recorder",
    "build_parser",
    "free_tcp_port",
    "free_udp_base",
    "launch",
    "main",
    "resample",
    "wait_for_line",
]


if __name__ == "__main__":
    sys.exit(main())
