"""The real bus: a Zenoh session (the only module that imports zenoh)."""

from __future__ import annotations

import json
import os
import re
import threading
from collections.abc import Callable

import zenoh

from bus.base import BusError, Callback, ReplyCallback, Server
from bus.settings import ROUTER_DATA_QUEUE_BATCHES, BusSettings

_IN_USE = re.compile(r"listener bound to (\S+?):\s.*Address already in use")
_UNREACHABLE = re.compile(r"Unable to connect to any of")


def describe_open_error(error: Exception, settings: BusSettings) -> str:
    """A one-line reason for a failed ``zenoh.open``, naming the endpoint."""
    text = str(error)
    in_use = _IN_USE.search(text)
    if in_use:
        return f"cannot listen on {in_use.group(1)}: the address is in use (another fleet run or router?); choose another with --hub"
    if _UNREACHABLE.search(text):
        return f"cannot reach {', '.join(settings.connect)}: no router or world answers there"
    return f"cannot open the Zenoh session: {text.split(' at /')[0]}"


ACCESS_CONTROL_LOG = "zenoh::net::routing::interceptor::access_control=trace"


_ANSI = re.compile(r"\x1b\[[0-9;]*m")


def _kept(line: str) -> bool:
    """Of the access control's trace, what an operator reads: its denials (and the permission caching that tells
    an evaluation from a message); every line of another level."""
    return " TRACE " not in line or "is unauthorized to" in line or "caching permissions for" in line


def _filter_output(fd: int, keep: Callable[[str], bool]) -> None:
    """Pass what this process writes on `fd` (zenoh's Rust log writes on standard output) through `keep`, as plain text."""
    read_end, write_end = os.pipe()
    target = os.dup(fd)
    os.dup2(write_end, fd)
    os.close(write_end)

    def pump() -> None:
        with os.fdopen(read_end, "r", errors="replace") as lines, os.fdopen(target, "w") as out:
            for line in lines:
                plain = _ANSI.sub("", line)
                if keep(plain):
                    out.write(plain)
                    out.flush()

    threading.Thread(target=pump, name="log-filter", daemon=True).start()


def log_access_denials() -> None:
    """Log what a router's access control denies, in plain text (its allowed decisions, most of its trace, are left
    out); RUST_LOG overrides the level."""
    if "RUST_LOG" not in os.environ:
        _filter_output(1, _kept)
    zenoh.init_log_from_env_or(ACCESS_CONTROL_LOG)


def zenoh_config(settings: BusSettings) -> zenoh.Config:
    """A ``zenoh.Config`` from :class:`BusSettings`."""
    if settings.zenoh_json is not None:
        return zenoh.Config.from_json5(settings.zenoh_json)
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps(settings.mode))
    config.insert_json5("scouting/multicast/enabled", json.dumps(settings.multicast))
    config.insert_json5("listen/endpoints", json.dumps(list(settings.listen)))
    config.insert_json5("connect/endpoints", json.dumps(list(settings.connect)))
    if settings.mode == "router":  # a deeper data queue on each link: it forwards everyone's messages (see the constant)
        config.insert_json5("transport/link/tx/queue/size/data", str(ROUTER_DATA_QUEUE_BATCHES))
    if settings.mode == "client":
        # keep trying for a while instead of failing when the router is not up yet
        config.insert_json5("connect/timeout_ms", str(int(settings.connect_timeout * 1000)))
    return config


RUNTIME_VARIABLE = "ZENOH_RUNTIME"
# Zenoh's receiving, accepting and network tasks on its application runtime's one worker thread; the
# transmitting runtime keeps its own, so that a put which must wait for the queue (a blocking query or
# reply under congestion) waits for a thread that is free to drain it. Zenoh's default adds two
# receiving workers and two more runtimes, and each message crossed more threads: one worker made a
# round trip through a vehicle faster and the vehicles cheaper (benchmarks/RESULTS.md, "Why the code is as it is").
FLEET_RUNTIME = "(rx: (handover: app), acc: (handover: app), net: (handover: app))"


