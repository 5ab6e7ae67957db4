"""The launch's supervisor: deaths recorded once, restarts after a back-off, on a fake group."""

from __future__ import annotations

import logging

from swarm.app.processes import Supervisor


class FakeProc:
    def __init__(self, pid: int, code: int | None = None) -> None:
        self.pid, self.code = pid, code

    def poll(self) -> int | None:
        return self.code


class FakeGroup:
    """A ProcessGroup's procs and restart, with no process behind them."""

    def __init__(self, **procs: FakeProc) -> None:
        self.procs = dict(procs)
        self.restarts: list[str] = []

    def restart(self, name: str) -> FakeProc:
        self.restarts.append(name)
        self.procs[name] = FakeProc(self.procs[name].pid + 1000)
        return self.procs[name]


class Clock:
    """A wall clock the test moves, s."""

    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_a_member_that_dies_is_recorded_once_and_started_again_after_its_back_off():
    group = FakeGroup(agent1=FakeProc(10), plume=FakeProc(11))
    clock = Clock()
    sup = Supervisor(group, "on-failure", backoff_s=1.0, clock=clock)
    sup.check(1.0)
    assert sup.deaths == [] and sup.dead_at_end() == []
    group.procs["agent1"].code = 1
    sup.check(2.5)
    clock.t += 0.9
    sup.check(3.0)  # still waiting out its back-off: neither recorded again nor restarted
    assert [(d["process"], d["at_s"], d["exit_code"]) for d in sup.deaths] == [
        ("agent1", 2.5, 1)]
    assert group.restarts == [] and sup.dead_at_end() == ["agent1"]
    clock.t += 0.1
    sup.check(4.0)
    assert group.restarts == ["agent1"] and sup.deaths[0]["restarted_at_s"] == 4.0
    assert sup.dead_at_end() == []
    group.procs["agent1"].code = 1  # dies again: the back-off doubles
    sup.check(5.0)
    clock.t += 1.9
    sup.check(5.5)
    assert group.restarts == ["agent1"]
    clock.t += 0.1
    sup.check(6.0)
    assert group.restarts == ["agent1", "agent1"] and len(sup.deaths) == 2


def test_with_policy_no_or_past_its_restarts_a_member_stays_dead(caplog):
    group = FakeGroup(vehicles=FakeProc(20, code=-9))
    caplog.set_level(logging.ERROR, logger="swarm.launch")
    sup = Supervisor(group, "no", logger=logging.getLogger("swarm.launch"))
    sup.check(7.0)
    sup.check(8.0)
    assert len(sup.deaths) == 1 and group.restarts == []
    assert sup.dead_at_end() == ["vehicles"]
    assert "vehicles exited with -9 at t = 7.0 s; not restarted" in caplog.text
    tired = FakeGroup(agent2=FakeProc(30, code=1))
    sup = Supervisor(tired, "on-failure", backoff_s=0.0, max_restarts=2, clock=Clock())
    for t in range(6):
        sup.check(float(t))
        if tired.restarts and tired.procs["agent2"].code is None:
            tired.procs["agent2"].code = 1  # the restarted one dies too
    assert tired.restarts == ["agent2", "agent2"] and len(sup.deaths) == 3
    assert sup.dead_at_end() == ["agent2"]
