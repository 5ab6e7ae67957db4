"""The agent process's real-time loop publishes its source estimate (no sockets).

The loop (swarm.runtime.agent_loop) is given an InMemoryTransport, the in-memory
vehicle link and a fake clock whose sleep advances that vehicle, as in
test_agent_loop.py; a stand-in plume server on the same bus puts a SensorReading for
the agent every sensing interval. After a few sensing instants the states the loop
publishes carry the declared estimate that agent_logic keeps, stepped at each instant.
"""

from __future__ import annotations

import math

import numpy as np
from test_agent_loop import VehicleClock  # the in-memory vehicle's time as the loop's clock

from swarm.app.scenarios import load_scenario
from swarm.mavlink.fake import InMemoryVehicleLink
from swarm.net.messages import AgentState, SensorReading
from swarm.net.transport import InMemoryBus, InMemoryTransport
from swarm.runtime.agent_loop import AgentLoop, AgentLoopOptions

T0 = -20.0  # sim s the vehicle boots at: the mission's t = 0 comes after its take-off
WIND = [1.0, 0.0]  # m/s, toward north


class PlumeServer:
    """Puts agent_id's reading every sensing interval from t = 0: a detection every other
    one, taken where the test says the agent is."""

    def __init__(self, bus: InMemoryBus, agent_id: int, period: float) -> None:
        self.transport = InMemoryTransport(bus, watch_all_alive=False)
        self.agent_id, self.period = agent_id, period
        self.seq, self.t_next = 0, 0.0
        self.at = [0.0, 0.0]

    def __call__(self, t: float) -> None:
        if t < self.t_next:
            return
        self.t_next = t + self.period
        self.seq += 1
        self.transport.publish_sensor(SensorReading(
            sender=0, seq=self.seq, stamp=t, agent_id=self.agent_id,
            concentration=0.2 if self.seq % 2 else 0.0, detected=bool(self.seq % 2),
            wind=WIND, sampled_at=self.at))


class StopAt:
    def __init__(self, clock: VehicleClock, t_stop: float) -> None:
        self.clock, self.t_stop = clock, t_stop

    def is_set(self) -> bool:
        return self.clock.now() >= self.t_stop


def test_a_loop_with_plume_readings_publishes_its_declared_estimate():
    sc = load_scenario("plume-consensus")
    sc = sc.model_copy(update={"rates": sc.rates.model_copy(
        update={"control_hz": 50.0, "physics_hz": 200.0})})
    aid = 2  # hears nobody: its estimate is its own
    bus = InMemoryBus()
    link = InMemoryVehicleLink(aid, start=tuple(sc.initial_positions[aid - 1]), t0=T0)
    link.open()
    server = PlumeServer(bus, aid, 1.0 / sc.rates.sensing_hz)
    states: list[AgentState] = []
    watcher = InMemoryTransport(bus)
    watcher.subscribe(watcher.keys.state(aid), AgentState, states.append)
    clock = VehicleClock(link, server)
    loop = AgentLoop(sc, aid, clock=clock, transport=InMemoryTransport(bus), vehicle=link,
                     rng=np.random.default_rng(np.random.SeedSequence([sc.seed, aid])),
                     options=AgentLoopOptions(heartbeat_timeout_s=5.0))
    assert loop.run(StopAt(clock, 4.6)) is True
    flown = [s for s in states if s.stamp >= 0.0]
    assert flown, "the loop published no state in flight"
    # before its first sensing instant an agent declares nothing; then every state has it
    declaring = [s for s in flown if s.credible_radius is not None]
    assert declaring and all(s.stamp >= 0.0 for s in declaring)
    assert len(declaring) >= len(flown) - 2
    last = declaring[-1]
    assert last.estimate_origin == aid and math.isfinite(last.credible_radius)
    # weighed at 1 Hz: the stamps of its updates at 0, 1, 2, ... s
    stamps = sorted({s.estimate_stamp for s in declaring})
    assert len(stamps) >= 4 and np.allclose(np.diff(stamps), 1.0, atol=0.05), stamps
    assert 4.0 - 0.05 <= last.estimate_stamp <= 4.6
    # the state carries the memory's declared estimate, and the estimate's own reading
    # (paper-consensus publishes none of its own)
    belief = loop.memory.estimate
    assert last.estimate == belief.declared.point[0].tolist()
    assert last.estimate_covariance[0] >= 0.0 and last.estimate_covariance[2] >= 0.0
    assert last.sampled_at == belief.reading_position[0].tolist()
    assert belief.instant >= 16  # sensing instants stepped (4 Hz over 4.6 s)
    watcher.close()
    server.transport.close()
