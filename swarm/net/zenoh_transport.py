"""The Zenoh transport: ``Transport`` on a real Zenoh session (a shell module).

This module and ``swarm.net.router`` are the only ones that import zenoh.

A pulled subscription (``swarm.net.transport``: an agent's neighbour states, their
liveliness, its sensor readings) is a subscriber on a zenoh ``RingChannel``, emptied
with ``try_recv`` by the reader's own thread when it reads (``ZenohTransport._pump``):
zenoh-python runs a callback subscriber on a Python thread of its own, woken and
taking the GIL for each sample: about twice the CPU per received state of a 50 Hz
agent that takes them at its tick.

Zenoh facts respected here (docs/architecture.md, "Zenoh facts the code relies on"):
callbacks run on threads zenoh starts, so they only decode, validate and store,
and never raise; subscribers are undeclared before the session closes; multicast
scouting is off unless asked; a put right after a remote subscribe can be lost
(``wait_for_subscribers``).
"""

from __future__ import annotations

import itertools
import json
import logging
import os
import re
import threading
import weakref
from collections.abc import Callable
from typing import Any

import zenoh

from swarm.core.errors import ConfigError, LinkError
from swarm.net.credentials import credential_files, load_access_control
from swarm.net.netconfig import NetworkConfig
from swarm.net.transport import Transport, _Handle, _QueryHandler, _RawCallback

_log = logging.getLogger(__name__)

ZENOH_DEFAULT_PORT = 7447
"""The port zenohd listens on by default (its own default endpoint is tcp/[::]:7447)."""

#: How often a session retries its connect endpoints after losing them (zenoh's default
#: backs off to 4 s, so a member came back up to 4 s after its router did).
RECONNECT = {"period_init_ms": 200, "period_max_ms": 500, "period_increase_factor": 1.5}

_ZENOH_SOURCE = re.compile(r"\s+at\s+\S+\.rs:\d+\.?")


def zerror_text(err: Exception) -> str:
    """A ZError's text without the Rust source location, which says nothing to a user."""
    return _ZENOH_SOURCE.sub("", str(err)).strip()


def put_wall_time(stamp: zenoh.Timestamp | None) -> float | None:
    """A zenoh timestamp's time as UNIX seconds, or None (none, or unreadable)."""
    if stamp is None:
        return None
    try:
        # Its NTP64 counts from the UNIX epoch; a tenth of the time of a datetime.
        return stamp.get_time_as_ntp64().as_secs_f64()
    except AttributeError:  # a zenoh-python without them
        pass
    try:
        return stamp.get_time().timestamp()
    except (ValueError, OverflowError, OSError, zenoh.ZError):  # a peer's odd clock
        return None


def _receive_instrumentation() -> Any:
    """What a put passes so that the session receiving it stamps the sample's arrival (a
    RECEIVE record in its timestamp stack, zenoh >= 1.10, unstable there), or None
    where this zenoh has no such instrumentation."""
    builder = getattr(zenoh, "TimestampInstrumentationBuilder", None)
    if builder is None:
        return None
    try:
        return builder().set_receive(True).build()
    except (zenoh.ZError, AttributeError, TypeError):  # an API that changed shape
        return None


#: The RECEIVE instrumentation of every state put (None: this zenoh cannot ask for it).
RECEIVE_STAMP = _receive_instrumentation()
_RECEIVE = getattr(getattr(zenoh, "InterceptionPoint", None), "RECEIVE", None)
_DELETE = zenoh.SampleKind.DELETE


def arrival_wall_time(sample: zenoh.Sample) -> float | None:
    """When the sample reached this session (UNIX s): the last record of its timestamp
    stack, this session's RECEIVE (a router on the way records one before), or None
    (not asked for by its put, or unreadable)."""
    stack = getattr(sample, "timestamp_stack", None)
    if stack is None:
        return None
    try:
        record = stack.records[-1]
        if record.point != _RECEIVE or record.is_custom:
            return None
        return put_wall_time(record.timestamp())
    except (zenoh.ZError, AttributeError, IndexError):
        return None


