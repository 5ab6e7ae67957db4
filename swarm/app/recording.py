"""The swarm's recording: every message kind as an MCAP channel, and Foxglove views of them.

A launch (and ``swarm view --record``) writes ``run.mcap`` with the standard
``mcap`` library; ``swarm launch --foxglove`` and ``swarm view`` serve the same
channels live over the Foxglove WebSocket protocol (``foxglove-sdk``). Both are
sinks of one ``SwarmRecorder``, so the live view and the file carry the same
messages.

Channels, JSON encoding, schema encoding ``jsonschema`` (topic: schema, what):

- ``/swarm/state``: ``swarm.AgentState``, every agent's published state (its
  telemetry position and its commanded velocity, i.e. its setpoint, as it
  reports them);
- ``/swarm/sensor``: ``swarm.SensorReading``, what the plume server sends each agent;
- ``/swarm/truth``: ``swarm.PlumeTruth``, the true source, filaments and mean wind;
- ``/swarm/command``: ``swarm.LauncherCommand``, launcher commands;
- ``/launcher/events``: ``swarm.LauncherEvent``, start (with the scenario) and end
  (with the run's summary fields);
- ``/launcher/deaths``: ``swarm.ProcessDeath``, a member that exited early, and when;
- ``/foxglove/agents``: ``foxglove.PosesInFrame``, agent positions, 10 Hz;
- ``/foxglove/references``: ``foxglove.PosesInFrame``, where each agent is told
  to be (reference + offset);
- ``/foxglove/plume``: ``foxglove.PointCloud``, the plume's filaments;
- ``/foxglove/graph``: ``foxglove.SceneUpdate``, the graph's edges as lines
  between the agents, and the source as a red sphere (entity ``graph``); the
  swarm's declared source estimate (the least credible radius among the agents'
  latest states, swarm.policy.estimate.swarm_estimate) as an amber sphere and its
  ESTIMATE_CREDIBLE ellipse as a closed line (entity ``estimate``, deleted while
  no agent declares one).

The swarm's JSON schemas are the messages' own (``swarm.net.messages.json_schema``;
the launcher's events: the pydantic models' ``model_json_schema``).
Times: log time is the receipt (UNIX ns), publish time the message's sim stamp
(ns, clamped at 0). Foxglove frame ``world``: x = north, y = -east (so a top
view has east to the right), z up; positions in metres.

``read_recording`` reads a file back into what the run directory is made from
(``swarm replay``): the recording is the source of truth of a launch.
"""

from __future__ import annotations

import base64
import json
import struct
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Protocol

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from swarm.core.errors import ConfigError
from swarm.net.clock_skew import ClockSkew
from swarm.net.messages import (
    AgentState,
    LauncherCommand,
    Message,
    PlumeTruth,
    SensorReading,
    decode,
    encode,
    json_schema,
)
from swarm.policy.estimate import Declared, ellipse_axes, swarm_estimate

TOPIC_STATE = "/swarm/state"
TOPIC_SENSOR = "/swarm/sensor"
TOPIC_TRUTH = "/swarm/truth"
TOPIC_COMMAND = "/swarm/command"
TOPIC_EVENTS = "/launcher/events"
TOPIC_DEATHS = "/launcher/deaths"
TOPIC_AGENTS = "/foxglove/agents"
TOPIC_REFERENCES = "/foxglove/references"
TOPIC_PLUME = "/foxglove/plume"
TOPIC_GRAPH = "/foxglove/graph"
FRAME = "world"
POSE_PERIOD_S = 0.1  # wall s between Foxglove pose / graph messages (10 Hz)


class LauncherEvent(BaseModel):
    """A launcher event: ``start`` (detail: scenario TOML, epoch, time scale) or ``end``
    (detail: the summary fields a replay cannot compute from the messages)."""

    model_config = ConfigDict(extra="forbid")
    event: Literal["start", "end"]
    wall_time: float = Field(description="UNIX s")
    sim_time: float = Field(description="s")
    detail: dict[str, Any] = Field(default_factory=dict)


class ProcessDeath(BaseModel):
    """A member process that exited early (the launcher's summary ``deaths`` entry)."""

    model_config = ConfigDict(extra="allow")
    process: str
    at_s: float = Field(description="sim s")
    exit_code: int | None = None


# -- Foxglove schemas (the fields we write; the app knows the types by name) -------------

