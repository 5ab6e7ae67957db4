"""The agent's real-time loop (swarm.runtime.agent_loop), driven without a socket.

The loop is given an InMemoryTransport on a shared InMemoryBus (peers publish on the
same bus), the in-memory vehicle link (the simulated vehicle's own state machine and
physics, fed the bytes the link packs) and a fake clock whose sleep advances that
vehicle: sim time is the vehicle's, so a run of many seconds takes a fraction of one.
"""

from __future__ import annotations

import logging
import math
import time

import numpy as np
import pytest

from swarm.app.scenarios import load_scenario
from swarm.mavlink.fake import InMemoryVehicleLink
from swarm.net.transport import InMemoryBus, InMemoryTransport
from swarm.runtime import agent_logic
from swarm.runtime.agent_loop import AgentLoop, AgentLoopOptions

#: Sim s the test vehicles boot at: the launch's t = 0 comes after the take-off (as a
#: launch's start-up delay has it), so the mission's times below start at 0.
T0 = -20.0


class VehicleClock:
    """The in-memory vehicle's sim time as the loop's clock: sleeping advances the vehicle
    (and calls `on_time(t)` first, where a test publishes its peers' states)."""

    time_scale = 1.0

    def __init__(self, link: InMemoryVehicleLink, on_time=None) -> None:
        self.link = link
        self.on_time = on_time

    def now(self) -> float:
        return self.link.now()

    def wall_seconds(self, sim_seconds: float) -> float:
        return sim_seconds

    def sleep_until(self, sim_t: float) -> None:
        if sim_t > self.link.now():
            self.link.advance_to(sim_t)
        if self.on_time is not None:
            self.on_time(self.link.now())


class CuttableLink(InMemoryVehicleLink):
    """The in-memory link whose downlink (vehicle -> agent) can be cut: a lost vehicle."""

    cut = False

    def _deliver(self, packets: list[bytes]) -> None:
        if not self.cut:
            super()._deliver(packets)


class StopAt:
    """A stop flag that is set from sim time t_stop on (or when set() is called)."""

    def __init__(self, clock: VehicleClock, t_stop: float = math.inf) -> None:
        self.clock, self.t_stop, self.forced = clock, t_stop, False

    def set(self) -> None:
        self.forced = True

    def is_set(self) -> bool:
        return self.forced or self.clock.now() >= self.t_stop


def _scenario(name: str, control_hz: float = 50.0):
    """A built-in scenario at a control rate the in-memory vehicle's 200 Hz can follow."""
    sc = load_scenario(name)
    return sc.model_copy(update={"rates": sc.rates.model_copy(
        update={"control_hz": control_hz, "physics_hz": 200.0})})


def _loop(sc, aid: int, *, bus: InMemoryBus | None = None, link=None, on_time=None,
          options: AgentLoopOptions | None = None, transport=None, before_arming=None):
    link = link or InMemoryVehicleLink(aid, start=tuple(sc.initial_positions[aid - 1]),
                                       t0=T0)
    link.open()
    clock = VehicleClock(link, on_time)
    transport = transport or InMemoryTransport(bus or InMemoryBus())
    loop = AgentLoop(sc, aid, clock=clock, transport=transport, vehicle=link,
                     rng=np.random.default_rng(np.random.SeedSequence([sc.seed, aid])),
                     options=options or AgentLoopOptions(heartbeat_timeout_s=5.0),
                     before_arming=before_arming)
    return loop, link, clock


