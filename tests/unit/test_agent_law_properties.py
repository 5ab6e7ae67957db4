"""One agent's control law in Python floats (swarm.core.agent_law) against the batch
simulator's vectorised core (controller.swarm_control, dynamics.controller_drift,
policy.base.follow), on random graphs, states, neighbours and gains.

The two compute the same equations in a different order (H @ e in one product against
h_ii e_i - sum_j a_ij e_j; numpy's and libm's tanh, sin, norm), so they agree to
rounding: within 1e-9 of the magnitude of the terms that make each output. Draws are
kept away from the law's own discontinuities (sign(s) at eps = 0, the saturation
threshold, the guard's a . e = 0), where any two roundings may pick different sides,
and from a Gamma below 1e-6 that is not fully underflowed (1 - tanh^2 there is
ill-conditioned: an ulp of tanh is a relative 1e-10 of Gamma).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from swarm.app.scenarios import load_scenario
from swarm.core import agent_law, controller, dynamics
from swarm.core.config import DynamicsConfig, GainsConfig, scenario_from_dict
from swarm.core.graph import Graph
from swarm.net.messages import AgentState, decode
from swarm.policy.base import follow
from swarm.runtime import agent_logic

TOL = 1e-9
def _settings(examples: int):
    return settings(max_examples=examples, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow])


def _close(a: float, b: float, scale: float = 1.0) -> bool:
    """a and b equal to TOL of the magnitude `scale` of the terms that made them."""
    return abs(a - b) <= TOL * (1.0 + abs(scale))


@st.composite
def graphs(draw, max_n: int = 6):
    """(adjacency (n, n), pinning (n,)): a random spanning tree from agent 0 (pinned), with
    random weights, extra edges (cycles too) and extra pinnings: the leader reaches all."""
    n = draw(st.integers(2, max_n))
    weight = st.sampled_from([0.5, 1.0, 1.0, 2.0]) | st.floats(0.1, 3.0)
    a = np.zeros((n, n))
    for i in range(1, n):
        a[i, draw(st.integers(0, i - 1))] = draw(weight)
    for _ in range(draw(st.integers(0, n))):
        i, j = draw(st.integers(0, n - 1)), draw(st.integers(0, n - 1))
        if i != j:
            a[i, j] = draw(weight)
    b = np.zeros(n)
    b[0] = 1.0
    for i in range(1, n):
        if draw(st.booleans()) and draw(st.booleans()):
            b[i] = draw(weight)
    return a, b


@st.composite
def gains(draw):
    return GainsConfig(
        lambda1=draw(st.floats(0.2, 3.0)), lambda2=draw(st.floats(0.2, 4.0)),
        mu=draw(st.floats(0.5, 10.0)), m=draw(st.floats(1e-4, 0.5)),
        w=draw(st.floats(0.1, 4.0)),
        gamma_floor=draw(st.sampled_from([0.0, 1e-6, 1e-3, 0.05, 0.3])),
        max_speed=draw(st.sampled_from([None, 0.5, 2.0, 5.0, 50.0])),
        inverse=draw(st.sampled_from(["local", "distributed"])),
        saturation=draw(st.sampled_from(["command", "switching", "guarded"])),
        guard_radius_m=draw(st.floats(0.05, 20.0)))


def vectors(n: int):
    """(n, 2) arrays over scales from millimetres to tens of metres."""
    return st.tuples(st.sampled_from([1e-3, 0.1, 1.0, 10.0, 40.0]),
                     st.lists(st.floats(-1.0, 1.0), min_size=2 * n, max_size=2 * n)
                     ).map(lambda p: p[0] * np.array(p[1]).reshape(n, 2))


def _well_posed(batch, rows, gains_) -> None:
    """Discard a draw in the law's ill-conditioned region (see the module docstring)."""
    g = batch.gamma[rows]
    tanh_arg = gains_.lambda2 * np.abs(batch.eps[rows])
    assume(((g >= 1e-6) | (tanh_arg > 20.0)).all())


