"""Fixtures shared by every test tier, and the check that a test's tier is what it starts.

The tiers are markers (pyproject.toml): ``integration`` for real zenoh sessions and
sockets on 127.0.0.1, ``system`` for OS processes. The fast run,
``pytest -m "not integration and not system"``, is every test marked neither, so:

- a test under tests/unit carries neither marker (a test that needs one belongs under
  tests/integration): checked when the tests are collected;
- a test not marked ``system`` starts no process, and a test marked neither opens no
  zenoh session and binds or connects no socket: checked while each test runs, where
  the attempt fails (and fails the test even if the code under test swallowed the error).
"""

from __future__ import annotations

import multiprocessing.util
import os
import socket
import subprocess
from pathlib import Path

import pytest
import zenoh

from swarm.app.scenarios import load_scenario, scenario_to_toml

_TIERS = ("integration", "system")
_UNIT = Path(__file__).parent / "unit"
# Started by a library on its own, once per machine, not by the code under test:
# matplotlib lists the system's fonts with fc-list when it builds its font cache.
_LIBRARY_PROCESSES = frozenset({"fc-list"})


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    marked = [item.nodeid for item in items
              if item.path.is_relative_to(_UNIT)
              and any(item.get_closest_marker(tier) for tier in _TIERS)]
    if marked:
        raise pytest.UsageError(
            "tests under tests/unit must be pure (no process, no zenoh session, no socket); "
            "move these to tests/integration: " + ", ".join(marked))


class _TierGuard:
    """Refuses what a test's markers do not allow, and remembers each refusal."""

    def __init__(self, nodeid: str) -> None:
        self.nodeid = nodeid
        self.refused: list[str] = []

    def refuse(self, what: str, marker: str) -> None:
        self.refused.append(f"{what} (needs @pytest.mark.{marker})")
        raise RuntimeError(f"{self.nodeid} {what}, but it is not marked {marker}")


@pytest.fixture(autouse=True)
def _tier_guard(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch):
    node = request.node
    system = node.get_closest_marker("system") is not None
    integration = node.get_closest_marker("integration") is not None
    guard = _TierGuard(node.nodeid)
    if not system:
        execute_child = subprocess.Popen._execute_child

        def refuse_process(self, args, *rest, **kw):
            argv = [args] if isinstance(args, str | bytes) else list(args)
            if Path(str(argv[0])).name not in _LIBRARY_PROCESSES:
                guard.refuse(f"started a process {argv[:3]}", "system")
            return execute_child(self, args, *rest, **kw)

        monkeypatch.setattr(subprocess.Popen, "_execute_child", refuse_process)

        def refuse_fork(name: str):
            def refuse(*args, **kw):
                guard.refuse(f"called {name}", "system")
            return refuse

        # multiprocessing's workers: forked, or spawned without subprocess.
        for module, name in ((os, "fork"), (os, "posix_spawn"), (os, "posix_spawnp"),
                             (multiprocessing.util, "spawnv_passfds")):
            monkeypatch.setattr(module, name, refuse_fork(f"{module.__name__}.{name}"))
    if not (system or integration):
        def refuse_session(*args, **kw):
            guard.refuse("opened a zenoh session", "integration")

        def refuse_socket(name: str):
            def refuse(self, address, *args, **kw):
                self.close()  # a refused socket left open would warn at collection
                guard.refuse(f"called socket.{name}({address!r})", "integration")
            return refuse

        monkeypatch.setattr(zenoh, "open", refuse_session)
        for name in ("bind", "connect", "connect_ex"):
            monkeypatch.setattr(socket.socket, name, refuse_socket(name))
    yield
    if guard.refused:
        pytest.fail(f"{node.nodeid}: " + "; ".join(guard.refused), pytrace=False)


@pytest.fixture
def cut_graph(tmp_path):
    """A TOML file: plume-consensus with agents 3 and 4 unreachable from the virtual leader
    (agent 4 hears only 3, agent 3 only 4; agents 1 and 2 are pinned)."""
    sc = load_scenario("plume-consensus")
    cut = sc.model_copy(update={"graph": sc.graph.model_copy(update={
        "adjacency": [[0, 1, 0, 0], [0, 0, 0, 0], [0, 0, 0, 1], [0, 0, 1, 0]],
        "pinning": [1, 1, 0, 0]})})
    path = tmp_path / "cut.toml"
    path.write_text(scenario_to_toml(cut))
    return path
