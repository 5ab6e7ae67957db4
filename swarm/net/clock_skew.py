"""Whose clock is off, judged from the stamps of received states (pure).

Every process reads the launch's sim clock from its host's wall clock (an epoch in
UNIX time): across hosts, keeping those clocks together is NTP's job. A receiver
sees a sender's skew directly: a state is stamped at the sender's tick and put at
once, so ``stamp - now`` at receipt is the sender's clock minus the receiver's,
less the network's few milliseconds. The tolerance follows from the receivers'
rules (``Admission.future_tolerance_s`` and the staleness, both 1 sim s by
default): a sender more than 1 s ahead has every state dropped as a forgery, one
more than 1 s behind has every state ignored as stale, and in between its states
are used with an age error of the skew. So a skew beyond ``tolerance_s`` (0.5 sim
s: half the margin, the rest being the network's and a tick's; 0.5 / k wall s at
time scale k, as a faster launch ages everything k times faster) is said aloud,
in wall seconds, once per change, naming the direction and against whom:

- every sender heard (two or more) off the same way by about the same amount:
  this receiver's own clock is off (by minus that amount);
- otherwise each sender that is off is named with its offset.

Senders are agents (their states) and the launcher (sender 0: its clock beacon, a
``LauncherCommand`` "clock" twice a second from its start, so that a member hears
of its own clock before the first state flies).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from statistics import median

#: Sim s of |stamp - now| beyond which a clock is reported off.
SKEW_TOLERANCE_S = 0.5
#: Offsets within this of each other (wall s) are "about the same amount".
SAME_SKEW_S = 0.25
#: The sender id of the launcher's clock beacon (``LauncherCommand`` "clock").
LAUNCHER_SENDER = 0


@dataclass
class ClockSkew:
    """Offsets of senders' clocks against this receiver's (sim s; positive: the sender's
    clock is ahead), from the last ``window`` states of each, and the report of them.

    ``observe`` takes every state received, those later dropped included (a state 3 s
    ahead is dropped as a forgery, and is the evidence); ``report`` says what changed."""

    tolerance_s: float = SKEW_TOLERANCE_S  # sim s
    #: Sim s per wall s of the launch: a clock's skew is said in wall s (the clock's own
    #: error), judged in sim s (the receivers' rules are in sim s).
    time_scale: float = 1.0
    window: int = 25
    min_samples: int = 3  # states (or beacons) of a sender before its offset is judged
    #: Observations between two judgements (``report``): a state a tick per neighbour
    #: must not pay for medians; a sender's first judgeable sample is judged at once.
    check_every: int = 25
    _samples: dict[int, deque[float]] = field(default_factory=dict)
    _reported: str | None = None
    _unjudged: int = 0
    _due: bool = False

    def observe(self, sender: int, stamp: float, now: float) -> None:
        """A state of sender stamped stamp (its sim s) received at now (this clock's)."""
        samples = self._samples.get(sender)
        if samples is None:
            samples = self._samples[sender] = deque(maxlen=self.window)
        samples.append(stamp - now)
        self._unjudged += 1
        if self._unjudged >= self.check_every or len(samples) == self.min_samples:
            self._due = True

    def forget(self, sender: int) -> None:
        """sender is gone (or restarted, maybe on a host with another clock)."""
        self._samples.pop(sender, None)

    def offsets(self) -> dict[int, float]:
        """sender -> median offset (sim s), for senders with min_samples states."""
        return {s: median(v) for s, v in sorted(self._samples.items())
                if len(v) >= self.min_samples}

    def wall_offsets(self) -> dict[int, float]:
        """sender -> median offset in wall s (the sender's clock error against this one)."""
        return {s: d / self.time_scale for s, d in self.offsets().items()}

    def verdict(self) -> str | None:
        """One line on the clocks that are off (amounts in wall s), or None when all are
        within tolerance."""
        tolerance = self.tolerance_s / self.time_scale
        offsets = self.wall_offsets()
        off = {s: d for s, d in offsets.items() if abs(d) > tolerance}
        if not off:
            return None
        values = list(offsets.values())
        if (len(offsets) >= 2 and len(off) == len(offsets)
                and max(values) - min(values) <= SAME_SKEW_S
                and (min(values) > 0 or max(values) < 0)):
            own = -median(values)
            return (f"this host's clock is {_how(own)} the swarm's: every sender heard "
                    f"({_ids(offsets)}) is {abs(own):.2f} s {'ahead' if own < 0 else 'behind'}"
                    f" of it (tolerance {tolerance:g} s; check NTP on this host)")
        return "; ".join(f"{_who(s)}'s clock is {_how(d)} this one's by {abs(d):.2f} s"
                         for s, d in off.items()) + (
            f" (tolerance {tolerance:g} s; check NTP on that host)")

    def report(self) -> str | None:
        """The verdict when it changed since the last report (a clock back within
        tolerance is said too), else None. Judged every check_every observations (and
        at a sender's min_samples-th), so a call per received state stays cheap."""
        if not self._due:
            return None
        self._due, self._unjudged = False, 0
        verdict = self.verdict()
        if verdict == self._reported:
            return None
        previous, self._reported = self._reported, verdict
        if verdict is None:
            return "clocks back within tolerance" if previous is not None else None
        return verdict


def _how(offset: float) -> str:
    return "ahead of" if offset > 0 else "behind"


def _who(sender: int) -> str:
    return "the launcher" if sender == LAUNCHER_SENDER else f"agent {sender}"


def _ids(offsets: dict[int, float]) -> str:
    return ", ".join(_who(s) for s in offsets)


__all__ = ["LAUNCHER_SENDER", "SAME_SKEW_S", "SKEW_TOLERANCE_S", "ClockSkew"]
