"""Baseline odor-search strategies, flown like the paper's method (a pure core module).

Every baseline runs on the same vehicle dynamics (``dynamics.step``), the same
sensors (``plume.sense``), the same wind and filament plume, with the batch
simulator's timing (``simulator.simulate``): plume warm-up, then per physics
step the plume (every plume.dt), sensing and decision (every 1 / sensing_hz),
control (every 1 / control_hz), recording, physics. Random streams are spawned
exactly as the simulator spawns them (wind, plume, sensor, planning), so for one
scenario every method meets the same wind, the same filaments and the same
sensor noise draws; only the planning stream belongs to the method.

Each strategy is a pure step ``(state, observation, params, rng) -> (state, plan)``
at each sensing instant. A plan is a waypoint per agent and a cruise speed; a
shared waypoint follower (``follow``) turns it into a velocity command at each
control tick:

    u_i = limit(limit(k (w_i - x_i), cruise_i) - f_hat(x_i, t), max_speed)

k the follower gain (1/s), f_hat the controller's drift model (the paper's
controller cancels the same f, so all methods face the same unmodelled
disturbance 0.3 sin(pi^2 t^2)), max_speed = gains.max_speed as in the paper.

Strategies (names as in the benchmark):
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
- ``paper-consensus+`` (``paper_plus``): the paper's hierarchy (decision.decide,
  planning.plan, controller.swarm_control, all unchanged, flown by the
  sliding-mode controller, not the follower) with three changes around them:
  a crosswind sweep while clueless, a surge reference further upwind, and the
  better of x_l and x_g as the PSO centre; see ``PaperPlusParams``.

No I/O, no clock: randomness only from the scenario's seed.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from swarm import controller, decision, dynamics, planning, plume
from swarm.config import Scenario
from swarm.graph import Graph
from swarm.planning import CAST, IDLE, SEARCH, SURGE

# The simulator's own rate-to-steps rounding, so "the same timing" is literally the same.
from swarm.simulator import (
    RunResult,
    SeriesRecorder,
    random_streams,
    step_environment,
    timing_of,
)


class _Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)


class FollowerParams(_Frozen):
    """The shared saturated proportional waypoint follower."""

    gain: float = Field(4.0, gt=0.0, description="1/s, k in k (w - x); 63 % of a 0.25 s step")


class PSOParams(_Frozen):
    """Plain PSO (paper eq. vpso/xpso/upso). Velocities are metres per sensing step."""

    inertia: float = Field(0.7, ge=0.0, lt=1.0, description="omega in vpso")
    alpha1: float = Field(0.25, gt=0.0, description="pull to the personal best (Table 1)")
    alpha2: float = Field(0.25, gt=0.0, description="pull to the neighbourhood best (Table 1)")
    explore_speed: float = Field(2.0, gt=0.0, description="m/s of a particle with no clue")
    explore_turn_std_deg: float = Field(
        15.0, ge=0.0, description="heading change per sensing step with no clue"
    )


class MothParams(_Frozen):
    """Independent moth-style agents (surge / cast / spiral)."""

    speed: float = Field(3.0, gt=0.0, description="m/s, cruise in every phase")
    hold_s: float = Field(1.0, ge=0.0, description="keep surging this long after a detection")
    cast_initial_m: float = Field(2.0, gt=0.0, description="first cast leg's half-width")
    cast_growth: float = Field(1.5, ge=1.0, description="half-width ratio of successive legs")
    cast_max_m: float = Field(30.0, gt=0.0, description="largest half-width")
    cast_drift_m: float = Field(1.0, ge=0.0, description="downwind shift per leg after a loss")
    lost_s: float = Field(40.0, gt=0.0, description="no detection this long -> spiral")
    spiral_spacing_m: float = Field(4.0, gt=0.0, description="distance between spiral turns")
    reach_m: float = Field(0.75, gt=0.0, description="a cast leg ends this close to its end")


class RandomWalkParams(_Frozen):
    speed: float = Field(2.0, gt=0.0, description="m/s")
    turn_std_deg: float = Field(20.0, ge=0.0, description="heading change std per sensing step")


class PaperPlusParams(_Frozen):
    """The paper's hierarchy with three planning / decision fixes (see ``paper_plus_step``).

    Each fixes a failure measured on the benchmark (docs/benchmarks.md):
    1. clueless_sweep: the paper's search target x_s + F re-draws F about the
       same x_s at every sensing instant, and while nobody has detected anything
       x_s is the start (eq. xl starts there): the swarm jitters at full speed
       within ~sigma of its starts and never finds a plume it does not start in.
       Here an agent that knows of no detection yet sweeps crosswind (across its
       measured wind) in legs of growing half-width, advancing upwind each leg.
    2. surge_upwind_m: surging to psi makes little upwind progress, because q_i
       (5 s horizon) sits a few metres upwind of the detection and c1 halves
       that. The surge reference is moved this far further upwind (a longer
       horizon instead overshoots near the source: false convergence).
    3. centre = "better": p_i = (alpha1 x_l + alpha2 x_g) / (alpha1 + alpha2)
       keeps an agent half-way between its own poor best and the neighbour's
       good one; here p_i is whichever of x_l, x_g has the higher reading.
    Everything else (decision.decide, planning.plan, controller.swarm_control,
    the gains, delta_0, the timing) is the paper's, unchanged.
    """

    sweep_initial_m: float = Field(4.0, gt=0.0, description="first half-width")
    sweep_growth: float = Field(1.5, ge=1.0)
    sweep_max_m: float = Field(40.0, gt=0.0)
    sweep_upwind_m: float = Field(
        2.0, ge=0.0, description="upwind advance per leg (moves the sweep toward the source)"
    )
    reach_m: float = Field(0.75, gt=0.0)
    clueless_sweep: bool = Field(True, description="sweep crosswind until a clue is known")
    surge_upwind_m: float = Field(
        3.0, ge=0.0, description="surge reference this far upwind of psi (0: paper's psi)"
    )
    cast_from: Literal["position", "reference"] = Field(
        "position", description="cast midpoint between x_s and the measured position "
        "(paper) or the previous reference (tried: no measurable effect)"
    )
    centre: Literal["paper", "better"] = Field(
        "better", description="p_i: the paper's alpha-weighted mean of x_l and x_g, or the "
        "better (higher-valued) of the two"
    )


class BaselineParams(_Frozen):
    follower: FollowerParams = FollowerParams()
    pso: PSOParams = PSOParams()
    moth: MothParams = MothParams()
    random_walk: RandomWalkParams = RandomWalkParams()
    paper_plus: PaperPlusParams = PaperPlusParams()


@dataclass(frozen=True)
class Observation:
    """What the agents have at a sensing instant. N agents.

    positions (N, 2) m; readings (N,) mass/m^3; detected (N,) bool; wind (N, 2)
    m/s measured (the direction the air moves toward); sensing_dt s;
    neighbour_mask (N, N) bool, True where a_ij > 0.
    """

    t: float
    positions: np.ndarray
    readings: np.ndarray
    detected: np.ndarray
    wind: np.ndarray
    sensing_dt: float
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


def _unit(v: np.ndarray, fallback: np.ndarray | None = None) -> np.ndarray:
    """Rows of v (N, 2) scaled to unit length; near-zero rows take fallback (default north)."""
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    fb = np.array([1.0, 0.0]) if fallback is None else fallback
    return np.where(n > 1e-9, v / np.maximum(n, 1e-300), fb)


def _left(u: np.ndarray) -> np.ndarray:
    """Rows of u (N, 2) rotated by +90 degrees in the (north, east) plane."""
    return np.column_stack([-u[:, 1], u[:, 0]])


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


def _sweep_point(origin, axis, along, leg, side, initial, growth, max_half, shift):
    """End of cast leg `leg` (N,): origin + (+-) half-width * axis + shift * leg * along."""
    half = np.minimum(initial * growth ** leg.astype(float), max_half)
    sign = side * np.where(leg % 2 == 0, 1.0, -1.0)
    return origin + (sign * half)[:, None] * axis + (shift * leg)[:, None] * along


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
    up = -_unit(obs.wind)
    last = np.where(obs.detected, t, state.last_detection)
    ever = ~np.isnan(last)
    since = t - np.nan_to_num(last, nan=0.0)  # never detected: the clock starts at t = 0
    surge = ever & (since <= params.hold_s)
    spiral = ~surge & (since > params.lost_s)
    cast = ~surge & ~spiral

    start_cast = cast & (state.phase != CAST)
    origin = np.where(start_cast[:, None], x, state.cast_origin)
    axis = np.where(start_cast[:, None], _left(up), state.cast_axis)
    down = np.where(start_cast[:, None], -up, state.cast_down)
    leg = np.where(start_cast, 0, state.cast_leg)
    side = np.where(start_cast, side_draw, state.cast_side)
    shift = np.where(ever, params.cast_drift_m, 0.0)
    end = _sweep_point(origin, axis, down, leg, side, params.cast_initial_m, params.cast_growth,
                       params.cast_max_m, shift)
    reached = cast & (np.linalg.norm(end - x, axis=-1) < params.reach_m)
    leg = np.where(reached, leg + 1, leg)
    end = _sweep_point(origin, axis, down, leg, side, params.cast_initial_m, params.cast_growth,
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
    (as in the simulator). |v| is clamped to max_speed * sensing_dt (the usual
    PSO v_max), so the waypoint is reachable before the next instant.
    """
    x = obs.positions
    n = x.shape[0]
    turn = rng.normal(0.0, math.radians(params.explore_turn_std_deg), n)
    prev = state.bests
    cand_pos = np.broadcast_to(prev.best_position[None, :, :], (n, n, 2))
    cand_val = np.broadcast_to(prev.best_value[None, :], (n, n))
    bests = decision.update_personal_best(prev, x, obs.readings, obs.detected)
    bests = decision.update_neighbourhood_best(bests, cand_pos, cand_val, obs.neighbour_mask)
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


