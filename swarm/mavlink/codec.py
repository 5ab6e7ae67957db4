"""The MAVLink 2 codec: packing into buffers, signing, one-datagram parsing (no sockets).

``new_codec`` makes a pymavlink MAVLink object with a ``PacketBuffer`` as its
file; ``decode_datagram`` parses one UDP datagram into valid messages and
counts what it dropped. Signing (MAVLink 2, 32-byte key) signs what is sent and
rejects, and counts by reason, every frame it cannot accept:

- ``unsigned``: a MAVLink 2 frame without a signature;
- ``mavlink1``: a MAVLink 1 frame (MAVLink 1 has no signature block at all);
- ``bad_signature``: the signature does not match the key;
- ``replay``: a timestamp not newer than the stream's last accepted one;
- ``stale_stream``: a new stream whose timestamp is over a minute behind ours.

pymavlink's own ``check_signature`` records a stream's timestamp before it
checks the signature, so one forged packet with a far-future timestamp would
make every later genuine packet of that stream look like a replay; the check
here verifies the signature first. Outgoing timestamps follow the spec: never
behind the wall clock (pymavlink only adds 1 per packet), always increasing.

The hot frames (the setpoint an agent sends 20-50 times a second, the telemetry a
fleet sends about 50 times a second per vehicle) skip pymavlink's message objects:
``pack_fields`` / ``pack_velocity_setpoint`` pack a `FrameKind`'s precomputed struct
into the very bytes ``send`` makes, and ``read_frames`` reads a datagram of such
frames that passes every check above (CRC_EXTRA, signature, replay), leaving
anything else (refusals included) to ``decode_datagram`` to judge and count.
"""

from __future__ import annotations

import hashlib
import hmac
import struct
import time
from collections import Counter
from collections.abc import Mapping
from operator import itemgetter
from typing import Any, NamedTuple

from pymavlink.dialects.v20 import common as mavlink

from swarm.core.errors import ConfigError
from swarm.mavlink.signing_keys import SigningState

_SIGNING_EPOCH = 1420070400  # MAVLink signing timestamps count from 2015-01-01 UTC
_NEW_STREAM_WINDOW = 6_000_000  # 60 s in signing units (10 us), as in the spec / pymavlink
_MAX_TIMESTAMP = 2**48 - 1
SIGNATURE_REASONS = ("unsigned", "mavlink1", "bad_signature", "replay", "stale_stream")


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
    # pymavlink also asks after a failed signature check, already counted by its reason.
    if not getattr(mav, "_signature_failed", False):
        reason = "mavlink1" if getattr(mav, "_frame_is_v1", False) else "unsigned"
        _rejections(mav.signing)[reason] += 1
    return False


def _rejections(signing: Any) -> Counter[str]:
    counter = getattr(signing, "rejections", None)
    if counter is None:
        counter = signing.rejections = Counter()
    return counter


class _Codec(mavlink.MAVLink):
    """pymavlink's MAVLink with a signature check that verifies before it records."""

    _frame_is_v1 = False
    _signature_failed = False

    def decode(self, msgbuf: bytearray) -> Any:
        self._frame_is_v1 = len(msgbuf) > 0 and msgbuf[0] == mavlink.PROTOCOL_MARKER_V1
        self._signature_failed = False
        return super().decode(msgbuf)

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:  # noqa: N803 (pymavlink's names)
        ok = self._check_signature(msgbuf, srcSystem, srcComponent)
        self._signature_failed = not ok
        return ok

    def _check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:  # noqa: N803
        signing = self.signing
        reasons = _rejections(signing)
        expected = _signature(signing, bytes(msgbuf[:-6]))
        if not hmac.compare_digest(expected, bytes(msgbuf[-6:])):
            reasons["bad_signature"] += 1
            return False
        link_id = msgbuf[-13]
        timestamp = int.from_bytes(bytes(msgbuf[-12:-6]), "little")
        key = (link_id, srcSystem, srcComponent)
        last = signing.stream_timestamps.get(key)
        if last is not None and timestamp <= last:
            reasons["replay"] += 1
            return False
        if last is None and timestamp + _NEW_STREAM_WINDOW < signing.timestamp:
            reasons["stale_stream"] += 1
            return False
        signing.stream_timestamps[key] = timestamp
        signing.timestamp = max(signing.timestamp, timestamp)
        return True

    def send(self, mavmsg: Any, force_mavlink1: bool = False) -> None:
        if self.signing.sign_outgoing:
            # Never behind the wall clock: receivers judge new streams against theirs.
            self.signing.timestamp = max(self.signing.timestamp, signing_timestamp_now())
        super().send(mavmsg, force_mavlink1=force_mavlink1)


