"""The live view: a run served to Foxglove over its WebSocket protocol.

``fleet up CONFIG --foxglove [HOST:]PORT`` starts this as a process of its own
(role ``foxglove``), so that its work never competes with a vehicle's thread.
It advertises every channel of the run at once and serves, through
foxglove-sdk's WebSocket server (not a hand-made one):

- every fleet topic as it is, JSON with the message's JSON Schema (the log's
  channels);
- ten times a second, the frames and the 3D scene in Foxglove's own schemas,
  JSON with Foxglove's JSON Schemas (:mod:`fleet.foxglove.scene`), from the
  latest poses.

It hears only what its clients take: a fleet topic is subscribed on the bus
while a client subscribes to its channel, and the poses while one takes the
frames or the scene. With no client it adds nothing to the fleet's traffic.

``fleet replay RUN.mcap --foxglove`` serves a log the same way
(:func:`serve_log`): every channel of the log with its own schema, at the
log's pace. Messages of other run instances are not served.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING

import foxglove
from pydantic import ValidationError

from agents.common import RunWatch, Stop
from bus import keys
from bus.base import Bus
from bus.clock import Clock
from bus.codec import header_instance
from fleet.config import FleetConfig
from fleet.foxglove.scene import SCENE_PERIOD, SceneBuilder
from fleet.log.writer import foxglove_channel, json_channel

if TYPE_CHECKING:  # only a process under [ros2] loads the ROS 2 type store
    from bus.ros2.node import Node

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8765
NO_INSTANCE = -1  # a view not yet told its run's instance serves nothing (instances are >= 0)


def parse_address(text: str) -> tuple[str, int]:
    """``[HOST:]PORT`` as ``(host, port)`` (host 127.0.0.1 when left out); ValueError names what is wrong."""
    host, _, port_text = text.rpartition(":")
    host = host.strip("[]") or DEFAULT_HOST
    try:
        port = int(port_text)
    except ValueError:
        raise ValueError(f"--foxglove: '{text}' is not [HOST:]PORT (e.g. 8765 or 0.0.0.0:8765)") from None
    if not 0 <= port <= 65535:
        raise ValueError(f"--foxglove: port {port} is not in 0..65535")
    return host, port


@dataclass
class ViewStats:
    served: int = 0  # fleet messages passed on
    scenes: int = 0  # frames-and-scene pairs sent
    foreign: int = 0  # other runs' messages, or no readable header
    skipped: int = 0  # keys that are not fleet keys


class FoxgloveView:
    """Serves what it hears on a foxglove-sdk WebSocket server at ``host:port``.

    It is the server's listener too: clients' subscriptions decide what it
    subscribes to on `bus` (:meth:`on_subscribe`, :meth:`on_unsubscribe`).
    """

    def __init__(self, config: FleetConfig, bus: Bus, clock: Clock, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT,
                 instance: int = 0, ros2: Node | None = None) -> None:
        self.config = config
        self.bus = bus
        self.clock = clock
        self.instance = instance
        self.context = foxglove.Context()
        self.scene = SceneBuilder(config)
        self.stats = ViewStats()
        self.ros2 = ros2  # [ros2]: on the graph (its token), with no topics
        self._channels: dict[str, foxglove.Channel] = {}
        self._schemas: dict[str, foxglove.Schema] = {}
        self._latest_pose: dict[str, bytes] = {}
        self._lock = threading.Lock()
        self._next_scene = clock.monotonic() + SCENE_PERIOD
        self._parse_key = lru_cache(maxsize=1 << 16)(keys.parse)  # a run has a few keys per process
        # every channel the run will have, advertised before any client connects: foxglove-sdk 0.30 can answer a
        # subscription that follows a late advertisement at once with "Unknown channel ID" (3 runs in about 15
        # on a loaded machine, before this), and the client then never gets that channel
        graph = config.graph
        for key in keys.run_topics(config.run.name, graph.vehicles, graph.reference):
            self._json_channel(key, keys.parse(key).kind)
        self._scene_channels = {  # only the main thread logs to these
            topic: foxglove_channel(self.context, topic) for topic in (self.scene.transforms_topic, self.scene.scene_topic)
        }
        self._pose_keys = frozenset(keys.pose(config.run.name, name) for name in graph.vertex_names)
        self._clients: dict[str, set[int]] = {}  # topic -> ids of the clients subscribed to it
        self._heard: set[str] = set()  # bus keys subscribed for them
        self._subscription_lock = threading.Lock()  # the server's thread calls the listener
        self._closing = False
        self.server = foxglove.start_server(name=f"fleet {config.run.name}", host=host, port=port, context=self.context,
                                            server_listener=self)  # type: ignore[arg-type]  # the SDK's listener protocol, by its methods
        self.port = self.server.port

    def on_subscribe(self, client: foxglove.websocket.Client, channel: foxglove.websocket.ChannelView) -> None:
        """Server listener: a client took `channel`; hear what it needs."""
        with self._subscription_lock:
            if not self._closing:
                self._clients.setdefault(channel.topic, set()).add(client.id)
                self._rehear()

    def on_unsubscribe(self, client: foxglove.websocket.Client, channel: foxglove.websocket.ChannelView) -> None:
        """Server listener: a client left `channel` (or went away); stop hearing what no one needs."""
        with self._subscription_lock:
            if not self._closing:  # (stopping the server unsubscribes every client: the bus may be closing too)
                self._clients.get(channel.topic, set()).discard(client.id)
                self._rehear()

    def wanted(self) -> set[str]:
        """The bus keys the clients' subscriptions need now."""
        taken = {topic for topic, clients in self._clients.items() if clients}
        wanted = {topic for topic in taken if topic in self._channels}
        if taken & set(self._scene_channels):
            wanted |= self._pose_keys
        return wanted

    def _rehear(self) -> None:
        wanted = self.wanted()
        for key in sorted(wanted - self._heard):
            self.bus.subscribe(key, self.on_message)
        for key in sorted(self._heard - wanted):
            self.bus.unsubscribe(key)
        self._heard = wanted

    @property
    def scene_taken(self) -> bool:
        """Whether any client takes the frames or the scene (else they are not made)."""
        return any(self._clients.get(topic) for topic in self._scene_channels)

    def _json_channel(self, key: str, kind: str) -> foxglove.Channel:
        channel = self._channels.get(key)
        if channel is None:
            channel = self._channels[key] = json_channel(self.context, key, kind, self._schemas)
        return channel

    def on_message(self, key: str, payload: bytes) -> None:
        """Bus callback: pass a fleet message on (thread-safe)."""
        try:
            topic = self._parse_key(key)
        except ValueError:
            self.stats.skipped += 1
            return
        try:
            instance: int | None = header_instance(payload)  # read from the bytes for fleet's own layout
        except ValidationError:
            instance = None
        if instance != self.instance:
            with self._lock:
                self.stats.foreign += 1
            return
        with self._lock:
            if self._clients.get(key):  # (poses are heard for the scene even when no client takes them raw)
                self._json_channel(key, topic.kind).log(payload, log_time=self.clock.wall_ns())
                self.stats.served += 1
            if topic.kind == "pose" and topic.vehicle is not None:
                self._latest_pose[topic.vehicle] = payload

    def send_scene(self) -> None:
        """The frames and scene as of the latest poses."""
        with self._lock:
            latest, self._latest_pose = self._latest_pose, {}
        # built outside the lock: only this thread uses the builder and its two channels
        now = self.clock.wall_ns()
        messages = self.scene.messages_from_poses(latest, now) if self.scene_taken else []
        for topic, payload in messages:
            self._scene_channels[topic].log(payload, log_time=now)
        with self._lock:
            self.stats.scenes += bool(messages)
        self._next_scene = self.clock.monotonic() + SCENE_PERIOD

    def due(self) -> bool:
        return self.clock.monotonic() >= self._next_scene

    def close(self) -> None:
        with self._subscription_lock:
            self._closing = True
        self.server.stop()


