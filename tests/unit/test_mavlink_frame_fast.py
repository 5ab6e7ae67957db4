"""The whole-frame receive path judges every datagram as pymavlink's stream parser does.

`codec.decode_datagram` hands a datagram that is nothing but whole MAVLink 2
frames by their headers straight to pymavlink's `decode`, frame by frame, and
anything else to the stream parser (`_parse_stream`). If the two ever
disagreed, a crafted datagram could pass one and not the other: Hypothesis
mutates signed and unsigned frames, alone and joined (bit flips, truncation,
appended bytes, a wrong key, a replay), and compares the messages, the drop
counts and the replay state each path leaves.
"""

from __future__ import annotations

import pytest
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


SIGNED: list[bytes] = []
UNSIGNED: list[bytes] = []
WRONGLY_SIGNED: list[bytes] = []


@pytest.fixture(autouse=True)
def _frames_signed_now():
    """Each test's frames are signed as it starts: a receiver refuses a new stream whose
    timestamps are over a minute behind its clock (stale_stream, as it should), and
    frames made when the module was collected are older than that in a long run."""
    global SIGNED, UNSIGNED, WRONGLY_SIGNED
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
    original = codec._v2_frame_bounds
    codec._v2_frame_bounds = lambda _data: None
    try:
        slow = _view(*decode_datagram(reference, data))
    finally:
        codec._v2_frame_bounds = original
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
@given(which=st.sampled_from(["signed", "unsigned", "wrong"]),
       indices=st.lists(st.integers(0, 4), min_size=1, max_size=3),
       ops=st.lists(mutation, max_size=3), keyed=st.booleans(),
       prior=st.lists(st.integers(0, 4), max_size=2))
def test_frame_path_judges_mutated_datagrams_as_the_stream_parser(which, indices, ops,
                                                                    keyed, prior):
    frames = {"signed": SIGNED, "unsigned": UNSIGNED, "wrong": WRONGLY_SIGNED}[which]
    data = b"".join(frames[i] for i in indices)  # one frame, or a step's frames joined
    for op in ops:
        data = _mutate(data, op)
    _both(KEY if keyed else None, [SIGNED[i] for i in prior], data)


def test_valid_frames_take_the_one_frame_path_and_a_replay_is_refused_on_it():
    assert all(codec._v2_frame_bounds(f) == [(0, len(f))] for f in SIGNED + UNSIGNED)
    rx = new_codec(1, 191, KEY)
    msgs, dropped = decode_datagram(rx, SIGNED[1])
    assert [m.get_type() for m in msgs] == ["LOCAL_POSITION_NED"] and not dropped
    assert msgs[0].x == 1.5 and msgs[0].get_srcSystem() == 7
    _, dropped = decode_datagram(rx, SIGNED[1])  # the same frame again
    assert dropped["rejected_replay"] == 1 and dropped["signature_rejected"] == 1
    _, dropped = decode_datagram(rx, UNSIGNED[0])
    assert dropped["rejected_unsigned"] == 1
    # Frames joined in one datagram (as the fleet and PX4 send them) are each decoded.
    joined = UNSIGNED[0] + UNSIGNED[1]
    assert codec._v2_frame_bounds(joined) == [(0, len(UNSIGNED[0])), (len(UNSIGNED[0]),
                                                                        len(joined))]
    msgs, dropped = decode_datagram(new_codec(1, 191, None), joined)
    assert [m.get_type() for m in msgs] == ["HEARTBEAT", "LOCAL_POSITION_NED"] and not dropped
    assert codec._v2_frame_bounds(joined[:-1]) is None  # a cut last frame: the stream parser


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


def test_a_steps_frames_leave_in_as_few_datagrams_as_fit_and_decode_in_order():
    from swarm.mavlink.fleet import pack_datagrams

    frames = SIGNED * 30  # 150 frames of 20-66 bytes
    datagrams = pack_datagrams(frames, limit=1200)
    assert b"".join(datagrams) == b"".join(frames)  # nothing lost, order kept
    assert all(len(d) <= 1200 for d in datagrams)
    # Each datagram but the last is full to within one frame.
    assert all(len(d) > 1200 - max(map(len, frames)) for d in datagrams[:-1])
    big = b"\xfd" + b"x" * 1500
    assert pack_datagrams([SIGNED[0], big, SIGNED[1]], limit=1200) == [SIGNED[0], big,
                                                                        SIGNED[1]]
    rx = new_codec(1, 191, KEY)
    got = [m.get_type() for d in pack_datagrams(SIGNED) for m in decode_datagram(rx, d)[0]]
    assert got == ["HEARTBEAT", "LOCAL_POSITION_NED", "SET_POSITION_TARGET_LOCAL_NED",
                   "STATUSTEXT", "COMMAND_ACK"]


def test_frames_the_caller_does_not_use_are_passed_over_and_the_rest_still_judged():
    used = frozenset({mavlink.MAVLINK_MSG_ID_HEARTBEAT, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED})
    joined = b"".join(SIGNED)
    everything, _ = decode_datagram(new_codec(1, 191, KEY), joined)
    msgs, dropped = decode_datagram(new_codec(1, 191, KEY), joined, used)
    assert [m.to_dict() for m in msgs] == [m.to_dict() for m in everything
                                          if m.get_msgId() in used]
    assert dict(dropped) == {"not_used": len(SIGNED) - 2}
    # A forged position among them is still refused; a damaged unused frame is not read.
    forged = [SIGNED[0], WRONGLY_SIGNED[1], SIGNED[2][:-1] + bytes([SIGNED[2][-1] ^ 1])]
    msgs, dropped = decode_datagram(new_codec(1, 191, KEY), b"".join(forged), used)
    assert [m.get_type() for m in msgs] == ["HEARTBEAT"]
    assert dropped["signature_rejected"] == 1 and dropped["not_used"] == 1
    # Any other datagram goes through the stream parser, and the filter still applies.
    msgs, dropped = decode_datagram(new_codec(1, 191, KEY), joined + b"\x00", used)
    assert [m.get_type() for m in msgs] == ["HEARTBEAT", "LOCAL_POSITION_NED"]
    assert dropped["not_used"] == len(SIGNED) - 2
