"""Wire messages exchanged over the transport, and their codec (pure: pydantic only).

Every message is a frozen pydantic model that forbids unknown fields and
non-finite floats, and carries a common header:

- ``schema_version``: ``1``; a receiver rejects any other version.
- ``sender``: agent id (>= 1), or 0 for the plume server and the launcher.
- ``seq``: per-sender counter (>= 0), restarts at 0 when the sender restarts.
- ``stamp``: sim time of the content, seconds (see ``swarm.runtime.clock``).

Vectors (``Vec2``) are length-2 lists of finite floats: [north, east] in metres
(positions) or metres per second (velocities, wind), local NED.

``encode`` produces compact JSON (UTF-8 bytes); ``encode_state`` produces the same
JSON for an AgentState from its fields, with the model's checks but without building
it (an agent's per-tick path). ``decode`` is the only way a
received payload becomes a message: it checks the size, the JSON, finiteness,
the schema version, the fields, and the sender against the id in the key; it
raises ``MessageError`` whose text names the problem and whose ``reason``
attribute is one of ``DROP_REASONS`` (transports count drops by it).
"""

from __future__ import annotations

import json
import math
import re
import types
import typing
from typing import Annotated, Any, ClassVar, Literal, TypeVar

import pydantic_core
from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    ValidationError,
    model_validator,
)

from swarm.core.errors import MessageError

SCHEMA_VERSION = 1
MAX_FILAMENTS = 2000
"""Cap on the filaments a ``PlumeTruth`` carries (the plume server subsamples beyond it)."""
MAX_SAMPLE_POINTS = 1000
"""Cap on the points of one ``SampleRequest``."""

DROP_REASONS = (
    "too_large",  # payload exceeds the kind's max_bytes
    "not_json",  # not UTF-8 JSON, or not a JSON object
    "non_finite",  # NaN / Infinity / overflowing number anywhere in the payload
    "schema_version",  # missing or unsupported schema_version
    "invalid",  # a field is missing, unknown, of the wrong type or out of range
    "spoofed",  # sender differs from the id in the key it arrived on
    "agent_id_mismatch",  # agent_id differs from the sender (states) or the key (sensor)
)
"""Values of ``MessageError.reason`` set by ``decode``."""


def _as_list(value: Any) -> Any:
    # Accept numpy arrays and tuples from Python callers; the wire is JSON lists.
    if hasattr(value, "tolist"):
        return value.tolist()
    if isinstance(value, tuple):
        return list(value)
    return value


Vec2 = Annotated[list[float], BeforeValidator(_as_list), Field(min_length=2, max_length=2)]
"""[north, east]: two finite floats."""