_TIME = {"type": "object", "properties": {"sec": {"type": "integer"},
                                          "nsec": {"type": "integer"}}}
_VEC3 = {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}}
_QUAT = {"type": "object", "properties": {k: {"type": "number"} for k in "xyzw"}}
_POSE = {"type": "object", "properties": {"position": _VEC3, "orientation": _QUAT}}
_COLOR = {"type": "object", "properties": {k: {"type": "number"} for k in "rgba"}}
FOXGLOVE_SCHEMAS: dict[str, dict] = {
    "foxglove.PosesInFrame": {
        "title": "foxglove.PosesInFrame", "type": "object",
        "properties": {"timestamp": _TIME, "frame_id": {"type": "string"},
                       "poses": {"type": "array", "items": _POSE}}},
    "foxglove.PointCloud": {
        "title": "foxglove.PointCloud", "type": "object",
        "properties": {
            "timestamp": _TIME, "frame_id": {"type": "string"}, "pose": _POSE,
            "point_stride": {"type": "integer"},
            "fields": {"type": "array", "items": {"type": "object", "properties": {
                "name": {"type": "string"}, "offset": {"type": "integer"},
                "type": {"type": "integer"}}}},
            "data": {"type": "string", "contentEncoding": "base64"}}},
    "foxglove.SceneUpdate": {
        "title": "foxglove.SceneUpdate", "type": "object",
        "properties": {"deletions": {"type": "array"}, "entities": {"type": "array", "items": {
            "type": "object", "properties": {
                "timestamp": _TIME, "frame_id": {"type": "string"}, "id": {"type": "string"},
                "lines": {"type": "array"}, "spheres": {"type": "array"}}}}}},
}
_FLOAT32 = 7  # foxglove.NumericType.FLOAT32


def _schema_of(model: type[BaseModel] | type[Message], name: str) -> dict:
    if issubclass(model, Message):
        return json_schema(model, name)
    schema = model.model_json_schema()
    schema["title"] = name
    return schema


#: topic -> (schema name, JSON schema)
CHANNELS: dict[str, tuple[str, dict]] = {
    TOPIC_STATE: ("swarm.AgentState", _schema_of(AgentState, "swarm.AgentState")),
    TOPIC_SENSOR: ("swarm.SensorReading", _schema_of(SensorReading, "swarm.SensorReading")),
    TOPIC_TRUTH: ("swarm.PlumeTruth", _schema_of(PlumeTruth, "swarm.PlumeTruth")),
    TOPIC_COMMAND: ("swarm.LauncherCommand",
                    _schema_of(LauncherCommand, "swarm.LauncherCommand")),
    TOPIC_EVENTS: ("swarm.LauncherEvent", _schema_of(LauncherEvent, "swarm.LauncherEvent")),
    TOPIC_DEATHS: ("swarm.ProcessDeath", _schema_of(ProcessDeath, "swarm.ProcessDeath")),
    TOPIC_AGENTS: ("foxglove.PosesInFrame", FOXGLOVE_SCHEMAS["foxglove.PosesInFrame"]),
    TOPIC_REFERENCES: ("foxglove.PosesInFrame", FOXGLOVE_SCHEMAS["foxglove.PosesInFrame"]),
    TOPIC_PLUME: ("foxglove.PointCloud", FOXGLOVE_SCHEMAS["foxglove.PointCloud"]),
    TOPIC_GRAPH: ("foxglove.SceneUpdate", FOXGLOVE_SCHEMAS["foxglove.SceneUpdate"]),
}


# -- pure conversions to Foxglove messages -------------------------------------------------


def foxglove_time(ns: int) -> dict:
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def world_point(ne: np.ndarray | list[float]) -> dict:
    """[north, east] m -> Foxglove world {x, y, z} (x north, y west, z up)."""
    return {"x": float(ne[0]), "y": -float(ne[1]), "z": 0.0}


_IDENTITY = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}


def poses_in_frame(points: np.ndarray, log_ns: int) -> dict:
    """foxglove.PosesInFrame of points (K, 2) [north, east] m, in agent-id order."""
    return {"timestamp": foxglove_time(log_ns), "frame_id": FRAME,
            "poses": [{"position": world_point(p), "orientation": _IDENTITY} for p in points]}


