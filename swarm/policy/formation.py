"""One group decision for a whole formation: the pinned agent decides, the rest follow (pure).

Why. The paper's formation error e_i = x_i - psi(t_k) - o_i has ONE psi(t_k)
("each agent can take up the role of a virtual leader whose opinion needs to be
kept by other agents"). Our agents, deciding each for itself (``graph.decision =
"each"``), hold one psi_i each: on the paper's graph agent 2 hears nobody and
agents 1 and 4 hear only 3, so the references never agree and the line never
forms (``plume-formation`` ended with a 7.5 m spread, 12.5 m from the source;
docs/benchmarks.md, "Where the formation fails"). No rule over that graph can
agree on a decision that uses everyone's readings: information does not flow
from 1 or 4 to anybody.

What (``graph.decision = "pinned"``). The one pinned agent is the formation's
decider; it must hear every other member (checked by the scenario). At each
sensing instant it flies the scenario's method as the formation's single
sniffer: its observation is the best reading among its own and its
in-neighbours' latest (each member publishes its reading, where it was taken
and whether it was a detection), and a detection by any member is a detection.
So x_l, x_g and q_i are source clues in the field, taken where a member read
them, and psi is the formation centre's target. Every other agent flies the
reference published by its in-neighbour nearest (in hops) to the decider, so
the references agree (up to a message's delay) and e_i = x_i - psi - o_i holds
with one psi. An agent that hears no such in-neighbour keeps its last
reference (it holds its place in the line).

The same object runs in the batch simulator (all agents, what they published at
the previous instant) and in an agent process (N = 1, its in-neighbours'
latest AgentState messages).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from swarm.core.config import Scenario
from swarm.core.methods import FollowerParams
from swarm.policy.base import Members, Observation, Plan, Policy, Published


def feeds(adjacency: np.ndarray, decider: int) -> np.ndarray:
    """For each agent (0-based), the in-neighbour whose reference it flies: the one
    nearest to the decider in hops (lowest index on ties); -1 for the decider and for
    agents the decider does not reach. adjacency (N, N), a_ij > 0: i hears j."""
    a = np.asarray(adjacency, float) > 0
    n = a.shape[0]
    hops = np.full(n, np.inf)
    hops[decider] = 0
    queue = deque([decider])
    while queue:  # breadth-first along j -> i (i hears j)
        j = queue.popleft()
        for i in np.flatnonzero(a[:, j]):
            if hops[i] == np.inf:
                hops[i] = hops[j] + 1
                queue.append(int(i))
    out = np.full(n, -1)
    for i in range(n):
        heard = np.flatnonzero(a[i])
        if i != decider and heard.size and np.isfinite(hops[heard]).any():
            out[i] = int(heard[np.argmin(hops[heard])])
    return out


@dataclass(frozen=True)
class FormationState:
    """The inner policy's state, and what each of N agents publishes: its reference
    (N, 2) m (formation frame), its own latest reading (N,), where it was taken (N, 2) m
    (field) and whether it was a detection (N,); index (N,) the agents' 0-based ids."""

    inner: Any
    index: np.ndarray
    reference: np.ndarray
    reading: np.ndarray
    reading_position: np.ndarray
    detected: np.ndarray


@dataclass(frozen=True)
class FormationPolicy:
    """inner (the scenario's method) flown by one decider for the whole formation."""

    inner: Policy
    scenario: Scenario
    decider: int = field(init=False)  # 0-based
    feed: np.ndarray = field(init=False)  # (N,) 0-based, see feeds()

    def __post_init__(self) -> None:
        pinned = np.flatnonzero(np.array(self.scenario.graph.pinning, float) > 0)
        object.__setattr__(self, "decider", int(pinned[0]))
        object.__setattr__(self, "feed",
                           feeds(np.array(self.scenario.graph.adjacency, float), self.decider))

    @property
    def name(self) -> str:
        return self.inner.name

    @property
    def flown_by(self):
        return self.inner.flown_by

    @property
    def follower(self) -> FollowerParams:
        return self.inner.follower

    def initial(self, start: np.ndarray, sensing_dt: float, rng: np.random.Generator,
                members: Members) -> FormationState:
        n = start.shape[0]
        return FormationState(
            inner=self.inner.initial(start, sensing_dt, rng, members),
            index=np.asarray(members.index, int), reference=np.array(start, float),
            reading=np.zeros(n), reading_position=np.array(start, float) + members.offsets,
            detected=np.zeros(n, bool))

    def _pooled(self, obs: Observation, deciding: np.ndarray) -> Observation:
        """The deciders' rows of obs with the best of their own and their in-neighbours'
        readings (and where it was taken), detection by any of them."""
        heard = obs.heard
        if heard.reading is None or not deciding.any():
            return obs
        readings, detected = obs.readings.copy(), obs.detected.copy()
        offsets = np.array(obs.offsets, float).copy()
        for r in np.flatnonzero(deciding):
            fresh = heard.mask[r] & np.isfinite(heard.reading[r])
            values = np.where(fresh, heard.reading[r], -np.inf)
            k = int(np.argmax(values)) if values.size else 0
            if values.size and values[k] > readings[r]:
                readings[r] = values[k]
                # The decision reads the field position as positions + offsets.
                offsets[r] = heard.reading_position[r, k] - obs.positions[r]
            detected[r] = detected[r] or bool((fresh & heard.detected[r]).any())
        return replace(obs, readings=readings, detected=detected, offsets=offsets)

    def step(self, state: FormationState, obs: Observation,
             rng: np.random.Generator) -> tuple[FormationState, Plan]:
        deciding = state.index == self.decider
        inner, plan = self.inner.step(state.inner, self._pooled(obs, deciding), rng)
        reference = np.array(plan.waypoints, float).copy()
        heard = obs.heard
        for r in np.flatnonzero(~deciding):
            source = self.feed[state.index[r]]
            hit = (heard.mask[r] & (heard.ids[r] == source)) if heard.ids is not None else None
            if heard.reference is not None and hit is not None and hit.any():
                reference[r] = heard.reference[r, int(np.argmax(hit))]
            else:
                reference[r] = state.reference[r]  # nobody to follow: hold
        new = FormationState(inner=inner, index=state.index, reference=reference,
                             reading=np.asarray(obs.readings, float).copy(),
                             reading_position=obs.positions + obs.offsets,
                             detected=np.asarray(obs.detected, bool).copy())
        return new, Plan(reference, plan.cruise, plan.modes)

    def published(self, state: FormationState) -> Published:
        return replace(self.inner.published(state.inner), reference=state.reference,
                       reading=state.reading, reading_position=state.reading_position,
                       detected=state.detected)


__all__ = ["FormationPolicy", "FormationState", "feeds"]
