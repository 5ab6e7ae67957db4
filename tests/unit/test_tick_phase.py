"""Agents' tick offsets: spread over the period, and the next tick after any instant."""

from __future__ import annotations

import numpy as np
import pytest

from swarm.core.schedule import next_tick, tick_phase


@pytest.mark.parametrize("n", [2, 4, 8, 32, 64])
def test_phases_of_n_agents_leave_no_gap_wider_than_three_even_shares(n):
    period = 0.05
    phases = np.sort([tick_phase(i, period) for i in range(1, n + 1)])
    assert np.all((phases >= 0) & (phases < period))
    gaps = np.diff(np.concatenate([phases, [phases[0] + period]]))
    # Golden-ratio points: the widest gap is at most about 2.6 even shares (three-gap theorem).
    assert gaps.max() <= 3.0 * period / n
    assert len(set(np.round(phases, 12))) == n  # no two agents tick together


def test_next_tick_is_on_the_agents_grid_at_or_after_now():
    period, phase = 0.05, 0.0123
    for now in [0.0, 0.0123, 0.0124, 1.0, 1.0123, 7.77]:
        t = next_tick(now, period, phase)
        assert now - 1e-9 <= t < now + period
        k = (t - phase) / period
        assert abs(k - round(k)) < 1e-9
    assert next_tick(0.0123, period, phase) == pytest.approx(0.0123)  # on the grid: now
    assert next_tick(0.0, period, 0.0) == 0.0
