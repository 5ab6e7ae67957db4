"""The ranked graph policy (swarm.core.membership), the controller across a switch,
agent dropout in the batch simulator, and their configuration."""

from __future__ import annotations

import itertools
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swarm.app.scenarios import load_scenario, with_agents
from swarm.core import controller
from swarm.core.config import scenario_from_dict
from swarm.core.errors import ConfigError, GraphError
from swarm.core.membership import (
    SilentMembers,
    candidate_adjacency,
    ranked_graph,
    ranked_in_neighbours,
    ranked_pinned,
)
from swarm.runtime import agent_logic
from swarm.sim.simulator import simulate


def test_ranked_rows_hear_the_nearest_alive_predecessors():
    alive = {1, 3, 4, 6, 7}
    assert ranked_in_neighbours(7, alive, 2) == (4, 6)
    assert ranked_in_neighbours(4, alive, 2) == (1, 3)
    assert ranked_in_neighbours(3, alive, 5) == (1,)
    assert ranked_in_neighbours(1, alive, 2) == ()
    assert ranked_pinned(1, alive) and not ranked_pinned(3, alive)
    assert ranked_pinned(3, {3, 4})  # 1 and 2 gone: 3 takes the pinning
    with pytest.raises(GraphError, match="graph.k"):
        ranked_in_neighbours(3, alive, 0)


@settings(max_examples=200, deadline=None)
@given(n=st.integers(1, 12), k=st.integers(1, 4), data=st.data())
def test_every_ranked_graph_keeps_a_spanning_tree_from_the_leader(n, k, data):
    alive = data.draw(st.sets(st.integers(1, n), min_size=1))
    g = ranked_graph(n, alive, k)
    assert g.unreachable_from_leader() == []  # H nonsingular, whoever is alive
    assert g.is_dag()
    assert np.all(g.adjacency <= candidate_adjacency(n))  # the ACL grants every edge
    pinned_alive = [i + 1 for i in np.flatnonzero(g.pinning) if i + 1 in alive]
    assert pinned_alive == [min(alive)]  # exactly one pinned member: the lowest
    for i in alive:
        assert g.adjacency[:, i - 1].sum() == 0 or i in alive
    for dead in set(range(1, n + 1)) - alive:
        assert g.adjacency[:, dead - 1].sum() == 0, "nobody hears a dead agent"


def test_split_views_each_pin_their_own_part():
    # Agents 3 and 4 cannot see 1 and 2 (a network split): each part has a pinned member.
    left, right = {1, 2}, {3, 4}
    assert ranked_pinned(1, left) and ranked_pinned(3, right)
    assert ranked_in_neighbours(4, right, 2) == (3,)


def test_the_agent_row_reforms_from_membership():
    sc = load_scenario("plume-switching")
    ctx = agent_logic.agent_context(sc, 4)
    assert ctx.neighbour_ids == (2, 3) and ctx.h_ii == 2.0
    after = agent_logic.reformed_context(ctx, sc, {1, 3, 4})  # 2 left
    assert after.neighbour_ids == (1, 3) and after.h_ii == 2.0
    alone = agent_logic.reformed_context(ctx, sc, {4})
    assert alone.neighbour_ids == () and alone.h_ii == 1.0  # pinned: hears the leader
    assert agent_logic.reformed_context(after, sc, {1, 3, 4}) is after  # unchanged
    fixed = load_scenario("plume-consensus")
    ctx_f = agent_logic.agent_context(fixed, 4)
    assert agent_logic.reformed_context(ctx_f, fixed, {4}) is ctx_f
    assert agent_logic.candidate_ids(sc, 4) == [1, 2, 3]
    assert agent_logic.candidate_ids(fixed, 4) == [3]


def _ranked(data: dict, k: int = 2) -> dict:
    return {**data, "graph": {"policy": "ranked", "k": k}}


