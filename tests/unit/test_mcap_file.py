"""The crash-safe MCAP file: complete at every commit, whole again after a full disk."""

from __future__ import annotations

import os
import shutil

import pytest
from mcap.reader import make_reader

from swarm.app import mcap_file
from swarm.app.mcap_file import CrashSafeMcapWriter, read_unfinished
from swarm.app.recording import TOPIC_STATE, McapSink, read_recording


class FakeClock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def _writer(path, clock):
    w = CrashSafeMcapWriter(path, commit_every_s=0.5, clock=clock)
    w.start({"run": {"scenario": "test"}})
    sid = w.writer.register_schema("s", "jsonschema", b"{}")
    cid = w.writer.register_channel("/t", "json", sid)
    return w, cid


def _write(w, cid, i: int) -> None:
    w.writer.add_message(cid, log_time=i, data=b'{"i": %d}' % i, publish_time=i, sequence=i)
    w.after_write()


def _read_all(path) -> list[int]:
    with open(path, "rb") as fh:
        return [m.log_time for _, _, m in make_reader(fh).iter_messages(log_time_order=False)]


def test_a_file_never_finished_is_read_by_the_standard_reader_up_to_its_last_commit(tmp_path):
    clock = FakeClock()
    path = tmp_path / "run.mcap"
    w, cid = _writer(path, clock)
    for i in range(1, 96):
        clock.t = i * 0.05  # 20 messages a second: a commit every 10th
        _write(w, cid, i)
    # What a SIGKILL leaves: the file as it is on disk now, the writer never finished.
    killed = tmp_path / "killed.mcap"
    shutil.copy(path, killed)
    seen = _read_all(killed)
    assert seen == list(range(1, len(seen) + 1))  # nothing skipped, in order
    assert 85 <= len(seen) < 95  # every message up to the last commit (0.5 s)
    w.finish()
    assert _read_all(path) == list(range(1, 96))


def test_a_finished_file_has_its_summary_and_metadata(tmp_path):
    clock = FakeClock()
    path = tmp_path / "run.mcap"
    w, cid = _writer(path, clock)
    for i in range(1, 31):
        clock.t = i * 0.1
        _write(w, cid, i)
    w.finish()
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary.statistics.message_count == 30
        assert [c.topic for c in summary.channels.values()] == ["/t"]
        assert [m.metadata for m in reader.iter_metadata()] == [{"scenario": "test"}]
    assert path.read_bytes().endswith(mcap_file.MCAP_MAGIC)
    # compacted: chunked and indexed, as indexed readers and Foxglove's seeking want it
    assert summary.statistics.chunk_count >= 1 and summary.chunk_indexes
    assert not (tmp_path / "run.mcap.compacting").exists()
    assert _read_all(path) == list(range(1, 31))


def test_a_write_cut_short_by_a_kill_is_recovered_up_to_its_last_whole_record(tmp_path):
    clock = FakeClock()
    path = tmp_path / "run.mcap"
    w, cid = _writer(path, clock)
    for i in range(1, 41):
        clock.t = i * 0.05
        _write(w, cid, i)
    committed = w.file.tell() - len(w.file._pending)
    data = path.read_bytes()[:committed - 7]  # the tail gone and a record cut short
    (tmp_path / "cut.mcap").write_bytes(data)
    with pytest.raises(Exception):  # noqa: B017,PT011 (the indexed reader refuses it)
        _read_all(tmp_path / "cut.mcap")
    seen = [m.log_time for _, _, m in read_unfinished(tmp_path / "cut.mcap")]
    assert seen and seen == list(range(1, len(seen) + 1)) and len(seen) >= 35


def test_a_full_disk_stops_the_file_whole_at_its_last_commit_and_says_why(tmp_path,
                                                                        monkeypatch):
    clock = FakeClock()
    path = tmp_path / "run.mcap"
    w, cid = _writer(path, clock)
    for i in range(1, 21):
        clock.t = i * 0.1
        _write(w, cid, i)
    before = _read_all(path)
    real_pwrite = os.pwrite

    def short(fd, data, offset):  # the disk takes 100 bytes of the next commit
        return real_pwrite(fd, data[:100], offset)

    monkeypatch.setattr(mcap_file.os, "pwrite", short)
    for i in range(21, 41):
        clock.t = i * 0.1
        _write(w, cid, i)
    monkeypatch.setattr(mcap_file.os, "pwrite", real_pwrite)
    assert w.problem is not None and "recording stopped at" in w.problem
    assert "No space left on device" in w.problem
    assert w.file.dropped_bytes > 0
    assert _read_all(path) == before  # whole again: the tail over the partial write
    w.finish()  # no summary after a stop: the file stays as it stopped
    assert _read_all(path) == before


def test_the_sink_tells_the_recorder_and_the_recording_reads_back(tmp_path):
    sink = McapSink(tmp_path / "run.mcap")
    sink.add_channel(TOPIC_STATE, "swarm.AgentState", {})
    assert sink.problem is None
    sink.close()
    rec = read_recording(tmp_path / "run.mcap")
    assert not rec.recovered and rec.counts == {}
