"""One agent's three layers, for the distributed runtime (pure: no I/O, no clock).

The agent process calls `sensing_step` at each sensing instant t_k and
`control_tick` (then `tick_payload`) at each control tick with plain values: its
position from telemetry, its latest sensor reading, and its fresh in-neighbours'
published `AgentState`s. A control tick is Python floats from the position to the
state's fields (``swarm.core.agent_law``): what changes only at sensing instants
(the reference, the policy's published state) is taken from the memory as plain
values made when it was; the policy's step, in numpy, runs at the sensing rate
only. `control_step` / `state_payload` are the same with a memory that carries
the command. The policy is the scenario's [method] (``policy_of``): the very
policy objects the batch simulator flies, stepped here with N = 1, hearing what
the in-neighbours' AgentState messages carry (``heard_from``). Sliding-mode
policies are flown by the distributed sliding-mode controller, follower
policies (the baselines) by the waypoint follower.

Whatever the method, the agent also keeps the source estimate of
``swarm.policy.estimate`` (unless ``scenario.estimate.enabled`` is false, or in
fixed mode): stepped first at each sensing instant, on its own reading and the
decision neighbours' published ones (``estimate_heard``), with the generator the
batch simulator gives the same agent, so that both shells keep the same belief
for the same inputs. The policy is handed the declared estimate, and the agent
publishes it (``AgentState.estimate`` and the fields that come with it), set at
the sensing instant like the rest of ``AgentMemory.told``.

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

import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from swarm.core import agent_law, controller, planning
from swarm.core.config import GainsConfig, Scenario
from swarm.core.errors import ConfigError
from swarm.core.graph import Graph
from swarm.net.messages import AgentState, encode_state
from swarm.policy.base import Heard, Members, Observation, Policy, hears_both_ways
from swarm.policy.estimate import (
    Declared,
    EstimateHeard,
    EstimateState,
    estimate_initial,
    estimate_step,
)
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
    law: agent_law.AgentLaw  # the control law's and the drift model's constants, floats
    #: r_max of controller.switching_limit for the scenario's graph (ranked: the whole
    #: swarm alive, the largest ||H^-1|| its re-formed graphs reach); None: unbounded.
    switching_max: float | None = None
    #: 1-based ids whose published decision state the policy hears: the in-neighbours,
    #: or in- and out-neighbours for a policy that hears both ways. None: neighbour_ids.
    decision_ids: tuple[int, ...] | None = None
    #: (id, a_ij) of each in-neighbour, and the offset as two floats: what a tick reads.
    row: tuple[tuple[int, float], ...] = field(init=False, repr=False, compare=False)
    offset_xy: tuple[float, float] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "row", tuple((j, float(self.weights[j]))
                                              for j in self.neighbour_ids))
        object.__setattr__(self, "offset_xy", (float(self.offset[0]), float(self.offset[1])))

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
    switching_max = controller.switching_limit(g, gains)
    return AgentContext(
        agent_id=agent_id, neighbour_ids=nbrs,
        weights={j: float(g.adjacency[i, j - 1]) for j in nbrs}, h_ii=float(g.h_diagonal[i]),
        offset=np.array(scenario.offsets()[i] if sliding else [0.0, 0.0], float),
        control_gains=gains, policy=policy,
        law=agent_law.AgentLaw(gains, scenario.dynamics, switching_max=switching_max,
                               follower_gain=policy.follower.gain),
        switching_max=switching_max, decision_ids=decision,
    )


@dataclass(frozen=True)
class AgentMemory:
    """Everything one agent carries between ticks. Vectors (2,) m or m/s.

    What changes only at a sensing instant (the reference, the policy's published
    decision state) is also kept as plain values, taken once at construction, so that a
    control tick reads floats. ``control_step``'s new memory is a shallow copy with its
    command (``_ticked``), not a ``dataclasses.replace``; the loop's ``control_tick``
    makes none. ``told``'s lists are shared by every state built from this memory until
    ``state_fields`` copies them: never mutate them.
    """

    context: AgentContext
    policy_state: Any  # the policy's state for N = 1 (None in fixed mode)
    reference: np.ndarray
    cruise: float  # m/s, the follower's cap (inf: only max_speed)
    mode: int
    jacobi_term: tuple[float, float]  # v_i, the last tick's (zeros before it)
    concentration: float
    last_output: agent_law.Command | None = None
    #: The source estimate for N = 1 (``swarm.policy.estimate``); None when none is kept.
    estimate: EstimateState | None = None
    reference_xy: tuple[float, float] = field(init=False, repr=False, compare=False)
    #: The published state's fields set at the sensing instant (``_told``).
    told: dict = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "reference_xy",
                           (float(self.reference[0]), float(self.reference[1])))
        object.__setattr__(self, "told", _told(self))


def _told(memory: AgentMemory) -> dict:
    """The AgentState fields that change only at a sensing instant: the reference, the
    policy's published bests, reading and detection (the estimate's own latest reading
    when the policy publishes none, so that neighbours' estimates weigh it), the mode,
    the concentration and the declared source estimate."""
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
    belief = memory.estimate
    if sampled_at is None and belief is not None and np.isfinite(
            belief.reading_position[0]).all():
        sampled_at = belief.reading_position[0].tolist()
        detected = bool(belief.detected[0])
    return dict(
        reference=list(memory.reference_xy),
        best_position=best, best_value=max(0.0, best_value),
        neighbourhood_best_position=nbest, neighbourhood_best_value=max(0.0, nbest_value),
        last_detection_time=last_detection, mode=planning.MODE_NAMES[memory.mode],
        concentration=max(0.0, float(memory.concentration)),
        sampled_at=sampled_at, detected=detected, **declared_fields(belief),
    )


#: The AgentState fields of no declared estimate.
_NO_ESTIMATE = dict(estimate=None, estimate_covariance=None, credible_radius=None,
                    estimate_origin=None, estimate_stamp=None)


def declared_fields(belief: EstimateState | None) -> dict:
    """The AgentState estimate fields of one agent's declared estimate (m, m^2 [nn, ne,
    ee], m, 1-based origin, sim s), or all None: no estimate kept, none yet (radius inf)
    or one not finite. The covariance's ne is held within +-sqrt(nn ee), so that one
    rounding off semi-definite is still a covariance that receivers accept."""
    if belief is None:
        return _NO_ESTIMATE
    declared = belief.declared
    point, cov = declared.point[0], declared.covariance[0]
    radius, stamp, origin = float(declared.radius[0]), float(declared.stamp[0]), \
        int(declared.origin[0])
    if (origin < 0 or not (math.isfinite(radius) and math.isfinite(stamp))
            or not (np.isfinite(point).all() and np.isfinite(cov).all())):
        return _NO_ESTIMATE
    nn, ne, ee = max(0.0, float(cov[0])), float(cov[1]), max(0.0, float(cov[2]))
    bound = math.sqrt(nn * ee)
    return dict(estimate=point.tolist(), estimate_covariance=[nn, min(max(ne, -bound), bound), ee],
                credible_radius=max(0.0, radius), estimate_origin=origin + 1,
                estimate_stamp=stamp)


def _ticked(memory: AgentMemory, out: agent_law.Command, jacobi: tuple[float, float]
            ) -> AgentMemory:
    """memory after a control tick: last_output and jacobi_term replaced. A shallow copy
    of its fields (the rest only change at sensing instants, through the constructor)."""
    new = object.__new__(AgentMemory)
    fields = memory.__dict__.copy()
    fields["last_output"] = out
    fields["jacobi_term"] = jacobi
    object.__setattr__(new, "__dict__", fields)
    return new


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
    # The batch simulator's generator for the same agent (seed, index): both shells agree.
    belief = (estimate_initial(np.array([agent_id - 1]), scenario.estimate, scenario.seed)
              if not fixed and scenario.estimate.enabled else None)
    return AgentMemory(context=ctx, policy_state=state, reference=reference, cruise=np.inf,
                       mode=planning.IDLE, jacobi_term=(0.0, 0.0), concentration=0.0,
                       estimate=belief)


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


def _declared_of(states: list[AgentState]) -> Declared:
    """The declared estimates states publish, as one agent's heard slots (1, K): none
    (NaN point, radius inf, origin -1) where a state carries no estimate."""
    k = len(states)
    none = Declared.none((1, k))
    point, cov = none.point.copy(), none.covariance.copy()
    radius, origin, stamp = none.radius.copy(), none.origin.copy(), none.stamp.copy()
    for slot, m in enumerate(states):
        if m.credible_radius is not None:  # the five fields come together (messages)
            point[0, slot] = m.estimate
            cov[0, slot] = m.estimate_covariance
            radius[0, slot] = m.credible_radius
            origin[0, slot] = m.estimate_origin - 1
            stamp[0, slot] = m.estimate_stamp
    return Declared(point, cov, radius, origin, stamp)


def estimate_heard(ids: list[int], neighbours: dict[int, AgentState]) -> EstimateHeard:
    """What the fresh in-neighbours `ids` (1-based) published for the source estimate,
    as one agent's EstimateHeard (1, K): 0-based ids, where their latest readings were
    taken (``sampled_at``, m; NaN, so not weighed, when a state has none) and whether
    each was a detection, and their declared estimates."""
    k = len(ids)
    states = [neighbours[j] for j in ids]
    return EstimateHeard(
        mask=np.ones((1, k), bool),
        ids=np.array([j - 1 for j in ids], int).reshape(1, k),
        reading_position=np.array([m.sampled_at if m.sampled_at is not None
                                   else (math.nan, math.nan) for m in states],
                                  float).reshape(1, k, 2),
        detected=np.array([m.detected for m in states], bool).reshape(1, k),
        declared=_declared_of(states),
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
    """The estimate's then the policy's step at t_k. position (2,) m: the field position
    the reading was taken at; reading: (concentration, detected, wind (2,) m/s) or None.

    Without a reading (plume server silent) the reference and the estimate are kept.
    In fixed mode the reference is the scenario's and nothing is decided.
    """
    if scenario.mode == "fixed" or reading is None:
        return memory
    ctx = memory.context
    conc, detected, wind = reading
    ids = [j for j in ctx.decision_neighbours if j in neighbours]
    field_position = np.asarray(position, float)
    wind = np.asarray(wind, float)
    dt = sensing_dt(scenario)
    belief = memory.estimate
    if belief is not None:  # the estimate first: the policy may fly to it
        belief = estimate_step(belief, scenario.estimate, scenario.method.infotaxis, t,
                               field_position[None], np.array([bool(detected)]), wind[None],
                               dt, estimate_heard(ids, neighbours))
    obs = Observation(
        t=t, positions=(field_position - ctx.offset)[None],
        readings=np.array([conc], float), detected=np.array([bool(detected)]),
        wind=wind[None], sensing_dt=dt,
        heard=heard_from(ids, neighbours), offsets=ctx.offset[None],
        estimate=None if belief is None else belief.declared,
    )
    state, plan = ctx.policy.step(memory.policy_state, obs, rng)
    return replace(memory, policy_state=state, reference=plan.waypoints[0],
                   cruise=float(plan.cruise[0]), mode=int(plan.modes[0]),
                   concentration=float(conc), estimate=belief)


def tracking_error(scenario: Scenario, agent_id: int, memory: AgentMemory,
                   position: np.ndarray) -> np.ndarray:
    return np.asarray(position, float) - memory.reference - memory.context.offset


def control_step(
    scenario: Scenario,
    agent_id: int,
    memory: AgentMemory,
    t: float,
    position: Any,
    neighbours: dict[int, AgentState],
) -> tuple[AgentMemory, agent_law.Command]:
    """The command (``control_tick``) and the memory that carries it (last_output, and its
    Jacobi term to publish): what ``state_message`` / ``state_payload`` then publish."""
    out = control_tick(memory, t, position, neighbours)
    return _ticked(memory, out, (out.v_x, out.v_y)), out


def control_tick(memory: AgentMemory, t: float, position: Any,
                 neighbours: dict[int, AgentState]) -> agent_law.Command:
    """The command at sim t: sliding-mode (local or distributed form) from the fresh
    in-neighbours' states, or the waypoint follower for follower policies. position:
    (2,) m (floats, a tuple or an array); the law's constants (gains, drift model) are
    the memory's context's, which the tick leaves unchanged (an agent's own previous
    v_i is never used): publish its command with ``tick_payload``.

    Python floats from the position to the command (``swarm.core.agent_law``): a tick
    reads a received state's e_j and v_j as they came, and touches no numpy."""
    ctx = memory.context
    law = ctx.law
    px, py = position
    px, py = float(px), float(py)
    rx, ry = memory.reference_xy
    ox, oy = ctx.offset_xy
    ex, ey = px - rx - ox, py - ry - oy
    fx, fy = law.drift(px, py, t)
    if not ctx.sliding:
        ux, uy = agent_law.follow(law, px, py, rx, ry, memory.cruise, fx, fy)
        return agent_law.Command(ux, uy, ex, ey, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, False)
    # Missing neighbours (stale or gone) count as on target: they add nothing.
    ax = ay = bx = by = 0.0
    for j, a in ctx.row:
        state = neighbours.get(j)
        if state is not None:
            e, v = state.tracking_error, state.jacobi_term
            ax += a * e[0]
            ay += a * e[1]
            bx += a * v[0]
            by += a * v[1]
    return agent_law.sliding(law, ctx.h_ii, ex, ey, ax, ay, bx, by, fx, fy)


