"""The bridge process's decisions, over an in-memory bus and a stand-in autopilot: what it reports, how fleet's
failsafes map onto the autopilot's, and how it ends. The real autopilot is tests/test_mavlink_sitl.py's."""

from __future__ import annotations

import math
import signal
from dataclasses import dataclass, field, replace

import pytest
from conftest import config_dict

from agents.bridge import SETPOINT_SILENCE, BridgeAgent
from bus import keys
from bus.clock import ManualClock
from bus.codec import decode
from bus.link import LinkPublisher, Sender
from bus.mavlink.autopilot import GUIDED, HOLD, AutopilotError, AutopilotFix, LinkCounts
from bus.memory import MemoryBus
from bus.messages import AutopilotState, Event, LinkReport
from fleet.config import parse_config

INSTANCE = 9


@dataclass
class StandInAutopilot:
    """What the bridge uses of :class:`bus.mavlink.autopilot.Autopilot`, recording what it was asked."""

    fix: AutopilotFix = field(default_factory=lambda: AutopilotFix(east=1.0, north=2.0, heading=0.5, v=0.0, omega=0.0, autopilot_ms=10,
                                                                   armed=False, mode="MANUAL", custom_mode=0))
    refuse: str = ""
    link_up: bool = True
    heartbeat_at: float = 0.0
    signing_key: bytes | None = None
    vehicle_type: str = "ground rover"
    counts: LinkCounts = field(default_factory=LinkCounts)
    asked: list[tuple] = field(default_factory=list)
    pending: list[tuple[str, str]] = field(default_factory=list)

    def open(self, timeout: float) -> None:
        self.asked.append(("open",))

    def make_ready(self, timeout: float, stop, streams: float = 10.0) -> None:  # type: ignore[no-untyped-def]
        stop()
        if self.refuse:
            raise AutopilotError(self.refuse)
        self.fix = replace(self.fix, armed=True, mode="GUIDED", custom_mode=GUIDED)

    def make_ready_step(self, streams: float = 10.0) -> None:
        self.asked.append(("guided",))
        self.fix = replace(self.fix, mode="GUIDED", custom_mode=GUIDED)

    def heartbeat(self) -> None:
        self.asked.append(("heartbeat",))

    def check_link(self) -> bool:
        return self.link_up

    def take_events(self) -> list[tuple[str, str]]:
        taken, self.pending = self.pending, []
        return taken

    def send_velocity(self, v: float, omega: float) -> None:
        self.asked.append(("velocity", v, omega))

    def hold(self) -> None:
        self.asked.append(("hold",))
        self.fix = replace(self.fix, mode="HOLD", custom_mode=HOLD)

    def stand_down(self, timeout: float) -> bool:
        self.asked.append(("stand_down",))
        self.fix = replace(self.fix, armed=False, mode="HOLD", custom_mode=HOLD)
        return True

    def install_signing(self) -> None:
        self.asked.append(("signing",))

    def close(self) -> None:
        self.asked.append(("close",))

    def moved(self, ms: int) -> None:
        self.fix = replace(self.fix, autopilot_ms=ms, east=self.fix.east + 0.1)


def _bridge(autopilot: StandInAutopilot) -> tuple[BridgeAgent, MemoryBus, ManualClock, list[tuple[str, object]]]:
    data = config_dict("triangle_sitl")
    config = parse_config(data)
    bus, clock = MemoryBus(), ManualClock()
    heard: list[tuple[str, object]] = []
    watcher = bus.sibling()
    for kind, key in (("autopilot", keys.autopilot), ("event", keys.event), ("link", keys.link)):
        watcher.subscribe(key("triangle_sitl", "v2.mavlink"), lambda k, payload, kind=kind: heard.append((kind, decode(kind, payload))))
    bridge = BridgeAgent(config, "v2", bus, clock, autopilot, INSTANCE, speed=5.0)  # type: ignore[arg-type]
    return bridge, bus.sibling(), clock, heard


