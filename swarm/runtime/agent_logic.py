"""One agent's three layers, for the distributed runtime (pure: no I/O, no clock).

The agent process calls `sensing_step` at each sensing instant t_k and
`control_step` at each control tick with plain values: its position from
telemetry, its latest sensor reading, and its fresh in-neighbours' published
`AgentState`s. The policy is the scenario's [method] (``policy_of``): the very
policy objects the batch simulator flies, stepped here with N = 1, hearing what
the in-neighbours' AgentState messages carry (``heard_from``). Sliding-mode
policies are flown by the distributed sliding-mode controller, follower
policies (the baselines) by the waypoint follower.

Missing neighbours (stale or gone) are treated as on target: their e_j and v_j
count as zero in eps_i and in the Jacobi sweep, and they add no best position.

Under the "ranked" graph policy the graph row is re-formed from membership
(``reformed_context``): the agent hears the k alive ids just below its own and
is pinned when none is alive (``swarm.core.membership``). The controller needs
no reset across such a switch: eps_i, s_i and v_i are recomputed every tick from
the current row and the neighbours' latest e_j and v_j (the agent's own previous
v_i is never used), s_i is bounded by lambda1, Gamma by its floor, and the command
by max_speed, so a switch cannot make the command jump beyond the saturation;
the new graph is a DAG with a spanning tree, on which the one-sweep Jacobi
solve is exact again after its depth in ticks (the carried-over v_j only delay
that). Between switches the fixed-graph analysis of the paper applies; with
finitely many switches (members leaving or joining), each at a finite dwell
time, convergence follows from the last one. Results we lean on: Ren and Beard
(IEEE TAC 50(5), 2005, "Consensus seeking in multiagent systems under
dynamically changing interaction topologies": directed switching graphs whose
unions over time have a spanning tree), and Cao and Ren (IEEE TAC 57(1), 2012, "Distributed
coordinated tracking with reduced interaction via a variable structure
approach": sign-function (sliding-mode type) tracking of a leader under fixed
and switching graphs, its switching case on undirected graphs). Neither covers
this controller exactly (directed DAGs, the tanh surface, the Jacobi inverse):
the argument above is ours, and tests/unit/test_membership.py checks it
(no command beyond the saturation at a switch, convergence after it).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from swarm.core import controller, dynamics, planning
from swarm.core.config import GainsConfig, Scenario
from swarm.core.errors import ConfigError
from swarm.core.graph import Graph
from swarm.net.messages import AgentState, encode_state
from swarm.policy.base import Heard, Members, Observation, Policy, follow, hears_both_ways
from swarm.policy.registry import policy_of


@dataclass(frozen=True)
class AgentContext:
    """What an agent derives once from the scenario (graph row, offset, gains, policy)."""

    agent_id: int
    neighbour_ids: tuple[int, ...]  # 1-based in-neighbours (a_ij > 0)
    weights: dict[int, float]  # a_ij by 1-based neighbour id
    h_ii: float  # d_i + b_i
    offset: np.ndarray  # (2,) m, formation offset o_i (zeros for follower policies)
    control_gains: GainsConfig  # "centralised" replaced by "distributed" (one agent)
    policy: Policy
    #: r_max of controller.switching_limit for the scenario's graph (ranked: the whole
    #: swarm alive, the largest ||H^-1|| its re-formed graphs reach); None: unbounded.
    switching_max: float | None = None
    #: 1-based ids whose published decision state the policy hears: the in-neighbours,
    #: or in- and out-neighbours for a policy that hears both ways. None: neighbour_ids.
    decision_ids: tuple[int, ...] | None = None

    @property
    def heard_ids(self) -> tuple[int, ...]:
        """Whose states this agent subscribes to: control and decision neighbours."""
        return tuple(sorted(set(self.neighbour_ids) | set(self.decision_ids or ())))

    @property
    def decision_neighbours(self) -> tuple[int, ...]:
        return self.neighbour_ids if self.decision_ids is None else self.decision_ids

    @property
    def members(self) -> Members:
        return Members(np.array([self.agent_id - 1]), self.offset[None])

    @property
    def sliding(self) -> bool:
        return self.policy.flown_by == "sliding-mode"


def candidate_ids(scenario: Scenario, agent_id: int) -> list[int]:
    """1-based ids whose states this agent may ever use: its fixed row's in-neighbours,
    or under the ranked policy every lower id (``membership.candidate_adjacency``)."""
    both = hears_both_ways(policy_of(scenario))
    if scenario.graph.policy == "ranked":
        return [j for j in range(1, scenario.n_agents + 1 if both else agent_id)
                if j != agent_id]
    if both:
        return list(agent_context(scenario, agent_id).heard_ids)
    return in_neighbour_ids(scenario, agent_id)


def reformed_context(ctx: AgentContext, scenario: Scenario, alive: set[int]) -> AgentContext:
    """ctx with the graph row the ranked policy gives for the alive ids (own id counted
    alive); ctx itself under a fixed graph or when the row is unchanged."""
    if scenario.graph.policy != "ranked":
        return ctx
    from swarm.core.membership import ranked_in_neighbours, ranked_out_neighbours, ranked_pinned

    alive = set(alive) | {ctx.agent_id}
    k = scenario.graph.k
    nbrs = ranked_in_neighbours(ctx.agent_id, alive, k)
    h_ii = float(len(nbrs)) + (1.0 if ranked_pinned(ctx.agent_id, alive) else 0.0)
    decision = (tuple(sorted(set(nbrs) | set(ranked_out_neighbours(ctx.agent_id, alive, k))))
                if ctx.decision_ids is not None else None)
    if nbrs == ctx.neighbour_ids and h_ii == ctx.h_ii and decision == ctx.decision_ids:
        return ctx
    return replace(ctx, neighbour_ids=nbrs, weights={j: 1.0 for j in nbrs}, h_ii=h_ii,
                   decision_ids=decision)


def require_flyable(scenario: Scenario) -> None:
    """Raise ConfigError for what one agent process cannot fly: gains.saturation =
    "common" needs every agent's (Lambda H)^-1 term at the same instant."""
    if scenario.gains.saturation == "common":
        raise ConfigError(
            f"gains.saturation: 'common' scales every agent's term by one factor computed "
            f"from all of them at once, which only the batch simulator has; scenario "
            f"{scenario.name!r} cannot fly over processes (use 'command', 'switching' or "
            f"'guarded')")


