"""The bridge process of a MAVLink vehicle: between the run's bus and the vehicle's autopilot.

One per MAVLink vehicle (``plant.kind = "mavlink"``), named :func:`fleet.core.names.bridge_name` of it. It
connects to the autopilot (its :class:`bus.mavlink.autopilot.Autopilot`, injected), checks that it is an
ArduPilot rover, puts it in GUIDED and arms it, and then, until the run ends:

- publishes what the autopilot reports (position around the run's origin, heading, speed and turn rate, its
  own time, armed and mode) on ``autopilot``, which the world's plant turns into the vehicle's pose;
- sends the autopilot the world's latest setpoint at the control rate (ArduPilot stops a rover in GUIDED whose
  setpoints stop for GUID_TIMEOUT, 3 s);
- exchanges MAVLink heartbeats with it, and reports the link (received, lost, age) in its 1 Hz link report;
- maps fleet's failsafes onto the autopilot's: a vehicle the world stops (``command_timeout``) or whose
  setpoints stop gets zero velocity, then HOLD, and GUIDED again when they come back; an autopilot that falls
  silent is an ``autopilot_lost`` event, and its reports stop, so that the world withholds the vehicle's pose
  and its followers fail safe;
- at the end of the run leaves the rover in HOLD and disarmed.

Its events and link reports go on the bridge's own keys; the raw MAVLink goes to a ``.tlog`` (the autopilot's).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from agents.common import FINISHED, Inbox, RunWatch, Stop, heartbeater
from bus import keys
from bus.base import Bus
from bus.clock import Clock
from bus.link import LinkPublisher, LinkReceiver, Sender
from bus.mavlink.autopilot import GUIDED, HOLD, Autopilot, AutopilotError
from bus.messages import COMPID_BRIDGE, RECORDER_SYSID, WORLD_SYSID, Event, Heartbeat, LinkEntry, Setpoint
from bus.messages import Clock as ClockMessage
from fleet.config import FleetConfig
from fleet.core.names import bridge_name

MAVLINK_HEARTBEAT_PERIOD = 1.0  # s of wall time: our heartbeat to the autopilot
LINK_REPORT_PERIOD = 1.0  # s of wall time
STAND_DOWN_TIMEOUT = 10.0  # s of wall time to reach HOLD and disarmed at the end
# s of wall time without the world's setpoint (it sends one at least every 0.1 s) after which the world is gone: HOLD.
# Not the run's command timeout, which at speed 5 is 0.1 s of wall time: a busy machine's late tick would hold the rover
SETPOINT_SILENCE = 0.5


@dataclass
class BridgeResult:
    """How the bridge ended: 0 fine, 1 the autopilot could not be used (`error` says why)."""

    code: int
    summary: str
    error: str = ""


class BridgeAgent:
    """The bridge of MAVLink vehicle `vehicle` over an injected bus, clock and autopilot."""

    def __init__(self, config: FleetConfig, vehicle: str, bus: Bus, clock: Clock, autopilot: Autopilot, instance: int,
                 speed: float = 1.0, wait_for_recorder: bool = False, start_timeout: float = 30.0) -> None:
        if config.mavlink is None:
            raise ValueError("a bridge needs the config's [mavlink] table")
        self.plant = config.mavlink_plant(vehicle)  # ValueError for a vehicle that is not a MAVLink one
        self.config, self.vehicle, self.bus, self.clock, self.autopilot = config, vehicle, bus, clock, autopilot
        self.mavlink = config.mavlink
        self.speed = speed
        self.name = bridge_name(vehicle)
        run = config.run.name
        self.run_name = run
        sender = Sender(config.sysids[vehicle], COMPID_BRIDGE, clock.wall_ns(), instance)
        self.state_out = LinkPublisher(bus, keys.autopilot(run, self.name), "autopilot", sender, clock)
        self.event_out = LinkPublisher(bus, keys.event(run, self.name), "event", sender, clock)
        self.link_out = LinkPublisher(bus, keys.link(run, self.name), "link", sender, clock)
        self.heart = heartbeater(bus, run, self.name, "bridge", sender, clock)
        self.setpoints = LinkReceiver(keys.setpoint(run, self.name), "setpoint", WORLD_SYSID, instance=instance)
        self.world_events = LinkReceiver(keys.world_event(run), "event", WORLD_SYSID, instance=instance)
        self.world_clock = LinkReceiver(keys.world_clock(run), "clock", WORLD_SYSID, instance=instance)
        self.inbox = Inbox(clock)
        for key in (keys.setpoint(run, self.name), keys.world_event(run), keys.world_clock(run)):
            bus.subscribe(key, self.inbox.callback)
        self.watch = RunWatch(run, clock, instance)
        bus.subscribe(self.watch.key, self.watch.on_payload)
        self.wait_for_recorder, self.start_timeout = wait_for_recorder, start_timeout
        self.recorder = LinkReceiver(keys.heartbeat(run, keys.RECORDER), "heartbeat", RECORDER_SYSID, instance=instance)
        self.recorded = False  # the recorder has heard this bridge: what it says from now on is in the log
        bus.subscribe(self.recorder.key, self._on_recorder)
        self.setpoint = (0.0, 0.0)
        self.setpoint_at = -math.inf  # wall monotonic of the latest setpoint
        self.held = False  # in HOLD by fleet's failsafe (the world stopped the vehicle, or its setpoints stopped)
        self.stopped_by_world = False
        self.t = 0.0  # the run's time, from the world's setpoints and clock
        self.sent_setpoints = 0
        self.published = 0
        self._published_ms = -1
        self._heartbeat_due = -math.inf
        self._report_due = -math.inf
        self.ended = ""

    def _on_recorder(self, key: str, payload: bytes) -> None:
        message = self.recorder.accept(payload)
        if isinstance(message, Heartbeat) and self.name in message.heard:
            self.recorded = True  # one assignment: safe from a transport thread

    def wait_for_recording(self, stop: Stop) -> None:
        """Before the autopilot is touched, until the recorder has heard this bridge (within the start timeout):
        its connection, checks and arming are then in the run's log."""
        deadline = self.clock.monotonic() + self.start_timeout
        while self.wait_for_recorder and not self.recorded and not stop.is_set() and self.clock.monotonic() < deadline:
            if self.heart.due():
                self.heart.beat(self.t, "waiting for the recorder", self.bus.subscriptions)
            self.clock.sleep(0.05)

    # ---- the loop's parts -------------------------------------------------------------------------------------

    def event(self, what: str, detail: str) -> None:
        """An event on the bridge's key."""
        self.event_out.send_message({"vehicle": self.vehicle, "what": what, "detail": detail}, self.t)

    def housekeeping(self, status: str) -> None:
        """Heartbeats both ways, the link report, the link's check; the autopilot's latest report published."""
        now = self.clock.monotonic()
        if now >= self._heartbeat_due:
            self._heartbeat_due = now + MAVLINK_HEARTBEAT_PERIOD
            self.autopilot.heartbeat()
        up = self.autopilot.check_link()
        for what, detail in self.autopilot.take_events():
            self.event(what, detail)
        if self.heart.due():
            self.heart.beat(self.t, status, self.bus.subscriptions, dropped=self.setpoints.dropped)
        if now >= self._report_due:
            self._report_due = now + LINK_REPORT_PERIOD
            self._report_link(up, now)
        fix = self.autopilot.fix
        if up and fix.located and fix.autopilot_ms != self._published_ms:
            self._published_ms = fix.autopilot_ms
            self.state_out.send_message({"x": fix.east, "y": fix.north, "theta": fix.heading, "v": fix.v, "omega": fix.omega,
                                         "autopilot_ms": fix.autopilot_ms, "armed": fix.armed, "mode": fix.mode, "ready": fix.ready},
                                        self.t)
            self.published += 1

    def _report_link(self, up: bool, now: float) -> None:
        counts = self.autopilot.counts
        age = now - self.autopilot.heartbeat_at if math.isfinite(self.autopilot.heartbeat_at) else 0.0
        entries = [
            LinkEntry(leader="autopilot", topic=self.plant.url, received=counts.received, accepted=counts.received, lost=counts.lost,
                      reordered=0, duplicated=0, restarts=counts.reconnects, age_s=age * self.speed, state="up" if up else "lost"),
            LinkEntry(leader=keys.WORLD, topic=self.setpoints.key, received=self.setpoints.received, accepted=self.setpoints.accepted,
                      lost=self.setpoints.lost, reordered=self.setpoints.reordered, duplicated=self.setpoints.duplicated,
                      dropped=dict(self.setpoints.dropped),
                      age_s=(now - self.setpoint_at) * self.speed if math.isfinite(self.setpoint_at) else 0.0),
        ]
        self.link_out.send_message({"links": [entry.model_dump() for entry in entries]}, self.t)

    def take_messages(self) -> None:
        """The world's setpoints, events and clock received so far."""
        for key, payload, _arrival in self.inbox.drain():
            if key == self.setpoints.key:
                message = self.setpoints.accept(payload)
                if isinstance(message, Setpoint):
                    self.setpoint, self.setpoint_at, self.t = (message.v, message.omega), self.clock.monotonic(), message.header.t
            elif key == self.world_events.key:
                event = self.world_events.accept(payload)
                if isinstance(event, Event) and event.vehicle == self.vehicle and event.what in ("command_timeout", "plant_lost"):
                    self.stopped_by_world = True
                elif isinstance(event, Event) and event.vehicle == self.vehicle and event.what in ("command_resumed", "plant_restored"):
                    self.stopped_by_world = False
                elif isinstance(event, Event) and event.what == "finished":
                    self.watch.world_finished()
            else:
                tick = self.world_clock.accept(payload)
                if isinstance(tick, ClockMessage):
                    self.t = max(self.t, tick.header.t)
                    if not tick.running:
                        self.watch.world_finished()

    def drive(self) -> None:
        """The setpoint to the autopilot, or fleet's failsafe: zero velocity then HOLD while the world stops the
        vehicle or its setpoints are late; GUIDED again when they are back."""
        now = self.clock.monotonic()
        late = now - self.setpoint_at > SETPOINT_SILENCE
        fix = self.autopilot.fix
        if (late and math.isfinite(self.setpoint_at)) or self.stopped_by_world:
            if not self.held:
                self.held = True
                why = "the world stopped the vehicle" if self.stopped_by_world else "the world's setpoints stopped"
                self.autopilot.send_velocity(0.0, 0.0)
                self.autopilot.hold()
                self.event("autopilot_hold", f"{why}: zero velocity, then HOLD")
            elif fix.custom_mode != HOLD and self.autopilot.link_up:
                self.autopilot.hold()
            return
        if self.held:
            self.held = False
            self.event("autopilot_guided", "setpoints are back: GUIDED")
        if fix.custom_mode != GUIDED:
            self.autopilot.make_ready_step(self.mavlink.stream_rate)
            return
        self.autopilot.send_velocity(*self.setpoint)
        self.sent_setpoints += 1

    # ---- the process ------------------------------------------------------------------------------------------

    def prepare(self, stop: Stop) -> None:
        """Connect, check and make the autopilot ready (GUIDED, armed); raises AutopilotError naming what failed."""
        self.autopilot.open(timeout=max(10.0, 30.0 / self.speed))
        self.event("autopilot_connected", f"{self.autopilot.vehicle_type} sysid {self.plant.sysid} at {self.plant.url}")
        if self.autopilot.signing_key is not None:
            self.autopilot.install_signing()
            self.event("autopilot_signing", "MAVLink 2 signing key installed; everything sent is signed")

        def waiting() -> bool:
            self.take_messages()
            self.housekeeping("arming")
            return stop.is_set() or bool(self.watch.ended())

        self.autopilot.make_ready(self.mavlink.ready_timeout, stop=waiting, streams=self.mavlink.stream_rate)
        fix = self.autopilot.fix
        if fix.ready:
            self.event("autopilot_ready", f"GUIDED and armed at ({fix.east:.2f}, {fix.north:.2f}) m, heading {fix.heading:.3f} rad")

    def run(self, stop: Stop) -> BridgeResult:
        self.wait_for_recording(stop)
        try:
            self.prepare(stop)
        except AutopilotError as error:
            self.event("autopilot_refused", str(error))
            self.heart.beat(self.t, FINISHED, self.bus.subscriptions)
            self.autopilot.close()
            return BridgeResult(1, f"bridge {self.vehicle}: {error}", str(error))
        period = self.config.run.control_period / self.speed
        next_at = self.clock.monotonic()
        while not stop.is_set():
            self.take_messages()
            self.ended = self.watch.ended()
            if self.ended:
                break
            self.housekeeping("running" if not self.held else "holding")
            if math.isfinite(self.setpoint_at) or self.stopped_by_world:
                self.drive()
            next_at += period
            self.clock.sleep(max(0.0, next_at - self.clock.monotonic()))
        stood_down = self.autopilot.stand_down(STAND_DOWN_TIMEOUT)
        fix = self.autopilot.fix
        state = f"{fix.mode}, {'armed' if fix.armed else 'disarmed'}"
        self.event("autopilot_stood_down" if stood_down else "autopilot_not_stood_down",
                   state if self.autopilot.link_up else f"its link is lost; last heard {state}")
        self.heart.beat(self.t, FINISHED, self.bus.subscriptions)
        self.autopilot.close()
        counts = self.autopilot.counts
        return BridgeResult(0, f"bridge {self.vehicle}: {self.sent_setpoints} setpoints sent, {self.published} reports, "
                               f"{counts.received} MAVLink messages received, {counts.lost} lost; ended {fix.mode}, "
                               f"{'armed' if fix.armed else 'disarmed'} ({self.ended or 'stopped'})")
