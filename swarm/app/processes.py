"""Child processes of a launch or a benchmark, and waiting until they are ready.

``ProcessGroup`` starts children with subprocess (never fork: docs/architecture.md,
"Zenoh facts the code relies on") in their own sessions, one log file each, and
stops them by SIGINT (agents first, so they hold and disarm), killing what does
not stop. Readiness is
read from the network, not from log lines: ``wait_for_router`` opens a client
session until the router accepts it, ``wait_for_members`` waits for the
liveliness tokens the processes declare. ``Supervisor`` watches a group while it
runs: it records each member that exits and starts it again after a back-off.

A child must not outlive its launcher: on Linux each asks the kernel for SIGTERM
when its parent dies (``prctl(PR_SET_PDEATHSIG)``, set between fork and exec),
so a launcher killed with -9 does not leave a swarm flying with nobody to stop it;
SIGTERM makes every swarm process stop as on Ctrl-C (agents hold and disarm).
"""

from __future__ import annotations

import logging
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable
from pathlib import Path

import numpy as np

from swarm.app.procfs import autogroup_nice, write_autogroup_nice
from swarm.core.errors import ConfigError, LinkError, SwarmError

log = logging.getLogger("swarm.processes")


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def free_udp_base(count: int) -> int:
    """A port base p such that both PX4 SITL ports of instances 0..count-1 are free UDP
    ports now (``px4_sitl_ports``)."""
    from swarm.mavlink.px4 import px4_sitl_ports

    for _ in range(200):
        base = int(np.random.default_rng().integers(20000, 60000))
        ok = True
        for port in [p for i in range(count) for p in px4_sitl_ports(i, base)]:
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                try:
                    s.bind(("127.0.0.1", port))
                except OSError:
                    ok = False
                    break
        if ok:
            return base
    raise SwarmError("no free UDP port range for the vehicles")


_PR_SET_PDEATHSIG = 1  # linux/prctl.h
#: Wall s an agent is given to land its vehicle after SIGINT before it is killed: the
#: agent's own landing wait is shorter (swarm.runtime.agent_loop), a descent from 5 m
#: and PX4's disarm take about 15 s.
AGENT_STOP_TIMEOUT_S = 100.0


#: The kernel takes one autogroup write per 100 ms from a process without CAP_SYS_ADMIN
#: (EAGAIN otherwise, whoever wrote last): the pace of _AutogroupNicer's retries, s.
_AUTOGROUP_RETRY_S = 0.11


class _AutogroupNicer:
    """Sets children's autogroup niceness from a thread of its own, one write per
    _AUTOGROUP_RETRY_S: without CAP_SYS_ADMIN the kernel refuses a write within 100 ms of
    the last one, so of 64 agents started in a second only a few niced their own groups
    in their pre-exec. A child that has exited is passed over (its pid may be reused)."""

    def __init__(self) -> None:
        self._pending: deque[tuple[subprocess.Popen, int]] = deque()
        self._cond = threading.Condition()
        self._thread: threading.Thread | None = None

    def submit(self, proc: subprocess.Popen, value: int) -> None:
        with self._cond:
            self._pending.append((proc, value))
            if self._thread is None:
                self._thread = threading.Thread(target=self._run, name="autogroup-nicer",
                                                daemon=True)
                self._thread.start()
            self._cond.notify()

    def _run(self) -> None:
        while True:
            with self._cond:
                while not self._pending:
                    self._cond.wait()
                proc, value = self._pending[0]
            if proc.poll() is None:
                try:
                    write_autogroup_nice(proc.pid, value)
                except BlockingIOError:  # EAGAIN: too soon; the same child again later
                    time.sleep(_AUTOGROUP_RETRY_S)
                    continue
                except OSError as err:
                    log.debug("autogroup of %d not set: %s", proc.pid, err)
            with self._cond:
                self._pending.popleft()


_AUTOGROUP_NICER = _AutogroupNicer()