class _Peer:
    """Other agents on the bus: each publishes a real state (agent_logic's payload) at its
    start position while `speaking(j, t)` says so, and holds its liveliness token."""

    def __init__(self, sc, bus: InMemoryBus, ids, speaking=lambda j, t: True) -> None:
        self.sc, self.speaking = sc, speaking
        self.transport = InMemoryTransport(bus)
        self.memory = {j: agent_logic.initial_memory(sc, j, self._at(j)) for j in ids}
        self.seq = {j: 0 for j in ids}
        for j in ids:
            self.transport.declare_alive(j)
        self.last_t = -math.inf

    def _at(self, j: int) -> np.ndarray:
        return np.array(self.sc.initial_positions[j - 1], float)

    def __call__(self, t: float) -> None:
        if t - self.last_t < 0.02:  # at 50 Hz, as their own loops would
            return
        self.last_t = t
        for j in self.memory:
            if self.speaking(j, t):
                self.seq[j] += 1
                self.transport.publish_state_payload(j, agent_logic.state_payload(
                    self.sc, j, self.memory[j], self.seq[j], t, self._at(j)))


def _messages(caplog) -> list[str]:
    return [r.getMessage() for r in caplog.records if r.name == "swarm.agent"]


def test_a_lone_pinned_agent_takes_off_flies_to_the_reference_lands_and_is_disarmed():
    sc = _scenario("paper-consensus")
    loop, link, clock = _loop(sc, 2)  # agent 2 hears only the virtual leader
    watcher = InMemoryTransport(loop.transport.bus)
    watcher.subscribe_states([2])
    heights: list[float] = []
    clock.on_time = lambda t: heights.append(-link.vehicle_model.z)
    assert loop.run(StopAt(clock, 20.0)) is True
    last = watcher.latest_states(clock.now(), 1e6)[2]
    model = link.vehicle_model
    start_error = np.linalg.norm(np.array(sc.initial_positions[1]) - np.array(sc.reference))
    # the agent flew in the swarm frame: its last state's position is at the reference
    assert start_error > 40.0 and np.linalg.norm(np.array(last.position) - sc.reference) < 1.0
    assert last.seq == loop.seq - 1 and last.altitude == pytest.approx(5.0, abs=0.3)
    assert abs(loop.stats.ticks_flown - (20.0 - loop.t_first_tick) * 50.0) <= 2
    assert max(heights) == pytest.approx(sc.vehicle.altitude_m, abs=0.5)
    assert model.landed and not model.armed and model.z == pytest.approx(0.0, abs=0.05)
    assert loop.flight.landed_and_disarmed and loop.stats_report()["landed_and_disarmed"]
    assert loop.stats.overruns == 0


def test_a_neighbour_going_silent_is_treated_as_gone_and_heard_again_when_back(caplog):
    caplog.set_level(logging.INFO, logger="swarm.agent")
    sc = _scenario("paper-consensus")
    bus = InMemoryBus()
    peer = _Peer(sc, bus, [2], speaking=lambda j, t: not 2.0 <= t < 4.0)
    loop, _, clock = _loop(sc, 3, bus=bus, on_time=peer)  # agent 3 hears agent 2
    assert loop.run(StopAt(clock, 6.0))
    text = _messages(caplog)
    events = [m for m in text if "neighbour 2" in m]
    assert events[0] == "agent 3: neighbour 2 is heard", events
    assert events[1].startswith("agent 3: neighbour 2 is silent (stale > 1.0 s)"), events
    assert events[2] == "agent 3: neighbour 2 is heard", events
    assert len(events) == 3, events