#: zenoh's receiving runtimes handed over to its app thread (by default rx runs on two
#: threads, net, acc and app on one each): a received message then crosses fewer thread
#: hand-offs. tx keeps a thread of its own: on app's one worker, a router pushing a burst
#: of express messages (the plume server's 64 readings at once) into a peer's two-batch
#: queue could not drain it meanwhile, and dropped most of the burst (a test holds this).
#: RON, as zenoh reads ZENOH_RUNTIME (docs/benchmarks.md, issue 9's sixth pass).
LEAN_RUNTIME = ("(rx: (handover: app), acc: (handover: app), net: (handover: app), "
                "app: (worker_threads: 1))")


def prefer_lean_runtime() -> str:
    """Set ZENOH_RUNTIME to LEAN_RUNTIME unless the user set it; the value in force.

    zenoh reads the variable once, when the process first uses a runtime (its first
    session), so this is called before every open; child processes inherit it."""
    return os.environ.setdefault("ZENOH_RUNTIME", LEAN_RUNTIME)


def open_session(conf: zenoh.Config, failure: str) -> zenoh.Session:
    """zenoh.open(conf) on the lean runtime unless ZENOH_RUNTIME says otherwise
    (``prefer_lean_runtime``); LinkError "failure: reason" when it cannot open."""
    prefer_lean_runtime()
    try:
        return zenoh.open(conf)
    except zenoh.ZError as err:
        raise LinkError(f"{failure}: {zerror_text(err)}") from None


def tls_section(cfg: NetworkConfig, identity: str | None) -> dict:
    """transport/link/tls for mutual TLS from cfg.credentials as ``identity``.

    The same certificate serves to connect and to listen (a router's peers and
    clients check it against the swarm's CA and its host names)."""
    name = cfg.identity or identity
    if cfg.credentials is None:
        return {}
    if name is None:
        raise ConfigError("identity: credentials given but no identity to present "
                          "(--identity NAME, e.g. viewer)")
    ca, cert, key = credential_files(cfg.credentials, name)
    return {"root_ca_certificate": str(ca), "enable_mtls": True,
            "connect_certificate": str(cert), "connect_private_key": str(key),
            "listen_certificate": str(cert), "listen_private_key": str(key)}


#: Every session without a config file of its own turns zenoh's shared memory off. With
#: it on (zenoh's default), each member session on this host sends its messages over 3 kB
#: through a 16 MB /dev/shm pool of its own, which the router maps on the first such
#: message and never unmaps, not even once the session is gone: each router failover (a
#: mesh's kill -9) added 20 MB to the surviving router's RSS in `swarm bench chaos` (75
#: -> 95 -> 130 -> 160 MB), 65-78 MB a failover with 7 sessions each sending 4 kB twice a
#: second. Off, 6 such failovers left that router within 6.3 % of its start (73.7 -> 78.3
#: MB, TLS), a `swarm launch --routers 2`'s survivor gains 1.5 MB a failover (not 20),
#: and no session makes a pool (a killed member's stayed in /dev/shm, 16 MB each). The
#: sessions then send plain bytes, as they do across hosts; our messages are small.
SHARED_MEMORY = False