def test_ranked_config_fills_and_checks_its_matrices():
    base = load_scenario("plume-consensus").model_dump()
    sc = scenario_from_dict(_ranked(base, 1))
    assert sc.graph.adjacency == [[0, 0, 0, 0], [1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0]]
    assert sc.graph.pinning == [1, 0, 0, 0]
    bad = {**base, "graph": {"policy": "ranked", "pinning": [1, 1, 0, 0]}}
    with pytest.raises(ConfigError, match="graph.pinning: with policy 'ranked'"):
        scenario_from_dict(bad)
    with pytest.raises(ConfigError, match="graph.k"):
        scenario_from_dict({**base, "graph": {"policy": "ranked", "k": 0}})
    with pytest.raises(ConfigError, match="graph.adjacency and graph.pinning"):
        scenario_from_dict({**base, "graph": {"policy": "fixed"}})
    with pytest.raises(ConfigError, match="dropout.count"):
        scenario_from_dict({**base, "dropout": {"count": 4}})
    with pytest.raises(ConfigError, match="window_s"):
        scenario_from_dict({**base, "dropout": {"count": 1, "window_s": [50, 10]}})
    resized = with_agents(sc, 9)
    assert resized.graph.policy == "ranked"
    assert np.array_equal(resized.graph.adjacency, ranked_graph(9, range(1, 10), 1).adjacency)


def test_a_switch_never_spikes_the_command_and_the_swarm_converges_after_it():
    # Control layer alone (fixed reference), 6 agents on the ranked graph; at the
    # switch agents 1 and 4 leave. The command stays within the saturation at every
    # tick, and the survivors converge to the reference after the switch.
    sc = load_scenario("paper-consensus")
    data = sc.model_dump()
    rng = np.random.default_rng(3)
    data.update(initial_positions=(rng.uniform(-20, 20, (6, 2))).tolist(),
                formation_offsets=None, duration_s=40.0)
    data = _ranked(data, 2)
    data["gains"] = {**data["gains"], "max_speed": 3.0, "inverse": "distributed"}
    before = scenario_from_dict(data)
    gains = before.gains
    n = 6
    x = np.array(before.initial_positions, float)
    ref = np.tile(np.array(before.reference, float), (n, 1))
    jac = np.zeros((n, 2))
    dt = 1.0 / before.rates.control_hz
    alive = set(range(1, n + 1))
    worst_after = []
    for step in range(int(40.0 / dt)):
        if step == int(10.0 / dt):
            alive -= {1, 4}
        g = ranked_graph(n, alive, 2)
        out = controller.swarm_control(g, gains, x, ref, np.zeros((n, 2)), np.zeros((n, 2)),
                                       previous_jacobi=jac)
        speeds = np.linalg.norm(out.u, axis=1)
        assert speeds.max() <= gains.max_speed * (1 + 1e-9), (step, speeds)
        live = [i - 1 for i in sorted(alive)]
        jac = out.jacobi_term
        x = x.copy()
        x[live] += out.u[live] * dt  # the dead do not move
        if step * dt > 10.0:
            worst_after.append(np.linalg.norm(x[live] - ref[live], axis=1).max())
    assert worst_after[-1] < 0.01, worst_after[-1]


@pytest.mark.parametrize("policy", ["fixed", "ranked"])
def test_batch_dropout_fails_the_pinned_agent_and_keeps_the_other_draws(policy):
    base = load_scenario("plume-consensus+").model_dump()
    base["duration_s"] = 60.0
    if policy == "ranked":
        base = _ranked(base)
    calm = simulate(scenario_from_dict(base))
    hit = simulate(scenario_from_dict({**base, "dropout": {"count": 1, "window_s": [10, 20],
                                                         "target": "pinned"}}))
    failed = np.flatnonzero(np.isfinite(hit.failed_at))
    assert failed.size == 1
    who, at = int(failed[0]), float(hit.failed_at[failed[0]])
    assert 10.0 <= at <= 20.0
    graph = scenario_from_dict(base).graph
    assert graph.pinning[who] > 0  # the pinned one (agent 1 in both graphs)
    # Up to the failure the run is the calm one: the dropout stream is its own.
    before = hit.times < at - 0.2
    assert np.array_equal(hit.positions[before], calm.positions[before])
    # The failed agent holds where it was; the survivors go on.
    after = hit.times > at + 0.2
    held = hit.positions[after, who]
    assert np.allclose(held, held[0])
    assert hit.survivors.tolist() == [i != who for i in range(4)]
    assert np.all(hit.u[after, who] == 0.0)
    final = np.linalg.norm(hit.positions[-1] - hit.source, axis=1)
    assert all(final[i] < 2.0 for i in range(4) if i != who), final