def _term_with_parent(parent: int, nice: int = 0) -> Callable[[], None] | None:
    """A preexec_fn asking for SIGTERM when the launcher (pid parent) dies and adding
    `nice` to the child's niceness; None where prctl is not available (not Linux), and
    then only the niceness is set.

    A child given a niceness also runs under SCHED_BATCH where there is one: the
    scheduler then lets none of its wake-ups (a datagram, a sample arriving) preempt a
    running process. Niceness alone did not protect a 64-vehicle fleet: each datagram
    it sent woke an agent that took the core from it at once, and a burst of them held
    it off its physics for 0.3 s.

    Where the kernel groups processes by session (autogroup, on by default in most
    distributions' kernels), the niceness is also the child's session group's: every
    child starts a session of its own, and the scheduler shares the cores between
    those groups first, by each group's own niceness, whatever the niceness of the
    processes in them. Without it 64 agents at nice 5 were 64 groups at nice 0: the
    fleet, one group among 67, waited on the run queue 98 % of the time and stalled
    for up to 1.5 s, about once a second."""
    def renice() -> None:
        if nice:
            os.nice(nice)
            try:  # the session group's niceness too (below)
                write_autogroup_nice("self", os.nice(0))
            except OSError:  # no autogroups, not allowed, or too soon: ProcessGroup.start
                pass  # sees to the last
            if hasattr(os, "sched_setscheduler") and hasattr(os, "SCHED_BATCH"):
                try:
                    os.sched_setscheduler(0, os.SCHED_BATCH, os.sched_param(0))
                except OSError:  # not allowed here: the niceness still applies
                    pass

    if not sys.platform.startswith("linux"):
        return renice if nice else None
    import ctypes

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        prctl = libc.prctl
    except (OSError, AttributeError):
        return renice if nice else None

    def preexec() -> None:
        prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
        renice()
        if os.getppid() != parent:  # the launcher died before prctl took effect
            os.kill(os.getpid(), signal.SIGTERM)

    return preexec


class ProcessGroup:
    """Child processes in their own sessions; stopped by signal, exit codes kept."""

    def __init__(self, log_dir: Path) -> None:
        self.log_dir = Path(log_dir)
        self.procs: dict[str, subprocess.Popen] = {}
        self.exit_codes: dict[str, int | None] = {}
        self._commands: dict[str, tuple[list[str], dict | None, int, str | None]] = {}
        self._interrupted: dict[str, subprocess.Popen] = {}  # name -> the process signalled

    def start(self, name: str, args: list[str], env: dict | None = None,
              append: bool = False, nice: int = 0, program: str | None = None
              ) -> subprocess.Popen:
        """Start `python args...` (or `program args...`: another executable, PX4 SITL's
        say) as `name`, its output in log_dir/name.log; nice: added to the child's
        niceness (>= 0: a lower CPU priority than the launcher's)."""
        if nice < 0:
            raise ConfigError(f"nice: must be >= 0, got {nice}")
        self._commands[name] = (list(args), env, nice, program)
        mode = "a" if append else "w"
        with open(self.log_dir / f"{name}.log", mode) as out:  # the child keeps its own copy
            proc = subprocess.Popen(
                [program or sys.executable, *args], stdout=out, stderr=subprocess.STDOUT,
                start_new_session=True, preexec_fn=_term_with_parent(os.getpid(), nice),
                env={**os.environ, **(env or {}), "PYTHONUNBUFFERED": "1"},
            )
        self.procs[name] = proc
        if nice:
            # The child's pre-exec nices its own autogroup, unless the kernel found it too
            # soon after another such write: then a thread does it, at the kernel's pace.
            wanted = min(19, os.nice(0) + nice)
            if autogroup_nice(proc.pid) not in (None, wanted):
                _AUTOGROUP_NICER.submit(proc, wanted)
        return proc

    def restart(self, name: str) -> subprocess.Popen:
        """Start name again with the command it was started with (its log appended)."""
        args, env, nice, program = self._commands[name]
        return self.start(name, args, env, append=True, nice=nice, program=program)

    def alive(self) -> list[str]:
        return [n for n, p in self.procs.items() if p.poll() is None]

    def interrupt(self, names: list[str]) -> None:
        """SIGINT to each of names still running, once per process, without waiting
        (stop() waits). Once only: a second SIGINT that lands after a member's own handler
        is gone, while it exits, would kill it with the signal instead of its exit code."""
        for n in names:
            p = self.procs.get(n)
            if p is not None and p.poll() is None and self._interrupted.get(n) is not p:
                p.send_signal(signal.SIGINT)
                self._interrupted[n] = p

    def stop(self, names: list[str], timeout_s: float = 10.0) -> None:
        self.interrupt(names)
        deadline = time.monotonic() + timeout_s
        for n in names:
            p = self.procs.get(n)
            if p is None:
                continue
            try:
                p.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                log.warning("%s did not stop on SIGINT; killing it", n)
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
            self.exit_codes[n] = p.returncode

    def stop_all(self) -> None:
        # Agents first (they land their vehicles and wait for the disarm: tens of seconds
        # from a few metres up), then the rest.
        agents = [n for n in self.procs if n.startswith("agent")]
        vehicles = [n for n in self.procs if n.startswith(("vehicle", "px4"))]
        others = [n for n in self.procs if n not in agents + vehicles and n != "router"]
        self.stop(agents, timeout_s=AGENT_STOP_TIMEOUT_S)
        for names in (vehicles, others, ["router"]):
            self.stop(names)