def new_codec(src_system: int, src_component: int, signing_key: bytes | None = None) -> Any:
    """A MAVLink 2 codec (robust parsing) writing into a PacketBuffer at `.file`.

    With a 32-byte signing key it signs what it sends and rejects every unsigned,
    MAVLink 1, wrongly signed or replayed message it parses.
    """
    mav = _Codec(PacketBuffer(), srcSystem=src_system, srcComponent=src_component)
    mav.robust_parsing = True
    _rejections(mav.signing)
    if signing_key is not None:
        if len(signing_key) != 32:
            raise ConfigError(f"signing key must be 32 bytes, got {len(signing_key)}")
        mav.signing.secret_key = bytes(signing_key)
        mav.signing.sign_outgoing = True
        mav.signing.allow_unsigned_callback = _reject_unsigned
        mav.signing.link_id = 0
        mav.signing.timestamp = signing_timestamp_now()
    return mav


def signing_state(mav: Any) -> SigningState:
    """A copy of codec mav's replay-protection state (to save across restarts)."""
    return SigningState(int(mav.signing.timestamp), dict(mav.signing.stream_timestamps))


def restore_signing_state(mav: Any, state: SigningState) -> None:
    """Resume from a saved state: outgoing timestamp max(now, saved + 1); every saved
    stream's last timestamp, so a packet captured before the restart is a replay."""
    signing = mav.signing
    signing.timestamp = min(
        max(signing.timestamp, signing_timestamp_now(), state.timestamp + 1), _MAX_TIMESTAMP
    )
    for key, ts in state.streams.items():
        signing.stream_timestamps[key] = max(signing.stream_timestamps.get(key, 0), ts)


_V2_HEADER = struct.Struct("<BBBBBBBHB")
# A frame's header after its magic byte (the CRC starts there): payload length,
# incompat and compat flags, sequence, system, component, message id (24 bits).
_HEADER_AFTER_MAGIC = struct.Struct("<BBBBBBHB")
_CRC = struct.Struct("<H")
_SIGNING_TAIL = struct.Struct("<BQ")
_MAGIC_V2 = bytes([mavlink.PROTOCOL_MARKER_V2])
_SIGNED = mavlink.MAVLINK_IFLAG_SIGNED
_SIGNATURE_LEN = mavlink.MAVLINK_SIGNATURE_BLOCK_LEN  # link id, 48-bit timestamp, 6 bytes

_CRC_EXTRA_BYTES = [bytes([b]) for b in range(256)]
# The kinds whose fields are all scalars: packed and read here by their own struct.
_PLAIN_KINDS = frozenset(kind for kind in mavlink.mavlink_map.values()
                         if not any(kind.array_lengths))

if mavlink.mcrf4xx is not None:  # pymavlink's own CRC-16/MCRF4XX, compiled (fastcrc)
    _mcrf4xx = mavlink.mcrf4xx

    def _crc16(data: bytes) -> int:
        return _mcrf4xx(data, 0xFFFF)
else:  # pragma: no cover (fastcrc is a dependency)
    def _crc16(data: bytes) -> int:
        return mavlink.x25crc(data).crc


def _keyed_sha256(signing: Any) -> Any:
    """sha256 already fed signing's secret key, kept on signing (copied per frame: the
    key's block is hashed once, not once per frame)."""
    keyed = getattr(signing, "keyed_sha256", None)
    if keyed is None or keyed[0] is not signing.secret_key:
        keyed = signing.keyed_sha256 = (signing.secret_key,
                                        hashlib.sha256(signing.secret_key))
    return keyed[1].copy()


