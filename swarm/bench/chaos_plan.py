"""The pure part of `swarm bench chaos`: a seeded fault schedule and the verdicts.

No I/O, no clock: ``swarm.bench.chaos`` (the shell) starts the launch, sends the
signals, runs the loss bursts and the viewer, and hands the measurements back here
as plain values. Every time here is in seconds on one clock the caller chooses (the
shell uses wall s since the chaos began for the schedule and UNIX s for what it
measured); only differences and comparisons on one clock are taken.

The schedule (``fault_schedule``): every 10-30 s (uniform, from the seed) one fault
strikes one member. The kind of member is drawn first (agent, vehicle fleet, plume
server, router; equally likely, among the kinds the launch has), then one member of
that kind, then the fault: kill (SIGKILL: the launcher's supervisor must restart it)
or stop (SIGSTOP, SIGCONT pause_s later: a process that hangs and comes back). A
member already killed ``max_kills`` times is stopped instead: the launcher's
supervisor restarts a member a bounded number of times in a launch, and a kill past
that budget would measure the budget, not the swarm. The last fault strikes at
least ``quiet_s`` before the end, so that its member is back before the summary.

Loss bursts (``loss_schedule``): windows of packet loss (30 %) on a link, each
4-8 s long, one every 30-60 s, none within ``clear_s`` after a router kill: a
router kill's gap is judged alone (``verdicts``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Mapping, Sequence

import numpy as np

#: Kinds of member a fault may strike, by the launcher's process names' prefixes.
MEMBER_KINDS = ("agent", "vehicles", "plume", "router")
FAULT_KINDS = ("kill", "stop")
#: Largest growth of any process's RSS after its first minute (a done criterion).
MAX_RSS_GROWTH = 0.10
#: s of a process's life before its RSS is taken as its reference (imports, sessions
#: and the first buffers are allocated in it).
RSS_WARMUP_S = 60.0
#: A process is judged on its memory only when it ran this long after its warm-up, s.
RSS_MIN_SPAN_S = 30.0
#: Largest gap of any agent's states at the viewer after a router kill, s (2 routers).
MAX_ROUTER_GAP_S = 1.0
#: s after a kill within which the supervisor's record of that member's death is taken
#: as this kill's (it polls every 50 ms; a loaded machine is slower).
DEATH_MATCH_S = 5.0


def member_kind(name: str) -> str:
    """The kind of a launch member by its process name: agent3 -> "agent", vehicles or
    vehicles1-32 -> "vehicles", plume -> "plume", router or router2 -> "router".
    ValueError for any other name."""
    for kind in MEMBER_KINDS:
        if name.startswith(kind if kind != "vehicles" else "vehicle"):
            return kind
    raise ValueError(f"member_kind: not a launch member's name: {name!r}")


@dataclasses.dataclass(frozen=True)
class Fault:
    """One fault: at at_s, target (a member's process name) is killed (kind "kill",
    SIGKILL) or stopped (kind "stop": SIGSTOP, then SIGCONT pause_s later)."""

    at_s: float
    target: str
    kind: str
    pause_s: float = 0.0


@dataclasses.dataclass(frozen=True)
class LossBurst:
    """Packet loss of probability (0-1) on the link from at_s for duration_s."""

    at_s: float
    duration_s: float
    probability: float


def fault_schedule(seed: int, members: Sequence[str], span_s: float, *,
                   start_s: float = 0.0, every_s: tuple[float, float] = (10.0, 30.0),
                   pause_s: tuple[float, float] = (2.0, 5.0), stop_share: float = 0.5,
                   max_kills: int = 5, quiet_s: float = 20.0) -> list[Fault]:
    """The faults of a chaos run over [start_s, span_s] (s), in time order; the same
    seed and members give the same schedule. members: the process names of the
    launch (``member_kind`` must know each). ValueError names a bad argument."""
    if not members:
        raise ValueError("fault_schedule: members is empty")
    lo, hi = every_s
    if not 0.0 < lo <= hi:
        raise ValueError(f"fault_schedule: every_s must be 0 < low <= high, got {every_s}")
    if not 0.0 < pause_s[0] <= pause_s[1] < lo:
        raise ValueError(f"fault_schedule: pause_s must be 0 < low <= high < every_s's low "
                         f"(a stopped member resumes before the next fault), got {pause_s}")
    if not 0.0 <= stop_share <= 1.0:
        raise ValueError(f"fault_schedule: stop_share must be in [0, 1], got {stop_share}")
    by_kind: dict[str, list[str]] = {}
    for name in members:
        by_kind.setdefault(member_kind(name), []).append(name)
    kinds = [k for k in MEMBER_KINDS if k in by_kind]
    rng = np.random.default_rng([seed, 0])
    kills: dict[str, int] = {}
    faults = []
    t = start_s + float(rng.uniform(lo, hi))
    while t <= span_s - quiet_s:
        kind = kinds[int(rng.integers(len(kinds)))]
        names = by_kind[kind]
        target = names[int(rng.integers(len(names)))]
        stop = bool(rng.random() < stop_share) or kills.get(target, 0) >= max_kills
        pause = float(rng.uniform(*pause_s))  # drawn for both: a kind's change keeps the rest
        if stop:
            faults.append(Fault(round(t, 3), target, "stop", round(pause, 3)))
        else:
            kills[target] = kills.get(target, 0) + 1
            faults.append(Fault(round(t, 3), target, "kill"))
        t += float(rng.uniform(lo, hi))
    return faults


def loss_schedule(seed: int, span_s: float, faults: Iterable[Fault], *,
                  start_s: float = 0.0, every_s: tuple[float, float] = (30.0, 60.0),
                  duration_s: tuple[float, float] = (4.0, 8.0), probability: float = 0.3,
                  clear_s: float = 10.0, quiet_s: float = 20.0) -> list[LossBurst]:
    """Loss bursts over [start_s, span_s - quiet_s], in time order, none overlapping
    [kill, kill + clear_s] of a router kill in faults."""
    if not 0.0 <= probability <= 1.0:
        raise ValueError(f"loss_schedule: probability must be in [0, 1], got {probability}")
    router_kills = [f.at_s for f in faults
                    if f.kind == "kill" and member_kind(f.target) == "router"]
    rng = np.random.default_rng([seed, 1])
    bursts = []
    t = start_s + float(rng.uniform(*every_s))
    while True:
        length = float(rng.uniform(*duration_s))
        if t + length > span_s - quiet_s:
            return bursts
        if not any(t < k + clear_s and k < t + length for k in router_kills):
            bursts.append(LossBurst(round(t, 3), round(length, 3), probability))
        t += length + float(rng.uniform(*every_s))


# -- measurements -> verdicts -----------------------------------------------------------------


def longest_gap(times: Sequence[float], start: float, end: float) -> tuple[float, float]:
    """(length s, where it began) of the longest interval in [start, end] without an
    arrival, times: arrival times (any order), the edges included: no arrival at all is
    one gap of end - start."""
    inside = sorted(t for t in times if start <= t <= end)
    edges = [start, *inside, end]
    gaps = np.diff(edges)
    k = int(np.argmax(gaps))
    return float(gaps[k]), float(edges[k])


def gap_after(arrivals: Mapping[int, Sequence[float]], at: float, window_s: float
              ) -> tuple[float, int | None]:
    """(largest gap s, agent id) of any agent's arrivals overlapping [at, at + window_s]:
    each agent's gap is measured over [at - window_s, at + 2 window_s], so a pause that
    began before at or ends after the window counts whole. (0.0, None) without agents."""
    worst, who = 0.0, None
    for aid, times in sorted(arrivals.items()):
        lo, hi = at - window_s, at + 2.0 * window_s
        inside = sorted(t for t in times if lo <= t <= hi)
        edges = [lo, *inside, hi]
        for a, b in zip(edges, edges[1:], strict=False):
            if b - a > worst and b >= at and a <= at + window_s:
                worst, who = b - a, aid
    return worst, who


def rss_growth(series: Sequence[tuple[float, int]], warmup_s: float = RSS_WARMUP_S,
               min_span_s: float = RSS_MIN_SPAN_S) -> float | None:
    """Growth (last / reference - 1) of one process's RSS samples [(time s, kB)], the
    reference its first sample at least warmup_s after its first; None when it did not
    run min_span_s past that reference."""
    if not series:
        return None
    t0 = series[0][0]
    ref = next(((t, kb) for t, kb in series if t - t0 >= warmup_s), None)
    if ref is None or series[-1][0] - ref[0] < min_span_s or ref[1] <= 0:
        return None
    return series[-1][1] / ref[1] - 1.0


@dataclasses.dataclass(frozen=True)
class Verdict:
    """One done-criterion: its name, passed (True), failed (False) or not judged (None:
    the run did not exercise it), and what was seen."""

    name: str
    ok: bool | None
    detail: str


def match_deaths(kills: Sequence[tuple[str, float]], deaths: Sequence[Mapping]
                 ) -> tuple[list[Mapping | None], list[Mapping]]:
    """(the supervisor's death record of each kill (None: never seen), the deaths no kill
    explains). kills: (member, time); deaths: the launch summary's records (process,
    at_unix_s, ...), on the kills' clock."""
    left = list(deaths)
    matched: list[Mapping | None] = []
    for target, at in kills:
        hit = next((d for d in left if d["process"] == target
                    and at - 0.5 <= d["at_unix_s"] <= at + DEATH_MATCH_S), None)
        if hit is not None:
            left.remove(hit)
        matched.append(hit)
    return matched, left


