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
- chattering: total variation of u per second, sum_k ||u_{k+1} - u_k|| / T.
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


__all__ = [
    "SETTLE_WINDOW_S",
    "settle_time",
    "stayed_within",
    "summarize",
]