def to_zenoh_config(cfg: NetworkConfig, identity: str | None = None) -> zenoh.Config:
    """A zenoh.Config for ``cfg``: file first (if any), then the explicit fields on top.

    With cfg.credentials: mutual TLS as ``identity`` (cfg.identity wins), and for a
    router the access control of the credentials' acl.json5. Raises ConfigError."""
    if cfg.config_file is not None:
        try:
            conf = zenoh.Config.from_file(str(cfg.config_file))
        except zenoh.ZError as err:
            raise ConfigError(
                f"config_file: cannot load zenoh config {str(cfg.config_file)!r}: "
                f"{zerror_text(err)}"
            ) from None
    else:
        conf = zenoh.Config()
    items: list[tuple[str, str, Any]] = []
    if cfg.config_file is None or "mode" in cfg.model_fields_set:
        items.append(("mode", "mode", cfg.mode))
    if cfg.connect:
        items.append(("connect", "connect/endpoints", cfg.connect))
    if cfg.listen:
        items.append(("listen", "listen/endpoints", cfg.listen))
    items.append(("scouting_multicast", "scouting/multicast/enabled", cfg.scouting_multicast))
    if cfg.config_file is None:
        items.append(("connect", "connect/retry", RECONNECT))
    items.extend(cfg.link_settings())  # lease; a mesh's failover (swarm.net.netconfig)
    if cfg.config_file is None:
        items.append(("shared memory", "transport/shared_memory/enabled", SHARED_MEMORY))
    if cfg.credentials is not None:
        items.append(("credentials", "transport/link/tls", tls_section(cfg, identity)))
        if cfg.mode == "router":
            items.append(("credentials", "access_control", load_access_control(cfg.credentials)))
    for field, key, value in items:
        try:
            conf.insert_json5(key, json.dumps(value))
        except zenoh.ZError as err:
            raise ConfigError(f"{field}: zenoh rejected {value!r}: {zerror_text(err)}") from None
    return conf



# --------------------------------------------------------------------------- zenoh


class _ZenohToken:
    def __init__(self, token: Any) -> None:
        self._token = token

    def undeclare(self) -> None:
        self._token.undeclare()


#: Samples a pulled subscription's ring holds between two reads: the newest are kept, so
#: a reader that did not read for longer (an agent taking off) finds its neighbours'
#: newest states, those before them superseded unseen (not counted: only the newest
#: matters to it), and its first read stays short (16 states a neighbour, ~0.2 ms). At
#: 50 Hz it is 0.3 s of a neighbour's states; a token's history is one change.
PULL_RING_CAPACITY = 16


def _take_from_ring(ring: _Pulled | _Ring, limit: int,
                    drop: Callable[[str, str], None]) -> int:
    """Run up to limit samples that ring's subscriber holds through its on_sample, while
    ring.open; a sample whose handling raises, or a failed read, is dropped and counted
    (drop("callback_error", text)). Returns the samples taken."""
    taken = 0
    subscriber, on_sample = ring.subscriber, ring.on_sample
    while ring.open and taken < limit:
        try:
            sample = subscriber.try_recv()
        except zenoh.ZError as err:
            drop("callback_error", f"{ring.key_expr}: {zerror_text(err)}")
            return taken
        if sample is None:
            break
        taken += 1
        try:
            on_sample(sample)
        except Exception as err:  # noqa: BLE001 (one bad sample, not the reading thread)
            drop("callback_error", f"{ring.key_expr}: {err!r}")
    return taken


class _Pulled:
    """One pulled subscription: its zenoh subscriber (a RingChannel), what to run on each
    sample, and the table of the transport's pulled subscriptions it is in."""

    open = True  # read while declared (undeclare closes it, under the pump's lock)

    def __init__(self, subscriber: Any, on_sample: Callable[[zenoh.Sample], None],
                 key_expr: str, table: list[_Pulled], lock: threading.RLock) -> None:
        self.subscriber = subscriber
        self.on_sample = on_sample
        self.key_expr = key_expr
        self._table = table
        self._lock = lock

    def undeclare(self) -> None:
        # Under the pump's lock: a pump under way on another thread ends first, and no
        # later one calls try_recv on an undeclared subscriber.
        with self._lock:
            if self in self._table:
                self._table.remove(self)
            self.open = False  # a pass under way (its own callback undeclaring) stops
        self.subscriber.undeclare()


#: Samples a batched subscription's ring holds for its drainer; beyond, the oldest are
#: dropped (zenoh's RingChannel, which never blocks zenoh's own thread): 12 s of a
#: 64-agent swarm's states at 20 Hz, where the drainer takes them every 0.05 s.
BATCH_RING_CAPACITY = 16384


class _Ring:
    """One batched subscription: its zenoh subscriber (a RingChannel), what to run on
    each sample, and a lock held while its samples are delivered."""

    def __init__(self, subscriber: Any, on_sample: Callable[[zenoh.Sample], None],
                 key_expr: str) -> None:
        self.subscriber = subscriber
        self.on_sample = on_sample
        self.key_expr = key_expr
        self.lock = threading.RLock()  # re-entrant: a callback may close its own ring
        self.open = True


class _Drainer:
    """One thread that empties every batched subscription's ring every period_s (the
    shortest any subscription asked for) and runs its callback on each sample: one
    wake-up per period however many samples came, where a callback subscriber wakes
    zenoh's Python callback thread for each (at 1280 states/s, a recorder's CPU 6.7 %
    against 10.5 % in a raw test, docs/benchmarks.md).

    on_drop(reason, text) counts: ``callback_error`` (a sample's handling raised) and
    ``ring_full`` (a drain took a whole ring's worth: older samples may have been
    dropped by the ring)."""

    def __init__(self, period_s: float, on_drop: Callable[[str, str], None]) -> None:
        self.period_s = period_s
        self._on_drop = on_drop
        self._lock = threading.Lock()  # the table only, never held while delivering
        self._rings: dict[int, _Ring] = {}
        self._ids = itertools.count()
        self._wake = threading.Event()  # a shorter period, or the stop
        self._local = threading.local()  # .ring: the ring this thread delivers now
        self._stopped = False
        self.thread = threading.Thread(target=self._run, name="zenoh-drain", daemon=True)
        self.thread.start()

    def add(self, ring: _Ring, period_s: float) -> int:
        with self._lock:
            n = next(self._ids)
            self._rings[n] = ring
            if period_s < self.period_s:
                self.period_s = period_s
                self._wake.set()  # the thread waits on the old, longer period
            return n

    def remove(self, n: int) -> None:
        """Deliver what ring n still holds, then forget it; its callback is not running
        when this returns (on another thread). Called from that ring's own callback, it
        delivers no more. It waits for a delivery of that ring under way on another
        thread: do not call it holding a lock that ring's callback takes."""
        with self._lock:
            ring = self._rings.pop(n, None)
        if ring is None:
            return
        with ring.lock:
            if ring.open and getattr(self._local, "ring", None) is not ring:
                self._empty(ring)
            ring.open = False

    def drain(self) -> None:
        """Deliver what every ring holds now."""
        with self._lock:
            rings = list(self._rings.values())
        for ring in rings:
            with ring.lock:
                self._empty(ring)

    def _empty(self, ring: _Ring) -> None:
        outer, self._local.ring = getattr(self._local, "ring", None), ring
        try:
            self._deliver(ring)
        finally:
            self._local.ring = outer

    def _deliver(self, ring: _Ring) -> None:
        # At most a ring's worth per pass: all it held when the pass began (it holds no
        # more), and never a pass without end while its publishers outpace the delivery
        # (a flush before the recorder's last look waited for ever on a loaded host).
        taken = _take_from_ring(ring, BATCH_RING_CAPACITY, self._on_drop)
        if taken >= BATCH_RING_CAPACITY:
            self._on_drop("ring_full", f"{ring.key_expr}: {taken} samples in one drain; "
                          "older ones may have been dropped")

    def _run(self) -> None:
        while True:
            self._wake.wait(self.period_s)
            self._wake.clear()
            if self._stopped:
                return
            self.drain()

    def stop(self) -> None:
        self._stopped = True
        self._wake.set()
        if self.thread is not threading.current_thread():
            self.thread.join(5.0)