def _world(bus: MemoryBus, clock: ManualClock) -> tuple[LinkPublisher, LinkPublisher]:
    sender = Sender(0, 2, 1, INSTANCE)
    return (LinkPublisher(bus, keys.setpoint("triangle_sitl", "v2.mavlink"), "setpoint", sender, clock),
            LinkPublisher(bus, keys.world_event("triangle_sitl"), "event", sender, clock))


def test_a_bridge_reports_each_new_fix_once_and_drives_with_the_latest_setpoint() -> None:
    autopilot = StandInAutopilot()
    bridge, world_bus, clock, heard = _bridge(autopilot)
    bridge.prepare(stop=type("Never", (), {"is_set": lambda self: False})())  # type: ignore[arg-type]
    assert autopilot.fix.ready
    bridge.housekeeping("running")  # the fix it reported while arming: not published twice
    states = [m for kind, m in heard if kind == "autopilot"]
    assert len(states) == 1 and isinstance(states[0], AutopilotState)
    assert (states[0].x, states[0].y, states[0].theta, states[0].ready, states[0].mode) == (1.0, 2.0, 0.5, False, "MANUAL")
    assert states[0].header.sysid == 2 and states[0].header.instance == INSTANCE  # v2's sysid: it speaks for v2
    autopilot.moved(50)  # a new position: published, armed in GUIDED
    bridge.housekeeping("running")
    states = [m for kind, m in heard if kind == "autopilot"]
    assert len(states) == 2 and (states[1].x, states[1].autopilot_ms, states[1].ready, states[1].mode) == (1.1, 50, True, "GUIDED")
    setpoints, _events = _world(world_bus, clock)
    setpoints.send_message({"v": 2.0, "omega": 0.3}, 1.0)
    bridge.take_messages()
    bridge.drive()
    bridge.drive()  # re-sent every control period, as GUID_TIMEOUT wants
    assert autopilot.asked[-2:] == [("velocity", 2.0, 0.3), ("velocity", 2.0, 0.3)] and bridge.t == 1.0
    links = [m for kind, m in heard if kind == "link"]
    assert links and isinstance(links[0], LinkReport) and [e.leader for e in links[0].links] == ["autopilot", "world"]
    said = [m.what for kind, m in heard if kind == "event" and isinstance(m, Event)]
    assert said[:2] == ["autopilot_connected", "autopilot_ready"]


def test_fleets_failsafes_become_the_autopilots_hold_and_guided_comes_back_with_the_setpoints() -> None:
    autopilot = StandInAutopilot()
    bridge, world_bus, clock, heard = _bridge(autopilot)
    bridge.prepare(stop=type("Never", (), {"is_set": lambda self: False})())  # type: ignore[arg-type]
    setpoints, world_events = _world(world_bus, clock)
    setpoints.send_message({"v": 2.0, "omega": 0.3}, 1.0)
    bridge.take_messages()
    bridge.drive()
    # the world stops the vehicle: zero velocity, then HOLD, once
    world_events.send_message({"vehicle": "v2", "what": "command_timeout", "detail": ""}, 2.0)
    world_events.send_message({"vehicle": "v1", "what": "command_timeout", "detail": ""}, 2.0)  # another vehicle's: not ours
    bridge.take_messages()
    bridge.drive()
    bridge.drive()
    assert autopilot.asked[-2:] == [("velocity", 0.0, 0.0), ("hold",)]
    world_events.send_message({"vehicle": "v2", "what": "command_resumed", "detail": ""}, 3.0)
    setpoints.send_message({"v": 1.0, "omega": 0.0}, 3.0)
    bridge.take_messages()
    bridge.drive()  # GUIDED asked for again
    bridge.drive()  # and, in GUIDED, driven
    assert autopilot.asked[-2:] == [("guided",), ("velocity", 1.0, 0.0)]
    # the world's setpoints stop (the world is gone): HOLD after SETPOINT_SILENCE s of wall time, not before
    clock.advance(SETPOINT_SILENCE * 0.9)
    bridge.drive()
    assert autopilot.asked[-1] == ("velocity", 1.0, 0.0)
    clock.advance(SETPOINT_SILENCE * 0.2)
    bridge.drive()
    assert autopilot.asked[-2:] == [("velocity", 0.0, 0.0), ("hold",)]
    said = [(m.what, m.detail) for kind, m in heard if kind == "event" and isinstance(m, Event)]
    assert [what for what, _ in said if what in ("autopilot_hold", "autopilot_guided")] == ["autopilot_hold", "autopilot_guided", "autopilot_hold"]
    assert "the world's setpoints stopped" in said[-1][1]


