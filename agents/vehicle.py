"""The vehicle process: hears only its leaders, commands the world.

Subscriptions (one per topic, never a wildcard over the fleet): its own
world pose, and each leader's ``pose``, ``refvel`` and ``heartbeat``. On
every measurement of its own pose it decides with
:class:`fleet.sim.controller.VehicleController` and publishes ``cmd`` (first),
``pose`` (with its errors and velocities), ``refvel`` and a ``decision``
record of what it used. It decides as soon as every leader's sample of the
measurement's instant has arrived, or after ``run.leader_wait`` at the latest
with whatever it has: no lock-step with anyone.

Links: faults configured for a link are injected here, where the follower
receives (drops, delays in simulated time). A leader whose heartbeat and data
have been silent for ``links.link_timeout`` is *lost* (an event); samples
older than ``links.max_age`` are dead-reckoned for up to ``links.hold_s``
(``on_leader_lost = "predict"``) or the vehicle stops. Once a second it
publishes a link report: received, lost, reordered, duplicated, drops by
reason, latency percentiles and the age of each leader topic. A leader that
restarted (a new ``boot``) is heard again at once (``sender_restarted``).

It also hears the world's heartbeat, and ends when the world announces the
end of the run (or falls silent for good).
"""

from __future__ import annotations

import heapq
import itertools
import math
import select
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial
from typing import TYPE_CHECKING

import numpy as np

from agents.alarm import Alarm
from agents.common import Heartbeater, RunWatch, Stop, heartbeater, total_dropped
from agents.ros2_view import command_view
from bus import clock_sync, keys
from bus.base import Bus
from bus.clock import Clock
from bus.faults import LinkFaults
from bus.link import LinkPublisher, LinkReceiver, Sender
from bus.messages import (
    COMPID_CONTROLLER,
    WORLD_SYSID,
    Heartbeat,
    Pose,
    RefVel,
    WorldPose,
)
from fleet.config import FleetConfig
from fleet.core.limits import saturation_event
from fleet.core.safety import CLEARED_EVENT, INFEASIBLE_EVENT, StallWatch, stall_detail
from fleet.sim.controller import Decision, VehicleController

if TYPE_CHECKING:  # only a process under [ros2] loads the ROS 2 type store
    from bus.ros2.node import Node


@dataclass
class VehicleStats:
    """What a vehicle did: tracking decisions, and measurements answered by standing still while a leader was
    never heard (``waits``; at the start, until each leader's first decision has arrived)."""

    decisions: int = 0
    waits: int = 0
    last: Decision | None = None
    modes: dict[str, int] = field(default_factory=dict)


@dataclass
class LeaderLink:
    """What a follower knows about one leader's link."""

    leader: str
    receivers: dict[str, LinkReceiver]  # topic kind -> receiver
    injected_drops: dict[str, int] = field(default_factory=dict)  # topic kind -> dropped by injection
    last_activity: float | None = None  # monotonic s of the latest accepted message
    lost: bool = False