def use_fleet_runtime() -> str:
    """Give Zenoh fleet's runtime layout unless the environment names one; returns the one in force.

    Zenoh reads ``ZENOH_RUNTIME`` (RON) once, when its first session opens, for the whole
    process, and processes started later inherit it. ``ZENOH_RUNTIME='()'`` keeps Zenoh's
    own defaults.
    """
    if not os.environ.get(RUNTIME_VARIABLE):  # empty counts as unset: Zenoh cannot parse it
        os.environ[RUNTIME_VARIABLE] = FLEET_RUNTIME
    return os.environ[RUNTIME_VARIABLE]


CALLBACKS = ("thread", "transport", "queue")
# samples a "queue" subscription holds while its thread is busy: at 100 000 msg/s, 650 ms of them (the recorder's
# bench at that rate, in turns: lossless in 6 runs of 6 against 5 of 6 with 16 384). What it holds when killed
# would have been dropped at the sender without it
QUEUE_CAPACITY = 65536


def _drain(handler: zenoh.Handler, on_sample: Callable[[zenoh.Sample], None]) -> None:
    """A "queue" subscription's thread: the samples Zenoh queued, in order, until the subscription ends."""
    while True:
        try:
            sample = handler.recv()  # waits without the GIL
        except zenoh.ZError:  # undeclared: the channel is closed, and empty
            return
        on_sample(sample)


