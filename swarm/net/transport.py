"""The message transport interface, and an in-memory fake beside it (no zenoh import).

Agents, the plume server and tools talk through the ``Transport`` interface;
unit tests use ``InMemoryTransport`` on a shared ``InMemoryBus``, integration
tests use ``swarm.net.zenoh_transport.ZenohTransport`` on real sessions. The
key space is ``swarm.net.keys``.

A receiver drops (and counts in ``Transport.dropped``, by reason) any sample
that fails ``swarm.net.messages.decode``: too large, not JSON, non-finite, wrong
schema version, invalid field, sender not the id in the key (spoofed),
agent_id not the sender or the key. Whether a state or sensor reading replaces
the one held is ``swarm.net.admission.Admission``'s rule (``out_of_order``,
``seq_jump``, ``future_stamp`` against ``sim_clock``); a neighbour whose
liveliness token is re-declared (a restart) is forgotten, so its seq may start
again from 0.

An agent's neighbour states, its neighbours' liveliness and its sensor readings are
*pulled*: a transport that can (zenoh) holds them in a ring per subscription until the
agent's loop reads them (``latest_states``, ``alive_members``, ``latest_sensor``, at its
tick), and admits them
there, on the loop's thread: no thread is woken per sample, and the state the tick
uses is as old as it would have been (the tick read the newest one either way).
Liveliness is taken in before states, so a neighbour's restart is known before its
new seq 0 is judged.

Zenoh facts respected here (docs/architecture.md, "Zenoh facts the code relies on"):
callbacks run on zenoh's threads, so they only decode, validate and store, and
never raise; subscribers are undeclared before the session closes; multicast
scouting is off unless asked; a put right after a remote subscribe can be lost
(``wait_for_subscribers``).
"""

from __future__ import annotations

import collections
import itertools
import logging
import math
import threading
import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any, Generic, Protocol, Self, TypeVar

from swarm.core.errors import ConfigError, LinkError, MessageError
from swarm.core.loopstats import BoundedStats
from swarm.net.admission import Admission
from swarm.net.clock_skew import LAUNCHER_SENDER, ClockSkew
from swarm.net.keys import KeySpace, key_expr_matches
from swarm.net.messages import (
    AgentState,
    LauncherCommand,
    Message,
    SampleReply,
    SampleRequest,
    SensorReading,
    decode,
    drop_reason,
    encode,
)

#: Resolution and range of the latency histograms, s (larger values count in the last bin).
LATENCY_BIN_S = 1e-4
LATENCY_MAX_S = 2.0

_log = logging.getLogger(__name__)

_M = TypeVar("_M", bound=Message)


# --------------------------------------------------------------------------- interface


class _Handle(Protocol):
    def undeclare(self) -> None: ...


_RawCallback = Callable[..., None]
"""(key, payload) for a put, (key, None) for a delete; a timed subscription may add two
arguments (zenoh does while ``latency_clock`` is set): the put's wall time (UNIX s)
from the sample's timestamp, and the sample's arrival at the receiving session (UNIX
s, the receive stamp its put asked zenoh for), each None where unknown."""
_QueryHandler = Callable[["bytes | None"], "tuple[bool, bytes]"]
"""query payload -> (ok, reply payload); not ok sends an error reply."""


class Subscription(Generic[_M]):
    """A generic subscription: delivers to a callback, or queues for ``drain()``."""

    def __init__(self, owner: Transport, key_expr: str, maxlen: int) -> None:
        self.key_expr = key_expr
        self._owner = owner
        self._queue: collections.deque[_M] = collections.deque(maxlen=maxlen)
        self._handle: _Handle | None = None

    def drain(self) -> list[_M]:
        """Every queued message, oldest first (only without a callback)."""
        out = []
        while True:
            try:
                out.append(self._queue.popleft())
            except IndexError:
                return out

    def close(self) -> None:
        if self._handle is not None:
            self._owner._release(self._handle)
            self._handle = None


def check_staleness(staleness_s: float) -> float:
    """staleness_s (sim s) if it is > 0, else ConfigError naming it."""
    if not staleness_s > 0:
        raise ConfigError(f"staleness_s: must be > 0, got {staleness_s!r}")
    return staleness_s


