"""A null vehicle: a vehicle's traffic on raw zenoh-python, with next to no Python work.

The floor of ``bench_scale.py --null-vehicles``: one process per vehicle, in
the fleet's own Zenoh mode and thread layout, with a vehicle's subscriptions
(its world pose, each leader's pose and refvel, the world's heartbeat) and a
vehicle's sends per decision (``cmd``, ``pose``, ``refvel`` and ``decision``
payloads of the real sizes, valid headers, so that the world, the recorder
and the benchmark's count of the log take them as a vehicle's). It decides
as a vehicle does, once its world pose and every leader's samples of that
instant are in (or on the next world pose: there is no deadline, so the last
measurement of a run may go unanswered), but its decision is a standstill
and its bodies are constants. What a real vehicle costs above this is
fleet's Python.

    python benchmarks/null_vehicle.py CONFIG VEHICLE HUB [INSTANCE] [--codec]

With ``--codec`` it decodes what it hears with fleet's decoder and encodes
what it sends with fleet's encoder (a standstill and the constant values): the
floor plus fleet's codec, nothing else of fleet's.

It takes the run instance from the world's heartbeat (unless given), beats once a second,
and ends when the world's heartbeat says the run is finished (or on SIGTERM),
printing ``N decisions``.
"""

from __future__ import annotations

import json
import os
import socket
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import zenoh  # a raw baseline: fleet itself talks through bus/

from agents.common import StopFlag, stop_on_signals
from bus import keys
from bus.codec import decode, encode_fields
from bus.messages import COMPID_CONTROLLER, WORLD_SYSID
from bus.settings import BusSettings
from bus.zenoh_bus import use_fleet_runtime, zenoh_config
from fleet.config import load_config

BODY_VALUES = 0.123456789  # every float of a body: a vehicle's digits
HEADER = b'{"header":{"sysid":%d,"compid":%d,"seq":%d,"stamp":%d,"t":%r,"boot":%d,"instance":%d}'


def body_of(kind: str, values: list[object]) -> bytes:
    """The bytes after the header of a `kind` message with these body values (fleet's encoder)."""
    payload = encode_fields(kind, 0, 0, 0, 0, 0.0, values)
    return payload[payload.index(b"}") + 1:]  # the header holds numbers only: its first closing brace ends it


KINDS = ("cmd", "pose", "refvel", "decision")  # a decision's sends, in a vehicle's order


def body_values(leaders: list[str], boot: int) -> dict[str, list[object]]:
    """The body values of a null vehicle's four messages per decision, by kind."""
    return {
        "cmd": [0.0, 0.0],  # a standstill
        "pose": [BODY_VALUES] * 10,
        "refvel": [BODY_VALUES] * 4,
        "decision": [0, "track", [{"leader": leader, "pose_seq": 12345, "refvel_seq": 12345, "boot": boot} for leader in leaders],
                     BODY_VALUES, BODY_VALUES, [BODY_VALUES] * 2, [BODY_VALUES] * 2, BODY_VALUES],
    }


def bodies_of(leaders: list[str], boot: int) -> dict[str, bytes]:
    """The constant bodies of a null vehicle's four messages per decision, by kind (a vehicle's sizes)."""
    return {kind: body_of(kind, values) for kind, values in body_values(leaders, boot).items()}


def message_of(body: bytes, sysid: int, seq: int, stamp: int, t: float, boot: int, instance: int) -> bytes:
    """A fleet payload: the header, then a body from :func:`bodies_of`."""
    return HEADER % (sysid, COMPID_CONTROLLER, seq, stamp, t, boot, instance) + body


def time_of(payload: bytes) -> float:
    """The header's simulated time of a fleet payload, without parsing the rest."""
    start = payload.index(b'"t":') + 4
    return float(payload[start:payload.index(b",", start)])


def command(config_path: str | Path, name: str, hub: str, instance: int | None = None, codec: bool = False) -> list[str]:
    """The command line of a null vehicle process (what the benchmarks start)."""
    return ([sys.executable, str(Path(__file__).resolve()), str(config_path), name, hub]
            + ([str(instance)] if instance is not None else []) + (["--codec"] if codec else []))