def _signature(signing: Any, signed_part: bytes) -> bytes:
    """The 6-byte MAVLink 2 signature of signed_part (header to timestamp): the first 48
    bits of sha256(secret key + signed_part)."""
    digest = _keyed_sha256(signing)
    digest.update(signed_part)
    return digest.digest()[:6]


def pack_payload(mav: Any, msg_id: int, crc_extra: int, payload: bytes) -> bytes:
    """One MAVLink 2 frame of a packed payload from codec mav, as ``mav.send`` packs it.

    The byte-for-byte same frame (tests compare the two): the payload's trailing zeros
    cut, mav's sequence number, signed with mav's key, link id and timestamp (never
    behind the wall clock) when it signs; mav's seq, timestamp and counters move on as
    after a send. Call under the lock that orders the codec's sends.
    """
    payload = payload.rstrip(b"\0") or payload[:1]
    signing = mav.signing
    seq = mav.seq
    if signing.sign_outgoing:
        body = _HEADER_AFTER_MAGIC.pack(len(payload), _SIGNED, 0, seq, mav.srcSystem,
                                        mav.srcComponent, msg_id & 0xFFFF, msg_id >> 16)
        body += payload
        frame = _MAGIC_V2 + body + _CRC.pack(_crc16(body + _CRC_EXTRA_BYTES[crc_extra]))
        timestamp = signing.timestamp
        now = signing_timestamp_now()
        if now > timestamp:
            timestamp = now
        frame += _SIGNING_TAIL.pack(signing.link_id, timestamp)[:7]
        frame += _signature(signing, frame)
        signing.timestamp = timestamp + 1
    else:
        body = _HEADER_AFTER_MAGIC.pack(len(payload), 0, 0, seq, mav.srcSystem,
                                        mav.srcComponent, msg_id & 0xFFFF, msg_id >> 16)
        body += payload
        frame = _MAGIC_V2 + body + _CRC.pack(_crc16(body + _CRC_EXTRA_BYTES[crc_extra]))
    mav.seq = (seq + 1) % 256
    mav.total_packets_sent += 1
    mav.total_bytes_sent += len(frame)
    return frame


class FrameKind:
    """One message kind framed by its own precomputed struct, without pymavlink's message
    object: its id, CRC_EXTRA and payload struct (wire order), and the maps between the
    declaration order (pymavlink's constructor, ``fieldnames``) and the wire order.

    Only kinds whose fields are all numbers (no arrays, no strings): a hot message
    (a setpoint, a position, a heartbeat) is packed and read here; the others stay on
    pymavlink's generic path.
    """

    __slots__ = ("cls", "crc_extra", "extra", "fields", "from_wire", "msg_id", "name",
                 "payload", "to_wire")

    def __init__(self, cls: Any) -> None:
        if any(cls.array_lengths) or "char" in cls.fieldtypes:
            raise ValueError(f"FrameKind: {cls.msgname} has array or string fields; it stays "
                             "on pymavlink's generic path")
        self.cls = cls
        self.name: str = cls.msgname
        self.msg_id: int = cls.id
        self.crc_extra: int = cls.crc_extra
        self.extra = _CRC_EXTRA_BYTES[cls.crc_extra]
        self.payload: struct.Struct = cls.unpacker
        self.fields: tuple[str, ...] = tuple(cls.fieldnames)
        # itemgetter of one index returns the item, not a 1-tuple: every kind here has more.
        self.to_wire = itemgetter(*[cls.fieldnames.index(n) for n in cls.ordered_fieldnames])
        self.from_wire = itemgetter(*cls.orders)

    def values(self, msg: Any) -> tuple:
        """A pymavlink message's fields in declaration order."""
        return tuple(getattr(msg, name) for name in self.fields)

    def __repr__(self) -> str:
        return f"FrameKind({self.name})"


def pack_fields(mav: Any, kind: FrameKind, fields: tuple) -> bytes:
    """One frame of kind with fields (declaration order, as pymavlink's constructor takes
    them) from codec mav: the bytes and codec state ``mav.send(kind.cls(*fields))`` gives
    (see `pack_payload`), struct.error for a value its type cannot hold, as pymavlink's."""
    return pack_payload(mav, kind.msg_id, kind.crc_extra,
                        kind.payload.pack(*kind.to_wire(fields)))


