"""Run metrics (pure): errors, convergence times, effort, chattering.

Definitions (all on the recorded series; offsets removed so formation counts
like consensus):
- tracking error of agent i: ||x_i - reference_i - o_i||, metres;
- consensus spread: max_i ||(x_i - o_i) - mean_j (x_j - o_j)||;
- time to consensus: earliest recorded t after which every agent's tracking
  error stays <= theta to the end (None if never);
- time to locate: earliest t after which every ||x_i - o_i - source|| stays
  <= success radius to the end (first_time_all_within_radius_s: first entry);
- control effort: integral of ||u_i||^2 dt per agent, (m/s)^2 s;
- chattering: total variation of u per second, sum_k ||u_{k+1} - u_k|| / T;
- the swarm's source estimate at t: the declared estimate of least credible
  radius among the (alive) agents (swarm.policy.estimate); its error is its
  distance to the source, it covers the source when that distance is within
  its credible radius; estimate time: earliest t after which its error stays
  <= 1 m to the end.
"""

from __future__ import annotations

import numpy as np

#: A swarm has settled when all agents stayed within the success radius this long, s.
SETTLE_WINDOW_S = 10.0


def stayed_within(end_s: float, time_to_locate_s: float | None) -> float | None:
    """How long, s, all agents stayed within the radius at the end (None: not at the end)."""
    return None if time_to_locate_s is None else end_s - time_to_locate_s


def settle_time(times: np.ndarray, ok: np.ndarray) -> float | None:
    """Earliest time from which `ok` (T,) is True through the end; None if never."""
    if ok.size == 0 or not ok[-1]:
        return None
    bad = np.flatnonzero(~ok)
    return float(times[0] if bad.size == 0 else times[bad[-1] + 1])


def _first(times: np.ndarray, ok: np.ndarray) -> float | None:
    hit = np.flatnonzero(ok)
    return float(times[hit[0]]) if hit.size else None


def summarize(
    times: np.ndarray,
    positions: np.ndarray,
    references: np.ndarray,
    u: np.ndarray,
    offsets: np.ndarray,
    source: np.ndarray,
    theta: float,
    success_radius: float,
    tolerances: tuple[float, ...] = (0.001, 0.01, 0.1, 1.0),
) -> dict:
    """Summary dict of a run; arrays as in simulator.RunResult."""
    centred = positions - offsets[None]
    tracking = np.linalg.norm(positions - references - offsets[None], axis=-1)  # (T, N)
    spread = np.linalg.norm(centred - centred.mean(axis=1, keepdims=True), axis=-1).max(axis=1)
    to_source = np.linalg.norm(centred - source[None, None, :], axis=-1)  # (T, N)
    worst = tracking.max(axis=1)
    dt = np.diff(times, prepend=times[0]) if times.size else times
    duration = float(times[-1] - times[0]) if times.size > 1 else 0.0
    tail = times >= times[0] + 0.8 * duration if times.size else np.zeros(0, bool)
    effort = (np.sum(u**2, axis=-1) * dt[:, None]).sum(axis=0)
    variation = np.linalg.norm(np.diff(u, axis=0), axis=-1).sum(axis=0)
    chatter = variation / duration if duration > 0 else np.zeros(u.shape[1])
    return {
        "final_tracking_error_m": float(worst[-1]),
        "final_consensus_spread_m": float(spread[-1]),
        "final_distance_to_source_m": [float(d) for d in to_source[-1]],
        "steady_tracking_error_rms_m": float(np.sqrt(np.mean(tracking[tail] ** 2))),
        "steady_tracking_error_max_m": float(tracking[tail].max()),
        "time_to_consensus_s": settle_time(times, worst <= theta),
        "time_to_within_s": {f"{tol:g}": settle_time(times, worst <= tol) for tol in tolerances},
        "time_to_locate_s": settle_time(times, to_source.max(axis=1) <= success_radius),
        "first_time_all_within_radius_s": _first(times, to_source.max(axis=1) <= success_radius),
        "control_effort": [float(e) for e in effort],
        "chattering_per_s": [float(c) for c in chatter],
        "theta_m": theta,
        "success_radius_m": success_radius,
    }


#: The estimate has settled when its error stays within this, m (estimate_time_s).
ESTIMATE_WITHIN_M = 1.0


def swarm_rows(radius: np.ndarray, alive: np.ndarray | None = None) -> np.ndarray:
    """Whose declared estimate is the swarm's at each of T instants: (T,) the agent
    index of least credible radius among radius (T, N) (inf: none), leaving out agents
    not alive (N,) bool; -1 where nobody declares one."""
    radius = np.where(np.isfinite(radius), radius, np.inf)
    if alive is not None:
        radius = np.where(np.asarray(alive, bool)[None, :], radius, np.inf)
    if radius.shape[1] == 0:
        return np.full(radius.shape[0], -1)
    pick = np.argmin(radius, axis=1)
    return np.where(np.isfinite(radius[np.arange(radius.shape[0]), pick]), pick, -1)


def swarm_estimates(estimate: np.ndarray, radius: np.ndarray,
                    alive: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The swarm's estimate at each of T instants: (points (T, 2) m, radii (T,) m) from
    the agents' declared ones, estimate (T, N, 2) and radius (T, N) (inf: none); alive
    (N,) bool leaves out agents that failed. NaN / inf where nobody declares one."""
    pick = swarm_rows(radius, alive)
    rows = np.arange(pick.size)
    known = pick >= 0
    at = np.maximum(pick, 0)
    if radius.shape[1] == 0:
        return np.full((pick.size, 2), np.nan), np.full(pick.size, np.inf)
    points = np.where(known[:, None], estimate[rows, at], np.nan)
    return points, np.where(known, radius[rows, at], np.inf)


def estimate_summary(times: np.ndarray, estimate: np.ndarray, radius: np.ndarray,
                     source: np.ndarray, alive: np.ndarray | None = None) -> dict:
    """The run's source-estimate figures: source_estimate [n, e] m (None: never one),
    estimate_error_m, credible_radius_m, estimate_covers (the source within the radius),
    all at the end, and estimate_time_s (ESTIMATE_WITHIN_M to the end; None if never)."""
    points, radii = swarm_estimates(estimate, radius, alive)
    if points.shape[0] == 0 or not np.isfinite(radii[-1]):
        return {"source_estimate": None, "estimate_error_m": None, "credible_radius_m": None,
                "estimate_covers": None, "estimate_time_s": None}
    error = np.linalg.norm(points - np.asarray(source, float)[None, :], axis=-1)
    within = np.where(np.isfinite(error), error <= ESTIMATE_WITHIN_M, False)
    return {"source_estimate": [float(v) for v in points[-1]],
            "estimate_error_m": float(error[-1]), "credible_radius_m": float(radii[-1]),
            "estimate_covers": bool(error[-1] <= radii[-1]),
            "estimate_time_s": settle_time(times, within)}


__all__ = [
    "ESTIMATE_WITHIN_M",
    "SETTLE_WINDOW_S",
    "estimate_summary",
    "swarm_estimates",
    "swarm_rows",
    "settle_time",
    "stayed_within",
    "summarize",
]
