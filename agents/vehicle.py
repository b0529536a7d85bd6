"""The vehicle process: hears only its leaders, commands the world.

Subscriptions (one per topic, never a wildcard over the fleet): its own
world pose, and each leader's ``pose`` and ``refvel``. On every measurement
of its own pose it decides with :class:`agents.controller.VehicleController`
and publishes ``cmd``, ``pose`` (with its errors) and ``refvel``; a heartbeat
goes out every second. It decides as soon as every leader's sample of the
measurement's instant has arrived, or after ``run.leader_wait`` at the latest
with whatever it has: no lock-step with anyone, and a late leader costs at
most that wait.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

from agents.common import Heartbeater, heartbeater, total_dropped
from agents.controller import Decision, VehicleController
from bus import keys
from bus.base import Bus
from bus.clock import Clock
from bus.link import LinkPublisher, LinkReceiver
from bus.messages import COMPID_CONTROLLER, WORLD_SYSID, Pose, RefVel, WorldPose
from fleet.config import FleetConfig


@dataclass
class VehicleStats:
    decisions: int = 0
    last: Decision | None = None


class VehicleAgent:
    """Vehicle `name`'s process logic over an injected bus and clock.

    :meth:`handle` takes one received payload; :meth:`run` loops until `stop`.
    """

    def __init__(self, config: FleetConfig, name: str, bus: Bus, clock: Clock, speed: float = 1.0) -> None:
        self.config = config
        # wall seconds to wait for the leaders' samples of a measurement's instant
        self.max_wait = config.run.leader_wait_s / speed
        self.pending: WorldPose | None = None
        self.pending_deadline = 0.0
        self.name = name
        self.bus = bus
        self.clock = clock
        self.controller = VehicleController(config, name)
        run, sysids = config.run.name, config.sysids
        sysid = sysids[name]
        self.receivers: dict[str, tuple[LinkReceiver, str | None]] = {}
        own = keys.world_pose(run, name)
        self.receivers[own] = (LinkReceiver(own, "world_pose", WORLD_SYSID), None)
        for leader in self.controller.leaders:
            for key, kind in ((keys.pose(run, leader), "pose"), (keys.refvel(run, leader), "refvel")):
                self.receivers[key] = (LinkReceiver(key, kind, sysids[leader]), leader)
        self.cmd = LinkPublisher(bus, keys.cmd(run, name), "cmd", sysid, COMPID_CONTROLLER, clock)
        self.pose = LinkPublisher(bus, keys.pose(run, name), "pose", sysid, COMPID_CONTROLLER, clock)
        self.refvel = LinkPublisher(bus, keys.refvel(run, name), "refvel", sysid, COMPID_CONTROLLER, clock)
        self.heart: Heartbeater = heartbeater(bus, run, name, "vehicle", sysid, COMPID_CONTROLLER, clock)
        self.stats = VehicleStats()
        self._last_t = 0.0
        # handled on the transport's thread, under a lock: a hand-off to another thread
        # would add a context switch to every decision's latency
        self._lock = threading.Lock()
        for key in self.receivers:
            bus.subscribe(key, self.deliver)

    def deliver(self, key: str, payload: bytes) -> None:
        """Bus callback: handle one payload (thread-safe)."""
        with self._lock:
            self.handle(key, payload)

    def handle(self, key: str, payload: bytes) -> Decision | None:
        """Process one payload received on `key`; returns the decision it caused, if any."""
        self.heart.rates.rx += 1
        entry = self.receivers.get(key)
        if entry is None:  # a transport delivering a key we did not ask for: ignore
            return None
        receiver, leader = entry
        message = receiver.accept(payload)
        if message is None:
            return None
        if leader is not None:
            if isinstance(message, Pose):
                self.controller.on_leader_pose(leader, message)
            elif isinstance(message, RefVel):
                self.controller.on_leader_refvel(leader, message)
            if self.pending is not None and self.controller.fresh(self.pending.header.t):
                return self.decide()
            return None
        if not isinstance(message, WorldPose):  # cannot happen: the receiver decodes its own kind
            return None
        if self.pending is not None:  # a newer measurement: act on the older one now
            self.decide()
        self.pending = message
        self.pending_deadline = self.clock.monotonic() + self.max_wait
        if self.controller.fresh(message.header.t) or self.max_wait <= 0:
            return self.decide()
        return None

    def decide(self) -> Decision | None:
        """Act on the pending measurement with the latest leader samples."""
        message = self.pending
        if message is None:
            return None
        self.pending = None
        self._last_t = message.header.t
        decision = self.controller.on_world_pose(message, on_command=self.cmd.send)  # cmd goes out first
        if decision is None:
            self.cmd.send(message.header.t, (0.0, 0.0))  # waiting for leaders: stand still
            self.heart.rates.tx += 1
            return None
        t = decision.t
        self.pose.send(t, decision.pose + decision.error)
        self.refvel.send(t, decision.refvel_hat + decision.refvel_rate)
        self.heart.rates.tx += 3
        self.stats.decisions += 1
        self.stats.last = decision
        return decision

    def beat(self) -> None:
        status = "running" if self.controller.ready else "waiting for " + ", ".join(self.controller.missing())
        self.heart.beat(
            self._last_t,
            status,
            self.bus.subscriptions,
            self.controller.leader_age(self._last_t),
            total_dropped([r for r, _ in self.receivers.values()]),
        )

    def run(self, stop: threading.Event) -> VehicleStats:
        """Messages are handled as they arrive; this loop keeps time: deadlines, heartbeats."""
        with self._lock:
            self.beat()
        while not stop.is_set():
            with self._lock:
                wake = self.heart.next_due if self.pending is None else min(self.heart.next_due, self.pending_deadline)
            stop.wait(timeout=min(0.2, max(0.0005, wake - self.clock.monotonic())))
            with self._lock:
                if self.pending is not None and self.clock.monotonic() >= self.pending_deadline:
                    self.decide()  # the leaders are late: go with what we have
                if self.heart.due():
                    self.beat()
        return self.stats


def run(config: FleetConfig, name: str, bus: Bus, clock: Clock, stop: threading.Event, speed: float = 1.0) -> VehicleStats:
    """Run vehicle `name` until `stop` is set."""
    return VehicleAgent(config, name, bus, clock, speed).run(stop)
