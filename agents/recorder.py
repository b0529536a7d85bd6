"""The recorder process: every message of the run into an MCAP log.

Subscribes to ``fleet/{run}/**`` and writes each payload unchanged, with
``log_time`` = its arrival (wall ns); the sender's stamp and seq are in the
payload's header. It writes through the log writer it is given (the run's:
:class:`fleet.log.writer.McapLogWriter`, zstd chunks) and closes a chunk
every ``flush_period`` seconds, so a SIGKILL loses at most about that much;
SIGINT/SIGTERM finalize the log, and so
does the end of the run (the world's ``finished``), after :data:`LINGER` s for
the last messages. Only messages of its own run instance are written.
Ten times a second it also writes the fleet's frames and 3D scene in
Foxglove's own schemas (:mod:`fleet.foxglove.scene`) from the latest poses.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import TYPE_CHECKING

from agents.common import Heartbeater, RunWatch, Stop, heartbeater
from bus import keys
from bus.base import Bus
from bus.clock import Clock
from bus.codec import instance_test
from bus.link import Sender
from bus.messages import COMPID_RECORDER, RECORDER_SYSID
from fleet.config import FleetConfig
from fleet.foxglove.scene import SCENE_PERIOD, SceneBuilder
from fleet.log import LogWriter

if TYPE_CHECKING:  # only a process under [ros2] loads the ROS 2 type store
    from bus.ros2.node import Node

ROUTES_KEPT = 1 << 16  # keys whose parse the recorder keeps (a run has a few per process)
LINGER = 1.0  # s of wall time it keeps recording after the world finished: the last decisions and reports


class _Route:
    """How the recorder files one key: whose heartbeat or pose it is, if either (None otherwise)."""

    __slots__ = ("heartbeat_of", "pose_of")

    def __init__(self, heartbeat_of: str | None, pose_of: str | None) -> None:
        self.heartbeat_of = heartbeat_of
        self.pose_of = pose_of


@dataclass
class RecorderStats:
    written: int = 0
    skipped: int = 0  # keys that are not fleet keys (no schema to file them under)
    foreign: int = 0  # another run instance's messages, or no readable header


class RecorderAgent:
    """Writes what it hears to an injected log writer, over an injected bus and clock (it closes the writer)."""

    def __init__(
        self, config: FleetConfig, bus: Bus, clock: Clock, writer: LogWriter, flush_period: float = 0.5, instance: int = 0,
        ros2: Node | None = None,
    ) -> None:
        self.config = config
        self.instance = instance
        self.bus = bus
        self.clock = clock
        self.flush_period = flush_period
        self.writer = writer
        self.writer.add_config(config)
        self.writer.flush()
        # a run has a few keys per process: each parsed once into what filing it needs (bounded, so that junk
        # keys cannot grow it); at 100 000 msg/s every step of this callback counts
        self._routes: dict[str, _Route] = {}
        self._wall_ns = clock.wall_ns
        self._monotonic = clock.monotonic
        self._ours = instance_test(instance)  # this run instance's messages, read from the bytes
        self._lock = threading.Lock()  # the writer and the counts, shared with the bus's callback thread
        self._closed = False
        self._next_flush = clock.monotonic() + flush_period
        self.heard: set[str] = set()  # processes whose heartbeats are in the log
        self.stats = RecorderStats()
        sender = Sender(RECORDER_SYSID, COMPID_RECORDER, clock.wall_ns(), instance)
        self.heart: Heartbeater = heartbeater(bus, config.run.name, keys.RECORDER, "recorder", sender, clock)
        self.ros2 = ros2  # [ros2]: on the graph (its token), with no topics
        self.watch = RunWatch(config.run.name, clock, instance)
        self.ended = ""
        # Foxglove's own schemas, from the latest pose of each vertex (kept raw here, decoded 10 times a second)
        self.scene = SceneBuilder(config)
        self._latest_pose: dict[str, bytes] = {}
        self._next_scene = clock.monotonic() + SCENE_PERIOD
        bus.subscribe(keys.everything(config.run.name), self._on_message)

    def _on_message(self, key: str, payload: bytes) -> None:
        """Bus callback: file the message at once.

        The recorder's bus runs it on a Python thread of the subscription's,
        fed by a queue that Zenoh fills without the GIL (``callbacks="queue"``),
        so the work here does not hold up the network. Handing each
        message to the main thread instead (as before) cost the loss of bursts
        at 100 000 msg/s: while the main thread wrote a batch, holding the GIL,
        the callback thread got it back once per switch interval (5 ms) and
        the transport's queues overflowed.
        """
        arrival = self._wall_ns()
        route = self._routes.get(key)
        if route is None:
            route = self._route(key)
            if route is None:
                with self._lock:
                    self.stats.skipped += 1
                return
        ours = self._ours(payload)
        with self._lock:
            if not ours:
                self.stats.foreign += 1
                return
            if self._closed:
                return
            if route.heartbeat_of is not None:
                self.heard.add(route.heartbeat_of)
                if route.heartbeat_of == keys.WORLD:
                    self.watch.on_payload(key, payload)
            self.writer.write_raw(key, payload, arrival)
            if route.pose_of is not None:
                self._latest_pose[route.pose_of] = payload
            self.stats.written += 1
            self.heart.rates.rx += 1
            # flushed here, on the thread that writes: from the main thread, the GIL and lock hand-offs
            # around a flush stalled this thread long enough to lose bursts at 100 000 msg/s
            now = self._monotonic()
            if now >= self._next_flush:
                self.writer.flush()
                self._next_flush = now + self.flush_period

    def _route(self, key: str) -> _Route | None:
        """What filing a message of `key` needs (None: not a fleet key), kept for the next ones."""
        try:
            topic = keys.parse(key)
        except ValueError:
            return None
        route = _Route(topic.vehicle if topic.kind == "heartbeat" else None, topic.vehicle if topic.kind == "pose" else None)
        if len(self._routes) < ROUTES_KEPT:
            self._routes[key] = route
        return route

    def run(self, stop: Stop) -> RecorderStats:
        """Record until `stop` is set or :data:`LINGER` s after the run ended; then finalize."""
        linger_until: float | None = None
        try:
            self.heart.beat(0.0, "recording", self.bus.subscriptions)
            while not stop.is_set():
                if linger_until is None and self.watch.ended():
                    self.ended = self.watch.ended()
                    linger_until = self.clock.monotonic() + LINGER
                if linger_until is not None and self.clock.monotonic() >= linger_until:
                    break
                self.clock.sleep(0.02)
                if self.clock.monotonic() >= self._next_scene:
                    self.write_scene()
                if self.clock.monotonic() >= self._next_flush:
                    self.flush()  # no message has come to do it for a whole period: the tail
                if self.heart.due():
                    with self._lock:
                        written, heard = self.stats.written, sorted(self.heard)
                    self.heart.beat(0.0, f"recording: {written} messages", self.bus.subscriptions, heard=heard)
        finally:
            self.close()
        return self.stats

    def write_scene(self) -> None:
        """The fleet's frames and 3D scene as of the latest poses, at the current wall time."""
        with self._lock:
            latest, self._latest_pose = self._latest_pose, {}
        # built outside the lock (only this thread uses the builder): the bus's callback thread keeps writing meanwhile
        now = self.clock.wall_ns()
        payloads = self.scene.messages_from_poses(latest, now)
        with self._lock:
            if not self._closed:
                for topic, payload in payloads:
                    self.writer.write_foxglove(topic, payload, now)
        self._next_scene = self.clock.monotonic() + SCENE_PERIOD

    def flush(self) -> None:
        """Close the writer's open chunk: what a kill can lose is what came after."""
        with self._lock:
            self.writer.flush()
            self._next_flush = self.clock.monotonic() + self.flush_period

    def close(self) -> None:
        """Finish the log; messages arriving later are dropped (safe to call twice)."""
        with self._lock:
            if not self._closed:
                self._closed = True
                self.writer.close()


def run(config: FleetConfig, bus: Bus, clock: Clock, stop: Stop, writer: LogWriter, instance: int = 0) -> RecorderStats:
    """Record until `stop` is set or the run ends, then finalize the log."""
    return RecorderAgent(config, bus, clock, writer, instance=instance).run(stop)
