"""Wire messages and the in-memory transport (pure: no sockets)."""

from __future__ import annotations

import json
import math
import re

import pytest
from pydantic import ValidationError

import swarm.net.transport as transport_module
from swarm.app import shell
from swarm.core.errors import ConfigError, LinkError, MessageError
from swarm.net.keys import KeySpace, key_expr_matches
from swarm.net.messages import (
    DROP_REASONS,
    MAX_FILAMENTS,
    MAX_SAMPLE_POINTS,
    AgentState,
    LauncherCommand,
    PlumeTruth,
    SampleReply,
    SampleRequest,
    SensorReading,
    decode,
    drop_reason,
    encode,
    json_schema,
)
from swarm.net.netconfig import NetworkConfig
from swarm.net.transport import InMemoryBus, InMemoryTransport
from swarm.net.zenoh_transport import to_zenoh_config


def make_state(agent_id: int = 2, seq: int = 0, stamp: float | None = None, **kw) -> AgentState:
    fields = dict(
        sender=agent_id,
        agent_id=agent_id,
        seq=seq,
        stamp=float(seq) * 0.02 if stamp is None else stamp,
        position=[1.5, -2.0],
        velocity=[0.1, 0.2],
        reference=[0.0, 3.0],
        tracking_error=[1.5, -5.0],
        jacobi_term=[0.3, 0.4],
        best_position=[1.0, 1.0],
        best_value=0.02,
        neighbourhood_best_position=[2.0, 2.0],
        neighbourhood_best_value=0.05,
        last_detection_time=1.25,
        mode="surge",
        concentration=0.01,
        eps=[0.5, 0.5],
        s=[0.1, -0.1],
    )
    fields.update(kw)
    return AgentState(**fields)


def make_reading(agent_id: int = 2, seq: int = 0, **kw) -> SensorReading:
    fields = dict(
        sender=0,
        seq=seq,
        stamp=float(seq) * 0.5,
        agent_id=agent_id,
        concentration=0.03,
        detected=True,
        wind=[1.0, 0.0],
        sampled_at=[1.5, -2.0],
    )
    fields.update(kw)
    return SensorReading(**fields)


def wire(msg) -> dict:
    return json.loads(encode(msg))


def reject(kind, payload: bytes | dict, key_sender=None, **kw) -> MessageError:
    data = json.dumps(payload).encode() if isinstance(payload, dict) else payload
    with pytest.raises(MessageError) as info:
        decode(kind, data, key_sender, **kw)
    assert drop_reason(info.value) in DROP_REASONS
    return info.value


# --------------------------------------------------------------------------- messages


SAMPLES = [
    make_state(),
    make_state(best_position=None, neighbourhood_best_position=None, last_detection_time=None),
    make_reading(),
    PlumeTruth(
        sender=0, seq=3, stamp=9.0, source=[0, 0], filaments=[[1, 2], [3, 4]], wind=[1, 0]
    ),
    LauncherCommand(sender=0, seq=0, stamp=0.0, command="start", epoch=1.7e9, time_scale=2.0),
    LauncherCommand(sender=0, seq=1, stamp=5.0, command="stop"),
    SampleRequest(sender=3, seq=0, stamp=1.0, points=[[0, 0], [1, 1]]),
    SampleReply(sender=0, seq=0, stamp=1.0, concentrations=[0.0, 0.5]),
]


@pytest.mark.parametrize("msg", SAMPLES, ids=lambda m: type(m).__name__)
def test_roundtrip(msg):
    data = encode(msg)
    assert b" " not in data  # compact JSON
    assert decode(type(msg), data, msg.sender) == msg


@pytest.mark.parametrize("msg", SAMPLES, ids=lambda m: type(m).__name__)
def test_the_recorded_json_schema_takes_the_wire_and_states_its_limits(msg):
    jsonschema = pytest.importorskip("jsonschema")
    schema = json_schema(type(msg), f"swarm.{type(msg).__name__}")
    jsonschema.Draft202012Validator.check_schema(schema)
    assert schema["title"] == f"swarm.{type(msg).__name__}" and "$ref" not in schema
    assert schema["description"].startswith(type(msg).__doc__.split("\n")[0][:20])
    jsonschema.validate(wire(msg), schema)
    for bad in ({"colour": "red"}, {"seq": -1}, {"sender": True}, {"schema_version": 2}):
        with pytest.raises(jsonschema.ValidationError):
            jsonschema.validate(wire(msg) | bad, schema)


def test_the_state_schema_says_each_fields_type_and_range():
    state = json_schema(AgentState)["properties"]
    assert state["position"] == {"description": "m, [n, e]", "type": "array", "minItems": 2,
                                 "maxItems": 2, "items": {"type": "number"},
                                 "title": "Position"}
    assert state["concentration"]["minimum"] == 0.0 and "maximum" not in state["concentration"]
    assert state["mode"]["type"] == "string" and "surge" in state["mode"]["enum"]
    assert state["schema_version"] == {"enum": [1], "type": "integer",
                                       "title": "Schema Version"}


def test_numpy_and_tuples_are_accepted_when_building():
    np = pytest.importorskip("numpy")
    state = make_state(position=np.array([1.0, 2.0]), velocity=(0.5, 0.5))
    assert state.position == [1.0, 2.0] and state.velocity == [0.5, 0.5]
    assert decode(AgentState, encode(state), 2) == state


@pytest.mark.parametrize("token", ["NaN", "Infinity", "-Infinity", "1e999"])
def test_non_finite_number_is_rejected(token):
    text = encode(make_state()).decode().replace('"stamp":0.0', f'"stamp":{token}')
    err = reject(AgentState, text.encode(), 2)
    assert drop_reason(err) == "non_finite"
    assert "non-finite" in str(err) and token.lstrip("-") in str(err)


def test_non_finite_cannot_be_built_either():
    with pytest.raises(MessageError, match="finite"):
        make_state(position=[math.nan, 0.0])


def test_oversized_payload_is_rejected_before_parsing():
    data = encode(make_state())
    err = reject(AgentState, data + b" " * AgentState.max_bytes, 2)
    assert drop_reason(err) == "too_large"
    assert "exceeds max 4096" in str(err)
    assert drop_reason(reject(AgentState, data, 2, max_bytes=10)) == "too_large"


@pytest.mark.parametrize("payload", [b"not json", b"\xff\xfe\x00", b"", b"[1, 2]", b'"state"'])
def test_non_json_is_rejected(payload):
    err = reject(AgentState, payload, 2)
    assert drop_reason(err) == "not_json"
    assert "JSON" in str(err)


@pytest.mark.parametrize("field", ["position", "tracking_error", "seq", "stamp", "agent_id"])
def test_missing_field_is_named(field):
    data = wire(make_state())
    del data[field]
    err = reject(AgentState, data, 2)
    assert drop_reason(err) == "invalid"
    assert f"{field}: Field required" in str(err)


@pytest.mark.parametrize(
    ("field", "value", "words"),
    [
        ("position", [1.0], "position: "),
        ("velocity", [1.0, 2.0, 3.0], "velocity: "),
        ("mode", "fly", "mode: "),
        ("stamp", "1.0", "stamp: Input should be a valid number"),  # strict on the wire
        ("seq", -1, "seq: Input should be greater than or equal to 0"),
        ("seq", True, "seq: "),
        ("concentration", -0.5, "concentration: "),
        ("best_position", [0.0, "x"], "best_position.1"),
    ],
)
def test_bad_field_is_named(field, value, words):
    data = wire(make_state())
    data[field] = value
    err = reject(AgentState, data, 2)
    assert drop_reason(err) == "invalid"
    assert words in str(err)


def test_unknown_field_is_rejected():
    data = wire(make_state()) | {"colour": "red"}
    err = reject(AgentState, data, 2)
    assert "colour: Extra inputs are not permitted" in str(err)


@pytest.mark.parametrize("version", [2, 0, "1", True, None])
def test_wrong_schema_version_is_rejected(version):
    data = wire(make_state()) | {"schema_version": version}
    err = reject(AgentState, data, 2)
    assert drop_reason(err) == "schema_version"
    assert f"schema_version: expected 1, got {version!r}" in str(err)


def test_missing_schema_version_is_rejected():
    data = wire(make_state())
    del data["schema_version"]
    err = reject(AgentState, data, 2)
    assert drop_reason(err) == "schema_version" and "missing" in str(err)


def test_spoofed_sender_is_rejected():
    # Agent 3 publishing its (valid) state on agent 2's key.
    err = reject(AgentState, encode(make_state(agent_id=3)), 2)
    assert drop_reason(err) == "spoofed"
    assert "sender: 3 does not match id 2 in the key" in str(err)


def test_agent_id_must_be_the_sender():
    data = wire(make_state()) | {"agent_id": 4}
    err = reject(AgentState, data, 2)
    assert drop_reason(err) == "agent_id_mismatch"
    assert "agent_id: 4 does not match sender 2" in str(err)
    with pytest.raises(MessageError, match="agent_id: 2 does not match sender 4"):
        make_state(agent_id=2, sender=4)


#: A declared source estimate's five fields (swarm.policy.estimate), as an agent sends them.
ESTIMATE = dict(estimate=[-3.5, 1.25], estimate_covariance=[4.0, -1.5, 2.25],
                credible_radius=6.5, estimate_origin=3, estimate_stamp=11.0)


def test_a_state_carries_its_declared_estimate_and_the_schema_states_its_ranges():
    state = make_state(**ESTIMATE)
    assert decode(AgentState, encode(state), 2) == state
    assert wire(state)["estimate_covariance"] == [4.0, -1.5, 2.25]
    # a degenerate posterior (every particle in one place) is a covariance still
    assert decode(AgentState, encode(make_state(**ESTIMATE | dict(
        estimate_covariance=[0.0, 0.0, 0.0], credible_radius=0.0))), 2).credible_radius == 0.0
    props = json_schema(AgentState)["properties"]
    assert "estimate_covariance" in props and "credible_radius" in props


@pytest.mark.parametrize(
    ("change", "words"),
    [
        (dict(estimate_covariance=[1.0, 2.0, 1.0]), "is not a covariance"),  # ne^2 > nn ee
        (dict(estimate_covariance=[-1.0, 0.0, 1.0]), "is not a covariance"),
        (dict(estimate_covariance=[1.0, 0.0, -0.5]), "is not a covariance"),
        (dict(estimate_covariance=[1.0, 0.0]), "estimate_covariance: "),
        (dict(estimate=[1.0]), "estimate: "),
        (dict(credible_radius=-1.0), "credible_radius: "),
        (dict(estimate_origin=0), "estimate_origin: "),
        (dict(estimate_stamp=None), "come together or not at all"),
        (dict(estimate_covariance=None, credible_radius=None), "come together or not at all"),
    ],
    ids=["not-psd", "negative-nn", "negative-ee", "two-entries", "one-coordinate",
         "negative-radius", "origin-0", "no-stamp", "partial"],
)
def test_a_malformed_estimate_is_refused_as_invalid(change, words):
    data = wire(make_state(**ESTIMATE)) | change
    err = reject(AgentState, data, 2)
    assert drop_reason(err) == "invalid"
    assert words in str(err)
    with pytest.raises(MessageError, match=re.escape(words)):
        make_state(**ESTIMATE | change)  # nor can an agent build one


def test_only_the_estimate_alone_is_refused_too():
    data = wire(make_state()) | {"estimate": [1.0, 2.0]}
    assert drop_reason(reject(AgentState, data, 2)) == "invalid"


@pytest.mark.parametrize("field", ["estimate", "estimate_covariance", "credible_radius",
                                   "estimate_stamp"])
@pytest.mark.parametrize("token", ["NaN", "Infinity"])
def test_a_non_finite_estimate_is_refused_as_non_finite(field, token):
    text = encode(make_state(**ESTIMATE)).decode()
    value = json.dumps(ESTIMATE[field], separators=(",", ":"))
    replaced = (value.replace("-3.5", token, 1) if field == "estimate"
                else value.replace("4.0", token, 1) if field == "estimate_covariance"
                else token)
    mutated = text.replace(f'"{field}":{value}', f'"{field}":{replaced}')
    assert mutated != text
    err = reject(AgentState, mutated.encode(), 2)
    assert drop_reason(err) == "non_finite" and token in str(err)


def test_the_worst_case_state_with_an_estimate_fits_its_size_limit():
    big = -1.2345678901234567e300  # the longest float repr
    vec = [big, big]
    state = make_state(
        agent_id=2**31, seq=2**63, stamp=big, position=vec, velocity=vec, reference=vec,
        tracking_error=vec, jacobi_term=vec, best_position=vec, best_value=-big,
        neighbourhood_best_position=vec, neighbourhood_best_value=-big,
        last_detection_time=big, concentration=-big, sampled_at=vec, eps=vec, s=vec,
        mode="search", altitude=-big, estimate=vec, estimate_covariance=[-big, 0.0, -big],
        credible_radius=-big, estimate_origin=2**31, estimate_stamp=big)
    assert len(encode(state)) <= AgentState.max_bytes
    assert decode(AgentState, encode(state), 2**31) == state


def test_sensor_reading_checks_key_and_sender():
    data = encode(make_reading(agent_id=2))
    assert decode(SensorReading, data, 0, key_agent_id=2).agent_id == 2
    misrouted = reject(SensorReading, data, 0, key_agent_id=3)
    assert drop_reason(misrouted) == "agent_id_mismatch"
    assert "agent_id: 2 does not match id 3 in the key" in str(misrouted)
    forged = wire(make_reading()) | {"sender": 5}
    err = reject(SensorReading, forged)
    assert "sender: SensorReading comes from the plume server or launcher" in str(err)
    assert drop_reason(reject(SensorReading, forged, 0)) == "spoofed"


def test_agent_state_sender_cannot_be_zero():
    with pytest.raises(MessageError, match="agent_id"):
        make_state(agent_id=0)


def test_filament_count_is_capped():
    too_many = [[0.0, 0.0]] * (MAX_FILAMENTS + 1)
    with pytest.raises(MessageError, match="filaments"):
        PlumeTruth(sender=0, seq=0, stamp=0.0, source=[0, 0], filaments=too_many, wind=[1, 0])
    full = PlumeTruth(
        sender=0,
        seq=0,
        stamp=0.0,
        source=[0, 0],
        filaments=[[1.25, -3.5]] * MAX_FILAMENTS,
        wind=[1, 0],
    )
    assert decode(PlumeTruth, encode(full), 0) == full


def test_worst_case_messages_fit_their_size_limit():
    big = -1.2345678901234567e300  # the longest float repr
    vec = [big, big]
    state = make_state(
        agent_id=2**31,
        seq=2**63,
        stamp=big,
        position=vec,
        velocity=vec,
        reference=vec,
        tracking_error=vec,
        jacobi_term=vec,
        best_position=vec,
        best_value=-big,
        neighbourhood_best_position=vec,
        neighbourhood_best_value=-big,
        last_detection_time=big,
        concentration=-big,
        eps=vec,
        s=vec,
        mode="search",
    )
    assert decode(AgentState, encode(state), 2**31) == state
    truth = PlumeTruth(
        sender=0, seq=2**63, stamp=big, source=vec, wind=vec, filaments=[vec] * MAX_FILAMENTS
    )
    assert decode(PlumeTruth, encode(truth), 0) == truth
    request = SampleRequest(sender=2**31, seq=2**63, stamp=big, points=[vec] * MAX_SAMPLE_POINTS)
    assert decode(SampleRequest, encode(request)) == request


def test_encode_refuses_oversized_messages(monkeypatch):
    monkeypatch.setattr(AgentState, "max_bytes", 100)
    with pytest.raises(MessageError, match="exceeds max 100") as info:
        encode(make_state())
    assert drop_reason(info.value) == "too_large"


def test_message_error_is_a_value_error():
    err = reject(AgentState, b"{", 2)
    assert isinstance(err, ValueError)


# --------------------------------------------------------------------------- key space


def test_keys_build_and_parse():
    keys = KeySpace("lab/swarm")
    assert keys.state(2) == "lab/swarm/agent/2/state"
    assert keys.sensor(12) == "lab/swarm/agent/12/sensor"
    assert keys.alive_agent(3) == "lab/swarm/alive/agent/3"
    assert keys.alive_role("plume") == "lab/swarm/alive/plume"
    assert keys.parse_agent_id(keys.state(12)) == 12
    assert keys.parse_agent_id(keys.alive_agent(7)) == 7
    assert keys.expected_ids(keys.state(2)) == (2, None)
    assert keys.expected_ids(keys.sensor(2)) == (0, 2)
    assert keys.expected_ids(keys.truth()) == (0, None)
    assert keys.expected_ids("other/agent/2/state") == (None, None)
    for bad in [
        "lab/swarm/agent/02/state",
        "lab/swarm/agent/x/state",
        "swarm/agent/2/state",
        "lab/swarm/plume/truth",
        "lab/swarm/agent/-1/state",
    ]:
        with pytest.raises(MessageError, match="not an agent key"):
            keys.parse_agent_id(bad)
    for bad_id in [0, -1, True, 2.0]:
        with pytest.raises(ConfigError, match="agent id"):
            keys.state(bad_id)
    with pytest.raises(ConfigError):
        KeySpace("swarm/*")


