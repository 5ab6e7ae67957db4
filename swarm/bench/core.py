"""Core benchmarks (`swarm bench`): plume step and sampling, simulator throughput.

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


__all__ = ["plume_rows", "print_core_bench", "simulator_rows"]
