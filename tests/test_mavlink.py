"""MAVLink vehicles without an autopilot: the frame, the config, the world's plant, the plan of fleet sitl, refusals."""

from __future__ import annotations

import math
import socket
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import config_dict
from pymavlink import mavutil
from typer.testing import CliRunner

from agents import sitl
from agents.launcher import plan
from bus import keys
from bus.clock import SystemClock
from bus.link import LinkPublisher, Sender
from bus.mavlink.autopilot import Autopilot, AutopilotError
from bus.mavlink.rovers import MAX_EXTRAPOLATION, RESEND_PERIOD, STOP_REPEATS, MavlinkRovers, Rover
from bus.memory import MemoryBus
from bus.messages import COMPID_BRIDGE, Setpoint
from fleet.cli import app
from fleet.config import ConfigError, load_config, parse_config
from fleet.core.geodesy import enu_from_geodetic, geodetic_from_enu, heading_from_yaw, yaw_from_heading
from fleet.core.kinematics import integrate_unicycle
from fleet.core.plant import PlantState, RowsPlant, UnicyclePlant
from fleet.deploy.generate import dump_toml

ROOT = Path(__file__).resolve().parents[1]
ORIGIN = (-35.363261, 149.165230, 584.0)


def _mavlink_config(names: tuple[str, ...] = ("v1", "v2", "v3")) -> dict:
    data = config_dict("triangle")
    data["mavlink"] = {"origin": list(ORIGIN)}
    for index, vehicle in enumerate(data["vehicles"]):
        if vehicle["name"] in names:
            vehicle["plant"] = {"kind": "mavlink", "url": f"tcp:127.0.0.1:{5760 + 10 * index}", "sysid": index + 1}
    return data


def test_positions_round_trip_through_latitude_and_longitude_and_headings_turn_from_north_to_east() -> None:
    for east, north in ((0.0, 0.0), (10.0, -20.0), (-1234.5, 987.6), (20_000.0, 15_000.0)):
        lat, lon, alt = geodetic_from_enu(east, north, 0.0, ORIGIN)
        assert enu_from_geodetic(lat, lon, alt, ORIGIN) == pytest.approx([east, north, 0.0], abs=1e-6)
    # a degree of latitude there is 110.9 km (WGS-84 at 35 S), a degree of longitude 90.9 km
    assert enu_from_geodetic(ORIGIN[0] + 1e-5, ORIGIN[1], ORIGIN[2], ORIGIN)[1] == pytest.approx(1.1092, abs=1e-3)
    assert enu_from_geodetic(ORIGIN[0], ORIGIN[1] + 1e-5, ORIGIN[2], ORIGIN)[0] == pytest.approx(0.9093, abs=1e-3)
    many = enu_from_geodetic(np.array([ORIGIN[0]] * 2), np.array([ORIGIN[1], ORIGIN[1] + 1e-5]), np.array([ORIGIN[2]] * 2), ORIGIN)
    assert many.shape == (2, 3)
    assert heading_from_yaw(0.0) == pytest.approx(math.pi / 2)  # north
    assert heading_from_yaw(math.pi / 2) == pytest.approx(0.0)  # east
    assert heading_from_yaw(math.pi) == pytest.approx(-math.pi / 2)  # south
    for heading in np.linspace(-3.0, 3.0, 13):
        assert heading_from_yaw(yaw_from_heading(heading)) == pytest.approx(heading)
    with pytest.raises(ValueError, match="latitude"):
        enu_from_geodetic(0.0, 0.0, 0.0, (91.0, 0.0, 0.0))


