"""The latest position of every agent heard, for a process that serves them all.

The plume server hears every agent's state (``{swarm}/agent/*/state``) and
needs only where each one was last: ``AgentPositions`` keeps that, one entry
per agent id. It applies the transport's rules, not copies of them: a state
replaces the held one by ``Admission``'s verdict (seq order, restarts, no
forged huge seq or future stamp, so a forger cannot freeze an agent's
readings), and ``recent`` leaves out what ``transport.is_fresh`` calls stale,
as ``Transport.latest_states`` does for an agent's neighbours.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from swarm.net.admission import Admission
from swarm.net.messages import AgentState
from swarm.net.transport import check_staleness, is_fresh


@dataclass(frozen=True)
class _Position:
    seq: int
    stamp: float  # sim s
    position: tuple[float, float]  # m
    received_at: float  # wall s, the table's wall clock


class AgentPositions:
    """Latest position per agent id, fed from the transport's threads (short, locked).

    reset_after_s: wall s without a kept state after which an agent's seq may start
        again (``Admission.reset_after_s``: a restart whose liveliness the lease hid).
    sim_clock: () -> sim s, for the future-stamp check; None: no check (set it once
        the clock is known).
    wall_clock: () -> wall s, monotonic; what the admission's ages are measured on.
    """

    def __init__(self, reset_after_s: float,
                 sim_clock: Callable[[], float] | None = None,
                 wall_clock: Callable[[], float] = time.monotonic) -> None:
        self._lock = threading.Lock()
        self._held: dict[int, _Position] = {}
        self._admission = Admission(reset_after_s=reset_after_s)
        self.sim_clock = sim_clock
        self._wall_clock = wall_clock
        self.dropped: dict[str, int] = {}

    def on_state(self, state: AgentState) -> None:
        """Transport callback: keep the state if Admission says so, else count why not."""
        now = self._wall_clock()
        new = _Position(state.seq, state.stamp, (state.position[0], state.position[1]), now)
        sim_now = None if self.sim_clock is None else self.sim_clock()
        with self._lock:
            held = self._held.get(state.agent_id)
            reason = self._admission.verdict(
                state.seq, state.stamp,
                None if held is None else (held.seq, now - held.received_at), sim_now)
            if reason is None:
                self._held[state.agent_id] = new
            else:
                self.dropped[reason] = self.dropped.get(reason, 0) + 1

    def recent(self, now: float, staleness_s: float) -> tuple[list[int], np.ndarray]:
        """(ids ascending, (P, 2) positions m) of the agents whose latest state is fresh
        at ``now`` (sim s) by ``is_fresh`` with ``staleness_s`` (sim s, > 0)."""
        check_staleness(staleness_s)
        with self._lock:
            items = sorted((i, p.position) for i, p in self._held.items()
                           if is_fresh(now, p.stamp, staleness_s))
        ids = [i for i, _ in items]
        return ids, np.array([p for _, p in items], dtype=float).reshape(-1, 2)


__all__ = ["AgentPositions"]
