"""The recording: MCAP channels with their schemas, Foxglove views, reading back."""

from __future__ import annotations

import json

import msgspec
import numpy as np
import pytest
from mcap.reader import make_reader

from swarm.app.recording import (
    CHANNELS,
    TOPIC_AGENTS,
    TOPIC_GRAPH,
    TOPIC_PLUME,
    TOPIC_STATE,
    McapSink,
    Recorder,
    SwarmRecorder,
    decode_point_cloud,
    point_cloud,
    read_recording,
)
from swarm.net.messages import AgentState, PlumeTruth, SensorReading


def _state(agent_id: int, stamp: float, x: float) -> AgentState:
    return AgentState(agent_id=agent_id, sender=agent_id, seq=int(stamp * 100), stamp=stamp,
                      position=[x, -x], velocity=[0.5, 0.0], reference=[1.0, 2.0],
                      tracking_error=[0.0, 0.0], jacobi_term=[0.0, 0.0])


class Clock:
    """A wall clock the test moves (views are made every 0.1 wall s)."""

    def __init__(self) -> None:
        self.t = 1_800_000_000.0

    def __call__(self) -> float:
        return self.t


def _recorder(tmp_path, clock, rows=None):
    adjacency = np.array([[0, 0, 1], [0, 0, 0], [0, 1, 0]], float)  # 2 -> 3 -> 1
    return SwarmRecorder([McapSink(tmp_path / "run.mcap")], adjacency, np.zeros((3, 2)),
                         clock=clock, rows=rows)


def test_every_channel_is_written_with_its_schema_and_times(tmp_path):
    clock = Clock()
    rec = _recorder(tmp_path, clock)
    rec.event("start", -2.0, scenario_toml="name = 'x'")
    for k in range(5):
        clock.t += 0.2
        for i in (1, 2, 3):
            rec.on_state(_state(i, 0.2 * k, float(i + k)))
    rec.on_sensor(SensorReading(sender=0, seq=1, stamp=0.4, agent_id=1, concentration=0.3,
                                detected=True, wind=[1.0, 0.0], sampled_at=[1.0, -1.0]))
    rec.on_truth(PlumeTruth(sender=0, seq=1, stamp=0.5, source=[0.0, 0.0],
                            filaments=[[1.0, 2.0], [3.0, -4.0]], wind=[1.0, 0.0]))
    rec.death({"process": "agent2", "at_s": 0.7, "exit_code": -9})
    rec.event("end", 1.0, summary_extra={"exit_codes": {"agent1": 0}})
    rec.close()

    with open(tmp_path / "run.mcap", "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        topics = {c.topic: c for c in summary.channels.values()}
        assert set(topics) == set(CHANNELS)
        for topic, channel in topics.items():
            schema = summary.schemas[channel.schema_id]
            assert (schema.name, schema.encoding, channel.message_encoding) == (
                CHANNELS[topic][0], "jsonschema", "json")
            json.loads(schema.data)  # a JSON Schema document
        by_topic: dict[str, list] = {}
        for _, channel, message in reader.iter_messages(log_time_order=False):
            by_topic.setdefault(channel.topic, []).append(message)
    states = by_topic[TOPIC_STATE]
    assert len(states) == 15
    # publish time = the sim stamp, log time = receipt (the test's wall clock)
    assert states[-1].publish_time == int(0.8e9)
    assert states[-1].log_time == int(clock.t * 1e9)
    assert json.loads(states[-1].data)["position"] == [7.0, -7.0]
    poses = json.loads(by_topic[TOPIC_AGENTS][-1].data)
    # One view per 0.1 wall s, made on the first state after it (agent 1's of k = 4):
    # the others' latest are still k = 3's. World frame: x north, y = -east.
    assert len(by_topic[TOPIC_AGENTS]) == 5
    assert [p["position"]["x"] for p in poses["poses"]] == [5.0, 5.0, 6.0]
    assert poses["poses"][0]["position"]["y"] == 5.0
    graph = json.loads(by_topic[TOPIC_GRAPH][-1].data)
    assert len(graph["entities"][0]["lines"][0]["points"]) == 4  # two edges, two ends each
    cloud = json.loads(by_topic[TOPIC_PLUME][-1].data)
    assert decode_point_cloud(cloud).tolist() == [[1.0, 2.0], [3.0, -4.0]]

    back = read_recording(tmp_path / "run.mcap")
    assert sorted(back.states) == [1, 2, 3] and len(back.states[3]) == 5
    assert back.truth.filaments == [[1.0, 2.0], [3.0, -4.0]]
    assert back.start.detail["scenario_toml"] == "name = 'x'"
    assert back.end.detail["summary_extra"] == {"exit_codes": {"agent1": 0}}
    assert [d.process for d in back.deaths] == ["agent2"]


def test_wire_bytes_are_recorded_as_sent_and_rows_follow_the_file(tmp_path):
    clock = Clock()
    rows = Recorder()
    rec = _recorder(tmp_path, clock, rows)
    msg = _state(1, 0.5, 3.0)
    wire = json.dumps(msgspec.to_builtins(msg), indent=1).encode()  # not what encode() gives
    rec.on_state(msg, wire)
    rec.freeze()
    rec.on_state(_state(2, 0.6, 4.0))  # heard after the freeze: neither file nor rows
    rec.close()
    with open(tmp_path / "run.mcap", "rb") as fh:
        data = [m.data for _, c, m in make_reader(fh).iter_messages() if c.topic == TOPIC_STATE]
    assert data == [wire]
    assert list(rows.arrays()) == [1] and rec.heard_after_freeze == 1


def test_a_failing_sink_is_dropped_and_counted(tmp_path):
    class Broken:
        def add_channel(self, *args):
            pass

        def write(self, *args):
            raise OSError("disk full")

        def close(self):
            pass

    rec = SwarmRecorder([Broken(), McapSink(tmp_path / "run.mcap")], np.zeros((1, 1)),
                        np.zeros((1, 2)))
    rec.on_state(_state(1, 0.1, 1.0))
    rec.on_state(_state(1, 0.2, 2.0))
    rec.close()
    assert rec.sink_errors == 1
    assert len(read_recording(tmp_path / "run.mcap").states[1]) == 2


def test_point_cloud_is_float32_xyz():
    pts = np.array([[0.5, -1.25], [10.0, 3.0]])
    cloud = point_cloud(pts, 5)
    assert cloud["point_stride"] == 12 and [f["name"] for f in cloud["fields"]] == list("xyz")
    assert np.allclose(decode_point_cloud(cloud), pts)


@pytest.mark.parametrize("content", [b"", b"not an mcap file at all", b"\x89MCAP0\r\n"])
def test_reading_a_file_that_is_not_a_recording_names_it(tmp_path, content):
    path = tmp_path / "run.mcap"
    path.write_bytes(content)
    with pytest.raises(ValueError, match="run.mcap: not a readable MCAP recording"):
        read_recording(path)
