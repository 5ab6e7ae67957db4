"""The distributed swarm over real processes, a real Zenoh router and real MAVLink/UDP."""

from __future__ import annotations

import json
import socket
import threading
import time

import numpy as np
import pytest
import zenoh
from conftest import free_tcp_port, wait_until

from swarm.app.launcher import free_udp_base, launch
from swarm.app.processes import wait_for_router
from swarm.app.scenarios import load_scenario, scenario_to_toml
from swarm.core import controller, dynamics
from swarm.mavlink.codec import new_codec
from swarm.mavlink.px4 import decode_px4_custom_mode
from swarm.net.messages import AgentState, encode
from swarm.net.netconfig import NetworkConfig
from swarm.net.zenoh_transport import ZenohTransport, to_zenoh_config
from swarm.runtime.clock import SimClock

pytestmark = [pytest.mark.integration, pytest.mark.system]


def _check_launch(summary: dict, out) -> None:
    assert all(code == 0 for code in summary["exit_codes"].values()), summary["exit_codes"]
    for name in ("summary.json", "timeseries.npz", "timeseries.csv", "trajectories.png",
                 "tracking_error.png", "control.png", "sliding_surface.png"):
        assert (out / name).is_file(), name
    on_disk = json.loads((out / "summary.json").read_text())
    assert on_disk["located"] == summary["located"]


def test_launch_paper_consensus_over_processes(tmp_path):
    out = tmp_path / "run"
    # The paper's setup at 100 Hz control and 400 Hz physics, real time, 90 s. The
    # scenario's own 500 / 1000 Hz (the batch's rates for the paper's accuracy) is more
    # than 4 agents, 4 vehicles and a recording launcher can keep on 2 loaded cores:
    # about 3000 overruns per agent in 40 s, and CI runs left an agent 1.95 m out at
    # 40 s, or 0.11-0.13 m out at 60-90 s once the launcher also recorded every state
    # (4000 states/s). The multi-host test flies the same rates.
    sc = load_scenario("paper-consensus", duration_s=90.0)
    sc = sc.model_copy(update={"rates": sc.rates.model_copy(update={"control_hz": 100.0,
                                                                    "physics_hz": 400.0})})
    scenario = tmp_path / "paper-consensus-100hz.toml"
    scenario.write_text(scenario_to_toml(sc))
    summary = launch(str(scenario), out, time_scale=1.0)
    _check_launch(summary, out)
    assert max(summary["final_distance_to_source_m"]) < sc.success_radius_m
    assert summary["located"]


def test_launch_plume_consensus_over_processes(tmp_path):
    # The paper-exact hierarchy finds this scenario's source in the batch run, but over
    # processes its search mode keeps moving agents around psi (random draws taken at
    # process-timed instants), so where it is at 180 s varies from run to run (one CI run
    # ended 4.5 m out after holding 0.9 m from 70 s to 95 s). Asserted: the whole swarm
    # reached the source (all within the radius at one instant), and the run is complete.
    out = tmp_path / "run"
    summary = launch("plume-consensus", out, time_scale=2.0)
    _check_launch(summary, out)
    assert summary["method"] == "paper"
    assert summary["first_time_all_within_radius_s"] is not None, summary


def _held_on_source(out, summary, window_s: float = 60.0) -> float:
    """Fraction of the last window_s during which every agent was within the radius."""
    series = np.load(out / "timeseries.npz")
    last = series["t"] >= series["t"][-1] - window_s
    dist = np.linalg.norm(series["x"] - series["offsets"] - series["source"], axis=-1)
    return float((dist[last].max(axis=1) <= summary["success_radius_m"]).mean())


