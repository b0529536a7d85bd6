"""The world process: integrates every vehicle's kinematics, paced to the wall clock.

Every ``dt`` it advances all vehicles with their latest commands (zero-order
hold) through its injected plant (:class:`fleet.core.plant.Plant`, the
simulator's own: unicycles within their actuator limits); every control
period it publishes the clock and each vehicle's measured pose. A vehicle whose latest command is
older than ``run.command_timeout`` (simulated) is stopped (v = omega = 0) and
an event says so; it resumes when fresh commands come back. A command is as
old as the measurement it answers (its header ``t``, the pose's): a vehicle
that has fallen behind, deciding on poses long queued, is stopped as one that
fell silent, rather than driven by what it saw that long ago. Before starting the
clock it waits until every vehicle and the reference have sent a heartbeat.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from agents.common import FINISHED, Heartbeater, Inbox, Stop, heartbeater, total_dropped
from agents.ros2_view import world_view
from agents.scheduling import running_realtime
from bus import keys
from bus.base import Bus
from bus.clock import Clock
from bus.codec import decode
from bus.link import LinkPublisher, LinkReceiver, RowPublisher, Sender
from bus.messages import COMPID_WORLD, WORLD_SYSID, Command, Heartbeat
from fleet.config import FleetConfig
from fleet.core.plant import Plant, PlantState
from fleet.core.safety import sense

if TYPE_CHECKING:  # only a process under [ros2] loads the ROS 2 type store
    from bus.ros2.node import Node


@dataclass
class WorldStats:
    """What the world measured about its own timing and the fleet's commands."""

    ticks: int = 0
    late_ticks: int = 0  # control ticks published more than one control period behind schedule
    max_lag: float = 0.0  # s of wall time behind schedule, worst
    stopped_events: int = 0
    waited_for_start: float = 0.0
    commands: dict[str, int] = field(default_factory=dict)
    never_heard: list[str] = field(default_factory=list)  # vehicles never heard deciding all run
    unknown_commands: int = 0  # messages on a cmd key of no vehicle of the run, dropped
    never_reported: list[str] = field(default_factory=list)  # robots that reported no pose before the start: no run