def test_a_lost_vehicle_withdraws_the_agent_and_its_return_brings_it_back(caplog):
    caplog.set_level(logging.INFO, logger="swarm.agent")
    sc = _scenario("paper-consensus")
    bus = InMemoryBus()
    link = CuttableLink(2, start=tuple(sc.initial_positions[1]), t0=T0)
    observer = InMemoryTransport(bus)
    observer.watch_alive([2])
    observer.subscribe_states([2])
    seen: list[tuple[float, bool, int]] = []  # (t, alive, states heard so far)

    def on_time(t: float) -> None:
        link.cut = 3.0 <= t < 6.0
        seen.append((t, 2 in observer.alive_members(), observer.received.get("state", 0)))

    loop, _, clock = _loop(sc, 2, bus=bus, link=link, on_time=on_time,
                           options=AgentLoopOptions(heartbeat_timeout_s=5.0,
                                                    vehicle_timeout_s=0.5))
    assert loop.run(StopAt(clock, 9.0)) is True
    text = _messages(caplog)
    assert any("vehicle silent for > 0.5 s" in m for m in text), text
    assert "agent 2: vehicle is back" in text
    absent = [t for t, alive, _ in seen if not alive and t > 1.0]
    assert absent and 3.5 <= min(absent) <= 3.7 and 6.0 <= max(absent) <= 6.2, absent
    during = [n for t, _, n in seen if 3.7 <= t <= 6.0]
    assert during[-1] - during[0] <= 1  # nothing published while the vehicle was lost
    after = [n for t, _, n in seen if t >= 7.0]
    assert after[-1] - after[0] > 50  # and publishing again once it was back


def test_a_vehicle_restarted_faster_than_the_loss_timeout_is_taken_up_again(caplog):
    # Its process killed and restarted within 1 s (a supervisor's quick restart): never
    # judged lost, it comes back disarmed on the ground. The gap in its telemetry tells
    # that from a pilot's landing, and the agent flies the whole take-off again.
    caplog.set_level(logging.INFO, logger="swarm.agent")
    sc = _scenario("paper-consensus")
    link = CuttableLink(2, start=tuple(sc.initial_positions[1]), t0=T0)
    restarted: list[float] = []

    def on_time(t: float) -> None:
        link.cut = 3.0 <= t < 4.0
        if t >= 4.0 and not restarted:
            restarted.append(t)
            link.close()
            link.open()  # a new vehicle process: on the ground, disarmed

    loop, _, clock = _loop(sc, 2, link=link, on_time=on_time,
                           options=AgentLoopOptions(heartbeat_timeout_s=5.0,
                                                    vehicle_timeout_s=3.0))
    assert loop.run(StopAt(clock, 25.0)) is True
    text = _messages(caplog)
    assert not any("vehicle silent for" in m for m in text), text  # never judged lost
    assert any("right after a gap in its telemetry: it restarted" in m for m in text), text
    assert any("vehicle re-armed, taken off and in OFFBOARD" in m for m in text), text
    assert not any("not taking it up again" in m for m in text), text
    assert loop.flight.landed_and_disarmed  # and landed at the end as asked


def test_a_vehicle_lost_at_exit_is_not_commanded_and_reported():
    sc = _scenario("paper-consensus")
    link = CuttableLink(2, start=tuple(sc.initial_positions[1]), t0=T0)

    def on_time(t: float) -> None:
        link.cut = t >= 2.0

    loop, _, clock = _loop(sc, 2, link=link, on_time=on_time,
                           options=AgentLoopOptions(heartbeat_timeout_s=5.0,
                                                    vehicle_timeout_s=0.5))
    assert loop.run(StopAt(clock, 4.0)) is False
    assert link.vehicle_model.armed  # not disarmed: it was not heard, so not commanded


def test_a_ranked_graph_re_forms_when_a_member_leaves_and_when_it_returns(caplog):
    caplog.set_level(logging.INFO, logger="swarm.agent")
    sc = _scenario("plume-switching")
    bus = InMemoryBus()
    peer = _Peer(sc, bus, [1, 2])
    rows: list[tuple[float, tuple[int, ...]]] = []

    def on_time(t: float) -> None:
        peer(t)
        if 3.0 <= t and 2 in peer.memory:  # agent 2 dies: its token goes
            peer.transport.withdraw_alive(2)
            del peer.memory[2]
        if t >= 6.0 and 2 not in peer.memory:  # and it restarts
            peer.memory[2] = agent_logic.initial_memory(sc, 2, peer._at(2))
            peer.seq[2] = 0
            peer.transport.declare_alive(2)
        rows.append((t, loop.context.neighbour_ids))

    loop, _, clock = _loop(sc, 3, bus=bus, on_time=on_time)
    assert loop.run(StopAt(clock, 9.0))
    assert loop.context.neighbour_ids == (1, 2)
    during = {row for t, row in rows if 3.2 <= t < 6.0}
    assert during == {(1,)}, during
    text = _messages(caplog)
    reformed = [m for m in text if "graph re-formed" in m]
    assert any(m.startswith("agent 3: graph re-formed: hears [1] (was [1, 2])")
               for m in reformed), reformed
    assert reformed[-1].startswith("agent 3: graph re-formed: hears [1, 2] (was [1])"), reformed
    assert 2 in loop.subscribed  # subscribed again to hear it


