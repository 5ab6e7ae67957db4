"""The shared simulation clock of one launch (a shell module: it reads the OS clock).

All processes of a launch agree on an epoch (UNIX time, seconds, at sim t = 0)
and a time scale: sim_t = (time.time() - epoch) * time_scale. With scale 1.0
sim time is real time (real vehicles); a faster scale runs a simulated swarm
faster than real time, which shortens every period measured in wall seconds
(heartbeats, staleness, offboard-loss timeout are all defined in sim seconds).
"""

from __future__ import annotations

import time
from dataclasses import dataclass


@dataclass(frozen=True)
class SimClock:
    epoch: float
    time_scale: float = 1.0

    @classmethod
    def starting_now(cls, time_scale: float = 1.0, delay_s: float = 0.0) -> SimClock:
        """A clock whose t = 0 is delay_s wall seconds from now."""
        return cls(epoch=time.time() + delay_s, time_scale=time_scale)

    def now(self) -> float:
        """Sim time, seconds (negative before the epoch)."""
        return (time.time() - self.epoch) * self.time_scale

    def wall_seconds(self, sim_seconds: float) -> float:
        """How many wall seconds a sim interval lasts."""
        return sim_seconds / self.time_scale

    def sleep_until(self, sim_t: float) -> None:
        """Sleep (wall clock) until sim time reaches sim_t; returns at once if it has."""
        remaining = self.wall_seconds(sim_t - self.now())
        if remaining > 0:
            time.sleep(remaining)


__all__ = ["SimClock"]
