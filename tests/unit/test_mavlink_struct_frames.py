"""The hot frames by precomputed structs are pymavlink's frames, judged as pymavlink judges them.

`codec.pack_fields` must pack the very bytes `mav.send` packs for every `FrameKind`
(any field values, signed or not, any codec state); `codec.read_frames` must accept
only what `decode_datagram` accepts, with the same fields and signing state after,
and answer None, changing nothing, for everything else (a corrupt CRC, a bad
signature, a replay, a new stream, an unsigned frame to a signing codec, a cut or
mutated datagram), which `decode_datagram` then refuses and counts. On top of them,
the vehicle's setpoint and telemetry and the agent's position and status must come
out as they do through pymavlink's message objects.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from codec_twins import codec_state, twin_codecs
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

from swarm.mavlink import codec, link, vehicle
from swarm.mavlink.codec import (
    ATTITUDE,
    EXTENDED_SYS_STATE,
    GLOBAL_POSITION_INT,
    HEARTBEAT,
    LOCAL_POSITION_NED,
    SET_POSITION_TARGET_LOCAL_NED,
    SYS_STATUS,
    FrameKind,
    decode_datagram,
    new_codec,
    pack_fields,
    read_frames,
)
from swarm.mavlink.px4 import PX4_OFFBOARD
from swarm.mavlink.vehicle import VehicleConfig, VehicleEndpoint

KEY = bytes(range(9, 41))
OTHER_KEY = bytes(range(10, 42))
KINDS = (SET_POSITION_TARGET_LOCAL_NED, LOCAL_POSITION_NED, HEARTBEAT, ATTITUDE, SYS_STATUS,
         EXTENDED_SYS_STATE, GLOBAL_POSITION_INT)
BY_ID = {kind.msg_id: kind for kind in KINDS}


def _int(bits: int, signed: bool):
    return st.integers(-(2 ** (bits - 1)), 2 ** (bits - 1) - 1) if signed else \
        st.integers(0, 2**bits - 1)


FIELD = {
    "uint8_t": _int(8, False), "int8_t": _int(8, True), "uint16_t": _int(16, False),
    "int16_t": _int(16, True), "uint32_t": _int(32, False), "int32_t": _int(32, True),
    "float": st.floats(width=32),
}


@st.composite
def fields_of(draw, kind: FrameKind | None = None):
    kind = kind or draw(st.sampled_from(KINDS))
    return kind, tuple(draw(FIELD[t]) for t in kind.cls.fieldtypes)


def _same(a, b) -> bool:
    """Field values equal, NaN equal to NaN."""
    return len(a) == len(b) and all(
        x == y or (isinstance(x, float) and math.isnan(x) and math.isnan(y))
        for x, y in zip(a, b, strict=True))


def _signing_view(mav) -> tuple:
    s = mav.signing
    return (dict(s.stream_timestamps), s.timestamp, s.sig_count, s.goodsig_count,
            s.badsig_count, s.reject_count, s.unsigned_count, dict(s.rejections))


# --------------------------------------------------------------------------- packing


def test_only_kinds_of_numbers_have_a_frame_kind():
    for cls in (mavlink.MAVLink_statustext_message, mavlink.MAVLink_home_position_message,
                mavlink.MAVLink_param_value_message):
        with pytest.raises(ValueError, match=cls.msgname):
            FrameKind(cls)


@settings(max_examples=500, deadline=None)
@given(kf=fields_of(), seq=st.integers(0, 255), signed=st.booleans(),
       timestamp_ahead=st.integers(-10**9, 10**9), sysid=st.integers(1, 255))
def test_packed_fields_are_pymavlinks_frame_and_state(kf, seq, signed, timestamp_ahead, sysid):
    kind, fields = kf
    with twin_codecs(sysid, 1, KEY if signed else None, seq, timestamp_ahead) as (ours, theirs):
        frame = pack_fields(ours, kind, fields)
        theirs.send(kind.cls(*fields))
    assert [frame] == theirs.file.take()
    assert codec_state(ours) == codec_state(theirs)


def test_a_value_its_type_cannot_hold_is_refused_as_pymavlink_refuses_it():
    with pytest.raises(codec.struct.error):
        pack_fields(new_codec(1, 1), HEARTBEAT, (2, 12, 256, 0, 4, 3))  # base_mode > uint8


# --------------------------------------------------------------------------- reading


def _frames(key: bytes | None, picks: list[tuple[FrameKind, tuple]], sysid: int = 7) -> bytes:
    tx = new_codec(sysid, 1, key)
    return b"".join(pack_fields(tx, kind, fields) for kind, fields in picks)


mutation = st.one_of(
    st.none(),
    st.tuples(st.just("flip"), st.integers(0, 400), st.integers(0, 7)),
    st.tuples(st.just("cut"), st.integers(0, 60)),
    st.tuples(st.just("append"), st.binary(min_size=1, max_size=12)),
)


def _mutate(data: bytes, op) -> bytes:
    if op is None:
        return data
    buf = bytearray(data)
    if op[0] == "flip":
        buf[op[1] % len(buf)] ^= 1 << op[2]
    elif op[0] == "cut":
        buf = buf[:max(0, len(buf) - 1 - op[1] % len(buf))]
    else:
        buf += op[1]
    return bytes(buf)


@settings(max_examples=600, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(picks=st.lists(fields_of(), min_size=1, max_size=3), sender_key=st.sampled_from(
    ["ours", "other", "none"]), keyed=st.booleans(), known=st.booleans(), replay=st.booleans(),
    op=mutation, filtered=st.booleans())
def test_read_frames_accepts_only_what_decode_datagram_accepts(picks, sender_key, keyed, known,
                                                               replay, op, filtered):
    key = {"ours": KEY, "other": OTHER_KEY, "none": None}[sender_key]
    tx = new_codec(7, 1, key)
    history = pack_fields(tx, HEARTBEAT, (2, 12, 0, 0, 4, 3))  # makes the stream known
    data = b"".join(pack_fields(tx, kind, fields) for kind, fields in picks)
    data = _mutate(data, op)
    ours, reference = new_codec(1, 191, KEY if keyed else None), new_codec(1, 191, KEY
                                                                          if keyed else None)
    reference.signing.timestamp = ours.signing.timestamp
    for mav in (ours, reference):
        if known:
            decode_datagram(mav, history)
        if replay:
            decode_datagram(mav, data)
    wanted = frozenset({LOCAL_POSITION_NED.msg_id, HEARTBEAT.msg_id}) if filtered else None
    before = _signing_view(ours)
    fast = read_frames(ours, data, BY_ID, wanted)
    msgs, dropped = decode_datagram(reference, data, wanted)
    if fast is None:
        assert _signing_view(ours) == before  # nothing changed: decode_datagram judges it
        return
    frames, unused = fast
    assert dict(dropped) == ({"not_used": unused} if unused else {})
    assert [(f.kind.msg_id, f.src_system, f.src_component) for f in frames] == [
        (m.get_msgId(), m.get_srcSystem(), m.get_srcComponent()) for m in msgs]
    assert all(_same(f.fields, f.kind.values(m)) for f, m in zip(frames, msgs, strict=True))
    assert _signing_view(ours) == _signing_view(reference)


def test_valid_hot_frames_are_read_and_every_refusal_left_to_decode_datagram():
    setpoint = (99, 1, 1, 1, 3527, 0.0, 0.0, 0.0, 0.5, -0.25, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    tx = new_codec(4, 191, KEY)
    first, second, third = (pack_fields(tx, SET_POSITION_TARGET_LOCAL_NED, setpoint)
                            for _ in range(3))
    rx = new_codec(1, 1, KEY)
    assert read_frames(rx, first, BY_ID) is None  # a new stream: decode_datagram's (stale?)
    assert decode_datagram(rx, first)[0]
    frames, unused = read_frames(rx, second, BY_ID)
    assert unused == 0 and [(f.src_system, f.src_component, f.fields) for f in frames] == [
        (4, 191, setpoint)]
    assert read_frames(rx, second, BY_ID) is None  # the same again: a replay
    assert decode_datagram(rx, second)[1]["rejected_replay"] == 1
    bad_crc = bytearray(third)
    bad_crc[12] ^= 0x10
    assert read_frames(rx, bytes(bad_crc), BY_ID) is None
    assert decode_datagram(rx, bytes(bad_crc))[1]["malformed"] == 1
    forged = third[:-1] + bytes([third[-1] ^ 1])
    assert read_frames(rx, forged, BY_ID) is None
    assert decode_datagram(rx, forged)[1]["rejected_bad_signature"] == 1
    unsigned = pack_fields(new_codec(4, 191), SET_POSITION_TARGET_LOCAL_NED, setpoint)
    assert read_frames(rx, unsigned, BY_ID) is None
    assert decode_datagram(rx, unsigned)[1]["rejected_unsigned"] == 1
    assert read_frames(rx, third, BY_ID) is not None  # the genuine one still passes
    # Two frames of one stream in one datagram: the second must be newer than the first.
    fourth, fifth = (pack_fields(tx, SET_POSITION_TARGET_LOCAL_NED, setpoint) for _ in range(2))
    assert read_frames(rx, fifth + fourth, BY_ID) is None
    assert len(read_frames(rx, fourth + fifth, BY_ID)[0]) == 2


# --------------------------------------------------------------------------- the vehicle


def _endpoint(key: bytes | None, armed_offboard: bool = True) -> VehicleEndpoint:
    ep = VehicleEndpoint(VehicleConfig(agent_id=1, ready_after_s=0.0, start=(3.0, -2.0),
                                       signing_key=None if key is None else key.hex()), 0.0)
    if armed_offboard:
        ep.model.armed = True
        ep.model.mode = PX4_OFFBOARD
        ep.model.last_setpoint_t = 0.0
    return ep


def _row(ep: VehicleEndpoint) -> dict:
    physics, row = ep.model._physics, ep.model._row
    # repr: NaN (no target, no yaw setpoint) equals NaN.
    return {name: repr(np.array(getattr(physics, name)[row]).tolist())
            for name in (*physics._FLOAT_ROWS, *physics._PAIR_ROWS, "armed", "offboard")}


finite32 = st.floats(width=32, min_value=-2e3, max_value=2e3)
any32 = st.one_of(finite32, st.floats(width=32))


@settings(max_examples=300, deadline=None)
@given(mask=st.sampled_from([3527, 2503, 3555, 3576, 0, 0xFFFF, 3520, 1479]),
       frame=st.sampled_from([1, 7, 8, 9, 12]), target=st.sampled_from([1, 1, 2]),
       values=st.lists(any32, min_size=8, max_size=8), signed=st.booleans())
def test_a_setpoint_read_by_struct_flies_as_through_pymavlinks_decode(mask, frame, target,
                                                                      values, signed):
    x, y, z, vx, vy, vz, yaw, yaw_rate = values
    fields = (1234, target, 1, frame, mask, x, y, z, vx, vy, vz, 0.0, 0.0, 0.0, yaw, yaw_rate)
    key = KEY if signed else None
    fast, generic = _endpoint(key), _endpoint(key)
    agent = new_codec(1, 191, key)
    warm = pack_fields(agent, SET_POSITION_TARGET_LOCAL_NED, fields)  # makes the stream known
    data = pack_fields(agent, SET_POSITION_TARGET_LOCAL_NED, fields)
    fast.receive(warm, 0.0)
    generic.receive(warm, 0.0)
    calls = []
    original = vehicle.read_frames
    vehicle.read_frames = lambda *a: calls.append(original(*a)) or calls[-1]
    try:
        fast_in = fast.receive(data, 0.0)
    finally:
        vehicle.read_frames = original
    assert calls[0] is not None  # it took the struct path
    vehicle.read_frames = lambda *_: None  # the generic path: decode_datagram + handle(msg)
    try:
        generic_in = generic.receive(data, 0.0)
    finally:
        vehicle.read_frames = original
    assert fast_in == generic_in
    assert fast.counters == generic.counters
    assert _row(fast) == _row(generic)
    assert repr(fast.model._offboard_sp) == repr(generic.model._offboard_sp)


def test_a_setpoint_writes_the_row_as_apply_flight_writes_it():
    ep = _endpoint(None)
    agent = new_codec(1, 191)
    for mask, (x, y, z) in ((3527, (0, 0, 0)), (3555, (0, 0, -4.0)), (3576, (5.0, 6.0, -3.0))):
        fields = (1, 1, 1, 1, mask, x, y, z, 0.5, -0.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        ep.receive(pack_fields(agent, SET_POSITION_TARGET_LOCAL_NED, fields), 1.0)
        after_setpoint = _row(ep)
        ep.model._apply_flight()
        assert _row(ep) == after_setpoint, mask


@settings(max_examples=200, deadline=None)
@given(position=st.tuples(st.floats(), st.floats()), velocity=st.tuples(st.floats(),
       st.floats()), z=st.floats(max_value=0.0), vz=st.floats(), yaw=st.floats(-10, 10),
       yaw_rate=st.floats(-10, 10), armed=st.booleans(), t=st.floats(0.0, 5000.0),
       signed=st.booleans())
def test_telemetry_frames_are_the_frames_of_the_models_messages(position, velocity, z, vz, yaw,
                                                                 yaw_rate, armed, t, signed):
    key = KEY if signed else None
    ours, theirs = _endpoint(key, armed_offboard=False), _endpoint(key, armed_offboard=False)
    now = math.floor(t * 200.0) / 200.0
    with twin_codecs(1, 1, key, 0, 0):  # both codecs read one signing clock
        for ep in (ours, theirs):
            ep._mav.signing.timestamp = 0
            ep.model.armed = armed
            physics, row = ep.model._physics, ep.model._row
            physics.t0 = now  # the physics has reached now (without stepping to it)
            physics.x[row] = position
            physics.ground_v[row] = velocity
            physics.z[row], physics.vz[row] = z, vz
            physics.yaw[row], physics.yaw_rate[row] = yaw, yaw_rate
            for msg_id in ep.model._next_due:
                ep.model._next_due[msg_id] = now  # every stream due
            ep.model._next_heartbeat = now
        frames = ours.tick(now)
        reference = theirs._pack(theirs.model.tick(now))
    assert frames == reference
    assert ours.counters == theirs.counters
    kinds = [f[7] | f[8] << 8 for f in frames]
    assert {mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mavlink.MAVLINK_MSG_ID_HEARTBEAT,
            mavlink.MAVLINK_MSG_ID_HOME_POSITION} <= set(kinds)


# --------------------------------------------------------------------------- the agent


class _Link(link._LinkBase):
    """The link's protocol code with its frames kept in a list (no socket)."""

    def __init__(self, key: bytes | None) -> None:
        super().__init__(1, source_system=None, source_component=191, signing_key=key,
                         clock=lambda: 12.5, command_timeout_s=1.0, command_retries=1,
                         setpoint_hz=50.0, heartbeat_timeout_s=2.5)
        self.sent: list[bytes] = []

    def _transmit(self, packet: bytes) -> None:
        self.sent.append(packet)

    def _wait_until(self, predicate, timeout, keepalive=None) -> bool:
        return predicate()

    def open(self) -> _Link:
        return self

    def close(self) -> None:
        pass


