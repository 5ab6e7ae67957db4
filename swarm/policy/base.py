"""The policy interface: what every search method is, to the run loop (pure).

A policy turns what the agents sense at a sensing instant into a plan: a
reference (waypoint) per agent, a cruise cap and a planning mode. The run loop
(``swarm.sim.simulator.simulate``) owns everything else (plume, sensors,
vehicle dynamics, timing, recording) and flies the plan in one of two ways,
named by the policy's ``flown_by``:

- ``"sliding-mode"``: the paper's distributed sliding-mode controller
  (``controller.swarm_control``) tracks the references with the scenario's
  formation offsets; positions in the observation are in the formation frame
  (x_i - o_i);
- ``"follower"``: the shared saturated waypoint follower (``follow``), no
  offsets (the agents gather on the source).

Policy objects hold only their parameters; the per-run state is explicit, a
value returned by ``initial`` and threaded through ``step``:

    state = policy.initial(start, sensing_dt, rng)           # start (N, 2) m
    state, plan = policy.step(state, observation, rng)       # each sensing instant

No I/O, no clock: randomness only from the generator passed in.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal, Protocol

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from swarm.core import dynamics

FlownBy = Literal["sliding-mode", "follower"]


class FrozenParams(BaseModel):
    """Base of every policy's parameters: frozen, unknown keys and NaN refused."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)


class FollowerParams(FrozenParams):
    """The shared saturated proportional waypoint follower."""

    gain: float = Field(4.0, gt=0.0, description="1/s, k in k (w - x); 63 % of a 0.25 s step")

@dataclass(frozen=True)
class Observation:
    """What the agents have at a sensing instant. N agents.

    positions (N, 2) m; readings (N,) mass/m^3; detected (N,) bool; wind (N, 2)
    m/s measured (the direction the air moves toward); sensing_dt s;
    neighbour_index (N, K) int and neighbour_mask (N, K) bool: each agent's
    in-neighbours (a_ij > 0) padded to the largest in-degree K
    (``Graph.padded_in_neighbours``), mask False on the padding.
    """

    t: float
    positions: np.ndarray
    readings: np.ndarray
    detected: np.ndarray
    wind: np.ndarray
    sensing_dt: float
    neighbour_index: np.ndarray
    neighbour_mask: np.ndarray


@dataclass(frozen=True)
class Plan:
    """Waypoints (N, 2) m, cruise speed caps (N,) m/s (inf: only max_speed), modes (N,) int."""

    waypoints: np.ndarray
    cruise: np.ndarray
    modes: np.ndarray


def follow(
    params: FollowerParams,
    x: np.ndarray,
    waypoints: np.ndarray,
    cruise: np.ndarray,
    drift_model: np.ndarray,
    max_speed: float | None,
) -> np.ndarray:
    """Velocity command (N, 2) m/s toward waypoints (N, 2), capped at cruise (N,), then at
    max_speed after cancelling the controller's drift model (N, 2) m/s."""
    desired = params.gain * (waypoints - x)
    norms = np.linalg.norm(desired, axis=-1)
    scale = np.minimum(1.0, cruise / np.maximum(norms, 1e-300))
    return dynamics.limit_norm(desired * scale[:, None] - drift_model, max_speed)


def unit_rows(v: np.ndarray, fallback: np.ndarray | None = None) -> np.ndarray:
    """Rows of v (N, 2) scaled to unit length; near-zero rows take fallback (default north)."""
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    fb = np.array([1.0, 0.0]) if fallback is None else fallback
    return np.where(n > 1e-9, v / np.maximum(n, 1e-300), fb)


def left_of(u: np.ndarray) -> np.ndarray:
    """Rows of u (N, 2) rotated by +90 degrees in the (north, east) plane."""
    return np.column_stack([-u[:, 1], u[:, 0]])

def sweep_point(origin, axis, along, leg, side, initial, growth, max_half, shift):
    """End of cast leg `leg` (N,): origin + (+-) half-width * axis + shift * leg * along."""
    half = np.minimum(initial * growth ** leg.astype(float), max_half)
    sign = side * np.where(leg % 2 == 0, 1.0, -1.0)
    return origin + (sign * half)[:, None] * axis + (shift * leg)[:, None] * along


class Policy(Protocol):
    """A search method as the run loop sees it (see the module docstring)."""

    #: Method name as in the benchmark and the run summary.
    name: str
    #: How the loop turns the plan's references into velocity commands.
    flown_by: FlownBy
    #: The follower's gain, used when flown_by == "follower".
    follower: FollowerParams

    def initial(self, start: np.ndarray, sensing_dt: float, rng: np.random.Generator) -> Any:
        """Per-run state before the first sensing instant; start (N, 2) m."""
        ...

    def step(
        self, state: Any, obs: Observation, rng: np.random.Generator
    ) -> tuple[Any, Plan]:
        """One sensing instant: (new state, plan)."""
        ...


__all__ = [
    "FlownBy",
    "FollowerParams",
    "FrozenParams",
    "Observation",
    "Plan",
    "Policy",
    "follow",
    "left_of",
    "sweep_point",
    "unit_rows",
]
