"""Whose clock is off, from received stamps: the receiver's own, or a sender's."""

from __future__ import annotations

import pytest

from swarm.net.clock_skew import ClockSkew


def _feed(skew: ClockSkew, offsets: dict[int, float], n: int = 10, latency: float = 0.003):
    for k in range(n):
        now = 10.0 + 0.02 * k
        for sender, offset in offsets.items():
            skew.observe(sender, now + offset - latency, now)


def test_clocks_within_tolerance_say_nothing():
    skew = ClockSkew()
    _feed(skew, {1: 0.2, 2: -0.2, 3: 0.0})
    assert skew.verdict() is None and skew.report() is None
    assert abs(skew.offsets()[1] - 0.197) < 1e-9


def test_every_sender_ahead_by_the_same_amount_means_this_host_is_behind():
    skew = ClockSkew()
    _feed(skew, {1: 3.0, 2: 3.05, 4: 2.98})
    line = skew.report()
    assert line.startswith("this host's clock is behind the swarm's")
    assert "(agent 1, agent 2, agent 4)" in line and "3.00 s ahead of it" in line
    assert skew.report() is None  # said once


def test_one_sender_off_is_named_with_its_direction_and_amount():
    skew = ClockSkew()
    _feed(skew, {1: 0.0, 2: -3.0, 3: 0.01})
    line = skew.report()
    assert "agent 2's clock is behind this one's by 3.00 s" in line
    assert "agent 1" not in line and "agent 3" not in line


def test_a_single_neighbour_off_is_named_not_this_host():
    skew = ClockSkew()
    _feed(skew, {5: 1.5})
    assert skew.report().startswith("agent 5's clock is ahead of this one's by 1.50 s")


def test_too_few_states_are_not_judged_and_a_recovery_is_said():
    skew = ClockSkew()
    _feed(skew, {1: 3.0}, n=2)
    assert skew.verdict() is None
    _feed(skew, {1: 3.0}, n=1)
    assert skew.report() is not None
    _feed(skew, {1: 0.0}, n=25)  # the window forgets the old offsets
    assert skew.report() == "clocks back within tolerance"
    skew.forget(1)
    assert skew.offsets() == {}


def test_the_launcher_beacon_counts_as_a_sender_and_is_named():
    skew = ClockSkew()
    _feed(skew, {0: -3.0})
    assert skew.report().startswith("the launcher's clock is behind this one's by 3.00 s")
    _feed(skew, {2: -3.0})
    assert skew.report().startswith("this host's clock is ahead of the swarm's: every "
                                    "sender heard (the launcher, agent 2) is 3.00 s behind")


def _state(seq: int, stamp: float):
    from swarm.net.messages import AgentState

    return AgentState(sender=2, agent_id=2, seq=seq, stamp=stamp, position=[0.0, 0.0],
                      velocity=[0.0, 0.0], reference=[0.0, 0.0], tracking_error=[0.0, 0.0])


def test_a_transport_says_whose_clock_is_off_from_states_it_drops_as_forgeries():
    from swarm.net.transport import InMemoryBus, InMemoryTransport

    bus = InMemoryBus()
    receiver, sender = InMemoryTransport(bus), InMemoryTransport(bus)
    now = [10.0]
    receiver.sim_clock = lambda: now[0]
    said: list[str] = []
    receiver.on_clock_report = said.append
    receiver.subscribe_states([2])
    for seq in range(8):  # agent 2's clock 3 s ahead: every state from "the future"
        now[0] = 10.0 + 0.02 * seq
        sender.publish_state(_state(seq, now[0] + 3.0))
    assert receiver.latest_states(now[0], 1.0) == {}
    assert receiver.dropped.get("future_stamp") == 8
    assert said == ["agent 2's clock is ahead of this one's by 3.00 s (tolerance 0.5 s; "
                    "check NTP on that host)"]


def test_the_launcher_clock_beacon_tells_a_member_before_any_state():
    from swarm.net.messages import LauncherCommand
    from swarm.net.transport import InMemoryBus, InMemoryTransport

    bus = InMemoryBus()
    member, launcher = InMemoryTransport(bus), InMemoryTransport(bus)
    member.sim_clock = lambda: -12.0  # this member's clock: 3 s behind the launcher's
    said: list[str] = []
    member.on_clock_report = said.append
    member.watch_clock()
    for seq in range(6):
        launcher.put(launcher.keys.command(),
                     LauncherCommand(sender=0, seq=seq, stamp=-9.0, command="clock"))
    assert len(said) == 1 and said[0].startswith(
        "the launcher's clock is ahead of this one's by 3.00 s")


def test_a_faster_launch_judges_in_sim_s_and_says_the_clock_error_in_wall_s():
    skew = ClockSkew(time_scale=2.0)  # 3 s of wall clock is 6 sim s here
    _feed(skew, {3: 6.0})
    assert abs(skew.wall_offsets()[3] - 2.9985) < 1e-9
    assert skew.report() == ("agent 3's clock is ahead of this one's by 3.00 s "
                             "(tolerance 0.25 s; check NTP on that host)")
    calm = ClockSkew(time_scale=2.0)
    _feed(calm, {2: 0.4})  # 0.2 s of wall clock: within 0.5 sim s
    assert calm.verdict() is None


@pytest.mark.parametrize("text, offset", [("", 0.0), ("3", 3.0), (" -0.25 ", -0.25)])
def test_a_process_clock_offset_is_read_from_its_environment(monkeypatch, text, offset):
    from swarm.runtime import clock

    monkeypatch.setenv("SWARM_CLOCK_OFFSET_S", text)
    monkeypatch.setattr(clock, "_wall_offset_s", None)
    assert clock.wall_offset_s() == offset
    assert abs(clock.wall_time() - clock.time.time() - offset) < 0.01


@pytest.mark.parametrize("text", ["abc", "nan", "inf"])
def test_a_bad_clock_offset_is_refused_naming_the_variable(monkeypatch, text):
    from swarm.core.errors import ConfigError
    from swarm.runtime import clock

    monkeypatch.setenv("SWARM_CLOCK_OFFSET_S", text)
    monkeypatch.setattr(clock, "_wall_offset_s", None)
    with pytest.raises(ConfigError, match="SWARM_CLOCK_OFFSET_S"):
        clock.wall_time()
