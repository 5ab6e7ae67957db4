"""Wire messages exchanged over the transport, and their codec (pure: msgspec only).

Every message is a frozen ``msgspec.Struct`` that forbids unknown fields, and the
class is the one declaration of its rules: the field types and their ``Meta``
constraints (ranges, lengths, finiteness) are checked by msgspec, in C, on each of
the three ways a message comes to be (decoding a payload, ``encode_state``, and
building one in Python, ``AgentState(**fields)``); what a constraint cannot say (an
agent publishes only its own state, some kinds come only from sender 0) is the
class's ``__post_init__``, which msgspec runs on the same three paths. Every message
carries a common header:

- ``schema_version``: ``1``, required on the wire; a receiver rejects any other
  version (building a message in Python fills it in).
- ``sender``: agent id (>= 1), or 0 for the plume server and the launcher.
- ``seq``: per-sender counter (>= 0), restarts at 0 when the sender restarts.
- ``stamp``: sim time of the content, seconds (see ``swarm.runtime.clock``).

Vectors (``Vec2``) are length-2 lists of finite floats: [north, east] in metres
(positions) or metres per second (velocities, wind), local NED. Every float is
finite (NaN and the infinities are refused), every int an int (``true`` is not 1).

``encode`` produces compact JSON (UTF-8 bytes), in the fields' declared order;
``encode_state`` produces the same JSON for an AgentState from its fields (an agent's
per-tick path). ``decode`` is the only way a received payload becomes a message: it
checks the size, the JSON, finiteness, the schema version, the fields, and the sender
against the id in the key; it raises ``MessageError`` whose text names the problem
and whose ``reason`` attribute is one of ``DROP_REASONS`` (transports count drops by
it). Building a message with a bad field raises the same ``MessageError``.
``json_schema`` gives a kind's JSON schema (the recording's channels).
"""

from __future__ import annotations

import json
import math
import re
import sys
from typing import Annotated, Any, ClassVar, Literal, TypeVar

import msgspec
from msgspec import Meta
from msgspec.structs import StructMeta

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

_MAX = sys.float_info.max
# NaN fails both bounds and an infinity one of them: the finiteness of every float is
# a constraint msgspec checks, not a Python loop over the fields.
Finite = Annotated[float, Meta(ge=-_MAX, le=_MAX)]
"""A finite float."""
NonNegative = Annotated[float, Meta(ge=0.0, le=_MAX)]
"""A finite float >= 0."""
Vec2 = Annotated[list[Finite], Meta(min_length=2, max_length=2)]
"""[north, east]: two finite floats."""


Covariance = Annotated[list[Finite], Meta(min_length=3, max_length=3)]
"""[nn, ne, ee] of a symmetric 2 x 2 covariance, m^2."""


def _check_covariance(cov: list[float]) -> None:
    """A covariance must be positive semi-definite (within rounding)."""
    nn, ne, ee = cov
    if nn < 0.0 or ee < 0.0 or ne * ne > nn * ee * (1.0 + 1e-9) + 1e-12:
        raise _Refused("invalid", f"estimate_covariance: {cov} is not a covariance "
                       "(needs nn >= 0, ee >= 0, ne^2 <= nn ee)")


class _Refused(Exception):  # noqa: N818 (internal: becomes a MessageError with its reason)
    """A __post_init__ check that failed; not a ValueError, so that msgspec passes it
    through unwrapped with its reason (the decoders turn it into MessageError)."""

    def __init__(self, reason: str, text: str) -> None:
        super().__init__(text)
        self.reason = reason


class _Checked(StructMeta):
    """The metaclass of the messages: ``Kind(**fields)`` is ``msgspec.convert(fields,
    Kind)``, so building a message in Python checks the same declaration as decoding
    one (a bare Struct's constructor checks no type and no constraint)."""

    def __call__(cls, **fields: Any) -> Any:  # noqa: N805 (a metaclass: the class)
        return _build(cls, fields)


class Message(msgspec.Struct, metaclass=_Checked, kw_only=True, frozen=True,
              forbid_unknown_fields=True):
    """Common header of every wire message."""

    kind: ClassVar[str] = "message"
    """Short name used in counters and logs."""
    max_bytes: ClassVar[int] = 4096
    """Largest accepted encoded size, bytes."""

    schema_version: Literal[1]
    sender: Annotated[int, Meta(ge=0, description="agent id >= 1, or 0 for plume server / "
                                "launcher")]
    seq: Annotated[int, Meta(ge=0, description="per-sender counter; resets when the sender "
                             "restarts")]
    stamp: Annotated[Finite, Meta(description="sim time, s")]