SET_POSITION_TARGET_LOCAL_NED = FrameKind(mavlink.MAVLink_set_position_target_local_ned_message)
LOCAL_POSITION_NED = FrameKind(mavlink.MAVLink_local_position_ned_message)
HEARTBEAT = FrameKind(mavlink.MAVLink_heartbeat_message)
ATTITUDE = FrameKind(mavlink.MAVLink_attitude_message)
SYS_STATUS = FrameKind(mavlink.MAVLink_sys_status_message)
EXTENDED_SYS_STATE = FrameKind(mavlink.MAVLink_extended_sys_state_message)
GLOBAL_POSITION_INT = FrameKind(mavlink.MAVLink_global_position_int_message)
_SETPOINT_PAYLOAD = SET_POSITION_TARGET_LOCAL_NED.payload
_SETPOINT_ID = SET_POSITION_TARGET_LOCAL_NED.msg_id
_SETPOINT_CRC_EXTRA = SET_POSITION_TARGET_LOCAL_NED.crc_extra


def pack_velocity_setpoint(mav: Any, time_boot_ms: int, target_system: int,
                           target_component: int, coordinate_frame: int, type_mask: int,
                           vx: float, vy: float, yaw: float, z: float = 0.0) -> bytes:
    """One SET_POSITION_TARGET_LOCAL_NED frame from codec mav, as ``mav.send`` packs it
    (see `pack_payload`). Only velocity, yaw, z (m down, for a mask that flies a held
    altitude) and the mask are carried (x, y, vz, accelerations and yaw rate are 0): an
    agent sends this 20-50 times a second, and building pymavlink's message object to
    pack it once cost most of that.
    """
    return pack_payload(mav, _SETPOINT_ID, _SETPOINT_CRC_EXTRA, _SETPOINT_PAYLOAD.pack(
        time_boot_ms, 0.0, 0.0, z, vx, vy, 0.0, 0.0, 0.0, 0.0, yaw, 0.0, type_mask,
        target_system, target_component, coordinate_frame))


class Frame(NamedTuple):
    """One accepted frame read by `read_frames`: its kind, sender and fields in
    declaration order (pymavlink's ``fieldnames``)."""

    kind: FrameKind
    src_system: int
    src_component: int
    fields: tuple


def _signed_and_newer(signing: Any, data: bytes, start: int, end: int,
                      pending: dict[tuple[int, int, int], int]) -> bool:
    """Whether the signed frame data[start:end] carries the codec's signature and a
    timestamp newer than its stream's last (pending: the streams' timestamps accepted
    earlier in this datagram, which it joins)."""
    if not hmac.compare_digest(_signature(signing, data[start:end - 6]), data[end - 6:end]):
        return False
    stream = (data[end - 13], data[start + 5], data[start + 6])
    last = pending.get(stream)
    if last is None:
        last = signing.stream_timestamps.get(stream)
    timestamp = int.from_bytes(data[end - 12:end - 6], "little")
    if last is None or timestamp <= last:
        return False
    pending[stream] = timestamp
    return True