class Message(BaseModel):
    """Common header of every wire message."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    kind: ClassVar[str] = "message"
    """Short name used in counters and logs."""
    max_bytes: ClassVar[int] = 4096
    """Largest accepted encoded size, bytes."""

    schema_version: Literal[1] = SCHEMA_VERSION
    sender: int = Field(ge=0, description="agent id >= 1, or 0 for plume server / launcher")
    seq: int = Field(ge=0, description="per-sender counter; resets when the sender restarts")
    stamp: float = Field(description="sim time, s")


class _FromServer(Message):
    """A message only the plume server or the launcher (sender 0) may send."""

    @model_validator(mode="after")
    def _sender_is_server(self) -> _FromServer:
        if self.sender != 0:
            raise ValueError(
                f"sender: {type(self).__name__} comes from the plume server or launcher "
                f"(sender 0), got {self.sender}"
            )
        return self


class AgentState(Message):
    """What agent i publishes each control tick for its out-neighbours (and recorders)."""

    kind: ClassVar[str] = "state"

    agent_id: int = Field(ge=1, description="must equal sender")
    position: Vec2 = Field(description="m, [n, e]")
    velocity: Vec2 = Field(description="m/s, commanded velocity")
    reference: Vec2 = Field(description="m, tracking reference psi_i")
    tracking_error: Vec2 = Field(description="m, e_i = x_i - reference_i - offset_i")
    jacobi_term: Vec2 = Field(
        default_factory=lambda: [0.0, 0.0],
        description="v_i, this agent's term of the distributed (Lambda H)^-1 solve",
    )
    best_position: Vec2 | None = Field(None, description="m, personal best position x_l")
    best_value: float = Field(0.0, ge=0.0, description="concentration at best_position")
    neighbourhood_best_position: Vec2 | None = Field(None, description="m, x_g heard so far")
    neighbourhood_best_value: float = Field(0.0, ge=0.0)
    last_detection_time: float | None = Field(
        None, description="sim s, latest detection known (own or heard)"
    )
    mode: Literal["idle", "surge", "cast", "search", "hold"] = "idle"
    concentration: float = Field(0.0, ge=0.0, description="latest sensor reading")
    sampled_at: Vec2 | None = Field(
        None, description="m, where `concentration` was read (formations decided by one "
        "agent: swarm.policy.formation)")
    detected: bool = Field(False, description="`concentration` was a detection")
    eps: Vec2 = Field(default_factory=lambda: [0.0, 0.0], description="topological error")
    s: Vec2 = Field(default_factory=lambda: [0.0, 0.0], description="sliding surface")
    altitude: float = Field(0.0, ge=0.0, description="m above the vehicle's home (0 on "
                            "the ground)")

    @model_validator(mode="after")
    def _agent_is_sender(self) -> AgentState:
        if self.agent_id != self.sender:
            raise ValueError(
                f"agent_id: {self.agent_id} does not match sender {self.sender} "
                "(an agent publishes only its own state)"
            )
        return self


class SensorReading(_FromServer):
    """What agent ``agent_id``'s sensors read at ``sampled_at`` (plume server -> one agent)."""

    kind: ClassVar[str] = "sensor"
    max_bytes: ClassVar[int] = 1024

    agent_id: int = Field(ge=1, description="the agent this reading is for")
    concentration: float = Field(ge=0.0, description="mass units / m^3, after sensor noise")
    detected: bool = Field(description="concentration above the detection threshold")
    wind: Vec2 = Field(description="m/s, measured wind (anemometer)")
    sampled_at: Vec2 = Field(description="m, where the reading was taken")


class PlumeTruth(_FromServer):
    """Ground truth for evaluation and display: no agent may subscribe to it."""

    kind: ClassVar[str] = "truth"
    max_bytes: ClassVar[int] = 256 * 1024

    source: Vec2 = Field(description="m, true source position")
    filaments: list[Vec2] = Field(
        default_factory=list, max_length=MAX_FILAMENTS, description="m, filament centres"
    )
    wind: Vec2 = Field(description="m/s, mean wind")


class LauncherCommand(_FromServer):
    """Start or stop a launch; ``start`` carries the shared clock."""

    kind: ClassVar[str] = "command"
    max_bytes: ClassVar[int] = 1024

    command: Literal["start", "stop"]
    epoch: float | None = Field(None, description="UNIX time, s, at sim t = 0")
    time_scale: float | None = Field(None, gt=0.0, description="sim seconds per wall second")


class SampleRequest(Message):
    """Query payload on ``{swarm}/plume/sample``: where to evaluate the concentration."""

    kind: ClassVar[str] = "sample_request"
    max_bytes: ClassVar[int] = 64 * 1024

    points: list[Vec2] = Field(min_length=1, max_length=MAX_SAMPLE_POINTS, description="m")


class SampleReply(_FromServer):
    """Reply to a ``SampleRequest``: one concentration per point, at plume time ``stamp``."""

    kind: ClassVar[str] = "sample_reply"
    max_bytes: ClassVar[int] = 64 * 1024

    concentrations: list[Annotated[float, Field(ge=0.0)]] = Field(max_length=MAX_SAMPLE_POINTS)


_M = TypeVar("_M", bound=Message)


def _error(kind: type[Message], reason: str, detail: str) -> MessageError:
    err = MessageError(f"{kind.__name__}: {detail}")
    err.reason = reason  # type: ignore[attr-defined]  # read back by drop_reason()
    return err


def drop_reason(err: MessageError) -> str:
    """The short reason (one of ``DROP_REASONS``) a decode error carries; "invalid" if none."""
    return getattr(err, "reason", "invalid")