def point_cloud(points: np.ndarray, log_ns: int) -> dict:
    """foxglove.PointCloud of points (K, 2) [north, east] m (float32 x, y, z)."""
    pts = np.asarray(points, float).reshape(-1, 2)
    xyz = np.column_stack([pts[:, 0], -pts[:, 1], np.zeros(len(pts))]).astype("<f4")
    return {"timestamp": foxglove_time(log_ns), "frame_id": FRAME,
            "pose": {"position": {"x": 0.0, "y": 0.0, "z": 0.0}, "orientation": _IDENTITY},
            "point_stride": 12,
            "fields": [{"name": k, "offset": 4 * i, "type": _FLOAT32}
                       for i, k in enumerate("xyz")],
            "data": base64.b64encode(xyz.tobytes()).decode("ascii")}


def decode_point_cloud(msg: dict) -> np.ndarray:
    """The inverse of point_cloud: (K, 2) [north, east] m (float32 precision)."""
    raw = base64.b64decode(msg["data"])
    xyz = np.frombuffer(raw, dtype="<f4").reshape(-1, 3)
    return np.column_stack([xyz[:, 0], -xyz[:, 1]]).astype(float)


def graph_scene(positions: dict[int, np.ndarray], adjacency: np.ndarray,
                source: np.ndarray | None, log_ns: int) -> dict:
    """foxglove.SceneUpdate: one line per edge j -> i (a_ij > 0) between the agents'
    positions ({id: [n, e]}), coloured by nothing but its direction's end, and the
    source as a red sphere when known."""
    a = np.asarray(adjacency, float)
    points = []
    for i in range(1, a.shape[0] + 1):
        for j in np.flatnonzero(a[i - 1] > 0) + 1:
            if i in positions and int(j) in positions:
                points += [world_point(positions[int(j)]), world_point(positions[i])]
    ts = foxglove_time(log_ns)
    entity: dict[str, Any] = {
        "timestamp": ts, "frame_id": FRAME, "id": "graph", "frame_locked": False,
        "lifetime": {"sec": 0, "nsec": 0}, "metadata": [], "arrows": [], "cubes": [],
        "cylinders": [], "models": [], "texts": [], "triangles": [], "spheres": [],
        "lines": [{"type": 2, "pose": {"position": {"x": 0.0, "y": 0.0, "z": 0.0},
                                       "orientation": _IDENTITY},
                   "thickness": 0.15, "scale_invariant": False, "points": points,
                   "color": {"r": 0.2, "g": 0.6, "b": 1.0, "a": 0.9}, "colors": [],
                   "indices": []}],
    }
    if source is not None:
        entity["spheres"] = [{"pose": {"position": world_point(source), "orientation": _IDENTITY},
                              "size": {"x": 1.0, "y": 1.0, "z": 1.0},
                              "color": {"r": 1.0, "g": 0.1, "b": 0.1, "a": 1.0}}]
    return {"deletions": [], "entities": [entity]}


#: The probability mass the drawn estimate ellipse holds.
ESTIMATE_CREDIBLE = 0.95
#: Vertices of the drawn ellipse (a closed line: the last joins the first).
ELLIPSE_POINTS = 48
ESTIMATE_ENTITY = "estimate"


def ellipse_points(centre: np.ndarray, covariance: np.ndarray, credible: float = ESTIMATE_CREDIBLE,
                   k: int = ELLIPSE_POINTS) -> np.ndarray:
    """(k, 2) [north, east] m on the Gaussian `credible` ellipse of covariance [nn, ne, ee]
    m^2 about centre [n, e] m (swarm.policy.estimate.ellipse_axes), evenly in angle."""
    major, minor, heading = ellipse_axes(covariance, credible)
    angle = np.linspace(0.0, 2.0 * np.pi, k, endpoint=False)
    along = np.array([np.cos(heading), np.sin(heading)])  # the major axis, [n, e]
    across = np.array([-np.sin(heading), np.cos(heading)])
    return (np.asarray(centre, float)[None, :] + major * np.cos(angle)[:, None] * along
            + minor * np.sin(angle)[:, None] * across)


def declared_estimate(states: dict[int, AgentState]) -> AgentState | None:
    """Of the agents' latest states ({id: state}), the one whose declared estimate is the
    swarm's (least credible radius, swarm.policy.estimate.swarm_estimate); None when no
    state carries one."""
    got = [states[i] for i in sorted(states)]
    declared = Declared.none((len(got),))
    for row, msg in enumerate(got):
        if msg.estimate is not None and msg.credible_radius is not None:
            declared.point[row] = msg.estimate
            declared.radius[row] = msg.credible_radius
    row = swarm_estimate(declared)
    return None if row < 0 else got[row]


