"""Which stream message replaces the one held (pure): ordering, restarts, forgeries.

The router's access control already stops a process from writing another's
keys (``swarm.net.acl``); these are the checks it cannot make, applied by every
receiver of states and sensor readings (``Transport``, the plume server):

- a message stamped more than ``future_tolerance_s`` (sim s) after the
  receiver's clock is dropped (``future_stamp``): it would otherwise hold its
  place until the real sender's stamps caught up;
- a seq higher than the held one is kept, unless it jumps further than any
  real sender could have counted since (``seq_jump``; ``max_rate_hz`` messages
  per wall second plus a margin), so a forged huge seq cannot lock the real
  sender out;
- a seq not higher than the held one is dropped (``out_of_order``), unless the
  sender restarted: its liveliness token was re-declared (the receiver then
  forgets what it held, ``Transport``), or nothing was kept from it for
  ``reset_after_s`` wall seconds (a restart whose token the lease hid).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Admission:
    """Thresholds of the rule above. future_tolerance_s in sim s, the rest wall s / Hz."""

    future_tolerance_s: float = 1.0
    reset_after_s: float = 2.0
    max_rate_hz: float = 2000.0
    jump_margin: int = 1000

    def verdict(
        self,
        seq: int,
        stamp: float,
        held: tuple[int, float] | None,
        sim_now: float | None,
    ) -> str | None:
        """None to keep the message, else the drop reason.

        seq, stamp: the new message's; held: (seq, wall seconds since it was kept) of
        the message held, None if none; sim_now: the receiver's sim clock (None: no
        future check, e.g. a recorder without a clock).
        """
        if sim_now is not None and stamp > sim_now + self.future_tolerance_s:
            return "future_stamp"
        if held is None:
            return None
        held_seq, age_s = held
        if seq > held_seq:
            allowed = self.jump_margin + self.max_rate_hz * max(age_s, 0.0)
            return "seq_jump" if seq - held_seq > allowed else None
        return None if age_s > self.reset_after_s else "out_of_order"


__all__ = ["Admission"]
