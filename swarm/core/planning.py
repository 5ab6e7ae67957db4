"""Path planning (paper section IV-B): surge, cast, search and exploration.

Given x_s (the predicted source as seen by agent i: psi_i, or the agent's own
position when it has no clue at all), the next reference x_i(t_{k+1}) is:
- surge  (reading above threshold now):             x_s               (eq:surging)
- cast   (no detection now, but one known within delta_0): the midpoint
         x_s + (x_i - x_s) / 2  (the paper prints a norm; a point is meant) (eq:casting)
- search (no agent known to have detected for more than delta_0):
         x_s + F, F ~ Normal(mean phi, std sigma) per axis     (eq:searching)
The no-detection clock starts at t = 0 (start of the experiment).
"""

from __future__ import annotations

import numpy as np

IDLE, SURGE, CAST, SEARCH = 0, 1, 2, 3
MODE_NAMES = {IDLE: "idle", SURGE: "surge", CAST: "cast", SEARCH: "search"}


def plan(
    positions: np.ndarray,
    predicted: np.ndarray,
    detected: np.ndarray,
    time_since_detection: np.ndarray,
    delta0_s: float,
    search_sigma: float,
    search_mean: np.ndarray,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray]:
    """Next references (N, 2) m and modes (N,) int for N agents.

    positions, predicted: (N, 2) (predicted NaN where no clue); detected: (N,)
    bool; time_since_detection: (N,) s since the latest detection the agent
    knows of (or since t = 0).
    """
    x_s = np.where(np.isnan(predicted), positions, predicted)
    searching = ~detected & (time_since_detection > delta0_s)
    casting = ~detected & ~searching
    # Draw for every agent so the random stream does not depend on who searches.
    jump = rng.normal(loc=np.asarray(search_mean, float), scale=search_sigma, size=x_s.shape)
    target = np.where(
        detected[:, None], x_s, np.where(casting[:, None], x_s + (positions - x_s) / 2, x_s + jump)
    )
    modes = np.where(detected, SURGE, np.where(casting, CAST, SEARCH))
    return target, modes


__all__ = ["CAST", "IDLE", "MODE_NAMES", "SEARCH", "SURGE", "plan"]