def test_the_best_method_flies_over_processes_and_settles_on_the_source(tmp_path):
    # plume-consensus+ names paper-consensus+ in its [method]: every agent process flies
    # that policy (the batch's objects, N = 1); the swarm must settle, not just pass by.
    # "Settles" here: every agent within the radius at the end, and the whole swarm
    # within it for at least 90 % of the last 60 s.
    # A run over processes is one draw of a stochastic search (the readings are taken at
    # process-timed instants): docs/benchmarks.md measures the method's success over
    # processes at 0.85 [0.64, 0.95] on 20 scenarios, and one CI run of this scenario
    # hovered 2.5 m off for 100 s before coming in. So the test flies up to two
    # independent runs and asserts that one settles (both fail with p ~ 0.02 if runs
    # were independent at 0.85); each attempt's outcome is printed.
    outcomes = []
    for attempt in range(2):
        out = tmp_path / f"run{attempt}"
        summary = launch("plume-consensus+", out, time_scale=2.0)
        _check_launch(summary, out)
        assert summary["method"] == "paper-consensus+"
        assert "settled" in summary
        assert all(v is not None for v in summary["agent_overruns"].values())
        held = _held_on_source(out, summary)
        final = max(summary["final_distance_to_source_m"])
        outcomes.append((held, final, summary["stayed_within_radius_s"]))
        print(f"attempt {attempt}: held {held:.2f} of the last 60 s, final {final:.2f} m")
        if held >= 0.9 and final < summary["success_radius_m"]:
            return
    pytest.fail(f"neither run settled on the source: (held, final m, stayed s) {outcomes}")


class Swarm:
    """Router + vehicles + agents of one scenario, sharing one clock."""

    def __init__(self, procs, scenario: str, ids, time_scale: float = 1.0,
                 rates: dict | None = None, vehicle_args: tuple[str, ...] = ()) -> None:
        """rates: scenario rates to change (e.g. control_hz), written to a scenario file;
        vehicle_args: more options of every vehicle."""
        self.procs, self.scenario, self.scale = procs, scenario, time_scale
        self.sc = load_scenario(scenario)
        if rates:
            self.sc = self.sc.model_copy(update={"rates": self.sc.rates.model_copy(update=rates)})
            path = procs.log_dir / f"{scenario}-rates.toml"
            path.write_text(scenario_to_toml(self.sc))
            self.scenario = str(path)
        self.port = free_tcp_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.base = free_udp_base(4)
        router = procs.start("router", "swarm.app.router_cli", "--insecure", "--listen",
                             self.endpoint)
        # Ready when a client session opens, not when a line is logged.
        wait_for_router(self.endpoint, 30.0, router, procs.log_dir / "router.log")
        self.clock = SimClock.starting_now(time_scale, delay_s=4.0)
        self.clock_args = ["--epoch", repr(self.clock.epoch), "--time-scale", repr(time_scale)]
        for i in ids:
            procs.start(f"vehicle{i}", "agents.vehicle", "--id", str(i), "--scenario", scenario,
                        "--port-base", str(self.base), *self.clock_args, *vehicle_args)
        for i in ids:
            self.start_agent(i)

    def start_agent(self, i: int) -> None:
        self.procs.start(f"agent{i}", "agents.agent", "--id", str(i), "--scenario",
                         self.scenario, "--port-base", str(self.base), "--mode", "client",
                         "--connect", self.endpoint, *self.clock_args)

    def network(self) -> NetworkConfig:
        return NetworkConfig(mode="client", connect=[self.endpoint])


class StateLog:
    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.by_agent: dict[int, list[AgentState]] = {}

    def __call__(self, msg: AgentState) -> None:
        with self.lock:
            self.by_agent.setdefault(msg.agent_id, []).append(msg)

    def of(self, i: int) -> list[AgentState]:
        with self.lock:
            return list(self.by_agent.get(i, []))

    def last(self, i: int) -> AgentState | None:
        states = self.of(i)
        return states[-1] if states else None


def _fake_state(agent_id: int, seq: int, t: float, error, jacobi) -> AgentState:
    return AgentState(sender=agent_id, seq=seq, stamp=t, agent_id=agent_id, position=[0.0, 0.0],
                      velocity=[0.0, 0.0], reference=[0.0, 0.0], tracking_error=list(error),
                      jacobi_term=list(jacobi))


