"""The reference process: the virtual leader, on the world's clock.

On each world clock tick it publishes the reference vehicle's pose (errors
zero) and its true ``(v_r, omega_r)`` with their true derivatives. It ends
when the world announces the end of the run.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from agents.common import Heartbeater, Inbox, RunWatch, Stop, heartbeater
from agents.ros2_view import reference_view
from bus import clock_sync, keys
from bus.base import Bus
from bus.clock import Clock
from bus.link import LinkPublisher, LinkReceiver, Sender
from bus.messages import COMPID_CONTROLLER, WORLD_SYSID
from bus.messages import Clock as ClockMessage
from fleet.config import FleetConfig

if TYPE_CHECKING:  # only a process under [ros2] loads the ROS 2 type store
    from bus.ros2.node import Node


class ReferenceAgent:
    """Publishes the reference vehicle's state whenever the world clock ticks."""

    def __init__(self, config: FleetConfig, bus: Bus, clock: Clock, instance: int = 0, ros2: Node | None = None) -> None:
        run = config.run.name
        name = config.reference.name
        sender = Sender(config.sysids[name], COMPID_CONTROLLER, clock.wall_ns(), instance)
        self.bus = bus
        self.clock = clock
        self.model = config.reference_model
        self.receiver = LinkReceiver(keys.world_clock(run), "clock", WORLD_SYSID, instance=instance)
        self.pose = LinkPublisher(bus, keys.pose(run, name), "pose", sender, clock)
        self.refvel = LinkPublisher(bus, keys.refvel(run, name), "refvel", sender, clock)
        self.heart: Heartbeater = heartbeater(bus, run, name, "reference", sender, clock)
        self.ros2 = reference_view(config, ros2)  # [ros2]: the pose on /NAME/pose too
        self.watch = RunWatch(run, clock, instance)
        self.inbox = Inbox(clock)
        self.t = 0.0
        self.ticks = 0
        self.ended = ""
        bus.subscribe(self.receiver.key, self.inbox.callback)
        bus.subscribe(self.watch.key, self.watch.on_payload)
        bus.serve(keys.time(run, name), lambda payload: clock_sync.serve(clock, payload))  # for its followers' clock exchanges

    def handle(self, payload: bytes) -> bool:
        """Process one clock payload; True when it published."""
        self.heart.rates.rx += 1
        message = self.receiver.accept(payload)
        if not isinstance(message, ClockMessage):
            return False
        if not message.running:
            # the world's last clock message: the run is over, and the world was heard (perhaps before any heartbeat
            # of its: a reference started just before the end did nothing, and did not fail)
            self.watch.world_finished()
            return False
        self.t = message.header.t
        state = self.model.state(self.t)
        self.pose.send(self.t, (float(state.x[0]), float(state.y[0]), float(state.theta[0]), 0.0, 0.0, 0.0,
                                float(state.v[0]), float(state.omega[0]), float(state.v_dot[0]), float(state.omega_dot[0])))
        self.refvel.send(self.t, (float(state.v[0]), float(state.omega[0]), float(state.v_dot[0]), float(state.omega_dot[0])))
        if self.ros2 is not None:
            self.ros2.publish([(float(state.x[0]), float(state.y[0]), float(state.theta[0]))])
        self.heart.rates.tx += 2
        self.ticks += 1
        return True

    def run(self, stop: Stop) -> int:
        """Publish on every tick until `stop` is set or the run is over (:attr:`ended` says why)."""
        self.heart.beat(0.0, "ok", self.bus.subscriptions, dropped=self.receiver.dropped)
        while not stop.is_set():
            self.ended = self.watch.ended()
            if self.ended:
                break
            item = self.inbox.get(timeout=min(0.2, max(0.0, self.heart.next_due - self.clock.monotonic())))
            if item is not None:
                self.handle(item[1])
            if self.heart.due():
                self.heart.beat(self.t, "ok", self.bus.subscriptions, dropped=self.receiver.dropped)
        return self.ticks


def run(config: FleetConfig, bus: Bus, clock: Clock, stop: Stop, instance: int = 0, ros2: Node | None = None) -> int:
    """Run the reference until `stop` is set or the run ends; returns how many ticks it published."""
    return ReferenceAgent(config, bus, clock, instance, ros2).run(stop)