def test_the_config_names_what_is_wrong_with_a_mavlink_vehicle() -> None:
    config = parse_config(_mavlink_config())
    assert config.mavlink_vehicles == ("v1", "v2", "v3") and config.real_vehicles == ("v1", "v2", "v3")
    assert config.mavlink_plant("v2").port() == 5770
    without = _mavlink_config()
    del without["mavlink"]
    with pytest.raises(ConfigError, match=r"mavlink.*needs a \[mavlink\] table"):
        parse_config(without)
    same = _mavlink_config()
    same["vehicles"][1]["plant"] = dict(same["vehicles"][0]["plant"])
    with pytest.raises(ConfigError, match="v1 and v2 are the same autopilot"):
        parse_config(same)
    bad_url = _mavlink_config(("v1",))
    bad_url["vehicles"][0]["plant"]["url"] = "http://127.0.0.1:5760"
    with pytest.raises(ConfigError, match="url"):
        parse_config(bad_url)
    clash = _mavlink_config(("v1",))
    clash["mavlink"]["system_id"] = 1
    with pytest.raises(ConfigError, match="system_id"):
        parse_config(clash)
    off_earth = _mavlink_config(("v1",))
    off_earth["mavlink"]["origin"] = [95.0, 0.0, 0.0]
    with pytest.raises(ConfigError, match="origin"):
        parse_config(off_earth)
    named = _mavlink_config(("v1",))
    named["vehicles"][1]["name"] = "v2.mavlink"
    for edge in named["edges"]:
        edge["leader"] = "v2.mavlink" if edge["leader"] == "v2" else edge["leader"]
        edge["follower"] = "v2.mavlink" if edge["follower"] == "v2" else edge["follower"]
    with pytest.raises(ConfigError, match="the bridges'"):
        parse_config(named)
    assert load_config(ROOT / "configs" / "triangle_sitl.toml").mavlink_vehicles == ("v1", "v2", "v3")


class StoppedClock(SystemClock):
    """The wall clock's stamps, and a monotonic clock that moves only when told to."""

    def __init__(self) -> None:
        super().__init__()
        self.now = 100.0

    def monotonic(self) -> float:
        return self.now


def test_the_worlds_plant_hears_a_vehicle_only_while_its_bridge_reports_it_armed_in_guided() -> None:
    bus, clock = MemoryBus(), StoppedClock()
    rover = Rover("v1", "v1.mavlink", 1, stale_after=0.3)
    plant = MavlinkRovers(bus, "run", [rover], clock, Sender(0, 2, 1, instance=7), speed=2.0)
    bridge_bus = bus.sibling()
    report = LinkPublisher(bridge_bus, keys.autopilot("run", "v1.mavlink"), "autopilot", Sender(1, COMPID_BRIDGE, 5, 7), clock)
    setpoints: list[Setpoint] = []
    from bus.codec import decode

    bridge_bus.subscribe(keys.setpoint("run", "v1.mavlink"), lambda key, payload: setpoints.append(decode("setpoint", payload)))  # type: ignore[arg-type]
    state = PlantState(np.array([[0.0, 0.0, 0.0]]), np.zeros((1, 2)))
    assert plant.remote and not plant.heard(1).any()
    body = {"x": 3.0, "y": 4.0, "theta": 0.5, "v": 1.0, "omega": 0.1, "autopilot_ms": 1000, "armed": True, "mode": "MANUAL", "ready": False}
    report.send_message(body, 0.0)
    assert not plant.heard(1).any()  # armed, but not in GUIDED: not driven yet
    report.send_message({**body, "mode": "GUIDED", "ready": True}, 0.0)
    assert plant.heard(1).all()
    assert plant.measure(state) == pytest.approx(np.array([[3.0, 4.0, 0.5]]))
    moved = plant.step(state, np.array([[1.5, -0.2]]), 0.05)
    assert moved.pose == pytest.approx(np.array([[3.0, 4.0, 0.5]])) and moved.applied == pytest.approx(np.array([[1.0, 0.1]]))
    plant.step(moved, np.array([[1.5, -0.2]]), 0.05)  # unchanged and recent: not sent again
    clock.now += RESEND_PERIOD + 1e-9
    # a report 0.1 s of wall time old at speed 2 is carried 0.2 s of the run's time along its own (v, omega)
    assert plant.measure(state) == pytest.approx(integrate_unicycle(np.array([[3.0, 4.0, 0.5]]), [1.0], [0.1], 0.2))
    plant.step(moved, np.array([[1.5, -0.2]]), 0.05)  # held: sent again, so that the bridge knows the world is there
    plant.step(moved, np.array([[0.0, 0.0]]), 0.05)
    assert [(s.v, s.omega) for s in setpoints] == [(1.5, -0.2), (1.5, -0.2), (0.0, 0.0)]
    assert [s.header.seq for s in setpoints] == [0, 1, 2] and setpoints[-1].header.t == pytest.approx(0.15)
    forged = LinkPublisher(bridge_bus, keys.autopilot("run", "v1.mavlink"), "autopilot", Sender(9, COMPID_BRIDGE, 5, 7), clock)
    forged.send_message({**body, "x": 100.0, "mode": "GUIDED", "ready": True}, 0.0)
    assert plant.measure(state)[0, 0] < 3.3 and plant.receivers[0].dropped["sysid"] == 1  # not its vehicle's sysid
    clock.now += 0.25
    assert not plant.heard(1).any()  # stale
    assert plant.measure(state) == pytest.approx(integrate_unicycle(np.array([[3.0, 4.0, 0.5]]), [1.0], [0.1], MAX_EXTRAPOLATION))
    plant.close()
    assert [(s.v, s.omega) for s in setpoints[-STOP_REPEATS:]] == [(0.0, 0.0)] * STOP_REPEATS
    mixed = RowsPlant([([1], plant), ([0, 2], UnicyclePlant())])
    assert mixed.remote and mixed.heard(3).tolist() == [True, False, True]


def test_fleet_sitl_homes_each_autopilot_at_its_start_pose_and_refuses_what_sitl_cannot_be(tmp_path: Path) -> None:
    config = parse_config(_mavlink_config())
    binary = tmp_path / "ardurover"
    binary.write_text("#!/bin/sh\n")
    binary.chmod(0o755)
    parameters = tmp_path / "rover.parm"
    parameters.write_text("")
    plans = sitl.plan(config, binary, [parameters], 5.0, tmp_path / "sitl")
    assert [(p.vehicle, p.instance, p.port, p.sysid) for p in plans] == [("v1", 0, 5760, 1), ("v2", 1, 5770, 2), ("v3", 2, 5780, 3)]
    for p, vehicle in zip(plans, config.vehicles):
        lat, lon, alt, heading_deg = p.home
        assert enu_from_geodetic(lat, lon, alt, ORIGIN)[:2] == pytest.approx(vehicle.pose[:2], abs=1e-6)
        assert heading_from_yaw(math.radians(heading_deg)) == pytest.approx(vehicle.pose[2])
        assert ["--speedup", "5", "--defaults", str(parameters.resolve()), f"-I{p.instance}", "--sysid", str(p.sysid)] == list(p.argv[3:10])
    not_sitl = _mavlink_config(("v1",))
    not_sitl["vehicles"][0]["plant"]["url"] = "udpin:0.0.0.0:14550"
    with pytest.raises(sitl.SitlError, match="v1: url udpin:0.0.0.0:14550 is not a SITL's"):
        sitl.plan(parse_config(not_sitl), binary, [parameters], 1.0, tmp_path)
    with pytest.raises(sitl.SitlError, match="not an executable file"):
        sitl.plan(config, tmp_path / "missing", [parameters], 1.0, tmp_path)
    with pytest.raises(sitl.SitlError, match="no MAVLink vehicles"):
        sitl.plan(parse_config(config_dict("triangle")), binary, [parameters], 1.0, tmp_path)


def test_the_commands_refuse_mavlink_vehicles_where_they_cannot_drive_them_in_one_line(tmp_path: Path) -> None:
    runner = CliRunner()
    config = ROOT / "configs" / "triangle_sitl.toml"
    result = runner.invoke(app, ["sim", str(config)])
    assert result.exit_code == 2 and result.output.count("\n") == 1
    assert "v1, v2, v3 are MAVLink vehicles (plant kind \"mavlink\")" in result.output
    result = runner.invoke(app, ["sitl", str(config), "--ardurover", str(tmp_path / "nothing")])
    assert result.exit_code == 2 and result.output.count("\n") == 1 and "not an executable file" in result.output
    (tmp_path / "secrets").mkdir()
    result = runner.invoke(app, ["up", str(config), "--secrets", str(tmp_path / "secrets")])
    assert result.exit_code == 2 and "MAVLink vehicles (v1, v2, v3) cannot be secured" in result.output