def _known(position: np.ndarray | None, value: np.ndarray | None) -> tuple[list | None, float]:
    if position is None or value is None or not np.isfinite(value[0]):
        return None, 0.0
    return position[0].tolist(), float(value[0])


def state_fields(
    scenario: Scenario, agent_id: int, memory: AgentMemory, seq: int, t: float,
    position: Any, mode_override: str | None = None, altitude: float = 0.0,
) -> dict:
    """The fields of the AgentState this agent publishes after a control tick, as plain
    Python values (``AgentState(**fields)``, or ``messages.encode_state(**fields)``).
    position: (2,) m; altitude: m above the vehicle's home (negative readings on the
    ground count as 0). Each call's lists are its own."""
    fields = _fields(agent_id, memory, seq, t, position, mode_override, altitude)
    for name in _SHARED_VECTORS:
        vec = fields[name]
        if vec is not None:
            fields[name] = vec[:]
    return fields


#: The vectors of ``AgentMemory.told``, shared by every tick's fields until copied.
_SHARED_VECTORS = ("reference", "best_position", "neighbourhood_best_position", "sampled_at",
                   "estimate", "estimate_covariance")


def _fields(agent_id: int, memory: AgentMemory, seq: int, t: float, position: Any,
            mode_override: str | None, altitude: float) -> dict:
    """``state_fields`` with the memory's told vectors shared (for encoding only)."""
    out = memory.last_output
    px, py = position
    px, py = float(px), float(py)
    rx, ry = memory.reference_xy
    ox, oy = memory.context.offset_xy
    vx, vy = memory.jacobi_term
    if out is None:
        velocity, eps, s = [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]
    else:
        velocity, eps, s = [out.ux, out.uy], [out.eps_x, out.eps_y], [out.s_x, out.s_y]
    fields = {
        **memory.told, "sender": agent_id, "seq": seq, "stamp": t, "agent_id": agent_id,
        "position": [px, py], "velocity": velocity,
        "tracking_error": [px - rx - ox, py - ry - oy], "jacobi_term": [vx, vy],
        "eps": eps, "s": s, "altitude": max(0.0, float(altitude)),
    }
    if mode_override:
        fields["mode"] = mode_override
    return fields


