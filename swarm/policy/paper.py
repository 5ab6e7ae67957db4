"""The paper's hierarchy as a policy, and the variant paper-consensus+ (pure).

``PaperPolicy`` is the paper exactly: group decision (``decision.decide``:
x_l, x_g over the in-neighbours, q_i from the wind history, psi_i, eq:xpp) and
path planning (``planning.plan``: surge / cast / search with delta_0) at each
sensing instant, flown by the sliding-mode controller (``flown_by =
"sliding-mode"``). Neighbours' decision state is what they published at the
previous sensing instant, as in the distributed runtime.

``PaperPlusPolicy`` is the same hierarchy with three planning / decision fixes
around it (``PaperPlusParams``), each for a failure measured on the benchmark.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from swarm.core import decision, planning
from swarm.core.config import Scenario
from swarm.core.methods import FollowerParams, PaperPlusParams
from swarm.core.planning import CAST, SEARCH, SURGE
from swarm.policy.base import FlownBy, Members, Observation, Plan, Published
from swarm.policy.geometry import left_of, sweep_point, unit_rows


def paper_decide(
    prev: decision.DecisionState, obs: Observation, sc: Scenario
) -> tuple[decision.DecisionState, np.ndarray]:
    """decision.decide with the Table 1 gains; in-neighbours' bests and detection times
    are their state from the previous instant. Returns (state, psi (N, 2) m)."""
    gains, heard = sc.gains, obs.heard
    # A reading is taken where the vehicle is, x_i = (x_i - o_i) + o_i: the clues (x_l, x_g,
    # the back-propagated q_i) and so psi_i are source positions in the field. psi_i is then
    # the formation centre's reference, and agent i flies to psi_i + o_i (e_i = x - psi - o).
    return decision.decide(
        prev, t=obs.t, positions=obs.positions + obs.offsets, readings=obs.readings,
        detected=obs.detected, wind=obs.wind, sensing_dt=obs.sensing_dt, c1=gains.c1,
        alpha1=gains.alpha1, alpha2=gains.alpha2,
        estimate_smoothing=sc.planning.estimate_smoothing,
        candidate_positions=heard.best_position, candidate_values=heard.best_value,
        candidate_mask=heard.mask, heard_detection_times=heard.last_detection_time,
    )


def paper_plan(
    dstate: decision.DecisionState, psi: np.ndarray, obs: Observation, sc: Scenario,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray]:
    """planning.plan (surge / cast / search) toward psi; the no-detection clock runs
    from the last own or heard detection. Returns (references (N, 2) m, modes (N,))."""
    since = obs.t - np.nan_to_num(dstate.last_detection_time, nan=0.0)
    return planning.plan(
        obs.positions, psi, obs.detected, since, sc.planning.delta0_s, sc.planning.search_sigma,
        np.array(sc.planning.search_mean), rng,
    )


def paper_initial(sc: Scenario, start: np.ndarray, sensing_dt: float,
                  members: Members) -> decision.DecisionState:
    """The paper's decision memory at t = 0: x_l at the vehicle's start (start + o_i)."""
    hist = decision.history_length(sc.planning.wind_horizon_s, sensing_dt)
    return decision.initial_decision(start.shape[0], hist,
                                     start_positions=start + members.offsets)


def decision_published(d: decision.DecisionState) -> Published:
    """What the paper's agents publish: x_l, g(x_l), the last detection time known."""
    return Published(d.best_position, d.best_value, d.last_detection_time,
                     d.neighbourhood_best_position, d.neighbourhood_best_value)


@dataclass(frozen=True)
class PaperPolicy:
    """The paper's hierarchy, exactly (decision, planning), for scenario sc."""

    scenario: Scenario
    name: str = "paper-consensus"
    flown_by: FlownBy = "sliding-mode"
    follower: FollowerParams = field(default_factory=FollowerParams)

    def initial(self, start, sensing_dt, rng, members: Members) -> decision.DecisionState:
        return paper_initial(self.scenario, start, sensing_dt, members)

    def step(self, state, obs, rng) -> tuple[decision.DecisionState, Plan]:
        dstate, psi = paper_decide(state, obs, self.scenario)
        reference, modes = paper_plan(dstate, psi, obs, self.scenario, rng)
        return dstate, Plan(reference, np.full(reference.shape[0], np.inf), modes)

    def published(self, state: decision.DecisionState) -> Published:
        return decision_published(state)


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
    lost_origin: np.ndarray | None = None  # (N, 2) m, psi when a lost sweep began; NaN: none
    lost_axis: np.ndarray | None = None  # (N, 2) crosswind unit of that sweep
    lost_up: np.ndarray | None = None  # (N, 2) upwind unit of that sweep
    lost_leg: np.ndarray | None = None  # (N,) int