class NullVehicle:
    def __init__(self, config_path: Path, name: str, hub: str, finished: StopFlag, instance: int = 0, codec: bool = False) -> None:
        config = load_config(config_path)
        run = config.run.name
        self.sysid = config.sysids[name]
        self.boot = time.time_ns()
        self.instance = instance
        self.codec = codec
        self.leaders = list(config.graph.leaders(name))
        self.latest = {(leader, kind): -1.0 for leader in self.leaders for kind in ("pose", "refvel")}
        self.pending: float | None = None
        self.decisions = 0
        self.finished = finished  # the world's last heartbeat sets it, or SIGTERM
        self.lock = threading.Lock()
        bodies = bodies_of(self.leaders, self.boot)
        self.values = body_values(self.leaders, self.boot)
        settings = BusSettings(config.bus.mode, (), (hub,)) if config.bus.mode == "client" else BusSettings("peer", ("tcp/127.0.0.1:0",), (hub,))
        use_fleet_runtime()
        self.session = zenoh.open(zenoh_config(settings))
        # (publisher, constant body, next seq) of each kind, in a vehicle's order of sends
        self.out = [(self.session.declare_publisher(getattr(keys, kind)(run, name)), bodies[kind], [0]) for kind in KINDS]
        self.heartbeat = self.session.declare_publisher(keys.heartbeat(run, name))
        self.heartbeat_seq = 0
        # a vehicle's subscriptions, each with its callback
        callbacks: dict[str, Callable[[zenoh.Sample], None]] = {keys.world_pose(run, name): self.on_world}
        for leader in self.leaders:
            for kind in ("pose", "refvel"):
                callbacks[getattr(keys, kind)(run, leader)] = lambda sample, k=(leader, kind): self.on_leader(k, sample)
            callbacks[keys.heartbeat(run, leader)] = lambda sample: None
        callbacks[keys.heartbeat(run, keys.WORLD)] = self.on_world_heartbeat
        self.subscriptions = list(callbacks)  # reported in its heartbeat, as a vehicle reports its bus's
        # on Zenoh's thread, as a vehicle's
        self.handles = [self.session.declare_subscriber(key, zenoh.handlers.Callback(callback, indirect=False))
                        for key, callback in callbacks.items()]

    def on_world_heartbeat(self, sample: zenoh.Sample) -> None:
        message = json.loads(sample.payload.to_bytes())
        if message["header"]["sysid"] == WORLD_SYSID and not self.instance:
            self.instance = message["header"]["instance"]
        if message["header"]["instance"] == self.instance and message.get("status") == "finished":
            self.finished.set()

    def on_world(self, sample: zenoh.Sample) -> None:
        payload = sample.payload.to_bytes()
        t = decode("world_pose", payload).header.t if self.codec else time_of(payload)
        with self.lock:
            if self.pending is not None:
                self.decide()
            self.pending = t
            if all(seen >= t for seen in self.latest.values()):
                self.decide()

    def on_leader(self, which: tuple[str, str], sample: zenoh.Sample) -> None:
        payload = sample.payload.to_bytes()
        t = decode(which[1], payload).header.t if self.codec else time_of(payload)
        with self.lock:
            self.latest[which] = t
            if self.pending is not None and all(seen >= self.pending for seen in self.latest.values()):
                self.decide()

    def decide(self) -> None:
        t, self.pending = self.pending, None
        if not self.instance:
            return
        for (publisher, body, seq), kind in zip(self.out, KINDS):
            if self.codec:
                publisher.put(encode_fields(kind, self.sysid, COMPID_CONTROLLER, seq[0], time.time_ns(), t, self.values[kind],
                                            self.boot, self.instance))
            else:
                publisher.put(message_of(body, self.sysid, seq[0], time.time_ns(), t, self.boot, self.instance))
            seq[0] += 1
        self.decisions += 1

    def beat(self) -> None:
        if not self.instance:
            return
        payload = encode_fields("heartbeat", self.sysid, COMPID_CONTROLLER, self.heartbeat_seq, time.time_ns(), 0.0,
                                ["vehicle", "running", self.subscriptions, {}, 0.0, 0.0, {}, os.getpid(), socket.gethostname(),
                                 False, [], None, None, None], self.boot, self.instance)
        self.heartbeat.put(payload)
        self.heartbeat_seq += 1


def main() -> None:
    codec = "--codec" in sys.argv
    args = [a for a in sys.argv[1:] if a != "--codec"]
    config_path, name, hub = args[:3]
    vehicle = NullVehicle(Path(config_path), name, hub, stop_on_signals(), int(args[3]) if len(args) > 3 else 0, codec)
    vehicle.beat()
    while not vehicle.finished.wait(1.0):
        vehicle.beat()
    vehicle.session.close()
    print(f"vehicle {name}: {vehicle.decisions} decisions", flush=True)


if __name__ == "__main__":
    main()
