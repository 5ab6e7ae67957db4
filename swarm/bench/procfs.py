"""The benchmarks' view of their child processes, read from /proc (Linux)."""

from __future__ import annotations

import os
from pathlib import Path


def child_processes(parent: int) -> dict[int, tuple[list[str], float]]:
    """{pid: (argv, CPU seconds user + system)} of parent's direct children; a child that
    exits while /proc is read is left out."""
    ticks = os.sysconf("SC_CLK_TCK")
    out = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            if int(fields[1]) != parent:
                continue
            argv = [a.decode(errors="replace")
                    for a in (entry / "cmdline").read_bytes().split(b"\0") if a]
        except (OSError, ValueError, IndexError):
            continue
        out[int(entry.name)] = (argv, (int(fields[11]) + int(fields[12])) / ticks)
    return out


__all__ = ["child_processes"]