def estimate_scene(point: np.ndarray, covariance: np.ndarray, log_ns: int) -> dict:
    """The SceneEntity ``estimate``: a 0.6 m amber sphere at point [n, e] m and the
    ESTIMATE_CREDIBLE ellipse of covariance [nn, ne, ee] m^2 about it, as a closed line
    (LINE_LOOP) of ELLIPSE_POINTS vertices."""
    ring = [world_point(p) for p in ellipse_points(point, covariance)]
    amber = {"r": 1.0, "g": 0.7, "b": 0.0, "a": 1.0}
    return {
        "timestamp": foxglove_time(log_ns), "frame_id": FRAME, "id": ESTIMATE_ENTITY,
        "frame_locked": False, "lifetime": {"sec": 0, "nsec": 0}, "metadata": [],
        "arrows": [], "cubes": [], "cylinders": [], "models": [], "texts": [],
        "triangles": [],
        "spheres": [{"pose": {"position": world_point(point), "orientation": _IDENTITY},
                     "size": {"x": 0.6, "y": 0.6, "z": 0.6}, "color": amber}],
        "lines": [{"type": 1, "pose": {"position": {"x": 0.0, "y": 0.0, "z": 0.0},
                                       "orientation": _IDENTITY},
                   "thickness": 0.1, "scale_invariant": False, "points": ring,
                   "color": {**amber, "a": 0.9}, "colors": [], "indices": []}],
    }


def swarm_scene(positions: dict[int, np.ndarray], adjacency: np.ndarray,
                source: np.ndarray | None, estimate: AgentState | None, log_ns: int) -> dict:
    """The /foxglove/graph SceneUpdate: graph_scene's entity and, when an agent declares
    one (estimate: the state carrying the swarm's, declared_estimate), estimate_scene's;
    without one, a deletion of that entity (so the last drawn does not linger)."""
    scene = graph_scene(positions, adjacency, source, log_ns)
    if estimate is None or estimate.estimate is None:
        scene["deletions"] = [{"timestamp": foxglove_time(log_ns), "type": 0,
                               "id": ESTIMATE_ENTITY}]
    else:
        scene["entities"].append(estimate_scene(np.asarray(estimate.estimate, float),
                                                np.asarray(estimate.estimate_covariance, float),
                                                log_ns))
    return scene


# -- sinks -----------------------------------------------------------------------------------


class Sink(Protocol):
    def add_channel(self, topic: str, schema_name: str, schema: dict) -> None: ...

    def write(self, topic: str, payload: bytes, log_ns: int, publish_ns: int) -> None: ...

    def close(self) -> None: ...


class McapSink:
    """Writes channels to an MCAP file that is complete at every commit (at most
    mcap_file.COMMIT_EVERY_S apart): a recorder killed mid-run leaves a file the
    standard readers read up to its last commit. A full disk stops the file there
    (``problem`` says so) and the swarm goes on."""

    def __init__(self, path: Path, metadata: dict[str, dict[str, str]] | None = None) -> None:
        from swarm.app.mcap_file import CrashSafeMcapWriter

        self.path = Path(path)
        self._file = CrashSafeMcapWriter(self.path)
        self._writer = self._file.writer
        self._file.start(metadata)
        self._channels: dict[str, int] = {}
        self._seq: dict[str, int] = {}

    @property
    def problem(self) -> str | None:
        """Why the file stopped short of the run (a full disk), or None."""
        return self._file.problem

    def add_channel(self, topic: str, schema_name: str, schema: dict) -> None:
        sid = self._writer.register_schema(schema_name, "jsonschema",
                                           json.dumps(schema).encode())
        self._channels[topic] = self._writer.register_channel(topic, "json", sid)
        self._seq[topic] = 0
        self._file.after_write()

    def write(self, topic: str, payload: bytes, log_ns: int, publish_ns: int) -> None:
        self._seq[topic] += 1
        self._writer.add_message(self._channels[topic], log_time=log_ns, data=payload,
                                 publish_time=publish_ns, sequence=self._seq[topic])
        self._file.after_write()

    def close(self) -> None:
        self._file.finish()


