"""Core benchmarks (`swarm bench`): plume step and sampling, simulator throughput, the
vehicle fleet's MAVLink work per vehicle (no sockets), and an agent tick's parts hot
and cold.

Prints figures; asserts nothing. Compare ratios within one run: these machines
are shared and noisy.
"""

from __future__ import annotations

import time

import numpy as np

from swarm.app.scenarios import load_scenario
from swarm.core import plume
from swarm.core.config import PlumeConfig, WindConfig
from swarm.core.graph import spanning_tree_graph
from swarm.sim.simulator import simulate


def _best_of(fn, repeats: int) -> float:
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def plume_rows(counts=(100, 1_000, 10_000), points: int = 64, steps: int = 20) -> list[dict]:
    """Step time per filament and sample throughput at the given filament counts."""
    rows = []
    wind_cfg = WindConfig(meander=False)
    wind_state = plume.initial_wind(wind_cfg)
    wind = plume.wind_velocity(wind_state, wind_cfg)
    for count in counts:
        dt = 0.1
        cfg = PlumeConfig(filaments_per_second=count / 60.0, max_age_s=60.0, dt=dt)
        rng = np.random.default_rng(0)
        state = plume.initial_plume(cfg)
        for _ in range(int(60.0 / dt) + 1):  # fill to capacity
            state = plume.step_plume(state, cfg, wind, dt, rng)
        active = int(state.active.sum())

        def run_steps(state=state, cfg=cfg, rng=rng, dt=dt):
            s = state
            for _ in range(steps):
                s = plume.step_plume(s, cfg, wind, dt, rng)

        step_s = _best_of(run_steps, 3) / steps
        pts = rng.uniform(-10, 50, size=(points, 2))
        sample_s = _best_of(lambda s=state, c=cfg, p=pts: plume.concentration(s, c, p), 5)
        rows.append({
            "filaments": active,
            "step_us": step_s * 1e6,
            "step_ns_per_filament": step_s / max(active, 1) * 1e9,
            "sample_pairs_per_s": points * active / sample_s,
        })
    return rows


def simulator_rows(sizes=(4, 64, 1024), duration_s: float = 5.0) -> list[dict]:
    """Agent-steps per second (physics steps x agents / wall s) on the plume scenario.

    The plume warm-up is skipped so the figure is the agents' loop, not the plume's.
    """
    rows = []
    base = load_scenario("plume-consensus")
    sc = base.model_copy(update={"duration_s": duration_s,
                                 "plume": base.plume.model_copy(update={"warmup_s": 0.0})})
    for n in sizes:
        graph = spanning_tree_graph(n, np.random.default_rng(n))
        for inverse in ("distributed", "centralised"):
            s2 = sc.model_copy(update={"gains": sc.gains.model_copy(update={"inverse": inverse})})
            t0 = time.perf_counter()
            simulate(s2, graph=graph, record=False)
            wall = time.perf_counter() - t0
            steps = duration_s * sc.rates.physics_hz
            rows.append({
                "agents": n, "inverse": inverse, "wall_s": wall,
                "agent_steps_per_s": steps * n / wall, "realtime_factor": duration_s / wall,
            })
    return rows


def fleet_rows(sizes=(1, 64), sim_s: float = 5.0, setpoint_hz: float = 20.0) -> list[dict]:
    """CPU ms per sim second of a vehicle fleet's work without its sockets: n signed
    vehicles on one FleetPhysics at the scenario default 200 Hz, their telemetry at
    its default rates (about 50 frames/s each), and setpoint_hz signed setpoints/s
    into each, packed by an agent's codec. Split: physics, telemetry out (due checks,
    messages, packing, signing), setpoints in (decode, signature, handling)."""
    from swarm.mavlink.codec import new_codec, pack_velocity_setpoint
    from swarm.mavlink.physics import FleetPhysics
    from swarm.mavlink.vehicle import VehicleConfig, VehicleEndpoint

    key = bytes(range(32))
    rows = []
    for n in sizes:
        configs = [VehicleConfig(agent_id=i, signing_key=key.hex(), start=(float(i), 0.0))
                   for i in range(1, n + 1)]
        physics = FleetPhysics(configs[0].dynamics, configs[0].physics_hz, 0.0)
        vehicles = [VehicleEndpoint(c, 0.0, physics) for c in configs]
        agents = [new_codec(c.agent_id, 191, key) for c in configs]
        every = max(1, round(configs[0].physics_hz / setpoint_hz))
        cpu = {"physics": 0.0, "telemetry": 0.0, "setpoints": 0.0}
        frames = 0
        for k in range(1, int(sim_s * configs[0].physics_hz) + 1):
            now = k * physics.dt
            c0 = time.process_time()
            physics.advance(now)
            c1 = time.process_time()
            for v in vehicles:
                if v.due(now):
                    frames += len(v.tick(now))
            c2 = time.process_time()
            cpu["physics"] += c1 - c0
            cpu["telemetry"] += c2 - c1
            if k % every == 0:
                for v, agent in zip(vehicles, agents, strict=True):
                    v.receive(pack_velocity_setpoint(agent, int(now * 1e3), v.model.sysid, 1,
                                                     1, 3527, 0.1, 0.2, 0.0), now)
                cpu["setpoints"] += time.process_time() - c2
        ms = {k: 1e3 * v / sim_s for k, v in cpu.items()}
        rows.append({"vehicles": n, "ms_per_sim_s": sum(ms.values()),
                     **{f"{k}_ms": v for k, v in ms.items()},
                     "frames_per_s_each": frames / sim_s / n,
                     "setpoints_accepted": sum(v.counters["setpoints"] for v in vehicles)})
    return rows