def _assert_row_equal(one: agent_law.Command, batch, i: int, terms: float) -> None:
    """The float command `one` equals the batch's row i (terms: the magnitude of the
    errors and Jacobi terms that went into it)."""
    v_scale = abs(batch.jacobi_term[i]).max() + terms
    for name, mine, theirs, scale in (
            ("u", (one.ux, one.uy), batch.u[i], v_scale),
            ("eps", (one.eps_x, one.eps_y), batch.eps[i], terms),
            ("s", (one.s_x, one.s_y), batch.s[i], 1.0),
            ("gamma", (one.gamma_x, one.gamma_y), batch.gamma[i], 1.0),
            ("jacobi_term", (one.v_x, one.v_y), batch.jacobi_term[i], v_scale)):
        for axis in (0, 1):
            assert _close(mine[axis], float(theirs[axis]), scale), \
                (name, axis, mine, theirs.tolist())
    assert one.limited == bool(batch.saturated[i])


def _away_from_thresholds(one: agent_law.Command, batch, i: int, law, e_i, f_i) -> None:
    """Discard a row on one of the law's discontinuities: an eps_i at 0 in either (sign(s)
    jumps there), a raw norm on the saturation threshold, a guard decision a . e_i at 0
    or |e_i| at the guard radius (either rounding may fall on either side)."""
    for eps in ((one.eps_x, one.eps_y), batch.eps[i]):
        assume(all(e == 0.0 or abs(e) > 1e-9 for e in eps))
    if law.max_speed is None:
        return
    raw = math.hypot(-(one.v_x + f_i[0]), -(one.v_y + f_i[1]))
    assume(abs(raw - law.max_speed) > 1e-6 * (1.0 + raw))
    if law.guarded:
        norm_e = math.hypot(*e_i)
        outward = (one.ux + f_i[0]) * e_i[0] + (one.uy + f_i[1]) * e_i[1]
        assume(abs(outward) > 1e-6 * (1.0 + raw * norm_e))
        assume(abs(norm_e - law.guard_radius) > 1e-9 * (1.0 + law.guard_radius))


@_settings(200)
@given(data=st.data())
def test_the_float_law_equals_every_row_of_the_batch_control(data):
    a, b = data.draw(graphs())
    n = len(b)
    g, gains_ = Graph(a, b), data.draw(gains())
    x, ref = data.draw(vectors(n)), data.draw(vectors(n))
    off, prev, f = data.draw(vectors(n)), data.draw(vectors(n)), data.draw(vectors(n))
    with np.errstate(all="ignore"):
        batch = controller.swarm_control(g, gains_, x, ref, off, f, previous_jacobi=prev)
    e = x - ref - off
    law = agent_law.AgentLaw(gains_, switching_max=controller.switching_limit(g, gains_))
    _well_posed(batch, slice(None), gains_)
    for i in range(n):
        ax = ay = bx = by = 0.0
        for j in g.in_neighbours(i):
            ax, ay = ax + a[i, j] * e[j, 0], ay + a[i, j] * e[j, 1]
            bx, by = bx + a[i, j] * prev[j, 0], by + a[i, j] * prev[j, 1]
        one = agent_law.sliding(law, float(g.h_diagonal[i]), float(e[i, 0]), float(e[i, 1]),
                                ax, ay, bx, by, float(f[i, 0]), float(f[i, 1]))
        _away_from_thresholds(one, batch, i, law, e[i], f[i])
        terms = float(np.abs(a[i]) @ np.abs(e).max(axis=1) + g.h_diagonal[i] * abs(e[i]).max()
                      + np.abs(a[i]) @ np.abs(prev).max(axis=1) + abs(f[i]).max())
        _assert_row_equal(one, batch, i, terms)


@_settings(100)
@given(params=st.builds(
    DynamicsConfig, drift=st.sampled_from(["paper", "zero"]),
    drift_gain=st.floats(-1.0, 1.0), forcing_amplitude=st.floats(-2.0, 2.0),
    forcing_frequency_hz=st.floats(0.0, 5.0),
    controller_drift=st.sampled_from(["exact", "zero"])),
    x=st.tuples(st.floats(-1e3, 1e3), st.floats(-1e3, 1e3)), t=st.floats(0.0, 1e4))
def test_the_float_drift_model_equals_the_batch_drift_model(params, x, t):
    law = agent_law.AgentLaw(GainsConfig(), params)
    batch = dynamics.controller_drift(params, np.array([x]), t)[0]
    mine = law.drift(x[0], x[1], t)
    assert all(_close(m, float(b), 2.0) for m, b in zip(mine, batch, strict=True)), \
        (mine, batch)


