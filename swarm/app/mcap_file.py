"""An MCAP file that is complete at every commit: what a killed recorder leaves is readable.

The standard ``mcap`` writer keeps the current chunk in memory and writes the summary
and footer only in ``finish``; a recorder killed with SIGKILL (or a host that loses
power) leaves a file that indexed readers refuse ("Expected MCAP magic") and that
holds nothing of the last chunk. Here the writer runs unchunked into ``CommittedFile``,
which holds what the writer wrote in memory and, every ``commit_every_s`` (or
sooner, once ``COMMIT_BYTES`` are pending),
writes it to the file *followed by a closing tail* (Data End, a Footer with no
summary, the magic) in one ``pwrite`` at the end of the data committed so far: the
next commit writes over that tail. So between commits the file is a complete MCAP
that the standard readers read linearly (``make_reader`` falls back to its
non-seeking reader when the footer points to no summary, and Foxglove to its
unindexed source). At ``finish`` it gets its summary, and is then rewritten chunked,
compressed and indexed (``compact_mcap``: a second or so per 70,000 messages).

A commit is one system call, so a kill lands before or after it, except in the rare
case of a SIGKILL during a multi-page write (the kernel then stops the write between
pages): ``read_unfinished`` recovers such a file up to its last whole record.

A full disk (ENOSPC, or a short write) stops the file at its last commit, made whole
again: ``problem`` says why, later messages are counted in ``dropped_bytes`` and not
written, and the writer's caller goes on (the swarm flies on).
"""

from __future__ import annotations

import errno
import logging
import os
import struct
import time
from pathlib import Path

from mcap.data_stream import RecordBuilder
from mcap.records import DataEnd, Footer
from mcap.writer import CompressionType, Writer

log = logging.getLogger("swarm.recording")

#: Wall s between commits: a killed recorder loses at most this much, plus a write.
COMMIT_EVERY_S = 0.5
#: Bytes pending that make a commit due before its time (a busy swarm: ~100 KB/s).
COMMIT_BYTES = 64 * 1024
MCAP_MAGIC = b"\x89MCAP0\r\n"
RECORD_LIMIT = 64 * 1024 * 1024  # bytes: no record of ours is near this


def closing_tail() -> bytes:
    """Data End (no CRC), a Footer that points to no summary (CRC 0: not given), the
    magic: what makes the data written so far a complete MCAP file."""
    builder = RecordBuilder()
    DataEnd(data_section_crc=0).write(builder)
    Footer(summary_start=0, summary_offset_start=0, summary_crc=0).write(builder)
    return builder.end() + MCAP_MAGIC


class CommittedFile:
    """The stream the mcap Writer writes to (``write``, ``tell``): a complete MCAP at
    every ``commit``. Not thread-safe (its caller holds the recording's lock)."""

    def __init__(self, path: Path, commit_every_s: float = COMMIT_EVERY_S,
                 clock=time.monotonic) -> None:
        self.path = Path(path)
        self.commit_every_s = commit_every_s
        self.clock = clock
        self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        self._pending = bytearray()
        self._committed = 0  # bytes of data on disk, before the tail
        self._last_commit = clock()
        self._tail = closing_tail()
        self.problem: str | None = None  # why the file stopped short, if it did
        self.dropped_bytes = 0
        self.commits = 0

    # -- the stream the writer sees -------------------------------------------------

    def write(self, data: bytes) -> int:
        if self.problem is None:
            self._pending += data
        else:
            self.dropped_bytes += len(data)
        return len(data)

    def tell(self) -> int:
        return self._committed + len(self._pending)

    def flush(self) -> None:  # the writer's caller commits, on its own schedule
        pass

    # -- commits --------------------------------------------------------------------

    def commit_if_due(self) -> None:
        """Commit when the last commit is commit_every_s old, or COMMIT_BYTES are
        pending (called per message): at most that much lost to a kill or a full disk."""
        if (len(self._pending) >= COMMIT_BYTES
                or self.clock() - self._last_commit >= self.commit_every_s):
            self.commit()

    def commit(self, final: bool = False) -> bool:
        """Write what is pending, with the closing tail (final: without, the writer's
        own summary and footer being the last of what is pending). False when the disk
        refused: the file stays whole at its last commit."""
        self._last_commit = self.clock()
        if self.problem is not None:
            return False
        data = bytes(self._pending) if final else bytes(self._pending) + self._tail
        try:
            written = os.pwrite(self._fd, data, self._committed)
            if written != len(data):
                raise OSError(errno.ENOSPC, f"short write ({written} of {len(data)} bytes)")
        except OSError as err:
            self._stop_short(err)
            return False
        self._committed += len(self._pending)
        self._pending.clear()
        if final:
            os.ftruncate(self._fd, self._committed)
        self.commits += 1
        return True

    def _stop_short(self, err: OSError) -> None:
        """Make the file whole at its last commit again (the tail over what a partial
        write left) and write nothing more."""
        self.problem = (f"{self.path}: recording stopped at {self._committed} bytes: "
                        f"{os.strerror(err.errno) if err.errno else err}")
        self.dropped_bytes += len(self._pending)
        self._pending.clear()
        try:
            os.pwrite(self._fd, self._tail, self._committed)
            os.ftruncate(self._fd, self._committed + len(self._tail))
        except OSError:  # still refused: the file ends where the partial write stopped
            self.problem += " (and its end could not be rewritten: `swarm replay` recovers it)"
        log.error("%s; the swarm flies on, the recording is truncated", self.problem)

    def close(self) -> None:
        os.close(self._fd)