def test_key_expr_matching():
    assert key_expr_matches("swarm/agent/*/state", "swarm/agent/2/state")
    assert not key_expr_matches("swarm/agent/*/state", "swarm/agent/2/sensor")
    assert key_expr_matches("swarm/alive/**", "swarm/alive/agent/2")
    assert key_expr_matches("swarm/**", "swarm")
    assert not key_expr_matches("swarm/agent/2/state", "swarm/agent/22/state")


# --------------------------------------------------------------------------- network config


def parse_network(argv: list[str]) -> NetworkConfig:
    parser = shell.OneLineParser(prog="test")
    specs = shell.add_model_options(parser, NetworkConfig)
    return shell.parse_model(NetworkConfig, parser, specs, argv)[0]


def test_network_flags():
    cfg = parse_network(
        [
            "--mode",
            "client",
            "--connect",
            "tcp/127.0.0.1:7447",
            "--connect",
            "tcp/10.0.0.2:7447",
            "--swarm",
            "lab",
        ]
    )
    assert cfg.mode == "client" and cfg.swarm == "lab" and not cfg.scouting_multicast
    assert cfg.connect == ["tcp/127.0.0.1:7447", "tcp/10.0.0.2:7447"]
    conf = to_zenoh_config(cfg)
    assert json.loads(conf.get_json("mode")) == "client"
    assert json.loads(conf.get_json("connect/endpoints")) == cfg.connect
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    # no shared-memory pool: a router maps a session's and never lets it go
    for mode in ("client", "router", "peer"):
        conf = to_zenoh_config(cfg.model_copy(update={"mode": mode}))
        assert json.loads(conf.get_json("transport/shared_memory/enabled")) is False, mode
    assert parse_network(["--multicast-scouting"]).scouting_multicast
    assert parse_network([]) == NetworkConfig()


def test_network_flags_errors_name_the_field():
    with pytest.raises(ConfigError, match="connect.*'localhost'"):
        parse_network(["--connect", "localhost"])
    with pytest.raises(ConfigError, match="swarm"):
        parse_network(["--swarm", "a/*"])
    with pytest.raises(ConfigError, match="config_file"):
        to_zenoh_config(NetworkConfig(config_file="/nonexistent/zenoh.json5"))
    with pytest.raises(ValidationError, match="mode"):
        NetworkConfig(mode="server")