def test_dropout_draws_are_deterministic_for_a_seed():
    base = load_scenario("plume-switching").model_dump()
    base.update(duration_s=40.0, dropout={"count": 2, "window_s": [5, 30]})
    a = simulate(scenario_from_dict(base), record=False)
    b = simulate(scenario_from_dict(base), record=False)
    assert np.array_equal(a.failed_at, b.failed_at)
    assert np.isfinite(a.failed_at).sum() == 2
    assert list(itertools.compress(range(4), np.isfinite(a.failed_at)))


def test_watch_alive_reports_candidates_coming_and_going():
    from swarm.net.transport import InMemoryBus, InMemoryTransport

    bus = InMemoryBus()
    watcher = InMemoryTransport(bus, watch_all_alive=False)
    one, two = InMemoryTransport(bus), InMemoryTransport(bus)
    one.declare_alive(1)  # before the watch: seen through the history
    watcher.watch_alive([1, 2])
    assert watcher.alive_members() == {1}
    two.declare_alive(2)
    assert watcher.alive_members() == {1, 2}
    one.close()  # a member that dies takes its token with it
    assert watcher.alive_members() == {2}
    watcher.watch_alive([2])  # watching again adds nothing
    two.withdraw_alive(2)
    assert watcher.alive_members() == set()
    for t in (watcher, two):
        t.close()


def test_in_process_agents_reform_when_the_pinned_agent_dies_and_converge():
    """The agent logic as the agent process runs it (reformed_context each tick from the
    alive set), control layer alone: the root dies at 10 s, agent 2 takes the pinning,
    agents 3 and 4 re-form, and the survivors converge on the reference."""
    from swarm.core import dynamics

    data = load_scenario("paper-consensus").model_dump()
    data.update(formation_offsets=None)
    sc = scenario_from_dict(_ranked(data, 2))
    n = sc.n_agents
    x = np.array(sc.initial_positions, float)
    v = np.zeros((n, 2))
    mem = {i: agent_logic.initial_memory(sc, i, x[i - 1]) for i in range(1, n + 1)}
    published: dict[int, object] = {}
    dt, sub = 0.01, 10
    u = np.zeros((n, 2))
    alive = set(range(1, n + 1))
    rows = {}
    for k in range(int(40.0 / dt)):
        t = k * dt
        if t >= 10.0:
            alive.discard(1)
            u[0] = 0.0
        new_pub = {}
        for i in sorted(alive):
            mem[i] = replace(mem[i], context=agent_logic.reformed_context(mem[i].context, sc,
                                                                         alive))
            rows[i] = (mem[i].context.neighbour_ids, mem[i].context.h_ii)
            nbrs = {j: published[j] for j in mem[i].context.neighbour_ids if j in published}
            mem[i], out = agent_logic.control_step(sc, i, mem[i], t, x[i - 1], nbrs)
            assert np.linalg.norm(out.u[0]) <= sc.gains.max_speed * (1 + 1e-9)
            u[i - 1] = out.u[0]
            new_pub[i] = agent_logic.state_message(sc, i, mem[i], k, t, x[i - 1])
        published = new_pub
        for s in range(sub):
            x_new, v = dynamics.step(sc.dynamics, x, v, u, t + s * dt / sub, dt / sub)
            if 1 not in alive:
                x_new[0], v[0] = x[0], 0.0
            x = x_new
    assert rows[2] == ((), 1.0) and rows[3] == ((2,), 1.0) and rows[4] == ((2, 3), 2.0)
    err = np.linalg.norm(x[1:] - np.array(sc.reference), axis=1)
    assert err.max() < 0.05, err


def test_a_launch_counts_the_dead_and_the_absent_out_of_its_figures():
    from swarm.app.launcher import absent_ids, failed_times, lost_agents

    deaths = [{"process": "agent1", "at_s": 8.1}, {"process": "vehicles", "at_s": 9.0},
              {"process": "agent3", "at_s": 3.0}, {"process": "agent3", "at_s": 16.2}]
    states = {1: None, 3: None, 4: None}  # agent 2 was never heard
    lost = lost_agents(4, states, deaths, ["agent1", "agent3", "vehicles"])
    assert lost == {1: 8.1, 2: 0.0, 3: 16.2}
    assert failed_times(4, lost).tolist() == [8.1, 0.0, 16.2, np.inf]
    assert lost_agents(4, {1: 0, 2: 0, 3: 0, 4: 0}, deaths, []) == {}
    assert absent_ids("2,4", 4) == {2, 4} and absent_ids(None, 4) == set()
    for text, match in (("5", r"--absent: agent\(s\) \[5\] not in"), ("1-4", "leaves no"),
                        ("x", "--absent: not an id"), ("2,2", "--absent: ids repeat")):
        with pytest.raises(ConfigError, match=match):
            absent_ids(text, 4)