def read_frames(mav: Any, data: bytes, kinds: Mapping[int, FrameKind],
                wanted: frozenset[int] | None = None) -> tuple[list[Frame], int] | None:
    """Datagram data read by precomputed structs when codec mav accepts every frame of it
    outright: ([Frame], frames passed over as not in wanted), as `decode_datagram` would
    answer it; None for anything else, with nothing changed, for `decode_datagram` to
    judge and count.

    Accepted outright: whole MAVLink 2 frames by their headers (no other incompat flag),
    each either of an id not in wanted (passed over unread, as decode_datagram does) or
    of a kind in kinds with a good CRC (CRC_EXTRA included); with a key, signed (the
    codec's key, sha256 of key + frame), from a stream the codec has accepted a frame of
    before and newer than its last (also within the datagram). Without a key, unsigned.
    The signing state then moves on as pymavlink's decode with this module's
    check_signature moves it (the stream's timestamp, the codec's, sig_count and
    goodsig_count). The rest (an unsigned frame to a signing codec, a bad signature, a
    replay, a new stream, a bad CRC, an unknown or rarely used kind, a cut frame) is
    decode_datagram's: it refuses it, or accepts it, by pymavlink's rules.

    A vehicle reads one setpoint per datagram, an agent one or a few telemetry frames:
    pymavlink's generic decode (its message object, per-field checks, bytearray copies)
    was most of their receive cost.
    """
    size = len(data)
    if size < 12:
        return None
    signing = mav.signing
    keyed = signing.secret_key is not None
    frames: list[Frame] = []
    unused = 0
    pending: dict[tuple[int, int, int], int] = {}  # stream -> timestamp accepted here
    start = 0
    while start < size:
        if size - start < 12 or data[start] != mavlink.PROTOCOL_MARKER_V2:
            return None
        mlen = data[start + 1]
        flags = data[start + 2]
        if flags == _SIGNED:
            end = start + 12 + mlen + _SIGNATURE_LEN
        elif flags == 0:
            end = start + 12 + mlen
        else:
            return None
        if end > size:
            return None
        msg_id = data[start + 7] | data[start + 8] << 8 | data[start + 9] << 16
        if wanted is not None and msg_id not in wanted:
            unused += 1
            start = end
            continue
        kind = kinds.get(msg_id)
        if kind is None or (flags == _SIGNED) != keyed:
            return None
        crc_at = start + 10 + mlen
        if _crc16(data[start + 1:crc_at] + kind.extra) != (data[crc_at]
                                                            | data[crc_at + 1] << 8):
            return None
        if keyed and not _signed_and_newer(signing, data, start, end, pending):
            return None
        payload_struct = kind.payload
        payload = data[start + 10:crc_at]
        if mlen != payload_struct.size:  # MAVLink 2 cut the trailing zeros; longer: extensions
            payload = (payload + bytes(payload_struct.size))[:payload_struct.size]
        frames.append(Frame(kind, data[start + 5], data[start + 6],
                            kind.from_wire(payload_struct.unpack(payload))))
        start = end
    if pending:
        streams = signing.stream_timestamps
        for stream, timestamp in pending.items():
            streams[stream] = timestamp
            if timestamp > signing.timestamp:
                signing.timestamp = timestamp
        signing.sig_count += len(frames)
        signing.goodsig_count += len(frames)
    return frames, unused


def pack_message(mav: Any, msg: Any) -> bytes | None:
    """pymavlink message msg as one frame from codec mav, as ``mav.send`` packs it (the
    same bytes and codec state after, see `pack_payload`); None for a kind with array
    fields (a name, a quaternion: pack those with ``mav.send``).

    Its fields are packed in wire order by the kind's own struct, without pymavlink's
    header object and byte-by-byte framing: a fleet sends about 50 frames a second per
    vehicle, and pymavlink's packing was a third of their cost.
    """
    kind = type(msg)
    if kind not in _PLAIN_KINDS:
        return None
    payload = kind.unpacker.pack(*[getattr(msg, name) for name in kind.ordered_fieldnames])
    return pack_payload(mav, kind.id, kind.crc_extra, payload)


def _v2_frame_bounds(data: bytes) -> list[tuple[int, int]] | None:
    """[(start, end)] of each frame if data is nothing but whole MAVLink 2 frames by their
    headers (length field, signed flag, no other incompat flag), else None. PX4 and our
    fleet join the frames of one step in one datagram; anything else (MAVLink 1, garbage,
    a cut frame) is for the stream parser."""
    bounds = []
    start, size = 0, len(data)
    while start < size:
        if size - start < 12 or data[start] != mavlink.PROTOCOL_MARKER_V2:
            return None
        flags = data[start + 2]
        if flags & ~mavlink.MAVLINK_IFLAG_SIGNED:
            return None
        end = start + data[start + 1] + 12 + (
            mavlink.MAVLINK_SIGNATURE_BLOCK_LEN if flags & mavlink.MAVLINK_IFLAG_SIGNED else 0)
        if end > size:
            return None
        bounds.append((start, end))
        start = end
    return bounds or None


