"""One agent's three layers, for the distributed runtime (pure: no I/O, no clock).

The agent process calls `sensing_step` at each sensing instant t_k and
`control_step` at each control tick with plain values: its position from
telemetry, its latest sensor reading, and its fresh in-neighbours' published
`AgentState`s. The same decision, planning and controller functions as the
batch simulator run here with N = 1.

Missing neighbours (stale or gone) are treated as on target: their e_j and v_j
count as zero in eps_i and in the Jacobi sweep, and they add no best position.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from swarm.core import controller, decision, dynamics, planning
from swarm.core.config import GainsConfig, Scenario
from swarm.core.graph import Graph
from swarm.net.messages import AgentState


@dataclass(frozen=True)
class AgentContext:
    """What an agent derives once from the scenario (graph row, offset, gains)."""

    agent_id: int
    neighbour_ids: tuple[int, ...]  # 1-based in-neighbours (a_ij > 0)
    weights: dict[int, float]  # a_ij by 1-based neighbour id
    h_ii: float  # d_i + b_i
    offset: np.ndarray  # (2,) m, formation offset o_i
    control_gains: GainsConfig  # "centralised" replaced by "distributed" (one agent)
    search_mean: np.ndarray  # (2,) m, phi


def agent_context(scenario: Scenario, agent_id: int) -> AgentContext:
    g = graph_of(scenario)
    i = agent_id - 1
    nbrs = tuple(j + 1 for j in g.in_neighbours(i))
    gains = scenario.gains
    if gains.inverse == "centralised":  # not available to one agent: exact distributed form
        gains = gains.model_copy(update={"inverse": "distributed"})
    return AgentContext(
        agent_id=agent_id, neighbour_ids=nbrs,
        weights={j: float(g.adjacency[i, j - 1]) for j in nbrs}, h_ii=float(g.h_diagonal[i]),
        offset=np.array(scenario.offsets()[i], float), control_gains=gains,
        search_mean=np.array(scenario.planning.search_mean, float),
    )


@dataclass(frozen=True)
class AgentMemory:
    """Everything one agent carries between ticks. Vectors (2,) m or m/s."""

    context: AgentContext
    decision: decision.DecisionState  # N = 1
    reference: np.ndarray
    mode: int
    jacobi_term: np.ndarray
    concentration: float
    last_output: controller.ControlOutput | None = None


def graph_of(scenario: Scenario) -> Graph:
    return Graph(np.array(scenario.graph.adjacency), np.array(scenario.graph.pinning))


def in_neighbour_ids(scenario: Scenario, agent_id: int) -> list[int]:
    """1-based ids of the agents whose state agent_id uses (a_ij > 0)."""
    return [j + 1 for j in graph_of(scenario).in_neighbours(agent_id - 1)]


def sensing_dt(scenario: Scenario) -> float:
    return 1.0 / scenario.rates.sensing_hz


def initial_memory(scenario: Scenario, agent_id: int, position: np.ndarray) -> AgentMemory:
    """Memory at start-up; position (2,) m is where the vehicle is."""
    ctx = agent_context(scenario, agent_id)
    offset = ctx.offset
    pos = np.asarray(position, float)
    hist = decision.history_length(scenario.planning.wind_horizon_s, sensing_dt(scenario))
    dstate = decision.initial_decision(1, hist, start_positions=(pos - offset)[None])
    reference = (np.array(scenario.reference, float) if scenario.mode == "fixed"
                 else pos - offset)
    return AgentMemory(context=ctx, decision=dstate, reference=reference, mode=planning.IDLE,
                       jacobi_term=np.zeros(2), concentration=0.0)


def _vec(v) -> np.ndarray:
    return np.full(2, np.nan) if v is None else np.asarray(v, float)


def sensing_step(
    scenario: Scenario,
    agent_id: int,
    memory: AgentMemory,
    t: float,
    position: np.ndarray,
    reading: tuple[float, bool, np.ndarray] | None,
    neighbours: dict[int, AgentState],
    rng: np.random.Generator,
) -> AgentMemory:
    """Decision + planning at t_k. reading: (concentration, detected, wind (2,)) or None.

    Without a reading (plume server silent) the reference is kept. In fixed mode
    the reference is the scenario's and nothing is decided.
    """
    if scenario.mode == "fixed" or reading is None:
        return memory
    sc, g, ctx = scenario, scenario.gains, memory.context
    centred = (np.asarray(position, float) - ctx.offset)[None]
    conc, detected, wind = reading
    ids = [j for j in ctx.neighbour_ids if j in neighbours]
    cand_pos = np.array([[_vec(neighbours[j].best_position) for j in ids]]).reshape(1, -1, 2)
    cand_val = np.array([[neighbours[j].best_value if neighbours[j].best_position is not None
                          else -np.inf for j in ids]]).reshape(1, -1)
    mask = np.ones((1, len(ids)), dtype=bool)  # ids are in-neighbours with fresh data
    heard = np.array([[np.nan if neighbours[j].last_detection_time is None
                       else neighbours[j].last_detection_time for j in ids]]).reshape(1, -1)
    dstate, psi = decision.decide(
        memory.decision, t=t, positions=centred, readings=np.array([conc]),
        detected=np.array([bool(detected)]), wind=np.asarray(wind, float)[None],
        sensing_dt=sensing_dt(sc), c1=g.c1, alpha1=g.alpha1, alpha2=g.alpha2,
        estimate_smoothing=sc.planning.estimate_smoothing, candidate_positions=cand_pos,
        candidate_values=cand_val, candidate_mask=mask, heard_detection_times=heard,
    )
    since = t - np.nan_to_num(dstate.last_detection_time, nan=0.0)
    target, modes = planning.plan(
        centred, psi, np.array([bool(detected)]), since, sc.planning.delta0_s,
        sc.planning.search_sigma, ctx.search_mean, rng,
    )
    return replace(memory, decision=dstate, reference=target[0], mode=int(modes[0]),
                   concentration=float(conc))


def tracking_error(scenario: Scenario, agent_id: int, memory: AgentMemory,
                   position: np.ndarray) -> np.ndarray:
    return np.asarray(position, float) - memory.reference - memory.context.offset


def control_step(
    scenario: Scenario,
    agent_id: int,
    memory: AgentMemory,
    t: float,
    position: np.ndarray,
    neighbours: dict[int, AgentState],
) -> tuple[AgentMemory, controller.ControlOutput]:
    """Sliding-mode command (local or distributed form) from fresh neighbour states."""
    ctx = memory.context
    ids = [j for j in ctx.neighbour_ids if j in neighbours]
    weights = np.array([ctx.weights[j] for j in ids], float)
    n_err = np.array([neighbours[j].tracking_error for j in ids], float).reshape(-1, 2)
    n_jac = np.array([neighbours[j].jacobi_term for j in ids], float).reshape(-1, 2)
    pos = np.asarray(position, float)
    out = controller.agent_control(
        ctx.control_gains, ctx.h_ii, tracking_error(scenario, agent_id, memory, pos), weights,
        n_err, n_jac, dynamics.controller_drift(scenario.dynamics, pos[None], t)[0],
    )
    return replace(memory, jacobi_term=out.jacobi_term[0], last_output=out), out


def state_message(
    scenario: Scenario, agent_id: int, memory: AgentMemory, seq: int, t: float,
    position: np.ndarray, mode_override: str | None = None,
) -> AgentState:
    """The AgentState this agent publishes after a control tick."""
    out = memory.last_output
    d = memory.decision
    best = d.best_position[0]
    has_best = np.isfinite(d.best_value[0])
    nbest = d.neighbourhood_best_position[0]
    has_nbest = np.isfinite(d.neighbourhood_best_value[0])
    ldt = d.last_detection_time[0]
    zero = [0.0, 0.0]
    return AgentState(
        sender=agent_id, seq=seq, stamp=t, agent_id=agent_id,
        position=np.asarray(position, float).tolist(),
        velocity=out.u[0].tolist() if out is not None else zero,
        reference=memory.reference.tolist(),
        tracking_error=tracking_error(scenario, agent_id, memory, position).tolist(),
        jacobi_term=memory.jacobi_term.tolist(),
        best_position=best.tolist() if has_best else None,
        best_value=float(d.best_value[0]) if has_best else 0.0,
        neighbourhood_best_position=nbest.tolist() if has_nbest else None,
        neighbourhood_best_value=float(d.neighbourhood_best_value[0]) if has_nbest else 0.0,
        last_detection_time=None if np.isnan(ldt) else float(ldt),
        mode=mode_override or planning.MODE_NAMES[memory.mode],
        concentration=max(0.0, memory.concentration),
        eps=out.eps[0].tolist() if out is not None else zero,
        s=out.s[0].tolist() if out is not None else zero,
    )


__all__ = [
    "AgentContext",
    "AgentMemory",
    "agent_context",
    "control_step",
    "graph_of",
    "in_neighbour_ids",
    "initial_memory",
    "sensing_dt",
    "sensing_step",
    "state_message",
    "tracking_error",
]