class VehicleAgent:
    """Vehicle `name`'s process logic over an injected bus and clock.

    Bus callbacks call :meth:`deliver`; :meth:`run` keeps time (delayed
    messages, decision deadlines, link timeouts, heartbeats).
    """

    def __init__(
        self, config: FleetConfig, name: str, bus: Bus, clock: Clock, speed: float = 1.0, instance: int = 0, ros2: Node | None = None
    ) -> None:
        self.config = config
        self.name = name
        self.bus = bus
        self.clock = clock
        self.speed = speed
        # wall seconds to wait for the leaders' samples of a measurement's instant
        self.max_wait = config.run.leader_wait_s / speed
        self.pending: WorldPose | None = None
        self.pending_deadline = 0.0
        self.controller = VehicleController(config, name)
        run, sysids = config.run.name, config.sysids
        sysid = sysids[name]
        future = int(config.links.future_tolerance * 1e9)
        self.receivers: dict[str, tuple[LinkReceiver, str | None]] = {}
        self.faults: dict[str, LinkFaults] = {}
        own = keys.world_pose(run, name)
        self.receivers[own] = (LinkReceiver(own, "world_pose", WORLD_SYSID, instance=instance), None)
        self.links: dict[str, LeaderLink] = {}
        for leader in self.controller.leaders:
            link = LeaderLink(leader, {})
            for key, kind in (
                (keys.pose(run, leader), "pose"),
                (keys.refvel(run, leader), "refvel"),
                (keys.heartbeat(run, leader), "heartbeat"),
            ):
                receiver = LinkReceiver(key, kind, sysids[leader], future_tolerance_ns=future, instance=instance)
                self.receivers[key] = (receiver, leader)
                link.receivers[kind] = receiver
                faults = LinkFaults(config.link_faults(leader, name), leader, name, kind)
                if faults:
                    self.faults[key] = faults
            self.links[leader] = link
        sender = Sender(sysid, COMPID_CONTROLLER, clock.wall_ns(), instance)
        self.cmd = LinkPublisher(bus, keys.cmd(run, name), "cmd", sender, clock)
        self.ros2 = command_view(config, ros2, name)  # [ros2]: the command on /NAME/cmd_vel too
        self.pose = LinkPublisher(bus, keys.pose(run, name), "pose", sender, clock)
        self.refvel = LinkPublisher(bus, keys.refvel(run, name), "refvel", sender, clock)
        self.decision_out = LinkPublisher(bus, keys.decision(run, name), "decision", sender, clock)
        self.link_out = LinkPublisher(bus, keys.link(run, name), "link", sender, clock)
        self.event_out = LinkPublisher(bus, keys.event(run, name), "event", sender, clock)
        self.heart: Heartbeater = heartbeater(bus, run, name, "vehicle", sender, clock)
        self.watch = RunWatch(run, clock, instance)
        self.ended = ""
        self.clocks = {leader: clock_sync.ClockFilter() for leader in self.links}  # offsets to each leader's clock
        self.stats = VehicleStats()
        self._last_t = 0.0
        self._saturated = False
        self._infeasible = False
        self._stalls = StallWatch(1) if config.safety is not None else None
        self._mode = "track"
        self._world_seq = -1
        self._measured_at: float | None = None  # monotonic s of the latest own measurement
        self._started_at: float | None = None  # monotonic s of the first: the run's start here
        # (t, pose, command) of the latest command sent: the heartbeat carries it to the live table
        self._commanded: tuple[float, tuple[float, float, float], tuple[float, float]] | None = None
        self._delayed: list[tuple[float, int, str, bytes, int]] = []  # (release, order, key, payload, arrival)
        self._order = itertools.count()
        # wakes the main thread at the next deadline set on a transport thread (while run() sleeps)
        self._alarm: Alarm | None = None
        self._alarm_at: float | None = None  # monotonic s it is set for
        # handled on the transport's thread, under a lock: a hand-off to another thread
        # would add a context switch to every decision's latency
        # re-entrant: a bus may answer a clock exchange at once, on the thread that asked under it
        self._lock = threading.RLock()
        for key in self.receivers:
            bus.subscribe(key, self.deliver)
        bus.subscribe(self.watch.key, self.watch.on_payload)
        bus.serve(keys.time(run, name), lambda payload: clock_sync.serve(clock, payload))

    # -- receiving ---------------------------------------------------------------------------

    def deliver(self, key: str, payload: bytes) -> None:
        """Bus callback: inject this link's faults, then handle (thread-safe)."""
        arrival = self.clock.wall_ns()
        with self._lock:
            faults = self.faults.get(key)
            if faults is not None:
                fate = faults.fate(payload)
                if fate.dropped:
                    self.heart.rates.rx += 1
                    receiver, leader = self.receivers[key]
                    drops = self.links[leader].injected_drops  # type: ignore[index]
                    drops[receiver.kind] = drops.get(receiver.kind, 0) + 1
                    return
                if fate.delay > 0:
                    release = self.clock.monotonic() + fate.delay / self.speed
                    heapq.heappush(self._delayed, (release, next(self._order), key, payload, arrival))
                    self._rearm()
                    return
            self.handle(key, payload, arrival)
            self._rearm()

    def _rearm(self) -> None:
        """Set the alarm for the earliest deadline: the pending measurement's, or the next delayed
        message's (under the lock). One system call when it changes, none otherwise."""
        if self._alarm is None:
            return
        due = self.pending_deadline if self.pending is not None else None
        if self._delayed and (due is None or self._delayed[0][0] < due):
            due = self._delayed[0][0]
        if due != self._alarm_at:
            self._alarm_at = due
            self._alarm.set(None if due is None else due - self.clock.monotonic())

    def release_delayed(self) -> None:
        """Handle the delayed messages whose time has come (call under the lock)."""
        now = self.clock.monotonic()
        while self._delayed and self._delayed[0][0] <= now:
            _release, _order, key, payload, _arrival = heapq.heappop(self._delayed)
            self.handle(key, payload, self.clock.wall_ns())  # heard now: latency includes the delay

    def handle(self, key: str, payload: bytes, arrival_ns: int | None = None) -> Decision | None:
        """Process one payload received on `key`; returns the decision it caused, if any."""
        self.heart.rates.rx += 1
        entry = self.receivers.get(key)
        if entry is None:  # a transport delivering a key we did not ask for: ignore
            return None
        receiver, leader = entry
        message = receiver.accept(payload, arrival_ns if arrival_ns is not None else self.clock.wall_ns())
        event = receiver.change_event() if leader is not None else None
        if event is not None:
            self._event(event[0], leader, event[1])  # type: ignore[arg-type]
        if message is None:
            return None
        if leader is not None:
            self._alive(leader)
            if isinstance(message, Pose):
                self.controller.on_leader_pose(leader, message)
            elif isinstance(message, RefVel):
                self.controller.on_leader_refvel(leader, message)
            elif isinstance(message, Heartbeat):
                return None
            if self.pending is not None and self.controller.fresh(self.pending.header.t):
                return self.decide()
            return None
        if not isinstance(message, WorldPose):  # cannot happen: the receiver decodes its own kind
            return None
        self._measured_at = self.clock.monotonic()
        if self._started_at is None:
            self._started_at = self._measured_at  # the run's start, as this vehicle sees it
        if self.pending is not None:  # a newer measurement: act on the older one now
            self.decide()
        self.pending = message
        self.pending_deadline = self.clock.monotonic() + self.max_wait
        if self.controller.fresh(message.header.t) or self.max_wait <= 0:
            return self.decide()
        return None

    # -- links -------------------------------------------------------------------------------

    def _alive(self, leader: str) -> None:
        link = self.links[leader]
        link.last_activity = self.clock.monotonic()
        if link.lost:
            link.lost = False
            self._event("link_restored", leader, "heard again")

    def check_links(self) -> None:
        """Declare leaders lost whose heartbeat and data have been silent too long, counted from the run's start:
        before the world's first measurement only heartbeats flow (a dropped one is no silence of the run)."""
        if self._started_at is None:
            return
        timeout = self.config.links.link_timeout / self.speed
        now = self.clock.monotonic()
        for leader, link in self.links.items():
            heard = link.last_activity
            silent = now - max(heard, self._started_at) if heard is not None else None
            if not link.lost and silent is not None and silent > timeout:
                link.lost = True
                policy = self.config.links.on_leader_lost
                self._event("link_lost", leader, f"no heartbeat and no data for {silent * self.speed:.2f} s: {policy}")

    def sync_clocks(self) -> None:
        """One two-way clock exchange with each leader (answers arrive on a transport thread)."""
        run = self.config.run.name
        for leader in self.links:
            self.bus.ask(keys.time(run, leader), clock_sync.request(self.clock.wall_ns()), partial(self._on_time, leader))

    def _publish_command(self, t: float, command: tuple[float, float]) -> None:
        self.cmd.send(t, command)
        if self.ros2 is not None:
            self.ros2.publish(*command)

    def _on_time(self, leader: str, payload: bytes) -> None:
        received = self.clock.wall_ns()
        with self._lock:  # a transport thread: the filter is read by the link report
            clocks = self.clocks[leader]
            if clocks.add_answer(payload, received):
                estimate = clocks.estimate()
                if estimate is not None:
                    for receiver in self.links[leader].receivers.values():
                        receiver.clock_offset_ns = estimate.offset

    def check_measurements(self) -> None:
        """Blind (no measurement of its own pose for ``links.link_timeout``): stop, and say so once."""
        if self._measured_at is None or self._mode == "stop":
            return
        silent = self.clock.monotonic() - self._measured_at
        if silent > self.config.links.link_timeout / self.speed:
            self._publish_command(self._last_t, (0.0, 0.0))
            if self._commanded is not None:
                self._commanded = (self._last_t, self._commanded[1], (0.0, 0.0))
            self._event("mode_stop", "", f"no measurement of its own pose for {silent * self.speed:.2f} s: stopping")
            self._mode = "stop"

    def _event(self, what: str, leader: str, detail: str) -> None:
        self.event_out.send_message({"vehicle": self.name, "leader": leader, "what": what, "detail": detail}, self._last_t)
        self.heart.rates.tx += 1

    def report_links(self) -> None:
        entries = []
        for leader, link in self.links.items():
            estimate = self.clocks[leader].estimate()
            offset_ms = estimate.offset / 1e6 if estimate is not None else 0.0
            for kind in ("pose", "refvel", "heartbeat"):
                r = link.receivers[kind]
                raw = r.latency_ms
                # latency in simulated milliseconds, like the delays a fault injects, the clock offset taken out
                # (a shift and a scale: the quantiles of the raw values, shifted and scaled); 0 before any sample
                raw_p50, raw_p95 = raw.quantiles((0.5, 0.95))
                p50, p95, top = ((raw_p50 + offset_ms) * self.speed, (raw_p95 + offset_ms) * self.speed,
                                 (raw.max + offset_ms) * self.speed) if raw.count else (0.0, 0.0, 0.0)
                latest_t = r.latest.header.t if r.latest is not None else None
                entries.append({
                    "leader": leader, "topic": kind, "received": r.received, "accepted": r.accepted, "lost": r.lost,
                    "reordered": r.reordered, "duplicated": r.duplicated, "dropped": dict(r.dropped),
                    "restarts": r.restarts, "outliers": r.outliers,
                    "injected_drops": link.injected_drops.get(kind, 0),
                    "latency_p50_ms": p50, "latency_p95_ms": p95, "latency_max_ms": top,
                    "latency_raw_p50_ms": raw_p50 * self.speed,
                    "clock_offset_ms": offset_ms,
                    "clock_offset_uncertainty_ms": estimate.uncertainty / 1e6 if estimate is not None else 0.0,
                    "clock_exchanges": estimate.exchanges if estimate is not None else 0,
                    "age_s": max(0.0, self._last_t - latest_t) if latest_t is not None else 0.0,
                    "state": "lost" if link.lost else "up",
                })
        self.link_out.send_message({"links": entries}, self._last_t)
        self.heart.rates.tx += 1

    # -- deciding ----------------------------------------------------------------------------

    def decide(self) -> Decision | None:
        """Act on the pending measurement with the latest leader samples."""
        message = self.pending
        if message is None:
            return None
        self.pending = None
        self._last_t = message.header.t
        estimate, estimate_rate, estimate_t = self.controller.estimator_state()
        decision = self.controller.on_world_pose(message, on_command=self._publish_command)  # cmd goes out first
        # the record in DecisionRecord's field order, encoded without building the model (a third of the cost, every tick)
        if decision is None:
            self._publish_command(message.header.t, (0.0, 0.0))  # waiting for leaders: stand still
            self._commanded = (message.header.t, (message.x, message.y, message.theta), (0.0, 0.0))
            self.decision_out.send(message.header.t, (message.header.seq, "wait", [], 0.0, 0.0, estimate, estimate_rate, estimate_t))
            self.heart.rates.tx += 2
            self.stats.waits += 1
            return None
        t = decision.t
        self._commanded = (t, decision.pose, decision.command)
        self.pose.send(t, decision.pose + decision.error + decision.command + decision.command_rate)
        self.refvel.send(t, decision.refvel_hat + decision.refvel_rate)
        used = [{"leader": lead, "pose_seq": p, "refvel_seq": r, "boot": b} for lead, p, r, b in decision.used]
        self.decision_out.send(t, (message.header.seq, decision.mode, used, decision.command[0], decision.command[1],
                                   estimate, estimate_rate, estimate_t))
        self.heart.rates.tx += 4
        if decision.mode != self._mode:
            self._event(f"mode_{decision.mode}", "", f"leader ages {', '.join(f'{a:.2f}' for a in decision.leader_age)} s")
            self._mode = decision.mode
        self._note_limits(decision)
        self.stats.decisions += 1
        self.stats.last = decision
        self.stats.modes[decision.mode] = self.stats.modes.get(decision.mode, 0) + 1
        return decision

    def _note_limits(self, decision: Decision) -> None:
        """Events where the saturation, the filter's feasibility or a stall changes (the simulator logs the same)."""
        if decision.saturated != self._saturated:
            self._saturated = decision.saturated
            what, detail = saturation_event(decision.saturated)
            self._event(what, "", detail)
        if decision.infeasible and not self._infeasible:
            self._event(INFEASIBLE_EVENT[0], "", INFEASIBLE_EVENT[1])
        self._infeasible = decision.infeasible
        if self._stalls is not None:
            error = math.hypot(decision.error[0], decision.error[1])
            stalled, clear = self._stalls.update(decision.t, np.zeros(1, dtype=np.intp), np.array([error]), np.array([decision.filtered]))
            if stalled.size:
                self._event("safety_stalled", "", stall_detail(self._stalls, float(self._stalls.best[0])))
            if clear.size:
                self._event(CLEARED_EVENT[0], "", CLEARED_EVENT[1])

    def beat(self) -> None:
        status = ("running" if self._mode == "track" else self._mode) if self.controller.ready else (
            "waiting for " + ", ".join(self.controller.missing()))
        self.heart.beat(
            self._last_t,
            status,
            self.bus.subscriptions,
            self.controller.leader_age(self._last_t),
            total_dropped([r for r, _ in self.receivers.values()]),
            state=self._commanded,
        )
        self.report_links()
        self.sync_clocks()

    def next_wake(self) -> float:
        wake = self.heart.next_due
        if self.pending is not None:
            wake = min(wake, self.pending_deadline)
        if self._delayed:
            wake = min(wake, self._delayed[0][0])
        return wake

    def run(self, stop: Stop, start_timeout: float | None = None) -> VehicleStats:
        """Messages are handled as they arrive; this loop keeps time.

        Ends when `stop` is set, when the run is over, or when nothing of the
        world was heard within `start_timeout` s; :attr:`ended` says why.
        """
        started = self.clock.monotonic()
        alarm = Alarm()
        with self._lock:
            self._alarm, self._alarm_at = alarm, None
            self._rearm()
            self.beat()
        try:
            self._loop(stop, _sleeper(stop, alarm), started, start_timeout)
        finally:
            with self._lock:
                self._alarm = None
            alarm.close()
        return self.stats

    def _loop(self, stop: Stop, sleep: Callable[[float], None], started: float, start_timeout: float | None) -> None:
        while not stop.is_set():
            self.ended = self.watch.ended()
            if not self.ended and start_timeout is not None and self.watch.heard_at is None and self._world_silent(started, start_timeout):
                self.ended = f"never heard the world within {start_timeout:g} s"
            if self.ended:
                break
            with self._lock:
                wake = self.next_wake()
            sleep(min(0.2, max(0.0005, wake - self.clock.monotonic())))
            with self._lock:
                self.release_delayed()
                if self.pending is not None and self.clock.monotonic() >= self.pending_deadline:
                    self.decide()  # the leaders are late: go with what we have
                self.check_links()
                self.check_measurements()
                if self.heart.due():
                    self.beat()
                # set anew even for an unchanged deadline: the alarm may have fired (and been acknowledged)
                # a hair before the clock read it due, and nothing would set it again
                self._alarm_at = None
                self._rearm()

    def _world_silent(self, started: float, timeout: float) -> bool:
        own = self.receivers[keys.world_pose(self.config.run.name, self.name)][0]
        return own.accepted == 0 and self.clock.monotonic() - started > timeout


def _sleeper(stop: Stop, alarm: Alarm) -> Callable[[float], None]:
    """``sleep(timeout)``: up to `timeout` s, until `alarm` fires or `stop` is set (at once if it has a file
    descriptor, as :class:`agents.common.StopFlag` has; a ``threading.Event`` is seen after `timeout`).
    ``poll``, not ``select``: a test process may hold descriptors beyond select's 1024."""
    poller = select.poll()
    poller.register(alarm.fileno(), select.POLLIN)
    fileno = getattr(stop, "fileno", None)
    if callable(fileno):
        poller.register(fileno(), select.POLLIN)

    def sleep(timeout: float) -> None:
        try:
            poller.poll(timeout * 1000.0)
        except (OSError, ValueError):  # a descriptor closed under us: the run is ending
            stop.wait(timeout)
        alarm.acknowledge()

    return sleep


def run(config: FleetConfig, name: str, bus: Bus, clock: Clock, stop: Stop, speed: float = 1.0, instance: int = 0,
        start_timeout: float | None = None, ros2: Node | None = None) -> VehicleStats:
    """Run vehicle `name` until `stop` is set or the run ends."""
    return VehicleAgent(config, name, bus, clock, speed, instance, ros2).run(stop, start_timeout)
