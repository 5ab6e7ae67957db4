"""`swarm bench chaos`: a secure launch under a seeded schedule of faults (a benchmark).

Runs ``swarm launch`` of plume-switching (credentials, ACL, signed MAVLink; real time,
``--routers 2`` meshed, the supervisor's default ``--restart on-failure``) in a process
of its own for ``--minutes`` of mission, and from 10 s after its t = 0 strikes one
member every 10-30 s, as
``swarm.bench.chaos_plan.fault_schedule`` draws from ``--seed``: SIGKILL, or SIGSTOP and
SIGCONT a few seconds later, of an agent, the vehicle fleet, the plume server or a
router. A read-only viewer (the ``viewer`` identity) on each router notes when each
agent's states arrive. Prints, for the whole run: the faults, deaths and restarts,
the longest gap of each agent's states at the viewer, whether the swarm located the
source (the launch's summary), any process left alive after the launch ended, and each
process's memory (RSS) at its start and end. Exit 0 (a benchmark); with ``--check``,
exit 1 when a done criterion fails (``chaos_plan.verdicts``).

Loss bursts: run as root where network namespaces can be made, the benchmark moves
itself into a network namespace of its own before anything starts (every member then
talks over that namespace's loopback, apart from the host's), and drops 30 % of the
TCP packets to and from the last router's port (iptables statistic; no netem here) in
4-8 s bursts: the sessions of the members on that router. That is one router's link,
not a link between two hosts (the launcher runs every member on one host), and the
routers' own mesh link, dialled to the first router's port, is spared. Elsewhere the
bursts are skipped, and the figures say so.
"""

from __future__ import annotations

import argparse
import ctypes
import json
import os
import shutil
import signal
import subprocess
import tempfile
import threading
import time
from pathlib import Path

from tabulate import tabulate

from swarm.app.procfs import child_processes, rss_kb
from swarm.bench.chaos_plan import (
    Fault,
    LossBurst,
    fault_schedule,
    longest_gap,
    loss_schedule,
    match_deaths,
    member_kind,
    rss_growth,
    verdicts,
)

SCENARIO = "plume-switching"
#: Mission s before the first fault's draw begins: the agents are on station at t = 0.
SETTLE_S = 10.0
#: Mission s at the end without a fault: the last one's member is back, and a fleet
#: restarted on the ground has flown back to the source, before the summary.
QUIET_S = 45.0
RSS_EVERY_S = 5.0  # wall s between RSS samples
VIEWER_TIMEOUT_S = 30.0  # wall s the viewer waits for a router to take its session
_CLONE_NEWNET = 0x40000000  # linux/sched.h
_PR_SET_CHILD_SUBREAPER = 36  # linux/prctl.h


def _libc():
    return ctypes.CDLL(None, use_errno=True)


def own_network_namespace() -> str | None:
    """Move this process into a new network namespace with its loopback up, so that loss
    bursts (iptables on lo) touch no other process of the host; None when done, else
    why not. Call before any thread starts: a namespace is a thread's."""
    if os.geteuid() != 0:
        return "not root: no network namespace"
    if shutil.which("ip") is None or shutil.which("iptables") is None:
        return "no `ip` or `iptables` command"
    if _libc().unshare(_CLONE_NEWNET) != 0:
        return f"unshare(CLONE_NEWNET) failed: {os.strerror(ctypes.get_errno())}"
    for cmd in (["ip", "link", "set", "lo", "up"], ["iptables", "-L", "INPUT", "-n"]):
        run = subprocess.run(cmd, capture_output=True, text=True)
        if run.returncode != 0:
            return f"{' '.join(cmd)}: {run.stderr.strip()}"
    return None


def _loss_rules(port: int, probability: float) -> list[list[str]]:
    """iptables rules dropping that share of loopback TCP to and from port."""
    return [["INPUT", "-i", "lo", "-p", "tcp", f"--{way}", str(port), "-m", "statistic",
             "--mode", "random", "--probability", f"{probability:g}", "-j", "DROP"]
            for way in ("dport", "sport")]


def _iptables(action: str, rules: list[list[str]]) -> None:
    for rule in rules:
        subprocess.run(["iptables", action, *rule], check=True, capture_output=True)


def member_name(pid: int) -> str | None:
    """A launch member's name from the log its output goes to (logs/NAME.log: the
    launcher's ProcessGroup opens one per member); None for another process."""
    try:
        target = os.readlink(f"/proc/{pid}/fd/1")
    except OSError:
        return None
    name = Path(target).name
    return name[:-4] if name.endswith(".log") and Path(target).parent.name == "logs" else None


