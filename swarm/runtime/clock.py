"""The shared simulation clock of one launch (a shell module: it reads the OS clock).

All processes of a launch agree on an epoch (UNIX time, seconds, at sim t = 0)
and a time scale: sim_t = (time.time() - epoch) * time_scale. With scale 1.0
sim time is real time (real vehicles); a faster scale runs a simulated swarm
faster than real time, which shortens every period measured in wall seconds
(heartbeats, staleness, offboard-loss timeout are all defined in sim seconds).

Across hosts the epoch means the same instant only as far as the hosts' clocks
agree (NTP's job). ``SWARM_CLOCK_OFFSET_S`` (seconds, default 0) makes this process
read its wall clock that much ahead (negative: behind): a host whose clock is off,
for tests and drills of clock skew (``swarm.net.clock_skew`` says who is off). It
is read once, at the first clock reading; a value that is not a finite number is
refused then (ConfigError, one line from the process's shell).
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass

from swarm.core.errors import ConfigError


def _offset_from_env() -> float:
    text = os.environ.get("SWARM_CLOCK_OFFSET_S", "").strip()
    if not text:
        return 0.0
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not math.isfinite(value):
        raise ConfigError(f"SWARM_CLOCK_OFFSET_S: a number of seconds, got {text!r}")
    return value


_wall_offset_s: float | None = None  # read at the first clock reading


def wall_offset_s() -> float:
    """s this process's wall clock reads ahead of the host's (SWARM_CLOCK_OFFSET_S);
    ConfigError naming it when it is not a finite number."""
    global _wall_offset_s
    if _wall_offset_s is None:
        _wall_offset_s = _offset_from_env()
    return _wall_offset_s


def wall_time() -> float:
    """UNIX time, s, as this process's clock reads it (the host's + wall_offset_s())."""
    offset = _wall_offset_s if _wall_offset_s is not None else wall_offset_s()
    return time.time() + offset


@dataclass(frozen=True)
class SimClock:
    epoch: float
    time_scale: float = 1.0

    @classmethod
    def starting_now(cls, time_scale: float = 1.0, delay_s: float = 0.0) -> SimClock:
        """A clock whose t = 0 is delay_s wall seconds from now."""
        return cls(epoch=wall_time() + delay_s, time_scale=time_scale)

    def now(self) -> float:
        """Sim time, seconds (negative before the epoch)."""
        return (wall_time() - self.epoch) * self.time_scale

    def wall_seconds(self, sim_seconds: float) -> float:
        """How many wall seconds a sim interval lasts."""
        return sim_seconds / self.time_scale

    def sleep_until(self, sim_t: float) -> None:
        """Sleep (wall clock) until sim time reaches sim_t; returns at once if it has."""
        remaining = self.wall_seconds(sim_t - self.now())
        if remaining > 0:
            time.sleep(remaining)


__all__ = ["SimClock", "wall_offset_s", "wall_time"]
