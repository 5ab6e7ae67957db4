"""The launcher's recorder keeps compact rows and resamples them latest-before."""

from __future__ import annotations

import numpy as np

from swarm.app.recording import Recorder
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
