"""Tests about the package itself: pure core, complete __all__, truthful CLI."""

import ast
import importlib
import pkgutil
from pathlib import Path

import pytest

import swarm
from swarm.cli import DELEGATED, build_parser

CORE = ["graph", "controller", "decision", "planning", "dynamics", "plume", "config",
        "messages", "metrics", "simulator", "agent_logic", "errors", "baselines"]
FORBIDDEN = {"zenoh", "pymavlink", "socket", "time", "subprocess", "threading", "os"}


@pytest.mark.parametrize("name", CORE)
def test_core_modules_do_no_io(name):
    tree = ast.parse(Path(swarm.__file__).with_name(f"{name}.py").read_text())
    imported = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            imported |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            imported.add(node.module.split(".")[0])
    assert not imported & FORBIDDEN, f"swarm.{name} imports {imported & FORBIDDEN}"
    src = Path(swarm.__file__).with_name(f"{name}.py").read_text()
    assert "open(" not in src and "print(" not in src


def test_all_is_complete_and_resolvable():
    for info in pkgutil.iter_modules(swarm.__path__):
        mod = importlib.import_module(f"swarm.{info.name}")
        names = getattr(mod, "__all__", None)
        if names is None:
            continue
        for n in names:
            assert hasattr(mod, n), f"swarm.{info.name}.__all__ names missing {n}"
        public = {k for k, v in vars(mod).items()
                  if not k.startswith("_") and getattr(v, "__module__", None) == mod.__name__
                  and (isinstance(v, type) or callable(v))}
        assert public <= set(names), f"swarm.{info.name}: not in __all__: {public - set(names)}"


def test_every_subcommand_is_listed_and_importable():
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    for name in ["simulate", "scenarios", "bench", *DELEGATED]:
        assert name in sub.choices
    for module, _ in DELEGATED.values():
        assert hasattr(importlib.import_module(module), "main")
