"""The launcher's recorder keeps compact rows and resamples them latest-before."""

from __future__ import annotations

import numpy as np
import pytest

from swarm.app.recording import ROW_FIELDS, Recorder
from swarm.app.rundir import resample
from swarm.net.messages import AgentState


def _state(agent_id: int, stamp: float, x: float, mode: str = "surge") -> AgentState:
    return AgentState(agent_id=agent_id, sender=agent_id, seq=int(stamp * 10), stamp=stamp,
                      position=[x, -x], velocity=[0.5, 0.0], reference=[1.0, 2.0],
                      tracking_error=[0.0, 0.0], jacobi_term=[0.0, 0.0], eps=[0.1, 0.2],
                      s=[0.3, 0.4], mode=mode, concentration=0.25)


def test_rows_resample_to_the_latest_state_before_each_time():
    rec = Recorder()
    rec.on_state(_state(1, 1.0, 10.0))
    rec.on_state(_state(1, 0.5, 5.0, mode="cast"))  # arrives late: sorted by stamp
    rec.on_state(_state(2, 0.2, 7.0))
    assert rec.latest()[1].stamp == 0.5  # the last heard, for the live progress line
    arrays = rec.arrays()
    assert arrays[1][:, 0].tolist() == [0.5, 1.0]
    out = resample(arrays, 3, np.array([0.0, 0.6, 1.2]))
    assert out["x"][:, 0, 0].tolist() == [5.0, 5.0, 10.0]  # before the first: the first
    assert out["x"][1, 0, 1] == -5.0 and out["ref"][2, 0].tolist() == [1.0, 2.0]
    assert out["u"][2, 0].tolist() == [0.5, 0.0] and out["s"][0, 1].tolist() == [0.3, 0.4]
    assert out["modes"][:, 0].tolist() == [2, 2, 1] and out["conc"][0, 1] == 0.25
    assert np.isnan(out["x"][:, 2]).all()  # agent 3 never heard


def test_rows_past_a_block_wait_in_the_spill_file_and_read_back_whole(tmp_path):
    spill = tmp_path / "rows.f64"
    rec = Recorder(spill=spill)
    n = Recorder.BLOCK_ROWS * 2 + 17  # two full blocks on disk, 17 rows in memory
    for k in range(n):
        rec.on_state(_state(1 + k % 3, k * 0.02, float(k)))
    # each row: its agent id and ROW_FIELDS, float64
    assert spill.stat().st_size == 2 * Recorder.BLOCK_ROWS * 8 * (1 + len(ROW_FIELDS))
    arrays = rec.arrays()
    assert rec.count == n and sum(len(a) for a in arrays.values()) == n
    assert arrays[2][:, 1].tolist() == [float(k) for k in range(1, n, 3)]
    assert arrays[3][:, 0].tolist() == sorted(arrays[3][:, 0].tolist())
    rec.discard()
    assert not spill.exists() and rec.arrays() == {}


def test_rows_across_a_block_without_a_spill_file_come_back_sorted_per_agent():
    kept = Recorder()
    assert kept.arrays() == {}
    n = Recorder.BLOCK_ROWS + 5
    for k in range(n):  # two agents, each one's stamps out of order in pairs
        kept.on_state(_state(1 + k % 2, (k ^ 2) * 0.02, float(k)))
    arrays = kept.arrays()
    assert sorted(arrays) == [1, 2] and len(arrays[1]) + len(arrays[2]) == n
    for rows in arrays.values():
        assert (np.diff(rows[:, 0]) > 0).all()


def test_a_spill_file_that_cannot_be_written_keeps_the_rows_in_memory(tmp_path):
    where = tmp_path / "gone"
    where.mkdir()
    rec = Recorder(spill=where / "rows.f64")
    where.joinpath("rows.f64").unlink()
    where.rmdir()  # the run directory removed under the launch: no write can succeed
    n = Recorder.BLOCK_ROWS * 2 + 3
    for k in range(n):
        rec.on_state(_state(1, k * 0.02, float(k)))  # never raises into the transport
    assert rec.spill_error is not None and "rows.f64" in rec.spill_error
    assert len(rec.arrays()[1]) == n and rec.latest()[1].stamp == pytest.approx((n - 1) * 0.02)
