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

    state = policy.initial(start, sensing_dt, rng, members)       # start (N, 2) m
    state, plan = policy.step(state, observation, rng)            # each sensing instant
    policy.published(state)        # what the agents tell their out-neighbours

The same policy objects run in both shells: the batch simulator steps all N
agents at once and hands each the rows its in-neighbours published
(``Heard.gather``); an agent process steps itself alone (N = 1) and hears what
its in-neighbours' AgentState messages carry (``swarm.runtime.agent_logic``).

No I/O, no clock: randomness only from the generator passed in.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal, Protocol

import numpy as np

from swarm.core import dynamics
from swarm.core.methods import FollowerParams

FlownBy = Literal["sliding-mode", "follower"]


@dataclass(frozen=True)
class Published:
    """What each of N agents tells its out-neighbours about its search (AgentState fields).

    best_position (N, 2) m, NaN where none (x_l); best_value (N,), -inf where none;
    last_detection_time (N,) s, NaN where none (own or heard).
    """

    best_position: np.ndarray
    best_value: np.ndarray
    last_detection_time: np.ndarray
    #: x_g (N, 2) and its value (N,), for recorders (NaN / -inf where none).
    neighbourhood_best_position: np.ndarray | None = None
    neighbourhood_best_value: np.ndarray | None = None
    #: For a formation decided by one agent (swarm.policy.formation): each agent's
    #: reference (N, 2) m (formation frame), its latest reading (N,), where it was taken
    #: (N, 2) m (field) and whether it was a detection (N,) bool. None otherwise.
    reference: np.ndarray | None = None
    reading: np.ndarray | None = None
    reading_position: np.ndarray | None = None
    detected: np.ndarray | None = None

    @staticmethod
    def nothing(n: int) -> Published:
        """What a non-communicating policy publishes: no clue at all."""
        return Published(np.full((n, 2), np.nan), np.full(n, -np.inf), np.full(n, np.nan))


@dataclass(frozen=True)
class Heard:
    """What each agent's fresh in-neighbours published, padded to K: shapes (N, K, ...).

    best_position (N, K, 2), best_value (N, K), last_detection_time (N, K) as in
    Published; mask (N, K) bool, False on the padding (and for silent neighbours);
    ids (N, K) the rows' 0-based agent indices (-1 on the padding); reference,
    reading, reading_position, detected (N, K, ...) as in Published, or None.
    """

    best_position: np.ndarray
    best_value: np.ndarray
    last_detection_time: np.ndarray
    mask: np.ndarray
    ids: np.ndarray | None = None
    reference: np.ndarray | None = None
    reading: np.ndarray | None = None
    reading_position: np.ndarray | None = None
    detected: np.ndarray | None = None

    @staticmethod
    def gather(published: Published, index: np.ndarray, mask: np.ndarray) -> Heard:
        """The batch shell's view: rows of published at the padded in-neighbour index (N, K)."""
        mask = np.asarray(mask, bool)

        def rows(values: np.ndarray | None) -> np.ndarray | None:
            return None if values is None else values[index]

        return Heard(published.best_position[index], published.best_value[index],
                     published.last_detection_time[index], mask,
                     ids=np.where(mask, index, -1), reference=rows(published.reference),
                     reading=rows(published.reading),
                     reading_position=rows(published.reading_position),
                     detected=rows(published.detected))


@dataclass(frozen=True)
class Members:
    """Who a policy flies: index (N,) the agents' 0-based indices in the swarm (the batch
    shell flies all, an agent process itself alone); offsets (N, 2) m their formation
    offsets o_i (zeros in consensus and for follower policies)."""

    index: np.ndarray
    offsets: np.ndarray

    @staticmethod
    def all(offsets: np.ndarray) -> Members:
        offsets = np.asarray(offsets, float)
        return Members(np.arange(offsets.shape[0]), offsets)


@dataclass(frozen=True)
class Observation:
    """What the agents have at a sensing instant. N agents.

    positions (N, 2) m, in the formation frame (x_i - o_i) for sliding-mode
    policies; readings (N,) mass/m^3; detected (N,) bool; wind (N, 2) m/s
    measured (the direction the air moves toward); sensing_dt s; heard: the
    in-neighbours' published state from the previous sensing instant; offsets
    (N, 2) m the formation offsets (the readings were taken at positions + offsets);
    estimate: each agent's declared source estimate after this instant's readings
    (``swarm.policy.estimate.Declared``, field frame), None when none is kept.
    """

    t: float
    positions: np.ndarray
    readings: np.ndarray
    detected: np.ndarray
    wind: np.ndarray
    sensing_dt: float
    heard: Heard
    offsets: np.ndarray
    estimate: Any = None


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


def hears_both_ways(policy) -> bool:
    """True when the policy's decision layer also hears its out-neighbours (a policy
    attribute ``hears_both_ways``; the control layer always keeps the directed graph)."""
    return bool(getattr(policy, "hears_both_ways", False))


class Policy(Protocol):
    """A search method as the run loop sees it (see the module docstring)."""

    #: Method name as in the benchmark and the run summary.
    name: str
    #: How the loop turns the plan's references into velocity commands.
    flown_by: FlownBy
    #: The follower's gain, used when flown_by == "follower".
    follower: FollowerParams

    def initial(self, start: np.ndarray, sensing_dt: float, rng: np.random.Generator,
                members: Members) -> Any:
        """Per-run state before the first sensing instant; start (N, 2) m in the
        observation's frame; members: who is flown (indices, offsets)."""
        ...

    def step(
        self, state: Any, obs: Observation, rng: np.random.Generator
    ) -> tuple[Any, Plan]:
        """One sensing instant: (new state, plan)."""
        ...

    def published(self, state: Any) -> Published:
        """What the agents tell their out-neighbours after a step."""
        ...


__all__ = [
    "FlownBy",
    "Heard",
    "Members",
    "Observation",
    "Plan",
    "Policy",
    "Published",
    "follow",
    "hears_both_ways",
]