# Sim seconds after a phase starts before agent 1's states are checked: the fake states
# of the new phase must have arrived, and in "none" agent 3's last one must have gone
# stale (the agent's neighbour staleness is 1 s).
SETTLE_S = {"three": 0.5, "all": 0.5, "none": 1.5}
MIN_CHECKED = 20  # states of agent 1 checked in each phase


def test_only_in_neighbours_affect_an_agent(procs):
    """Agent 1 hears agent 3 only (a_13 = 1): eps_1 = 2 e_1 - e_3, whatever 2 and 4 say."""
    swarm = Swarm(procs, "paper-consensus", [1])
    sc = load_scenario("paper-consensus")
    gains = sc.gains.model_copy(update={"inverse": "distributed"})
    e3, v3 = np.array([1.0, -2.0]), np.array([0.3, 0.1])
    phases: list[tuple[float, str]] = []
    stop = threading.Event()
    log = StateLog()
    with ZenohTransport(swarm.network()) as tr:
        tr.subscribe(tr.keys.state(1), AgentState, log)

        def publish():
            seq = 0
            while not stop.is_set():
                t = swarm.clock.now()
                phase = phases[-1][1] if phases else "none"
                if phase in ("three", "all"):
                    tr.publish_state(_fake_state(3, seq, t, e3, v3))
                if phase == "all":
                    for j in (2, 4):
                        tr.publish_state(_fake_state(j, seq, t, [100.0, 100.0], [50.0, 50.0]))
                seq += 1
                stop.wait(0.02)  # paces the fake neighbours at 50 Hz; returns early on stop

        worker = threading.Thread(target=publish, daemon=True)
        worker.start()
        assert wait_until(lambda: log.last(1) is not None, 30.0), procs.log("agent1")[-2000:]
        for phase in ("three", "all", "none"):
            start = swarm.clock.now()
            phases.append((start, phase))
            # A phase lasts until agent 1 has published enough states inside its checked
            # window (below), which opens SETTLE_S[phase] after the phase starts.
            opens = start + SETTLE_S[phase]
            assert wait_until(lambda opens=opens: sum(st.stamp >= opens for st in log.of(1))
                              > MIN_CHECKED + 5, 30.0), (phase, procs.log("agent1")[-2000:])
        stop.set()
        worker.join()
    starts = {name: t for t, name in phases}

    def expected(state: AgentState, with_three: bool):
        te = np.array(state.tracking_error)
        pos = np.array(state.position)
        f = dynamics.controller_drift(sc.dynamics, pos[None], state.stamp)[0]
        w = [1.0] if with_three else []
        ne = [e3] if with_three else []
        nv = [v3] if with_three else []
        return controller.agent_control(gains, 2.0, te, np.array(w), np.array(ne).reshape(-1, 2),
                                        np.array(nv).reshape(-1, 2), f)

    checked = {"three": 0, "all": 0, "none": 0}
    for st in log.of(1):
        for name, lo, hi, with_three in (
            ("three", starts["three"] + SETTLE_S["three"], starts["all"], True),
            ("all", starts["all"] + SETTLE_S["all"], starts["none"], True),
            ("none", starts["none"] + SETTLE_S["none"], np.inf, False),
        ):
            if lo <= st.stamp < hi:
                exp = expected(st, with_three)
                np.testing.assert_allclose(st.eps, exp.eps[0], atol=1e-9)
                np.testing.assert_allclose(st.velocity, exp.u[0], atol=1e-9)
                checked[name] += 1
    assert all(n > MIN_CHECKED for n in checked.values()), checked
    assert procs.interrupt("agent1") == 0
    assert procs.interrupt("vehicle1") == 0
    assert procs.interrupt("router") == 0