def test_an_overrun_is_counted_once_with_its_time_and_the_schedule_skips_ahead():
    sc = _scenario("paper-consensus")

    class SlowOnce(InMemoryTransport):
        slowed = False

        def publish_state_payload(self, agent_id: int, payload: bytes) -> None:
            super().publish_state_payload(agent_id, payload)
            if not self.slowed and link.now() >= 2.0:
                self.slowed = True
                link.step(0.07)  # this tick took 3.5 periods

    link = InMemoryVehicleLink(2, start=tuple(sc.initial_positions[1]), t0=T0)
    loop, _, clock = _loop(sc, 2, link=link, transport=SlowOnce(InMemoryBus()))
    assert loop.run(StopAt(clock, 4.0))
    assert loop.stats.overruns == 1
    assert loop.stats.overrun_times == [pytest.approx(2.0, abs=0.03)]
    assert loop.stats.overruns_after_end == 0
    # The skipped ticks are not made up: 50 Hz from the first tick to 4 s, less 3 skipped.
    expected = (4.0 - loop.t_first_tick) * 50.0 - 3
    assert abs(loop.stats.ticks_flown - expected) <= 2, (loop.stats.ticks_flown, expected)


@pytest.mark.parametrize("when", ["before the heartbeat", "during start-up work"])
def test_a_stop_during_start_up_never_arms_the_vehicle(when, caplog):
    caplog.set_level(logging.INFO, logger="swarm.agent")
    sc = _scenario("paper-consensus")
    stop = StopAt(VehicleClock(InMemoryVehicleLink(2)))
    if when == "before the heartbeat":
        stop.set()
    loop, link, clock = _loop(sc, 2, before_arming=stop.set)
    stop.clock = clock
    assert loop.run(stop) is True
    assert not link.vehicle_model.armed
    assert loop.stats.ticks_flown == 0
    text = " ".join(_messages(caplog))
    assert "never armed" in text, text


def test_a_vehicle_that_left_offboard_is_taken_back(caplog):
    caplog.set_level(logging.INFO, logger="swarm.agent")
    sc = _scenario("paper-consensus")
    taken = []

    def on_time(t: float) -> None:
        if t >= 2.0 and not taken:  # a pilot (or a failsafe) switches to hold
            taken.append(t)
            link.hold()

    link = InMemoryVehicleLink(2, start=tuple(sc.initial_positions[1]), t0=T0)
    loop, _, clock = _loop(sc, 2, link=link, on_time=on_time,
                           options=AgentLoopOptions(heartbeat_timeout_s=5.0,
                                                    reclaim_offboard_s=1.0))
    modes = []
    clock.on_time = lambda t: (on_time(t), modes.append((t, link.mode)))
    assert loop.run(StopAt(clock, 5.0))
    text = _messages(caplog)
    assert "agent 2: vehicle left OFFBOARD (now AUTO.LOITER)" in text, text
    assert "agent 2: back in OFFBOARD" in text, text
    back = [t for t, m in modes if t > 2.0 and m == "OFFBOARD"]
    assert back and back[0] < 3.6, back  # within the 1 s reclaim period and its prestream


