"""`swarm launch` splits its vehicles over fleet processes of up to FLEET_SIZE."""

from __future__ import annotations

import json
import re

import pytest

from swarm.app import launcher

pytestmark = [pytest.mark.integration, pytest.mark.system]  # a launch: real processes


def test_fleet_ranges_cover_every_vehicle_once_in_order():
    assert launcher.fleet_ranges(4) == [(1, 4)]
    assert launcher.fleet_ranges(64) == [(1, 32), (33, 64)]
    assert launcher.fleet_ranges(65) == [(1, 32), (33, 64), (65, 65)]
    assert launcher.fleet_ranges(5, size=2) == [(1, 2), (3, 4), (5, 5)]
    with pytest.raises(ValueError, match="size must be >= 1"):
        launcher.fleet_ranges(4, size=0)
    assert launcher.fleet_processes(4) == [("vehicles", "1-4")]
    assert launcher.fleet_processes(40) == [("vehicles1-32", "1-32"), ("vehicles33-40", "33-40")]


def test_a_launch_flies_every_vehicle_from_fleets_of_its_size(tmp_path, monkeypatch):
    """Fleets of 2 for 4 agents: two fleet processes, each answering its own two agents
    (their MAVLink endpoints and keys), and every agent flies to the end."""
    monkeypatch.setattr(launcher, "FLEET_SIZE", 2)
    out = tmp_path / "run"
    summary = launcher.launch("scale-consensus", out, time_scale=2.0, duration_s=8.0,
                              agents=4)
    assert summary["dead_at_end"] == [], summary["deaths"]
    recorded = summary["states_recorded"]
    assert sorted(int(k) for k in recorded) == [1, 2, 3, 4], recorded
    assert min(recorded.values()) > 50, recorded
    logs = out / "logs"
    assert not (logs / "vehicles.log").exists()
    for (lo, hi), others in (((1, 2), (3, 4)), ((3, 4), (1, 2))):
        text = (logs / f"vehicles{lo}-{hi}.log").read_text()
        for i in (lo, hi):  # each of its vehicles was flown by its agent
            assert re.search(rf"vehicle {i} stopped: .*setpoints=\d+", text), text
        assert all(f"vehicle {i} stopped" not in text for i in others), text
    assert json.loads((out / "summary.json").read_text())["dead_at_end"] == []