class CrashSafeMcapWriter:
    """The standard mcap ``Writer`` (unchunked) over a ``CommittedFile``: call
    ``after_write`` after each message (it commits on schedule) and ``finish`` at the
    end. ``writer`` is the mcap Writer, for its register_* and add_* calls."""

    def __init__(self, path: Path, commit_every_s: float = COMMIT_EVERY_S,
                 clock=time.monotonic) -> None:
        self.file = CommittedFile(path, commit_every_s, clock)
        # Unchunked: a chunk is written only when whole, so its messages would be lost
        # with the process; compression (per chunk) goes with it.
        self.writer = Writer(self.file, use_chunking=False,
                             compression=CompressionType.NONE)

    def start(self, metadata: dict[str, dict[str, str]] | None = None) -> None:
        self.writer.start(profile="", library="odor-swarm")
        for name, data in (metadata or {}).items():
            self.writer.add_metadata(name, data)
        self.file.commit()  # a readable (empty) recording from the start

    def after_write(self) -> None:
        self.file.commit_if_due()

    def finish(self, compact: bool = True) -> None:
        """The summary, the footer; the file closed. With compact, the finished file is
        then rewritten chunked, zstd-compressed and indexed (``compact_mcap``), as
        indexed readers and Foxglove's seeking want it; a file stopped short is not."""
        try:
            if self.file.problem is None:
                self.writer.finish()
                self.file.commit(final=True)
        finally:
            self.file.close()
        if compact and self.file.problem is None:
            compact_mcap(self.file.path)

    @property
    def problem(self) -> str | None:
        return self.file.problem


def compact_mcap(path: Path) -> bool:
    """Rewrite a finished MCAP file chunked (zstd) with its chunk and message indexes,
    every message, schema, channel and metadata record kept in file order. Written
    beside it and renamed over it: a kill meanwhile leaves the unchunked file whole
    (and a ``.compacting`` file to delete). False (the file left as it was, a warning
    logged) when the rewrite fails."""
    from mcap.reader import make_reader

    path = Path(path)
    tmp = path.with_name(path.name + ".compacting")
    try:
        with open(path, "rb") as src, open(tmp, "wb") as out:
            writer = Writer(out, compression=CompressionType.ZSTD)
            writer.start(profile="", library="odor-swarm")
            reader = make_reader(src)
            summary = reader.get_summary()
            for meta in reader.iter_metadata():
                writer.add_metadata(meta.name, dict(meta.metadata))
            # Every schema and channel, those without a message too, in their id order.
            schemas = {sid: writer.register_schema(s.name, s.encoding, s.data)
                       for sid, s in sorted(summary.schemas.items())}
            channels = {cid: writer.register_channel(c.topic, c.message_encoding,
                                                     schemas.get(c.schema_id, 0),
                                                     dict(c.metadata))
                        for cid, c in sorted(summary.channels.items())}
            src.seek(0)
            for _schema, channel, message in make_reader(src).iter_messages(
                    log_time_order=False):
                writer.add_message(channels[channel.id], log_time=message.log_time,
                                   data=message.data, publish_time=message.publish_time,
                                   sequence=message.sequence)
            writer.finish()
        os.replace(tmp, path)
        return True
    except Exception as err:  # noqa: BLE001 (the unchunked file is a good recording)
        log.warning("%s: left unchunked (compaction failed: %s)", path, err)
        tmp.unlink(missing_ok=True)
        return False


def read_unfinished(path: Path):
    """Yield (schema, channel, message) of an MCAP file read linearly up to its last
    whole record: a file whose writer was killed mid-write, or that has no footer.
    Stops quietly where the records stop making sense (a record cut short, or bytes
    that are no record)."""
    from mcap.exceptions import McapError
    from mcap.reader import NonSeekingReader

    with open(path, "rb") as fh:
        # A record longer than this is garbage read as a length, not a message.
        reader = NonSeekingReader(fh, validate_crcs=True, record_size_limit=RECORD_LIMIT)
        try:
            yield from reader.iter_messages(log_time_order=False)
        except (McapError, EOFError, struct.error, ValueError, KeyError):
            return


__all__ = ["COMMIT_BYTES", "COMMIT_EVERY_S", "CommittedFile", "CrashSafeMcapWriter",
           "closing_tail", "compact_mcap", "read_unfinished"]
