"""The run directory: time series, summary.json, figures. Shell module: writes files.

A launch's run is rebuilt from its recorded state rows (``run_result``: the rows of
``swarm.app.recording.Recorder`` resampled on the scenario's record grid), so
`swarm launch`, `swarm replay` and `swarm simulate` write the same directory.

Layout (documented in the README):
    timeseries.npz   arrays t (T,), x/ref/eps/s/u (T, N, 2), concentration (T, N),
                     mode (T, N) int8 (0 idle, 1 surge, 2 cast, 3 search), source (2,),
                     offsets (N, 2); when agents declared a source estimate,
                     estimate (T, N, 2) m (NaN: none yet) and estimate_radius (T, N) m
                     (inf: none)
    timeseries.csv   the same, long format: one row per (t, agent)
    summary.json     metrics (swarm.core.metrics, with the swarm's source estimate:
                     metrics.estimate_summary) + the scenario as run
    *.png            figures (swarm.app.figures)
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

from swarm.core.config import evaluation_target
from swarm.core.errors import ConfigError
from swarm.core.metrics import SETTLE_WINDOW_S, estimate_summary, stayed_within, summarize
from swarm.core.planning import MODE_NAMES
from swarm.net.messages import PlumeTruth
from swarm.policy.registry import policy_of
from swarm.sim.simulator import RunResult


def require_writable(out_dir: Path) -> Path:
    """Make out_dir (and parents) and check a file can be written there, before a long run.

    Raises ConfigError naming --out and the reason.
    """
    out_dir = Path(out_dir)
    probe = out_dir / ".write-test"
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as err:
        raise ConfigError(f"--out {out_dir}: cannot write there ({err.strerror or err})") from None
    return out_dir


def summary_of(result: RunResult, extra: dict | None = None) -> dict:
    """The run's summary.json. With agents that failed (scenario.dropout), every figure
    is over the survivors (``survivors``: their 1-based ids; ``failed_at_s``: when the
    others failed)."""
    sc = result.scenario
    keep = result.survivors
    summary = summarize(
        result.times, result.positions[:, keep], result.references[:, keep],
        result.u[:, keep], result.offsets[keep], result.source, sc.theta, sc.success_radius_m,
    )
    summary["method"] = sc.method.name
    summary["n_agents"] = int(result.positions.shape[1])
    if not keep.all():
        summary["survivors"] = [int(i) + 1 for i in np.flatnonzero(keep)]
        summary["failed_at_s"] = {str(int(i) + 1): round(float(result.failed_at[i]), 3)
                                  for i in np.flatnonzero(~keep)}
    summary["located"] = summary["time_to_locate_s"] is not None
    # Settled: every agent within the success radius for the last SETTLE_WINDOW_S (or
    # longer) of the run, without leaving it again.
    end = float(result.times[-1]) if len(result.times) else 0.0
    stayed = stayed_within(end, summary["time_to_locate_s"])
    summary["settle_window_s"] = SETTLE_WINDOW_S
    summary["stayed_within_radius_s"] = stayed
    summary["settled"] = stayed is not None and stayed >= SETTLE_WINDOW_S
    summary["source"] = [float(v) for v in result.source]
    summary.update(_estimate_figures(result))
    summary.update(extra or {})
    summary["scenario"] = sc.model_dump(mode="json")
    return summary


def _estimate_figures(result: RunResult) -> dict:
    """The swarm's source estimate at the end of the run (metrics.estimate_summary, over
    the survivors); Nones when no agent declared one."""
    times = result.times
    if result.estimate is None or result.estimate_radius is None:
        return estimate_summary(times, np.zeros((times.size, 0, 2)), np.zeros((times.size, 0)),
                                result.source)
    return estimate_summary(times, result.estimate, result.estimate_radius, result.source,
                            result.survivors)


def resample(states: dict[int, np.ndarray], n: int, times: np.ndarray) -> dict:
    """Latest-before values of each agent on a time grid.

    states: {agent id: (K, len(ROW_FIELDS)) rows of recording.ROW_FIELDS sorted by
    stamp} (Recorder.arrays()); n agents; times (T,) sim s. Returns x, ref, eps, s, u
    (T, n, 2) (NaN for an agent never heard; before its first row, its first), conc
    (T, n), alt (T, n) m above home (NaN never heard), modes (T, n) int8, and the
    declared source estimate est (T, n, 2) m (NaN: none) with its credible radius
    est_radius (T, n) m (inf: none)."""
    out = {k: np.full((times.size, n, 2), np.nan)
           for k in ("x", "ref", "eps", "s", "u", "est")}
    conc = np.zeros((times.size, n))
    alt = np.full((times.size, n), np.nan)
    est_radius = np.full((times.size, n), np.inf)
    modes = np.zeros((times.size, n), dtype=np.int8)
    cols = {"x": 1, "ref": 3, "eps": 5, "s": 7, "u": 9, "est": 14}
    for aid, rows in states.items():
        if not 1 <= aid <= n or rows.size == 0:
            continue
        idx = np.maximum(np.searchsorted(rows[:, 0], times, side="right") - 1, 0)
        picked = rows[idx]
        for k, c in cols.items():
            out[k][:, aid - 1] = picked[:, c:c + 2]
        conc[:, aid - 1] = picked[:, 11]
        alt[:, aid - 1] = picked[:, 13]
        est_radius[:, aid - 1] = picked[:, 16]
        modes[:, aid - 1] = picked[:, 12].astype(np.int8)
    return {**out, "conc": conc, "alt": alt, "modes": modes, "est_radius": est_radius}


def offsets_of(sc) -> np.ndarray:
    """The formation offsets (N, 2) m the scenario's method flies with (follower
    policies, the baselines, gather on the source: zeros)."""
    if policy_of(sc).flown_by == "sliding-mode":
        return np.array(sc.offsets(), float)
    return np.zeros((sc.n_agents, 2))


def run_result(sc, states: dict[int, np.ndarray], truth: PlumeTruth | None) -> RunResult:
    """The RunResult of a run over processes from its recorded state rows
    (Recorder.arrays()) and last plume truth: rows resampled latest-before on the
    scenario's record grid, from the first state heard. Its estimate series (the agents'
    declared estimates) are None, as the batch simulator's, when no state carried one."""
    dt = 1.0 / sc.rates.record_hz
    times = np.arange(0.0, sc.duration_s + 1e-9, dt)
    first = min(float(rows[0, 0]) for rows in states.values())
    times = times[times >= first]
    rs = resample(states, sc.n_agents, times)
    filaments = (np.array(truth.filaments, float).reshape(-1, 2) if truth is not None
                 else np.zeros((0, 2)))
    source = evaluation_target(sc)
    declared = bool(np.isfinite(rs["est_radius"]).any())
    return RunResult(
        scenario=sc, times=times, positions=rs["x"], references=rs["ref"], eps=rs["eps"],
        s=rs["s"], u=rs["u"], concentration=rs["conc"], modes=rs["modes"], source=source,
        offsets=offsets_of(sc), final_filaments=filaments,
        wind_direction=float(np.deg2rad(sc.wind.direction_deg)), altitude=rs["alt"],
        estimate=rs["est"] if declared else None,
        estimate_radius=rs["est_radius"] if declared else None,
    )