class WorldAgent:
    """The world over an injected bus and clock."""

    def __init__(self, config: FleetConfig, bus: Bus, clock: Clock, plant: Plant, speed: float = 1.0, instance: int = 0,
                 ros2: Node | None = None) -> None:
        if not speed > 0:
            raise ValueError(f"speed must be > 0, got {speed}")
        self.config = config
        self.bus = bus
        self.clock = clock
        self.speed = speed
        self.duration = config.run.duration
        run = config.run.name
        self.names = config.graph.vehicles
        self.pose = np.array([v.pose for v in config.vehicles], dtype=float)
        self.command = np.zeros((len(self.names), 2))
        self.command_time = np.full(len(self.names), -np.inf)  # world t of the measurement each latest command answers
        self.stopped = np.ones(len(self.names), dtype=bool)  # no command yet: standing still
        self.unheard = np.zeros(len(self.names), dtype=bool)  # robots whose pose is not current: stopped and withheld
        self.t = 0.0
        self.instance = instance
        self.receivers = {
            keys.cmd(run, name): (i, LinkReceiver(keys.cmd(run, name), "cmd", config.sysids[name], instance=instance))
            for i, name in enumerate(self.names)
        }
        self.inbox = Inbox(clock)
        # one subscription for every vehicle's cmd, not one each: zenoh-python runs each subscriber's callbacks
        # on a Python thread of its own, and N threads woken by turns cost the world a fifth more CPU at N = 50
        bus.subscribe(keys.of_kind(run, "cmd"), self.inbox.callback)
        self.expected = set(self.names) | {config.reference.name}
        self.alive: set[str] = set()
        self.tracking: set[str] = set()  # vehicles whose heartbeat said they decided (not "waiting for ...")
        self.recorder_heard: set[str] | None = None  # what a recorder says it has recorded, once it speaks
        bus.subscribe(keys.heartbeats(run), self._on_heartbeat)
        sender = Sender(WORLD_SYSID, COMPID_WORLD, clock.wall_ns(), instance)
        self._safety = config.safety.params if config.safety is not None else None
        self.plant = plant
        self.applied = np.zeros((len(self.names), 2))  # the velocities each vehicle moves with
        self._sysid_column = np.array([config.sysids[name] for name in self.names], dtype=float)
        self.pose_out = RowPublisher(bus, [keys.world_pose(run, name) for name in self.names], "world_pose", sender, clock)
        self.clock_out = LinkPublisher(bus, keys.world_clock(run), "clock", sender, clock)
        self.event_out = LinkPublisher(bus, keys.world_event(run), "event", sender, clock)
        self.heart: Heartbeater = heartbeater(bus, run, keys.WORLD, "world", sender, clock)
        self.ros2 = world_view(config, ros2)  # [ros2]: the poses on /NAME/pose and /tf too
        self.stats = WorldStats(commands=dict.fromkeys(self.names, 0))

    def _on_heartbeat(self, key: str, payload: bytes) -> None:
        try:
            name = keys.parse(key).vehicle
        except ValueError:
            return
        try:
            message = decode("heartbeat", payload)
        except ValueError:
            return
        if not isinstance(message, Heartbeat) or message.header.instance != self.instance:
            return  # another run's process
        if name == keys.RECORDER:
            self.recorder_heard = set(message.heard)  # one assignment: safe from a transport thread
        if name is not None:
            self.alive.add(name)  # set.add is atomic under the GIL: safe from a transport thread
            if message.role == "vehicle" and not message.status.startswith("waiting"):
                self.tracking.add(name)

    def ready(self, wait_for_recorder: bool) -> bool:
        """Everyone sent a heartbeat, every robot reported its pose (and, with a recorder, it has heard everyone:
        nothing is lost)."""
        if not self.expected <= self.alive or self._silent_robots():
            return False
        if not wait_for_recorder:
            return True
        return self.recorder_heard is not None and (self.expected | {keys.WORLD}) <= self.recorder_heard

    def _silent_robots(self) -> list[str]:
        """The vehicles whose pose the plant does not have now (robots not reporting), in vehicle order."""
        return [name for name, heard in zip(self.names, self.plant.heard(len(self.names))) if not heard]

    def wait_for_fleet(self, stop: Stop, timeout: float, wait_for_recorder: bool = False) -> set[str]:
        """Wait until every vehicle and the reference sent a heartbeat; returns who is missing."""
        start = self.clock.monotonic()
        while not stop.is_set() and not self.ready(wait_for_recorder) and self.clock.monotonic() - start < timeout:
            self.clock.sleep(0.05)
            if self.heart.due():
                waiting = sorted(self.expected - self.alive) + [f"{name}'s pose" for name in self._silent_robots()]
                self.heart.beat(0.0, "waiting for " + ", ".join(waiting), self.bus.subscriptions)
        self.stats.waited_for_start = self.clock.monotonic() - start
        return self.expected - self.alive

    def take_commands(self) -> None:
        """Apply every command received so far."""
        for key, payload, _arrival in self.inbox.drain():
            self.heart.rates.rx += 1
            entry = self.receivers.get(key)
            if entry is None:  # a cmd key that is no vehicle of this run: nobody's command
                self.stats.unknown_commands += 1
                continue
            index, receiver = entry
            message = receiver.accept(payload)
            event = receiver.change_event()
            if event is not None:
                self._event(self.names[index], *event)
            if isinstance(message, Command):
                self.command[index] = (message.v, message.omega)
                # its age is its measurement's (never in the future: a t ahead of the world's counts as now)
                self.command_time[index] = min(message.header.t, self.t)
                self.stats.commands[self.names[index]] += 1
                if self.stopped[index] and self.t - self.command_time[index] <= self.config.run.command_timeout:
                    self.stopped[index] = False
                    if self.stats.commands[self.names[index]] > 1:
                        self._event(self.names[index], "command_resumed", "commands are back")

    def _event(self, vehicle: str, what: str, detail: str) -> None:
        self.event_out.send_message({"vehicle": vehicle, "what": what, "detail": detail}, self.t)
        self.heart.rates.tx += 1

    def step(self) -> None:
        """Advance the world by ``dt`` with the commands held."""
        timeout = self.config.run.command_timeout
        stale = (self.t - self.command_time) > timeout
        for index in np.flatnonzero(stale & ~self.stopped):
            self.stopped[index] = True
            self.stats.stopped_events += 1
            self._event(self.names[index], "command_timeout", f"no command on a measurement of the last {timeout:g} s: stopped")
        self._check_plant()
        command = np.where((self.stopped | self.unheard)[:, None], 0.0, self.command)
        dt = self.config.run.dt
        self.pose, self.applied = self.plant.step(PlantState(self.pose, self.applied), command, dt)

    def _check_plant(self) -> None:
        """A robot whose pose is no longer current is stopped and hidden (no pose of it is published), and an event
        says so; it resumes when it reports again."""
        if not self.plant.remote:  # simulated vehicles are always heard: nothing to ask, every step
            return
        heard = self.plant.heard(len(self.names))
        for index in np.flatnonzero(heard == self.unheard):  # changed
            self.unheard[index] = not heard[index]
            what, detail = (("plant_lost", "its pose is no longer reported: stopped, and its pose withheld") if self.unheard[index]
                            else ("plant_restored", "its pose is reported again"))
            self._event(self.names[index], what, detail)

    def publish(self) -> None:
        """Publish the clock and every measured pose at the current time (not a robot's that is not reporting)."""
        self.clock_out.send_message({"speed": self.speed, "running": True}, self.t)
        self._check_plant()
        sensed = self._sensed()
        measured = self.plant.measure(PlantState(self.pose, self.applied))
        self.pose_out.send(self.t, [pose + [seen] for pose, seen in zip(measured.tolist(), sensed)], skip=self.unheard.tolist())
        if self.ros2 is not None:
            self.ros2.publish(measured.tolist(), skip=self.unheard.tolist())
        self.heart.rates.tx += 1 + len(self.names)

    def _sensed(self) -> list[list[list[float]]]:
        """Per vehicle, what its range sensor sees (``[safety]``; empty lists without it)."""
        sensed: list[list[list[float]]] = [[] for _ in self.names]
        if self._safety is None:
            return sensed
        moving = self.plant.moving(PlantState(self.pose, self.applied), np.where(self.stopped[:, None], 0.0, self.command))
        seen = sense(self.plant.measure(PlantState(self.pose, self.applied)), moving, self._safety.sensing_range)
        rows = np.concatenate([seen.offset, seen.heading[:, None], seen.speed, self._sysid_column[seen.other][:, None]], axis=1).tolist()
        for owner, row in zip(seen.owner.tolist(), rows):
            sensed[owner].append(row)
        return sensed

    def run(self, stop: Stop, start_timeout: float = 30.0, wait_for_recorder: bool = False) -> WorldStats:
        """Wait for the fleet, then run to ``duration`` (or until `stop`)."""
        self.wait_for_fleet(stop, start_timeout, wait_for_recorder)
        if stop.is_set():  # stopped while waiting (a bridge's autopilot refused, Ctrl-C): no run to announce as started
            self.finish()
            return self.stats
        silent = self._silent_robots()
        if silent and not stop.is_set():  # a robot the world cannot see is not driven blind: no run
            self.stats.never_reported = silent
            self._event("", "robots_silent", f"no pose of {', '.join(silent)} within {start_timeout:g} s: not starting")
            self.finish()
            return self.stats
        run = self.config.run
        steps = int(round(self.duration / run.dt))
        every = run.control_every
        start = self.clock.monotonic()
        self._event("", "started", f"speed {self.speed:g}, {len(self.names)} vehicles")
        for k in range(steps + 1):
            if stop.is_set():
                break
            self.t = k * run.dt
            if k % every == 0:
                lag = self.clock.monotonic() - (start + self.t / self.speed)
                self.stats.max_lag = max(self.stats.max_lag, lag)
                if lag > run.control_period / self.speed:
                    self.stats.late_ticks += 1
                self.take_commands()
                self.publish()
                self.stats.ticks += 1
            if self.heart.due():
                missing = sorted(self.expected - self.alive)
                status = "running" if not missing else "running without " + ", ".join(missing)
                self.heart.beat(self.t, status, self.bus.subscriptions, dropped=total_dropped([r for _, r in self.receivers.values()]))
            if k == steps:
                break
            # sleep to the next step's wall deadline (take commands as late as possible)
            self.clock.sleep(start + (k + 1) * run.dt / self.speed - self.clock.monotonic())
            self.take_commands()
            self.step()
        self.finish()
        return self.stats

    def finish(self) -> None:
        """Announce the end of the run: everyone else ends on hearing it."""
        realtime = ", real-time" if running_realtime() else ""
        self._event("", "finished", f"t = {self.t:g} s, late ticks {self.stats.late_ticks} of {self.stats.ticks}, "
                                    f"max lag {self.stats.max_lag * 1e3:.1f} ms{realtime}")
        self.clock_out.send_message({"speed": self.speed, "running": False}, self.t)
        self.plant.close()  # robots get zero velocity
        # a vehicle that never sent a command, or only the standstill of one waiting for its leaders
        silent = sorted(name for name, count in self.stats.commands.items() if count == 0 or name not in self.tracking)
        status = FINISHED
        self.heart.beat(self.t, status, self.bus.subscriptions, dropped=total_dropped([r for _, r in self.receivers.values()]))
        self.clock.sleep(0.25)  # a second time, for a subscriber that was busy with the first
        self.heart.beat(self.t, status, self.bus.subscriptions)
        self.stats.never_heard = silent


def run(config: FleetConfig, bus: Bus, clock: Clock, plant: Plant, stop: Stop, speed: float = 1.0, start_timeout: float = 30.0,
        wait_for_recorder: bool = False, instance: int = 0, ros2: Node | None = None) -> WorldStats:
    """Run the world until ``run.duration`` is reached or `stop` is set."""
    return WorldAgent(config, bus, clock, plant, speed, instance, ros2).run(stop, start_timeout, wait_for_recorder)
