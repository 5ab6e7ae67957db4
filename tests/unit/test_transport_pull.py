"""Pulled subscriptions (swarm.net.transport): an agent's neighbour states, their
liveliness and its sensor readings wait until the reader reads them, and are then
admitted on the reader's thread, liveliness first; the latency figures say what they
measure. Pure: a Transport whose pulled samples wait in lists, on an InMemoryBus."""

from __future__ import annotations

import math
import threading
import time

import pytest

from swarm.net.messages import AgentState, SensorReading, encode
from swarm.net.transport import InMemoryBus, InMemoryTransport


class PullingTransport(InMemoryTransport):
    """InMemoryTransport whose pulled subscriptions hold what the bus delivers until
    ``_pump``, liveliness first, as ZenohTransport's rings do; put and arrival times
    are given by the test (``stamps``: key -> (put wall s, arrival wall s))."""

    def __init__(self, bus: InMemoryBus, **kw) -> None:
        self.held_alive: list[tuple] = []
        self.held_data: list[tuple] = []
        self.pumps: list[threading.Thread] = []
        self.stamps: dict[str, tuple[float, float]] = {}
        super().__init__(bus, **kw)

    def _raw_subscribe(self, key_expr, callback, timed=False, batch_s=None, pulled=False):
        if not pulled:
            return super()._raw_subscribe(key_expr, callback, timed, batch_s)

        def hold(key, payload):
            extra = self.stamps.get(key, ()) if timed else ()
            self.held_data.append((callback, (key, payload, *extra)))

        return self.bus.subscribe(key_expr, hold)

    def _raw_alive_subscribe(self, key_expr, callback, pulled=False):
        if not pulled:
            return super()._raw_alive_subscribe(key_expr, callback)
        return self.bus.subscribe_alive(
            key_expr, lambda key, alive: self.held_alive.append((callback, (key, alive))))

    def _pump(self) -> None:
        self.pumps.append(threading.current_thread())
        held, self.held_alive, self.held_data = (
            self.held_alive + self.held_data, [], [])
        for callback, args in held:
            callback(*args)


def state(agent_id: int = 2, seq: int = 0, stamp: float | None = None) -> AgentState:
    return AgentState(sender=agent_id, agent_id=agent_id, seq=seq,
                      stamp=seq * 0.02 if stamp is None else stamp, position=[1.0, 2.0],
                      velocity=[0.0, 0.0], reference=[0.0, 0.0], tracking_error=[1.0, 2.0])


@pytest.fixture
def bus() -> InMemoryBus:
    return InMemoryBus()


def test_states_wait_until_the_reader_reads_and_are_judged_on_its_thread(bus):
    reader = PullingTransport(bus, watch_all_alive=False)
    judged: list[threading.Thread] = []
    reader.sim_clock = lambda: judged.append(threading.current_thread()) or 10.0
    reader.subscribe_states([2])
    sender = InMemoryTransport(bus)
    for seq in range(3):
        sender.publish_state(state(seq=seq))
    assert judged == [] and reader.received == {}  # held, not yet admitted
    got = reader.latest_states(0.0, math.inf)
    assert got == {2: state(seq=2)}
    assert judged == [threading.current_thread()] * 3  # each judged, in order, here
    assert reader.received == {"state": 3} and reader.dropped == {}


def test_the_admission_rules_hold_for_pulled_states(bus):
    reader = PullingTransport(bus, watch_all_alive=False)
    reader.sim_clock = lambda: 1.0
    reader.subscribe_states([2])
    key = reader.keys.state(2)
    bus.put(key, encode(state(seq=5)))
    bus.put(key, encode(state(seq=4)))  # older than the one held
    bus.put(key, encode(state(3, seq=6)))  # agent 3's state on agent 2's key
    bus.put(key, encode(state(seq=7, stamp=9.0)))  # 8 s after the reader's clock
    bus.put(key, b"{not json")
    bus.put(reader.keys.state(9), encode(state(9, seq=1)))  # not a neighbour: never held
    assert reader.latest_states(1.0, 1.0) == {2: state(seq=5)}
    assert reader.dropped == {"out_of_order": 1, "spoofed": 1, "future_stamp": 1,
                              "not_json": 1}
    # Staleness is judged at the reader's now, as before.
    assert reader.latest_states(5.0, 1.0) == {}


def test_a_neighbours_restart_is_taken_in_before_the_states_held_with_it(bus):
    """The token re-declared and its seq 0 both waiting: the restart is known first, so
    seq 0 replaces the seq 40 held instead of being dropped as out of order."""
    reader = PullingTransport(bus, watch_all_alive=False, reset_after_s=60.0)
    reader.subscribe_states([2])
    old = InMemoryTransport(bus)
    old.declare_alive(2)
    old.publish_state(state(seq=40))
    assert reader.latest_states(0.0, math.inf)[2].seq == 40
    old.close()
    new = InMemoryTransport(bus)
    new.publish_state(state(seq=0))  # queued before its token here, as a race may have it
    new.declare_alive(2)
    assert reader.latest_states(0.0, math.inf) == {2: state(seq=0)}
    assert reader.dropped == {}


def test_alive_members_and_the_sensor_are_taken_in_when_read(bus):
    reader = PullingTransport(bus, watch_all_alive=False)
    reader.watch_alive([4])
    reader.subscribe_sensor(2)
    member = InMemoryTransport(bus)
    member.declare_alive(4)
    member.publish_sensor(SensorReading(sender=0, seq=0, stamp=0.5, agent_id=2,
                                        concentration=0.1, detected=True, wind=[1.0, 0.0],
                                        sampled_at=[0.0, 0.0]))
    assert reader.held_alive and reader.held_data
    pumps = len(reader.pumps)
    assert reader.alive_members() == {4}
    assert reader.latest_sensor().concentration == 0.1
    assert len(reader.pumps) == pumps + 2
    member.withdraw_alive(4)
    assert reader.alive_members() == set()


def test_latencies_put_to_accepted_include_the_wait_and_put_to_arrived_does_not(bus):
    reader = PullingTransport(bus, watch_all_alive=False)
    reader.subscribe_states([2])
    reader.latency_clock = lambda: 0.25  # sim s at the read
    key = reader.keys.state(2)
    sender = InMemoryTransport(bus)
    sender.publish_state(state(seq=1, stamp=0.2))  # before latencies are measured
    reader.latest_states(0.0, math.inf)
    put_wall = time.time() - 0.5
    reader.stamps[key] = (put_wall, put_wall + 0.001)  # 1 ms on the network
    sender.publish_state(state(seq=2, stamp=0.2))
    reader.latest_states(0.0, math.inf)
    # both states 0.05 s old at the read (to the histogram's 0.1 ms bin)
    assert reader.state_latencies.count == 2
    assert reader.state_latencies.max == pytest.approx(0.05)
    assert reader.state_latencies.percentile(50) == pytest.approx(0.05, abs=1e-4)
    # The untimed first state has neither; the second waited ~0.5 s for the read.
    assert reader.put_latencies.count == 1 and reader.put_latencies.max >= 0.5
    assert reader.arrival_latencies.count == 1
    assert reader.arrival_latencies.max == pytest.approx(0.001, abs=1e-6)