class _BatchedSubscriber:
    """A subscriber whose samples the drainer delivers; undeclare stops that first."""

    def __init__(self, ring: _Ring, drainer: _Drainer, n: int) -> None:
        self._ring = ring
        self._drainer = drainer
        self._n = n

    def undeclare(self) -> None:
        self._drainer.remove(self._n)
        self._ring.subscriber.undeclare()


#: Transports not yet closed, closed at interpreter exit (_close_left_open).
_OPEN: weakref.WeakSet[ZenohTransport] = weakref.WeakSet()


def _close_left_open() -> None:
    """Close every transport still open, before Python joins its threads at exit: a
    subscriber's callback thread (zenoh's, not a daemon) ends only when the subscriber
    goes, so a script that never closed its transport would wait at exit for ever."""
    for transport in list(_OPEN):
        try:
            transport.close()
        except Exception as err:  # noqa: BLE001 (exiting: say it, close the others)
            _log.warning("closing a zenoh transport at exit failed: %r", err)


# threading's own exit hook runs before the non-daemon threads are joined (atexit runs
# after, too late); CPython has had it since 3.9, where concurrent.futures uses it.
_register_at_thread_exit = getattr(threading, "_register_atexit", None)
if _register_at_thread_exit is not None:
    _register_at_thread_exit(_close_left_open)


