"""A ROS 2 node on rmw_zenoh's wire, over any :class:`bus.base.Bus`: its tokens, publishers and subscriptions."""

from __future__ import annotations

import itertools
import threading
from collections.abc import Callable
from typing import Any

from zenoh import ZBytes
from zenoh.ext import Int64, ZDeserializeError, z_deserialize, z_serialize

from bus.base import Bus
from bus.ros2.messages import Messages
from bus.ros2.wire import NODE, PUBLISHER, SUBSCRIPTION, NodeName, Qos, any_hash_key, entity_token, gid, topic_key


def attachment(sequence: int, source_ns: int, entity_gid: bytes) -> bytes:
    """The 33 bytes every rmw_zenoh sample carries, in Zenoh's serialisation: int64 sequence number, int64 source
    timestamp (ns), the GID as a byte sequence (its length, 16, first)."""
    if len(entity_gid) != 16:
        raise ValueError(f"a GID is 16 bytes, got {len(entity_gid)}")
    return z_serialize((Int64(sequence), Int64(source_ns), entity_gid)).to_bytes()


def read_attachment(data: bytes) -> tuple[int, int, bytes]:
    """``(sequence, source ns, GID)`` of an rmw_zenoh attachment; ValueError for anything else."""
    try:
        sequence, source_ns, entity_gid = z_deserialize(tuple[Int64, Int64, bytes], ZBytes(data))
    except ZDeserializeError as error:
        raise ValueError(f"not an rmw_zenoh attachment ({len(data)} bytes): {error}") from None
    if len(entity_gid) != 16:
        raise ValueError(f"an rmw_zenoh attachment's GID is 16 bytes, got {len(entity_gid)}")
    return int(sequence), int(source_ns), bytes(entity_gid)


class Publisher:
    """One topic's publisher: each :meth:`publish` is a CDR sample with its attachment, numbered from 1."""

    def __init__(self, bus: Bus, key: str, token: str, ros_type: str, messages: Messages, wall_ns: Callable[[], int]) -> None:
        self.key, self.token, self.ros_type = key, token, ros_type
        self.gid = gid(token)
        self._bus, self._messages, self._wall_ns = bus, messages, wall_ns
        self._sequence = itertools.count(1)  # next() is atomic under the GIL: safe from several threads
        bus.advertise(key)
        bus.declare_token(token)

    def publish(self, message: Any) -> None:
        self._bus.publish(self.key, self._messages.serialize(message, self.ros_type),
                          attachment(next(self._sequence), self._wall_ns(), self.gid))


class Node:
    """A ROS 2 node named `name` in `domain`: its token now, its publishers' and subscriptions' as they come.

    Entity ids count from 0 for the node itself, as rmw_zenoh's context does. Samples a subscription cannot
    decode are counted in :attr:`undecodable` and dropped.
    """

    def __init__(self, bus: Bus, domain: int, name: str, wall_ns: Callable[[], int], messages: Messages | None = None,
                 namespace: str = "/") -> None:
        self._ids = itertools.count()
        self.bus = bus
        self.messages = messages or Messages()
        self.name = NodeName(domain, bus.session_id, next(self._ids), name, namespace)
        self.wall_ns = wall_ns
        self.token = entity_token(self.name, self.name.node_id, NODE)
        self.undecodable = 0
        self._lock = threading.Lock()
        bus.declare_token(self.token)

    def publisher(self, topic: str, ros_type: str, qos: Qos | None = None) -> Publisher:
        """A publisher of `ros_type` on `topic` (declared now, with its token)."""
        qos = qos or Qos()
        type_hash = self.messages.type_hash(ros_type)
        token = entity_token(self.name, next(self._ids), PUBLISHER, topic, ros_type, type_hash, qos)
        return Publisher(self.bus, topic_key(self.name.domain, topic, ros_type, type_hash), token, ros_type, self.messages,
                         self.wall_ns)

    def subscribe(self, topic: str, ros_type: str, callback: Callable[[Any], None], qos: Qos | None = None) -> str:
        """Call ``callback(message)`` for each `ros_type` sample on `topic`, of any type hash; returns its token."""
        qos = qos or Qos()
        token = entity_token(self.name, next(self._ids), SUBSCRIPTION, topic, ros_type, self.messages.type_hash(ros_type), qos)

        def on_sample(_key: str, payload: bytes) -> None:
            try:
                message = self.messages.deserialize(payload, ros_type)
            except ValueError:
                with self._lock:
                    self.undecodable += 1
                return
            callback(message)

        self.bus.subscribe(any_hash_key(self.name.domain, topic, ros_type), on_sample)
        self.bus.declare_token(token)
        return token