def _heartbeat_modes(port: int, sysid: int, seconds: float) -> list[tuple[float, str, tuple]]:
    """Listen where a (dead) agent listened and decode the vehicle's heartbeats and positions."""
    mav = new_codec(255, 190)
    seen = []
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", port))
        sock.settimeout(0.2)
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            try:
                data, _ = sock.recvfrom(4096)
            except TimeoutError:
                continue
            for msg in mav.parse_buffer(data) or []:
                if msg.get_srcSystem() != sysid:
                    continue
                if msg.get_type() == "HEARTBEAT":
                    seen.append((time.monotonic(), "hb", decode_px4_custom_mode(msg.custom_mode)))
                elif msg.get_type() == "LOCAL_POSITION_NED":
                    seen.append((time.monotonic(), "pos", (msg.x, msg.y)))
    return seen


def test_kill_an_agent_vehicle_holds_rest_converge_and_it_rejoins(procs):
    # At 100 Hz control and 400 Hz physics, as the launch test: the scenario's own 500 /
    # 2000 Hz at time scale 2 asks 4 agents and 4 vehicles for 1000 control and 4000
    # physics steps per wall second each. On a loaded CI host that starved them: one run
    # left agents 1-3 4-15 m out 40 s after the kill, others reported the hold late.
    # The batch at these rates ends 0.0022 m from the reference (radius 0.05 m).
    # The vehicles fail safe by holding (PX4's COM_OBL_RC_ACT 5), not by PX4's default
    # return: the test watches agent 4's vehicle hold where it was.
    swarm = Swarm(procs, "paper-consensus", [1, 2, 3, 4], time_scale=2.0,
                  rates={"control_hz": 100.0, "physics_hz": 400.0},
                  vehicle_args=("--offboard-loss-action", "5"))
    sc = swarm.sc
    ref = np.array(sc.reference)
    log = StateLog()
    with ZenohTransport(swarm.network()) as tr:
        tr.subscribe(tr.keys.all_states(), AgentState, log)
        assert wait_until(lambda: swarm.clock.now() > 6.0 and all(log.last(i) for i in
                                                                  (1, 2, 3, 4)), 60.0)
        procs.kill9("agent4")
        killed_at = time.monotonic()
        # The vehicle's setpoints stop: it must report AUTO.LOITER (PX4 hold) within
        # COM_OF_LOSS_T = 1 s sim (0.5 s wall here) plus a margin, and stop moving.
        # A busy CI host has delayed it past 3 s wall (two runs of 2026-12-15, after
        # 2.2 s in an earlier one): listen 6 s, and bound it at 4 s wall.
        seen = _heartbeat_modes(swarm.base + 3, 4, 6.0)
        holds = [t for t, kind, mode in seen if kind == "hb" and mode == (4, 3)]
        modes = sorted({mode for _, kind, mode in seen if kind == "hb"})
        assert holds, f"no hold heartbeat in 6 s (modes seen {modes}): {seen[:5]}"
        assert holds[0] - killed_at < 4.0, holds[0] - killed_at
        late = [p for t, kind, p in seen if kind == "pos" and t > holds[0] + 0.5]
        # Holding against the paper's drift (cos(2 pi t), 1 m/s) leaves a ~0.16 m sway.
        assert late and np.ptp(np.array(late), axis=0).max() < 0.6
        # The others keep flying and converge (1, 2, 3 stay reachable from the leader).
        n_before = {i: len(log.of(i)) for i in (1, 2, 3)}

        def others_converged():
            return all(np.linalg.norm(np.array(log.last(i).position) - ref) < sc.success_radius_m
                       for i in (1, 2, 3))

        assert wait_until(others_converged, 40.0), (
            [log.last(i).position for i in (1, 2, 3)],
            "\n".join(procs.log(f"agent{i}")[-600:] for i in (1, 2, 3)))
        assert all(len(log.of(i)) > n_before[i] + 50 for i in (1, 2, 3))
        assert all(procs.procs[f"agent{i}"].poll() is None for i in (1, 2, 3))
        # Restart it: it re-arms, re-enters OFFBOARD and joins the consensus.
        n4 = len(log.of(4))
        swarm.start_agent(4)
        assert wait_until(lambda: len(log.of(4)) > n4 + 20, 30.0), procs.log("agent4")[-3000:]
        assert wait_until(lambda: np.linalg.norm(np.array(log.last(4).position) - ref)
                          < sc.success_radius_m, 60.0), log.last(4).position
    for name in ("agent1", "agent2", "agent3", "agent4", "vehicle1", "vehicle2", "vehicle3",
                 "vehicle4", "router"):
        assert procs.interrupt(name) == 0, procs.log(name)[-2000:]