# ------------------------------------------------------------ paper-consensus+


@dataclass(frozen=True)
class PaperPlusState:
    decision: decision.DecisionState
    start: np.ndarray  # (N, 2) m, formation frame
    sweep_axis: np.ndarray  # (N, 2) crosswind unit, NaN until the first sweep
    sweep_up: np.ndarray  # (N, 2) upwind unit
    sweep_leg: np.ndarray  # (N,) int
    sweep_side: np.ndarray  # (N,) +1 / -1
    reference: np.ndarray  # (N, 2) m, the last reference (formation frame)


def paper_plus_initial(n: int, start: np.ndarray, history_len: int) -> PaperPlusState:
    """Paper's initial decision memory; first sweep legs alternate sides by agent index.

    (No random draw here: the planning stream stays exactly the simulator's.)
    """
    return PaperPlusState(
        decision=decision.initial_decision(n, history_len, start_positions=start),
        start=np.array(start, dtype=float), sweep_axis=np.full((n, 2), np.nan),
        sweep_up=np.full((n, 2), np.nan), sweep_leg=np.zeros(n, dtype=int),
        sweep_side=np.where(np.arange(n) % 2 == 0, 1.0, -1.0),
        reference=np.array(start, dtype=float),
    )


def paper_plus_step(
    state: PaperPlusState,
    obs: Observation,
    sc: Scenario,
    params: PaperPlusParams,
    rng: np.random.Generator,
) -> tuple[PaperPlusState, np.ndarray, np.ndarray]:
    """One sensing instant of paper-consensus+ for N agents (PaperPlusParams).

    decision.decide as the simulator calls it (neighbours' state from the
    previous instant); with centre = "better", psi is rebuilt from the better
    of x_l, x_g; planning.plan as the simulator calls it; then surge references
    move surge_upwind_m upwind (minus the measured wind), and agents that know
    of no detection (own or heard: decision.last_detection_time is NaN) get a
    crosswind-sweep reference instead (mode CAST). obs.positions are in the
    formation frame (x - o). Returns (state, references (N, 2), modes (N,)).
    """
    x, n = obs.positions, obs.positions.shape[0]
    gains = sc.gains
    prev = state.decision
    cand_pos = np.broadcast_to(prev.best_position[None, :, :], (n, n, 2))
    cand_val = np.broadcast_to(prev.best_value[None, :], (n, n))
    heard_t = np.broadcast_to(prev.last_detection_time[None, :], (n, n))
    dstate, psi = decision.decide(
        prev, t=obs.t, positions=x, readings=obs.readings, detected=obs.detected, wind=obs.wind,
        sensing_dt=obs.sensing_dt, c1=gains.c1, alpha1=gains.alpha1, alpha2=gains.alpha2,
        estimate_smoothing=sc.planning.estimate_smoothing, candidate_positions=cand_pos,
        candidate_values=cand_val, candidate_mask=obs.neighbour_mask,
        heard_detection_times=heard_t,
    )
    if params.centre == "better":
        xl, xg = dstate.best_position, dstate.neighbourhood_best_position
        own = (dstate.best_value >= dstate.neighbourhood_best_value) | np.isnan(xg[:, 0])
        p = np.where(own[:, None], xl, xg)
        psi = decision.predicted_source(p, dstate.source_estimate, gains.c1)
    since = obs.t - np.nan_to_num(dstate.last_detection_time, nan=0.0)
    reference, modes = planning.plan(
        x, psi, obs.detected, since, sc.planning.delta0_s, sc.planning.search_sigma,
        np.array(sc.planning.search_mean), rng,
    )
    if params.cast_from == "reference":
        x_s = np.where(np.isnan(psi), x, psi)
        reference = np.where((modes == CAST)[:, None], (state.reference + x_s) / 2, reference)
    clueless = np.isnan(dstate.last_detection_time)
    first = clueless & np.isnan(state.sweep_axis[:, 0])
    up = -_unit(obs.wind)
    axis = np.where(first[:, None], _left(up), state.sweep_axis)
    up_s = np.where(first[:, None], up, state.sweep_up)
    leg = state.sweep_leg
    end = _sweep_point(state.start, axis, up_s, leg, state.sweep_side, params.sweep_initial_m,
                       params.sweep_growth, params.sweep_max_m, params.sweep_upwind_m)
    reached = clueless & (np.linalg.norm(end - x, axis=-1) < params.reach_m)
    leg = np.where(reached, leg + 1, leg)
    end = _sweep_point(state.start, axis, up_s, leg, state.sweep_side, params.sweep_initial_m,
                       params.sweep_growth, params.sweep_max_m, params.sweep_upwind_m)
    # The reference is the leg's fixed end point, never a carrot moving with the
    # agent: the consensus error eps = H (x - ref) couples an agent to its
    # in-neighbours' tracking errors, and a carrot's error never shrinks, so a
    # follower would be driven at a constant velocity forever.
    if params.surge_upwind_m > 0.0:
        surging = (modes == SURGE)[:, None]
        reference = np.where(surging, reference + params.surge_upwind_m * up, reference)
    if params.clueless_sweep:
        reference = np.where(clueless[:, None], end, reference)
        modes = np.where(clueless, CAST, modes)
    new = replace(state, decision=dstate, sweep_axis=axis, sweep_up=up_s, sweep_leg=leg,
                  reference=reference)
    return new, reference, modes


