"""A minimal client of Foxglove's WebSocket protocol (foxglove.websocket.v1, foxglove.sdk.v1), for tests.

Written from the protocol's specification
(https://github.com/foxglove/ws-protocol/blob/main/docs/spec.md) on the
``websockets`` library: it reads ``serverInfo`` and ``advertise``, subscribes,
and collects the binary ``messageData`` frames (opcode 1: subscription id,
receive timestamp, payload).
"""

from __future__ import annotations

import base64
import json
import struct
import time
from dataclasses import dataclass, field

from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

# foxglove-sdk's server speaks the protocol under the name "foxglove.sdk.v1" (the same messages)
SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]


@dataclass
class Received:
    server_info: dict = field(default_factory=dict)
    channels: dict[int, dict] = field(default_factory=dict)  # channel id -> advertised channel
    messages: dict[str, list[tuple[int, bytes]]] = field(default_factory=dict)  # topic -> (timestamp, payload)
    log: list[str] = field(default_factory=list)  # what the server said besides data (advertise, status, ...), for failures

    def topic_channels(self) -> dict[str, dict]:
        return {c["topic"]: c for c in self.channels.values()}


def collect(url: str, wanted: set[str], count: int, timeout: float, connect_timeout: float = 30.0) -> Received:
    """Connect to `url` (retrying while the server starts), subscribe to the `wanted` topics once
    advertised, and collect until each has `count` messages or `timeout` s have passed."""
    deadline = time.monotonic() + connect_timeout
    while True:
        try:
            socket = connect(url, subprotocols=SUBPROTOCOLS, open_timeout=2.0, max_size=None)
            break
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)
    got = Received()
    subscribed: dict[int, str] = {}  # subscription id -> topic
    subscribed_channels: set[int] = set()
    end = time.monotonic() + timeout
    with socket:
        while time.monotonic() < end:
            try:
                frame = socket.recv(timeout=max(0.05, end - time.monotonic()))
            except (TimeoutError, ConnectionClosed):  # ConnectionClosed: the server stopped (the run ended)
                break
            if isinstance(frame, str):
                message = json.loads(frame)
                if message["op"] == "serverInfo":
                    got.server_info = message
                elif message["op"] == "advertise":
                    got.log.append("advertise " + ", ".join(f"{c['id']}:{c['topic']}" for c in message["channels"]))
                    fresh = []
                    for channel in message["channels"]:
                        got.channels[channel["id"]] = channel
                        if channel["topic"] in wanted and channel["id"] not in subscribed_channels:
                            fresh.append(channel)
                    if fresh:
                        subscriptions = [{"id": len(subscribed) + k, "channelId": c["id"]} for k, c in enumerate(fresh)]
                        for sub, channel in zip(subscriptions, fresh):
                            subscribed[sub["id"]] = channel["topic"]
                            subscribed_channels.add(channel["id"])
                        socket.send(json.dumps({"op": "subscribe", "subscriptions": subscriptions}))
                        got.log.append(f"subscribe {subscriptions}")
                else:
                    got.log.append(frame[:300])
                continue
            if frame[0] == 0x01:
                subscription, stamp = struct.unpack_from("<IQ", frame, 1)
                topic = subscribed.get(subscription)
                if topic is not None:
                    got.messages.setdefault(topic, []).append((stamp, bytes(frame[13:])))
            if wanted and all(len(got.messages.get(t, [])) >= count for t in wanted):
                break
    return got


def advertised_schema(channel: dict) -> bytes:
    """A channel's schema as bytes (protobuf schemas travel base64-encoded)."""
    return base64.b64decode(channel["schema"]) if channel.get("schemaEncoding") == "protobuf" else channel["schema"].encode()