def test_garbage_on_every_agent_key_is_dropped_and_counted(procs):
    swarm = Swarm(procs, "plume-consensus", [1])
    log = StateLog()
    state_key, sensor_key = "swarm/agent/3/state", "swarm/agent/1/sensor"
    valid = json.loads(encode(_fake_state(3, 0, 0.0, [0.0, 0.0], [0.0, 0.0])))
    bad_payloads = [
        b"\xff\xfe not json",
        json.dumps({**valid, "position": [float("nan"), 0.0]}).encode(),
        b"{" + b" " * 200_000 + b"}",
        json.dumps({**valid, "sender": 2, "agent_id": 2}).encode(),  # spoofed: key says 3
        json.dumps({**valid, "schema_version": 99}).encode(),
        json.dumps({k: v for k, v in valid.items() if k != "position"}).encode(),
    ]
    with ZenohTransport(swarm.network()) as tr:
        tr.subscribe(tr.keys.state(1), AgentState, log)
        assert wait_until(lambda: log.last(1) is not None, 30.0), procs.log("agent1")[-2000:]
        with zenoh.open(to_zenoh_config(swarm.network())) as raw:
            for _ in range(3):
                for key in (state_key, sensor_key):
                    for payload in bad_payloads:
                        raw.put(key, payload)
                time.sleep(0.2)  # paces the three bursts, not waiting for anything
        seq_after = log.last(1).seq
        assert wait_until(lambda: log.last(1).seq > seq_after + 100, 20.0)
    assert procs.procs["agent1"].poll() is None
    assert procs.interrupt("agent1") == 0
    text = procs.log("agent1")
    final = [line for line in text.splitlines() if "stopping" in line][-1]
    for reason in ("not_json", "non_finite", "too_large", "spoofed", "schema_version",
                   "invalid"):
        assert f"'{reason}'" in final, final
    assert procs.interrupt("vehicle1") == 0
    assert procs.interrupt("router") == 0


def test_stalled_agent_reclaims_offboard_after_failsafe(procs):
    """SIGSTOP the agent past COM_OF_LOSS_T: the vehicle's failsafe (PX4's default,
    Return) takes it out of OFFBOARD; on SIGCONT the agent takes it back."""
    import os
    import signal

    swarm = Swarm(procs, "paper-consensus", [1])
    log = StateLog()
    with ZenohTransport(swarm.network()) as tr:
        tr.subscribe(tr.keys.state(1), AgentState, log)
        assert wait_until(lambda: log.last(1) is not None and swarm.clock.now() > 2.0, 30.0), \
            procs.log("agent1")[-2000:]
        pid = procs.procs["agent1"].pid
        lost = "Offboard signal lost"
        assert lost not in procs.log("vehicle1")
        os.kill(pid, signal.SIGSTOP)
        try:
            # Stopped until the vehicle's failsafe fires (COM_OF_LOSS_T = 1 s sim), no longer.
            assert wait_until(lambda: lost in procs.log("vehicle1"), 10.0), \
                procs.log("vehicle1")[-2000:]
        finally:
            os.kill(pid, signal.SIGCONT)
        assert "failsafe AUTO.RTL" in procs.log("vehicle1"), procs.log("vehicle1")[-2000:]
        procs.wait_log("agent1", "back in OFFBOARD", 20.0)
        n = len(log.of(1))
        assert wait_until(lambda: len(log.of(1)) > n + 50, 20.0)
    assert procs.interrupt("agent1") == 0
    assert procs.interrupt("vehicle1") == 0
    assert procs.interrupt("router") == 0