class _FromServer(Message, kw_only=True):
    """A message only the plume server or the launcher (sender 0) may send."""

    def __post_init__(self) -> None:
        if self.sender != 0:
            raise _Refused("invalid", f"sender: {type(self).__name__} comes from the plume "
                           f"server or launcher (sender 0), got {self.sender}")


def _zero2() -> list[float]:
    return [0.0, 0.0]


class AgentState(Message, kw_only=True):
    """What agent i publishes each control tick for its out-neighbours (and recorders)."""

    kind: ClassVar[str] = "state"

    agent_id: Annotated[int, Meta(ge=1, description="must equal sender")]
    position: Annotated[Vec2, Meta(description="m, [n, e]")]
    velocity: Annotated[Vec2, Meta(description="m/s, commanded velocity")]
    reference: Annotated[Vec2, Meta(description="m, tracking reference psi_i")]
    tracking_error: Annotated[Vec2, Meta(description="m, e_i = x_i - reference_i - offset_i")]
    jacobi_term: Annotated[Vec2, Meta(
        description="v_i, this agent's term of the distributed (Lambda H)^-1 solve",
    )] = msgspec.field(default_factory=_zero2)
    best_position: Annotated[Vec2 | None, Meta(description="m, personal best position x_l")] \
        = None
    best_value: Annotated[NonNegative, Meta(description="concentration at best_position")] \
        = 0.0
    neighbourhood_best_position: Annotated[Vec2 | None, Meta(
        description="m, x_g heard so far")] = None
    neighbourhood_best_value: NonNegative = 0.0
    last_detection_time: Annotated[Finite | None, Meta(
        description="sim s, latest detection known (own or heard)")] = None
    mode: Literal["idle", "surge", "cast", "search", "hold"] = "idle"
    concentration: Annotated[NonNegative, Meta(description="latest sensor reading")] = 0.0
    sampled_at: Annotated[Vec2 | None, Meta(
        description="m, where `concentration` was read (formations decided by one "
        "agent: swarm.policy.formation)")] = None
    detected: Annotated[bool, Meta(description="`concentration` was a detection")] = False
    eps: Annotated[Vec2, Meta(description="topological error")] = msgspec.field(
        default_factory=_zero2)
    s: Annotated[Vec2, Meta(description="sliding surface")] = msgspec.field(
        default_factory=_zero2)
    altitude: Annotated[NonNegative, Meta(description="m above the vehicle's home (0 on "
                                          "the ground)")] = 0.0
    estimate: Annotated[Vec2 | None, Meta(
        description="m, the source position this agent declares (swarm.policy.estimate)")] \
        = None
    estimate_covariance: Annotated[Covariance | None, Meta(
        description="m^2, [nn, ne, ee] of the declared estimate's posterior")] = None
    credible_radius: Annotated[NonNegative | None, Meta(
        description="m, radius about `estimate` holding 95 % of its posterior")] = None
    estimate_origin: Annotated[Annotated[int, Meta(ge=1)] | None, Meta(
        description="the agent whose own estimate `estimate` is")] = None
    estimate_stamp: Annotated[Finite | None, Meta(
        description="sim s, when the origin computed it")] = None

    def __post_init__(self) -> None:
        if self.agent_id != self.sender:
            raise _Refused("agent_id_mismatch", f"agent_id: {self.agent_id} does not match "
                           f"sender {self.sender} (an agent publishes only its own state)")
        estimate = (self.estimate, self.estimate_covariance, self.credible_radius,
                    self.estimate_origin, self.estimate_stamp)
        if any(v is None for v in estimate) and any(v is not None for v in estimate):
            raise _Refused("invalid", "estimate: estimate, estimate_covariance, "
                           "credible_radius, estimate_origin and estimate_stamp come together "
                           "or not at all")
        if self.estimate_covariance is not None:
            _check_covariance(self.estimate_covariance)


class SensorReading(_FromServer, kw_only=True):
    """What agent ``agent_id``'s sensors read at ``sampled_at`` (plume server -> one agent)."""

    kind: ClassVar[str] = "sensor"
    max_bytes: ClassVar[int] = 1024

    agent_id: Annotated[int, Meta(ge=1, description="the agent this reading is for")]
    concentration: Annotated[NonNegative, Meta(
        description="mass units / m^3, after sensor noise")]
    detected: Annotated[bool, Meta(description="concentration above the detection threshold")]
    wind: Annotated[Vec2, Meta(description="m/s, measured wind (anemometer)")]
    sampled_at: Annotated[Vec2, Meta(description="m, where the reading was taken")]


class PlumeTruth(_FromServer, kw_only=True):
    """Ground truth for evaluation and display: no agent may subscribe to it."""

    kind: ClassVar[str] = "truth"
    max_bytes: ClassVar[int] = 256 * 1024

    source: Annotated[Vec2, Meta(description="m, true source position")]
    filaments: Annotated[list[Vec2], Meta(max_length=MAX_FILAMENTS,
                                          description="m, filament centres")] = \
        msgspec.field(default_factory=list)
    wind: Annotated[Vec2, Meta(description="m/s, mean wind")]


class LauncherCommand(_FromServer, kw_only=True):
    """Start or stop a launch; ``start`` carries the shared clock. ``clock`` is the
    launcher's clock beacon, twice a second: its stamp is the launcher's sim time when
    put, so that every member can tell how far its own clock is off
    (``swarm.net.clock_skew``)."""

    kind: ClassVar[str] = "command"
    max_bytes: ClassVar[int] = 1024

    command: Literal["start", "stop", "clock"]
    epoch: Annotated[Finite | None, Meta(description="UNIX time, s, at sim t = 0")] = None
    time_scale: Annotated[Annotated[float, Meta(gt=0.0, le=_MAX)] | None, Meta(
        description="sim seconds per wall second")] = None


class SampleRequest(Message, kw_only=True):
    """Query payload on ``{swarm}/plume/sample``: where to evaluate the concentration."""

    kind: ClassVar[str] = "sample_request"
    max_bytes: ClassVar[int] = 64 * 1024

    points: Annotated[list[Vec2], Meta(min_length=1, max_length=MAX_SAMPLE_POINTS,
                                       description="m")]


class SampleReply(_FromServer, kw_only=True):
    """Reply to a ``SampleRequest``: one concentration per point, at plume time ``stamp``."""

    kind: ClassVar[str] = "sample_reply"
    max_bytes: ClassVar[int] = 64 * 1024

    concentrations: Annotated[list[NonNegative], Meta(max_length=MAX_SAMPLE_POINTS)]


_M = TypeVar("_M", bound=Message)


def _error(kind: type, reason: str, detail: str) -> MessageError:
    err = MessageError(f"{kind.__name__}: {detail}")
    err.reason = reason  # type: ignore[attr-defined]  # read back by drop_reason()
    return err


def drop_reason(err: MessageError) -> str:
    """The short reason (one of ``DROP_REASONS``) a decode error carries; "invalid" if none."""
    return getattr(err, "reason", "invalid")


# -- refusals in words ------------------------------------------------------------------

_AT = re.compile(r"^(?P<msg>.*?)(?: - at `\$(?P<path>[^`]*)`)?$", re.S)
_STEP = re.compile(r"\.([A-Za-z_]\w*)|\[(\d+)\]")
_WORDS = (  # msgspec's wording -> the project's (field first, then what was wrong)
    (re.compile(r"Object missing required field `(?P<f>.+)`"), "Field required"),
    (re.compile(r"Object contains unknown field `(?P<f>.+)`"), "Extra inputs are not permitted"),
    (re.compile(r"Expected `(?:float|int)` >= (?P<n>.+)"), "Input should be greater than or "
     "equal to {n}"),
    (re.compile(r"Expected `(?:float|int)` > (?P<n>.+)"), "Input should be greater than {n}"),
    (re.compile(r"Expected `(?:float|int)` <= (?P<n>.+)"), "Input should be less than or "
     "equal to {n}"),
    (re.compile(r"Expected `array` of length >= (?P<n>\d+)"), "List should have at least {n} "
     "items"),
    (re.compile(r"Expected `array` of length <= (?P<n>\d+)"), "List should have at most {n} "
     "items"),
    (re.compile(r"Expected `float(?: \| null)?`, got .*"), "Input should be a valid number"),
    (re.compile(r"Expected `int(?: \| null)?`, got .*"), "Input should be a valid integer"),
    (re.compile(r"Expected `bool`, got .*"), "Input should be a valid boolean"),
    (re.compile(r"Expected `array(?: \| null)?`, got .*"), "Input should be a valid list"),
)


def _number(text: str) -> str:
    try:
        return f"{float(text):g}"
    except ValueError:
        return text


def _refusal(err: msgspec.ValidationError, given: Any) -> tuple[str, str]:
    """(reason, "field.0: what was wrong (got value)") of msgspec's refusal of ``given``
    (the fields as parsed or passed)."""
    match = _AT.match(str(err))
    assert match is not None  # the pattern matches any text
    text, path = match["msg"], match["path"] or ""
    steps: list[str | int] = [name or int(index) for name, index in _STEP.findall(path)]
    for pattern, words in _WORDS:
        found = pattern.fullmatch(text)
        if found is None:
            continue
        named = found.groupdict()
        if "f" in named:
            steps.append(named["f"])
        text = words.format(n=_number(named.get("n", "")))
        break
    value, known = given, True
    for step in steps:
        try:
            value = value[step]
        except (KeyError, IndexError, TypeError):
            known = False
            break
    loc = ".".join(str(s) for s in steps)
    if known and isinstance(value, float) and not math.isfinite(value):
        return "non_finite", f"{loc}: Input should be a finite number (got {value!r})"
    shown = f" (got {value!r})" if known and steps and not isinstance(value, dict) else ""
    if text == "Field required":
        shown = ""
    return "invalid", f"{loc}: {text}{shown}" if loc else text


def _plain(value: Any) -> Any:
    # numpy arrays and scalars, and tuples, from Python callers; the wire is JSON lists.
    if hasattr(value, "tolist"):
        return value.tolist()
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    return value


def _build(kind: type[_M], fields: dict[str, Any]) -> _M:
    """``fields`` (without the schema_version) checked into a ``kind``, or MessageError
    naming the first bad field."""
    fields = {"schema_version": SCHEMA_VERSION, **fields}  # a given one is checked too
    try:
        return msgspec.convert(fields, kind)
    except msgspec.ValidationError:
        pass
    except _Refused as err:
        raise _error(kind, err.reason, str(err)) from None
    plain = {name: _plain(value) for name, value in fields.items()}
    try:  # numpy values, tried only once plain Python values failed: the tick passes those
        return msgspec.convert(plain, kind)
    except msgspec.ValidationError as err:
        raise _error(kind, *_refusal(err, plain)) from None
    except _Refused as err:
        raise _error(kind, err.reason, str(err)) from None


# -- encoding ----------------------------------------------------------------------------

_ENCODER = msgspec.json.Encoder()


def encode(msg: Message) -> bytes:
    """Compact JSON bytes of ``msg``; MessageError if larger than its kind's ``max_bytes``."""
    data = _ENCODER.encode(msg)
    if len(data) > type(msg).max_bytes:
        raise _error(
            type(msg),
            "too_large",
            f"encoded size {len(data)} bytes exceeds max {type(msg).max_bytes}",
        )
    return data


def encode_state(
    *, sender: int, seq: int, stamp: float, agent_id: int, position: Any, velocity: Any,
    reference: Any, tracking_error: Any, jacobi_term: Any = (0.0, 0.0),
    best_position: Any = None, best_value: float = 0.0,
    neighbourhood_best_position: Any = None, neighbourhood_best_value: float = 0.0,
    last_detection_time: float | None = None, mode: str = "idle",
    concentration: float = 0.0, sampled_at: Any = None, detected: bool = False,
    eps: Any = (0.0, 0.0), s: Any = (0.0, 0.0), altitude: float = 0.0,
    estimate: Any = None, estimate_covariance: Any = None, credible_radius: float | None = None,
    estimate_origin: int | None = None, estimate_stamp: float | None = None,
) -> bytes:
    """The wire bytes of ``AgentState(**fields)``: ``encode(AgentState(**fields))``.

    An agent publishes a state every control tick. The vectors may be lists or tuples
    of two numbers (or numpy arrays); a refused field raises MessageError naming it,
    never a payload a receiver would drop. (The keywords are AgentState's fields in
    its order, a test holds them to it.)
    """
    fields = {
        "schema_version": SCHEMA_VERSION, "sender": sender, "seq": seq, "stamp": stamp,
        "agent_id": agent_id,
        "position": position, "velocity": velocity, "reference": reference,
        "tracking_error": tracking_error, "jacobi_term": jacobi_term,
        "best_position": best_position, "best_value": best_value,
        "neighbourhood_best_position": neighbourhood_best_position,
        "neighbourhood_best_value": neighbourhood_best_value,
        "last_detection_time": last_detection_time, "mode": mode,
        "concentration": concentration, "sampled_at": sampled_at, "detected": detected,
        "eps": eps, "s": s, "altitude": altitude,
        "estimate": estimate, "estimate_covariance": estimate_covariance,
        "credible_radius": credible_radius, "estimate_origin": estimate_origin,
        "estimate_stamp": estimate_stamp,
    }
    try:
        msg = msgspec.convert(fields, AgentState)
    except (msgspec.ValidationError, _Refused):
        msg = _build(AgentState, fields)  # numpy values, or a refusal said in words
    return encode(msg)


# -- decoding ----------------------------------------------------------------------------


class _Decoders(dict):
    """One msgspec decoder per kind, made on first use."""

    def __missing__(self, kind: type[Message]) -> msgspec.json.Decoder:
        decoder = self[kind] = msgspec.json.Decoder(kind)
        return decoder


_DECODERS: dict[type[Message], msgspec.json.Decoder] = _Decoders()
_NOT_VALID = (msgspec.ValidationError, msgspec.DecodeError, _Refused)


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

    A valid payload is parsed and checked by msgspec in one pass; anything it refuses
    goes to ``_decode_checked``, which says why (a test compares the two on mutated
    payloads: msgspec never accepts what the checks refuse).
    """
    limit = kind.max_bytes if max_bytes is None else max_bytes
    if len(payload) > limit:
        raise _error(kind, "too_large", f"payload of {len(payload)} bytes exceeds max {limit}")
    try:
        msg = _DECODERS[kind].decode(payload)
    except _NOT_VALID:
        pass
    else:  # a valid message: only the key's checks are left (in _decode_checked's order)
        if key_sender is not None and msg.sender != key_sender:
            raise _error(kind, "spoofed",
                         f"sender: {msg.sender} does not match id {key_sender} in the key")
        agent_id = getattr(msg, "agent_id", key_agent_id)
        if key_agent_id is not None and agent_id != key_agent_id:
            raise _error(kind, "agent_id_mismatch",
                         f"agent_id: {agent_id} does not match id {key_agent_id} in the key")
        return msg
    return _decode_checked(kind, payload, key_sender, key_agent_id)


def _reject_constant(token: str) -> float:
    raise ValueError(f"non-finite number {token}")


def _finite_float(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):  # e.g. 1e999 parses to inf
        raise ValueError(f"non-finite number {text}")
    return value


def _decode_checked(kind: type[_M], payload: bytes, key_sender: int | None,
                    key_agent_id: int | None) -> _M:
    """Every check in turn, raising MessageError with the first that fails: the JSON,
    the version, the sender and agent id against the key, then the kind's declaration."""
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
    agent_id = obj.get("agent_id")
    if (key_agent_id is not None and "agent_id" in kind.__struct_fields__
            and isinstance(agent_id, int) and agent_id != key_agent_id):
        raise _error(
            kind,
            "agent_id_mismatch",
            f"agent_id: {agent_id} does not match id {key_agent_id} in the key",
        )
    try:
        return msgspec.convert(obj, kind)  # strict: no "1.5" strings for floats, no true for ints
    except msgspec.ValidationError as err:
        reason, detail = _refusal(err, obj)
        raise _error(kind, reason, f"fails validation: {detail}") from None
    except _Refused as err:
        raise _error(kind, err.reason, str(err)) from None


# -- JSON schema -------------------------------------------------------------------------


def _tidy(node: Any) -> Any:
    """The schema without the finiteness bounds (JSON numbers are finite by definition),
    with the type of an enum said (as the viewers read it)."""
    if isinstance(node, list):
        return [_tidy(n) for n in node]
    if not isinstance(node, dict):
        return node
    out = {k: _tidy(v) for k, v in node.items()
           if not (k in ("minimum", "maximum") and abs(v) == _MAX)}
    if "enum" in out and "type" not in out:
        kinds = {type(v) for v in out["enum"]}
        if kinds == {int}:
            out["type"] = "integer"
        elif kinds == {str}:
            out["type"] = "string"
    return out


def json_schema(kind: type[Message], title: str | None = None) -> dict[str, Any]:
    """The JSON schema of ``kind`` (an object schema, title ``title`` or the class name,
    its docstring as description): what the recording's channels declare."""
    schema = msgspec.json.schema(kind)
    body = _tidy(schema["$defs"][schema["$ref"].rsplit("/", 1)[-1]])
    if title is not None:
        body["title"] = title
    for name, prop in body["properties"].items():  # a viewer's label for each field
        prop.setdefault("title", name.replace("_", " ").title())
    return body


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
    "Finite",
    "LauncherCommand",
    "Message",
    "NonNegative",
    "PlumeTruth",
    "SampleReply",
    "SampleRequest",
    "SensorReading",
    "Vec2",
    "decode",
    "drop_reason",
    "encode",
    "encode_state",
    "json_schema",
]
