"""`pack_velocity_setpoint` packs the very frame pymavlink's `send` packs.

The agent's setpoint no longer goes through pymavlink's message object. For any
velocity, yaw, mask, target, boot time and codec state (sequence number,
signing or not, a signing timestamp ahead of or behind the wall clock), the
bytes and the codec's state after it (seq, signing timestamp, counters) must be
pymavlink's, and the frame must decode on a vehicle's codec to the values sent.
"""

from __future__ import annotations

import struct

from codec_twins import codec_state, twin_codecs
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

from swarm.mavlink.codec import decode_datagram, new_codec, pack_velocity_setpoint

KEY = bytes(range(7, 39))
float32 = st.floats(width=32, allow_nan=False, allow_infinity=False)


@settings(max_examples=400, deadline=None)
@given(vx=float32, vy=float32, yaw=float32, mask=st.sampled_from([3527, 2503, 0, 65535]),
       target=st.integers(0, 255), boot_ms=st.integers(0, 2**32 - 1),
       seq=st.integers(0, 255), signed=st.booleans(),
       timestamp_ahead=st.integers(-10**9, 10**9))
def test_the_frame_and_the_codec_state_are_pymavlinks(vx, vy, yaw, mask, target, boot_ms,
                                                      seq, signed, timestamp_ahead):
    with twin_codecs(target or 1, 191, KEY if signed else None, seq,
                     timestamp_ahead) as (ours, theirs):
        frame = pack_velocity_setpoint(ours, boot_ms, target, 1, mavlink.MAV_FRAME_LOCAL_NED,
                                       mask, vx, vy, yaw)
        theirs.send(mavlink.MAVLink_set_position_target_local_ned_message(
            boot_ms, target, 1, mavlink.MAV_FRAME_LOCAL_NED, mask, 0.0, 0.0, 0.0, vx, vy, 0.0,
            0.0, 0.0, 0.0, yaw, 0.0))
    assert [frame] == theirs.file.take()
    assert codec_state(ours) == codec_state(theirs)


def test_a_signed_setpoint_decodes_on_the_vehicle_to_what_was_sent():
    agent = new_codec(4, 191, KEY)
    vehicle = new_codec(4, 1, KEY)
    frames = [pack_velocity_setpoint(agent, 1234 + k, 4, 1, mavlink.MAV_FRAME_LOCAL_NED, 3527,
                                     0.5 * k, -0.25, 0.0) for k in range(3)]
    msgs, dropped = decode_datagram(vehicle, b"".join(frames))
    assert not dropped
    assert [(m.get_type(), m.time_boot_ms, m.vx, m.vy, m.type_mask, m.target_system)
            for m in msgs] == [("SET_POSITION_TARGET_LOCAL_NED", 1234 + k, 0.5 * k, -0.25,
                                3527, 4) for k in range(3)]
    assert [m.get_seq() for m in msgs] == [0, 1, 2]
    forged = bytearray(frames[0])
    forged[-1] ^= 0x01  # one bit of the signature
    msgs, dropped = decode_datagram(new_codec(4, 1, KEY), bytes(forged))
    assert not msgs and dropped["signature_rejected"] == 1
    msg_id = struct.unpack_from("<H", frames[0], 7)[0]
    assert msg_id == mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED
