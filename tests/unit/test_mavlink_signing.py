"""MAVLink 2 signing: key files, rejection reasons, replay state across a restart (no sockets)."""

from __future__ import annotations

import math
import os
import stat

import pytest
from pymavlink.dialects.v20 import common as mavlink

from swarm.core.errors import ConfigError
from swarm.mavlink.codec import (
    decode_datagram,
    new_codec,
    restore_signing_state,
    signing_state,
)
from swarm.mavlink.signing_keys import (
    SigningState,
    default_state_path,
    key_file_warning,
    load_signing_state,
    new_signing_key,
    read_signing_key,
    save_signing_state,
    signing_key_from,
    write_signing_key,
)
from swarm.mavlink.vehicle import VehicleConfig, VehicleEndpoint

KEY = bytes(range(100, 132))
ARM = mavlink.MAVLink_command_long_message(
    1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0
)


def _packet(msg, key: bytes | None = KEY, mavlink1: bool = False) -> bytes:
    mav = new_codec(255, 190, signing_key=key)
    mav.send(msg, force_mavlink1=mavlink1)
    return mav.file.take()[0]


# --------------------------------------------------------------------------- key files


def test_key_file_round_trip_is_private(tmp_path):
    key = new_signing_key()
    assert len(key) == 32 and key != new_signing_key()
    path = tmp_path / "key.hex"
    write_signing_key(path, key)
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o600
    assert read_signing_key(path) == key
    assert key_file_warning(path) is None
    assert [p.name for p in tmp_path.iterdir()] == ["key.hex"]  # no temp file left
    os.chmod(path, 0o644)
    assert "chmod 600" in key_file_warning(path)
    with pytest.raises(ConfigError, match="32 bytes"):
        write_signing_key(path, b"short")


@pytest.mark.parametrize(
    ("text", "match"),
    [("abcd", "got 4 characters"), ("zz" * 32, "non-hex"), ("", "got 0 characters")],
)
def test_bad_key_files_are_one_line_errors_without_the_key(tmp_path, text, match):
    path = tmp_path / "key.hex"
    path.write_text(text)
    with pytest.raises(ConfigError, match=match) as err:
        read_signing_key(path)
    assert str(err.value).startswith(f"--signing-key-file: {path}: ")
    assert "\n" not in str(err.value) and (text == "" or text not in str(err.value))
    with pytest.raises(ConfigError, match="No such file"):
        read_signing_key(tmp_path / "absent")
    path.write_bytes(b"\xff\xfe" * 40)
    with pytest.raises(ConfigError, match="not a text file"):
        read_signing_key(path)


def test_key_from_file_else_environment(tmp_path):
    path = tmp_path / "k"
    write_signing_key(path, KEY)
    assert signing_key_from(path, {"MAVLINK_SIGNING_KEY": "00" * 32}) == KEY
    assert signing_key_from(None, {"MAVLINK_SIGNING_KEY": KEY.hex().upper()}) == KEY
    assert signing_key_from(None, {}) is None
    with pytest.raises(ConfigError, match="^MAVLINK_SIGNING_KEY: must be 64 hex"):
        signing_key_from(None, {"MAVLINK_SIGNING_KEY": "12"})
    assert default_state_path(path) == f"{path}.timestamps.json"


def test_state_file_round_trip_and_malformed(tmp_path):
    path = tmp_path / "state.json"
    assert load_signing_state(path) is None
    state = SigningState(123456, {(0, 255, 190): 99, (1, 3, 1): 7})
    save_signing_state(path, state)
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o600
    assert load_signing_state(path) == state
    for bad in ("{", '{"version": 1, "timestamp": -1, "streams": []}',
                '{"version": 1, "timestamp": 1, "streams": [[0, 256, 1, 5]]}'):
        path.write_text(bad)
        with pytest.raises(ConfigError, match="--signing-state-file: .*malformed"):
            load_signing_state(path)


# --------------------------------------------------------------------------- rejections


def test_unsigned_mavlink1_and_wrongly_signed_frames_are_rejected_by_reason():
    rx = new_codec(1, 1, signing_key=KEY)
    cases = {
        "rejected_unsigned": _packet(ARM, key=None),
        "rejected_mavlink1": _packet(ARM, key=None, mavlink1=True),
        "rejected_bad_signature": _packet(ARM, key=bytes(32)),
    }
    for reason, data in cases.items():
        msgs, dropped = decode_datagram(rx, data)
        assert msgs == [] and dropped["signature_rejected"] == 1 and dropped[reason] == 1, reason
        assert sum(n for k, n in dropped.items() if k.startswith("rejected_")) == 1, dropped
    # A signed sender's MAVLink 1 frame is unsigned too (MAVLink 1 has no signature).
    msgs, dropped = decode_datagram(rx, _packet(ARM, key=KEY, mavlink1=True))
    assert msgs == [] and dropped["rejected_mavlink1"] == 1
    good = _packet(ARM)
    msgs, dropped = decode_datagram(rx, good)
    assert [m.get_type() for m in msgs] == ["COMMAND_LONG"] and not dropped
    msgs, dropped = decode_datagram(rx, good)  # the same bytes again
    assert msgs == [] and dropped["rejected_replay"] == 1


def test_unsigned_codec_still_accepts_mavlink1_and_unsigned():
    rx = new_codec(1, 1)
    for data in (_packet(ARM, key=None), _packet(ARM, key=None, mavlink1=True)):
        msgs, dropped = decode_datagram(rx, data)
        assert len(msgs) == 1 and not dropped