class ZenohBus:
    """:class:`bus.base.Bus` over a Zenoh session.

    Publishers are declared once per key and kept; subscriber handles are
    kept until :meth:`unsubscribe` or the end of the bus (an undeclared
    handle stops delivery).

    Parameters
    ----------
    settings : BusSettings
    callbacks : {"thread", "transport", "queue"}
        Where subscription callbacks run. ``"thread"`` (zenoh-python's
        default): each subscription gets a Python thread of its own, fed by a
        queue, so a slow callback holds up nothing. ``"transport"``: on
        Zenoh's receiving thread itself (zenoh-python's ``indirect=False``,
        marked unstable there): no hand-off to another thread, and no thread
        per subscription; a callback then holds up its link while it runs, and
        under overload the transport drops instead of queueing. Vehicles use it
        (their handling is short, and stale samples are worth nothing): at
        N = 100 on two cores they missed fewer world ticks with it.
        ``"queue"``: Zenoh's receiving thread puts each sample into a bounded
        queue of the subscription's (:data:`QUEUE_CAPACITY` samples, zenoh's
        ``FifoChannel``), which needs no GIL, and a Python thread of the
        subscription's takes them from it in order. A callback that stalls
        (the GIL held elsewhere, a chunk being compressed) holds up nothing
        until the queue is full. The recorder uses it: under a heavy load it
        loses nothing where ``"thread"`` loses messages (benchmarks/RESULTS.md).
    """

    def __init__(self, settings: BusSettings, callbacks: str = "thread") -> None:
        if callbacks not in CALLBACKS:
            raise ValueError(f"callbacks must be one of {', '.join(CALLBACKS)}, got {callbacks!r}")
        self.settings = settings
        self.callbacks = callbacks
        use_fleet_runtime()  # before the process's first session: Zenoh reads it once
        try:
            self._session = zenoh.open(zenoh_config(settings))
        except zenoh.ZError as error:
            raise BusError(describe_open_error(error, settings)) from None
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._subscribers: list[tuple[str, zenoh.Subscriber]] = []
        self._queryables: list[zenoh.Queryable] = []
        self._tokens: list[zenoh.LivelinessToken] = []
        self._drains: list[threading.Thread] = []  # the "queue" subscriptions' threads
        self._lock = threading.Lock()
        # puts and close() exclude each other: an undeclare while another thread is inside put() fails
        # ("Already borrowed"), and a put after close must be dropped, not raised, in a late callback
        self._publish_lock = threading.Lock()
        self._closed = False

    def advertise(self, key: str) -> None:
        """Declare the publisher of `key` now: its declaration took 10-200 us at the first put (the world's
        first tick at N = 100 sent its poses in 12 ms, the later ones in 0.7 ms)."""
        with self._publish_lock:
            if not self._closed and not self.settings.secured:
                self._publisher(key)

    def _publisher(self, key: str) -> zenoh.Publisher:
        """The declared publisher of `key` (under the publish lock)."""
        publisher = self._publishers.get(key)
        if publisher is None:
            publisher = self._session.declare_publisher(key)
            self._publishers[key] = publisher
        return publisher

    def publish(self, key: str, payload: bytes, attachment: bytes | None = None) -> None:
        with self._publish_lock:
            if self._closed:
                return
            if self.settings.secured:
                # through a router's access control (zenoh 1.10), a declared publisher's puts after the first
                # are denied (its later messages no longer match the rules); the session's own put passes
                self._session.put(key, payload, attachment=attachment)
                return
            self._publisher(key).put(payload, attachment=attachment)

    def declare_token(self, key: str) -> None:
        with self._publish_lock:
            if not self._closed:
                self._tokens.append(self._session.liveliness().declare_token(key))

    @property
    def session_id(self) -> str:
        return str(self._session.info.zid())

    def subscribe(self, key: str, callback: Callback) -> None:
        def on_sample(sample: zenoh.Sample) -> None:
            callback(str(sample.key_expr), sample.payload.to_bytes())

        if self.callbacks == "queue":
            with self._lock:
                subscriber = self._session.declare_subscriber(key, zenoh.handlers.FifoChannel(QUEUE_CAPACITY))
                self._subscribers.append((key, subscriber))
                # from the handler, not the subscriber: a thread waiting in the subscriber's recv() borrows it,
                # and its undeclare would then fail ("Already borrowed")
                drain = threading.Thread(target=_drain, args=(subscriber.handler, on_sample), name=f"fleet queue {key}", daemon=True)
                self._drains = [*(thread for thread in self._drains if thread.is_alive()), drain]
            drain.start()
            return
        handler = zenoh.handlers.Callback(on_sample, indirect=False) if self.callbacks == "transport" else on_sample
        with self._lock:
            self._subscribers.append((key, self._session.declare_subscriber(key, handler)))

    def unsubscribe(self, key: str) -> None:
        with self._lock:
            if self._closed:  # close() undeclared them all
                return
            gone = [subscriber for subscribed, subscriber in self._subscribers if subscribed == key]
            self._subscribers = [(subscribed, subscriber) for subscribed, subscriber in self._subscribers if subscribed != key]
        for subscriber in gone:  # outside the lock: undeclaring waits for a running callback
            subscriber.undeclare()

    def serve(self, key: str, server: Server) -> None:
        def on_query(query: zenoh.Query) -> None:
            request = query.payload.to_bytes() if query.payload is not None else b""
            query.reply(query.key_expr, server(request))

        with self._lock:
            self._queryables.append(self._session.declare_queryable(key, on_query))

    def ask(self, key: str, payload: bytes, on_reply: ReplyCallback, timeout: float = 1.0) -> None:
        def on_answer(reply: zenoh.Reply) -> None:
            if reply.ok is not None:
                on_reply(reply.ok.payload.to_bytes())

        # on Zenoh's own thread: given a plain function, zenoh-python starts a Python thread for every get
        # and waits for it to start, a stall of milliseconds on a loaded machine, with the caller's locks held
        self._session.get(key, zenoh.handlers.Callback(on_answer, indirect=False), payload=payload, timeout=timeout)

    @property
    def secured(self) -> bool:
        return self.settings.secured

    @property
    def subscriptions(self) -> tuple[str, ...]:
        return tuple(key for key, _subscriber in self._subscribers)

    def peers(self) -> int:
        """Number of Zenoh peers and routers this session is connected to."""
        info = self._session.info
        return len(list(info.peers_zid())) + len(list(info.routers_zid()))

    def close(self) -> None:
        with self._publish_lock:
            if self._closed:
                return
            self._closed = True
            for publisher in self._publishers.values():
                publisher.undeclare()
            for token in self._tokens:
                token.undeclare()
        # outside the lock: undeclaring a subscriber waits for its running callback, which may be publishing
        with self._lock:
            subscribers = list(self._subscribers)  # kept: `subscriptions` still names them
        for _key, subscriber in subscribers:
            subscriber.undeclare()
        for queryable in self._queryables:
            queryable.undeclare()
        for drain in self._drains:  # each ends once its queue, closed now, is empty
            if drain is not threading.current_thread():
                drain.join(timeout=10)
        try:
            self._session.close()
        except zenoh.ZError:  # a close that times out (peers already gone) is no failure of the process
            pass

    def __enter__(self) -> ZenohBus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