def is_fresh(now: float, stamp: float, staleness_s: float) -> bool:
    """The one staleness rule of every table of received states (all sim s): a state
    stamped ``stamp`` is fresh at ``now`` while now - stamp <= staleness_s. A stamp
    ahead of now is fresh: ``Admission`` bounds how far ahead a kept stamp can be."""
    return now - stamp <= staleness_s


@dataclass
class _Held(Generic[_M]):
    msg: _M
    received_at: float  # time.monotonic()


class Transport(ABC):
    """What an agent (or the plume server, a recorder, the launcher) needs from the network.

    Thread-safe: receive callbacks run on the transport's threads, or for pulled
    subscriptions on the reader's (module docstring), and only store.
    All times passed in (``now``, stamps) are sim seconds; ``staleness_s`` too.
    """

    def __init__(self, swarm: str = "swarm", *, reset_after_s: float = 2.0,
                 watch_all_alive: bool = True) -> None:
        self.keys = KeySpace(swarm)
        self.admission = Admission(reset_after_s=reset_after_s)
        self.watch_all_alive = watch_all_alive
        # The receiver's sim clock (s), for the future-stamp check; None: no check.
        self.sim_clock: Callable[[], float] | None = None
        self._lock = threading.Lock()
        self._closed = False
        self._handles: list[_Handle] = []
        self._states: dict[int, _Held[AgentState]] = {}
        self._state_subs: dict[int, _Handle] = {}
        self._alive_subs: dict[int, _Handle] = {}
        self._state_ids: set[int] = set()  # wanted; set before the subscribers are declared
        self._sensor: _Held[SensorReading] | None = None
        self._sensor_sub: _Handle | None = None
        self._sensor_agent: int | None = None
        self._alive_keys: set[str] = set()
        self._watched: dict[int, _Handle] = {}  # watch_alive's subscriptions by agent id
        self._tokens: dict[str, _Handle] = {}
        self._key_ids: dict[str, tuple[int | None, int | None]] = {}  # keys.expected_ids
        self._dropped: collections.Counter[str] = collections.Counter()
        self._received: collections.Counter[str] = collections.Counter()
        self._warned: set[str] = set()
        self._query_seq = itertools.count()
        # Optional latency accounting of accepted neighbour states; set `latency_clock`
        # to the sim clock's now(). A pulled state (module docstring) is accepted when
        # the reader takes it in at its tick, so both "accepted" figures below include
        # its wait in the ring until that tick (up to one control period).
        self.latency_clock: Callable[[], float] | None = None
        # Each in constant memory (a histogram of 0.1 ms bins to 2 s, the whole run's
        # count, mean, max and percentiles): a deque of the last 100 000 of each grew an
        # agent hearing three neighbours by 9.6 MB over its first 11 minutes.
        # now - stamp at acceptance (sim s): the state's age when the tick takes it.
        self.state_latencies = BoundedStats(bin_s=LATENCY_BIN_S, max_s=LATENCY_MAX_S)
        # Where the transport stamps its puts, put -> accepted (wall s): time.time() at
        # acceptance - the put's time; the sender's tick work before its put left out.
        self.put_latencies = BoundedStats(bin_s=LATENCY_BIN_S, max_s=LATENCY_MAX_S)
        # ... and where the receiving session also stamped the sample's arrival, put ->
        # arrived (wall s): the network's share alone, without the wait for the tick.
        self.arrival_latencies = BoundedStats(bin_s=LATENCY_BIN_S, max_s=LATENCY_MAX_S)
        # Whose clock is off, from every state received (dropped ones too: a state 3 s
        # ahead is dropped as a forgery, and is the evidence) and the launcher's clock
        # beacon (``watch_clock``); with sim_clock set. A change of its verdict is given
        # to on_clock_report (a line to log), else logged here.
        self.clock_skew = ClockSkew()
        self.on_clock_report: Callable[[str], None] | None = None

    # -- raw hooks, implemented by each transport ----------------------------------------

    @abstractmethod
    def _raw_put(self, key: str, data: bytes) -> None: ...

    def _raw_put_state(self, key: str, data: bytes) -> None:
        """Put an agent's state (a transport may stamp it for the receivers' latency
        accounting)."""
        self._raw_put(key, data)

    @abstractmethod
    def _raw_subscribe(self, key_expr: str, callback: _RawCallback,
                       timed: bool = False, batch_s: float | None = None,
                       pulled: bool = False) -> _Handle:
        """batch_s: the callback may run up to this late, for many samples at once;
        pulled: it runs from ``_pump``, on the reader's thread, for every sample held
        since the last pump (a transport that has no cheaper way delivers each at once,
        on its own thread, for either)."""

    @abstractmethod
    def _raw_token(self, key: str) -> _Handle: ...

    @abstractmethod
    def _raw_alive_subscribe(
        self, key_expr: str, callback: Callable[[str, bool], None], pulled: bool = False
    ) -> _Handle:
        """callback(key, alive) per token change, present tokens first; pulled: as for
        ``_raw_subscribe``."""

    def _pump(self) -> None:
        """Run the callbacks of pulled subscriptions for what they hold, liveliness first,
        on this thread; every reader of pulled data calls it first. A transport that
        delivers each sample at once has nothing to do."""
        return None

    @abstractmethod
    def _raw_queryable(self, key_expr: str, handler: _QueryHandler) -> _Handle: ...

    @abstractmethod
    def _raw_get(self, key: str, payload: bytes, timeout_s: float) -> list[tuple[bool, bytes]]: ...

    @abstractmethod
    def _raw_matching(self, key: str, timeout_s: float) -> bool: ...

    @abstractmethod
    def _raw_close(self) -> None: ...

    # -- lifecycle -----------------------------------------------------------------------

    def _start(self) -> None:
        """Declare what every transport holds from the start (called by subclasses)."""
        # An agent under access control may watch only its in-neighbours' tokens
        # (subscribe_states does that); launchers and recorders watch every token.
        if self.watch_all_alive:
            on_alive = self._guarded("alive", self._on_alive)
            self._handles.append(self._raw_alive_subscribe(self.keys.alive_all(), on_alive))

    @property
    def closed(self) -> bool:
        return self._closed

    def close(self) -> None:
        """Undeclare everything (subscribers first), then close the link. Idempotent."""
        self.flush()  # what batched subscriptions hold reaches their callbacks first
        with self._lock:
            if self._closed:
                return
            self._closed = True
            handles = list(reversed(self._handles))
            self._handles.clear()
            self._state_subs.clear()
            self._tokens.clear()
            self._sensor_sub = None
        for handle in handles:
            self._undeclare(handle)
        self._raw_close()

    def flush(self) -> None:
        """Deliver now what batched subscriptions (``subscribe(batch_s=...)``) hold; a
        transport that delivers each message at once has nothing to do."""
        return None

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def _check_open(self) -> None:
        if self._closed:
            raise LinkError(f"{type(self).__name__} is closed")

    def _undeclare(self, handle: _Handle) -> None:
        # Implementations whose handles can fail to undeclare (a session already
        # gone) override this; there is nothing to undo then.
        handle.undeclare()

    def _keep(self, handle: _Handle) -> _Handle:
        with self._lock:
            if self._closed:
                closed = True
            else:
                closed = False
                self._handles.append(handle)
        if closed:
            self._undeclare(handle)
            raise LinkError(f"{type(self).__name__} is closed")
        return handle

    def _release(self, handle: _Handle) -> None:
        with self._lock:
            if handle not in self._handles:
                return
            self._handles.remove(handle)
        self._undeclare(handle)

    # -- counters ------------------------------------------------------------------------

    @property
    def dropped(self) -> dict[str, int]:
        """Samples dropped, by reason (``swarm.net.messages.DROP_REASONS``, ``out_of_order``,
        ``delete``, ``callback_error``, ``queue_full``, ``bad_query``, ``handler_error``)."""
        with self._lock:
            return dict(self._dropped)

    @property
    def received(self) -> dict[str, int]:
        """Messages accepted, by kind ("state", "sensor", ...)."""
        with self._lock:
            return dict(self._received)

    def _drop(self, reason: str, detail: str) -> None:
        with self._lock:
            self._dropped[reason] += 1
            first = reason not in self._warned
            self._warned.add(reason)
        # Warn once per reason: a flood of bad samples must not flood the log.
        _log.log(logging.WARNING if first else logging.DEBUG, "dropped (%s): %s", reason, detail)

    def _accept(self, kind: type[_M], key: str, data: bytes | None) -> _M | None:
        """Decode a received sample or count why not; never raises."""
        if data is None:
            self._drop("delete", f"delete sample on {key}")
            return None
        ids = self._key_ids.get(key)
        if ids is None:  # parsed once a key: a state's keys are its few neighbours'
            ids = self.keys.expected_ids(key)
            if len(self._key_ids) < 4096:  # a wildcard subscriber's keys are unbounded
                self._key_ids[key] = ids
        key_sender, key_agent_id = ids
        try:
            return decode(kind, data, key_sender, key_agent_id=key_agent_id)
        except MessageError as err:
            self._drop(drop_reason(err), f"{key}: {err}")
            return None

    def _guarded(self, name: str, fn: Callable[..., None]) -> Callable[..., None]:
        """Wrap a receive callback so nothing is ever raised into the transport's thread."""

        def run(*args: Any) -> None:
            if self._closed:
                return
            try:
                fn(*args)
            except Exception as err:  # counted and logged, never re-raised
                self._drop("callback_error", f"{name}: {err!r}")
                _log.debug("callback %s failed", name, exc_info=True)

        return run

    def _verdict(self, new: Message, held: _Held[Any] | None, now: float,
                 sim_now: float | None = None) -> str | None:
        """None to keep new in place of held, else the drop reason (Admission). sim_now:
        this clock's sim time, if the caller read it already."""
        if sim_now is None and self.sim_clock is not None:
            sim_now = self.sim_clock()
        return self.admission.verdict(
            new.seq, new.stamp, None if held is None else (held.msg.seq, now - held.received_at),
            sim_now)

    # -- agent states --------------------------------------------------------------------

    def publish_state(self, state: AgentState) -> None:
        """Put ``state`` on ``{swarm}/agent/{agent_id}/state``."""
        self._check_open()
        self._raw_put_state(self.keys.state(state.agent_id), encode(state))

    def publish_state_payload(self, agent_id: int, payload: bytes) -> None:
        """Put an encoded state (``messages.encode_state``, whose checks it passed) on
        ``{swarm}/agent/{agent_id}/state``: the control loop's path, no model built."""
        self._check_open()
        self._raw_put_state(self.keys.state(agent_id), payload)

    def subscribe_states(self, agent_ids: Iterable[int]) -> None:
        """Hear exactly these agents (the in-neighbours, a_ij > 0); replaces the previous set.

        One subscriber per neighbour key, so non-neighbours' states never reach this
        process; it and the neighbour's liveliness subscriber are pulled (taken in by
        ``latest_states``). States of agents no longer subscribed are forgotten.
        """
        self._check_open()
        wanted = {KeySpace._id(i) for i in agent_ids}
        with self._lock:
            gone = {i: h for i, h in self._state_subs.items() if i not in wanted}
            gone_alive = [self._alive_subs.pop(i) for i in gone if i in self._alive_subs]
            new = wanted - set(self._state_subs)
            self._state_ids = set(wanted)
            for i in gone:
                del self._state_subs[i]
                self._states.pop(i, None)
        for handle in [*gone.values(), *gone_alive]:
            self._release(handle)
        on_alive = self._guarded("neighbour_alive", self._on_neighbour_alive)
        for i in sorted(new):
            handle = self._keep(
                self._raw_subscribe(self.keys.state(i), self._guarded("state", self._on_state),
                                    timed=True, pulled=True)
            )
            alive = self._keep(self._raw_alive_subscribe(self.keys.alive_agent(i), on_alive,
                                                         pulled=True))
            with self._lock:
                self._state_subs[i] = handle
                self._alive_subs[i] = alive

    def _on_neighbour_alive(self, key: str, alive: bool) -> None:
        """A neighbour's token (re)appeared: it restarted, so its seq starts again."""
        self._on_alive(key, alive)
        if alive:
            agent_id = self.keys.parse_agent_id(key)
            with self._lock:
                self._states.pop(agent_id, None)

    def _on_state(self, key: str, data: bytes | None, sent_wall: float | None = None,
                  arrived_wall: float | None = None) -> None:
        msg = self._accept(AgentState, key, data)
        if msg is None:
            return
        now = time.monotonic()
        with self._lock:
            if msg.agent_id not in self._state_ids:
                return  # unsubscribed while in flight
            sim_now = None if self.sim_clock is None else self.sim_clock()
            line = self._observe_clock(msg.agent_id, msg.stamp, sim_now)
            reason = self._verdict(msg, self._states.get(msg.agent_id), now, sim_now)
            if reason is None:
                self._states[msg.agent_id] = _Held(msg, now)
                self._received["state"] += 1
                if self.latency_clock is not None:
                    self.state_latencies.add(self.latency_clock() - msg.stamp)
                    if sent_wall is not None:
                        self.put_latencies.add(time.time() - sent_wall)
                        if arrived_wall is not None:
                            self.arrival_latencies.add(arrived_wall - sent_wall)
        if line is not None:
            self._say_clock(line)
        if reason is not None:
            self._drop(reason, f"{key}: seq {msg.seq} stamp {msg.stamp}")

    # -- clocks --------------------------------------------------------------------------

    def _observe_clock(self, sender: int, stamp: float, sim_now: float | None) -> str | None:
        """Note sender's stamp against this clock's sim_now (under the lock; None: no
        clock); the clock verdict's line when it changed."""
        if sim_now is None:
            return None
        self.clock_skew.observe(sender, stamp, sim_now)
        return self.clock_skew.report()

    def _say_clock(self, line: str) -> None:
        if self.on_clock_report is not None:
            self.on_clock_report(line)
        else:
            _log.warning("clock: %s", line)

    def watch_clock(self) -> None:
        """Hear the launcher's clock beacon (``LauncherCommand`` "clock", twice a second):
        a member whose host's clock is off says so before the first state flies."""

        def on_command(msg: LauncherCommand) -> None:
            if msg.command != "clock":
                return
            sim_now = None if self.sim_clock is None else self.sim_clock()
            with self._lock:
                line = self._observe_clock(LAUNCHER_SENDER, msg.stamp, sim_now)
            if line is not None:
                self._say_clock(line)

        self.subscribe(self.keys.command(), LauncherCommand, on_command, maxlen=16)

    def latest_states(self, now: float, staleness_s: float) -> dict[int, AgentState]:
        """Latest state of each subscribed agent whose stamp is within ``staleness_s`` of
        ``now`` (sim s); older ones are left out (a hung process keeps its liveliness token
        for the whole lease, so staleness is what protects the controller).

        The states (and neighbours' liveliness changes) received since the last call are
        taken in first, on this thread: a control loop calls this once per tick."""
        check_staleness(staleness_s)
        self._pump()
        with self._lock:
            return {
                i: held.msg
                for i, held in self._states.items()
                if is_fresh(now, held.msg.stamp, staleness_s)
            }

    # -- sensor readings -----------------------------------------------------------------

    def publish_sensor(self, reading: SensorReading) -> None:
        """Put ``reading`` on ``{swarm}/agent/{agent_id}/sensor`` (plume server side)."""
        self._check_open()
        self._raw_put(self.keys.sensor(reading.agent_id), encode(reading))

    def subscribe_sensor(self, agent_id: int) -> None:
        """Receive this agent's own sensor readings (replaces a previous sensor subscription);
        pulled: ``latest_sensor`` takes them in."""
        self._check_open()
        key = self.keys.sensor(agent_id)
        with self._lock:
            old, self._sensor_sub = self._sensor_sub, None
            self._sensor = None
            self._sensor_agent = agent_id
        if old is not None:
            self._release(old)
        handle = self._keep(self._raw_subscribe(key, self._guarded("sensor", self._on_sensor),
                                                pulled=True))
        with self._lock:
            self._sensor_sub = handle

    def _on_sensor(self, key: str, data: bytes | None) -> None:
        msg = self._accept(SensorReading, key, data)
        if msg is None:
            return
        now = time.monotonic()
        with self._lock:
            if msg.agent_id != self._sensor_agent:
                return
            reason = self._verdict(msg, self._sensor, now)
            if reason is None:
                self._sensor = _Held(msg, now)
                self._received["sensor"] += 1
        if reason is not None:
            self._drop(reason, f"{key}: seq {msg.seq} stamp {msg.stamp}")

    def latest_sensor(self) -> SensorReading | None:
        """The newest sensor reading received (those that arrived since the last call taken
        in first), or None before the first."""
        self._pump()
        with self._lock:
            return None if self._sensor is None else self._sensor.msg

    # -- liveliness ----------------------------------------------------------------------

    def declare_alive(self, agent_id: int) -> None:
        """Hold the liveliness token ``{swarm}/alive/agent/{id}`` until close."""
        self._declare_token(self.keys.alive_agent(agent_id))

    def withdraw_alive(self, agent_id: int) -> None:
        """Undeclare the token of declare_alive (e.g. while its vehicle is lost), so
        neighbours and the launcher see the agent as absent; declare_alive brings it back."""
        key = self.keys.alive_agent(agent_id)
        with self._lock:
            handle = self._tokens.pop(key, None)
        if handle is not None:
            self._release(handle)

    def watch_alive(self, agent_ids: Iterable[int]) -> None:
        """Also watch these agents' liveliness tokens (without their states), so that
        ``alive_members`` reports them: what a graph re-formed from membership needs
        (``swarm.core.membership``). Adds to the agents already watched."""
        self._check_open()
        wanted = {KeySpace._id(i) for i in agent_ids}
        on_alive = self._guarded("alive", self._on_alive)
        for i in sorted(wanted - set(self._watched)):
            # Pulled: alive_members (at the loop's tick) takes the changes in.
            handle = self._keep(self._raw_alive_subscribe(self.keys.alive_agent(i), on_alive,
                                                          pulled=True))
            with self._lock:
                self._watched[i] = handle

    def declare_alive_role(self, role: str) -> None:
        """Hold the liveliness token ``{swarm}/alive/{role}`` (e.g. "plume") until close."""
        self._declare_token(self.keys.alive_role(role))

    def _declare_token(self, key: str) -> None:
        self._check_open()
        with self._lock:
            if key in self._tokens:
                return
        handle = self._keep(self._raw_token(key))
        with self._lock:
            self._tokens[key] = handle

    def _on_alive(self, key: str, alive: bool) -> None:
        with self._lock:
            if alive:
                self._alive_keys.add(key)
            else:
                self._alive_keys.discard(key)

    def alive_members(self) -> set[int]:
        """Ids of the agents whose liveliness token is currently seen (own included);
        the pulled liveliness changes are taken in first."""
        self._pump()
        with self._lock:
            keys = list(self._alive_keys)
        ids = set()
        for key in keys:
            try:
                ids.add(self.keys.parse_agent_id(key))
            except MessageError:
                continue  # a role token, not an agent
        return ids

    def alive_roles(self) -> set[str]:
        """Roles (e.g. "plume") whose liveliness token is currently seen."""
        self._pump()
        prefix = f"{self.keys.swarm}/alive/"
        with self._lock:
            keys = list(self._alive_keys)
        return {
            k[len(prefix) :] for k in keys if k.startswith(prefix) and "/" not in k[len(prefix) :]
        }

    def wait_for_subscribers(self, key: str, timeout_s: float) -> bool:
        """True once some subscriber matches ``key`` (a put before that may be lost)."""
        self._check_open()
        return self._raw_matching(key, timeout_s)

    # -- generic -------------------------------------------------------------------------

    def put(self, key: str, msg: Message) -> None:
        """Encode and put ``msg`` on ``key`` (e.g. ``keys.truth()``, ``keys.command()``)."""
        self._check_open()
        self._raw_put(key, encode(msg))

    def subscribe(
        self,
        key_expr: str,
        kind: type[_M],
        callback: Callable[[_M], None] | None = None,
        *,
        maxlen: int = 1024,
        with_payload: bool = False,
        batch_s: float | None = None,
    ) -> Subscription[_M]:
        """Deliver every valid ``kind`` message on ``key_expr`` (no reordering filter).

        callback runs on the transport's thread: keep it short, never block; an exception
        in it is counted as ``callback_error``. Without a callback, messages queue (the
        oldest are dropped beyond ``maxlen``, counted as ``queue_full``) for ``drain()``.
        with_payload: call ``callback(msg, payload)`` with the validated wire bytes too
        (recorders keep what was sent without encoding it again).
        batch_s: the messages may be delivered up to this many seconds late, many at a
        time, in arrival order (zenoh: from a ring drained by one thread, instead of a
        thread woken per message; for a recorder of every state, not for a control loop).
        """
        self._check_open()
        if batch_s is not None and not (math.isfinite(batch_s) and batch_s > 0):
            raise ValueError(f"batch_s: must be a finite number of seconds > 0, got {batch_s}")
        sub: Subscription[_M] = Subscription(self, key_expr, maxlen)

        def on_sample(key: str, data: bytes | None) -> None:
            msg = self._accept(kind, key, data)
            if msg is None:
                return
            with self._lock:
                self._received[kind.kind] += 1
            if callback is not None:
                if with_payload:
                    callback(msg, data)  # type: ignore[call-arg]
                else:
                    callback(msg)
            else:
                if len(sub._queue) == sub._queue.maxlen:
                    self._drop("queue_full", f"{key_expr}: oldest queued message dropped")
                sub._queue.append(msg)

        sub._handle = self._keep(self._raw_subscribe(
            key_expr, self._guarded(key_expr, on_sample), batch_s=batch_s))
        return sub

    # -- plume sampling (queryable) ------------------------------------------------------

    def serve_samples(
        self,
        handler: Callable[[list[list[float]]], Sequence[float]],
        *,
        clock: Callable[[], float] | None = None,
    ) -> None:
        """Answer ``{swarm}/plume/sample`` queries (plume server side).

        handler: points (P, 2) in metres -> P concentrations; runs on the transport's
            thread, so it must be quick and thread-safe. Its failures become error replies.
        clock: sim time for the reply's stamp (default: 0.0).
        """
        self._check_open()
        seq = itertools.count()

        def answer(payload: bytes | None) -> tuple[bool, bytes]:
            if payload is None:
                self._drop("bad_query", "sample query without payload")
                return False, b"SampleRequest: query has no payload"
            try:
                request = decode(SampleRequest, payload)
            except MessageError as err:
                self._drop("bad_query", str(err))
                return False, str(err).encode()
            with self._lock:
                self._received[SampleRequest.kind] += 1
            try:
                values = [float(c) for c in handler(request.points)]
                if len(values) != len(request.points):
                    raise ValueError(
                        f"handler returned {len(values)} values for {len(request.points)} points"
                    )
                reply = SampleReply(
                    sender=0,
                    seq=next(seq),
                    stamp=0.0 if clock is None else clock(),
                    concentrations=values,
                )
                return True, encode(reply)
            except Exception as err:  # becomes an error reply, never raised
                self._drop("handler_error", f"sample handler: {err!r}")
                return False, f"plume sample handler failed: {err}".encode()

        self._keep(self._raw_queryable(self.keys.sample(), answer))

    def query_samples(
        self,
        points: Sequence[Sequence[float]],
        *,
        timeout_s: float = 1.0,
        sender: int = 0,
        stamp: float = 0.0,
    ) -> list[float]:
        """Concentrations at ``points`` ((P, 2), metres) from the plume server's queryable.

        Raises LinkError if nobody answers within ``timeout_s`` (wall s), MessageError if
        the request is invalid or the answer is an error or malformed.
        """
        self._check_open()
        # Building a message checks it: a bad request is a MessageError naming the field.
        request = SampleRequest(sender=sender, seq=next(self._query_seq), stamp=stamp,
                                points=[list(p) for p in points])
        replies = self._raw_get(self.keys.sample(), encode(request), timeout_s)
        if not replies:
            raise LinkError(
                f"no plume server answered on {self.keys.sample()} within {timeout_s} s"
            )
        ok, data = replies[0]
        if not ok:
            raise MessageError(f"plume server refused the query: {data.decode(errors='replace')}")
        reply = decode(SampleReply, data, 0)
        if len(reply.concentrations) != len(request.points):
            raise MessageError(
                f"SampleReply: {len(reply.concentrations)} values for {len(request.points)} points"
            )
        return list(reply.concentrations)