class FoxgloveSink:
    """Serves the channels live over the Foxglove WebSocket protocol (foxglove-sdk)."""

    def __init__(self, host: str = "127.0.0.1", port: int = 8765,
                 name: str = "odor-swarm") -> None:
        import foxglove

        self._foxglove = foxglove
        self._context = foxglove.Context()
        self.server = foxglove.start_server(name=name, host=host, port=port,
                                            context=self._context)
        self.port = self.server.port
        self._channels: dict[str, Any] = {}

    def add_channel(self, topic: str, schema_name: str, schema: dict) -> None:
        fg = self._foxglove
        self._channels[topic] = fg.Channel(
            topic, schema=fg.Schema(name=schema_name, encoding="jsonschema",
                                    data=json.dumps(schema).encode()),
            message_encoding="json", context=self._context)

    def write(self, topic: str, payload: bytes, log_ns: int, publish_ns: int) -> None:
        self._channels[topic].log(payload, log_time=log_ns)

    def close(self) -> None:
        self.server.stop()


# -- the recorder ----------------------------------------------------------------------------

#: AgentState.mode as the small integer a state row keeps (hold flies as idle: 0).
MODE_CODES = {"idle": 0, "surge": 1, "cast": 2, "search": 3, "hold": 0}

#: Columns of a recorded state row (Recorder.arrays()): stamp sim s; position, reference,
#: eps, s m; velocity m/s; concentration; the mode's code; altitude m; the declared
#: source estimate m (NaN: none) and its credible radius m (inf: none).
ROW_FIELDS = ("stamp", "x_n", "x_e", "ref_n", "ref_e", "eps_n", "eps_e", "s_n", "s_e",
              "u_n", "u_e", "concentration", "mode", "altitude", "est_n", "est_e",
              "est_radius")

_NO_ESTIMATE = (float("nan"), float("nan"), float("inf"))


def state_row(msg: AgentState) -> tuple[float, ...]:
    """One AgentState as a row of ROW_FIELDS (about 10x smaller than the message)."""
    estimate = (_NO_ESTIMATE if msg.estimate is None or msg.credible_radius is None
                else (*msg.estimate, msg.credible_radius))
    return (msg.stamp, *msg.position, *msg.reference, *msg.eps, *msg.s, *msg.velocity,
            msg.concentration, float(MODE_CODES.get(msg.mode, 0)), msg.altitude, *estimate)


#: The launcher's state rows while the run lasts (in the run directory, removed at its end).
STATE_ROWS_FILE = ".state-rows.f64"