def members_now(parent: int) -> dict[str, int]:
    """{member name: pid} of parent's running children (zombies left out)."""
    out = {}
    for pid in child_processes(parent):
        name = member_name(pid)
        if name is not None and rss_kb(pid) is not None:
            out[name] = pid
    return out


def _is_member(name: str) -> bool:
    try:
        member_kind(name)
    except ValueError:
        return False
    return True


def _endpoints(join: dict) -> list[str]:
    return list(join.get("endpoints") or [join["endpoint"]])


class Viewer:
    """Arrival times (UNIX s) of each agent's states at a read-only session on each
    router; one session per router, so a router's loss is seen from the other."""

    def __init__(self, endpoints: list[str], credentials: Path | None) -> None:
        from swarm.net.acl import VIEWER
        from swarm.net.messages import AgentState
        from swarm.net.netconfig import NetworkConfig
        from swarm.net.zenoh_transport import ZenohTransport

        self.arrivals: dict[int, list[float]] = {}
        self._lock = threading.Lock()
        self._transports = []
        try:
            for ep in endpoints:
                network = NetworkConfig(mode="client", connect=[ep], credentials=credentials)
                tr = self._open(lambda n=network: ZenohTransport(
                    n, identity=VIEWER if credentials else None, watch_all_alive=False))
                self._transports.append(tr)
                tr.subscribe(tr.keys.all_states(), AgentState, self._on, maxlen=1)
        except BaseException:
            self.close()
            raise

    @staticmethod
    def _open(opener, timeout_s: float = VIEWER_TIMEOUT_S):
        """opener() until it opens: the launch.json of a launch is written once its first
        router takes sessions, and the others may still be starting."""
        from swarm.core.errors import LinkError

        deadline = time.monotonic() + timeout_s
        while True:
            try:
                return opener()
            except LinkError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.5)

    def _on(self, msg) -> None:
        with self._lock:
            self.arrivals.setdefault(msg.agent_id, []).append(time.time())

    def snapshot(self) -> dict[int, list[float]]:
        with self._lock:
            return {i: sorted(v) for i, v in self.arrivals.items()}

    def close(self) -> None:
        for tr in self._transports:
            tr.close()


