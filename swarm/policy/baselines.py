"""Non-cooperative and swarm baselines, flown by the shared waypoint follower (pure).

Every baseline meets the same vehicle dynamics, sensors, wind and filament
plume as the paper's method: the run loop (``swarm.sim.simulator``) is one and
the same; only the policy differs. Each is a pure step
``(state, observation, params, rng) -> (state, plan)`` at each sensing instant,
wrapped in a policy object (``swarm.policy.base.Policy``) that the loop flies
with the follower

    u_i = limit(limit(k (w_i - x_i), cruise_i) - f_hat(x_i, t), max_speed)

k the follower gain (1/s), f_hat the controller's drift model (the paper's
controller cancels the same f, so all methods face the same unmodelled
disturbance 0.3 sin(pi^2 t^2)), max_speed = gains.max_speed as in the paper.

- ``pso``: the paper's simple PSO (eq. vpso, xpso, upso via ``decision.pso_step``)
  at each sensing instant, personal best = highest detection, neighbourhood best
  over the same directed graph's in-neighbours; x(t_k+1) = x + v is the waypoint.
  With no clue at all (no own or heard detection) upso is zero and the particle
  would stall, so it keeps a constant-speed, slowly turning random velocity
  (the exploration any practical PSO search needs; documented in docs/benchmarks.md).
- ``moth``: independent surge / cast / spiral agents, no communication: surge
  upwind (against the measured wind) while detecting and for hold_s after the
  last detection; then cast crosswind in legs of growing amplitude (drifting
  downwind after a loss); after lost_s without a detection, an Archimedean spiral.
- ``random-walk``: a correlated random walk at constant speed that stops (holds
  its position) at its first detection above threshold: the floor.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from swarm.core import decision, dynamics
from swarm.core.methods import FollowerParams, MothParams, PSOParams, RandomWalkParams
from swarm.core.planning import CAST, IDLE, SEARCH, SURGE
from swarm.policy.base import FlownBy, Members, Observation, Plan, Published
from swarm.policy.geometry import left_of, sweep_point, unit_rows

# ------------------------------------------------------------------ random walk


@dataclass(frozen=True)
class RandomWalkState:
    heading: np.ndarray  # (N,) rad from north
    stopped: np.ndarray  # (N,) bool
    hold: np.ndarray  # (N, 2) m where it stopped, NaN before


def random_walk_initial(n: int, rng: np.random.Generator) -> RandomWalkState:
    return RandomWalkState(
        heading=rng.uniform(-math.pi, math.pi, n), stopped=np.zeros(n, dtype=bool),
        hold=np.full((n, 2), np.nan),
    )


def random_walk_step(
    state: RandomWalkState, obs: Observation, params: RandomWalkParams, rng: np.random.Generator
) -> tuple[RandomWalkState, Plan]:
    """Turn by N(0, turn_std) and walk on; stop for good at the first detection."""
    n = obs.positions.shape[0]
    turn = rng.normal(0.0, math.radians(params.turn_std_deg), n)  # drawn for all: stable stream
    stop_now = obs.detected & ~state.stopped
    stopped = state.stopped | obs.detected
    hold = np.where(stop_now[:, None], obs.positions, state.hold)
    heading = np.where(stopped, state.heading, state.heading + turn)
    ahead = obs.positions + 10.0 * np.column_stack([np.cos(heading), np.sin(heading)])
    waypoints = np.where(stopped[:, None], hold, ahead)
    cruise = np.full(n, params.speed)
    modes = np.where(stopped, IDLE, SEARCH)
    return RandomWalkState(heading, stopped, hold), Plan(waypoints, cruise, modes)


# ------------------------------------------------------------------------- moth


@dataclass(frozen=True)
class MothState:
    last_detection: np.ndarray  # (N,) s, NaN if never
    phase: np.ndarray  # (N,) IDLE (start), SURGE, CAST or SEARCH (spiral)
    cast_origin: np.ndarray  # (N, 2) m
    cast_axis: np.ndarray  # (N, 2) crosswind unit
    cast_down: np.ndarray  # (N, 2) downwind unit at the loss
    cast_leg: np.ndarray  # (N,) int
    cast_side: np.ndarray  # (N,) +1 / -1, side of the first leg
    spiral_origin: np.ndarray  # (N, 2) m
    spiral_angle: np.ndarray  # (N,) rad


def moth_initial(n: int) -> MothState:
    z2 = np.zeros((n, 2))
    return MothState(
        last_detection=np.full(n, np.nan), phase=np.full(n, IDLE), cast_origin=z2,
        cast_axis=z2, cast_down=z2, cast_leg=np.zeros(n, dtype=int), cast_side=np.ones(n),
        spiral_origin=z2, spiral_angle=np.zeros(n),
    )


def moth_step(
    state: MothState, obs: Observation, params: MothParams, rng: np.random.Generator
) -> tuple[MothState, Plan]:
    """Surge while detecting (and hold_s after), else cast, else (after lost_s) spiral.

    Upwind is minus the agent's own measured wind. An agent that has never
    detected casts from its start (that is how a moth finds a plume) and drifts
    nowhere; after a loss the cast drifts downwind by cast_drift_m per leg, back
    toward the plume an overshooting surge left behind.
    """
    t, x = obs.t, obs.positions
    n = x.shape[0]
    side_draw = rng.choice(np.array([-1.0, 1.0]), n)  # drawn for all: stable stream
    up = -unit_rows(obs.wind)
    last = np.where(obs.detected, t, state.last_detection)
    ever = ~np.isnan(last)
    since = t - np.nan_to_num(last, nan=0.0)  # never detected: the clock starts at t = 0
    surge = ever & (since <= params.hold_s)
    spiral = ~surge & (since > params.lost_s)
    cast = ~surge & ~spiral

    start_cast = cast & (state.phase != CAST)
    origin = np.where(start_cast[:, None], x, state.cast_origin)
    axis = np.where(start_cast[:, None], left_of(up), state.cast_axis)
    down = np.where(start_cast[:, None], -up, state.cast_down)
    leg = np.where(start_cast, 0, state.cast_leg)
    side = np.where(start_cast, side_draw, state.cast_side)
    shift = np.where(ever, params.cast_drift_m, 0.0)
    end = sweep_point(origin, axis, down, leg, side, params.cast_initial_m, params.cast_growth,
                       params.cast_max_m, shift)
    reached = cast & (np.linalg.norm(end - x, axis=-1) < params.reach_m)
    leg = np.where(reached, leg + 1, leg)
    end = sweep_point(origin, axis, down, leg, side, params.cast_initial_m, params.cast_growth,
                       params.cast_max_m, shift)

    start_spiral = spiral & (state.phase != SEARCH)
    s_origin = np.where(start_spiral[:, None], x, state.spiral_origin)
    angle = np.where(start_spiral, 0.0, state.spiral_angle)
    radius = params.spiral_spacing_m * angle / (2.0 * math.pi)
    step = params.speed * obs.sensing_dt / np.maximum(radius, 0.5 * params.spiral_spacing_m)
    angle = np.where(spiral, angle + step, angle)
    radius = params.spiral_spacing_m * angle / (2.0 * math.pi)
    s_point = s_origin + radius[:, None] * np.column_stack([np.cos(angle), np.sin(angle)])

    waypoints = np.where(surge[:, None], x + 10.0 * up, np.where(cast[:, None], end, s_point))
    phase = np.where(surge, SURGE, np.where(cast, CAST, SEARCH))
    new = MothState(last, phase, origin, axis, down, leg, side, s_origin, angle)
    return new, Plan(waypoints, np.full(n, params.speed), phase)


# -------------------------------------------------------------------------- PSO


@dataclass(frozen=True)
class PSOState:
    bests: decision.DecisionState  # x_l, x_g and their values (wind fields unused)
    velocity: np.ndarray  # (N, 2) m per sensing step


def pso_initial(
    n: int, params: PSOParams, sensing_dt: float, rng: np.random.Generator
) -> PSOState:
    """No bests; a random initial velocity of explore_speed (the usual random PSO start)."""
    heading = rng.uniform(-math.pi, math.pi, n)
    v = params.explore_speed * sensing_dt * np.column_stack([np.cos(heading), np.sin(heading)])
    return PSOState(bests=decision.initial_decision(n, 1), velocity=v)


def pso_step_plan(
    state: PSOState,
    obs: Observation,
    params: PSOParams,
    max_speed: float | None,
    rng: np.random.Generator,
) -> tuple[PSOState, Plan]:
    """One PSO iteration at a sensing instant; the PSO position update is the waypoint.

    Neighbours' personal bests are those they published at the previous instant
    (obs.heard). |v| is clamped to max_speed * sensing_dt (the usual
    PSO v_max), so the waypoint is reachable before the next instant.
    """
    x = obs.positions
    n = x.shape[0]
    turn = rng.normal(0.0, math.radians(params.explore_turn_std_deg), n)
    prev = state.bests
    bests = decision.update_personal_best(prev, x, obs.readings, obs.detected)
    bests = decision.update_neighbourhood_best(bests, obs.heard.best_position,
                                               obs.heard.best_value, obs.heard.mask)
    clue = ~np.isnan(bests.best_position[:, 0]) | ~np.isnan(bests.neighbourhood_best_position[:, 0])
    _, v_pso = decision.pso_step(
        x, state.velocity, bests.best_position, bests.neighbourhood_best_position,
        params.inertia, params.alpha1, params.alpha2,
    )
    heading = np.arctan2(state.velocity[:, 1], state.velocity[:, 0]) + turn
    v_explore = params.explore_speed * obs.sensing_dt * np.column_stack(
        [np.cos(heading), np.sin(heading)]
    )
    v_next = np.where(clue[:, None], v_pso, v_explore)
    if max_speed is not None:
        v_next = dynamics.limit_norm(v_next, max_speed * obs.sensing_dt)
    plan = Plan(x + v_next, np.full(n, np.inf), np.where(clue, SURGE, SEARCH))
    return PSOState(bests=bests, velocity=v_next), plan


# ------------------------------------------------------------------ policies


@dataclass(frozen=True)
class FollowerPolicy:
    """A baseline as a policy (``swarm.policy.base.Policy``), flown by the follower.

    begin(start (N, 2) m, sensing_dt s, rng) -> state; plan(state, obs, rng) ->
    (state, Plan); tell(state) -> Published. ``baseline_policy`` builds the three.
    """

    name: str
    begin: Callable[[np.ndarray, float, np.random.Generator], Any]
    plan: Callable[[Any, Observation, np.random.Generator], tuple[Any, Plan]]
    tell: Callable[[Any], Published]
    follower: FollowerParams = field(default_factory=FollowerParams)
    flown_by: FlownBy = "follower"

    def initial(self, start: np.ndarray, sensing_dt: float, rng: np.random.Generator,
                members: Members | None = None) -> Any:
        return self.begin(start, sensing_dt, rng)

    def step(self, state: Any, obs: Observation, rng: np.random.Generator) -> tuple[Any, Plan]:
        return self.plan(state, obs, rng)

    def published(self, state: Any) -> Published:
        return self.tell(state)


def _silent(state: RandomWalkState | MothState) -> Published:
    return Published.nothing(state.phase.shape[0] if isinstance(state, MothState)
                             else state.heading.shape[0])


def _pso_bests(state: PSOState) -> Published:
    b = state.bests
    return Published(b.best_position, b.best_value, b.last_detection_time,
                     b.neighbourhood_best_position, b.neighbourhood_best_value)


def baseline_policy(
    name: str,
    params: PSOParams | MothParams | RandomWalkParams,
    follower: FollowerParams,
    max_speed: float | None = None,
) -> FollowerPolicy:
    """The policy of baseline `name` ("pso", "moth", "random-walk") with its params;
    max_speed (m/s) bounds the PSO step (the scenario's gains.max_speed)."""
    if name == "random-walk" and isinstance(params, RandomWalkParams):
        return FollowerPolicy(name, lambda start, dt, rng: random_walk_initial(len(start), rng),
                              lambda st, obs, rng: random_walk_step(st, obs, params, rng),
                              _silent, follower)
    if name == "moth" and isinstance(params, MothParams):
        return FollowerPolicy(name, lambda start, dt, rng: moth_initial(len(start)),
                              lambda st, obs, rng: moth_step(st, obs, params, rng), _silent,
                              follower)
    if name == "pso" and isinstance(params, PSOParams):
        return FollowerPolicy(name, lambda start, dt, rng: pso_initial(len(start), params, dt,
                                                                       rng),
                              lambda st, obs, rng: pso_step_plan(st, obs, params, max_speed,
                                                                 rng), _pso_bests, follower)
    raise ValueError(f"method: no baseline {name!r} with {type(params).__name__}")


__all__ = [
    "FollowerPolicy",
    "MothState",
    "PSOState",
    "RandomWalkState",
    "baseline_policy",
    "moth_initial",
    "moth_step",
    "pso_initial",
    "pso_step_plan",
    "random_walk_initial",
    "random_walk_step",
]
