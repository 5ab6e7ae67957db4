"""The chaos benchmark's pure part: its seeded schedule and its verdicts."""

from __future__ import annotations

import itertools

import pytest

from swarm.bench.chaos_plan import (
    MAX_ROUTER_GAP_S,
    Fault,
    fault_schedule,
    gap_after,
    longest_gap,
    loss_schedule,
    match_deaths,
    member_kind,
    rss_growth,
    verdicts,
)

MEMBERS = ["agent1", "agent2", "agent3", "agent4", "plume", "router", "router2", "vehicles"]


def test_member_kind_names_each_kind_and_refuses_a_stranger():
    assert [member_kind(n) for n in ["agent12", "vehicles", "vehicles33-64", "plume",
                                     "router", "router2"]] == [
        "agent", "vehicles", "vehicles", "plume", "router", "router"]
    with pytest.raises(ValueError, match="launch"):
        member_kind("launch")


def test_same_seed_same_schedule_another_seed_another():
    a = fault_schedule(3, MEMBERS, 1800.0)
    assert a == fault_schedule(3, list(MEMBERS), 1800.0)
    assert a != fault_schedule(4, MEMBERS, 1800.0)


def test_schedule_spacing_pauses_and_quiet_end():
    faults = fault_schedule(0, MEMBERS, 1800.0, start_s=10.0, quiet_s=45.0)
    times = [f.at_s for f in faults]
    assert times[0] >= 20.0 - 1e-9
    assert all(10.0 - 1e-6 <= b - a <= 30.0 + 1e-6 for a, b in itertools.pairwise(times))
    assert times[-1] <= 1800.0 - 45.0
    # 1800 s at one fault per 10-30 s: between 59 and 176 faults.
    assert 59 <= len(faults) <= 176
    for f in faults:
        assert f.kind in ("kill", "stop") and f.target in MEMBERS
        assert (2.0 <= f.pause_s <= 5.0) if f.kind == "stop" else f.pause_s == 0.0


def test_every_kind_of_member_is_struck_each_about_a_quarter_of_the_time():
    faults = fault_schedule(1, MEMBERS, 20000.0)
    shares = {k: sum(member_kind(f.target) == k for f in faults) / len(faults)
              for k in ("agent", "vehicles", "plume", "router")}
    assert all(0.18 < s < 0.32 for s in shares.values()), shares
    # Both routers, not only the first; both kinds of fault.
    assert {"router", "router2"} <= {f.target for f in faults}
    assert {f.kind for f in faults} == {"kill", "stop"}


def test_no_member_is_killed_beyond_the_supervisors_budget():
    faults = fault_schedule(2, ["agent1", "router"], 3600.0, max_kills=5, stop_share=0.0)
    kills = {}
    for f in faults:
        if f.kind == "kill":
            kills[f.target] = kills.get(f.target, 0) + 1
    assert kills == {"agent1": 5, "router": 5}
    assert sum(f.kind == "stop" for f in faults) == len(faults) - 10


@pytest.mark.parametrize("bad", [{"every_s": (0.0, 5.0)}, {"pause_s": (3.0, 12.0)},
                                 {"stop_share": 1.5}])
def test_schedule_refuses_bad_arguments_by_name(bad):
    name = next(iter(bad))
    with pytest.raises(ValueError, match=name):
        fault_schedule(0, MEMBERS, 600.0, **bad)
    with pytest.raises(ValueError, match="members"):
        fault_schedule(0, [], 600.0)


def test_loss_bursts_keep_clear_of_router_kills_and_of_the_end():
    faults = fault_schedule(5, MEMBERS, 3600.0)
    bursts = loss_schedule(5, 3600.0, faults, clear_s=10.0, quiet_s=45.0)
    assert bursts == loss_schedule(5, 3600.0, faults, clear_s=10.0, quiet_s=45.0)
    assert len(bursts) > 20
    kills = [f.at_s for f in faults if f.kind == "kill" and member_kind(f.target) == "router"]
    assert kills
    for b in bursts:
        assert 4.0 <= b.duration_s <= 8.0 and b.probability == 0.3
        assert b.at_s + b.duration_s <= 3600.0 - 45.0
        assert not any(b.at_s < k + 10.0 and k < b.at_s + b.duration_s for k in kills)
    # Without router kills to avoid, the same draw keeps every burst.
    assert len(loss_schedule(5, 3600.0, [], clear_s=10.0)) >= len(bursts)


