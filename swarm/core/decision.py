"""Group decision layer (paper section IV-A): PSO centre and wind back-propagation.

Vectorised over N agents; the agent process calls the same functions with N = 1.
"Nothing yet" is NaN in position arrays and -inf in value arrays.

Personal best x_l: the position of the agent's highest reading above the
detection threshold (sub-threshold readings are sensor noise, not clues).
Neighbourhood best x_g: the best of the previous x_g and the personal bests
published by in-neighbours (a_ij > 0). The paper maximises the neighbours'
current readings g(x_j(t_k)) and carries x_g(t_{k-1}) forward; a neighbour's
personal best is the running maximum of exactly those readings, so this is the
same x_g when every t_k is heard, and stays right when a message is lost.
With no neighbour clue yet, x_g falls back to x_l.

Wind estimate q_i (eq:filamentIntegrated .. eq:qi): a filament detected at x_i
at t_k was released at the source at an unknown time t_k - tau and travelled
int_{t_k-tau}^{t_k} v_a dt. The paper leaves tau open and its remark allows the
"accumulated average over all possible release times": we take tau uniform on
(0, wind_horizon_s] and average the back-propagated points,
    q_det = x_i - mean_{tau} int_{t_k - tau}^{t_k} v_a(t) dt,
using the agent's own measured wind history (the wind at the agent stands in
for the wind along the filament's path; the field is near-uniform). A short
horizon biases q toward the detection point when far from the source and
little upwind of it when near; successive detections are blended,
q <- (1 - beta) q + beta q_det, so one noisy detection does not move q far.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np


@dataclass(frozen=True)
class DecisionState:
    """Per-agent decision memory. Shapes: N agents, K wind samples (newest first)."""

    best_position: np.ndarray  # (N, 2) x_l, NaN if none
    best_value: np.ndarray  # (N,) g(x_l), -inf if none
    neighbourhood_best_position: np.ndarray  # (N, 2) x_g, NaN if none
    neighbourhood_best_value: np.ndarray  # (N,)
    wind_history: np.ndarray  # (N, K, 2) m/s, newest first
    wind_count: np.ndarray  # (N,) valid samples in wind_history
    source_estimate: np.ndarray  # (N, 2) q_i, NaN if none
    last_detection_time: np.ndarray  # (N,) s, latest detection known (own or heard), NaN if none


def initial_decision(
    n: int, history_len: int, start_positions: np.ndarray | None = None
) -> DecisionState:
    """Empty memory. The paper's x_l(t_k) = argmax{g(x_l(t_{k-1})), g(x_i(t_k))} starts
    from the agent's own start position: pass start_positions (N, 2) for that (its value
    stays -inf, so any detection replaces it and neighbours never adopt it)."""
    nan2 = np.full((n, 2), np.nan)
    start = nan2 if start_positions is None else np.array(start_positions, dtype=float)
    return DecisionState(
        best_position=start.copy(),
        best_value=np.full(n, -np.inf),
        neighbourhood_best_position=nan2.copy(),
        neighbourhood_best_value=np.full(n, -np.inf),
        wind_history=np.zeros((n, max(1, history_len), 2)),
        wind_count=np.zeros(n, dtype=int),
        source_estimate=nan2.copy(),
        last_detection_time=np.full(n, np.nan),
    )


def history_length(wind_horizon_s: float, sensing_dt: float) -> int:
    """Wind samples needed to cover the back-propagation horizon."""
    return max(1, int(round(wind_horizon_s / sensing_dt)))


def push_wind(state: DecisionState, wind: np.ndarray) -> DecisionState:
    """Prepend one wind sample per agent; wind: (N, 2) m/s."""
    hist = np.concatenate([wind[:, None, :], state.wind_history[:, :-1, :]], axis=1)
    count = np.minimum(state.wind_count + 1, hist.shape[1])
    return replace(state, wind_history=hist, wind_count=count)


def back_propagated_source(
    positions: np.ndarray, wind_history: np.ndarray, wind_count: np.ndarray, sensing_dt: float
) -> np.ndarray:
    """Mean over release delays of x_i - int v_a dt backwards; (N, 2) m.

    wind_history: (N, K, 2) newest first, sampled every sensing_dt s; only the
    first wind_count[i] samples of row i are valid.
    """
    k = wind_history.shape[1]
    valid = (np.arange(k)[None, :] < wind_count[:, None])[..., None]
    displacement = np.cumsum(np.where(valid, wind_history, 0.0), axis=1) * sensing_dt
    n_valid = np.maximum(wind_count, 1)[:, None]
    mean_disp = np.where(valid, displacement, 0.0).sum(axis=1) / n_valid
    return positions - mean_disp


def update_personal_best(
    state: DecisionState, positions: np.ndarray, readings: np.ndarray, detected: np.ndarray
) -> DecisionState:
    """x_l <- x_i where the reading is a detection and beats g(x_l)."""
    better = detected & (readings > state.best_value)
    return replace(
        state,
        best_position=np.where(better[:, None], positions, state.best_position),
        best_value=np.where(better, readings, state.best_value),
    )


def update_neighbourhood_best(
    state: DecisionState,
    candidate_positions: np.ndarray,
    candidate_values: np.ndarray,
    candidate_mask: np.ndarray,
) -> DecisionState:
    """x_g <- best of x_g and the in-neighbours' personal bests.

    candidate_positions: (N, K, 2); candidate_values, candidate_mask: (N, K),
    mask True where a_ij > 0 and the neighbour's data is fresh.
    """
    vals = np.where(candidate_mask, candidate_values, -np.inf)
    if vals.shape[1] == 0:
        return state
    j = np.argmax(vals, axis=1)
    rows = np.arange(vals.shape[0])
    best_val = vals[rows, j]
    better = best_val > state.neighbourhood_best_value
    return replace(
        state,
        neighbourhood_best_position=np.where(
            better[:, None], candidate_positions[rows, j], state.neighbourhood_best_position
        ),
        neighbourhood_best_value=np.where(better, best_val, state.neighbourhood_best_value),
    )


def oscillation_centre(
    best: np.ndarray, neighbourhood_best: np.ndarray, alpha1: float, alpha2: float
) -> np.ndarray:
    """p_i = (alpha1 x_l + alpha2 x_g) / (alpha1 + alpha2); a missing one falls back
    to the other."""
    xl = np.where(np.isnan(best), neighbourhood_best, best)
    xg = np.where(np.isnan(neighbourhood_best), xl, neighbourhood_best)
    return (alpha1 * xl + alpha2 * xg) / (alpha1 + alpha2)


def predicted_source(p: np.ndarray, q: np.ndarray, c1: float) -> np.ndarray:
    """psi_i = c1 p_i + (1 - c1) q_i (eq:xpp); without q (no detection yet) psi = p."""
    return np.where(np.isnan(q), p, c1 * p + (1.0 - c1) * q)


def decide(
    state: DecisionState,
    *,
    t: float,
    positions: np.ndarray,
    readings: np.ndarray,
    detected: np.ndarray,
    wind: np.ndarray,
    sensing_dt: float,
    c1: float,
    alpha1: float,
    alpha2: float,
    estimate_smoothing: float,
    candidate_positions: np.ndarray,
    candidate_values: np.ndarray,
    candidate_mask: np.ndarray,
    heard_detection_times: np.ndarray,
) -> tuple[DecisionState, np.ndarray]:
    """One sensing instant t_k for N agents. Returns (new state, psi (N, 2), NaN if no clue).

    heard_detection_times: (N, K) last detection times published by fresh
    in-neighbours (NaN where none), so "no agent detected for delta_0" spreads
    along the graph.
    """
    state = push_wind(state, wind)
    state = update_personal_best(state, positions, readings, detected)
    state = update_neighbourhood_best(state, candidate_positions, candidate_values, candidate_mask)
    q_det = back_propagated_source(positions, state.wind_history, state.wind_count, sensing_dt)
    q_old = state.source_estimate
    blended = np.where(np.isnan(q_old), q_det, (1 - estimate_smoothing) * q_old
                       + estimate_smoothing * q_det)
    q = np.where(detected[:, None], blended, q_old)
    own = np.where(detected, t, state.last_detection_time)
    heard = np.where(candidate_mask & ~np.isnan(heard_detection_times), heard_detection_times,
                     -np.inf)
    latest = np.max(np.column_stack([np.nan_to_num(own, nan=-np.inf), heard]), axis=1)
    known = np.where(np.isneginf(latest), np.nan, latest)
    state = replace(state, source_estimate=q, last_detection_time=known)
    p = oscillation_centre(
        state.best_position, state.neighbourhood_best_position, alpha1, alpha2
    )
    return state, predicted_source(p, q, c1)


def pso_step(
    x: np.ndarray,
    v: np.ndarray,
    best: np.ndarray,
    neighbourhood_best: np.ndarray,
    inertia: float,
    alpha1: float,
    alpha2: float,
) -> tuple[np.ndarray, np.ndarray]:
    """The paper's simple PSO (vpso, xpso, upso): returns (x_next, v_next), (N, 2).

    u_pso = alpha1 (x_l - x) + alpha2 (x_g - x); v <- inertia v + u_pso; x <- x + v.
    Missing bests contribute nothing.
    """
    pull_l = np.where(np.isnan(best), 0.0, best - x)
    pull_g = np.where(np.isnan(neighbourhood_best), 0.0, neighbourhood_best - x)
    v_next = inertia * v + alpha1 * pull_l + alpha2 * pull_g
    return x + v_next, v_next


__all__ = [
    "DecisionState",
    "back_propagated_source",
    "decide",
    "history_length",
    "initial_decision",
    "oscillation_centre",
    "predicted_source",
    "pso_step",
    "push_wind",
    "update_neighbourhood_best",
    "update_personal_best",
]
