"""The one-frame receive path judges every datagram as pymavlink's stream parser does.

`codec.decode_datagram` hands a datagram that is exactly one MAVLink 2 frame by
its header straight to pymavlink's `decode`, and anything else to the stream
parser (`_parse_stream`). If the two ever disagreed, a crafted datagram could
pass one and not the other: Hypothesis mutates signed and unsigned frames (bit
flips, truncation, appended bytes, a wrong key, a replay) and compares the
messages, the drop counts and the replay state each path leaves.
"""

from __future__ import annotations

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

from swarm.mavlink import codec
from swarm.mavlink.codec import decode_datagram, new_codec

KEY = bytes(range(32))
OTHER_KEY = bytes(range(1, 33))


def _frames(key: bytes | None) -> list[bytes]:
    tx = new_codec(7, 1, key)
    msgs = [
        mavlink.MAVLink_heartbeat_message(2, 12, 157, 393216, 4, 3),
        mavlink.MAVLink_local_position_ned_message(1234, 1.5, -2.0, -10.0, 0.25, 0.0, 0.0),
        mavlink.MAVLink_set_position_target_local_ned_message(
            99, 7, 1, 1, 0xDC7, 0.0, 0.0, 0.0, 1.0, -1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        mavlink.MAVLink_statustext_message(4, b"offboard lost"),
        mavlink.MAVLink_command_ack_message(400, 0, 0, 0, 7, 191),
    ]
    out = []
    for msg in msgs:
        tx.send(msg)
        out.extend(tx.file.take())
    return out


SIGNED, UNSIGNED, WRONGLY_SIGNED = _frames(KEY), _frames(None), _frames(OTHER_KEY)


def _view(msgs, dropped) -> tuple:
    shown = []
    for m in msgs:
        fields = m.to_dict() if m.get_type() != "BAD_DATA" else {"reason": str(m.reason)}
        shown.append((m.get_type(), m.get_srcSystem() if m.get_type() != "BAD_DATA" else None,
                      sorted(fields.items(), key=lambda kv: kv[0])))
    return shown, sorted(dropped.items())


def _both(key: bytes | None, prior: list[bytes], data: bytes) -> None:
    rx, reference = new_codec(1, 191, key), new_codec(1, 191, key)
    reference.signing.timestamp = rx.signing.timestamp
    for frame in prior:  # the same history on both: streams seen, timestamps recorded
        decode_datagram(rx, frame)
        decode_datagram(reference, frame)
    fast = _view(*decode_datagram(rx, data))
    # The reference: the stream parser on the same state, counted as decode_datagram does.
    original = codec._one_v2_frame
    codec._one_v2_frame = lambda _data: False
    try:
        slow = _view(*decode_datagram(reference, data))
    finally:
        codec._one_v2_frame = original
    assert fast == slow, data.hex()
    assert rx.signing.stream_timestamps == reference.signing.stream_timestamps
    assert rx.signing.timestamp == reference.signing.timestamp


mutation = st.one_of(
    st.tuples(st.just("flip"), st.integers(0, 400), st.integers(0, 7)),
    st.tuples(st.just("cut"), st.integers(0, 80), st.just(0)),
    st.tuples(st.just("append"), st.binary(min_size=1, max_size=20), st.just(0)),
    st.tuples(st.just("set"), st.integers(0, 400), st.integers(0, 255)),
)


def _mutate(data: bytes, op) -> bytes:
    kind, a, b = op
    buf = bytearray(data)
    if kind == "flip" and buf:
        buf[a % len(buf)] ^= 1 << b
    elif kind == "set" and buf:
        buf[a % len(buf)] = b
    elif kind == "cut":
        buf = buf[: max(0, len(buf) - 1 - a % max(1, len(buf)))]
    elif kind == "append":
        buf += a
    return bytes(buf)


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(which=st.sampled_from(["signed", "unsigned", "wrong"]), index=st.integers(0, 4),
       ops=st.lists(mutation, max_size=3), keyed=st.booleans(),
       prior=st.lists(st.integers(0, 4), max_size=2))
def test_one_frame_path_judges_mutated_datagrams_as_the_stream_parser(which, index, ops,
                                                                        keyed, prior):
    frame = {"signed": SIGNED, "unsigned": UNSIGNED, "wrong": WRONGLY_SIGNED}[which][index]
    data = frame
    for op in ops:
        data = _mutate(data, op)
    _both(KEY if keyed else None, [SIGNED[i] for i in prior], data)


def test_valid_frames_take_the_one_frame_path_and_a_replay_is_refused_on_it():
    assert all(codec._one_v2_frame(f) for f in SIGNED + UNSIGNED)
    rx = new_codec(1, 191, KEY)
    msgs, dropped = decode_datagram(rx, SIGNED[1])
    assert [m.get_type() for m in msgs] == ["LOCAL_POSITION_NED"] and not dropped
    assert msgs[0].x == 1.5 and msgs[0].get_srcSystem() == 7
    _, dropped = decode_datagram(rx, SIGNED[1])  # the same frame again
    assert dropped["rejected_replay"] == 1 and dropped["signature_rejected"] == 1
    _, dropped = decode_datagram(rx, UNSIGNED[0])
    assert dropped["rejected_unsigned"] == 1
    # Two frames in one datagram are not one frame: the stream parser takes both.
    msgs, dropped = decode_datagram(new_codec(1, 191, None), UNSIGNED[0] + UNSIGNED[1])
    assert [m.get_type() for m in msgs] == ["HEARTBEAT", "LOCAL_POSITION_NED"]


def _with_flags(frame: bytes, flags: int) -> bytes:
    """frame with its incompat_flags replaced and its CRC made valid again."""
    signature = mavlink.MAVLINK_SIGNATURE_BLOCK_LEN if frame[2] & 1 else 0
    body = bytearray(frame[: len(frame) - 2 - signature])
    body[2] = flags
    msg_id = body[7] | body[8] << 8 | body[9] << 16
    crc = mavlink.x25crc(bytes(body[1:]) + bytes([mavlink.mavlink_map[msg_id].crc_extra]))
    return bytes(body) + crc.crc.to_bytes(2, "little") + frame[len(frame) - signature:]


def test_frames_with_unknown_incompat_flags_are_refused_as_the_stream_parser_refuses_them():
    assert decode_datagram(new_codec(1, 191, None), _with_flags(UNSIGNED[1], 0))[0]
    for frame in SIGNED + UNSIGNED:
        for flags in (0x02, 0x03, 0x80, 0xFF):
            data = _with_flags(frame, flags)
            for key in (KEY, None):
                _both(key, [], data)
                assert decode_datagram(new_codec(1, 191, key), data)[0] == []
