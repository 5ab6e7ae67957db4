"""Tests about the package itself: the layers, no import circles, complete __all__, CLI."""

import importlib
import pkgutil
from pathlib import Path

import grimp
import pytest

from swarm.cli import PROCESS_COMMANDS, build_parser, process_command

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("swarm", "agents", "plume_server")


def test_import_linter_contracts_hold(capsys):
    # The layers (pyproject.toml [tool.importlinter]): core pure, no upward import,
    # the library independent of agents/ and plume_server/. In this process, as
    # `lint-imports --no-cache` would check them (a unit test starts no process).
    import logging

    from importlinter.cli import lint_imports

    # import-linter configures logging with disable_existing_loggers: every logger made
    # so far would stay disabled for the tests after this one (their caplog saw nothing).
    loggers = [lg for lg in logging.root.manager.loggerDict.values()
               if isinstance(lg, logging.Logger)]
    disabled = [lg.disabled for lg in loggers]
    try:
        code = lint_imports(config_filename=str(ROOT / "pyproject.toml"), no_cache=True)
    finally:
        for lg, was in zip(loggers, disabled, strict=True):
            lg.disabled = was
    out = capsys.readouterr().out
    assert code == 0, out[-3000:]
    assert "0 broken" in out


def _cycle(graph) -> list[str] | None:
    """One import cycle among the project's modules, or None (iterative DFS)."""
    modules = sorted(m for m in graph.modules if m.split(".")[0] in PACKAGES)
    state: dict[str, int] = {}  # 1 on the stack, 2 done
    for start in modules:
        if state.get(start):
            continue
        stack = [(start, iter(sorted(graph.find_modules_directly_imported_by(start))))]
        path = [start]
        state[start] = 1
        while stack:
            node, children = stack[-1]
            # (a module importing itself under __main__ is not a circle between modules)
            child = next((c for c in children if c.split(".")[0] in PACKAGES and c != node),
                         None)
            if child is None:
                state[node] = 2
                stack.pop()
                path.pop()
                continue
            if state.get(child) == 1:
                return path[path.index(child):] + [child]
            if not state.get(child):
                state[child] = 1
                path.append(child)
                stack.append((child, iter(sorted(graph.find_modules_directly_imported_by(child)))))
    return None


def test_no_import_circles_between_modules():
    graph = grimp.build_graph(*PACKAGES)
    cycle = _cycle(graph)
    assert cycle is None, " -> ".join(cycle)


def test_cycle_finder_finds_a_planted_circle():
    graph = grimp.ImportGraph()
    for a, b in (("swarm.a", "swarm.b"), ("swarm.b", "swarm.c"), ("swarm.c", "swarm.a")):
        graph.add_import(importer=a, imported=b)
    assert _cycle(graph) == ["swarm.a", "swarm.b", "swarm.c", "swarm.a"]


def _all_modules():
    for pkg_name in PACKAGES:
        pkg = importlib.import_module(pkg_name)
        yield pkg_name
        for info in pkgutil.walk_packages(pkg.__path__, prefix=f"{pkg_name}."):
            if not info.name.endswith("__main__"):
                yield info.name


@pytest.mark.parametrize("name", sorted(_all_modules()))
def test_all_is_complete_and_resolvable(name):
    mod = importlib.import_module(name)
    if mod.__file__ and mod.__file__.endswith("__init__.py") and not hasattr(mod, "__all__"):
        public = {k for k, v in vars(mod).items() if not k.startswith("_")
                  and getattr(v, "__module__", None) == name}
        assert not public, f"{name} defines {public} but has no __all__"
        return
    names = getattr(mod, "__all__", None)
    assert names is not None, f"{name} has no __all__"
    for n in names:
        assert hasattr(mod, n), f"{name}.__all__ names missing {n}"
    public = {k for k, v in vars(mod).items()
              if not k.startswith("_") and getattr(v, "__module__", None) == mod.__name__
              and (isinstance(v, type) or callable(v))}
    assert public <= set(names), f"{name}: not in __all__: {public - set(names)}"


def test_every_subcommand_is_listed_and_each_process_command_is_installed():
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    for name in ["simulate", "scenarios", "bench", *PROCESS_COMMANDS]:
        assert name in sub.choices
    for name in PROCESS_COMMANDS:
        assert callable(process_command(name)), f"no entry point for `swarm {name}`"
    assert process_command("no-such-command") is None