# ------------------------------------------------------------------ the loop


METHODS = ("pso", "moth", "random-walk", "paper-consensus+")


def simulate_baseline(
    scenario: Scenario,
    method: str,
    params: BaselineParams | None = None,
    record: bool = True,
    progress: Callable[[float, float], None] | None = None,
) -> RunResult:
    """Run one baseline (a name in METHODS) on a plume scenario; returns a RunResult.

    The scenario's graph, starts, formation offsets (paper-consensus+ only; the
    other baselines gather on the source), gains.max_speed, dynamics, wind,
    plume, sensor, rates, duration and seed are used as the simulator uses them.
    """
    if method not in METHODS:
        raise ValueError(f"method: unknown baseline {method!r} (known: {', '.join(METHODS)})")
    if scenario.mode != "plume":
        raise ValueError(f"mode: baselines need a plume scenario, got {scenario.mode!r}")
    p = params or BaselineParams()
    sc = scenario
    g = Graph(np.array(sc.graph.adjacency), np.array(sc.graph.pinning))
    g.require_leader_reaches_all()
    n = g.n
    gains, dyn = sc.gains, sc.dynamics
    tm = timing_of(sc)
    dt, steps, sensing_dt, plume_dt = tm.dt, tm.steps, tm.sensing_dt, tm.plume_dt
    ctrl_every, sense_every, plume_every = tm.ctrl_every, tm.sense_every, tm.plume_every
    wind_rng, plume_rng, sensor_rng, plan_rng = random_streams(sc.seed)

    x = np.array(sc.initial_positions, dtype=float)
    paper_like = method == "paper-consensus+"
    offsets = np.array(sc.offsets(), dtype=float) if paper_like else np.zeros((n, 2))
    v = np.zeros((n, 2))
    u = np.zeros((n, 2))
    jacobi = np.zeros((n, 2))
    inverse = controller.CentralisedInverse(g) if gains.inverse == "centralised" else None
    eps = s_val = np.zeros((n, 2))
    waypoints = x.copy()
    cruise = np.full(n, np.inf)
    source = np.array(sc.plume.source, float)

    state: Any
    if method == "random-walk":
        state = random_walk_initial(n, plan_rng)
    elif method == "moth":
        state = moth_initial(n)
    elif method == "pso":
        state = pso_initial(n, p.pso, sensing_dt, plan_rng)
    else:
        hist = decision.history_length(sc.planning.wind_horizon_s, sensing_dt)
        state = paper_plus_initial(n, x - offsets, hist)

    wind_state = plume.initial_wind(sc.wind)
    plume_state = plume.initial_plume(sc.plume)
    for _ in range(int(round(sc.plume.warmup_s / plume_dt))):
        wind_state, plume_state = step_environment(
            wind_state, plume_state, sc, plume_dt, wind_rng, plume_rng)
    mask = g.adjacency > 0
    reading = np.zeros(n)
    modes = np.zeros(n, dtype=int)

    rec = SeriesRecorder(tm, n, record)
    report_every = max(1, steps // 50)

    for k in range(steps + 1):
        t = k * dt
        if k % plume_every == 0:
            wind_state, plume_state = step_environment(
                wind_state, plume_state, sc, plume_dt, wind_rng, plume_rng)
        if k % sense_every == 0:
            true_c = plume.concentration(plume_state, sc.plume, x)
            true_w = plume.wind_at(wind_state, sc.wind, x)
            reading, detected, wind_meas = plume.sense(true_c, true_w, sc.sensor, sensor_rng)
            obs = Observation(t, x - offsets, reading, detected, wind_meas, sensing_dt, mask)
            if method == "random-walk":
                state, plan = random_walk_step(state, obs, p.random_walk, plan_rng)
            elif method == "moth":
                state, plan = moth_step(state, obs, p.moth, plan_rng)
            elif method == "pso":
                state, plan = pso_step_plan(state, obs, p.pso, gains.max_speed, plan_rng)
            else:
                state, waypoints, modes = paper_plus_step(state, obs, sc, p.paper_plus, plan_rng)
            if not paper_like:
                waypoints, cruise, modes = plan.waypoints, plan.cruise, plan.modes
        if k % ctrl_every == 0:
            f_hat = dynamics.controller_drift(dyn, x, t)
            if paper_like:
                out = controller.swarm_control(
                    g, gains, x, waypoints, offsets, f_hat, previous_jacobi=jacobi,
                    inverse=inverse,
                )
                u, jacobi, eps, s_val = out.u, out.jacobi_term, out.eps, out.s
            else:
                u = follow(p.follower, x, waypoints, cruise, f_hat, gains.max_speed)
                eps = x - waypoints
        rec.maybe_add(k, t, x, waypoints, eps, s_val, u, reading, modes)
        if progress is not None and k % report_every == 0:
            progress(t, sc.duration_s)
        if k < steps:
            x, v = dynamics.step(dyn, x, v, u, t, dt)

    return rec.result(
        scenario=sc, source=source, offsets=offsets,
        final_filaments=plume_state.positions[plume_state.active, :2],
        wind_direction=float(wind_state.direction),
    )


__all__ = [
    "METHODS",
    "BaselineParams",
    "FollowerParams",
    "MothParams",
    "MothState",
    "Observation",
    "PSOParams",
    "PSOState",
    "PaperPlusParams",
    "PaperPlusState",
    "Plan",
    "RandomWalkParams",
    "RandomWalkState",
    "follow",
    "moth_initial",
    "moth_step",
    "paper_plus_initial",
    "paper_plus_step",
    "pso_initial",
    "pso_step_plan",
    "random_walk_initial",
    "random_walk_step",
    "simulate_baseline",
]
