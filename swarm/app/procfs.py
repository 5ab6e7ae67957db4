"""Figures of live processes read from /proc (Linux): the one reader of /proc here.

The launcher sets its children's autogroup niceness through it, and the benchmarks
read their children's CPU, memory and command lines. Every reader returns None (or
leaves the process out) for a process that is gone or unreadable: a child may exit
while its files are read. See proc(5) and sched(7).
"""

from __future__ import annotations

import os
from pathlib import Path

#: Fields of /proc/PID/stat after the command name: utime and stime, in clock ticks.
_UTIME, _STIME = 11, 12


def _stat_fields(pid: int | str) -> list[str] | None:
    """/proc/PID/stat's fields after "(comm)" (the name may hold spaces and parentheses):
    [0] is the state, [1] the parent's pid; None for a process gone or unreadable."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None


def _cpu_of(fields: list[str] | None) -> float | None:
    try:
        return (int(fields[_UTIME]) + int(fields[_STIME])) / os.sysconf("SC_CLK_TCK")
    except (TypeError, IndexError, ValueError):
        return None


def cpu_seconds(pid: int) -> float | None:
    """CPU s (user + system) process pid has used so far; None if it is gone."""
    return _cpu_of(_stat_fields(pid))


def rss_kb(pid: int) -> int | None:
    """Resident set size (VmRSS) of process pid, kB; None if it is gone (or a zombie)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except (OSError, IndexError, ValueError):
        return None
    return None


def child_processes(parent: int) -> dict[int, tuple[list[str], float]]:
    """{pid: (argv, CPU seconds user + system)} of parent's direct children; a child that
    exits while /proc is read is left out."""
    out = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        fields = _stat_fields(entry.name)
        try:
            if fields is None or int(fields[1]) != parent:
                continue
            argv = [a.decode(errors="replace")
                    for a in (entry / "cmdline").read_bytes().split(b"\0") if a]
        except (OSError, ValueError, IndexError):
            continue
        cpu = _cpu_of(fields)
        if cpu is not None:
            out[int(entry.name)] = (argv, cpu)
    return out


def autogroup_nice(pid: int | str) -> int | None:
    """The niceness of process pid's autogroup ("self": this process's); None where
    there are none (or no such process)."""
    try:
        fields = Path(f"/proc/{pid}/autogroup").read_text().split()
    except OSError:
        return None
    return int(fields[-1]) if len(fields) == 3 and fields[1] == "nice" else None


def write_autogroup_nice(pid: int | str, value: int) -> None:
    """Set process pid's autogroup niceness to value ("self": this process's). The file
    reads "/autogroup-ID nice N", and writing N sets it; raising it needs no privilege.
    OSError as the kernel says (EAGAIN: too soon after another write; ENOENT: no
    autogroups, or no such process). One os.write, no buffering: it runs between fork
    and exec too."""
    fd = os.open(f"/proc/{pid}/autogroup", os.O_WRONLY)
    try:
        os.write(fd, str(value).encode())
    finally:
        os.close(fd)


__all__ = ["autogroup_nice", "child_processes", "cpu_seconds", "rss_kb",
           "write_autogroup_nice"]
