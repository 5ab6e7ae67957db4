"""Unit tests of the plume server's loop (swarm.runtime.plume_loop) on the in-memory
transport and a fake clock: nothing before the epoch, readings for the agents fresh at
each sensing tick, late ticks skipped, truth, samples, the status line."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from swarm.app.scenarios import load_scenario
from swarm.core.errors import LinkError
from swarm.net.messages import AgentState, PlumeTruth, SensorReading
from swarm.net.transport import InMemoryBus, InMemoryTransport
from swarm.runtime.plume_loop import MAX_WAIT_S, PlumeLoop, PlumeServerConfig, Ticker
from swarm.sim.plume_engine import PlumeEngine

SCENARIO = load_scenario("plume-consensus")
SENSING_DT = 1.0 / SCENARIO.rates.sensing_hz  # 0.25 s
DOWNWIND = (10.0, 0.0)
UPWIND = (-30.0, 0.0)
STALENESS_S = 2.0


class FakeClock:
    """Sim time set by the test; wall seconds at time_scale."""

    def __init__(self, t: float, time_scale: float = 1.0) -> None:
        self.t = t
        self.time_scale = time_scale

    def now(self) -> float:
        return self.t

    def wall_seconds(self, sim_seconds: float) -> float:
        return sim_seconds / self.time_scale


class Rig:
    """A loop on an in-memory bus, an agent transport and what it hears."""

    def __init__(self, t: float = 0.0, **config) -> None:
        self.bus = InMemoryBus()
        self.clock = FakeClock(t, config.get("time_scale", 1.0))
        self.wall = [0.0]
        self.server = InMemoryTransport(self.bus, watch_all_alive=False)
        self.agents = InMemoryTransport(self.bus)
        cfg = PlumeServerConfig(position_staleness_s=STALENESS_S, truth_hz=1.0, **config)
        engine = PlumeEngine(SCENARIO)
        engine.warm_up()
        self.loop = PlumeLoop(cfg, engine, self.server, self.clock,
                              wall_clock=lambda: self.wall[0])
        self.loop.listen()
        self.readings: dict[int, list[SensorReading]] = {1: [], 2: []}
        for agent_id, sink in self.readings.items():
            self.agents.subscribe(self.agents.keys.sensor(agent_id), SensorReading, sink.append)
        self.truths: list[PlumeTruth] = []
        self.agents.subscribe(self.agents.keys.truth(), PlumeTruth, self.truths.append)
        self.seq = 0

    def publish(self, agent_id: int, stamp: float, position) -> None:
        self.seq += 1
        pos = [float(position[0]), float(position[1])]
        self.agents.publish_state(AgentState(
            sender=agent_id, agent_id=agent_id, seq=self.seq, stamp=stamp, position=pos,
            velocity=[0.0, 0.0], reference=pos, tracking_error=[0.0, 0.0]))

    def step_at(self, t: float) -> float:
        self.clock.t = t
        return self.loop.step()

    def close(self) -> None:
        self.agents.close()
        self.server.close()


@pytest.fixture
def rig():
    r = Rig()
    yield r
    r.close()


def test_before_the_epoch_only_the_liveliness_token_is_held():
    r = Rig(t=-3.0, time_scale=2.0)
    try:
        assert "plume" in r.agents.alive_roles()
        r.publish(1, -3.0, DOWNWIND)
        assert r.loop.step() == pytest.approx(1.5)  # 3 sim s at 2x: the wall s to t = 0
        assert r.loop.engine.time == 0.0
        assert r.readings[1] == [] and r.truths == []
        with pytest.raises(LinkError):
            r.agents.query_samples([[5.0, 0.0]])
        assert not r.loop.serving
    finally:
        r.close()


def test_each_fresh_agent_gets_one_reading_per_sensing_tick(rig):
    rig.publish(1, 0.0, DOWNWIND)
    rig.publish(2, 0.0, UPWIND)
    rig.step_at(0.0)
    for agent_id, pos in ((1, DOWNWIND), (2, UPWIND)):
        (reading,) = rig.readings[agent_id]
        assert (reading.agent_id, reading.sender, reading.seq, reading.stamp) == (agent_id, 0,
                                                                                  0, 0.0)
        assert reading.sampled_at == list(pos)
    rig.step_at(0.1)  # no tick due
    assert [len(v) for v in rig.readings.values()] == [1, 1]
    rig.step_at(SENSING_DT + 0.01)
    assert [r.seq for r in rig.readings[1]] == [0, 1]
    assert rig.readings[1][1].stamp == SENSING_DT
    assert rig.loop.readings_sent == 4 and rig.loop.ticks_skipped == 0
    assert rig.readings[2][-1].concentration < SCENARIO.sensor.threshold


def test_a_late_pass_skips_the_ticks_it_missed_and_steps_the_plume_through(rig):
    rig.publish(1, 0.0, DOWNWIND)
    rig.step_at(0.0)
    rig.step_at(4.5 * SENSING_DT)  # ticks 1, 2, 3 missed, tick 4 due
    assert [r.stamp for r in rig.readings[1]] == [0.0, 4 * SENSING_DT]
    assert rig.loop.ticks_skipped == 3
    engine = rig.loop.engine
    assert engine.time == pytest.approx(np.floor(4.5 * SENSING_DT / engine.dt) * engine.dt)


def test_an_agent_is_served_while_its_state_is_fresh_by_the_transports_rule(rig):
    rig.publish(1, 0.0, DOWNWIND)
    rig.publish(2, 0.5, UPWIND)
    rig.step_at(0.0)
    # At t = 2.0 agent 1's state is exactly STALENESS_S old: fresh (now - stamp <= s).
    rig.step_at(STALENESS_S)
    assert rig.readings[1][-1].stamp == STALENESS_S
    rig.step_at(STALENESS_S + SENSING_DT)
    assert rig.readings[1][-1].stamp == STALENESS_S  # stale now: no more readings
    assert rig.readings[2][-1].stamp == STALENESS_S + SENSING_DT
    rig.publish(1, 2.4, DOWNWIND)
    rig.step_at(STALENESS_S + 2 * SENSING_DT)
    assert rig.readings[1][-1].stamp == STALENESS_S + 2 * SENSING_DT


def test_truth_and_samples_are_served_from_t_zero(rig):
    rig.step_at(0.0)
    (truth,) = rig.truths
    assert (truth.seq, truth.stamp, truth.source) == (0, 0.0, list(SCENARIO.plume.source))
    assert len(truth.filaments) == rig.loop.engine.n_filaments() > 100
    centre, upwind = rig.agents.query_samples([[2.0, 0.0], list(UPWIND)])
    assert centre > SCENARIO.sensor.threshold and upwind == pytest.approx(0.0, abs=1e-9)
    rig.step_at(0.9)
    assert len(rig.truths) == 1  # truth_hz 1: the next at t = 1
    rig.step_at(1.0)
    assert [t.seq for t in rig.truths] == [0, 1] and rig.truths[1].stamp == 1.0


def test_a_truth_capped_to_fewer_filaments_is_subsampled():
    r = Rig(max_filaments_published=50)
    try:
        r.step_at(0.0)
        assert len(r.truths[0].filaments) == 50
    finally:
        r.close()


def test_the_wait_ends_at_the_next_thing_due(rig):
    rig.publish(1, 0.0, DOWNWIND)
    engine = rig.loop.engine
    wait = rig.step_at(0.03)
    # Next due: the plume step at 0.1 (sensing at 0.25, truth at 1.0).
    assert wait == pytest.approx(engine.dt - 0.03)
    assert 0.0 < wait <= MAX_WAIT_S


def test_run_returns_once_stopped(rig):
    stop = threading.Event()
    stop.set()
    rig.loop.run(stop)
    assert not rig.loop.serving  # no pass after the stop


def test_the_status_line_counts_what_was_served_and_dropped(rig):
    rig.publish(1, 0.0, DOWNWIND)
    rig.bus.put(rig.agents.keys.state(3), b"{not json")
    rig.step_at(0.0)
    line = rig.loop.status()
    assert "1 agents heard" in line and "1 readings sent" in line
    assert "not_json" in line


def test_status_is_logged_every_interval_of_wall_time(rig, caplog):
    caplog.set_level("INFO", logger="swarm.plume")
    rig.step_at(0.0)
    assert not any("agents heard" in m for m in caplog.messages)
    rig.wall[0] = 10.0
    rig.step_at(0.1)
    assert sum("agents heard" in m for m in caplog.messages) == 1


def test_ticker_skips_late_ticks_instead_of_bursting():
    ticker = Ticker(4.0)
    assert ticker.due(-0.1) is None
    assert ticker.due(0.0) == (0.0, 0)
    assert ticker.due(0.2) is None
    assert ticker.due(1.1) == (1.0, 3)
    assert ticker.next_t == 1.25


def test_a_bad_config_names_its_field():
    with pytest.raises(ValueError, match="truth_hz"):
        PlumeServerConfig(truth_hz=0.0)
    with pytest.raises(ValueError, match="bogus"):
        PlumeServerConfig(bogus=1)