def state_message(
    scenario: Scenario, agent_id: int, memory: AgentMemory, seq: int, t: float,
    position: Any, mode_override: str | None = None,
) -> AgentState:
    """The AgentState this agent publishes after a control tick."""
    return AgentState(**state_fields(scenario, agent_id, memory, seq, t, position,
                                     mode_override))


def state_payload(
    scenario: Scenario, agent_id: int, memory: AgentMemory, seq: int, t: float,
    position: Any, mode_override: str | None = None, altitude: float = 0.0,
) -> bytes:
    """The wire bytes of `state_message` (same checks), without building the model."""
    return encode_state(**_fields(agent_id, memory, seq, t, position, mode_override,
                                  altitude))


def tick_payload(agent_id: int, memory: AgentMemory, out: agent_law.Command, seq: int,
                 t: float, position: Any, altitude: float = 0.0) -> bytes:
    """What the agent process puts each tick: the bytes of ``state_payload`` for the
    memory that ``control_step`` would have returned with ``out`` (``control_tick``'s
    command at sim t, position (2,) m), without that memory. altitude: m above home."""
    px, py = position
    px, py = float(px), float(py)
    rx, ry = memory.reference_xy
    ox, oy = memory.context.offset_xy
    return encode_state(
        **memory.told, sender=agent_id, seq=seq, stamp=t, agent_id=agent_id,
        position=[px, py], velocity=[out.ux, out.uy],
        tracking_error=[px - rx - ox, py - ry - oy], jacobi_term=[out.v_x, out.v_y],
        eps=[out.eps_x, out.eps_y], s=[out.s_x, out.s_y], altitude=max(0.0, float(altitude)))


__all__ = [
    "AgentContext",
    "AgentMemory",
    "agent_context",
    "require_flyable",
    "candidate_ids",
    "control_step",
    "control_tick",
    "declared_fields",
    "estimate_heard",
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
    "tick_payload",
    "tracking_error",
]