def run(config: FleetConfig, bus: Bus, clock: Clock, stop: Stop, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT,
        instance: int = 0, view: FoxgloveView | None = None) -> ViewStats:
    """Serve the run at ``host:port`` until `stop` is set or the run ends.

    `view` is one already listening (the process starts it before it knows the
    run's instance, so that clients can connect at once); it is closed here.
    """
    if view is None:
        view = FoxgloveView(config, bus, clock, host, port, instance)
    view.instance = instance
    watch = RunWatch(config.run.name, clock, instance)
    bus.subscribe(watch.key, watch.on_payload)
    try:
        while not stop.is_set() and not watch.ended():
            stop.wait(timeout=max(0.0, min(0.2, view._next_scene - clock.monotonic())))
            if view.due():
                view.send_scene()
    finally:
        view.close()
    return view.stats


def serve_log(path: str | Path, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT, speed: float = 1.0,
              sleep: Callable[[float], None] = time.sleep, on_started: Callable[[int], None] | None = None) -> int:
    """Serve every channel of the log at `path` (its own schemas) with its recorded timing; returns the count.

    `on_started(port)` is called once the server listens (the port is the one
    bound, for ``port = 0``).
    """
    from fleet.log import open_reader

    if not speed > 0:
        raise ValueError(f"speed must be > 0, got {speed}")
    log = open_reader(path)
    context = foxglove.Context()
    channels = {}
    for channel in log.channels():  # LogError (a ValueError) for a log without a summary
        fox_schema = (foxglove.Schema(name=channel.schema_name, encoding=channel.schema_encoding, data=channel.schema_data)
                      if channel.schema_name else None)
        channels[channel.topic] = foxglove.Channel(channel.topic, message_encoding=channel.message_encoding, schema=fox_schema,
                                                   context=context)
    server = foxglove.start_server(name=f"fleet replay {Path(path).name}", host=host, port=port, context=context)
    if on_started is not None:
        on_started(server.port)
    count = 0
    start_log: int | None = None
    start_wall = time.monotonic()
    try:
        for topic, payload, log_time, _publish_time in log.raw():
            out = channels.get(topic)
            if out is None:
                continue
            if start_log is None:
                start_log = log_time
            ahead = start_wall + (log_time - start_log) / 1e9 / speed - time.monotonic()
            if ahead > 0:
                sleep(ahead)
            out.log(payload, log_time=log_time)
            count += 1
    finally:
        server.stop()
    return count