def _link_view(lk: _Link) -> tuple:
    return (lk._local, lk._heartbeat, lk._heartbeats, lk._ready, lk._landed_state,
            lk._last_heard, dict(lk.counters), _signing_view(lk._rx))


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(picks=st.lists(st.one_of(fields_of(LOCAL_POSITION_NED), fields_of(HEARTBEAT),
                                fields_of(SYS_STATUS), fields_of(EXTENDED_SYS_STATE),
                                fields_of(ATTITUDE), fields_of(GLOBAL_POSITION_INT)),
                      min_size=1, max_size=4),
       sender=st.sampled_from([(1, 1), (1, 1), (2, 1), (1, 191)]), signed=st.booleans())
def test_the_agent_reads_hot_frames_as_through_pymavlinks_decode(picks, sender, signed):
    key = KEY if signed else None
    fast, generic = _Link(key), _Link(key)
    tx = new_codec(sender[0], sender[1], key)
    warm = pack_fields(tx, HEARTBEAT, (2, 12, 0, 0, 4, 3))
    data = b"".join(pack_fields(tx, kind, fields) for kind, fields in picks)
    assert fast._ingest(warm) == generic._ingest(warm)
    original, calls = link.read_frames, []
    link.read_frames = lambda *a: calls.append(original(*a)) or calls[-1]
    try:
        heard_fast = fast._ingest(data)
        link.read_frames = lambda *_: None  # the generic path: decode_datagram + messages
        heard = generic._ingest(data)
    finally:
        link.read_frames = original
    assert calls[0] is not None  # it took the struct path
    assert heard_fast == heard
    assert _link_view(fast) == _link_view(generic)