def test_longest_gap_counts_the_edges():
    assert longest_gap([1.0, 2.0, 5.0, 5.5], 0.0, 6.0) == (3.0, 2.0)
    assert longest_gap([], 10.0, 12.5) == (2.5, 10.0)
    assert longest_gap([0.5, 9.0], 1.0, 8.0) == (7.0, 1.0)


def test_gap_after_takes_the_pause_around_the_kill_whole():
    steady = [i / 10 for i in range(300)]  # 10 Hz for 30 s
    paused = [i / 10 for i in range(300) if not 90 <= i < 115]  # 8.9 s to 11.5 s
    gap, who = gap_after({1: steady, 2: paused}, 10.0, 5.0)
    assert who == 2 and gap == pytest.approx(2.6)
    # A pause well before the window is not this kill's.
    assert gap_after({2: paused}, 20.0, 5.0)[0] == pytest.approx(0.1)


def test_rss_growth_from_the_first_minute_on():
    series = [(t, 100_000 + (20_000 if t > 30 else 0) + int(t * 10)) for t in range(0, 200, 5)]
    # The jump at 30 s is in the first minute; after it 10 kB/s on 120 MB.
    assert rss_growth(series) == pytest.approx((121_950 - 120_600) / 120_600)
    assert rss_growth(series[:15]) is None  # 70 s: not 30 s past its first minute
    assert rss_growth([]) is None


def _death(process, at, restarted=1.0):
    return {"process": process, "at_unix_s": at, "exit_code": -9, "restarted_at_s": restarted}


def test_deaths_matched_to_their_kills_and_the_rest_told_apart():
    kills = [("agent2", 100.0), ("vehicles", 130.0), ("agent2", 160.0)]
    deaths = [_death("agent2", 100.1), _death("agent3", 131.0), _death("vehicles", 130.2),
              _death("agent2", 190.0)]
    matched, rest = match_deaths(kills, deaths)
    assert matched == [deaths[0], deaths[2], None]
    assert rest == [deaths[1], deaths[3]]


def _verdicts(**over):
    steady = {i: [t * 0.05 for t in range(4000)] for i in (1, 2)}
    args = dict(kills=[("agent1", 50.0)], deaths=[_death("agent1", 50.1)], leaked=[],
                located=True, rss={"agent1 [7]": [(float(t), 1000) for t in range(0, 200, 5)]},
                arrivals=steady, routers=2)
    return {v.name.split(":")[0]: v for v in verdicts(**{**args, **over})}


def test_a_clean_run_passes_every_criterion():
    out = _verdicts()
    assert [v.ok for v in out.values()] == [True, True, True, True, None]  # no router kill


def test_each_criterion_can_fail():
    assert not _verdicts(deaths=[])["every killed member restarted"].ok
    assert not _verdicts(deaths=[_death("agent1", 50.1, None)])[
        "every killed member restarted"].ok
    assert not _verdicts(leaked=["agent1 [9]"])["no leaked process"].ok
    assert _verdicts(located=False)["the source located"].ok is False
    grown = {"router [3]": [(float(t), 1000 + (200 if t > 100 else 0)) for t in range(0, 200, 5)]}
    v = _verdicts(rss=grown)
    assert not next(x for k, x in v.items() if k.startswith("no process's memory")).ok


def test_router_kill_judged_with_two_routers_by_the_largest_gap():
    arrivals = {1: [t * 0.05 for t in range(4000)],
                2: [t * 0.05 for t in range(4000) if not 100.0 <= t * 0.05 <= 101.2]}
    kill = [("router2", 100.0)]
    death = [_death("router2", 100.05)]
    out = _verdicts(kills=kill, deaths=death, arrivals=arrivals)["router kill"]
    assert out.ok is False and f"{MAX_ROUTER_GAP_S:g} s" in out.name and "agent 2" in out.detail
    ok = _verdicts(kills=kill, deaths=death, arrivals={1: arrivals[1]})["router kill"]
    assert ok.ok is True
    # A member that died of the router's loss fails it, however short the gap.
    extra = [*death, _death("agent3", 103.0)]
    assert _verdicts(kills=kill, deaths=extra, arrivals={1: arrivals[1]})["router kill"].ok is False
    # One router: the swarm is deaf while it restarts, by design: told, not judged.
    one = _verdicts(kills=kill, deaths=death, arrivals=arrivals, routers=1)["router kill"]
    assert one.ok is None and "1 router" in one.detail


def test_fault_is_a_value():
    assert Fault(1.0, "plume", "stop", 2.0) == Fault(1.0, "plume", "stop", 2.0)
