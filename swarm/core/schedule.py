"""When each member of a swarm acts within a shared period (pure).

Every process of a launch shares one clock epoch, so members that all act at
t = k * period would all wake at the same instant. These offsets spread them.
"""

from __future__ import annotations

import math

_GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0

#: A gap between two wake-ups of a real-time loop (an agent's tick, a vehicle fleet's
#: step) longer than this, wall s, means the process itself was stalled (not scheduled
#: on a busy host, or stopped): its own silence over the gap is not its peer's.
STALL_WALL_S = 0.25


def tick_phase(agent_id: int, period_s: float) -> float:
    """Where in each control period agent_id ticks, sim s in [0, period_s).

    Agents of one launch share an epoch, so with no offset every agent would wake at
    the same instant: on a host with fewer cores than agents the last one waits for
    all the others' ticks, and each receiver is busy with its own tick when its
    neighbours' states arrive. Golden-ratio offsets spread any number of agents
    nearly evenly over the period (ids 1..N, any N)."""
    return ((agent_id * _GOLDEN) % 1.0) * period_s


def next_tick(now: float, period_s: float, phase_s: float) -> float:
    """The first tick time phase_s + k period_s (k integer) at or after now, sim s."""
    k = math.ceil((now - phase_s) / period_s - 1e-9)
    return phase_s + k * period_s


__all__ = ["STALL_WALL_S", "next_tick", "tick_phase"]