def _reject_constant(token: str) -> float:
    raise ValueError(f"non-finite number {token}")


def _finite_float(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):  # e.g. 1e999 parses to inf
        raise ValueError(f"non-finite number {text}")
    return value


def _describe(err: ValidationError) -> str:
    parts = []
    for e in err.errors():
        msg = e["msg"].removeprefix("Value error, ")
        if not e["loc"]:  # a model-level check: its message starts with the field name
            parts.append(msg)
            continue
        loc = ".".join(str(p) for p in e["loc"])
        got = e.get("input")
        shown = "" if isinstance(got, dict) or e["type"] == "missing" else f" (got {got!r})"
        parts.append(f"{loc}: {msg}{shown}")
    return "; ".join(parts)


def encode(msg: Message) -> bytes:
    """Compact JSON bytes of ``msg``; MessageError if larger than its kind's ``max_bytes``."""
    data = msg.model_dump_json().encode()
    if len(data) > type(msg).max_bytes:
        raise _error(
            type(msg),
            "too_large",
            f"encoded size {len(data)} bytes exceeds max {type(msg).max_bytes}",
        )
    return data





def _state_float(name: str, value: Any, minimum: float | None = None) -> float:
    """A finite float (int allowed, bool not) for encode_state, or MessageError naming it."""
    if type(value) not in (float, int) and not isinstance(value, float):
        raise _error(AgentState, "invalid", f"{name}: expected a number, got {value!r}")
    number = float(value)
    if not math.isfinite(number):
        raise _error(AgentState, "non_finite", f"{name}: {value!r} is not finite")
    if minimum is not None and number < minimum:
        raise _error(AgentState, "invalid", f"{name}: {value!r} is below {minimum:g}")
    return number


def _state_vec(name: str, value: Any) -> list[float]:
    items = _as_list(value)
    if not isinstance(items, list) or len(items) != 2:
        raise _error(AgentState, "invalid", f"{name}: expected [north, east], got {value!r}")
    return [_state_float(name, items[0]), _state_float(name, items[1])]


def _state_id(name: str, value: Any, minimum: int) -> int:
    if type(value) is not int or value < minimum:
        raise _error(AgentState, "invalid", f"{name}: expected an integer >= {minimum}, "
                     f"got {value!r}")
    return value


def _is_vec2(annotation: Any) -> bool:
    return annotation == list[float] or (
        typing.get_origin(annotation) is typing.Annotated
        and typing.get_args(annotation)[0] == list[float])


def _state_rules() -> tuple[tuple[str, ...], tuple[str, ...], tuple[str, ...], tuple[str, ...]]:
    """encode_state's checks read from the AgentState model itself, its one declaration:
    (the [north, east] fields, the optional ones, the floats >= 0, the modes)."""
    fields = AgentState.model_fields
    pairs = tuple(n for n, f in fields.items() if _is_vec2(f.annotation))
    optional = tuple(n for n, f in fields.items() if typing.get_origin(f.annotation) in
                     (typing.Union, types.UnionType)
                     and any(_is_vec2(a) for a in typing.get_args(f.annotation)))
    non_negative = tuple(n for n, f in fields.items() if f.annotation is float and any(
        getattr(m, "ge", None) == 0.0 for m in f.metadata))
    modes = typing.get_args(fields["mode"].annotation)
    return pairs, optional, non_negative, modes


_STATE_PAIRS, _STATE_OPTIONAL_PAIRS, _STATE_NON_NEGATIVE, _STATE_MODES = _state_rules()


