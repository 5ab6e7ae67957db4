"""Built-in scenarios and TOML loading (a shell module: it reads files)."""

from __future__ import annotations

import tomllib
from importlib import resources
from pathlib import Path

import tomli_w

from swarm.core.config import NONE_WORD, Scenario, scenario_from_dict
from swarm.core.errors import ConfigError

_PACKAGE_DIR = "scenario_files"


def builtin_names() -> list[str]:
    """Names of the scenarios shipped with the package, sorted."""
    root = resources.files("swarm") / _PACKAGE_DIR
    return sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".toml"))


def _parse_toml(text: str, source: str) -> dict:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{source}: not valid TOML: {err}") from None


def load_scenario(name_or_path: str | Path, **overrides: object) -> Scenario:
    """A built-in scenario by name, or a TOML file by path; overrides replace top-level fields.

    Raises ConfigError naming the file, the field and the bad value.
    """
    text_source = str(name_or_path)
    path = Path(name_or_path)
    if str(name_or_path) in builtin_names():
        res = resources.files("swarm") / _PACKAGE_DIR / f"{name_or_path}.toml"
        text = res.read_text(encoding="utf-8")
    elif path.is_file():
        text = path.read_text(encoding="utf-8")
    else:
        known = ", ".join(builtin_names())
        raise ConfigError(
            f"scenario {text_source!r}: no such built-in scenario or file (built-ins: {known})"
        )
    data = _parse_toml(text, text_source)
    data.update({k: v for k, v in overrides.items() if v is not None})
    return scenario_from_dict(data, text_source)


def load_scenario_text(text: str, source: str) -> Scenario:
    """A scenario from TOML text (e.g. one kept in a recording); source names it in errors."""
    return scenario_from_dict(_parse_toml(text, source), source)


def describe_builtins() -> list[tuple[str, str]]:
    """(name, description) of each built-in scenario."""
    return [(n, load_scenario(n).description) for n in builtin_names()]


def _none_to_word(value: object) -> object:
    if value is None:
        return NONE_WORD
    if isinstance(value, dict):
        return {k: _none_to_word(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_none_to_word(v) for v in value]
    return value


def scenario_to_toml(scenario: Scenario) -> str:
    """A TOML text (tomli-w) that `load_scenario` reads back to an equal Scenario.

    TOML has no null: a field that is None is written as the string "none",
    which the config models read back as None (``swarm.core.config.NONE_WORD``).
    """
    return tomli_w.dumps(_none_to_word(scenario.model_dump(mode="json")))


__all__ = ["builtin_names", "describe_builtins", "load_scenario",
    "load_scenario_text", "scenario_to_toml"]