def test_the_agents_setpoint_is_the_frame_pymavlink_packs():
    lk = _Link(None)
    lk._boot = 12.5 - 3.25  # 3250 ms after boot
    lk.send_velocity(0.5, -0.25, yaw=0.1)
    reference = new_codec(1, 191)
    reference.send(mavlink.MAVLink_set_position_target_local_ned_message(
        3250, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 2503, 0.0, 0.0, 0.0, 0.5, -0.25, 0.0, 0.0, 0.0,
        0.0, 0.1, 0.0))
    assert lk.sent == reference.file.take()
    for bad in (math.nan, math.inf, "1", None):
        with pytest.raises(ValueError, match="must be finite"):
            lk.send_velocity(bad, 0.0)
    assert len(lk.sent) == 1


def test_signing_clock_is_read_per_frame():
    """A signed frame's timestamp is never behind the wall clock (the spec)."""
    mav = new_codec(1, 1, KEY)
    mav.signing.timestamp = 0
    frame = pack_fields(mav, HEARTBEAT, (2, 12, 0, 0, 4, 3))
    stamped = int.from_bytes(frame[-12:-6], "little")
    assert abs(stamped / 1e5 - (time.time() - 1420070400)) < 60.0


@settings(max_examples=300, deadline=None)
@given(values=st.lists(st.one_of(st.floats(), st.floats(-1e3, 1e3)), min_size=6, max_size=6),
       start=st.tuples(st.floats(-1e6, 1e6), st.floats(-1e6, 1e6)))
def test_local_position_is_what_float32_can_carry_of_the_truth(values, start):
    north, east, vn, ve, z, vz = values
    model = VehicleEndpoint(VehicleConfig(agent_id=1, start=start), 0.0).model
    physics, row = model._physics, model._row
    physics.x[row], physics.ground_v[row] = (north, east), (vn, ve)
    physics.z[row], physics.vz[row] = z, vz
    f32 = vehicle._f32
    n0, e0 = start
    expected = (model.time_boot_ms(), f32(f32(north) - n0), f32(f32(east) - e0), f32(z),
                f32(vn), f32(ve), f32(vz))
    assert repr(model.telemetry_fields(LOCAL_POSITION_NED.msg_id)) == repr(expected)