def encode_state(
    *, sender: int, seq: int, stamp: float, agent_id: int, position: Any, velocity: Any,
    reference: Any, tracking_error: Any, jacobi_term: Any = (0.0, 0.0),
    best_position: Any = None, best_value: float = 0.0,
    neighbourhood_best_position: Any = None, neighbourhood_best_value: float = 0.0,
    last_detection_time: float | None = None, mode: str = "idle",
    concentration: float = 0.0, sampled_at: Any = None, detected: bool = False,
    eps: Any = (0.0, 0.0), s: Any = (0.0, 0.0), altitude: float = 0.0,
) -> bytes:
    """The wire bytes of ``AgentState(**fields)`` without building the model.

    An agent publishes a state every control tick; building the pydantic model to
    serialise it once cost most of that (its per-field validators). The checks are the
    model's: finite numbers, ids and seq in range, agent_id == sender, the vectors of
    length 2, the non-negative values, a known mode; a failed one raises MessageError
    naming the field, never a payload a receiver would drop. The bytes are JSON with
    the model's field order; a test asserts that ``decode`` of them equals the model
    built from the same fields, and that both refuse the same inputs.

    The JSON is pydantic-core's writer, as the model's own (``encode``): a fifth of the
    json module's time.
    """
    fields = {  # the model's field order, which is the wire's
        "schema_version": SCHEMA_VERSION, "sender": sender, "seq": seq, "stamp": stamp,
        "agent_id": agent_id, "position": position, "velocity": velocity,
        "reference": reference, "tracking_error": tracking_error,
        "jacobi_term": jacobi_term, "best_position": best_position,
        "best_value": best_value, "neighbourhood_best_position": neighbourhood_best_position,
        "neighbourhood_best_value": neighbourhood_best_value,
        "last_detection_time": last_detection_time, "mode": mode,
        "concentration": concentration, "sampled_at": sampled_at, "detected": detected,
        "eps": eps, "s": s, "altitude": altitude,
    }
    if type(detected) is not bool:
        raise _error(AgentState, "invalid", f"detected: expected a bool, got {detected!r}")
    if mode not in _STATE_MODES:
        raise _error(AgentState, "invalid", f"mode: expected one of {_STATE_MODES}, "
                     f"got {mode!r}")
    if _state_id("agent_id", agent_id, 1) != _state_id("sender", sender, 0):
        raise _error(AgentState, "agent_id_mismatch",
                     f"agent_id: {agent_id} does not match sender {sender}")
    # Checked values replace the given ones in place: the keys keep the wire's order.
    fields["seq"] = _state_id("seq", seq, 0)
    fields["stamp"] = _state_float("stamp", stamp)
    for name in _STATE_PAIRS:
        fields[name] = _state_vec(name, fields[name])
    for name in _STATE_OPTIONAL_PAIRS:
        if fields[name] is not None:
            fields[name] = _state_vec(name, fields[name])
    for name in _STATE_NON_NEGATIVE:
        fields[name] = _state_float(name, fields[name], 0.0)
    if last_detection_time is not None:
        fields["last_detection_time"] = _state_float("last_detection_time",
                                                     last_detection_time)
    data = pydantic_core.to_json(fields)  # every number is checked finite above
    if len(data) > AgentState.max_bytes:
        raise _error(AgentState, "too_large", f"encoded size {len(data)} bytes exceeds max "
                     f"{AgentState.max_bytes}")
    return data


def decode(
    kind: type[_M],
    payload: bytes,
    key_sender: int | None = None,
    max_bytes: int | None = None,
    *,
    key_agent_id: int | None = None,
) -> _M:
    """Validate a received payload into a ``kind`` message, or raise MessageError.

    key_sender: the sender id the key implies (``{swarm}/agent/{id}/state`` -> id;
        plume and launcher keys -> 0); None skips the spoofing check.
    max_bytes: size limit, bytes; None uses ``kind.max_bytes``.
    key_agent_id: for messages addressed to one agent (``{swarm}/agent/{id}/sensor``),
        the id in the key, checked against ``agent_id``.
    """
    limit = kind.max_bytes if max_bytes is None else max_bytes
    if len(payload) > limit:
        raise _error(kind, "too_large", f"payload of {len(payload)} bytes exceeds max {limit}")
    msg = _decode_valid(kind, payload, key_sender, key_agent_id)
    if msg is not None:
        return msg
    return _decode_checked(kind, payload, key_sender, key_agent_id)


_SCHEMA_ONE = re.compile(rb'"schema_version"[ \t\n\r]*:[ \t\n\r]*1[ \t\n\r]*[,}]')