def agent_context(scenario: Scenario, agent_id: int) -> AgentContext:
    """The agent's row of the scenario's graph (ranked: the whole swarm alive)."""
    g = graph_of(scenario)
    i = agent_id - 1
    nbrs = tuple(j + 1 for j in g.in_neighbours(i))
    gains = scenario.gains
    require_flyable(scenario)
    if gains.inverse == "centralised":  # not available to one agent: exact distributed form
        gains = gains.model_copy(update={"inverse": "distributed"})
    policy = policy_of(scenario)
    sliding = policy.flown_by == "sliding-mode"
    decision = (tuple(sorted(set(nbrs) | {j + 1 for j in g.out_neighbours(i)}))
                if hears_both_ways(policy) else None)
    return AgentContext(
        agent_id=agent_id, neighbour_ids=nbrs,
        weights={j: float(g.adjacency[i, j - 1]) for j in nbrs}, h_ii=float(g.h_diagonal[i]),
        offset=np.array(scenario.offsets()[i] if sliding else [0.0, 0.0], float),
        control_gains=gains, policy=policy,
        switching_max=controller.switching_limit(g, gains), decision_ids=decision,
    )


@dataclass(frozen=True)
class AgentMemory:
    """Everything one agent carries between ticks. Vectors (2,) m or m/s."""

    context: AgentContext
    policy_state: Any  # the policy's state for N = 1 (None in fixed mode)
    reference: np.ndarray
    cruise: float  # m/s, the follower's cap (inf: only max_speed)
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