class _BusHandle:
    def __init__(self, release: Callable[[], None]) -> None:
        self._release = release
        self._done = False

    def undeclare(self) -> None:
        if not self._done:
            self._done = True
            self._release()


class InMemoryBus:
    """An in-process stand-in for a zenoh network, shared by ``InMemoryTransport`` s.

    Delivery is synchronous, in the putting thread. ``put`` with raw bytes is how tests
    inject malformed samples.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._ids = itertools.count()
        self._subs: dict[int, tuple[str, _RawCallback]] = {}
        self._alive_subs: dict[int, tuple[str, Callable[[str, bool], None]]] = {}
        self._tokens: collections.Counter[str] = collections.Counter()
        self._queryables: dict[int, tuple[str, _QueryHandler]] = {}

    def put(self, key: str, payload: bytes | None) -> None:
        """Deliver ``payload`` (None: a delete) to every subscriber matching ``key``."""
        with self._lock:
            targets = [cb for expr, cb in self._subs.values() if key_expr_matches(expr, key)]
        for cb in targets:
            cb(key, payload)

    def subscribe(self, key_expr: str, callback: _RawCallback) -> _BusHandle:
        with self._lock:
            n = next(self._ids)
            self._subs[n] = (key_expr, callback)
        return _BusHandle(lambda: self._remove(self._subs, n))

    def has_subscribers(self, key: str) -> bool:
        with self._lock:
            return any(key_expr_matches(expr, key) for expr, _ in self._subs.values())

    def _remove(self, table: dict[int, Any], n: int) -> None:
        with self._lock:
            table.pop(n, None)

    def declare_token(self, key: str) -> _BusHandle:
        with self._lock:
            self._tokens[key] += 1
            appeared = self._tokens[key] == 1
        if appeared:
            self._notify_alive(key, True)

        def release() -> None:
            with self._lock:
                self._tokens[key] -= 1
                gone = self._tokens[key] == 0
                if gone:
                    del self._tokens[key]
            if gone:
                self._notify_alive(key, False)

        return _BusHandle(release)

    def _notify_alive(self, key: str, alive: bool) -> None:
        with self._lock:
            targets = [cb for e, cb in self._alive_subs.values() if key_expr_matches(e, key)]
        for cb in targets:
            cb(key, alive)

    def subscribe_alive(self, key_expr: str, callback: Callable[[str, bool], None]) -> _BusHandle:
        """Liveliness changes on ``key_expr``; tokens already present are reported first."""
        with self._lock:
            n = next(self._ids)
            self._alive_subs[n] = (key_expr, callback)
            present = [k for k in self._tokens if key_expr_matches(key_expr, k)]
        for key in present:
            callback(key, True)
        return _BusHandle(lambda: self._remove(self._alive_subs, n))

    def declare_queryable(self, key_expr: str, handler: _QueryHandler) -> _BusHandle:
        with self._lock:
            n = next(self._ids)
            self._queryables[n] = (key_expr, handler)
        return _BusHandle(lambda: self._remove(self._queryables, n))

    def get(self, key: str, payload: bytes | None) -> list[tuple[bool, bytes]]:
        with self._lock:
            handlers = [h for e, h in self._queryables.values() if key_expr_matches(e, key)]
        return [h(payload) for h in handlers]


class InMemoryTransport(Transport):
    """``Transport`` over an ``InMemoryBus`` (unit tests, the in-process simulator).

    It runs the same decode, drop and ordering code as ``ZenohTransport``.
    """

    def __init__(
        self, bus: InMemoryBus | None = None, swarm: str = "swarm", *, reset_after_s: float = 2.0,
        watch_all_alive: bool = True,
    ) -> None:
        super().__init__(swarm, reset_after_s=reset_after_s, watch_all_alive=watch_all_alive)
        self.bus = InMemoryBus() if bus is None else bus
        self._start()

    def _raw_put(self, key: str, data: bytes) -> None:
        self.bus.put(key, data)

    def _raw_subscribe(self, key_expr: str, callback: _RawCallback,
                       timed: bool = False, batch_s: float | None = None,
                       pulled: bool = False) -> _Handle:
        # Untimed (the bus has no clock), and every sample delivered at once, pulled or not.
        return self.bus.subscribe(key_expr, callback)

    def _raw_token(self, key: str) -> _Handle:
        return self.bus.declare_token(key)

    def _raw_alive_subscribe(self, key_expr: str, callback: Callable[[str, bool], None],
                             pulled: bool = False) -> _Handle:
        return self.bus.subscribe_alive(key_expr, callback)

    def _raw_queryable(self, key_expr: str, handler: _QueryHandler) -> _Handle:
        return self.bus.declare_queryable(key_expr, handler)

    def _raw_get(self, key: str, payload: bytes, timeout_s: float) -> list[tuple[bool, bytes]]:
        return self.bus.get(key, payload)

    def _raw_matching(self, key: str, timeout_s: float) -> bool:
        return self.bus.has_subscribers(key)

    def _raw_close(self) -> None:
        return None



__all__ = [
    "InMemoryBus",
    "InMemoryTransport",
    "Subscription",
    "Transport",
    "check_staleness",
    "is_fresh",
]
