"""A pump decodes the latest position of what it read, and judges every other frame.

Real MAVLink 2 frames, signed with the vehicle's key, decoded by the link's own path
(`wanted_per_datagram`, then `decode_datagram`) in the order they came.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink

from swarm.mavlink.codec import decode_datagram, holds_message, new_codec
from swarm.mavlink.link import _USED_BUT_POSITION, _USED_MESSAGES, wanted_per_datagram

KEY = bytes(range(32))
LPN = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED


def _datagram(tx, *msgs) -> bytes:
    for msg in msgs:
        tx.send(msg)
    return b"".join(tx.file.take())


def _position(north: float, ms: int):
    return mavlink.MAVLink_local_position_ned_message(ms, north, 0.0, -10.0, 0.0, 0.0, 0.0)


HEARTBEAT = mavlink.MAVLink_heartbeat_message(2, 12, 157, 393216, 4, 3)
ATTITUDE = mavlink.MAVLink_attitude_message(5, 0.0, 0.0, 0.1, 0.0, 0.0, 0.0)


def _read(datagrams: list[bytes]):
    """What the link's pump takes from these datagrams: messages and drop counts."""
    rx = new_codec(7, 191, KEY)
    msgs, dropped = [], {}
    for data, wanted in zip(datagrams, wanted_per_datagram(datagrams), strict=True):
        got, d = decode_datagram(rx, data, wanted)
        msgs += got
        for k, n in d.items():
            dropped[k] = dropped.get(k, 0) + n
    return msgs, dropped


def test_only_the_latest_position_of_a_read_is_decoded_and_the_rest_still_is():
    tx = new_codec(7, 1, KEY)
    first = _datagram(tx, HEARTBEAT, _position(1.0, 100))
    second = _datagram(tx, _position(2.0, 133))
    third = _datagram(tx, ATTITUDE)
    assert wanted_per_datagram([first, second, third]) == [
        _USED_BUT_POSITION, _USED_MESSAGES, _USED_MESSAGES]
    msgs, dropped = _read([first, second, third])
    assert [(m.get_type(), getattr(m, "x", None)) for m in msgs] == [
        ("HEARTBEAT", None), ("LOCAL_POSITION_NED", 2.0)]
    assert dropped == {"not_used": 2}  # the older position, and the attitude


def test_one_position_alone_is_decoded_as_before():
    tx = new_codec(7, 1, KEY)
    only = _datagram(tx, HEARTBEAT, _position(3.0, 100))
    assert wanted_per_datagram([only]) == [_USED_MESSAGES]
    assert wanted_per_datagram([]) == []
    msgs, _ = _read([only, _datagram(tx, ATTITUDE)])
    assert [m.get_type() for m in msgs] == ["HEARTBEAT", "LOCAL_POSITION_NED"]


def test_a_forged_latest_position_is_refused_and_an_older_one_is_not_taken_instead():
    tx, forger = new_codec(7, 1, KEY), new_codec(7, 1, bytes(range(1, 33)))
    genuine = _datagram(tx, _position(1.0, 100))
    forged = _datagram(forger, _position(50.0, 133))
    msgs, dropped = _read([genuine, forged])
    # The forgery is judged and refused; the older genuine one was passed over: this tick
    # keeps the position it had, as when a datagram is lost.
    assert msgs == []
    assert dropped == {"not_used": 1, "signature_rejected": 1, "rejected_bad_signature": 1}


def test_a_damaged_frame_is_never_taken_for_a_position():
    tx = new_codec(7, 1, KEY)
    good = _datagram(tx, _position(1.0, 100))
    damaged = bytearray(_datagram(tx, _position(2.0, 133)))
    damaged[12] ^= 0xFF  # a payload byte: the CRC no longer matches
    assert holds_message(bytes(damaged), LPN)  # its header still says position
    msgs, dropped = _read([good, bytes(damaged)])
    assert msgs == [] and dropped["malformed"] == 1
    # Garbage that is no MAVLink 2 frame names nothing, so it supersedes nothing.
    assert not holds_message(b"\x00" * 40, LPN)
    msgs, _ = _read([good, b"\x00" * 40])
    assert [m.x for m in msgs] == [1.0]