def _frame_decoder(mav: Any) -> Any:
    """A parser that shares mav's signing state, kept on mav (one per receiving codec)."""
    parser = getattr(mav, "_frame_decoder", None)
    if parser is None or parser.signing is not mav.signing:
        parser = _Codec(None, mav.srcSystem, mav.srcComponent)
        parser.robust_parsing = True
        parser.signing = mav.signing
        mav._frame_decoder = parser
    return parser


def _accepts_signature(parser: Any, msgbuf: bytearray, msg_id: int, signed: bool,
                       src_system: int, src_component: int) -> tuple[bool, bool]:
    """(accepted, signature good) of a frame whose CRC is good, by pymavlink's rules and
    counters (sig_count, goodsig_count, badsig_count, unsigned_count, reject_count) with
    this module's check_signature, as pymavlink's decode decides them."""
    signing = parser.signing
    good = False
    if signed:
        signing.sig_count += 1
    if signing.secret_key is None:
        return True, good
    accepted = False
    if signed:
        good = accepted = parser.check_signature(msgbuf, src_system, src_component)
        if good:
            signing.goodsig_count += 1
        else:
            signing.badsig_count += 1
    if not accepted and signing.allow_unsigned_callback is not None:
        accepted = signing.allow_unsigned_callback(parser, msg_id)
        if accepted:
            signing.unsigned_count += 1
        else:
            signing.reject_count += 1
    return accepted, good


def _decode_plain(parser: Any, data: bytes) -> Any:
    """One whole MAVLink 2 frame of a kind without arrays, decoded as pymavlink's decode
    does (the same message object, the same signing state and counters after, BAD_DATA
    "Invalid signature" for a frame it would refuse so), or None for a frame pymavlink
    must decode itself: an unknown id, a kind with arrays, a length that is not the
    header's, a bad CRC (its error is the reason). Nothing is changed before it answers
    None.

    pymavlink's decode spends most of its time on the generic parts (a string check of
    every field, slices and copies): an agent decodes 30-50 frames a second, a fleet 20
    per vehicle."""
    if len(data) < 12:
        return None
    (_, mlen, incompat, compat, seq, src_system, src_component, id_low,
     id_high) = _V2_HEADER.unpack_from(data)
    msg_id = id_low | id_high << 16
    kind = mavlink.mavlink_map.get(msg_id)
    signed = bool(incompat & mavlink.MAVLINK_IFLAG_SIGNED)
    end = 10 + mlen
    if kind not in _PLAIN_KINDS or len(data) != end + 2 + (
            mavlink.MAVLINK_SIGNATURE_BLOCK_LEN if signed else 0):
        return None
    received_crc = data[end] | data[end + 1] << 8
    if _crc16(data[1:end] + _CRC_EXTRA_BYTES[kind.crc_extra]) != received_crc:
        return None
    parser._frame_is_v1 = False
    parser._signature_failed = False
    msgbuf = bytearray(data)
    accepted, good = _accepts_signature(parser, msgbuf, msg_id, signed, src_system,
                                        src_component)
    if not accepted:
        return mavlink.MAVLink_bad_data(bytearray(data), "Invalid signature")
    unpacker = kind.unpacker
    payload = data[10:end]
    if len(payload) < unpacker.size:  # MAVLink 2 cut the trailing zeros
        payload += bytes(unpacker.size - len(payload))
    fields = unpacker.unpack(payload[:unpacker.size])
    msg = kind(*[fields[i] for i in kind.orders])
    msg._signed = good
    if good:
        msg._link_id = msgbuf[-13]
    msg._msgbuf = msgbuf
    msg._payload = msgbuf[6:end]  # (pymavlink's own offset)
    msg._crc = received_crc
    msg._header = mavlink.MAVLink_header(msg_id, incompat, compat, mlen, seq, src_system,
                                         src_component)
    return msg