def test_without_reclaim_a_vehicle_that_left_offboard_is_left_alone(caplog):
    caplog.set_level(logging.INFO, logger="swarm.agent")
    sc = _scenario("paper-consensus")
    link = InMemoryVehicleLink(2, start=tuple(sc.initial_positions[1]), t0=T0)
    done = []

    def on_time(t: float) -> None:
        if t >= 2.0 and not done:
            done.append(t)
            link.hold()

    loop, _, clock = _loop(sc, 2, link=link, on_time=on_time,
                           options=AgentLoopOptions(heartbeat_timeout_s=5.0,
                                                    reclaim_offboard=False))
    assert loop.run(StopAt(clock, 5.0))
    assert "agent 2: back in OFFBOARD" not in _messages(caplog)
    assert link.mode == "AUTO.LOITER"


def test_the_stats_report_counts_the_ticks_and_latencies():
    sc = _scenario("paper-consensus")
    bus = InMemoryBus()
    peer = _Peer(sc, bus, [2])
    loop, _, clock = _loop(sc, 3, bus=bus, on_time=peer,
                           options=AgentLoopOptions(heartbeat_timeout_s=5.0,
                                                    measure_latency=True))
    assert loop.run(StopAt(clock, 3.0))
    report = loop.stats_report()
    assert report["ticks"] == loop.stats.lateness.count
    assert abs(report["ticks"] - (3.0 - loop.t_first_tick) * 50.0) <= 2
    # agent 2's states at 50 Hz, counted from the first tick on
    assert report["neighbour_messages"] >= 0.9 * (3.0 - loop.t_first_tick) * 50.0
    assert report["overruns"] == 0 and report["overrun_times_s"] == []
    assert 0.0 <= report["neighbour_latency_ms_p50"] <= 25.0


def test_the_rate_and_cpu_share_count_the_ticking_only_not_the_take_off_or_landing():
    # Wall time spent before the first tick (start-up, take-off) and after the last
    # (landing) is left out of the achieved rate: it was 3.9 Hz of a 20 Hz flight.
    sc = _scenario("paper-consensus")
    loop, _, clock = _loop(sc, 3, options=AgentLoopOptions(heartbeat_timeout_s=5.0))
    loop.stats.wall_start -= 100.0  # as if the loop were made 100 s before it flew
    assert loop.run(StopAt(clock, 1.0))
    time.sleep(0.2)  # after the flight: not counted either
    ticking = loop.stats.wall_end - loop.stats.wall_start
    assert 0.0 < ticking < 50.0
    report = loop.stats_report()
    assert report["achieved_hz_wall"] == pytest.approx(report["ticks"] / ticking)


def test_a_vehicle_a_pilot_landed_is_not_taken_up_again(caplog):
    """Without --no-reclaim a pilot's landing is taken back into OFFBOARD at once (the
    reclaim test above); with it, once the vehicle is down and disarmed the agent says so
    once and leaves it on the ground: taking off again is a person's call."""
    caplog.set_level(logging.INFO, logger="swarm.agent")
    sc = _scenario("paper-consensus")
    link = InMemoryVehicleLink(2, start=tuple(sc.initial_positions[1]), t0=T0)
    landed: list[float] = []

    def on_time(t: float) -> None:
        if t >= 1.0 and not landed:
            landed.append(t)
            link.land()  # a ground station's MAV_CMD_NAV_LAND

    loop, _, clock = _loop(sc, 2, link=link, on_time=on_time,
                           options=AgentLoopOptions(heartbeat_timeout_s=5.0,
                                                    reclaim_offboard=False))
    assert loop.run(StopAt(clock, 20.0))
    text = _messages(caplog)
    assert sum("vehicle landed and disarmed" in m and "not taking it up again" in m
               for m in text) == 1, text
    assert not any("taken off and in OFFBOARD" in m for m in text), text
    assert link.vehicle_model.landed and not link.vehicle_model.armed