def paper_plus_initial(n: int, start: np.ndarray, history_len: int,
                       agent_index: np.ndarray | None = None) -> PaperPlusState:
    """Paper's initial decision memory; first sweep legs alternate sides by agent index
    (agent_index (N,) 0-based, default 0..N-1).

    (No random draw here: the planning stream stays exactly the simulator's.)
    """
    return PaperPlusState(
        decision=decision.initial_decision(n, history_len, start_positions=start),
        start=np.array(start, dtype=float), sweep_axis=np.full((n, 2), np.nan),
        sweep_up=np.full((n, 2), np.nan), sweep_leg=np.zeros(n, dtype=int),
        sweep_side=np.where((np.arange(n) if agent_index is None else agent_index) % 2 == 0,
                            1.0, -1.0),
        reference=np.array(start, dtype=float),
        lost_origin=np.full((n, 2), np.nan), lost_axis=np.full((n, 2), np.nan),
        lost_up=np.full((n, 2), np.nan), lost_leg=np.zeros(n, dtype=int),
    )


def paper_plus_step(
    state: PaperPlusState,
    obs: Observation,
    sc: Scenario,
    params: PaperPlusParams,
    rng: np.random.Generator,
) -> tuple[PaperPlusState, np.ndarray, np.ndarray]:
    """One sensing instant of paper-consensus+ for N agents (PaperPlusParams).

    paper_decide (neighbours' state from the previous instant); with centre =
    "better", psi is rebuilt from the better of x_l, x_g; paper_plan; then surge
    references move surge_upwind_m upwind (minus the measured wind), and agents that know
    of no detection (own or heard: decision.last_detection_time is NaN) get a
    crosswind-sweep reference instead (mode CAST). obs.positions are in the
    formation frame (x - o). Returns (state, references (N, 2), modes (N,)).
    """
    x = obs.positions
    prev = state.decision
    if params.best_memory_s is not None:
        keep = math.exp(-obs.sensing_dt / params.best_memory_s)
        prev = replace(prev, best_value=prev.best_value * keep,
                       neighbourhood_best_value=prev.neighbourhood_best_value * keep)
    dstate, psi = paper_decide(prev, obs, sc)
    if params.centre == "better":
        xl, xg = dstate.best_position, dstate.neighbourhood_best_position
        own = (dstate.best_value >= dstate.neighbourhood_best_value) | np.isnan(xg[:, 0])
        p = np.where(own[:, None], xl, xg)
        psi = decision.predicted_source(p, dstate.source_estimate, sc.gains.c1)
    reference, modes = paper_plan(dstate, psi, obs, sc, rng)
    if params.cast_from == "reference":
        x_s = np.where(np.isnan(psi), x, psi)
        reference = np.where((modes == CAST)[:, None], (state.reference + x_s) / 2, reference)
    clueless = np.isnan(dstate.last_detection_time)
    first = clueless & np.isnan(state.sweep_axis[:, 0])
    up = -unit_rows(obs.wind)
    axis = np.where(first[:, None], left_of(up), state.sweep_axis)
    up_s = np.where(first[:, None], up, state.sweep_up)
    leg, end = _sweep_leg(state.start, axis, up_s, state.sweep_leg, state.sweep_side, x,
                          clueless, params)
    # The reference is the leg's fixed end point, never a carrot moving with the
    # agent: the consensus error eps = H (x - ref) couples an agent to its
    # in-neighbours' tracking errors, and a carrot's error never shrinks, so a
    # follower would be driven at a constant velocity forever.
    if params.surge_upwind_m > 0.0:
        surging = (modes == SURGE)[:, None]
        reference = np.where(surging, reference + params.surge_upwind_m * up, reference)
    if params.clue_search_scale != 1.0:
        x_s = np.where(np.isnan(psi), x, psi)
        searching = ((modes == SEARCH) & ~np.isnan(psi[:, 0]))[:, None]
        reference = np.where(searching, x_s + params.clue_search_scale * (reference - x_s),
                             reference)
    lost_state = {}
    if params.lost_sweep:
        lost_state, reference, modes = _lost_sweep(state, dstate, psi, obs, up, params,
                                                   reference, modes)
    if params.clueless_sweep:
        reference = np.where(clueless[:, None], end, reference)
        modes = np.where(clueless, CAST, modes)
    new = replace(state, decision=dstate, sweep_axis=axis, sweep_up=up_s, sweep_leg=leg,
                  reference=reference, **lost_state)
    return new, reference, modes