class ZenohTransport(Transport):
    """``Transport`` over an Eclipse Zenoh session.

    network: how to join (see ``NetworkConfig``); its ``swarm`` is the key prefix.
    session: an already open session to use instead (not closed by ``close()``).
    express: send states and sensor readings without batching (lower latency).

    Opening is all or nothing: if a declaration fails, the session is closed and
    LinkError raised. Use as a context manager.
    """

    def __init__(
        self,
        network: NetworkConfig,
        *,
        session: zenoh.Session | None = None,
        express: bool = True,
        reset_after_s: float = 2.0,
        watch_all_alive: bool = True,
        identity: str | None = None,
    ) -> None:
        super().__init__(network.swarm, reset_after_s=reset_after_s,
                         watch_all_alive=watch_all_alive)
        self.network = network
        self._express = express
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._drainer: _Drainer | None = None  # started by the first batched subscription
        # Pulled subscriptions, liveliness apart and emptied first (a restart is known
        # before its states are judged); the lock is held while they are emptied.
        self._pump_lock = threading.RLock()
        self._pulled_alive: list[_Pulled] = []
        self._pulled_data: list[_Pulled] = []
        self._owns_session = session is None
        if session is None:
            session = open_session(
                to_zenoh_config(network, identity),
                f"cannot open zenoh session (mode {network.mode}, "
                f"connect {network.connect}, listen {network.listen})")
        self._session = session
        try:
            self._start()
        except Exception:
            self._closed = True
            if self._owns_session:
                self._session.close()
            raise
        _OPEN.add(self)

    @property
    def session(self) -> zenoh.Session:
        return self._session

    def _publisher(self, key: str) -> zenoh.Publisher:
        with self._lock:
            pub = self._publishers.get(key)
        if pub is None:
            pub = self._session.declare_publisher(key, express=self._express)
            with self._lock:
                # Another thread may have declared it meanwhile; keep one.
                existing = self._publishers.setdefault(key, pub)
            if existing is not pub:
                pub.undeclare()
                pub = existing
        return pub

    def _undeclare(self, handle: _Handle) -> None:
        try:
            handle.undeclare()
        except zenoh.ZError as err:  # the session may already be gone; nothing to undo
            _log.debug("undeclare failed: %s", zerror_text(err))

    def _raw_put(self, key: str, data: bytes) -> None:
        try:
            # Stamped with the session's clock, so a receiver can tell the network's share
            # of a message's age from the sender's (0.2 us, 24 bytes on the wire).
            self._publisher(key).put(data, timestamp=self._session.new_timestamp())
        except zenoh.ZError as err:
            raise LinkError(f"put on {key} failed: {zerror_text(err)}") from None

    def _raw_put_state(self, key: str, data: bytes) -> None:
        """A state's put also asks each session receiving it to stamp its arrival
        (``arrival_wall_time``): a receiver that takes it in at its tick can still tell
        the network's share of its age."""
        if RECEIVE_STAMP is None:
            self._raw_put(key, data)
            return
        try:
            self._publisher(key).put(data, timestamp=self._session.new_timestamp(),
                                     timestamp_instrumentation=RECEIVE_STAMP)
        except zenoh.ZError as err:
            raise LinkError(f"put on {key} failed: {zerror_text(err)}") from None

    def _raw_subscribe(self, key_expr: str, callback: _RawCallback,
                       timed: bool = False, batch_s: float | None = None,
                       pulled: bool = False) -> _Handle:
        # A key without wildcards is every sample's key: not read back from each one.
        fixed = None if "*" in key_expr else key_expr

        def on_sample(sample: zenoh.Sample) -> None:
            key = fixed or str(sample.key_expr)
            if sample.kind == _DELETE:
                callback(key, None)
            elif timed and self.latency_clock is not None:
                # The stamps are read only while latencies are measured (2 us a sample).
                callback(key, sample.payload.to_bytes(), put_wall_time(sample.timestamp),
                         arrival_wall_time(sample))
            else:
                callback(key, sample.payload.to_bytes())

        if pulled:
            return self._declare_pulled(
                lambda: self._session.declare_subscriber(
                    key_expr, zenoh.handlers.RingChannel(PULL_RING_CAPACITY)),
                on_sample, key_expr, self._pulled_data, "subscribe to")
        try:
            if batch_s is None:
                return self._session.declare_subscriber(key_expr, on_sample)
            subscriber = self._session.declare_subscriber(
                key_expr, zenoh.handlers.RingChannel(BATCH_RING_CAPACITY))
        except zenoh.ZError as err:
            raise LinkError(f"cannot subscribe to {key_expr}: {zerror_text(err)}") from None
        ring = _Ring(subscriber, on_sample, key_expr)
        with self._lock:
            closed = self._closed
            if not closed and self._drainer is None:
                self._drainer = _Drainer(batch_s, self._drop)
            drainer = self._drainer
        if closed or drainer is None:  # closed meanwhile: no thread started after it
            self._undeclare(subscriber)
            raise LinkError(f"{type(self).__name__} is closed")
        return _BatchedSubscriber(ring, drainer, drainer.add(ring, batch_s))

    def _declare_pulled(self, declare: Callable[[], Any],
                        on_sample: Callable[[zenoh.Sample], None], key_expr: str,
                        table: list[_Pulled], what: str) -> _Pulled:
        try:
            subscriber = declare()
        except zenoh.ZError as err:
            raise LinkError(f"cannot {what} {key_expr}: {zerror_text(err)}") from None
        pulled = _Pulled(subscriber, on_sample, key_expr, table, self._pump_lock)
        with self._pump_lock:
            table.append(pulled)
        return pulled

    def _pump(self) -> None:
        """Run what every pulled subscription holds through its callback, liveliness
        first, each ring at most one ring's worth (all it held when its turn came: a
        publisher that outpaces the reader cannot keep it reading)."""
        with self._pump_lock:
            if self._closed:
                return
            for pulled in (*self._pulled_alive, *self._pulled_data):
                self._empty(pulled)

    def _empty(self, pulled: _Pulled) -> None:
        _take_from_ring(pulled, PULL_RING_CAPACITY, self._drop)

    def flush(self) -> None:
        """Deliver now what batched subscriptions hold (e.g. before a recorder's last
        look): what arrived up to this call is delivered when it returns."""
        with self._lock:
            drainer = None if self._closed else self._drainer
        # From a callback the drain runs, the rest of its pass delivers what is left.
        if drainer is not None and threading.current_thread() is not drainer.thread:
            drainer.drain()

    def _raw_token(self, key: str) -> _Handle:
        try:
            return _ZenohToken(self._session.liveliness().declare_token(key))
        except zenoh.ZError as err:
            raise LinkError(f"cannot declare liveliness token {key}: {zerror_text(err)}") from None

    def _raw_alive_subscribe(self, key_expr: str, callback: Callable[[str, bool], None],
                             pulled: bool = False) -> _Handle:
        def on_sample(sample: zenoh.Sample) -> None:
            callback(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)

        if pulled:
            return self._declare_pulled(
                lambda: self._session.liveliness().declare_subscriber(
                    key_expr, zenoh.handlers.RingChannel(PULL_RING_CAPACITY), history=True),
                on_sample, key_expr, self._pulled_alive, "subscribe to liveliness")
        try:
            return self._session.liveliness().declare_subscriber(key_expr, on_sample, history=True)
        except zenoh.ZError as err:
            raise LinkError(
                f"cannot subscribe to liveliness {key_expr}: {zerror_text(err)}"
            ) from None

    def _raw_queryable(self, key_expr: str, handler: _QueryHandler) -> _Handle:
        def on_query(query: zenoh.Query) -> None:
            try:
                payload = None if query.payload is None else query.payload.to_bytes()
                ok, data = handler(payload)
                if ok:
                    query.reply(query.key_expr, data)
                else:
                    query.reply_err(data)
            except zenoh.ZError as err:  # e.g. the querier is gone: nothing to answer
                self._drop("reply_failed", f"{key_expr}: {zerror_text(err)}")

        try:
            return self._session.declare_queryable(key_expr, self._guarded(key_expr, on_query))
        except zenoh.ZError as err:
            raise LinkError(f"cannot declare queryable {key_expr}: {zerror_text(err)}") from None

    def _raw_get(self, key: str, payload: bytes, timeout_s: float) -> list[tuple[bool, bytes]]:
        out: list[tuple[bool, bytes]] = []
        try:
            for reply in self._session.get(key, payload=payload, timeout=timeout_s):
                if reply.ok is not None:
                    out.append((True, reply.ok.payload.to_bytes()))
                elif reply.err is not None:
                    out.append((False, reply.err.payload.to_bytes()))
        except zenoh.ZError as err:
            raise LinkError(f"query on {key} failed: {zerror_text(err)}") from None
        return out

    def _raw_matching(self, key: str, timeout_s: float) -> bool:
        pub = self._publisher(key)
        matched = threading.Event()

        def on_status(status: zenoh.MatchingStatus) -> None:
            if status.matching:
                matched.set()

        listener = pub.declare_matching_listener(on_status)
        try:
            # Publisher.matching_status is a MatchingStatus object (always truthy): read
            # .matching. Checked after declaring the listener so no change is missed.
            if pub.matching_status.matching:
                return True
            return matched.wait(timeout_s)
        finally:
            listener.undeclare()

    def _raw_close(self) -> None:
        with self._lock:
            publishers = list(self._publishers.values())
            self._publishers.clear()
            drainer, self._drainer = self._drainer, None
        _OPEN.discard(self)
        if drainer is not None:  # its subscriptions are undeclared already
            drainer.stop()
        for pub in publishers:
            self._undeclare(pub)
        if self._owns_session:
            self._session.close()




__all__ = [
    "BATCH_RING_CAPACITY",
    "LEAN_RUNTIME",
    "PULL_RING_CAPACITY",
    "RECEIVE_STAMP",
    "RECONNECT",
    "ZENOH_DEFAULT_PORT",
    "ZenohTransport",
    "arrival_wall_time",
    "open_session",
    "prefer_lean_runtime",
    "put_wall_time",
    "tls_section",
    "to_zenoh_config",
    "zerror_text",
]