def verdicts(*, kills: Sequence[tuple[str, float]], deaths: Sequence[Mapping],
             leaked: Sequence[str], located: bool | None,
             rss: Mapping[str, Sequence[tuple[float, int]]],
             arrivals: Mapping[int, Sequence[float]], routers: int,
             window_s: float = 5.0) -> list[Verdict]:
    """The done criteria of a chaos run from what it measured.

    kills: (member, time) of each kill sent; deaths: the summary's records (their
    at_unix_s on the kills' clock); leaked: descriptions of processes alive after the
    launch ended; located: the summary's ``located``; rss: {process: [(time s, kB)]};
    arrivals: {agent id: arrival times of its states at the viewer}, on the kills'
    clock; routers: how many the launch ran (the router-kill gap is judged with 2 or
    more: with one, the swarm is deaf while it restarts, by design)."""
    out = []
    matched, unexplained = match_deaths(kills, deaths)
    missing = [t for (t, _), d in zip(kills, matched, strict=True) if d is None]
    not_back = [d["process"] for d in matched if d is not None and d.get("restarted_at_s") is None]
    out.append(Verdict(
        "every killed member restarted", None if not kills else not (missing or not_back),
        f"{len(kills)} kills, {sum(d is not None for d in matched)} deaths seen, "
        f"{len(kills) - len(missing) - len(not_back)} restarted"
        + (f"; death never seen: {missing}" if missing else "")
        + (f"; not restarted: {not_back}" if not_back else "")))
    out.append(Verdict("no leaked process", not leaked,
                       "none" if not leaked else "; ".join(leaked)))
    out.append(Verdict("the source located", located,
                       {True: "yes", False: "no", None: "no summary"}[located]))
    growth = {name: g for name, s in rss.items() if (g := rss_growth(s)) is not None}
    grown = {n: g for n, g in growth.items() if g > MAX_RSS_GROWTH}
    out.append(Verdict(
        f"no process's memory grown > {MAX_RSS_GROWTH:.0%} after its first minute",
        None if not growth else not grown,
        f"{len(growth)} processes judged, largest "
        + (f"{max(growth.values()):+.1%}" if growth else "n/a")
        + (f"; grown: {', '.join(f'{n} {g:+.1%}' for n, g in sorted(grown.items()))}"
           if grown else "")))
    router_kills = [at for t, at in kills if member_kind(t) == "router"]
    gaps = [gap_after(arrivals, at, window_s) for at in router_kills]
    worst = max(gaps, default=(0.0, None))
    after_router = [d["process"] for d in unexplained
                    if any(at <= d["at_unix_s"] <= at + 2 * window_s for at in router_kills)]
    judged = routers >= 2 and bool(router_kills)
    out.append(Verdict(
        f"router kill: largest gap of any agent's states <= {MAX_ROUTER_GAP_S:g} s, "
        "no member restarted",
        (worst[0] <= MAX_ROUTER_GAP_S and not after_router) if judged else None,
        (f"{len(router_kills)} router kills, largest gap {worst[0]:.2f} s (agent {worst[1]})"
         if router_kills else "no router kill")
        + (f"; deaths after it: {after_router}" if after_router else "")
        + ("" if routers >= 2 else f"; not judged with {routers} router")))
    return out


__all__ = [
    "DEATH_MATCH_S",
    "FAULT_KINDS",
    "MAX_ROUTER_GAP_S",
    "MAX_RSS_GROWTH",
    "MEMBER_KINDS",
    "RSS_MIN_SPAN_S",
    "RSS_WARMUP_S",
    "Fault",
    "LossBurst",
    "Verdict",
    "fault_schedule",
    "gap_after",
    "longest_gap",
    "loss_schedule",
    "match_deaths",
    "member_kind",
    "rss_growth",
    "verdicts",
]