def test_a_bridge_ends_with_the_run_standing_its_rover_down_and_a_refusal_is_one_line() -> None:
    autopilot = StandInAutopilot()
    bridge, world_bus, clock, heard = _bridge(autopilot)
    _setpoints, world_events = _world(world_bus, clock)
    world_events.send_message({"vehicle": "", "what": "finished", "detail": ""}, 60.0)

    class Never:
        def is_set(self) -> bool:
            return False

    result = bridge.run(Never())  # type: ignore[arg-type]
    assert result.code == 0 and "ended HOLD, disarmed (the world finished the run)" in result.summary
    assert autopilot.asked[-2:] == [("stand_down",), ("close",)]
    said = [m.what for kind, m in heard if kind == "event" and isinstance(m, Event)]
    assert said[-1] == "autopilot_stood_down"
    refusing = StandInAutopilot(refuse="sysid 2 at tcp:127.0.0.1:5770 refused arming within 120 s of its time")
    bridge, _bus, _clock, heard = _bridge(refusing)
    result = bridge.run(Never())  # type: ignore[arg-type]
    assert result.code == 1 and result.summary == "bridge v2: sysid 2 at tcp:127.0.0.1:5770 refused arming within 120 s of its time"
    assert "\n" not in result.summary and ("velocity", 2.0, 0.3) not in refusing.asked
    assert [m.what for kind, m in heard if kind == "event" and isinstance(m, Event)][-1] == "autopilot_refused"
    assert math.isinf(bridge.setpoint_at)  # never driven
    with pytest.raises(ValueError, match="not a MAVLink vehicle"):
        BridgeAgent(parse_config(config_dict("triangle_sitl")), "r", MemoryBus(), ManualClock(), refusing, INSTANCE)  # type: ignore[arg-type]


def test_a_bridge_process_is_no_ros2_node_and_says_its_autopilots_refusal_as_its_result() -> None:
    from agents.process import ProcessParts, run_role

    data = config_dict("triangle_sitl")
    data["ros2"] = {"domain_id": 3}
    config = parse_config(data)
    nodes: list[str] = []
    refusing = StandInAutopilot(refuse="sysid 1 at tcp:127.0.0.1:5760 refused GUIDED within 120 s of its time")
    parts = ProcessParts(open_bus=lambda callbacks: MemoryBus(), plant=lambda *args: None,  # type: ignore[arg-type,return-value]
                         ros2_node=lambda bus, wall_ns, name: nodes.append(name),  # type: ignore[func-returns-value]
                         open_log=lambda path: None,  # type: ignore[arg-type,return-value]
                         autopilot=lambda vehicle, clock, tlog, speed: refusing)  # type: ignore[arg-type,return-value]
    handlers = {number: signal.getsignal(number) for number in (signal.SIGINT, signal.SIGTERM)}
    try:  # a process's role installs its stop on SIGINT and SIGTERM: pytest's own are put back
        result = run_role("bridge", config, parts, "v1", out="run.mcap", instance=INSTANCE)
    finally:
        for number, handler in handlers.items():
            signal.signal(number, handler)
    assert result.code == 1 and result.summary == "bridge v1: sysid 1 at tcp:127.0.0.1:5760 refused GUIDED within 120 s of its time"
    assert nodes == []  # its vehicle's process is the ROS 2 node; three bridges would be three nodes named "bridge"
    with pytest.raises(ValueError, match="--vehicle must name a MAVLink vehicle"):
        run_role("bridge", config, parts, "r", instance=INSTANCE)