def _decode_valid(kind: type[_M], payload: bytes, key_sender: int | None,
                  key_agent_id: int | None) -> _M | None:
    """The fast path for a payload that passes every check, else None.

    pydantic-core parses and validates the JSON in one pass (about 2.5x faster than
    json.loads then model_validate, most of the receive cost of an agent, the plume
    server and the launcher). It accepts no payload `_decode_checked` would refuse
    (a test compares the two on mutated payloads); anything it refuses goes to
    `_decode_checked`, which says why.
    """
    # pydantic's Literal[1] also takes true and 1.0 from JSON, which the checks refuse:
    # the version must be the one key of that name, the plain integer 1 (an escaped
    # key could hide a second one).
    if (b"\\u" in payload or payload.count(b'"schema_version"') != 1
            or not _SCHEMA_ONE.search(payload)):
        return None
    try:
        msg = kind.model_validate_json(payload, strict=True)
    except (ValidationError, ValueError):
        return None
    if "schema_version" not in msg.model_fields_set:  # the default is not on the wire
        return None
    if key_sender is not None and msg.sender != key_sender:
        return None
    agent_id = getattr(msg, "agent_id", None)
    if agent_id is not None and key_agent_id is not None and agent_id != key_agent_id:
        return None
    return msg


def _decode_checked(kind: type[_M], payload: bytes, key_sender: int | None,
                    key_agent_id: int | None) -> _M:
    """Every check in turn, raising MessageError with the first that fails."""
    try:
        obj = json.loads(payload, parse_constant=_reject_constant, parse_float=_finite_float)
    except UnicodeDecodeError as err:
        raise _error(kind, "not_json", f"payload is not UTF-8 JSON ({err.reason})") from None
    except ValueError as err:  # JSONDecodeError is a ValueError, so is _reject_constant's
        if str(err).startswith("non-finite"):
            raise _error(kind, "non_finite", f"{err} in payload") from None
        raise _error(kind, "not_json", f"payload is not JSON ({err})") from None
    if not isinstance(obj, dict):
        raise _error(kind, "not_json", f"payload is a JSON {type(obj).__name__}, not an object")
    if "schema_version" not in obj:
        raise _error(kind, "schema_version", "schema_version: missing")
    if type(obj["schema_version"]) is not int or obj["schema_version"] != SCHEMA_VERSION:
        raise _error(
            kind,
            "schema_version",
            f"schema_version: expected {SCHEMA_VERSION}, got {obj['schema_version']!r}",
        )
    sender = obj.get("sender")
    if key_sender is not None and isinstance(sender, int) and sender != key_sender:
        raise _error(kind, "spoofed", f"sender: {sender} does not match id {key_sender} in the key")
    if "agent_id" in kind.model_fields and isinstance(obj.get("agent_id"), int):
        agent_id = obj["agent_id"]
        if key_agent_id is not None and agent_id != key_agent_id:
            raise _error(
                kind,
                "agent_id_mismatch",
                f"agent_id: {agent_id} does not match id {key_agent_id} in the key",
            )
        if kind is AgentState and isinstance(sender, int) and agent_id != sender:
            raise _error(
                kind,
                "agent_id_mismatch",
                f"agent_id: {agent_id} does not match sender {sender}",
            )
    try:
        # Strict on the wire: no "1.5" strings for floats, no true for ints.
        return kind.model_validate(obj, strict=True)
    except ValidationError as err:
        raise _error(kind, "invalid", f"fails validation: {_describe(err)}") from None


MESSAGE_KINDS: dict[str, type[Message]] = {
    k.kind: k
    for k in (AgentState, SensorReading, PlumeTruth, LauncherCommand, SampleRequest, SampleReply)
}
"""Message classes by their ``kind`` name."""

__all__ = [
    "DROP_REASONS",
    "MAX_FILAMENTS",
    "MAX_SAMPLE_POINTS",
    "MESSAGE_KINDS",
    "SCHEMA_VERSION",
    "AgentState",
    "LauncherCommand",
    "Message",
    "PlumeTruth",
    "SampleReply",
    "SampleRequest",
    "SensorReading",
    "Vec2",
    "decode",
    "drop_reason",
    "encode",
    "encode_state",
]