def _cpu_per_call_us(fn, calls: int, period_s: float = 0.0) -> float:
    """CPU us per call of fn, each call period_s after the last (0: back to back)."""
    start = time.process_time()
    for _ in range(calls):
        fn()
        if period_s:
            time.sleep(period_s)
    return (time.process_time() - start) / calls * 1e6


def tick_rows(period_s: float = 0.05, cold_calls: int = 100, hot_calls: int = 2000) -> list[dict]:
    """CPU us of each pure part of an agent's tick (scale-consensus, a signed link), called
    back to back (hot) and once every period_s as an agent calls it (cold, the wake-up of
    a bare sleep of period_s taken out): a process that sleeps between ticks finds its
    caches cold, and the cold figure is what an agent pays."""
    from pymavlink.dialects.v20 import common as mavlink

    from swarm.app.scenarios import load_scenario
    from swarm.mavlink.codec import decode_datagram, new_codec, pack_velocity_setpoint
    from swarm.net.messages import AgentState, decode
    from swarm.runtime import agent_logic

    sc = load_scenario("scale-consensus", agents=8)
    rng = np.random.default_rng(0)
    aid, position = 3, np.array([1.0, 2.0])
    memory = agent_logic.initial_memory(sc, aid, position, rng)
    heard = {}
    for j in memory.context.heard_ids:
        mj = agent_logic.initial_memory(sc, j, position, rng)
        mj, _ = agent_logic.control_step(sc, j, mj, 1.0, position, {})
        heard[j] = decode(AgentState, agent_logic.state_payload(sc, j, mj, 5, 1.0, position),
                          j, key_agent_id=j)
    stepped, _ = agent_logic.control_step(sc, aid, memory, 1.0, position, heard)
    payload = agent_logic.state_payload(sc, aid, stepped, 5, 1.0, position)
    key = bytes(range(32))
    vehicle, agent = new_codec(aid, 1, key), new_codec(aid, 191, key)
    datagrams = []
    for k in range(cold_calls + hot_calls + 2):
        vehicle.send(mavlink.MAVLink_local_position_ned_message(k, 1.0, 2.0, -3.0, 0.1, 0.2,
                                                                0.0))
        datagrams.append(b"".join(vehicle.file.take()))
    telemetry = iter(datagrams)
    wanted = frozenset({mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED})
    parts = {
        "control step": lambda: agent_logic.control_step(sc, aid, memory, 1.0, position, heard),
        "state payload": lambda: agent_logic.state_payload(sc, aid, stepped, 5, 1.0, position),
        "telemetry datagram decode": lambda: decode_datagram(agent, next(telemetry), wanted),
        "setpoint pack": lambda: pack_velocity_setpoint(agent, 1000, aid, 1, 1, 3527, 0.1,
                                                        0.2, 0.0),
        "a received state's decode": lambda: decode(AgentState, payload, aid,
                                                    key_agent_id=aid),
    }
    wake = _cpu_per_call_us(lambda: None, cold_calls, period_s)
    rows = []
    for name, fn in parts.items():
        cold = _cpu_per_call_us(fn, cold_calls, period_s) - wake
        hot = _cpu_per_call_us(fn, hot_calls)
        rows.append({"part": name, "hot_us": hot, "cold_us": cold, "wake_us": wake})
    return rows


def print_core_bench() -> None:
    print("plume model (filament step, vectorised; sampling = points x filaments)")
    print(f"{'filaments':>10} {'step (us)':>12} {'ns/filament':>12} {'samples/s':>14}")
    for r in plume_rows():
        print(f"{r['filaments']:>10} {r['step_us']:>12.1f} {r['step_ns_per_filament']:>12.1f} "
              f"{r['sample_pairs_per_s']:>14.3e}", flush=True)
    print("\nbatch simulator (plume-consensus rates, 5 s simulated, no plume warm-up)")
    print(f"{'agents':>7} {'inverse':>12} {'wall (s)':>9} {'agent-steps/s':>14} {'x realtime':>11}")
    for r in simulator_rows():
        print(f"{r['agents']:>7} {r['inverse']:>12} {r['wall_s']:>9.2f} "
              f"{r['agent_steps_per_s']:>14.3e} {r['realtime_factor']:>11.1f}", flush=True)
    print("\nvehicle fleet without sockets (signed, 200 Hz physics, default telemetry rates, "
          "20 setpoints/s each; CPU ms per sim s)")
    print(f"{'vehicles':>8} {'whole':>8} {'per vehicle':>12} {'physics':>8} {'telemetry':>10} "
          f"{'setpoints':>10} {'frames/s each':>14}")
    for r in fleet_rows():
        print(f"{r['vehicles']:>8} {r['ms_per_sim_s']:>8.1f} "
              f"{r['ms_per_sim_s'] / r['vehicles']:>12.2f} {r['physics_ms']:>8.1f} "
              f"{r['telemetry_ms']:>10.1f} {r['setpoints_ms']:>10.1f} "
              f"{r['frames_per_s_each']:>14.0f}", flush=True)
    print("\nan agent tick's pure parts (scale-consensus, signed link): CPU per call back to "
          "back (hot) and once every 50 ms as an agent runs them (cold, a bare sleep's "
          "wake-up taken out)")
    print(f"{'part':>28} {'hot (us)':>9} {'cold (us)':>10} {'cold/hot':>9}")
    rows = tick_rows()
    for r in rows:
        print(f"{r['part']:>28} {r['hot_us']:>9.1f} {r['cold_us']:>10.1f} "
              f"{r['cold_us'] / r['hot_us']:>9.1f}", flush=True)
    print(f"{'(a bare 50 ms sleep wakes for':>28} {rows[0]['wake_us']:.0f} us)")


__all__ = ["fleet_rows", "plume_rows", "print_core_bench", "simulator_rows", "tick_rows"]