def write_run(result: RunResult, out_dir: Path, figures: bool = True,
              extra: dict | None = None) -> dict:
    """Write the whole run directory; returns the summary dict."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(
        out_dir / "timeseries.npz", t=result.times, x=result.positions, ref=result.references,
        eps=result.eps, s=result.s, u=result.u, concentration=result.concentration,
        mode=result.modes, source=result.source, offsets=result.offsets,
        **({} if result.altitude is None else {"altitude": result.altitude}),
        **({} if result.estimate is None or result.estimate_radius is None
           else {"estimate": result.estimate, "estimate_radius": result.estimate_radius}),
    )
    with open(out_dir / "timeseries.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t", "agent", "north", "east", "ref_north", "ref_east", "eps_north",
                    "eps_east", "s_north", "s_east", "u_north", "u_east", "concentration",
                    "mode"])
        for k, t in enumerate(result.times):
            for i in range(result.positions.shape[1]):
                w.writerow([
                    f"{t:.4f}", i + 1, *(f"{v:.6g}" for v in result.positions[k, i]),
                    *(f"{v:.6g}" for v in result.references[k, i]),
                    *(f"{v:.6g}" for v in result.eps[k, i]),
                    *(f"{v:.6g}" for v in result.s[k, i]),
                    *(f"{v:.6g}" for v in result.u[k, i]),
                    f"{result.concentration[k, i]:.6g}",
                    MODE_NAMES.get(int(result.modes[k, i]), "?"),
                ])
    summary = summary_of(result, extra)
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    if figures:
        from swarm.app.figures import write_all

        write_all(result, out_dir)
    return summary


__all__ = ["offsets_of", "require_writable", "resample", "run_result", "summary_of",
           "write_run"]