def test_fleet_up_starts_a_bridge_per_mavlink_vehicle_before_the_vehicles_and_waits_for_its_arming(tmp_path: Path) -> None:
    data = _mavlink_config(("v2",))
    config = parse_config(data)
    children = plan(config, tmp_path / "config.toml", tmp_path / "run.mcap", tmp_path, 5.0, None)
    names = [c.name for c in children]
    assert names == ["recorder", "v2.mavlink", "r", "v1", "v2", "v3", "world"]
    bridge = children[1]
    assert bridge.role == "bridge" and bridge.argv[bridge.argv.index("--vehicle") + 1] == "v2" and "--wait-for-recorder" in bridge.argv
    world = children[-1]
    timeout = float(world.argv[world.argv.index("--start-timeout") + 1])
    assert timeout == pytest.approx(30.0 + 2.0 * 3 + config.mavlink.ready_timeout / 5.0)  # type: ignore[union-attr]
    (tmp_path / "c.toml").write_text(dump_toml(data))
    assert load_config(tmp_path / "c.toml").mavlink_vehicles == ("v2",)


class FakeAutopilot:
    """A TCP peer that speaks MAVLink through pymavlink as some other vehicle would: a PX4 quadrotor."""

    def __init__(self, kind: int, autopilot: int) -> None:
        self.server = socket.create_server(("127.0.0.1", 0))
        self.port = self.server.getsockname()[1]
        self.kind, self.autopilot = kind, autopilot
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self) -> None:
        connection, _ = self.server.accept()
        mav = mavutil.mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        while not self.stop.wait(0.1):
            try:
                connection.sendall(mav.heartbeat_encode(self.kind, self.autopilot, 0, 0, 3).pack(mav))
            except OSError:
                break
        connection.close()

    def close(self) -> None:
        self.stop.set()
        self.thread.join(timeout=5)
        self.server.close()


def test_an_autopilot_that_is_not_an_ardupilot_rover_is_refused_naming_what_it_is(tmp_path: Path) -> None:
    fake = FakeAutopilot(mavutil.mavlink.MAV_TYPE_QUADROTOR, mavutil.mavlink.MAV_AUTOPILOT_PX4)
    link = Autopilot(f"tcp:127.0.0.1:{fake.port}", (1, 1), (245, 191), ORIGIN, time.monotonic, tlog=tmp_path / "x.tlog")
    try:
        with pytest.raises(AutopilotError, match=r"is type 2, autopilot 12: fleet drives ArduPilot rovers"):
            link.open(timeout=5.0)
    finally:
        link.close()
        fake.close()
    # what it heard is in the telemetry log, readable by pymavlink's own log reader
    log = mavutil.mavlink_connection(str(tmp_path / "x.tlog"))
    heartbeats = []
    while (message := log.recv_match(type="HEARTBEAT")) is not None:
        heartbeats.append((message.get_srcSystem(), message.type))
    assert (1, mavutil.mavlink.MAV_TYPE_QUADROTOR) in heartbeats  # its own
    assert (245, mavutil.mavlink.MAV_TYPE_ONBOARD_CONTROLLER) in heartbeats  # ours to it
    silent = Autopilot("tcp:127.0.0.1:9", (1, 1), (245, 191), ORIGIN, time.monotonic)
    with pytest.raises(AutopilotError, match="cannot reach the autopilot at tcp:127.0.0.1:9"):
        silent.open(timeout=0.5)
    silent.close()


def test_a_compose_file_runs_a_bridge_per_mavlink_vehicle_and_is_refused_with_secrets(tmp_path: Path) -> None:
    import yaml

    runner = CliRunner()
    config = ROOT / "configs" / "triangle_sitl.toml"
    result = runner.invoke(app, ["compose", str(config)])
    assert result.exit_code == 0, result.output
    services = yaml.safe_load(result.output)["services"]
    assert [name for name in services if name.startswith("bridge-")] == ["bridge-v1", "bridge-v2", "bridge-v3"]
    bridge = services["bridge-v2"]["command"]
    assert bridge[:3] == ["fleet", "agent", "bridge"] and bridge[bridge.index("--vehicle") + 1] == "v2" and "--wait-for-recorder" in bridge
    world = services["world"]["command"]
    assert float(world[world.index("--start-timeout") + 1]) == 30.0 + 120.0  # and for the rovers' arming
    (tmp_path / "router.json5").write_text("{}")
    result = runner.invoke(app, ["compose", str(config), "--secrets", str(tmp_path)])
    assert result.exit_code == 2 and result.output.count("\n") == 1 and "bridges have no credentials" in result.output