def _wait_for(path: Path, proc: subprocess.Popen, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while not path.exists():
        if proc.poll() is not None or time.monotonic() > deadline:
            return False
        time.sleep(0.2)
    return True


def chaos(minutes: float, seed: int, out: Path, *, routers: int = 2,
          scenario: str = SCENARIO, loss: str | None = None, quiet_s: float = QUIET_S
          ) -> dict:
    """Run the chaos benchmark into out (run/: the launch's run directory, launch.log:
    its output); returns its figures (also written to out/chaos.json). loss: None to run
    the loss bursts (this process must already be in a namespace of its own,
    ``own_network_namespace``), or why they are skipped."""
    from swarm.app.processes import ProcessGroup

    try:  # orphans of the launch (a member outliving it) come back to this process
        _libc().prctl(_PR_SET_CHILD_SUBREAPER, 1, 0, 0, 0)
    except (OSError, AttributeError):
        pass
    out.mkdir(parents=True, exist_ok=True)
    duration = minutes * 60.0
    # `swarm launch` as an operator runs it, in a process of its own: its memory is its
    # own, not the viewer's, and its members are its children (the supervisor's).
    group = ProcessGroup(out)
    launcher = group.start("launch", [
        "-m", "swarm", "launch", scenario, "--out", str(out / "run"), "--time-scale", "1",
        "--duration", repr(duration), *([] if routers == 1 else ["--routers", str(routers)])])
    rss: dict[str, list[tuple[float, int]]] = {}
    viewer = None
    epoch, arrivals, bursts = time.time(), {}, []
    applied: list[dict] = []
    resumes: list[tuple[float, int, str]] = []  # (when, pid, name) to SIGCONT
    interrupted = None
    try:
        if not _wait_for(out / "run" / "launch.json", launcher, 120.0):
            raise RuntimeError(f"the launch did not start (exit {launcher.poll()}; see "
                               f"{out}/launch.log)")
        join = json.loads((out / "run" / "launch.json").read_text())
        epoch = float(join["epoch"])
        credentials = Path(join["credentials"]) if join.get("credentials") else None
        viewer = Viewer(_endpoints(join), credentials)
        while time.time() < epoch and launcher.poll() is None:
            time.sleep(0.2)
        members = sorted(n for n in members_now(launcher.pid) if _is_member(n))
        faults = fault_schedule(seed, members, duration, start_s=SETTLE_S, quiet_s=quiet_s)
        bursts = ([] if loss is not None else
                  loss_schedule(seed, duration, faults, start_s=SETTLE_S, quiet_s=quiet_s))
        loss_port = int(_endpoints(join)[-1].rsplit(":", 1)[1])
        print(f"chaos: {len(members)} members {members}; {len(faults)} faults, "
              f"{len(bursts)} loss bursts"
              + (f" on port {loss_port}" if loss is None else f" (skipped: {loss})"),
              flush=True)
        _strike_until_the_end(launcher, epoch, duration, _timeline(epoch, faults, bursts),
                              loss_port, rss, applied, resumes)
        for _, pid, _ in resumes:  # never leave a member stopped
            _signal(pid, signal.SIGCONT)
    except BaseException as err:  # a stop or a failure here: the swarm lands now
        for _, pid, _ in resumes:
            _signal(pid, signal.SIGCONT)
        group.interrupt(["launch"])
        if not isinstance(err, KeyboardInterrupt):
            raise
        interrupted = f"interrupted ({err or 'SIGINT'}) at t = {time.time() - epoch:.0f} s"
    finally:
        try:  # the launch ends by itself (its landing takes tens of seconds)
            launcher.wait(timeout=300.0)
        except subprocess.TimeoutExpired:
            pass
        group.stop(["launch"], timeout_s=120.0)  # SIGINT (then SIGKILL) if it did not
        if viewer is not None:
            arrivals = viewer.snapshot()
            viewer.close()
    try:
        summary = json.loads((out / "run" / "summary.json").read_text())
    except (OSError, ValueError):
        summary = {}
    error = interrupted or (None if summary else f"no summary: the launch exited "
                            f"{launcher.returncode} (see {out}/launch.log)")
    figures = _figures(summary, error, applied, rss, arrivals, os.getpid(), epoch,
                       duration, routers, loss, bursts)
    (out / "chaos.json").write_text(json.dumps(figures, indent=1, default=str) + "\n")
    return figures


def _timeline(epoch: float, faults: list[Fault], bursts: list[LossBurst]
              ) -> list[tuple[float, int, object]]:
    """(UNIX s, order, what) in time order: a fault (0), a burst's start (1) and end (2)."""
    return sorted([(epoch + f.at_s, 0, f) for f in faults]
                  + [(epoch + b.at_s, 1, b) for b in bursts]
                  + [(epoch + b.at_s + b.duration_s, 2, b) for b in bursts],
                  key=lambda e: (e[0], e[1]))


def _strike_until_the_end(launcher, epoch: float, duration: float,
                          events: list[tuple[float, int, object]], loss_port: int,
                          rss: dict[str, list[tuple[float, int]]], applied: list[dict],
                          resumes: list[tuple[float, int, str]]) -> None:
    """Until the launch exits: apply each event of the timeline when it is due (appending
    what a fault did to applied, and the stopped members to resume to resumes), resume
    stopped members when due, and sample every member's RSS each RSS_EVERY_S of the
    mission into rss. A loss rule still on when this returns or raises is removed."""
    loss_on: list[list[str]] | None = None
    next_rss = 0.0
    try:
        while launcher.poll() is None:
            now = time.time()
            if next_rss <= now <= epoch + duration:  # the mission's, not the landing's
                next_rss = now + RSS_EVERY_S
                for name, pid in {"launcher": launcher.pid, **members_now(launcher.pid)}.items():
                    kb = rss_kb(pid)
                    if kb is not None:
                        rss.setdefault(f"{name} [{pid}]", []).append((now, kb))
            for when, pid, name in [r for r in resumes if r[0] <= now]:
                resumes.remove((when, pid, name))
                _signal(pid, signal.SIGCONT)
            while events and events[0][0] <= now:
                _, order, what = events.pop(0)
                if isinstance(what, Fault):
                    applied.append(_strike(what, launcher.pid, epoch, resumes))
                elif order == 1:
                    loss_on = _loss_rules(loss_port, what.probability)
                    _iptables("-A", loss_on)
                    print(f"  t = {now - epoch:6.1f} s: {what.probability:.0%} loss on port "
                          f"{loss_port} for {what.duration_s:.1f} s", flush=True)
                elif loss_on is not None:
                    _iptables("-D", loss_on)
                    loss_on = None
            time.sleep(0.05)
    finally:
        if loss_on is not None:
            _iptables("-D", loss_on)


def _signal(pid: int, sig: int) -> bool:
    try:
        os.kill(pid, sig)
        return True
    except ProcessLookupError:
        return False


def _strike(fault: Fault, launcher: int, epoch: float, resumes: list) -> dict:
    """Send fault's signal to its member (if it runs now); what was done."""
    pid = members_now(launcher).get(fault.target)
    now = time.time()
    done = {"at_s": round(now - epoch, 2), "at_unix_s": now, "target": fault.target,
            "kind": fault.kind, "pause_s": fault.pause_s, "pid": pid}
    if pid is None:
        done["skipped"] = "not running (dead, awaiting its restart)"
    elif fault.kind == "kill":
        _signal(pid, signal.SIGKILL)
    elif _signal(pid, signal.SIGSTOP):
        resumes.append((now + fault.pause_s, pid, fault.target))
    print(f"  t = {done['at_s']:6.1f} s: {fault.kind} {fault.target}"
          + (f" for {fault.pause_s:.1f} s" if fault.kind == "stop" else "")
          + (f" (skipped: {done['skipped']})" if "skipped" in done else ""), flush=True)
    return done


def _figures(summary: dict, error: str | None, applied: list[dict], rss: dict,
             arrivals: dict, me: int, epoch: float, duration: float, routers: int,
             loss: str | None, bursts: list[LossBurst]) -> dict:
    deaths = summary.get("deaths", [])
    kills = [(a["target"], a["at_unix_s"]) for a in applied
             if a["kind"] == "kill" and "skipped" not in a]
    matched, unexplained = match_deaths(kills, deaths)
    for (_, at), d, a in zip(kills, matched, [a for a in applied if a["kind"] == "kill"
                                              and "skipped" not in a], strict=True):
        if d is not None:
            a["death_seen_after_s"] = round(d["at_unix_s"] - at, 2)
            back = d.get("restarted_at_unix_s")
            a["restarted_after_s"] = None if back is None else round(back - at, 2)
    leaked = [f"{member_name(pid) or ' '.join(argv[:4])} [{pid}]"
              for pid, (argv, _) in child_processes(me).items() if rss_kb(pid) is not None]
    # The landing begins at the mission's end: its states are not the mission's.
    gaps = {aid: longest_gap(times, epoch + SETTLE_S, epoch + duration - 1.0)
            for aid, times in sorted(arrivals.items())}
    checks = verdicts(kills=kills, deaths=deaths, leaked=leaked,
                      located=summary.get("located") if summary else None, rss=rss,
                      arrivals=arrivals, routers=routers)
    return {
        "error": error, "routers": routers,
        "loss_bursts": ("skipped: " + loss) if loss is not None else
                       [{"at_s": b.at_s, "duration_s": b.duration_s,
                         "probability": b.probability} for b in bursts],
        "faults": applied,
        "kills": len(kills), "stops": sum(a["kind"] == "stop" for a in applied
                                          if "skipped" not in a),
        "deaths": len(deaths),
        "restarts": sum(d.get("restarted_at_s") is not None for d in deaths),
        "deaths_not_from_a_kill": unexplained,
        "kills_without_death": [k[0] for k, d in zip(kills, matched, strict=True) if d is None],
        "longest_gap_s": {str(a): {"gap_s": round(g, 3), "at_s": round(t - epoch, 1)}
                          for a, (g, t) in gaps.items()},
        "located": summary.get("located"), "dead_at_end": summary.get("dead_at_end"),
        "leaked": leaked,
        "rss_kb": {name: {"start": s[0][1], "end": s[-1][1],
                          "growth_after_first_minute": rss_growth(s),
                          "series": [[round(t - epoch, 1), kb] for t, kb in s]}
                   for name, s in sorted(rss.items())},
        "verdicts": [{"name": v.name, "ok": v.ok, "detail": v.detail} for v in checks],
    }


def print_figures(fig: dict) -> None:
    if fig["error"]:
        print(f"launch error: {fig['error']}")
    kills = [a for a in fig["faults"] if a["kind"] == "kill" and "skipped" not in a]
    if kills:
        print("\nkills (wall s after the kill):")
        print(tabulate([[a["at_s"], a["target"], a.get("death_seen_after_s"),
                         a.get("restarted_after_s")] for a in kills],
                       headers=["t s", "member", "death seen", "restarted"],
                       tablefmt="github"))
    print(f"\nfaults: {fig['kills']} kills, {fig['stops']} stops; deaths {fig['deaths']}, "
          f"restarts {fig['restarts']}; routers {fig['routers']}")
    if fig["deaths_not_from_a_kill"]:
        print("deaths no kill explains: " + ", ".join(
            f"{d['process']} at {d['at_s']} s (exit {d['exit_code']})"
            for d in fig["deaths_not_from_a_kill"]))
    lb = fig["loss_bursts"]
    print(f"loss bursts: {lb}" if isinstance(lb, str) else
          f"loss bursts: {len(lb)} ({sum(b['duration_s'] for b in lb):.0f} s of "
          f"{lb[0]['probability']:.0%} loss)" if lb else "loss bursts: none fell in the run")
    print("\nlongest gap of each agent's states at the viewer:")
    print(tabulate([[a, g["gap_s"], g["at_s"]] for a, g in fig["longest_gap_s"].items()],
                   headers=["agent", "gap s", "from t s"], tablefmt="github"))
    print(f"\nsource located: {fig['located']}; dead at the end: {fig['dead_at_end']}; "
          f"leaked processes: {fig['leaked'] or 'none'}")
    print("\nmemory per process (RSS kB):")
    print(tabulate([[n, r["start"], r["end"],
                     "" if r["growth_after_first_minute"] is None
                     else f"{r['growth_after_first_minute']:+.1%}"]
                    for n, r in fig["rss_kb"].items()],
                   headers=["process", "start", "end", "growth after 1st min"],
                   tablefmt="github"))
    print("\ndone criteria:")
    for v in fig["verdicts"]:
        mark = {True: "pass", False: "FAIL", None: "n/a "}[v["ok"]]
        print(f"  [{mark}] {v['name']}: {v['detail']}")


def _interrupted(signum, frame) -> None:
    raise KeyboardInterrupt(signal.Signals(signum).name)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="swarm bench chaos",
                                description=__doc__.split("\n\n")[1].replace("\n", " "))
    p.add_argument("--minutes", type=float, default=5.0, help="mission length, wall minutes")
    p.add_argument("--seed", type=int, default=0, help="seed of the fault schedule")
    p.add_argument("--routers", type=int, default=2,
                   help="routers of the launch, meshed (default 2: a router's loss is survived)")
    p.add_argument("--scenario", default=SCENARIO, help=f"default {SCENARIO}")
    p.add_argument("--no-loss", action="store_true", help="skip the packet-loss bursts")
    p.add_argument("--quiet-s", type=float, default=QUIET_S,
                   help=f"mission s at the end without a fault (default {QUIET_S:g})")
    p.add_argument("--out", type=Path, default=None,
                   help="directory for the run and chaos.json (default: a fresh temporary one)")
    p.add_argument("--check", action="store_true",
                   help="exit 1 when a done criterion fails (else 0: a benchmark)")
    ns = p.parse_args(argv)
    if ns.minutes * 60.0 < SETTLE_S + ns.quiet_s + 10.0:
        p.error(f"--minutes: at least {(SETTLE_S + ns.quiet_s + 10.0) / 60:.2f} "
                "(a settle, one fault and the quiet end)")
    if ns.routers < 1:
        p.error("--routers: at least 1")
    # Ctrl-C or SIGTERM: the launch lands and the figures so far are printed. SIGINT too
    # where a shell started this in the background with it ignored.
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, _interrupted)
    loss = "--no-loss" if ns.no_loss else own_network_namespace()
    out = ns.out or Path(tempfile.mkdtemp(prefix="chaos-"))
    t0 = time.monotonic()
    fig = chaos(ns.minutes, ns.seed, out, routers=ns.routers, scenario=ns.scenario, loss=loss,
                quiet_s=ns.quiet_s)
    print_figures(fig)
    print(f"\nwall {time.monotonic() - t0:.0f} s; figures in {out}/chaos.json")
    failed = [v for v in fig["verdicts"] if v["ok"] is False]
    return 1 if ns.check and (failed or fig["error"]) else 0


__all__ = ["Viewer", "chaos", "main", "member_name", "members_now",
           "own_network_namespace", "print_figures"]