def initial_memory(scenario: Scenario, agent_id: int, position: np.ndarray,
                   rng: np.random.Generator | None = None) -> AgentMemory:
    """Memory at start-up; position (2,) m is where the vehicle is; rng the agent's
    planning stream (default: seeded from the scenario's seed and the id)."""
    ctx = agent_context(scenario, agent_id)
    pos = np.asarray(position, float)
    start = pos - ctx.offset
    rng = rng or np.random.default_rng(np.random.SeedSequence([scenario.seed, agent_id]))
    fixed = scenario.mode == "fixed"
    state = None if fixed else ctx.policy.initial(start[None], sensing_dt(scenario), rng,
                                                  ctx.members)
    reference = np.array(scenario.reference, float) if fixed else start
    return AgentMemory(context=ctx, policy_state=state, reference=reference, cruise=np.inf,
                       mode=planning.IDLE, jacobi_term=np.zeros(2), concentration=0.0)


def _vec(v) -> np.ndarray:
    return np.full(2, np.nan) if v is None else np.asarray(v, float)


def heard_from(ids: list[int], neighbours: dict[int, AgentState]) -> Heard:
    """What the fresh in-neighbours `ids` published, as one agent's Heard (1, K)."""
    k = len(ids)
    states = [neighbours[j] for j in ids]
    return Heard(
        ids=np.array([j - 1 for j in ids], int).reshape(1, k),
        reference=np.array([m.reference for m in states], float).reshape(1, k, 2),
        reading=np.array([m.concentration for m in states], float).reshape(1, k),
        reading_position=np.array([m.sampled_at if m.sampled_at is not None else m.position
                                   for m in states], float).reshape(1, k, 2),
        detected=np.array([m.detected for m in states], bool).reshape(1, k),
        best_position=np.array([_vec(neighbours[j].best_position) for j in ids],
                               float).reshape(1, k, 2),
        best_value=np.array([neighbours[j].best_value if neighbours[j].best_position
                             is not None else -np.inf for j in ids], float).reshape(1, k),
        last_detection_time=np.array([np.nan if neighbours[j].last_detection_time is None
                                      else neighbours[j].last_detection_time for j in ids],
                                     float).reshape(1, k),
        mask=np.ones((1, k), dtype=bool),  # ids are in-neighbours with fresh data
    )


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
    """The policy's step at t_k. reading: (concentration, detected, wind (2,)) or None.

    Without a reading (plume server silent) the reference is kept. In fixed mode
    the reference is the scenario's and nothing is decided.
    """
    if scenario.mode == "fixed" or reading is None:
        return memory
    ctx = memory.context
    conc, detected, wind = reading
    ids = [j for j in ctx.decision_neighbours if j in neighbours]
    obs = Observation(
        t=t, positions=(np.asarray(position, float) - ctx.offset)[None],
        readings=np.array([conc], float), detected=np.array([bool(detected)]),
        wind=np.asarray(wind, float)[None], sensing_dt=sensing_dt(scenario),
        heard=heard_from(ids, neighbours), offsets=ctx.offset[None],
    )
    state, plan = ctx.policy.step(memory.policy_state, obs, rng)
    return replace(memory, policy_state=state, reference=plan.waypoints[0],
                   cruise=float(plan.cruise[0]), mode=int(plan.modes[0]),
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
    """The command: sliding-mode (local or distributed form) from fresh neighbour states,
    or the waypoint follower for follower policies."""
    ctx = memory.context
    pos = np.asarray(position, float)
    error = tracking_error(scenario, agent_id, memory, pos)
    if not ctx.sliding:
        drift = dynamics.controller_drift(scenario.dynamics, pos[None], t)
        u = follow(ctx.policy.follower, pos[None], memory.reference[None],
                   np.array([memory.cruise]), drift, scenario.gains.max_speed)
        zero = np.zeros((1, 2))
        out = controller.ControlOutput(u=u, eps=error[None], s=zero, gamma=zero,
                                       jacobi_term=zero, saturated=np.zeros(1, bool))
        return replace(memory, last_output=out), out
    # Python floats from here: a received state's vectors are lists already.
    ids = [j for j in ctx.neighbour_ids if j in neighbours]
    out = controller.agent_control(
        ctx.control_gains, ctx.h_ii, error, [ctx.weights[j] for j in ids],
        [neighbours[j].tracking_error for j in ids], [neighbours[j].jacobi_term for j in ids],
        dynamics.controller_drift_one(scenario.dynamics, float(pos[0]), float(pos[1]), t),
        switching_max=ctx.switching_max)
    return replace(memory, jacobi_term=out.jacobi_term[0], last_output=out), out


def _known(position: np.ndarray | None, value: np.ndarray | None) -> tuple[list | None, float]:
    if position is None or value is None or not np.isfinite(value[0]):
        return None, 0.0
    return position[0].tolist(), float(value[0])


def state_fields(
    scenario: Scenario, agent_id: int, memory: AgentMemory, seq: int, t: float,
    position: np.ndarray, mode_override: str | None = None, altitude: float = 0.0,
) -> dict:
    """The fields of the AgentState this agent publishes after a control tick, as plain
    Python values (``AgentState(**fields)``, or ``messages.encode_state(**fields)``).
    altitude: m above the vehicle's home (negative readings on the ground count as 0)."""
    out = memory.last_output
    zero = [0.0, 0.0]
    best, best_value = None, 0.0
    nbest, nbest_value, last_detection = None, 0.0, None
    sampled_at, detected = None, False
    if memory.policy_state is not None:
        told = memory.context.policy.published(memory.policy_state)
        if told.reading_position is not None and told.detected is not None:
            sampled_at = told.reading_position[0].tolist()
            detected = bool(told.detected[0])
        best, best_value = _known(told.best_position, told.best_value)
        nbest, nbest_value = _known(told.neighbourhood_best_position,
                                    told.neighbourhood_best_value)
        ldt = told.last_detection_time[0]
        last_detection = None if np.isnan(ldt) else float(ldt)
    return dict(
        sender=agent_id, seq=seq, stamp=t, agent_id=agent_id,
        position=np.asarray(position, float).tolist(),
        velocity=out.u[0].tolist() if out is not None else zero,
        reference=memory.reference.tolist(),
        tracking_error=tracking_error(scenario, agent_id, memory, position).tolist(),
        jacobi_term=memory.jacobi_term.tolist(),
        best_position=best, best_value=max(0.0, best_value),
        neighbourhood_best_position=nbest, neighbourhood_best_value=max(0.0, nbest_value),
        last_detection_time=last_detection,
        mode=mode_override or planning.MODE_NAMES[memory.mode],
        concentration=max(0.0, memory.concentration),
        sampled_at=sampled_at, detected=detected,
        eps=out.eps[0].tolist() if out is not None else zero,
        s=out.s[0].tolist() if out is not None else zero,
        altitude=max(0.0, float(altitude)),
    )


def state_message(
    scenario: Scenario, agent_id: int, memory: AgentMemory, seq: int, t: float,
    position: np.ndarray, mode_override: str | None = None,
) -> AgentState:
    """The AgentState this agent publishes after a control tick."""
    return AgentState(**state_fields(scenario, agent_id, memory, seq, t, position,
                                     mode_override))


def state_payload(
    scenario: Scenario, agent_id: int, memory: AgentMemory, seq: int, t: float,
    position: np.ndarray, mode_override: str | None = None, altitude: float = 0.0,
) -> bytes:
    """The wire bytes of `state_message` (same checks), without building the model:
    what the agent process puts each tick."""
    return encode_state(**state_fields(scenario, agent_id, memory, seq, t, position,
                                       mode_override, altitude))


__all__ = [
    "AgentContext",
    "AgentMemory",
    "agent_context",
    "require_flyable",
    "candidate_ids",
    "control_step",
    "graph_of",
    "heard_from",
    "in_neighbour_ids",
    "initial_memory",
    "reformed_context",
    "sensing_dt",
    "sensing_step",
    "state_fields",
    "state_message",
    "state_payload",
    "tracking_error",
]