def test_config_file_then_flags_override(tmp_path):
    path = tmp_path / "zenoh.json5"
    path.write_text(
        '{ mode: "client", connect: { endpoints: ["tcp/10.1.1.1:7447"] },'
        " scouting: { multicast: { enabled: true } } }"
    )
    kept = to_zenoh_config(NetworkConfig(config_file=path))
    assert json.loads(kept.get_json("mode")) == "client"  # the default mode does not override
    assert json.loads(kept.get_json("connect/endpoints")) == ["tcp/10.1.1.1:7447"]
    assert json.loads(kept.get_json("scouting/multicast/enabled")) is False  # only the flag
    over = to_zenoh_config(
        NetworkConfig(config_file=path, mode="peer", connect=["tcp/127.0.0.1:7447"])
    )
    assert json.loads(over.get_json("mode")) == "peer"
    assert json.loads(over.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7447"]


# --------------------------------------------------------------------------- in-memory transport


@pytest.fixture
def bus():
    return InMemoryBus()


@pytest.fixture
def agents(bus):
    ts = {i: InMemoryTransport(bus) for i in (1, 2, 3)}
    yield ts
    for t in ts.values():
        t.close()


def test_subscribes_only_in_neighbours(bus, agents):
    agents[1].subscribe_states([2])
    recorder = InMemoryTransport(bus)
    heard = recorder.subscribe(recorder.keys.all_states(), AgentState)
    agents[2].publish_state(make_state(2, seq=0, stamp=1.0))
    agents[3].publish_state(make_state(3, seq=0, stamp=1.0))
    assert set(agents[1].latest_states(now=1.0, staleness_s=0.5)) == {2}
    assert agents[1].received == {"state": 1}
    assert {m.agent_id for m in heard.drain()} == {2, 3}  # a recorder hears everyone
    recorder.close()


def test_resubscribing_replaces_the_neighbour_set(agents):
    agents[1].subscribe_states([2])
    agents[2].publish_state(make_state(2, stamp=1.0))
    agents[1].subscribe_states([3])
    agents[2].publish_state(make_state(2, seq=1, stamp=1.1))
    agents[3].publish_state(make_state(3, stamp=1.1))
    assert set(agents[1].latest_states(now=1.1, staleness_s=1.0)) == {3}


def test_stale_states_are_left_out(agents):
    agents[1].subscribe_states([2, 3])
    agents[2].publish_state(make_state(2, stamp=10.0))
    agents[3].publish_state(make_state(3, stamp=8.0))
    assert set(agents[1].latest_states(now=10.2, staleness_s=0.5)) == {2}
    assert set(agents[1].latest_states(now=10.2, staleness_s=5.0)) == {2, 3}
    assert agents[1].latest_states(now=20.0, staleness_s=0.5) == {}
    with pytest.raises(ConfigError, match="staleness_s"):
        agents[1].latest_states(now=0.0, staleness_s=0.0)


def test_bad_samples_are_dropped_and_counted(bus, agents):
    me = agents[1]
    me.subscribe_states([2])
    key = me.keys.state(2)
    good = encode(make_state(2, seq=0))
    nan = good.decode().replace('"stamp":0.0', '"stamp":NaN').encode()
    bus.put(key, b"\x00garbage")
    bus.put(key, nan)
    bus.put(key, good + b" " * 5000)
    bus.put(key, encode(make_state(3)))  # spoofed: agent 3 on agent 2's key
    bus.put(key, json.dumps(wire(make_state(2)) | {"schema_version": 9}).encode())
    bus.put(key, json.dumps(wire(make_state(2)) | {"agent_id": 5}).encode())
    bus.put(
        key,
        json.dumps(
            {k: v for k, v in wire(make_state(2)).items() if k != "s"} | {"position": [1.0]}
        ).encode(),
    )
    bus.put(key, None)  # a delete
    assert me.latest_states(now=0.0, staleness_s=1.0) == {}
    agents[2].publish_state(make_state(2, seq=1))
    assert me.latest_states(now=0.02, staleness_s=1.0)[2].seq == 1
    assert me.dropped == {
        "not_json": 1,
        "non_finite": 1,
        "too_large": 1,
        "spoofed": 1,
        "schema_version": 1,
        "agent_id_mismatch": 1,
        "invalid": 1,
        "delete": 1,
    }
    assert me.received == {"state": 1}


def test_out_of_order_and_restart(monkeypatch, bus, agents):
    me = agents[1]
    me.subscribe_states([2])
    agents[2].declare_alive(2)
    agents[2].publish_state(make_state(2, seq=5, stamp=5.0))
    agents[2].publish_state(make_state(2, seq=3, stamp=3.0))  # late, older
    agents[2].publish_state(make_state(2, seq=5, stamp=5.0))  # duplicate
    agents[2].publish_state(make_state(2, seq=0, stamp=6.0))  # seq 0, newer stamp: no token
    assert me.latest_states(now=6.0, staleness_s=2.0)[2].seq == 5
    assert me.dropped == {"out_of_order": 3}
    # A restart re-declares the liveliness token: the held state is forgotten, seq 0 kept.
    agents[2].close()
    restarted = InMemoryTransport(bus)
    restarted.declare_alive(2)
    restarted.publish_state(make_state(2, seq=0, stamp=6.1))
    assert me.latest_states(now=6.1, staleness_s=1.0)[2].seq == 0
    # A restart the token did not show (hidden by the lease): believed once nothing was
    # kept from the sender for reset_after_s wall seconds.
    clock = iter([1000.0, 1000.5, 1010.0])
    monkeypatch.setattr(transport_module.time, "monotonic", lambda: next(clock))
    restarted.publish_state(make_state(2, seq=7, stamp=7.0))  # held at t=1000
    restarted.publish_state(make_state(2, seq=0, stamp=0.0))  # 0.5 s later: out of order
    restarted.publish_state(make_state(2, seq=1, stamp=0.1))  # 10 s later: a reset
    assert me.latest_states(now=0.1, staleness_s=1.0)[2].seq == 1
    restarted.close()


def test_forged_future_stamp_and_huge_seq_do_not_displace_the_real_sender(bus, agents):
    # The attack of the trust issue: a well-formed state of agent 2 (matching sender id),
    # seq 10**12, stamp +3600 s, at 2 Hz, against the real agent 2 at 50 Hz.
    me = agents[1]
    sim_now = [10.0]
    me.sim_clock = lambda: sim_now[0]
    me.subscribe_states([2])
    forger = InMemoryTransport(bus)
    for k in range(100):
        sim_now[0] = 10.0 + 0.02 * k
        agents[2].publish_state(make_state(2, seq=500 + k, stamp=sim_now[0]))
        if k % 25 == 0:
            forger.publish_state(make_state(2, seq=10**12, stamp=sim_now[0] + 3600.0,
                                            position=[-56.3, -67.9]))
            forger.publish_state(make_state(2, seq=10**12 + k, stamp=sim_now[0] + 0.5,
                                            position=[-56.3, -67.9]))
        held = me.latest_states(now=sim_now[0], staleness_s=1.0)[2]
        assert held.position == [1.5, -2.0] and held.seq == 500 + k
    assert me.dropped == {"future_stamp": 4, "seq_jump": 4}
    forger.close()


def test_sensor_readings(agents):
    plume = agents[3]
    agents[1].subscribe_sensor(1)
    assert agents[1].latest_sensor() is None
    plume.publish_sensor(make_reading(agent_id=2))
    plume.publish_sensor(make_reading(agent_id=1, seq=1))
    plume.publish_sensor(make_reading(agent_id=1, seq=0))  # out of order
    reading = agents[1].latest_sensor()
    assert reading is not None and reading.agent_id == 1 and reading.seq == 1
    assert agents[1].dropped == {"out_of_order": 1}


def test_liveliness(bus, agents):
    watcher = InMemoryTransport(bus)
    agents[2].declare_alive(2)
    agents[3].declare_alive(3)
    agents[1].declare_alive_role("plume")
    late = InMemoryTransport(bus)  # sees tokens declared before it (history)
    assert watcher.alive_members() == late.alive_members() == {2, 3}
    assert watcher.alive_roles() == {"plume"}
    agents[2].close()
    assert watcher.alive_members() == {3}
    with pytest.raises(ConfigError):
        agents[1].declare_alive_role("agent")
    watcher.close()
    late.close()


def test_callback_errors_are_counted_not_raised(agents):
    def explode(msg):
        raise RuntimeError("bug in a callback")

    agents[1].subscribe(agents[1].keys.command(), LauncherCommand, explode)
    agents[2].put(
        agents[2].keys.command(), LauncherCommand(sender=0, seq=0, stamp=0.0, command="start")
    )
    assert agents[1].dropped == {"callback_error": 1}


def test_queue_overflow_is_counted(agents):
    sub = agents[1].subscribe(agents[1].keys.command(), LauncherCommand, maxlen=2)
    for seq in range(3):
        agents[2].put(
            agents[2].keys.command(), LauncherCommand(sender=0, seq=seq, stamp=0.0, command="stop")
        )
    assert [m.seq for m in sub.drain()] == [1, 2]
    assert sub.drain() == []
    assert agents[1].dropped == {"queue_full": 1}
    sub.close()
    agents[2].put(
        agents[2].keys.command(), LauncherCommand(sender=0, seq=9, stamp=0.0, command="stop")
    )
    assert sub.drain() == []


def test_sample_queryable(agents):
    with pytest.raises(LinkError, match="no plume server answered"):
        agents[1].query_samples([[0.0, 0.0]])

    def handler(points):
        if any(abs(p[0]) > 100 for p in points):
            raise ValueError("outside the plume grid")
        return [0.5 * p[0] for p in points]

    agents[3].serve_samples(handler, clock=lambda: 12.5)
    assert agents[1].query_samples([[1.0, 0.0], [4.0, 2.0]]) == [0.5, 2.0]
    with pytest.raises(MessageError, match="outside the plume grid"):
        agents[1].query_samples([[1000.0, 0.0]])
    with pytest.raises(MessageError, match="points"):
        agents[1].query_samples([[1.0, 2.0, 3.0]])
    assert agents[3].dropped == {"handler_error": 1}


def test_closed_transport_refuses_work(bus):
    t = InMemoryTransport(bus)
    t.subscribe_states([2])
    with t:
        pass
    assert t.closed
    assert not bus.has_subscribers(t.keys.state(2))
    with pytest.raises(LinkError, match="closed"):
        t.publish_state(make_state())
    t.close()  # idempotent
