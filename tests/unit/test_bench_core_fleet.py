"""`swarm bench core`'s fleet and tick rows measure the work they name: every vehicle
streams its default telemetry and accepts every signed setpoint sent to it, and each
part of an agent's tick is timed."""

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


def test_tick_rows_time_each_part_of_a_tick_hot_and_cold():
    from swarm.bench.core import tick_rows

    rows = tick_rows(period_s=0.005, cold_calls=5, hot_calls=50)
    assert [r["part"] for r in rows] == ["control step", "state payload",
                                         "telemetry datagram decode", "setpoint pack",
                                         "a received state's decode"]
    assert all(r["hot_us"] > 0 and r["wake_us"] > 0 for r in rows), rows
