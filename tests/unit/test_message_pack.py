"""`codec.pack_message` packs the very frame pymavlink's `send` packs, and
`codec._decode_plain` decodes a frame as pymavlink's `decode` does, for every kind.

The fleet packs its telemetry (about 50 frames a second per vehicle) without
pymavlink's header object. For any message of any MAVLink 2 kind without array
fields, with any field values its types allow and any codec state (sequence
number, signing or not, a signing timestamp ahead of or behind the wall clock),
the bytes and the codec's state after it must be pymavlink's; a kind with arrays
is left to pymavlink (None). And whatever arrives (any such frame, signed with our
key, another key or none, one byte of it changed, or sent twice), the decoded
message, the BAD_DATA reason and every signing counter and replay timestamp
after it must be pymavlink's.
"""

from __future__ import annotations

import math

from codec_twins import codec_state, twin_codecs
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

from swarm.mavlink.codec import (
    _Codec,
    _decode_frame,
    _decode_plain,
    _frame_decoder,
    _v2_frame_bounds,
    decode_datagram,
    new_codec,
    pack_message,
)

KEY = bytes(range(3, 35))
PLAIN_KINDS = sorted((k for k in mavlink.mavlink_map.values() if not any(k.array_lengths)),
                     key=lambda k: k.id)
ARRAY_KINDS = sorted((k for k in mavlink.mavlink_map.values() if any(k.array_lengths)),
                     key=lambda k: k.id)


def _int(bits: int, signed: bool):
    return st.integers(-(2 ** (bits - 1)), 2 ** (bits - 1) - 1) if signed else \
        st.integers(0, 2**bits - 1)


FIELD = {
    "uint8_t": _int(8, False), "int8_t": _int(8, True), "uint16_t": _int(16, False),
    "int16_t": _int(16, True), "uint32_t": _int(32, False), "int32_t": _int(32, True),
    "uint64_t": _int(64, False), "int64_t": _int(64, True),
    "float": st.floats(width=32, allow_nan=False), "double": st.floats(allow_nan=False),
}


@st.composite
def messages(draw):
    kind = draw(st.sampled_from(PLAIN_KINDS))
    values = [draw(FIELD[t]) for t in kind.fieldtypes]  # declaration order, as __init__
    return kind(*values)


@settings(max_examples=600, deadline=None)
@given(msg=messages(), seq=st.integers(0, 255), signed=st.booleans(),
       sysid=st.integers(1, 255), timestamp_ahead=st.integers(-10**9, 10**9))
def test_the_frame_and_the_codec_state_are_pymavlinks(msg, seq, signed, sysid,
                                                      timestamp_ahead):
    with twin_codecs(sysid, 1, KEY if signed else None, seq, timestamp_ahead) as (ours, theirs):
        frame = pack_message(ours, msg)
        theirs.send(msg)
    assert [frame] == theirs.file.take(), msg.get_type()
    assert codec_state(ours) == codec_state(theirs)


def test_kinds_with_arrays_are_left_to_pymavlink():
    assert len(PLAIN_KINDS) > 50 and len(ARRAY_KINDS) > 50
    msg = mavlink.MAVLink_statustext_message(4, b"hello", 0, 0)
    assert pack_message(new_codec(1, 1), msg) is None


def test_fleet_telemetry_decodes_on_the_agent_to_what_was_sent():
    vehicle, agent = new_codec(7, 1, KEY), new_codec(7, 191, KEY)
    sent = [mavlink.MAVLink_local_position_ned_message(1000 + k, 1.5 * k, -2.0, -10.0,
                                                       0.25, -0.5, 0.0) for k in range(3)]
    sent.append(mavlink.MAVLink_heartbeat_message(2, 12, 157, 393216, 4, 3))
    frames = [pack_message(vehicle, m) for m in sent]
    msgs, dropped = decode_datagram(agent, b"".join(frames))
    assert not dropped
    assert [m.get_type() for m in msgs] == ["LOCAL_POSITION_NED"] * 3 + ["HEARTBEAT"]
    assert [(m.time_boot_ms, m.x, m.vy) for m in msgs[:3]] == [
        (1000 + k, 1.5 * k, -0.5) for k in range(3)]
    assert (msgs[3].custom_mode, msgs[3].base_mode) == (393216, 157)
    assert [m.get_seq() for m in msgs] == [0, 1, 2, 3]


def _pymavlinks_decode(parser, data: bytes):
    """The frame through pymavlink's own decode (this module's signature check), its
    refusals as BAD_DATA, as _decode_frame reports them."""
    try:
        return _Codec.decode(parser, bytearray(data))
    except mavlink.MAVError as reason:
        return mavlink.MAVLink_bad_data(bytearray(data), reason.message)


def _outcome(msg) -> tuple:
    def plain(value):
        if isinstance(value, float) and math.isnan(value):
            return "nan"
        if isinstance(value, mavlink.MAVLink_header):
            return sorted(vars(value).items())
        return value
    fields = sorted((k, plain(v)) for k, v in vars(msg).items())
    return msg.get_type(), fields


def _signing_state(parser) -> tuple:
    s = parser.signing
    return (s.sig_count, s.goodsig_count, s.badsig_count, s.unsigned_count, s.reject_count,
            s.timestamp, dict(s.stream_timestamps), dict(getattr(s, "rejections", {})))


@settings(max_examples=800, deadline=None)
@given(msg=messages(), sender_key=st.sampled_from([KEY, bytes(32), None]),
       receiver_keyed=st.booleans(), flipped=st.booleans(), twice=st.booleans(),
       data=st.data())
def test_a_frame_decodes_as_pymavlink_decodes_it(msg, sender_key, receiver_keyed, flipped,
                                                  twice, data):
    sender = new_codec(9, 1, sender_key)
    frame = bytearray(pack_message(sender, msg))
    if flipped:
        index = data.draw(st.integers(0, len(frame) - 1), label="index")
        frame[index] ^= data.draw(st.integers(1, 255), label="mask")
    frame = bytes(frame)
    assume(_v2_frame_bounds(frame) == [(0, len(frame))])  # what reaches _decode_frame
    ours, theirs = (_frame_decoder(new_codec(255, 190, KEY if receiver_keyed else None))
                    for _ in range(2))
    theirs.signing.timestamp = ours.signing.timestamp  # made a few microseconds apart
    if not flipped:  # an intact frame takes the fast path (on a third codec: no state)
        assert _decode_plain(_frame_decoder(new_codec(255, 190, None)), frame) is not None
    for _ in range(2 if twice else 1):  # the second time is a replay
        assert _outcome(_decode_frame(ours, frame)) == _outcome(
            _pymavlinks_decode(theirs, frame))
        assert _signing_state(ours) == _signing_state(theirs)