def test_a_forged_future_timestamp_does_not_lock_out_the_stream():
    # pymavlink records a stream's timestamp before checking the signature; ours does not.
    rx = new_codec(1, 1, signing_key=KEY)
    forger = new_codec(255, 190, signing_key=bytes(32))
    forger.signing.timestamp = 2**48 - 10
    mavlink.MAVLink.send(forger, ARM)  # bypass the wall-clock refresh: keep the future stamp
    forged = forger.file.take()[0]
    assert decode_datagram(rx, forged)[1]["rejected_bad_signature"] == 1
    msgs, _ = decode_datagram(rx, _packet(ARM))
    assert len(msgs) == 1


def test_outgoing_timestamps_follow_the_wall_clock():
    tx = new_codec(1, 1, signing_key=KEY)
    tx.signing.timestamp = 5  # as if it had started long ago and sent little
    tx.send(ARM)
    assert tx.signing.timestamp > 10**13  # 2015 + ~10 years in 10 us units


def test_a_capture_replayed_after_a_restart_is_rejected_only_with_the_saved_state():
    vehicle = new_codec(1, 1, signing_key=KEY)
    captured = _packet(ARM)
    assert len(decode_datagram(vehicle, captured)[0]) == 1
    saved = signing_state(vehicle)
    assert saved.streams[(0, 255, 190)] > 0

    restarted = new_codec(1, 1, signing_key=KEY)  # no state: the capture is a fresh stream
    assert len(decode_datagram(restarted, captured)[0]) == 1

    restarted = new_codec(1, 1, signing_key=KEY)
    restore_signing_state(restarted, saved)
    msgs, dropped = decode_datagram(restarted, captured)
    assert msgs == [] and dropped["rejected_replay"] == 1
    assert restarted.signing.timestamp > saved.timestamp
    assert len(decode_datagram(restarted, _packet(ARM))[0]) == 1  # new traffic passes


def test_restore_moves_the_outgoing_timestamp_past_the_saved_one():
    mav = new_codec(1, 1, signing_key=KEY)
    future = mav.signing.timestamp + 10**9
    restore_signing_state(mav, SigningState(future, {}))
    assert mav.signing.timestamp == future + 1


# --------------------------------------------------------------------------- the endpoint


def test_signed_endpoint_counts_reasons_and_state_survives():
    config = VehicleConfig(signing_key=KEY.hex(), ready_after_s=0.0)  # armable at once
    ep = VehicleEndpoint(config, 0.0)
    captured = _packet(ARM)
    assert ep.receive(captured, 0.0).valid and ep.model.armed
    assert not ep.receive(_packet(ARM, key=None, mavlink1=True), 0.1).valid
    assert ep.counters["rejected_mavlink1"] == 1
    state = ep.signing_state()
    again = VehicleEndpoint(config, 0.0)
    again.restore_signing_state(state)
    assert not again.receive(captured, 0.0).valid and not again.model.armed
    assert again.counters["rejected_replay"] == 1 and again.counters["signature_rejected"] == 1
    assert math.isfinite(again.model.position[0, 0])


def test_state_path_defaults_next_to_the_key_file():
    assert VehicleConfig(signing_key=KEY.hex(), signing_key_file="/k").signing_state_path() == (
        "/k.timestamps.json"
    )
    assert VehicleConfig(signing_key=KEY.hex()).signing_state_path() is None
    assert VehicleConfig(signing_state_file="/s").signing_state_path() == "/s"


def test_frames_sent_from_several_threads_leave_in_signing_order(monkeypatch):
    """The heartbeat thread and the control loop share one signed link: a frame
    transmitted after a later-signed one would be rejected as a replay (seen once per
    vehicle per launch before encoding and transmitting shared one lock)."""
    import random
    import threading
    import time

    from swarm.mavlink.link import MavlinkVehicleLink

    link = MavlinkVehicleLink(1, signing_key=KEY, vehicle="127.0.0.1:9")
    sent: list[bytes] = []

    def transmit(packet: bytes) -> None:
        time.sleep(random.random() * 1e-4)  # a busy machine: the GIL moves between threads
        sent.append(packet)

    monkeypatch.setattr(link, "_transmit", transmit)
    msg = mavlink.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3)

    def sender() -> None:
        for _ in range(200):
            link._send(msg)

    threads = [threading.Thread(target=sender) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    rx = new_codec(1, 1, signing_key=KEY)
    dropped_total = {}
    for packet in sent:
        _, dropped = decode_datagram(rx, packet)
        for k, n in dropped.items():
            dropped_total[k] = dropped_total.get(k, 0) + n
    assert len(sent) == 800 and dropped_total == {}, dropped_total


def test_the_fleets_state_writer_lands_the_newest_state_and_reports_a_failed_write(tmp_path):
    from swarm.mavlink.fleet import StateWriter

    writer = StateWriter()
    path = tmp_path / "v1.signing.json"
    errors: list[OSError] = []
    for ts in range(1, 200):
        writer.submit(str(path), SigningState(ts, {(0, 1, 191): ts}), errors.append)
    writer.submit(str(tmp_path / "missing-folder" / "v2.json"), SigningState(5, {}),
                  errors.append)
    writer.close()  # drains what is pending before it returns
    assert load_signing_state(path).timestamp == 199
    assert load_signing_state(path).streams == {(0, 1, 191): 199}
    assert len(errors) == 1 and isinstance(errors[0], OSError)
    writer.submit(str(path), SigningState(1, {}), errors.append)  # after close: ignored
    assert load_signing_state(path).timestamp == 199
