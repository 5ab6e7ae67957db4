"""The MAVLink 2 codec: packing into buffers, signing, one-datagram parsing (no sockets).

``new_codec`` makes pymavlink's MAVLink object with a ``PacketBuffer`` as its
file; ``decode_datagram`` parses one UDP datagram into valid messages and
counts what it dropped. Signing (MAVLink 2, 32-byte key) signs what is sent and
rejects unsigned or badly signed input.
"""

from __future__ import annotations

import time
from collections import Counter
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from swarm.core.errors import ConfigError

_SIGNING_EPOCH = 1420070400  # MAVLink signing timestamps count from 2015-01-01 UTC


def signing_timestamp_now() -> int:
    """A MAVLink 2 signing timestamp for now: 10 us units since 2015-01-01 (reads the clock)."""
    return int(max(time.time() - _SIGNING_EPOCH, 0.0) * 100_000)


class PacketBuffer:
    """The 'file' a pymavlink MAVLink object writes packed packets to."""

    def __init__(self) -> None:
        self.packets: list[bytes] = []

    def write(self, buf: bytes) -> None:
        self.packets.append(bytes(buf))

    def take(self) -> list[bytes]:
        out, self.packets = self.packets, []
        return out


def _reject_unsigned(mav: Any, msg_id: int) -> bool:
    return False


def new_codec(src_system: int, src_component: int, signing_key: bytes | None = None) -> Any:
    """A MAVLink 2 codec (robust parsing) writing into a PacketBuffer at `.file`.

    With a 32-byte signing key it signs what it sends and rejects every unsigned
    or wrongly signed message it parses.
    """
    mav = mavlink.MAVLink(PacketBuffer(), srcSystem=src_system, srcComponent=src_component)
    mav.robust_parsing = True
    if signing_key is not None:
        if len(signing_key) != 32:
            raise ConfigError(f"signing key must be 32 bytes, got {len(signing_key)}")
        mav.signing.secret_key = bytes(signing_key)
        mav.signing.sign_outgoing = True
        mav.signing.allow_unsigned_callback = _reject_unsigned
        mav.signing.link_id = 0
        mav.signing.timestamp = signing_timestamp_now()
    return mav


def decode_datagram(mav: Any, data: bytes) -> tuple[list[Any], Counter[str]]:
    """Parse one UDP datagram with codec mav; return its valid messages and drop counts.

    Drop reasons: 'malformed' (bad CRC, garbage, truncated), 'signature_rejected'
    (unsigned or badly signed when the codec has a key), 'unknown_message'.
    A packet never spans datagrams, so each datagram is parsed by a fresh parser
    that shares mav's signing state (key, replay timestamps, counters): bytes
    left over are a truncated packet, never the start of the next datagram's.
    """
    dropped: Counter[str] = Counter()
    parser = mavlink.MAVLink(None, mav.srcSystem, mav.srcComponent)
    parser.robust_parsing = True
    parser.signing = mav.signing
    rejected_before = mav.signing.reject_count + mav.signing.badsig_count
    try:
        msgs = parser.parse_buffer(data) or []
    except (mavlink.MAVError, ValueError, IndexError):  # robust parsing should not raise
        msgs = [mavlink.MAVLink_bad_data(bytearray(data), "undecodable")]
    if parser.buf_len() > 0:
        msgs.append(mavlink.MAVLink_bad_data(bytearray(data), "truncated"))
    rejected = mav.signing.reject_count + mav.signing.badsig_count - rejected_before
    good = []
    for msg in msgs:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            if rejected > 0 and "signature" in str(getattr(msg, "reason", "")).lower():
                rejected -= 1
                dropped["signature_rejected"] += 1
            else:
                dropped["malformed"] += 1
        elif kind.startswith("UNKNOWN_"):
            dropped["unknown_message"] += 1
        else:
            good.append(msg)
    return good, dropped


__all__ = ["PacketBuffer", "decode_datagram", "new_codec", "signing_timestamp_now"]