def _sweep_leg(origin, axis, up, leg, side, x, active, params: PaperPlusParams):
    """The sweep's current leg (N,) and its end (N, 2): an active agent within reach_m
    of its leg's end turns onto the next leg."""
    end = sweep_point(origin, axis, up, leg, side, params.sweep_initial_m,
                      params.sweep_growth, params.sweep_max_m, params.sweep_upwind_m)
    reached = active & (np.linalg.norm(end - x, axis=-1) < params.reach_m)
    leg = np.where(reached, leg + 1, leg)
    end = sweep_point(origin, axis, up, leg, side, params.sweep_initial_m,
                      params.sweep_growth, params.sweep_max_m, params.sweep_upwind_m)
    return leg, end


def _lost_sweep(state: PaperPlusState, dstate: decision.DecisionState, psi: np.ndarray,
                obs: Observation, up: np.ndarray, params: PaperPlusParams,
                reference: np.ndarray, modes: np.ndarray) -> tuple[dict, np.ndarray, np.ndarray]:
    """PaperPlusParams.lost_sweep: agents with psi but no detection known for lost_after_s
    cast crosswind about psi (origin, axis and upwind frozen when the sweep begins, until
    a detection is known again). Returns the new lost_*
    fields, the references (N, 2) and the modes (N,)."""
    x = obs.positions
    since = obs.t - dstate.last_detection_time  # NaN without a clue
    lost = (since > params.lost_after_s) & ~np.isnan(psi[:, 0])
    origin, axis_l, up_l, leg = state.lost_origin, state.lost_axis, state.lost_up, state.lost_leg
    # Frozen until a new detection is known: psi of an agent whose own and heard bests
    # are sub-threshold readings moves with it, and a sweep re-anchored on it would be a
    # carrot (see the fixed leg ends in paper_plus_step).
    begin = lost & np.isnan(origin[:, 0])
    origin = np.where(begin[:, None], psi, np.where(lost[:, None], origin, np.nan))
    axis_l = np.where(begin[:, None], left_of(up), axis_l)
    up_l = np.where(begin[:, None], up, up_l)
    leg = np.where(lost & ~begin, leg, 0)
    leg, end = _sweep_leg(origin, axis_l, up_l, leg, state.sweep_side, x, lost, params)
    reference = np.where(lost[:, None], end, reference)
    modes = np.where(lost, CAST, modes)
    return ({"lost_origin": origin, "lost_axis": axis_l, "lost_up": up_l, "lost_leg": leg},
            reference, modes)


@dataclass(frozen=True)
class PaperPlusPolicy:
    """paper-consensus+ for scenario sc (see PaperPlusParams)."""

    scenario: Scenario
    params: PaperPlusParams = field(default_factory=lambda: PaperPlusParams())
    name: str = "paper-consensus+"
    flown_by: FlownBy = "sliding-mode"
    follower: FollowerParams = field(default_factory=FollowerParams)

    @property
    def hears_both_ways(self) -> bool:
        """The decision layer hears out-neighbours too (PaperPlusParams.share_both_ways)."""
        return self.params.share_both_ways

    def initial(self, start, sensing_dt, rng, members: Members) -> PaperPlusState:
        hist = decision.history_length(self.scenario.planning.wind_horizon_s, sensing_dt)
        state = paper_plus_initial(start.shape[0], start, hist, members.index)
        # The decision memory is the paper's (x_l at the vehicle, not the formation frame).
        return replace(state, decision=paper_initial(self.scenario, start, sensing_dt, members))

    def step(self, state, obs, rng) -> tuple[PaperPlusState, Plan]:
        state, reference, modes = paper_plus_step(state, obs, self.scenario, self.params, rng)
        return state, Plan(reference, np.full(reference.shape[0], np.inf), modes)

    def published(self, state: PaperPlusState) -> Published:
        """The paper's (x_l, g(x_l)), or with relay_best the better of x_l and x_g."""
        out = decision_published(state.decision)
        return relayed_best(out) if self.params.relay_best else out


def relayed_best(p: Published) -> Published:
    """p with best_position / best_value (N, 2) / (N,) the better of x_l and x_g per agent
    (x_g where it is known and its value is higher; ties keep x_l)."""
    xg, vg = p.neighbourhood_best_position, p.neighbourhood_best_value
    if xg is None or vg is None:
        return p
    take = ~np.isnan(xg[:, 0]) & (vg > p.best_value)
    return replace(p, best_position=np.where(take[:, None], xg, p.best_position),
                   best_value=np.where(take, vg, p.best_value))


__all__ = [
    "PaperPlusPolicy",
    "PaperPlusState",
    "PaperPolicy",
    "decision_published",
    "paper_decide",
    "paper_initial",
    "paper_plan",
    "paper_plus_initial",
    "paper_plus_step",
    "relayed_best",
]
