"""The declared source estimate through the launcher: state rows, the run's series,
summary.json and its printed line, the Foxglove scene, and replay from run.mcap."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from mcap.reader import make_reader

from swarm.app.recording import (
    ELLIPSE_POINTS,
    ESTIMATE_CREDIBLE,
    ESTIMATE_ENTITY,
    TOPIC_GRAPH,
    McapSink,
    Recorder,
    SwarmRecorder,
    declared_estimate,
    swarm_scene,
    world_point,
)
from swarm.app.replay import replay
from swarm.app.report import summary_lines
from swarm.app.rundir import run_result, summary_of
from swarm.app.scenarios import load_scenario, scenario_to_toml
from swarm.net.messages import AgentState

#: paper-consensus, short: its source (the evaluation target) is [10, 5] m.
SOURCE = np.array([10.0, 5.0])


@pytest.fixture(scope="module")
def scenario():
    sc = load_scenario("paper-consensus")
    return sc.model_copy(update={"duration_s": 4.0,
                                 "rates": sc.rates.model_copy(update={"record_hz": 10.0})})


def _state(agent_id: int, stamp: float, estimate=None, covariance=(1.0, 0.0, 1.0),
           radius: float = 1.0, origin: int | None = None) -> AgentState:
    fields = {} if estimate is None else {
        "estimate": list(estimate), "estimate_covariance": list(covariance),
        "credible_radius": radius, "estimate_origin": origin or agent_id,
        "estimate_stamp": stamp}
    return AgentState(agent_id=agent_id, sender=agent_id, seq=int(stamp * 100), stamp=stamp,
                      position=[0.0, float(agent_id)], velocity=[0.0, 0.0],
                      reference=[0.0, 0.0], tracking_error=[0.0, 0.0],
                      jacobi_term=[0.0, 0.0], **fields)


def _declaring_run() -> list[AgentState]:
    """Agent 1 declares nothing until 1 s, then [8, 5] m (radius 3 m), from 2 s
    [10.2, 5.1] m (radius 0.8 m); agent 2 never declares one. States every 0.5 s."""
    states = []
    for k in range(9):
        t = 0.5 * k
        one = (None if t < 1.0 else ((8.0, 5.0), 3.0) if t < 2.0 else ((10.2, 5.1), 0.8))
        states.append(_state(1, t) if one is None else _state(1, t, one[0], radius=one[1]))
        states.append(_state(2, t))
    return states


def _rows(states: list[AgentState]) -> Recorder:
    rows = Recorder()
    for msg in states:
        rows.on_state(msg)
    return rows


def test_rows_carry_each_states_declared_estimate_into_the_runs_series(scenario):
    result = run_result(scenario, _rows(_declaring_run()).arrays(), None)
    t = result.times
    assert result.estimate.shape == (t.size, 4, 2)  # paper-consensus flies 4 agents
    assert result.estimate_radius.shape == (t.size, 4)
    before, first, second = t < 1.0, (t >= 1.0) & (t < 2.0), t >= 2.0
    assert np.isnan(result.estimate[before, 0]).all()
    assert np.isinf(result.estimate_radius[before, 0]).all()
    assert (result.estimate[first, 0] == [8.0, 5.0]).all()
    assert (result.estimate_radius[first, 0] == 3.0).all()
    assert (result.estimate[second, 0] == [10.2, 5.1]).all()
    assert (result.estimate_radius[second, 0] == 0.8).all()
    # agent 2 never declares one, agents 3 and 4 are never heard
    assert np.isnan(result.estimate[:, 1:]).all() and np.isinf(result.estimate_radius[:, 1:]).all()


def test_summary_holds_the_swarms_estimate_at_the_end_and_when_it_settled(scenario):
    summary = summary_of(run_result(scenario, _rows(_declaring_run()).arrays(), None))
    assert summary["source_estimate"] == pytest.approx([10.2, 5.1])
    assert summary["estimate_error_m"] == pytest.approx(math.hypot(0.2, 0.1))
    assert summary["credible_radius_m"] == pytest.approx(0.8)
    assert summary["estimate_covers"] is True  # 0.22 m off, within its 0.8 m
    assert summary["estimate_time_s"] == pytest.approx(2.0)  # [8, 5] was 2 m off
    line = next(s for s in summary_lines(summary, "RUN", False) if "source_estimate" in s)
    assert "[10.20, 5.10] m: error 0.22 m, credible radius 0.80 m" in line
    assert "covers the source" in line and "within 1 m from 2.00 s" in line


def test_an_estimate_that_misses_the_source_says_so(scenario):
    states = [_state(1, 0.5 * k, (11.0, 5.0), radius=0.5) for k in range(9)]
    summary = summary_of(run_result(scenario, _rows(states).arrays(), None))
    assert summary["estimate_error_m"] == pytest.approx(1.0)
    assert summary["estimate_covers"] is False and summary["estimate_time_s"] == 0.0
    line = next(s for s in summary_lines(summary, "RUN", False) if "source_estimate" in s)
    assert "misses the source" in line


def test_a_run_without_estimates_has_none_fields_and_no_estimate_primitives(scenario):
    states = [_state(i, 0.5 * k) for k in range(9) for i in (1, 2)]
    result = run_result(scenario, _rows(states).arrays(), None)
    assert result.estimate is None and result.estimate_radius is None
    summary = summary_of(result)
    for key in ("source_estimate", "estimate_error_m", "credible_radius_m", "estimate_covers",
                "estimate_time_s"):
        assert summary[key] is None
    line = next(s for s in summary_lines(summary, "RUN", False) if "source_estimate" in s)
    assert "no agent declared one" in line
    latest = {1: states[-2], 2: states[-1]}
    assert declared_estimate(latest) is None
    scene = swarm_scene({1: [0.0, 1.0], 2: [0.0, 2.0]}, np.zeros((2, 2)), SOURCE, None, 0)
    assert [e["id"] for e in scene["entities"]] == ["graph"]
    assert [d["id"] for d in scene["deletions"]] == [ESTIMATE_ENTITY]  # none lingers


def _scene_entity(scene: dict, entity_id: str) -> dict:
    return next(e for e in scene["entities"] if e["id"] == entity_id)


def test_the_scene_draws_the_least_radius_estimate_and_its_credible_ellipse(tmp_path):
    """Through a SwarmRecorder into run.mcap, as `swarm view` serves it live."""
    covariance = np.array([4.0, 1.5, 1.0])  # m^2 [nn, ne, ee]: tilted
    clock = iter(1_800_000_000.0 + 0.2 * k for k in range(100))
    wire = SwarmRecorder([McapSink(tmp_path / "run.mcap")], np.zeros((3, 3)), np.zeros((3, 2)),
                         source=SOURCE, clock=lambda: next(clock))
    wire.on_state(_state(1, 1.0, (9.0, 4.0), radius=2.5))
    wire.on_state(_state(2, 1.0, (10.5, 5.5), covariance, radius=0.7))  # the least: drawn
    wire.on_state(_state(3, 1.0))  # none: it does not count
    wire.close()
    with open(tmp_path / "run.mcap", "rb") as fh:
        scenes = [json.loads(m.data) for _, c, m in make_reader(fh).iter_messages()
                  if c.topic == TOPIC_GRAPH]
    assert _scene_entity(scenes[0], ESTIMATE_ENTITY)["spheres"][0]["pose"]["position"] == \
        world_point([9.0, 4.0])  # agent 1's alone, first
    last = scenes[-1]
    graph = _scene_entity(last, "graph")
    assert graph["spheres"][0]["pose"]["position"] == world_point(SOURCE)  # the true source
    drawn = _scene_entity(last, ESTIMATE_ENTITY)
    (point,) = drawn["spheres"]
    assert point["pose"]["position"] == world_point([10.5, 5.5])
    assert point["color"] != graph["spheres"][0]["color"]
    (ring,) = drawn["lines"]
    assert ring["type"] == 1 and len(ring["points"]) == ELLIPSE_POINTS  # a closed line
    # Every vertex (world x north, y west) lies on the 95 % ellipse of the covariance:
    # Mahalanobis distance^2 = the chi-square(2) quantile, -2 ln(1 - 0.95).
    ne = np.array([[p["x"], -p["y"]] for p in ring["points"]]) - [10.5, 5.5]
    inverse = np.linalg.inv([[covariance[0], covariance[1]], [covariance[1], covariance[2]]])
    squared = np.einsum("ki,ij,kj->k", ne, inverse, ne)
    assert squared == pytest.approx(-2.0 * math.log(1.0 - ESTIMATE_CREDIBLE), rel=1e-9)
    # and spans it: its widest reach is the major semi-axis, sqrt(largest eigenvalue * q)
    reach = np.linalg.norm(ne, axis=1).max()
    largest = np.linalg.eigvalsh(np.linalg.inv(inverse)).max()
    assert reach == pytest.approx(math.sqrt(largest * -2.0 * math.log(0.05)), rel=1e-9)


def test_replay_rebuilds_the_estimate_series_from_run_mcap(tmp_path, scenario):
    clock = iter(1_800_000_000.0 + 0.05 * k for k in range(1000))
    wire = SwarmRecorder([McapSink(tmp_path / "run.mcap")], np.zeros((4, 4)), np.zeros((4, 2)),
                         clock=lambda: next(clock))
    wire.event("start", 0.0, scenario_toml=scenario_to_toml(scenario))
    states = _declaring_run()
    for msg in states:
        wire.on_state(msg)
    wire.event("end", 4.0, summary_extra={})
    wire.close()
    summary = replay(tmp_path / "run.mcap", tmp_path / "out", figures=False)
    live = summary_of(run_result(scenario, _rows(states).arrays(), None))
    for key in ("source_estimate", "estimate_error_m", "credible_radius_m", "estimate_covers",
                "estimate_time_s"):
        assert summary[key] == live[key]
    saved = np.load(tmp_path / "out" / "timeseries.npz")
    want = run_result(scenario, _rows(states).arrays(), None)
    np.testing.assert_array_equal(saved["estimate"], want.estimate)
    np.testing.assert_array_equal(saved["estimate_radius"], want.estimate_radius)
