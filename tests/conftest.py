"""Fixtures shared by every test tier."""

import pytest

from swarm.app.scenarios import load_scenario, scenario_to_toml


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