class Supervisor:
    """Watches a ProcessGroup during a launch: records deaths, restarts on failure.

    policy "on-failure": a member that exits early is started again after a back-off
    of backoff_s * 2**k wall s (k = restarts so far, at most max_backoff_s), up to
    max_restarts times; "no": it stays dead. Never raises. Each death and restart is
    told on logger (default: this module's); clock: the wall clock of the back-off, s.
    """

    def __init__(self, group: ProcessGroup, policy: str = "on-failure",
                 backoff_s: float = 1.0, max_backoff_s: float = 8.0,
                 max_restarts: int = 5, logger: logging.Logger | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.group, self.policy = group, policy
        self.log = logger or log
        self.clock = clock
        self.backoff_s, self.max_backoff_s, self.max_restarts = (
            backoff_s, max_backoff_s, max_restarts)
        self.deaths: list[dict] = []
        self._restarts: dict[str, int] = {}
        self._due: dict[str, tuple[float, dict]] = {}  # name -> (wall time, its death)

    def check(self, sim_t: float) -> None:
        """Record new deaths and start what is due (call every loop)."""
        now = self.clock()
        for name, proc in list(self.group.procs.items()):
            code = proc.poll()
            if code is None or name in self._due or self._recorded(name, proc):
                continue
            death = {"process": name, "at_s": round(sim_t, 2), "at_unix_s": time.time(),
                     "exit_code": code, "pid": proc.pid, "restarted_at_s": None}
            self.deaths.append(death)
            k = self._restarts.get(name, 0)
            if self.policy == "on-failure" and k < self.max_restarts:
                wait = min(self.backoff_s * 2**k, self.max_backoff_s)
                self.log.warning("%s exited with %s at t = %.1f s; restarting in %.0f s",
                                 name, code, sim_t, wait)
                self._due[name] = (now + wait, death)
            else:
                self.log.error("%s exited with %s at t = %.1f s; not restarted (policy %s, "
                               "%d restarts)", name, code, sim_t, self.policy, k)
        for name, (when, death) in list(self._due.items()):
            if now >= when:
                del self._due[name]
                self._restarts[name] = self._restarts.get(name, 0) + 1
                self.group.restart(name)
                death["restarted_at_s"] = round(sim_t, 2)
                death["restarted_at_unix_s"] = time.time()
                self.log.info("%s restarted at t = %.1f s", name, sim_t)

    def _recorded(self, name: str, proc) -> bool:
        return any(d["process"] == name and d["pid"] == proc.pid for d in self.deaths)

    def dead_at_end(self) -> list[str]:
        """Members not running now (one waiting out its restart back-off counts too)."""
        return sorted(n for n, p in self.group.procs.items() if p.poll() is not None)


class StartupStopped(KeyboardInterrupt):
    """A stop (SIGINT, SIGTERM or a caller's stop event) while a swarm was starting.

    A KeyboardInterrupt, so that every shell treats it as the user's interrupt. The
    launcher raises it from its stop event, so its caller should turn signals into
    that event (``shell.StopOnSignals``) rather than rely on Python's own
    KeyboardInterrupt: Python runs a signal's handler wherever Python code runs next,
    logging's after-fork hook inside ``subprocess`` among others, and drops what is
    raised there ("Exception ignored in: _releaseLock"), so a SIGINT that lands while
    members are being forked can be lost."""


def stop_check(stop: threading.Event | None, what: str) -> None:
    """Raise StartupStopped (naming what was being done) if stop is set."""
    if stop is not None and stop.is_set():
        raise StartupStopped(f"stopped while {what}")


def wait_until(
    condition: Callable[[], bool], timeout_s: float, what: str, poll_s: float = 0.05,
    alive: Callable[[], str | None] | None = None, stop: threading.Event | None = None,
) -> None:
    """Return once condition() holds; SwarmError naming `what` after timeout_s wall s.

    alive() may return a reason to give up early (a child that exited), or None; a
    set stop raises StartupStopped.
    """
    deadline = time.monotonic() + timeout_s
    while True:
        stop_check(stop, f"waiting for {what}")
        if condition():
            return
        reason = alive() if alive is not None else None
        if reason is not None:
            raise SwarmError(f"gave up waiting for {what}: {reason}")
        if time.monotonic() >= deadline:
            raise SwarmError(f"{what} not within {timeout_s:g} s")
        time.sleep(poll_s)


def _exited(proc: subprocess.Popen, log_path: Path | None) -> str | None:
    if proc.poll() is None:
        return None
    if log_path is None:
        return f"the router exited with {proc.returncode}"
    tail = log_path.read_text(errors="replace")[-500:] if log_path.exists() else ""
    return f"{log_path.stem} exited with {proc.returncode}: {tail}"


def wait_for_router(endpoint: str, timeout_s: float, proc: subprocess.Popen,
                    log_path: Path | None = None, credentials: Path | None = None,
                    stop: threading.Event | None = None) -> None:
    """Until a client session to endpoint opens (the router accepts members); with
    credentials, as the launcher (mutual TLS)."""
    from swarm.net.acl import LAUNCHER
    from swarm.net.netconfig import NetworkConfig
    from swarm.net.zenoh_transport import ZenohTransport

    network = NetworkConfig(mode="client", connect=[endpoint], credentials=credentials)

    def accepts() -> bool:
        try:
            with ZenohTransport(network, identity=LAUNCHER, watch_all_alive=False):
                return True
        except LinkError:
            return False

    wait_until(accepts, timeout_s, f"the router at {endpoint}", poll_s=0.1,
               alive=lambda: _exited(proc, log_path), stop=stop)


def wait_for_members(transport, agent_ids: Iterable[int], roles: Iterable[str],
                     timeout_s: float, group: ProcessGroup | None = None,
                     stop: threading.Event | None = None) -> None:
    """Until every agent id and role holds its liveliness token on transport."""
    want_ids, want_roles = set(agent_ids), set(roles)

    def missing() -> str:
        ids = sorted(want_ids - transport.alive_members())
        roles_left = sorted(want_roles - transport.alive_roles())
        return ", ".join([*(f"agent {i}" for i in ids), *roles_left])

    def dead() -> str | None:
        if group is None:
            return None
        gone = [n for n, p in group.procs.items() if p.poll() is not None]
        return f"process(es) exited: {', '.join(gone)}" if gone else None

    try:
        wait_until(lambda: not missing(), timeout_s, "the swarm's members", alive=dead,
                   stop=stop)
    except SwarmError as err:
        raise SwarmError(f"{err} (still missing: {missing() or 'none'})") from None



__all__ = [
    "ProcessGroup",
    "Supervisor",
    "autogroup_nice",
    "StartupStopped",
    "free_tcp_port",
    "free_udp_base",
    "wait_for_members",
    "wait_for_router",
    "stop_check",
    "wait_until",
]