class Recorder:
    """Keeps every AgentState heard on the wire as a compact row (callbacks only append).

    Rows, not messages: a launch records every state of every agent (200 per second
    for 4 agents at 50 Hz). A row is (agent id, *ROW_FIELDS) in float64 (144 B), kept
    in blocks of BLOCK_ROWS; with spill (a file path) each full block is appended to
    that file, so memory stays bounded however long the run (a tuple of Python floats
    per state grew the launcher by 6 MB a minute)."""

    BLOCK_ROWS = 4096

    def __init__(self, spill: Path | None = None) -> None:
        self.lock = threading.Lock()
        self.last: dict[int, AgentState] = {}
        self.truth: PlumeTruth | None = None
        self.count = 0  # rows kept, spilled or not
        self.spill_error: str | None = None  # why rows stopped going to the file
        self._spill = None if spill is None else Path(spill)
        self._file_rows = 0  # rows written whole to the spill file
        self._blocks: list[np.ndarray] = []  # full blocks kept in memory
        self._block = np.empty((self.BLOCK_ROWS, 1 + len(ROW_FIELDS)))
        self._used = 0
        if self._spill is not None:
            try:
                self._spill.write_bytes(b"")
            except OSError as err:
                self.spill_error = f"{self._spill}: {err}"

    def on_state(self, msg: AgentState) -> None:
        row = (float(msg.agent_id), *state_row(msg))
        with self.lock:
            self._block[self._used] = row
            self._used += 1
            self.count += 1
            self.last[msg.agent_id] = msg
            if self._used == self.BLOCK_ROWS:
                self._put_away(self._block)
                self._block = np.empty_like(self._block)
                self._used = 0

    def _put_away(self, block: np.ndarray) -> None:
        """A full block to the spill file, or kept in memory without one, and from the
        first write that fails (a full disk must not lose the rows, nor stop the states'
        other handling; ``spill_error`` says why)."""
        if self._spill is not None and self.spill_error is None:
            try:
                with open(self._spill, "ab") as f:
                    f.write(block.tobytes())
                self._file_rows += len(block)
                return
            except OSError as err:
                self.spill_error = f"{self._spill}: {err}"
        self._blocks.append(block)

    def on_truth(self, msg: PlumeTruth) -> None:
        self.truth = msg

    def latest(self) -> dict[int, AgentState]:
        with self.lock:
            return dict(self.last)

    def discard(self) -> None:
        """Remove the spill file (the rows are read by then); arrays() is empty and count
        0 after. Safe to call more than once."""
        with self.lock:
            if self._spill is not None:
                self._spill.unlink(missing_ok=True)
                self._spill = None
            self._blocks, self._used, self.count = [], 0, 0

    def _read_spill(self, width: int) -> np.ndarray:
        """The rows written whole to the spill file, (K, width) (a block whose write
        failed part-way is in memory, not read twice)."""
        if not self._file_rows:
            return np.empty((0, width))
        try:
            flat = np.fromfile(self._spill, dtype=float, count=self._file_rows * width)
        except OSError as err:  # removed under the run: those rows are gone, not the rest
            self.spill_error = f"{self._spill}: {err}"
            return np.empty((0, width))
        return flat[:flat.size // width * width].reshape(-1, width)

    def arrays(self) -> dict[int, np.ndarray]:
        """{agent id: (K, len(ROW_FIELDS)) rows sorted by stamp}."""
        width = 1 + len(ROW_FIELDS)
        with self.lock:
            parts = [*self._blocks, self._block[:self._used].copy()]
            if self._spill is not None:
                parts.insert(0, self._read_spill(width))
        every = np.concatenate(parts)
        out = {}
        for aid in np.unique(every[:, 0]).astype(int):
            arr = every[every[:, 0] == aid, 1:]
            out[int(aid)] = arr[np.argsort(arr[:, 0], kind="stable")]
        return out


def _ns(seconds: float) -> int:
    return max(0, int(round(seconds * 1e9)))


class SwarmRecorder:
    """Writes what it is given (transport callbacks) to every sink, with the derived
    Foxglove views; thread-safe (the transport calls from its own threads).

    adjacency (N, N) and offsets (N, 2) m draw the graph and the references; a sink
    that fails is dropped and counted (``sink_errors``), never raised into a callback.
    rows (optional, a Recorder) gets every state and truth under the
    same lock as the sinks, so its order is the file's.
    """

    def __init__(self, sinks: list[Sink], adjacency: np.ndarray, offsets: np.ndarray,
                 source: np.ndarray | None = None, clock=time.time, rows=None) -> None:
        self.rows = rows
        self.sinks = list(sinks)
        self.adjacency = np.asarray(adjacency, float)
        self.offsets = np.asarray(offsets, float)
        self.source = None if source is None else np.asarray(source, float)
        self.clock = clock
        self.lock = threading.Lock()
        self.latest: dict[int, AgentState] = {}
        self.counts: dict[str, int] = {topic: 0 for topic in CHANNELS}
        self.sink_errors = 0
        self.closed_sinks: list[Sink] = []
        # Every agent's clock against this recorder's: set sim_clock (the launch's sim
        # clock) once it is known; states are recorded whatever their stamps.
        self.sim_clock = None
        self.clock_skew = ClockSkew()
        self.heard_after_freeze = 0
        self._frozen = False
        self._last_view = 0.0
        for sink in self.sinks:
            for topic, (name, schema) in CHANNELS.items():
                sink.add_channel(topic, name, schema)

    def _write(self, topic: str, payload: bytes, log_ns: int, publish_ns: int) -> None:
        for sink in list(self.sinks):
            try:
                sink.write(topic, payload, log_ns, publish_ns)
            except Exception:  # noqa: BLE001 (a broken sink must not stop the recording)
                self.sink_errors += 1
                self.sinks.remove(sink)
        self.counts[topic] += 1

    def freeze(self) -> None:
        """Hear no more messages (events and deaths are still written): after this the
        file's messages and the rows are final, whatever a transport thread still delivers."""
        with self.lock:
            self._frozen = True

    def _heard(self) -> bool:
        """True if messages are still taken (call under the lock)."""
        if self._frozen:
            self.heard_after_freeze += 1
        return not self._frozen

    def _message(self, topic: str, msg: Message, stamp: float,
                 payload: bytes | None) -> int | None:
        now = self.clock()
        log_ns = int(now * 1e9)
        with self.lock:
            if not self._heard():
                return None
            self._write(topic, payload or encode(msg), log_ns, _ns(stamp))
        return log_ns

    # The on_* callbacks take the message and, when the transport gives it
    # (subscribe(..., with_payload=True)), the validated wire bytes, recorded as sent.

    def on_state(self, msg: AgentState, payload: bytes | None = None) -> None:
        log_ns = int(self.clock() * 1e9)
        with self.lock:
            if not self._heard():
                return
            self._write(TOPIC_STATE, payload or encode(msg), log_ns,
                        _ns(msg.stamp))
            if self.rows is not None:
                self.rows.on_state(msg)
            if self.sim_clock is not None:
                self.clock_skew.observe(msg.agent_id, msg.stamp, self.sim_clock())
            self.latest[msg.agent_id] = msg
            if log_ns / 1e9 - self._last_view < POSE_PERIOD_S:
                return
            self._last_view = log_ns / 1e9
            ids = sorted(self.latest)
            pos = np.array([self.latest[i].position for i in ids])
            ref = np.array([self.latest[i].reference for i in ids])
            n = self.offsets.shape[0]
            off = np.array([self.offsets[i - 1] if i <= n else (0.0, 0.0) for i in ids])
            stamp = _ns(max(self.latest[i].stamp for i in ids))
            views = (
                (TOPIC_AGENTS, poses_in_frame(pos, log_ns)),
                (TOPIC_REFERENCES, poses_in_frame(ref + off, log_ns)),
                (TOPIC_GRAPH, swarm_scene(dict(zip(ids, pos, strict=True)), self.adjacency,
                                          self.source, declared_estimate(self.latest),
                                          log_ns)),
            )
            for topic, view in views:
                self._write(topic, json.dumps(view).encode(), log_ns, stamp)

    def on_sensor(self, msg: SensorReading, payload: bytes | None = None) -> None:
        self._message(TOPIC_SENSOR, msg, msg.stamp, payload)

    def on_command(self, msg: LauncherCommand, payload: bytes | None = None) -> None:
        self._message(TOPIC_COMMAND, msg, msg.stamp, payload)

    def on_truth(self, msg: PlumeTruth, payload: bytes | None = None) -> None:
        log_ns = self._message(TOPIC_TRUTH, msg, msg.stamp, payload)
        if log_ns is None:
            return
        cloud = point_cloud(np.array(msg.filaments, float).reshape(-1, 2), log_ns)
        with self.lock:
            if self.rows is not None:
                self.rows.on_truth(msg)
            self.source = np.asarray(msg.source, float)
            self._write(TOPIC_PLUME, json.dumps(cloud).encode(), log_ns, _ns(msg.stamp))

    def event(self, event: Literal["start", "end"], sim_time: float, **detail: Any) -> None:
        now = self.clock()
        msg = LauncherEvent(event=event, wall_time=now, sim_time=sim_time, detail=detail)
        with self.lock:
            self._write(TOPIC_EVENTS, msg.model_dump_json().encode(), int(now * 1e9),
                        _ns(sim_time))

    def death(self, record: dict) -> None:
        msg = ProcessDeath(**record)
        with self.lock:
            self._write(TOPIC_DEATHS, msg.model_dump_json().encode(), int(self.clock() * 1e9),
                        _ns(msg.at_s))

    def close(self) -> None:
        with self.lock:
            for sink in self.sinks:
                try:
                    sink.close()
                except Exception:  # noqa: BLE001
                    self.sink_errors += 1
            self.closed_sinks, self.sinks = self.closed_sinks + self.sinks, []

    @property
    def recording_problem(self) -> str | None:
        """Why a file sink stopped short of the run (a full disk), or None."""
        problems = [getattr(s, "problem", None) for s in self.sinks + self.closed_sinks]
        return next((p for p in problems if p), None)


#: s a recording's messages may wait to be taken, many at once: one wake-up per period
#: instead of one per message (1280 a second at 64 agents); a file's log times are
#: when they were taken.
RECORD_BATCH_S = 0.05


def subscribe_recording(tr, wire) -> None:
    """Subscribe wire (a SwarmRecorder) to every message kind it records on transport tr."""
    for key, kind, callback in (
            (tr.keys.all_states(), AgentState, wire.on_state),
            (tr.keys.truth(), PlumeTruth, wire.on_truth),
            (f"{tr.keys.swarm}/agent/*/sensor", SensorReading, wire.on_sensor),
            (tr.keys.command(), LauncherCommand, wire.on_command)):
        tr.subscribe(key, kind, callback, maxlen=1, with_payload=True,
                     batch_s=RECORD_BATCH_S)


def foxglove_sink(address: str) -> FoxgloveSink:
    """A FoxgloveSink serving on "HOST:PORT" (ConfigError naming --foxglove if it cannot)."""
    host, _, port = address.rpartition(":")
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ConfigError(f"--foxglove: expected HOST:PORT, got {address!r}")
    try:
        return FoxgloveSink(host, int(port))
    except Exception as err:  # noqa: BLE001 (the SDK raises its own error types)
        raise ConfigError(f"--foxglove: cannot serve on {address}: {err}") from None


# -- reading back ----------------------------------------------------------------------------


@dataclass
class Recording:
    """What a run.mcap holds, decoded: states by agent in file order, the last truth,
    the start and end events, deaths, and message counts per topic."""

    states: dict[int, list[AgentState]] = field(default_factory=dict)
    truth: PlumeTruth | None = None
    start: LauncherEvent | None = None
    end: LauncherEvent | None = None
    deaths: list[ProcessDeath] = field(default_factory=list)
    counts: dict[str, int] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    #: True when the file was never finished (its writer killed): read up to its last
    #: whole record.
    recovered: bool = False


def read_recording(path: Path) -> Recording:
    """Decode a run.mcap (raises ValueError naming the file when it is not one).

    A file its writer never finished (killed mid-write: no footer, or a record cut
    short) is read linearly up to its last whole record; ``recovered`` then says so."""
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    from swarm.app.mcap_file import read_unfinished

    rec = Recording()
    try:
        with open(path, "rb") as fh:
            reader = make_reader(fh)
            _take_messages(rec, reader.iter_messages())
            fh.seek(0)
            for meta in make_reader(fh).iter_metadata():
                rec.metadata[meta.name] = dict(meta.metadata)
        return rec
    except OSError as err:
        raise ValueError(f"{path}: not a readable MCAP recording ({err})") from None
    except (McapError, struct.error, EOFError) as err:
        problem = err
    rec = Recording(recovered=True)
    try:
        _take_messages(rec, read_unfinished(path))
    except McapError as err:  # not an MCAP file at all (its magic)
        problem = err
    if not rec.counts:
        raise ValueError(f"{path}: not a readable MCAP recording ({problem})") from None
    return rec


def _take_messages(rec: Recording, messages) -> None:
    """Decode (schema, channel, message) triples into rec."""
    decoders = {TOPIC_STATE: AgentState, TOPIC_TRUTH: PlumeTruth, TOPIC_EVENTS: LauncherEvent,
                TOPIC_DEATHS: ProcessDeath}
    for _schema, channel, message in messages:
        topic = channel.topic
        rec.counts[topic] = rec.counts.get(topic, 0) + 1
        kind = decoders.get(topic)
        if kind is None:
            continue
        msg = (decode(kind, message.data) if issubclass(kind, Message)
               else kind.model_validate_json(message.data))
        if isinstance(msg, AgentState):
            rec.states.setdefault(msg.agent_id, []).append(msg)
        elif isinstance(msg, PlumeTruth):
            rec.truth = msg
        elif isinstance(msg, ProcessDeath):
            rec.deaths.append(msg)
        elif msg.event == "start":
            rec.start = msg
        else:
            rec.end = msg


__all__ = [
    "CHANNELS",
    "FOXGLOVE_SCHEMAS",
    "MODE_CODES",
    "RECORD_BATCH_S",
    "ROW_FIELDS",
    "FoxgloveSink",
    "LauncherEvent",
    "McapSink",
    "ProcessDeath",
    "Recorder",
    "Recording",
    "Sink",
    "SwarmRecorder",
    "ELLIPSE_POINTS",
    "ESTIMATE_CREDIBLE",
    "ESTIMATE_ENTITY",
    "declared_estimate",
    "decode_point_cloud",
    "ellipse_points",
    "estimate_scene",
    "foxglove_sink",
    "foxglove_time",
    "graph_scene",
    "point_cloud",
    "poses_in_frame",
    "read_recording",
    "state_row",
    "subscribe_recording",
    "swarm_scene",
    "world_point",
]
