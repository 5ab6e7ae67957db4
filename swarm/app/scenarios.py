"""Built-in scenarios and TOML loading (a shell module: it reads files)."""

from __future__ import annotations

import tomllib
from importlib import resources
from pathlib import Path

import tomli_w

from swarm.core.config import NONE_WORD, Scenario, scenario_from_dict
from swarm.core.errors import ConfigError

_PACKAGE_DIR = "scenario_files"


#: What `swarm launch` and `swarm simulate` fly when no scenario is named.
DEFAULT_SCENARIO = "plume-estimate"


def builtin_names() -> list[str]:
    """Names of the scenarios shipped with the package, sorted."""
    root = resources.files("swarm") / _PACKAGE_DIR
    return sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".toml"))


def _parse_toml(text: str, source: str) -> dict:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{source}: not valid TOML: {err}") from None


def load_scenario(name_or_path: str | Path, agents: int | None = None,
                  **overrides: object) -> Scenario:
    """A built-in scenario by name, or a TOML file by path; overrides replace top-level fields.

    agents: resize the swarm with `with_agents` (None keeps the file's).
    Raises ConfigError naming the file, the field and the bad value.
    """
    sc = _load(name_or_path, overrides)
    return sc if agents is None else with_agents(sc, agents)


MAX_AGENTS = 255  # MAVLink system ids


def with_agents(sc: Scenario, n: int) -> Scenario:
    """Scenario sc resized to n agents, deterministic for (sc.seed, n); sc itself if n is
    its size already.

    - graph: a random spanning tree from the leader (``spanning_tree_graph``: agent 1
      pinned, each other agent hears one earlier agent), so every agent is reachable
      and the distributed Jacobi solve is exact after the tree's depth in ticks; a
      scenario whose decision is "pinned" gets a star instead (agent 1 pinned and
      hearing everyone, the others hearing agent 1), as that decision requires; a
      "ranked" graph policy keeps its own rule (``swarm.core.membership``);
    - starts: a sunflower disc about the centre of sc's starts, about 2 m apart,
      never narrower than sc's own spread;
    - formation offsets, if sc has them: a line through sc's line direction with its
      mean spacing.
    Raises ConfigError for n outside 1..255.
    """
    import math

    import numpy as np

    from swarm.core.graph import spanning_tree_graph

    if not 1 <= n <= MAX_AGENTS:
        raise ConfigError(f"--agents: need 1..{MAX_AGENTS} (MAVLink system ids), got {n}")
    if n == sc.n_agents:
        return sc
    rng = np.random.default_rng(np.random.SeedSequence([sc.seed, n, 0x5CA1E]))
    if sc.graph.decision == "pinned":
        adjacency = np.zeros((n, n))
        adjacency[0, 1:] = 1.0
        adjacency[1:, 0] = 1.0
        pinning = np.zeros(n)
        pinning[0] = 1.0
    else:
        g = spanning_tree_graph(n, rng)
        adjacency, pinning = g.adjacency, g.pinning
    starts0 = np.array(sc.initial_positions, float)
    centre = starts0.mean(axis=0)
    spread = float(np.linalg.norm(starts0 - centre, axis=1).max()) if sc.n_agents > 1 else 0.0
    radius = max(spread, 1.0 * math.sqrt(n))  # sunflower: about 2 m between neighbours
    k = np.arange(n) + 0.5
    r = radius * np.sqrt(k / n)
    theta = k * math.pi * (3.0 - math.sqrt(5.0))
    starts = centre + np.column_stack([r * np.cos(theta), r * np.sin(theta)])
    offsets = None
    if sc.formation_offsets is not None and sc.n_agents > 1:
        o = np.array(sc.formation_offsets, float)
        direction = o[-1] - o[0]
        length = float(np.linalg.norm(direction))
        unit = direction / length if length > 0 else np.array([0.0, 1.0])
        spacing = length / (sc.n_agents - 1) if length > 0 else 2.0
        offsets = (spacing * (np.arange(n) - (n - 1) / 2.0)[:, None] * unit).round(6).tolist()
    data = sc.model_dump()
    data.update(name=f"{sc.name}-{n}", initial_positions=starts.round(3).tolist(),
                formation_offsets=offsets,
                description=f"{sc.description} Resized to {n} agents on a spanning tree "
                "(swarm.app.scenarios.with_agents).")
    if sc.graph.policy == "ranked":  # the policy's own graph of n agents (filled on load)
        data["graph"] = {**data["graph"], "adjacency": None, "pinning": None}
    else:
        data["graph"] = {**data["graph"], "adjacency": adjacency.tolist(),
                         "pinning": pinning.tolist()}
    return scenario_from_dict(data, f"{sc.name} with {n} agents")


def _load(name_or_path: str | Path, overrides: dict) -> Scenario:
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


__all__ = ["MAX_AGENTS", "builtin_names", "describe_builtins", "load_scenario",
           "load_scenario_text", "scenario_to_toml", "with_agents"]
