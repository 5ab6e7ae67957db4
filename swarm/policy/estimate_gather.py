"""paper-consensus+estimate: the variant's search, then a gathering on the declared estimate (pure).

paper-consensus+ (``swarm.policy.paper``) finds the plume and climbs it. Its
agents gather where the detections were best, which is where the plume is
strongest, not where it starts. Each agent also keeps the source estimate of
``swarm.policy.estimate`` (every method does) and declares the swarm's. Once
an agent's declared estimate has a credible radius below engage_radius_m,
its reference is that estimate's point (the formation's centre, in a
formation); if the radius grows past release_radius_m it hands the reference
back to the variant. Flying to the estimate is also how it improves: readings
at the estimate say whether the source is upwind of it (detections) or not
(none), so the posterior, and the swarm with it, closes on the source from
both sides.

The variant keeps stepping underneath (its bests, clocks and random draws are
unchanged), so the hand-over either way is seamless.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from swarm.core.methods import EstimateGatherParams
from swarm.core.planning import SURGE
from swarm.policy.base import FlownBy, Members, Observation, Plan, Published


@dataclass(frozen=True)
class GatherState:
    """The variant's state, and which of N agents fly to their estimate (N,) bool."""

    base: Any
    engaged: np.ndarray
    #: (N, 2) m each agent's place about the estimate (probe_radius_m, by its index).
    probe: np.ndarray


@dataclass(frozen=True)
class EstimateGatherPolicy:
    """A policy (``base``, paper-consensus+) whose reference becomes the declared estimate."""

    base: Any
    params: EstimateGatherParams = field(default_factory=EstimateGatherParams)
    name: str = "paper-consensus+estimate"

    @property
    def flown_by(self) -> FlownBy:
        return self.base.flown_by

    @property
    def follower(self):
        return self.base.follower

    @property
    def hears_both_ways(self) -> bool:
        return bool(getattr(self.base, "hears_both_ways", False))

    def initial(self, start: np.ndarray, sensing_dt: float, rng: np.random.Generator,
                members: Members | None = None) -> GatherState:
        n = np.asarray(start).shape[0]
        index = np.arange(n) if members is None else np.asarray(members.index)
        swarm_size = max(int(index.max()) + 1 if index.size else 1, self.params.probe_count)
        angle = 2.0 * np.pi * index / swarm_size
        probe = self.params.probe_radius_m * np.column_stack([np.cos(angle), np.sin(angle)])
        return GatherState(self.base.initial(start, sensing_dt, rng, members),
                           np.zeros(n, bool), probe)

    def step(self, state: GatherState, obs: Observation,
             rng: np.random.Generator) -> tuple[GatherState, Plan]:
        base_state, plan = self.base.step(state.base, obs, rng)
        declared = obs.estimate
        if declared is None:
            return GatherState(base_state, state.engaged, state.probe), plan
        radius = np.asarray(declared.radius, float)
        engaged = np.where(state.engaged, radius <= self.params.release_radius_m,
                           radius <= self.params.engage_radius_m)
        # The estimate is a field position; the plan's frame is the formation's
        # (x_i - o_i), whose centre the formation's reference is.
        target = np.asarray(declared.point, float)
        waypoints = np.where(engaged[:, None], target + state.probe, plan.waypoints)
        modes = np.where(engaged, SURGE, plan.modes)
        return GatherState(base_state, engaged, state.probe), Plan(waypoints, plan.cruise, modes)

    def published(self, state: GatherState) -> Published:
        return self.base.published(state.base)


__all__ = ["EstimateGatherPolicy", "GatherState"]