def _sharing(name: str, share: bool = True, **graph) -> object:
    data = load_scenario(name).model_dump()
    data["method"]["paper_plus"]["share_both_ways"] = share
    if graph:
        data["graph"] = graph
    return scenario_from_dict(data)


def test_a_decision_layer_that_hears_both_ways_keeps_the_control_row():
    from swarm.app.credentials_cli import acl_adjacency

    sc = _sharing("plume-consensus+")  # the paper's graph: agent 2 hears nobody
    ctx = agent_logic.agent_context(sc, 2)
    assert ctx.neighbour_ids == () and ctx.decision_ids == (3,)  # 3 hears 2
    assert ctx.heard_ids == (3,)
    ctx3 = agent_logic.agent_context(sc, 3)
    assert ctx3.neighbour_ids == (2,) and ctx3.decision_ids == (1, 2, 4)
    acl = acl_adjacency(sc)
    assert np.array_equal(acl, acl.T) and acl[1, 2] == 1.0  # 2 may read 3 now
    plain = _sharing("plume-consensus+", share=False)
    assert agent_logic.agent_context(plain, 2).decision_ids is None
    assert not np.array_equal(acl_adjacency(plain), acl_adjacency(plain).T)
    ranked = _sharing("plume-consensus+", policy="ranked", k=1)
    root = agent_logic.agent_context(ranked, 1)
    assert root.neighbour_ids == () and root.decision_ids == (2,)
    after = agent_logic.reformed_context(root, ranked, {1, 3, 4})  # 2 left: 3 hears 1
    assert after.decision_ids == (3,) and after.neighbour_ids == ()
    assert agent_logic.candidate_ids(ranked, 2) == [1, 3, 4]
    assert np.array_equal(acl_adjacency(ranked), np.ones((4, 4)) - np.eye(4))


def test_the_batch_decision_hears_out_neighbours_only_when_asked():
    # paper-consensus+ on plume-consensus+'s starts: the decision of agent 2 (hearing
    # nobody) changes once it hears agent 3; the paper-exact method is untouched.
    base = _sharing("plume-consensus+", share=False).model_dump()
    base["duration_s"] = 30.0
    plain = simulate(scenario_from_dict(base))
    shared = simulate(_sharing("plume-consensus+").model_copy(update={"duration_s": 30.0}))
    assert not np.array_equal(plain.references[:, 1], shared.references[:, 1])


def test_a_member_heard_then_silent_leaves_the_graph_and_returns_when_heard_again():
    silence = SilentMembers(3.0)
    # Never heard yet (agents declare their token before their vehicle answers): not silent.
    assert silence.update(0.0, {1, 2}, set()) == frozenset()
    assert silence.update(10.0, {1, 2}, set()) == frozenset()
    assert silence.update(11.0, {1, 2}, {1, 2}) == frozenset()
    assert silence.update(13.9, {1, 2}, {2}) == frozenset()
    assert silence.update(14.1, {1, 2}, {2}) == {1}
    # The silent pinned agent is out of agent 2's graph: 2 pins itself and hears nobody.
    sc = scenario_from_dict(_ranked(load_scenario("plume-consensus").model_dump(), 1))
    row = agent_logic.reformed_context(agent_logic.agent_context(sc, 2), sc, {1, 2, 3, 4} - {1})
    assert row.neighbour_ids == () and row.h_ii == 1.0
    assert silence.update(15.0, {1, 2}, {1, 2}) == frozenset()  # heard again: back
    # An id no longer watched is forgotten; watched again, it is "never heard" again.
    silence.update(16.0, {2}, {2})
    assert silence.update(30.0, {1, 2}, {2}) == frozenset()
    with pytest.raises(GraphError, match="silent_after_s"):
        SilentMembers(0.0)