def _decode_frame(parser: Any, data: bytes) -> Any:
    """One whole frame decoded as pymavlink's stream parser would hand it over (a frame
    it refuses becomes BAD_DATA with the reason), without the byte-by-byte framing and a
    parser built per datagram, and for kinds without arrays without pymavlink's generic
    decode (`_decode_plain`)."""
    try:
        msg = _decode_plain(parser, data)
        if msg is not None:
            return msg
        return parser.decode(bytearray(data))
    except mavlink.MAVError as reason:
        return mavlink.MAVLink_bad_data(bytearray(data), reason.message)
    except (ValueError, IndexError, TypeError):
        return mavlink.MAVLink_bad_data(bytearray(data), "undecodable")


def _parse_stream(mav: Any, data: bytes) -> list[Any]:
    """Every frame of data by pymavlink's stream parser (any datagram: several frames,
    garbage, MAVLink 1), BAD_DATA for what it refuses and for bytes left over."""
    parser = _Codec(None, mav.srcSystem, mav.srcComponent)
    parser.robust_parsing = True
    parser.signing = mav.signing
    try:
        msgs = parser.parse_buffer(data) or []
    except (mavlink.MAVError, ValueError, IndexError, TypeError):  # robust parsing should not
        msgs = [mavlink.MAVLink_bad_data(bytearray(data), "undecodable")]
    if parser.buf_len() > 0:
        msgs.append(mavlink.MAVLink_bad_data(bytearray(data), "truncated"))
    return msgs


def decode_datagram(mav: Any, data: bytes,
                    wanted: frozenset[int] | None = None) -> tuple[list[Any], Counter[str]]:
    """Parse one UDP datagram with codec mav; return its valid messages and drop counts.

    Drop reasons: 'malformed' (bad CRC, garbage, truncated), 'signature_rejected'
    (with a key: any frame it cannot accept, also counted by reason as
    'rejected_unsigned', 'rejected_mavlink1', 'rejected_bad_signature',
    'rejected_replay', 'rejected_stale_stream'), 'unknown_message'.
    wanted: message ids the caller uses; a whole MAVLink 2 frame of another id is
    passed over undecoded (counted as 'not_used'): a frame the caller ignores changes
    nothing whether or not it is genuine, and decoding it was most of the receive cost
    of an agent (ATTITUDE, GLOBAL_POSITION_INT, SYS_STATUS beside its positions).
    A packet never spans datagrams, so each datagram is parsed by a fresh parser
    that shares mav's signing state (key, replay timestamps, counters): bytes
    left over are a truncated packet, never the start of the next datagram's.
    """
    dropped: Counter[str] = Counter()
    reasons = _rejections(mav.signing)
    reasons_before = dict(reasons)
    bounds = _v2_frame_bounds(data)
    if bounds is not None:
        if wanted is not None:
            kept = [(a, b) for a, b in bounds
                    if int.from_bytes(data[a + 7:a + 10], "little") in wanted]
            if len(kept) < len(bounds):
                dropped["not_used"] += len(bounds) - len(kept)
            bounds = kept
        parser = _frame_decoder(mav)
        msgs = [_decode_frame(parser, data[a:b]) for a, b in bounds]
    else:
        msgs = _parse_stream(mav, data)
    new_reasons = {k: n - reasons_before.get(k, 0) for k, n in reasons.items()
                   if n != reasons_before.get(k, 0)}
    rejected = sum(new_reasons.values())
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
        elif wanted is not None and msg.get_msgId() not in wanted:
            dropped["not_used"] += 1
        else:
            good.append(msg)
    for reason, n in new_reasons.items():
        dropped["rejected_" + reason] += n
    return good, dropped


__all__ = [
    "ATTITUDE",
    "EXTENDED_SYS_STATE",
    "GLOBAL_POSITION_INT",
    "HEARTBEAT",
    "LOCAL_POSITION_NED",
    "SET_POSITION_TARGET_LOCAL_NED",
    "SIGNATURE_REASONS",
    "SYS_STATUS",
    "Frame",
    "FrameKind",
    "PacketBuffer",
    "decode_datagram",
    "new_codec",
    "pack_fields",
    "pack_message",
    "pack_payload",
    "pack_velocity_setpoint",
    "read_frames",
    "restore_signing_state",
    "signing_state",
    "signing_timestamp_now",
]
