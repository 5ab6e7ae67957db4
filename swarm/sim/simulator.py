"""The batch simulator: every agent, vehicle and the plume in one process.

One run loop (``simulate``) over a policy (``swarm.policy``): the paper's
hierarchy by default, or any other search method. Pure and deterministic for
a scenario's seed: no I/O, no clock. Progress is reported through an optional
callback. The same core functions run in the distributed agent processes.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from swarm.core import controller, dynamics, plume
from swarm.core.config import Scenario, evaluation_target
from swarm.core.graph import Graph, padded_in_neighbours
from swarm.core.membership import both_ways
from swarm.policy.base import Heard, Members, Observation, Policy, follow, hears_both_ways
from swarm.policy.estimate import Declared, estimate_initial, estimate_step, heard_from
from swarm.policy.registry import policy_of


@dataclass(frozen=True)
class RunResult:
    """Recorded series. T samples at rates.record_hz, N agents.

    times (T,) s; positions, references, eps, s, u: (T, N, 2); concentration
    (T, N) (last reading), modes (T, N) int (planning.MODE_NAMES);
    source (2,) true source (fixed mode: the reference); final_filaments (M, 2).
    """

    scenario: Scenario
    times: np.ndarray
    positions: np.ndarray
    references: np.ndarray
    eps: np.ndarray
    s: np.ndarray
    u: np.ndarray
    concentration: np.ndarray
    modes: np.ndarray
    source: np.ndarray
    offsets: np.ndarray
    final_filaments: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    wind_direction: float = 0.0
    #: (N,) s, when each agent failed (scenario.dropout); inf for the survivors.
    failed_at: np.ndarray | None = None
    #: The plume's last state (filament centres in 3-D, ages, ...); None in fixed mode
    #: and for a run recorded over processes.
    final_plume: plume.PlumeState | None = None
    #: (T, N) m above each vehicle's home, for a run flown by vehicles (over processes);
    #: None for the batch simulator, whose vehicles fly the paper's plane.
    altitude: np.ndarray | None = None
    #: (T, N, 2) m each agent's declared source estimate and (T, N) m its credible radius
    #: (NaN / inf before one; swarm.policy.estimate); None when no estimate was kept.
    estimate: np.ndarray | None = None
    estimate_radius: np.ndarray | None = None

    @property
    def survivors(self) -> np.ndarray:
        """(N,) bool: agents that did not fail during the run."""
        n = self.positions.shape[1]
        return np.ones(n, bool) if self.failed_at is None else ~np.isfinite(self.failed_at)


def _every(rate_hz: float, physics_hz: float) -> int:
    return max(1, int(round(physics_hz / rate_hz)))


@dataclass(frozen=True)
class Timing:
    """Physics step dt (s) and how many physics steps apart everything else runs."""

    dt: float
    steps: int
    ctrl_every: int
    sense_every: int
    rec_every: int
    plume_every: int

    @property
    def sensing_dt(self) -> float:
        return self.sense_every * self.dt

    @property
    def plume_dt(self) -> float:
        return self.plume_every * self.dt


def timing_of(sc: Scenario) -> Timing:
    """The loop timing of a scenario, shared by every batch loop (simulator, baselines)."""
    hz = sc.rates.physics_hz
    return Timing(
        dt=1.0 / hz, steps=int(round(sc.duration_s * hz)),
        ctrl_every=_every(sc.rates.control_hz, hz), sense_every=_every(sc.rates.sensing_hz, hz),
        rec_every=_every(sc.rates.record_hz, hz), plume_every=_every(1.0 / sc.plume.dt, hz),
    )


def random_streams(seed: int) -> tuple[np.random.Generator, ...]:
    """(wind, plume, sensor, planning) generators, independent, from one seed."""
    return tuple(np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(4))


def dropout_stream(seed: int) -> np.random.Generator:
    """The failure draws' own generator: the fifth child of the seed, so a scenario with
    dropout meets the same wind, plume, sensor noise and planning draws as without."""
    return np.random.default_rng(np.random.SeedSequence(seed).spawn(5)[4])


class Membership:
    """Who is alive in a batch run, and the graph flown for it (pure, deterministic).

    Failure times are drawn once from the dropout stream (sorted, uniform in
    dropout.window_s); which agent fails is decided when its time comes:
    target "pinned" takes the pinned agent of the graph flown at that moment
    (the lowest such index), "any" draws among the alive. graph_for: the
    scenario's fixed graph, or the ranked policy's graph of the alive set.
    """

    def __init__(self, sc: Scenario, base: Graph) -> None:
        from swarm.core.membership import ranked_graph

        self._ranked = (lambda alive: ranked_graph(base.n, alive, sc.graph.k)
                        if sc.graph.policy == "ranked" else None)
        self.base = base
        self.alive = np.ones(base.n, bool)
        self.failed_at = np.full(base.n, np.inf)
        self._target = sc.dropout.target
        self._rng = dropout_stream(sc.seed)
        lo, hi = sc.dropout.window_s
        self._times = sorted(float(t) for t in self._rng.uniform(lo, hi, sc.dropout.count))
        self.graph = self._graph()

    def _graph(self) -> Graph:
        ranked = self._ranked(np.flatnonzero(self.alive) + 1)
        return self.base if ranked is None else ranked

    def update(self, t: float) -> bool:
        """Fail every agent whose time has come by t (s); True when someone failed."""
        changed = False
        while self._times and self._times[0] <= t and self.alive.sum() > 1:
            at = self._times.pop(0)
            pinned = np.flatnonzero(self.alive & (self.graph.pinning > 0))
            if self._target == "pinned" and pinned.size:
                who = int(pinned[0])
            else:
                who = int(self._rng.choice(np.flatnonzero(self.alive)))
            self.alive[who] = False
            self.failed_at[who] = at
            self.graph = self._graph()
            changed = True
        return changed


def warmup_steps(sc: Scenario, plume_dt: float) -> int:
    """Plume steps of plume_dt s that develop the plume for plume.warmup_s before t = 0."""
    return int(round(sc.plume.warmup_s / plume_dt))


def step_environment(wind_state, plume_state, sc: Scenario, plume_dt: float,
                     wind_rng: np.random.Generator, plume_rng: np.random.Generator):
    """Advance the wind, then the plume in that wind, by plume_dt. Returns both states."""
    wind_state = plume.step_wind(wind_state, sc.wind, plume_dt, wind_rng, sc.gains.omega_max)
    plume_state = plume.step_plume(
        plume_state, sc.plume, plume.wind_velocity(wind_state, sc.wind), plume_dt, plume_rng
    )
    return wind_state, plume_state


class SeriesRecorder:
    """Preallocated (T, N, ...) series of a batch loop, sampled every rec_every steps."""

    def __init__(self, tm: Timing, n: int, enabled: bool = True) -> None:
        self.rec_every = tm.rec_every
        size = tm.steps // tm.rec_every + 1 if enabled else 0
        self.vec = {k: np.zeros((size, n, 2)) for k in ("x", "ref", "eps", "s", "u")}
        self.t = np.zeros(size)
        self.c = np.zeros((size, n))
        self.m = np.zeros((size, n), dtype=np.int8)
        self.estimate = np.full((size, n, 2), np.nan)
        self.estimate_radius = np.full((size, n), np.inf)
        self.has_estimate = False
        self.i = 0

    def maybe_add(self, k: int, t: float, x, ref, eps, s, u, conc, modes,
                  declared: Declared | None = None) -> None:
        if k % self.rec_every or self.i >= self.t.size:
            return
        i = self.i
        if declared is not None:
            self.estimate[i], self.estimate_radius[i] = declared.point, declared.radius
            self.has_estimate = True
        self.t[i] = t
        for key, val in (("x", x), ("ref", ref), ("eps", eps), ("s", s), ("u", u)):
            self.vec[key][i] = val
        self.c[i], self.m[i] = conc, modes
        self.i += 1

    def result(self, **fields) -> RunResult:
        i = self.i
        return RunResult(
            times=self.t[:i], positions=self.vec["x"][:i], references=self.vec["ref"][:i],
            eps=self.vec["eps"][:i], s=self.vec["s"][:i], u=self.vec["u"][:i],
            concentration=self.c[:i], modes=self.m[:i],
            estimate=self.estimate[:i] if self.has_estimate else None,
            estimate_radius=self.estimate_radius[:i] if self.has_estimate else None, **fields,
        )


def simulate(
    scenario: Scenario,
    policy: Policy | None = None,
    graph: Graph | None = None,
    progress: Callable[[float, float], None] | None = None,
    record: bool = True,
) -> RunResult:
    """Run a scenario to its duration with one policy (default: the scenario's [method]).

    The one batch loop of the project: plume warm-up, then per physics step the
    plume (every plume.dt), sensing and the policy (every 1 / sensing_hz),
    control (every 1 / control_hz: the sliding-mode controller or the waypoint
    follower, as the policy says), recording, physics. Random streams are
    spawned from the seed (wind, plume, sensor, planning), so for one scenario
    every policy meets the same wind, filaments and sensor noise; only the
    planning stream is the policy's. Sliding-mode policies keep the scenario's
    formation offsets; follower policies gather on the source (no offsets).
    A fixed-reference scenario (mode "fixed") runs the control layer alone.
    graph overrides scenario.graph (benchmarks): starts on a 40 m ring, no offsets.
    """
    sc = scenario
    policy = policy or policy_of(sc)
    fixed = sc.mode == "fixed"
    sliding = policy.flown_by == "sliding-mode"
    if fixed and not sliding:
        raise ValueError(f"mode: policy {policy.name!r} needs a plume scenario, got 'fixed'")
    g = graph or Graph(np.array(sc.graph.adjacency), np.array(sc.graph.pinning))
    g.require_leader_reaches_all()
    n = g.n
    members = Membership(sc, g)
    g = members.graph
    dead, any_dead = ~members.alive, False  # updated only when someone fails
    gains, dyn = sc.gains, sc.dynamics
    tm = timing_of(sc)
    dt, steps, sensing_dt, plume_dt = tm.dt, tm.steps, tm.sensing_dt, tm.plume_dt
    ctrl_every, sense_every, plume_every = tm.ctrl_every, tm.sense_every, tm.plume_every
    wind_rng, plume_rng, sensor_rng, plan_rng = random_streams(sc.seed)

    if graph is None:
        x = np.array(sc.initial_positions, dtype=float)
        offsets = np.array(sc.offsets(), dtype=float) if sliding else np.zeros((n, 2))
    else:  # a benchmark graph of any size: starts spread on a ring
        ang = np.linspace(0, 2 * np.pi, n, endpoint=False)
        x = 40.0 * np.column_stack([np.cos(ang), np.sin(ang)]) + np.array(sc.reference)
        offsets = np.zeros((n, 2))
    v = np.zeros((n, 2))
    u = np.zeros((n, 2))
    jacobi = np.zeros((n, 2))
    reference = np.tile(np.array(sc.reference, float), (n, 1)) if fixed else x.copy()
    cruise = np.full(n, np.inf)
    source = evaluation_target(sc)
    inverse = controller.CentralisedInverse(g) if gains.inverse == "centralised" else None

    wind_state = plume.initial_wind(sc.wind)
    plume_state = plume.initial_plume(sc.plume)
    if not fixed:
        policy_state = policy.initial(x - offsets, sensing_dt, plan_rng, Members.all(offsets))
        for _ in range(warmup_steps(sc, plume_dt)):
            wind_state, plume_state = step_environment(
                wind_state, plume_state, sc, plume_dt, wind_rng, plume_rng)
    # Whom each agent's decision layer hears, padded to the largest count K: (N, K): its
    # in-neighbours, or with a policy that hears both ways its out-neighbours as well.
    def heard_rows(graph: Graph) -> tuple[np.ndarray, np.ndarray]:
        if hears_both_ways(policy):
            return padded_in_neighbours(both_ways(graph.adjacency))
        return graph.padded_in_neighbours()

    neighbour_index, neighbour_mask = heard_rows(g)
    estimating = not fixed and sc.estimate.enabled
    belief = estimate_initial(np.arange(n), sc.estimate, sc.seed) if estimating else None
    reading = np.zeros(n)
    modes = np.zeros(n, dtype=int)
    eps = s_val = np.zeros((n, 2))

    rec = SeriesRecorder(tm, n, record)
    report_every = max(1, steps // 50)

    for k in range(steps + 1):
        t = k * dt
        if not fixed and k % plume_every == 0:
            wind_state, plume_state = step_environment(
                wind_state, plume_state, sc, plume_dt, wind_rng, plume_rng)
        if members.update(t):  # someone failed: the graph flown may re-form
            dead = ~members.alive
            any_dead = True
            g = members.graph
            neighbour_index, neighbour_mask = heard_rows(g)
            if gains.inverse == "centralised":
                inverse = controller.CentralisedInverse(g)
        if not fixed and k % sense_every == 0:
            true_c = plume.concentration(plume_state, sc.plume, x)
            true_w = plume.wind_at(wind_state, sc.wind, x)
            reading, detected, wind_meas = plume.sense(true_c, true_w, sc.sensor, sensor_rng)
            # Decide and plan in the formation frame (x_i - o_i): the formation's
            # centre seeks the source, each agent keeps its offset from it.
            # A failed agent publishes nothing more: nobody hears it.
            heard = Heard.gather(policy.published(policy_state), neighbour_index,
                                 neighbour_mask & members.alive[neighbour_index])
            if belief is not None:  # the estimate first: a policy may fly to it
                belief = estimate_step(
                    belief, sc.estimate, sc.method.infotaxis, t, x, detected, wind_meas,
                    sensing_dt, heard_from(belief, neighbour_index,
                                           neighbour_mask & members.alive[neighbour_index]))
            obs = Observation(t, x - offsets, reading, detected, wind_meas, sensing_dt, heard,
                              offsets, None if belief is None else belief.declared)
            policy_state, plan = policy.step(policy_state, obs, plan_rng)
            reference, cruise, modes = plan.waypoints, plan.cruise, plan.modes
        if k % ctrl_every == 0:
            f_hat = dynamics.controller_drift(dyn, x, t)
            if sliding:
                # As over the network, a neighbour that fell silent counts as on target:
                # its e_j and v_j are zero (agent_logic); its own row is not flown.
                ref_ctrl = np.where(dead[:, None], x - offsets, reference) if any_dead \
                    else reference
                out = controller.swarm_control(
                    g, gains, x, ref_ctrl, offsets, f_hat, previous_jacobi=jacobi,
                    inverse=inverse,
                )
                u, jacobi, eps, s_val = out.u, out.jacobi_term, out.eps, out.s
                if any_dead:
                    jacobi = np.where(dead[:, None], 0.0, jacobi)
            else:
                u = follow(policy.follower, x, reference, cruise, f_hat, gains.max_speed)
                eps = x - reference
            if any_dead:
                u = np.where(dead[:, None], 0.0, u)
        rec.maybe_add(k, t, x, reference, eps, s_val, u, reading, modes,
                      None if belief is None else belief.declared)
        if progress is not None and k % report_every == 0:
            progress(t, sc.duration_s)
        if k < steps:
            x_new, v = dynamics.step(dyn, x, v, u, t, dt)
            if any_dead:  # a failed agent's vehicle holds where it is
                x_new = np.where(dead[:, None], x, x_new)
                v = np.where(dead[:, None], 0.0, v)
            x = x_new

    filaments = plume_state.positions[plume_state.active, :2] if not fixed else np.zeros((0, 2))
    return rec.result(
        scenario=sc, source=source, offsets=offsets, final_filaments=filaments,
        wind_direction=0.0 if fixed else float(wind_state.direction),
        failed_at=members.failed_at.copy(), final_plume=None if fixed else plume_state,
    )


__all__ = [
    "Membership",
    "RunResult",
    "dropout_stream",
    "SeriesRecorder",
    "Timing",
    "random_streams",
    "simulate",
    "step_environment",
    "timing_of",
    "warmup_steps",
]
