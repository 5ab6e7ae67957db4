"""Built-in scenarios and TOML loading (a shell module: it reads files)."""

from __future__ import annotations

import tomllib
from importlib import resources
from pathlib import Path

from swarm.config import Scenario, scenario_from_dict
from swarm.errors import ConfigError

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


def describe_builtins() -> list[tuple[str, str]]:
    """(name, description) of each built-in scenario."""
    return [(n, load_scenario(n).description) for n in builtin_names()]





def _toml_value(v: object) -> str:
    import json

    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(float(v)) if isinstance(v, float) else str(v)
    return json.dumps(v)  # strings and (nested) lists of numbers are valid TOML as JSON


def scenario_to_toml(scenario) -> str:
    """A TOML text that `load_scenario` reads back to an equal Scenario."""
    data = scenario.model_dump(mode="json")
    top = [f"{k} = {_toml_value(v)}" for k, v in data.items()
           if v is not None and not isinstance(v, dict)]
    tables = []
    for k, v in data.items():
        if isinstance(v, dict):
            rows = [f"{kk} = {_toml_value(vv)}" for kk, vv in v.items() if vv is not None]
            tables.append(f"[{k}]\n" + "\n".join(rows))
    return "\n".join(top) + "\n\n" + "\n\n".join(tables) + "\n"
__all__ = ["builtin_names", "describe_builtins", "load_scenario", "scenario_to_toml"]
