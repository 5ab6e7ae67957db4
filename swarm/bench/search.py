"""`swarm bench search`: the odor-search localization benchmark (a shell module).

A benchmark set (TOML, validated by ``BenchSet``) is turned by a pure function
(``generate_scenarios``) into a list of plume scenarios drawn from its seed:
source, starts (downwind, crosswind, inside or outside the plume), mean wind,
meander, sensor noise and threshold, swarm size (generated directed graphs with
a spanning tree from the leader for sizes other than the base's). Every method
in ``METHODS`` is run on every scenario in a process pool ("spawn" context),
and per method we report (``aggregate``):

- success rate: the fraction of runs in which every agent (formation: every
  agent's formation-frame position x_i - o_i) was within success_radius_m of
  the true source at some recorded instant before the time limit
  (metrics.summarize first_time_all_within_radius_s is not None), with a Wilson
  95 % interval;
- time to locate: that first instant, median and 90th percentile over successes;
- final error: mean over agents of ||x_i - o_i - source|| at the end, m;
- path length (m) and control effort (integral ||u||^2 dt, (m/s)^2 s) per
  agent, mean over agents;
- false convergence: the run ends gathered (final consensus spread <= success
  radius) but the group's centre is more than the success radius from the source;
- one agent within R: the fraction of runs in which at least one agent came
  within the success radius (a non-cooperative searcher's success).

Outputs in --out: runs.csv (one row per run; runs.partial.csv holds each row as it
comes, so an interrupted run keeps what it ran), summary.csv and summary.json
(per method, and per method and swarm size), table.md, success_time.png,
final_error.png. Pure parts (set model, generation, metrics, aggregation,
Wilson interval) take and return plain values; the shell parts (file loading,
the pool, printing, plots) are marked as such.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import multiprocessing
import os
import sys
import time
import tomllib
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import replace
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import Field, ValidationError, field_validator, model_validator
from scipy.stats import binomtest
from tabulate import tabulate

from swarm.app.report import progress_bar
from swarm.core import plume
from swarm.core.config import (
    DropoutConfig,
    GraphConfig,
    Scenario,
    format_validation_error,
    scenario_from_dict,
)
from swarm.core.configbase import FrozenConfig
from swarm.core.errors import ConfigError, SwarmError
from swarm.core.graph import spanning_tree_graph
from swarm.core.methods import MethodConfig
from swarm.core.metrics import SETTLE_WINDOW_S, estimate_summary, stayed_within, summarize
from swarm.policy.registry import BaselineParams, make_policy
from swarm.sim.simulator import RunResult, simulate

#: Every method the benchmark knows, in table order.
METHODS = (
    "paper-consensus",
    "paper-consensus+",
    "paper-consensus+estimate",
    "paper-formation",
    "pso",
    "moth",
    "random-walk",
    "infotaxis",
    "infotaxis-coop",
    "surge-cast-coop",
)

_SET_DIR = "bench_sets"

Range = Annotated[list[float], Field(min_length=2, max_length=2)]


class DrawRanges(FrozenConfig):
    """[low, high] of each quantity drawn per scenario (uniform)."""

    source_north_m: Range = [-20.0, 20.0]
    source_east_m: Range = [-20.0, 20.0]
    start_distance_m: Range = Field(
        [15.0, 40.0], description="group centre to source, m"
    )
    start_bearing_deg: Range = Field(
        [-90.0, 90.0], description="bearing of the group centre from the downwind axis"
    )
    start_spread_m: Range = Field([2.0, 6.0], description="radius of the disc of starts, m")
    wind_speed_ms: Range = Field([0.5, 1.0], description="mean airflow, m/s (paper: <= 1)")
    wind_direction_deg: Range = Field([0.0, 360.0], description="toward, from north")
    meander_std_deg: Range = [0.0, 20.0]
    sensor_threshold: Range = [0.002, 0.005]
    additive_noise_std: Range = [0.0001, 0.0005]
    multiplicative_noise_std: Range = [0.05, 0.2]

    @field_validator("*")
    @classmethod
    def _ordered(cls, v: list[float]) -> list[float]:
        if v[0] > v[1]:
            raise ValueError(f"low {v[0]} exceeds high {v[1]}")
        return v

    @model_validator(mode="after")
    def _physical(self) -> DrawRanges:
        checks = {
            "wind_speed_ms": (self.wind_speed_ms[0] > 0 and self.wind_speed_ms[1] <= 1.0,
                              "must lie in (0, 1] m/s (the paper's maximum mean airflow)"),
            "start_distance_m": (self.start_distance_m[0] > 0, "must be > 0"),
            "start_spread_m": (self.start_spread_m[0] >= 0, "must be >= 0"),
            "meander_std_deg": (self.meander_std_deg[0] >= 0, "must be >= 0"),
            "sensor_threshold": (self.sensor_threshold[0] >= 0, "must be >= 0"),
            "additive_noise_std": (self.additive_noise_std[0] >= 0, "must be >= 0"),
            "multiplicative_noise_std": (self.multiplicative_noise_std[0] >= 0, "must be >= 0"),
        }
        for name, (ok, msg) in checks.items():
            if not ok:
                raise ValueError(f"{name}: {msg}, got {getattr(self, name)}")
        return self


class VariantConfig(FrozenConfig):
    """Scenario changes of the paper-consensus+ variant (on top of its structural change)."""

    delta0_s: float | None = Field(None, gt=0.0, description="planning.delta0_s override")
    wind_horizon_s: float | None = Field(None, gt=0.0)
    estimate_smoothing: float | None = Field(None, gt=0.0, le=1.0)
    search_sigma: float | None = Field(None, ge=0.0)
    inverse: Literal["centralised", "local", "distributed"] | None = Field(
        None, description="gains.inverse override: how (Lambda H)^-1 is applied"
    )
    saturation: Literal["command", "switching", "common", "guarded"] | None = Field(
        "guarded", description="gains.saturation override: how max_speed is kept (guarded "
        "since 2026-12-17: no runaway on directed cycles, docs/benchmarks.md)"
    )


class BenchSet(FrozenConfig):
    """A benchmark set file (swarm/bench_sets/*.toml)."""

    name: str
    description: str = ""
    seed: int = 0
    n_scenarios: int = Field(ge=1)
    base_scenario: str = Field("plume-consensus", description="built-in scenario or file")
    duration_s: float = Field(180.0, gt=0.0)
    success_radius_m: float = Field(2.0, gt=0.0)
    plume_warmup_s: float = Field(120.0, ge=0.0)
    sizes: list[Annotated[int, Field(ge=1, le=256)]] = Field([4], min_length=1)
    size_weights: list[Annotated[float, Field(gt=0.0)]] | None = None
    extra_edges_per_agent: float = Field(
        0.25, ge=0.0, description="generated graphs: round(this * n) edges beyond the tree"
    )
    formation_spacing_m: float = Field(2.0, gt=0.0, description="paper-formation line abreast")
    graph_policy: Literal["fixed", "ranked"] = Field(
        "fixed", description="fixed: the base's graph at its size, generated spanning trees "
        "at others; ranked: every scenario's graph re-forms from membership "
        "(swarm.core.membership) with graph_k predecessors heard")
    graph_k: int = Field(2, ge=1, le=255, description="ranked: alive predecessors heard")
    dropout: DropoutConfig = Field(
        default_factory=DropoutConfig, description="agents that fail during each run "
        "(Scenario.dropout); success then counts the survivors only")
    methods: list[str] = Field(default_factory=lambda: list(METHODS), min_length=1)
    ranges: DrawRanges = DrawRanges()
    variant: VariantConfig = VariantConfig()
    baselines: BaselineParams = BaselineParams()

    @field_validator("methods")
    @classmethod
    def _known_methods(cls, v: list[str]) -> list[str]:
        bad = [m for m in v if m not in METHODS]
        if bad:
            raise ValueError(f"unknown method(s) {bad} (known: {', '.join(METHODS)})")
        if len(set(v)) != len(v):
            raise ValueError(f"duplicate method in {v}")
        return v

    @model_validator(mode="after")
    def _weights_match(self) -> BenchSet:
        if self.size_weights is not None and len(self.size_weights) != len(self.sizes):
            raise ValueError(
                f"size_weights: need {len(self.sizes)} entries (one per size), got "
                f"{len(self.size_weights)}"
            )
        return self


# ----------------------------------------------------------------- set files (shell)


def builtin_sets() -> list[str]:
    """Names of the benchmark sets shipped in swarm/bench_sets/, sorted."""
    root = resources.files("swarm") / _SET_DIR
    return sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".toml"))


def bench_set_from_dict(data: dict, source: str = "<bench set>") -> BenchSet:
    """Validate a plain dict; ConfigError names the file, each bad field and value."""
    try:
        return BenchSet.model_validate(data)
    except ValidationError as err:
        raise ConfigError(format_validation_error(err, source)) from None


def load_bench_set(name_or_path: str | Path) -> BenchSet:
    """A built-in set by name (``default``, ``ci``) or a TOML file by path."""
    text_source = str(name_or_path)
    if text_source in builtin_sets():
        text = (resources.files("swarm") / _SET_DIR / f"{text_source}.toml").read_text("utf-8")
    elif Path(text_source).is_file():
        text = Path(text_source).read_text(encoding="utf-8")
    else:
        raise ConfigError(
            f"bench set {text_source!r}: no such built-in set or file "
            f"(built-ins: {', '.join(builtin_sets())})"
        )
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{text_source}: not valid TOML: {err}") from None
    return bench_set_from_dict(data, text_source)


# -------------------------------------------------------------- generation (pure)


def _uniform(rng: np.random.Generator, r: Sequence[float]) -> float:
    return float(rng.uniform(r[0], r[1])) if r[1] > r[0] else float(r[0])


def generate_scenarios(bench: BenchSet, base: Scenario) -> list[Scenario]:
    """The set's scenarios, a pure function of (bench, base): deterministic for bench.seed.

    Scenario i draws from its own child of SeedSequence(bench.seed), so it does
    not change when n_scenarios does. Draw order per scenario: swarm size,
    graph (the base's graph for the base's size, else spanning_tree_graph with
    round(extra_edges_per_agent * n) extra edges), source, wind speed,
    direction, meander, start distance, bearing (from the downwind axis),
    spread, starts (uniform in a disc about the group centre), sensor
    threshold and noises, simulation seed. Formation offsets are not part of
    the scenario: paper-formation adds them (``line_abreast``).
    """
    r = bench.ranges
    weights = np.array(bench.size_weights or [1.0] * len(bench.sizes), float)
    weights = weights / weights.sum()
    out = []
    for i, ss in enumerate(np.random.SeedSequence(bench.seed).spawn(bench.n_scenarios)):
        rng = np.random.default_rng(ss)
        n = int(rng.choice(np.array(bench.sizes), p=weights))
        if n == base.n_agents:
            graph = base.graph
        else:
            g = spanning_tree_graph(n, rng, int(round(bench.extra_edges_per_agent * n)))
            graph = GraphConfig(adjacency=g.adjacency.tolist(), pinning=g.pinning.tolist())
        if bench.graph_policy == "ranked":  # the draws above stay the same either way
            graph = GraphConfig(policy="ranked", k=bench.graph_k)
        source = np.array([_uniform(rng, r.source_north_m), _uniform(rng, r.source_east_m)])
        speed = _uniform(rng, r.wind_speed_ms)
        direction = _uniform(rng, r.wind_direction_deg) % 360.0
        meander = _uniform(rng, r.meander_std_deg)
        distance = _uniform(rng, r.start_distance_m)
        bearing = _uniform(rng, r.start_bearing_deg)
        spread = _uniform(rng, r.start_spread_m)
        heading = math.radians(direction + bearing)
        centre = source + distance * np.array([math.cos(heading), math.sin(heading)])
        rad = spread * np.sqrt(rng.uniform(0.0, 1.0, n))
        ang = rng.uniform(-math.pi, math.pi, n)
        starts = centre + rad[:, None] * np.column_stack([np.cos(ang), np.sin(ang)])
        sensor = base.sensor.model_copy(update={
            "threshold": _uniform(rng, r.sensor_threshold),
            "additive_noise_std": _uniform(rng, r.additive_noise_std),
            "multiplicative_noise_std": _uniform(rng, r.multiplicative_noise_std),
        })
        seed = int(rng.integers(0, 2**31 - 1))
        sc = base.model_copy(update={
            "name": f"{bench.name}-{i:03d}",
            "description": (
                f"{n} agents, wind {speed:.2f} m/s toward {direction:.0f} deg "
                f"(meander {meander:.1f} deg), start {distance:.1f} m at {bearing:+.0f} deg "
                "from downwind"
            ),
            "initial_positions": starts.tolist(),
            "formation_offsets": None,
            "graph": graph,
            "wind": base.wind.model_copy(update={
                "speed": speed, "direction_deg": direction, "meander": meander > 0.0,
                "meander_std_deg": meander,
            }),
            "plume": base.plume.model_copy(update={
                "source": source.tolist(), "warmup_s": bench.plume_warmup_s,
            }),
            "sensor": sensor,
            "duration_s": bench.duration_s,
            "success_radius_m": bench.success_radius_m,
            "seed": seed,
            "dropout": bench.dropout if bench.dropout.count < n else
            bench.dropout.model_copy(update={"count": n - 1}),
        })
        # model_copy does not validate: round-trip once so a bad draw names its field.
        data = sc.model_dump()
        if bench.graph_policy == "ranked":
            data["graph"] = {"policy": "ranked", "k": bench.graph_k}
        out.append(scenario_from_dict(data, sc.name))
    return out


def line_abreast(sc: Scenario, spacing_m: float) -> list[list[float]]:
    """Formation offsets (N, 2) m: a line across the mean wind, spacing_m apart, centred."""
    n = sc.n_agents
    a = math.radians(sc.wind.direction_deg)
    cross = np.array([-math.sin(a), math.cos(a)])
    return (spacing_m * (np.arange(n) - (n - 1) / 2.0)[:, None] * cross).tolist()


# ------------------------------------------------------------ running one (pure)


def method_scenario(method: str, sc: Scenario, bench: BenchSet) -> Scenario:
    """The scenario as a method runs it: paper-formation adds the line-abreast offsets,
    paper-consensus+ applies the set's variant overrides; the others run it as is."""
    if method == "paper-formation":
        return sc.model_copy(update={
            "formation_offsets": line_abreast(sc, bench.formation_spacing_m),
        })
    if method in ("paper-consensus+", "paper-consensus+estimate"):
        changes = {k: v for k, v in bench.variant.model_dump().items() if v is not None}
        gains = {k: changes.pop(k) for k in ("inverse", "saturation") if k in changes}
        update: dict[str, Any] = {}
        if changes:
            update["planning"] = sc.planning.model_copy(update=changes)
        if gains:
            update["gains"] = sc.gains.model_copy(update=gains)
        return sc.model_copy(update=update) if update else sc
    return sc


def run_method(method: str, sc: Scenario, bench: BenchSet) -> RunResult:
    """One run of `method` (a name in METHODS) on scenario sc."""
    scm = method_scenario(method, sc, bench)
    return simulate(scm, make_policy(method, scm, bench.baselines))


def run_metrics(result: RunResult) -> dict:
    """The benchmark's per-run numbers (see the module docstring); plain floats / bools.
    With dropout, every figure is over the agents that did not fail."""
    estimated = _estimate_metrics(result)
    if not result.survivors.all():
        keep = result.survivors
        result = replace(result, positions=result.positions[:, keep],
                         references=result.references[:, keep], u=result.u[:, keep],
                         concentration=result.concentration[:, keep],
                         offsets=result.offsets[keep], failed_at=None)
    sc = result.scenario
    radius = sc.success_radius_m
    s = summarize(result.times, result.positions, result.references, result.u, result.offsets,
                  result.source, sc.theta, radius)
    centred = result.positions - result.offsets[None]
    final = np.linalg.norm(centred[-1] - result.source, axis=-1)
    path = np.linalg.norm(np.diff(result.positions, axis=0), axis=-1).sum(axis=0)
    centre_error = float(np.linalg.norm(centred[-1].mean(axis=0) - result.source))
    spread = s["final_consensus_spread_m"]
    detected = (result.concentration > sc.sensor.threshold).any(axis=0)
    near = (np.linalg.norm(centred - result.source, axis=-1) <= radius).any(axis=1)  # (T,)
    first_near = float(result.times[np.argmax(near)]) if near.any() else None
    return {
        "success": s["first_time_all_within_radius_s"] is not None,
        "time_to_locate_s": s["first_time_all_within_radius_s"],
        "final_error_m": float(final.mean()),
        "final_error_max_m": float(final.max()),
        "final_spread_m": float(spread),
        "centre_error_m": centre_error,
        "path_length_m": float(path.mean()),
        "control_effort": float(np.mean(s["control_effort"])),
        "false_convergence": bool(spread <= radius and centre_error > radius),
        "settled": bool((stayed_within(float(result.times[-1]), s["time_to_locate_s"]) or 0.0)
                        >= SETTLE_WINDOW_S),
        "detected_fraction": float(detected.mean()),
        "any_agent_within_s": first_near,
        **estimated,
    }


def _estimate_metrics(result: RunResult) -> dict:
    """The swarm's source estimate at the end (metrics.estimate_summary); Nones when no
    estimate was kept."""
    if result.estimate is None or result.estimate_radius is None:
        return estimate_summary(result.times, np.zeros((result.times.size, 0, 2)),
                                np.zeros((result.times.size, 0)), result.source)
    return estimate_summary(result.times, result.estimate, result.estimate_radius,
                            result.source, result.survivors)


def scenario_meta(sc: Scenario) -> dict:
    """What was drawn, as plain numbers: size, wind, sensor, start geometry and
    start_in_plume_fraction (agents whose start sees a mean concentration above
    the threshold: plume.filament_mean_concentration in the mean wind)."""
    starts = np.array(sc.initial_positions)
    src = np.array(sc.plume.source)
    rel = starts.mean(axis=0) - src
    wind_dir = math.radians(sc.wind.direction_deg)
    bearing = math.degrees(math.atan2(rel[1], rel[0]) - wind_dir)
    bearing = (bearing + 180.0) % 360.0 - 180.0
    mean_c = plume.filament_mean_concentration(starts, sc.plume, sc.wind.speed, wind_dir)
    return {
        "n_agents": sc.n_agents,
        "seed": sc.seed,
        "wind_speed_ms": sc.wind.speed,
        "wind_direction_deg": sc.wind.direction_deg,
        "meander_std_deg": sc.wind.meander_std_deg,
        "sensor_threshold": sc.sensor.threshold,
        "start_distance_m": float(np.linalg.norm(rel)),
        "start_bearing_deg": bearing,
        "start_in_plume_fraction": float(np.mean(mean_c > sc.sensor.threshold)),
    }


def run_task(task: tuple[int, str, Scenario, BenchSet]) -> dict:
    """Worker entry point: (scenario index, method, scenario, set) -> one result row."""
    index, method, sc, bench = task
    t0 = time.perf_counter()
    result = run_method(method, sc, bench)
    row = {"scenario": index, "name": sc.name, "method": method, **scenario_meta(sc)}
    row.update(run_metrics(result))
    row["wall_s"] = time.perf_counter() - t0
    return row


def process_scenario(method: str, sc: Scenario, bench: BenchSet) -> Scenario:
    """The scenario as the agent processes fly `method`: method_scenario's, with the
    method (and the set's parameters of every method) as its own [method]."""
    scm = method_scenario(method, sc, bench)
    name = "paper" if method in ("paper-consensus", "paper-formation") else method
    return scm.model_copy(update={"method": MethodConfig(
        name=name, **bench.baselines.model_dump())})


def run_over_processes(index: int, method: str, sc: Scenario, bench: BenchSet, work: Path,
                       time_scale: float) -> dict:
    """One run through `swarm launch` (real processes, Zenoh, MAVLink): a result row as
    run_task's, plus the shell, the time scale and the agents' control overruns."""
    from swarm.app.launcher import launch
    from swarm.app.scenarios import scenario_to_toml

    scm = process_scenario(method, sc, bench)
    run_dir = work / f"{sc.name}-{method}"
    run_dir.mkdir(parents=True, exist_ok=True)
    path = run_dir / "scenario.toml"
    path.write_text(scenario_to_toml(scm))
    t0 = time.perf_counter()
    summary, result = launch(str(path), run_dir, time_scale, return_result=True)
    row = {"scenario": index, "name": sc.name, "method": method, **scenario_meta(sc)}
    row.update(run_metrics(result))
    overruns = [v for v in summary["agent_overruns"].values() if v is not None]
    row.update({"wall_s": time.perf_counter() - t0, "shell": "processes",
                "time_scale": time_scale, "overruns": int(sum(overruns)),
                "agents_reporting": len(overruns)})
    return row


def shells_table(batch: Sequence[dict], processes: Sequence[dict]) -> str:
    """Markdown: per method, success (Wilson 95 % CI), median final error and median
    source-estimate error in each shell on the same scenarios, and whether the success
    intervals overlap."""
    lines = ["| method | runs | batch success (95 % CI) | processes success (95 % CI) | "
             "agree (CIs overlap) | settled batch / processes | final error median batch / "
             "processes (m) | estimate error median batch / processes (m) | "
             "overruns (ticks) |", "|" + "---|" * 9]
    for method in dict.fromkeys(r["method"] for r in processes):
        b = [r for r in batch if r["method"] == method]
        q = [r for r in processes if r["method"] == method]
        (bl, bh), (pl, ph) = (wilson_interval(sum(r["success"] for r in rows), len(rows))
                              for rows in (b, q))
        rate_b = sum(r["success"] for r in b) / len(b) if b else float("nan")
        rate_p = sum(r["success"] for r in q) / len(q) if q else float("nan")
        err_b = _fmt(_quantile([r["final_error_m"] for r in b], 50), ".2f")
        err_p = _fmt(_quantile([r["final_error_m"] for r in q], 50), ".2f")
        settled = " / ".join(f"{sum(r['settled'] for r in rows)}/{len(rows)}" for rows in (b, q))
        est_b, est_p = (_fmt(_quantile([r["estimate_error_m"] for r in rows
                                        if r.get("estimate_error_m") is not None], 50), ".2f")
                        for rows in (b, q))
        lines.append(
            f"| {method} | {len(q)} | {rate_b:.2f} [{bl:.2f}, {bh:.2f}] | {rate_p:.2f} "
            f"[{pl:.2f}, {ph:.2f}] | {'yes' if bl <= ph and pl <= bh else 'no'} | {settled} | "
            f"{err_b} / {err_p} | {est_b} / {est_p} | {sum(r.get('overruns', 0) for r in q)} |")
    return "\n".join(lines)


# -------------------------------------------------------------- aggregation (pure)


def wilson_interval(successes: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (scipy's binomtest); (0, 1) when n = 0."""
    if n <= 0:
        return 0.0, 1.0
    if not 0 <= successes <= n:
        raise ValueError(f"successes: must be in [0, {n}], got {successes}")
    ci = binomtest(successes, n).proportion_ci(confidence_level=confidence, method="wilson")
    return float(ci.low), float(ci.high)


def _quantile(values: Sequence[float], q: float) -> float | None:
    return float(np.percentile(np.array(values, float), q)) if len(values) else None


def aggregate(rows: Sequence[dict], methods: Sequence[str]) -> list[dict]:
    """One summary dict per method (in the given order) over its rows."""
    out = []
    for m in methods:
        mine = [r for r in rows if r["method"] == m]
        n = len(mine)
        k = sum(bool(r["success"]) for r in mine)
        lo, hi = wilson_interval(k, n)
        times = [r["time_to_locate_s"] for r in mine if r["success"]]
        errors = [r["final_error_m"] for r in mine]
        out.append({
            "method": m,
            "runs": n,
            "successes": k,
            "success_rate": k / n if n else None,
            "success_ci95": [lo, hi],
            "time_to_locate_median_s": _quantile(times, 50),
            "time_to_locate_p90_s": _quantile(times, 90),
            "final_error_median_m": _quantile(errors, 50),
            "final_error_p90_m": _quantile(errors, 90),
            "path_length_median_m": _quantile([r["path_length_m"] for r in mine], 50),
            "control_effort_median": _quantile([r["control_effort"] for r in mine], 50),
            "false_convergence_rate": (
                sum(bool(r["false_convergence"]) for r in mine) / n if n else None
            ),
            "any_agent_rate": (
                sum(r["any_agent_within_s"] is not None for r in mine) / n if n else None
            ),
            **_estimate_aggregate(mine),
        })
    return out


def _estimate_aggregate(rows: Sequence[dict]) -> dict:
    """Estimate error median / p90 m over the runs that declared one, and calibration:
    the fraction of them whose credible region held the source."""
    declared = [r for r in rows if r.get("estimate_error_m") is not None]
    errors = [r["estimate_error_m"] for r in declared]
    return {
        "estimate_runs": len(declared),
        "estimate_error_median_m": _quantile(errors, 50),
        "estimate_error_p90_m": _quantile(errors, 90),
        "estimate_coverage": (sum(bool(r["estimate_covers"]) for r in declared) / len(declared)
                              if declared else None),
        "credible_radius_median_m": _quantile([r["credible_radius_m"] for r in declared], 50),
    }


def aggregate_by(rows: Sequence[dict], methods: Sequence[str], key: str) -> dict[str, list[dict]]:
    """aggregate() within each value of rows[key] (e.g. n_agents), keyed by str(value)."""
    values = sorted({r[key] for r in rows})
    return {str(v): aggregate([r for r in rows if r[key] == v], methods) for v in values}


def _fmt(v: float | None, spec: str) -> str:
    return "-" if v is None else format(v, spec)


TABLE_HEADERS = (
    "method", "runs", "success (95 % CI)", "time to locate median / p90 (s)",
    "final error median / p90 (m)", "path / agent (m)", "effort / agent ((m/s)^2 s)",
    "false convergence", "one agent within R", "estimate error median / p90 (m)",
    "95 % region holds source",
)


def table_rows(summary: Sequence[dict]) -> list[list[str]]:
    """The per-method table's cells (strings), one row per method."""
    rows = []
    for s in summary:
        lo, hi = s["success_ci95"]
        t_med, t_p90 = s["time_to_locate_median_s"], s["time_to_locate_p90_s"]
        rows.append([
            s["method"], str(s["runs"]), f"{_fmt(s['success_rate'], '.2f')} [{lo:.2f}, {hi:.2f}]",
            f"{_fmt(t_med, '.1f')} / {_fmt(t_p90, '.1f')}",
            f"{_fmt(s['final_error_median_m'], '.2f')} / {_fmt(s['final_error_p90_m'], '.2f')}",
            _fmt(s["path_length_median_m"], ".0f"), _fmt(s["control_effort_median"], ".0f"),
            _fmt(s["false_convergence_rate"], ".2f"), _fmt(s["any_agent_rate"], ".2f"),
            f"{_fmt(s.get('estimate_error_median_m'), '.2f')} / "
            f"{_fmt(s.get('estimate_error_p90_m'), '.2f')}",
            _fmt(s.get("estimate_coverage"), ".2f"),
        ])
    return rows


def markdown_table(summary: Sequence[dict]) -> str:
    """The per-method table in GitHub markdown (tabulate's "github" format)."""
    return tabulate(table_rows(summary), headers=TABLE_HEADERS, tablefmt="github",
                    disable_numparse=True)


def text_table(summary: Sequence[dict]) -> str:
    """The per-method table for a terminal."""
    return tabulate(table_rows(summary), headers=TABLE_HEADERS, tablefmt="simple",
                    disable_numparse=True)


# ------------------------------------------------------------------ the pool (shell)


class _Progress:
    """A tqdm bar of completed runs on stderr (ETA included), with the last run's outcome."""

    def __init__(self, total: int) -> None:
        self.bar = progress_bar(total, "bench search", unit="run")

    def __call__(self, row: dict) -> None:
        self.bar.set_postfix_str(f"{row['method']} {row['name']}: "
                                 f"{'located' if row['success'] else 'not located'}")
        self.bar.update(1)

    def close(self) -> None:
        self.bar.close()


def run_all(
    bench: BenchSet,
    scenarios: Sequence[Scenario],
    methods: Sequence[str],
    workers: int,
    on_row: Callable[[dict], None] | None = None,
) -> list[dict]:
    """Every (scenario, method) run; rows sorted by (scenario, method order).

    workers > 1: a ProcessPoolExecutor with the "spawn" start method (never
    fork: a forked child would inherit whatever sessions or threads the parent
    holds). Bigger swarms are submitted first so the pool's tail is short.
    """
    tasks = [(i, m, sc, bench) for i, sc in enumerate(scenarios) for m in methods]
    tasks.sort(key=lambda t: -t[2].n_agents)
    rows = []
    if workers <= 1:
        for task in tasks:
            rows.append(run_task(task))
            if on_row:
                on_row(rows[-1])
    else:
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
            futures = [pool.submit(run_task, t) for t in tasks]
            try:
                for fut in as_completed(futures):
                    rows.append(fut.result())
                    if on_row:
                        on_row(rows[-1])
            except BaseException:
                pool.shutdown(wait=True, cancel_futures=True)
                raise
    order = {m: j for j, m in enumerate(methods)}
    rows.sort(key=lambda r: (r["scenario"], order[r["method"]]))
    return rows


# ------------------------------------------------------------------- outputs (shell)

RUN_COLUMNS = (
    "scenario", "name", "method", "n_agents", "seed", "wind_speed_ms", "wind_direction_deg",
    "meander_std_deg", "sensor_threshold", "start_distance_m", "start_bearing_deg",
    "start_in_plume_fraction", "success", "time_to_locate_s", "final_error_m",
    "final_error_max_m", "final_spread_m", "centre_error_m", "path_length_m", "control_effort",
    "false_convergence", "settled", "detected_fraction", "any_agent_within_s",
    "estimate_error_m", "credible_radius_m", "estimate_covers", "estimate_time_s", "wall_s",
)

SUMMARY_COLUMNS = (
    "method", "runs", "successes", "success_rate", "success_ci95_low", "success_ci95_high",
    "time_to_locate_median_s", "time_to_locate_p90_s", "final_error_median_m",
    "final_error_p90_m", "path_length_median_m", "control_effort_median",
    "false_convergence_rate", "any_agent_rate", "estimate_runs", "estimate_error_median_m",
    "estimate_error_p90_m", "estimate_coverage", "credible_radius_median_m",
)


def _cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "1" if v else "0"
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


def _summary_csv_rows(summary: Sequence[dict], size: str = "all") -> list[list[str]]:
    rows = []
    for s in summary:
        lo, hi = s["success_ci95"]
        flat = dict(s, success_ci95_low=lo, success_ci95_high=hi)
        rows.append([size] + [_cell(flat[c]) for c in SUMMARY_COLUMNS])
    return rows


def write_outputs(out: Path, report: dict, plots: bool = True) -> list[Path]:
    """runs.csv, summary.csv, summary.json, table.md and (plots) two PNGs; returns the paths."""
    out.mkdir(parents=True, exist_ok=True)
    written = []
    with open(out / "runs.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(RUN_COLUMNS)
        for r in report["runs"]:
            w.writerow([_cell(r[c]) for c in RUN_COLUMNS])
    written.append(out / "runs.csv")
    with open(out / "summary.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["n_agents", *SUMMARY_COLUMNS])
        w.writerows(_summary_csv_rows(report["summary"]))
        for size, summary in report["by_size"].items():
            w.writerows(_summary_csv_rows(summary, size))
    written.append(out / "summary.csv")
    (out / "summary.json").write_text(json.dumps(report, indent=2) + "\n")
    written.append(out / "summary.json")
    (out / "table.md").write_text(markdown_table(report["summary"]) + "\n")
    written.append(out / "table.md")
    if plots:
        written += write_plots(out, report)
    return written


def _boxes_with_points(ax, groups: Sequence[Sequence[float]], colour: str) -> None:
    """A box per non-empty group at x = its index, with its points jittered over it."""
    for j, values in enumerate(groups):
        if values:
            ax.boxplot([values], positions=[j], widths=0.6, showfliers=False)
            jitter = np.linspace(-0.15, 0.15, len(values)) if len(values) > 1 else np.zeros(1)
            ax.plot(j + jitter, values, "o", ms=3, alpha=0.5, color=colour)


def write_plots(out: Path, report: dict) -> list[Path]:
    """success_time.png (success rate with Wilson CI, time to locate) and final_error.png."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    summary = report["summary"]
    methods = [s["method"] for s in summary]
    xs = np.arange(len(methods))
    radius = report["set"]["success_radius_m"]
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(12, 4.5))
    rate = np.array([s["success_rate"] or 0.0 for s in summary])
    lo = np.array([s["success_ci95"][0] for s in summary])
    hi = np.array([s["success_ci95"][1] for s in summary])
    ax1.bar(xs, rate, color="tab:blue", alpha=0.7)
    yerr = np.maximum(0.0, [rate - lo, hi - rate])  # rounding must not make a bar negative
    ax1.errorbar(xs, rate, yerr=yerr, fmt="none", ecolor="k", capsize=4)
    ax1.set_xticks(xs, methods, rotation=30, ha="right")
    ax1.set_ylim(0, 1.05)
    ax1.set_ylabel("success rate (Wilson 95 % CI)")
    ax1.set_title(f"all agents within {radius:g} m of the source")
    times = [[r["time_to_locate_s"] for r in report["runs"] if r["method"] == m and r["success"]]
             for m in methods]
    _boxes_with_points(ax2, times, "tab:orange")
    ax2.set_xticks(xs, methods, rotation=30, ha="right")
    ax2.set_xlim(-0.6, len(methods) - 0.4)
    ax2.set_ylim(0, report["set"]["duration_s"])
    ax2.set_ylabel("time to locate (s), successes only")
    ax2.set_title("time to locate")
    fig.tight_layout()
    p1 = out / "success_time.png"
    fig.savefig(p1, dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(8, 4.5))
    errors = [[max(r["final_error_m"], 1e-2) for r in report["runs"] if r["method"] == m]
              for m in methods]
    _boxes_with_points(ax, errors, "tab:green")
    ax.axhline(radius, color="k", ls="--", lw=1, label=f"success radius {radius:g} m")
    ax.set_yscale("log")
    ax.set_xticks(xs, methods, rotation=30, ha="right")
    ax.set_xlim(-0.6, len(methods) - 0.4)
    ax.set_ylabel("final error, mean over agents (m)")
    ax.set_title("final distance to the source")
    ax.legend(loc="upper left")
    fig.tight_layout()
    p2 = out / "final_error.png"
    fig.savefig(p2, dpi=110)
    plt.close(fig)
    return [p1, p2]


# ------------------------------------------------------------------------ the CLI


def _default_workers() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on every platform
        return max(1, os.cpu_count() or 1)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="swarm bench search",
        description="Odor-source localization benchmark: the paper's method, a variant and "
        "baselines (PSO, moth, random walk, infotaxis, cooperative infotaxis, cooperative "
        "surge-cast) on a seeded set of plume scenarios.",
    )
    p.add_argument("--set", dest="set_name", metavar="FILE_OR_NAME",
                   help="benchmark set: a built-in name (default, ci) or a TOML file "
                   "(default: default)")
    p.add_argument("--quick", action="store_true", help="run the tiny ci set (= --set ci)")
    p.add_argument("--methods", help=f"comma-separated subset of: {', '.join(METHODS)} "
                   "(default: the set's methods)")
    p.add_argument("--workers", type=int, default=_default_workers(),
                   help="worker processes (default: usable CPUs, %(default)s here)")
    p.add_argument("--out", default="runs/bench-search",
                   help="output directory (default: %(default)s)")
    p.add_argument("--scenarios", type=int, metavar="N",
                   help="run only the first N scenarios of the set")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    p.add_argument("--duration", type=float, metavar="S",
                   help="override the set's duration, sim s (both shells)")
    p.add_argument("--shell", choices=("batch", "processes"), default="batch",
                   help="batch: the batch simulator (default); processes: every run through "
                   "`swarm launch` (router, plume server, vehicles, agents as processes), one "
                   "at a time, beside the batch runs of the same scenarios (shells.md)")
    p.add_argument("--time-scale", type=float, default=2.0,
                   help="processes shell: sim seconds per wall second (default %(default)s); "
                   "the agents' control overruns are counted and reported")
    p.add_argument("--max-agents", type=int, default=4,
                   help="processes shell: only scenarios with at most this many agents "
                   "(default %(default)s: two cores run 4-agent swarms on time)")
    return p


def _parse_methods(text: str | None, bench: BenchSet) -> list[str]:
    if text is None:
        return list(bench.methods)
    methods = [m.strip() for m in text.split(",") if m.strip()]
    bad = [m for m in methods if m not in METHODS]
    if bad or not methods:
        raise ConfigError(
            f"--methods: unknown method(s) {', '.join(bad) or '(none given)'} "
            f"(known: {', '.join(METHODS)})"
        )
    return list(dict.fromkeys(methods))


def _search_runs(ns: argparse.Namespace) -> tuple[BenchSet, list[str], list[Scenario]]:
    """The set, methods and scenarios a `swarm bench search` command line asks for
    (ConfigError naming a bad option)."""
    if ns.quick and ns.set_name not in (None, "ci"):
        raise ConfigError(f"--quick runs the ci set; it cannot be combined with --set "
                          f"{ns.set_name}")
    if ns.workers < 1:
        raise ConfigError(f"--workers: must be >= 1, got {ns.workers}")
    if ns.scenarios is not None and ns.scenarios < 1:
        raise ConfigError(f"--scenarios: must be >= 1, got {ns.scenarios}")
    bench = load_bench_set("ci" if ns.quick else ns.set_name or "default")
    if ns.duration is not None:
        if not (math.isfinite(ns.duration) and ns.duration > 0):
            raise ConfigError(f"--duration: must be a positive number, got {ns.duration}")
        bench = bench.model_copy(update={"duration_s": ns.duration})
    methods = _parse_methods(ns.methods, bench)
    if ns.scenarios is not None:
        bench = bench.model_copy(update={"n_scenarios": min(ns.scenarios, bench.n_scenarios)})
    from swarm.app.scenarios import load_scenario

    base = load_scenario(bench.base_scenario)
    if ns.shell == "processes":
        if not (math.isfinite(ns.time_scale) and 0 < ns.time_scale <= 100):
            raise ConfigError(f"--time-scale: must be in (0, 100], got {ns.time_scale}")
        if ns.methods is None:
            methods = ["paper-consensus", "paper-consensus+"]
        # The first N scenarios of the whole set that are small enough to launch.
        whole = bench.model_copy(update={"n_scenarios": load_bench_set(
            "ci" if ns.quick else ns.set_name or "default").n_scenarios})
        small = [s for s in generate_scenarios(whole, base) if s.n_agents <= ns.max_agents]
        scenarios = small[: ns.scenarios or len(small)]
    else:
        scenarios = generate_scenarios(bench, base)
    return bench, methods, scenarios


def main_search(argv: Sequence[str] | None = None) -> int:
    """`swarm bench search [...]`; returns the exit code (2 on bad input)."""
    parser = build_parser()
    ns = parser.parse_args(list(sys.argv[1:] if argv is None else argv))
    prog = parser.prog
    try:
        bench, methods, scenarios = _search_runs(ns)
    except SwarmError as err:
        print(f"{prog}: error: {err}", file=sys.stderr)
        return 2
    if ns.shell == "processes":
        return _main_processes(ns, bench, scenarios, methods, argv)
    out = Path(ns.out)
    total = len(scenarios) * len(methods)
    print(f"{prog}: set {bench.name!r}: {len(scenarios)} scenarios x {len(methods)} methods "
          f"= {total} runs of {bench.duration_s:g} s on {ns.workers} worker(s) -> {out}/",
          file=sys.stderr, flush=True)
    t0 = time.monotonic()
    out.mkdir(parents=True, exist_ok=True)
    partial = out / PARTIAL_RUNS
    keep = _RowKeeper(partial)

    def progress_and_keep(progress):
        def on_row(row: dict) -> None:
            keep(row)
            progress(row)
        return run_all(bench, scenarios, methods, ns.workers, on_row=on_row)

    try:
        rows = _with_progress(total, progress_and_keep)
    finally:
        keep.close()
    if rows is None:
        print(f"{prog}: {keep.count} of {total} runs kept in {partial}", file=sys.stderr)
        return 130
    partial.unlink(missing_ok=True)
    summary = aggregate(rows, methods)
    report = {
        "command": _command_line(argv),
        "set": bench.model_dump(mode="json"),
        "methods": methods,
        "summary": summary,
        "by_size": aggregate_by(rows, methods, "n_agents"),
        "wall_s": time.monotonic() - t0,
        "workers": ns.workers,
        "runs": rows,
    }
    written = write_outputs(out, report, plots=not ns.no_plots)
    print(text_table(summary))
    for size, s in report["by_size"].items():
        print(f"\n{size} agents")
        print(text_table(s))
    print(f"\nwrote {', '.join(str(p) for p in written)} ({report['wall_s']:.0f} s)")
    return 0


def _main_processes(ns: argparse.Namespace, bench: BenchSet, scenarios: Sequence[Scenario],
                    methods: Sequence[str], argv: Sequence[str] | None) -> int:
    """`--shell processes`: each run through `swarm launch`, beside the batch runs."""
    out = Path(ns.out)
    out.mkdir(parents=True, exist_ok=True)
    total = len(scenarios) * len(methods)
    print(f"swarm bench search: set {bench.name!r}, processes shell: {len(scenarios)} "
          f"scenarios (<= {ns.max_agents} agents) x {len(methods)} methods = {total} launches "
          f"at time scale {ns.time_scale:g} -> {out}/", file=sys.stderr, flush=True)
    t0 = time.monotonic()
    batch = run_all(bench, scenarios, methods, ns.workers)
    rows: list[dict] = []

    def launch_all(progress: _Progress) -> list[dict]:
        for i, sc in enumerate(scenarios):
            for m in methods:
                rows.append(run_over_processes(i, m, sc, bench, out / "launches",
                                               ns.time_scale))
                progress(rows[-1])
                _write_rows(out / "runs_processes.csv", rows)  # nothing lost if interrupted
        return rows

    if _with_progress(total, launch_all) is None:
        return 130
    table = shells_table(batch, rows)
    report = {
        "command": _command_line(argv),
        "set": bench.model_dump(mode="json"), "methods": list(methods),
        "time_scale": ns.time_scale, "batch": batch, "processes": rows,
        "wall_s": time.monotonic() - t0,
    }
    (out / "shells.json").write_text(json.dumps(report, indent=2) + "\n")
    (out / "shells.md").write_text(table + "\n")
    _write_rows(out / "runs_batch.csv", batch)
    print(table)
    print(f"\nwrote {out}/shells.md, shells.json, runs_batch.csv, runs_processes.csv "
          f"({report['wall_s']:.0f} s)")
    return 0


#: Each finished run's row as it comes (runs.csv's columns): an interrupted or killed
#: benchmark keeps what it ran. Removed once runs.csv is written.
PARTIAL_RUNS = "runs.partial.csv"


class _RowKeeper:
    """Appends each row to a CSV file as it arrives, flushed (shell)."""

    def __init__(self, path: Path) -> None:
        self._fh = open(path, "w", newline="")  # noqa: SIM115 (closed by close())
        self._w = csv.writer(self._fh)
        self._w.writerow(RUN_COLUMNS)
        self.count = 0

    def __call__(self, row: dict) -> None:
        self._w.writerow([_cell(row.get(c)) for c in RUN_COLUMNS])
        self._fh.flush()
        self.count += 1

    def close(self) -> None:
        self._fh.close()


def _with_progress(total: int, work: Callable[[_Progress], list[dict]]) -> list[dict] | None:
    """work(progress) under a progress bar; None if interrupted (Ctrl-C)."""
    progress = _Progress(total)
    try:
        return work(progress)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return None
    finally:
        progress.close()


def _command_line(argv: Sequence[str] | None) -> str:
    return " ".join(["swarm bench search", *(argv if argv is not None else sys.argv[1:])])


def _write_rows(path: Path, rows: Sequence[dict]) -> None:
    keys = list(dict.fromkeys(k for r in rows for k in r))
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)


__all__ = [
    "BenchSet",
    "DrawRanges",
    "METHODS",
    "VariantConfig",
    "aggregate",
    "aggregate_by",
    "bench_set_from_dict",
    "build_parser",
    "builtin_sets",
    "generate_scenarios",
    "line_abreast",
    "load_bench_set",
    "main_search",
    "TABLE_HEADERS",
    "markdown_table",
    "method_scenario",
    "process_scenario",
    "run_over_processes",
    "shells_table",
    "run_all",
    "run_method",
    "run_metrics",
    "run_task",
    "scenario_meta",
    "table_rows",
    "text_table",
    "wilson_interval",
    "write_outputs",
    "write_plots",
]


if __name__ == "__main__":
    # Run the imported module's main, not this __main__ copy: the spawned workers
    # then unpickle tasks against swarm.bench.search, the module they import.
    from swarm.bench.search import main_search as _main

    sys.exit(_main(sys.argv[1:]))