@_settings(150)
@given(p=vectors(1), w=vectors(1), f=vectors(1),
       cruise=st.sampled_from([math.inf, 0.0]) | st.floats(0.01, 20.0),
       max_speed=st.sampled_from([None, 0.5, 5.0]), gain=st.floats(0.1, 10.0))
def test_the_float_follower_equals_the_batch_follower(p, w, f, cruise, max_speed, gain):
    from swarm.core.methods import FollowerParams

    law = agent_law.AgentLaw(GainsConfig(max_speed=max_speed), follower_gain=gain)
    batch = follow(FollowerParams(gain=gain), p, w, np.array([cruise]), f, max_speed)[0]
    mine = agent_law.follow(law, *p[0], *w[0], cruise, *f[0])
    scale = gain * float(np.abs(w - p).max()) + float(np.abs(f).max())
    assert all(_close(m, float(b), scale) for m, b in zip(mine, batch, strict=True)), \
        (mine, batch)


def _scenario(a, b, gains_, formation: bool):
    """paper-consensus (or -formation) on the graph (a, b) with gains_ as an agent flies."""
    n = len(b)
    data = load_scenario("paper-formation" if formation else "paper-consensus").model_dump()
    data.update(initial_positions=[[float(i), 0.0] for i in range(n)],
                formation_offsets=([[0.0, 4.0 * i - 2.0 * n] for i in range(n)]
                                   if formation else None))
    data["graph"] = {**data["graph"], "adjacency": a.tolist(), "pinning": b.tolist()}
    data["gains"] = gains_.model_dump()
    return scenario_from_dict(data)


@_settings(50)
@given(data=st.data())
def test_each_agents_control_step_from_received_states_equals_the_batch_row(data):
    """The agent's whole per-tick path (agent_logic.control_step on its memory and the
    AgentState payloads its in-neighbours published, as decoded) against the batch
    simulator's step, as the simulator runs it: a neighbour not heard counts as on target
    (e_j = v_j = 0) in both."""
    a, b = data.draw(graphs(max_n=5))
    n = len(b)
    sc = _scenario(a, b, data.draw(gains()), data.draw(st.booleans()))
    x, prev = data.draw(vectors(n)), data.draw(vectors(n))
    t = data.draw(st.floats(0.0, 30.0))
    heard = np.array(data.draw(st.lists(st.booleans(), min_size=n, max_size=n)))
    off = np.array(sc.offsets(), float)
    ref = np.where(heard[:, None], np.array(sc.reference, float), x - off)  # unheard: e = 0
    prev = np.where(heard[:, None], prev, 0.0)
    gains_ = agent_logic.agent_context(sc, 1).control_gains
    graph = agent_logic.graph_of(sc)
    with np.errstate(all="ignore"):
        batch = controller.swarm_control(graph, gains_, x, ref, off,
                                          dynamics.controller_drift(sc.dynamics, x, t),
                                          previous_jacobi=prev)
    _well_posed(batch, heard, gains_)
    states = {}
    for j in np.flatnonzero(heard) + 1:
        mem = replace(agent_logic.initial_memory(sc, j, x[j - 1]),
                      jacobi_term=tuple(prev[j - 1].tolist()))
        payload = agent_logic.state_payload(sc, j, mem, 1, t, x[j - 1])
        states[j] = decode(AgentState, payload, key_sender=j)
    e = x - ref - off
    for i in np.flatnonzero(heard) + 1:
        memory = agent_logic.initial_memory(sc, i, x[i - 1])
        after, one = agent_logic.control_step(sc, i, memory, t, tuple(x[i - 1].tolist()),
                                              states)
        law = memory.context.law
        f_i = law.drift(*x[i - 1].tolist(), t)
        _away_from_thresholds(one, batch, i - 1, law, e[i - 1], f_i)
        terms = float(np.abs(graph.h_matrix[i - 1]) @ np.abs(e).max(axis=1)
                      + np.abs(a[i - 1]) @ np.abs(prev).max(axis=1) + 2.0)
        _assert_row_equal(one, batch, i - 1, terms)
        assert after.jacobi_term == (one.v_x, one.v_y) and after.last_output is one
