"""The fast decode path accepts exactly what the field-by-field checks accept.

`messages.decode` first tries pydantic-core's one-pass JSON validation and falls
back to `_decode_checked` (json.loads, then every check in turn, with the reason).
If the fast path ever accepted a payload the checks refuse, an attacker would
have a way past them: Hypothesis mutates valid payloads (values of every JSON
type, non-finite tokens, huge numbers, missing and extra keys, escapes, raw
bytes) and compares the two on each.
"""

from __future__ import annotations

import json

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from swarm.core.errors import MessageError
from swarm.net.messages import (
    AgentState,
    SensorReading,
    _decode_checked,
    decode,
    drop_reason,
    encode,
)

STATE = AgentState(sender=3, seq=7, stamp=12.5, agent_id=3, position=[1.0, -2.0],
                   velocity=[0.1, 0.2], reference=[3.0, 4.0], tracking_error=[0.5, -0.5],
                   best_position=[1.5, 2.5], best_value=0.7, last_detection_time=11.0,
                   mode="surge", concentration=0.3, sampled_at=[1.0, -2.0], detected=True)
SENSOR = SensorReading(sender=0, seq=1, stamp=2.0, agent_id=3, concentration=0.4,
                       detected=False, wind=[1.0, 0.1], sampled_at=[0.0, 0.0])

json_scalars = st.one_of(
    st.none(), st.booleans(), st.integers(min_value=-(2**70), max_value=2**70),
    st.floats(allow_nan=False, allow_infinity=False), st.text(max_size=8),
    st.sampled_from(["idle", "surge", "hold", "bogus"]))
json_values = st.recursive(json_scalars, lambda inner: st.one_of(
    st.lists(inner, max_size=4), st.dictionaries(st.text(max_size=5), inner, max_size=3)),
    max_leaves=8)
raw_tokens = st.sampled_from(["NaN", "Infinity", "-Infinity", "1e999", "-1e999", "true",
                              "1.0", "01", "1", "0", "-1", '"1"', "[1.0, 2.0]",
                              "[1.0, 2.0, 3.0]", '"\\u0073urge"', "null"])


def _same_outcome(kind, payload: bytes, key_sender, key_agent_id) -> None:
    try:
        slow = _decode_checked(kind, payload, key_sender, key_agent_id)
    except MessageError as err:
        slow = drop_reason(err)
    try:
        fast = decode(kind, payload, key_sender, key_agent_id=key_agent_id)
    except MessageError as err:
        fast = drop_reason(err)
    assert fast == slow, payload


@settings(max_examples=600, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(base=st.sampled_from([STATE, SENSOR]), field=st.text(max_size=3) | st.sampled_from(
    list(AgentState.__struct_fields__) + list(SensorReading.__struct_fields__)),
       value=json_values, drop=st.booleans())
def test_a_replaced_or_removed_field_is_judged_the_same(base, field, value, drop):
    obj = json.loads(encode(base))
    if drop:
        obj.pop(field, None)
    else:
        obj[field] = value
    payload = json.dumps(obj).encode()
    _same_outcome(type(base), payload, base.sender, base.agent_id)


@settings(max_examples=600, deadline=None)
@given(base=st.sampled_from([STATE, SENSOR]),
       field=st.sampled_from(list(AgentState.__struct_fields__)
                             + list(SensorReading.__struct_fields__)),
       token=raw_tokens)
def test_a_raw_json_token_in_a_field_is_judged_the_same(base, field, token):
    obj = json.loads(encode(base))
    obj[field] = "__TOKEN__"
    payload = json.dumps(obj).replace('"__TOKEN__"', token).encode()
    _same_outcome(type(base), payload, base.sender, base.agent_id)


@settings(max_examples=400, deadline=None)
@given(base=st.sampled_from([STATE, SENSOR]), position=st.integers(min_value=0),
       byte=st.integers(min_value=0, max_value=255))
def test_a_flipped_byte_is_judged_the_same(base, position, byte):
    payload = bytearray(encode(base))
    payload[position % len(payload)] = byte
    _same_outcome(type(base), bytes(payload), base.sender, base.agent_id)


@pytest.mark.parametrize("payload", [
    b'{"schema_version":true' + encode(STATE)[18:],
    b'{"schema_version" : true' + encode(STATE)[18:],
    b'{"schema\\u005fversion":true' + encode(STATE)[18:],
    encode(STATE).replace(b'"schema_version":1,', b""),
    encode(STATE).replace(b'"sender":3', b'"sender":4'),
])
def test_the_known_traps_are_refused_with_the_checks_reason(payload):
    _same_outcome(AgentState, payload, 3, 3)
    with pytest.raises(MessageError):
        decode(AgentState, payload, 3, key_agent_id=3)


def test_a_valid_payload_takes_the_fast_path_and_equals_the_checked_one():
    for msg in (STATE, SENSOR):
        data = encode(msg)
        assert decode(type(msg), data, msg.sender, key_agent_id=msg.agent_id) == msg
        assert _decode_checked(type(msg), data, msg.sender, msg.agent_id) == msg
