"""Two codecs in the same state reading the same wall clock: ours packs, pymavlink's
`send` packs, and the tests compare the frames and the states after."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

from swarm.mavlink import codec
from swarm.mavlink.codec import new_codec

WALL_CLOCK = 600_000_000_000  # a signing timestamp both codecs read as "now"


def codec_state(mav: Any) -> tuple:
    """What a send moves on: sequence number, signing timestamp, counters."""
    return (mav.seq, mav.signing.timestamp, mav.total_packets_sent, mav.total_bytes_sent)


@contextmanager
def twin_codecs(sysid: int, component: int, key: bytes | None, seq: int,
                timestamp_ahead: int) -> Iterator[tuple[Any, Any]]:
    """(ours, theirs): equal codecs (seq, signing timestamp WALL_CLOCK + timestamp_ahead),
    with codec.signing_timestamp_now reading WALL_CLOCK while the block runs."""
    ours, theirs = (new_codec(sysid, component, key) for _ in range(2))
    for mav in (ours, theirs):
        mav.seq = seq
        mav.signing.timestamp = WALL_CLOCK + timestamp_ahead
    original: Callable[[], int] = codec.signing_timestamp_now
    codec.signing_timestamp_now = lambda: WALL_CLOCK
    try:
        yield ours, theirs
    finally:
        codec.signing_timestamp_now = original
