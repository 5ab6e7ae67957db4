"""`swarm bench core`'s fleet rows measure the work they name: every vehicle streams its
default telemetry and accepts every signed setpoint sent to it."""

from __future__ import annotations

import pytest

from swarm.bench.core import fleet_rows
from swarm.mavlink.vehicle import StreamRates


def test_fleet_rows_stream_the_default_telemetry_and_accept_every_setpoint():
    (row,) = fleet_rows(sizes=(3,), sim_s=4.0, setpoint_hz=20.0)
    rates = StreamRates()
    # + the heartbeat; each stream also sends once at the start (6 frames in 4 s)
    expected = 1.0 + sum(getattr(rates, f) for f in type(rates).model_fields) + 6 / 4
    assert row["frames_per_s_each"] == pytest.approx(expected, rel=0.05)
    assert row["setpoints_accepted"] == 3 * 20 * 4
    assert row["ms_per_sim_s"] == pytest.approx(
        row["physics_ms"] + row["telemetry_ms"] + row["setpoints_ms"])
    assert min(row["physics_ms"], row["telemetry_ms"], row["setpoints_ms"]) > 0
