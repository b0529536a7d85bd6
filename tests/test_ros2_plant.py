"""ROS 2 robots as plants: fleet's world drives robots that speak rmw_zenoh's wire (cmd_vel out, odom in)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import zenoh
from conftest import config_dict
from e2e import fleet_argv, free_port, launched, run_marker
from simhelp import run as simulate
from typer.testing import CliRunner

from bus import keys
from bus.memory import MemoryBus
from bus.messages import Event
from bus.ros2.messages import ODOMETRY, POSE_STAMPED
from bus.ros2.node import Node
from bus.ros2.robots import RESEND_PERIOD, STOP_REPEATS, Robot, Ros2Robots
from fleet.analysis import load_run
from fleet.cli import app
from fleet.config import parse_config
from fleet.core.kinematics import compose_poses
from fleet.core.plant import PlantState, RowsPlant, UnicyclePlant
from fleet.deploy.generate import dump_toml
from fleet.log.reader import LogReader
from fleet.sim.simulator import Simulation

ROBOT = Path(__file__).with_name("ros2_robot.py")


def test_poses_in_a_robots_odometry_frame_are_placed_in_the_fleets_by_its_offset() -> None:
    assert compose_poses((1.0, 2.0, math.pi / 2), (1.0, 0.0, 0.25)) == pytest.approx([1.0, 3.0, math.pi / 2 + 0.25])
    many = compose_poses(np.array([[0.0, 0.0, 0.0], [-1.0, 0.0, math.pi]]), np.array([[2.0, 1.0, 0.5], [2.0, 1.0, 3.0]]))
    assert many == pytest.approx(np.array([[2.0, 1.0, 0.5], [-3.0, -1.0, 3.0 + math.pi - 2 * math.pi]]))


def test_a_mixed_fleet_moves_each_row_through_its_own_plant() -> None:
    class Frozen(UnicyclePlant):
        def step(self, state: PlantState, command: np.ndarray, dt: float) -> PlantState:
            return state

    plant = RowsPlant([([1], Frozen()), ([0, 2], UnicyclePlant())])
    state = PlantState(np.zeros((3, 3)), np.zeros((3, 2)))
    moved = plant.step(state, np.array([[1.0, 0.0], [1.0, 0.0], [2.0, 0.0]]), 0.5)
    assert moved.pose[:, 0] == pytest.approx([0.5, 0.0, 1.0])
    assert plant.heard(3).tolist() == [True, True, True]
    assert not plant.remote  # simulated rows only: the world need not ask who is heard
    with pytest.raises(ValueError, match="rows must be 0..n-1"):
        RowsPlant([([0], UnicyclePlant()), ([0, 2], UnicyclePlant())])


def test_robots_report_through_odometry_go_stale_and_get_their_commands_and_a_last_stop() -> None:
    bus, now = MemoryBus(), [100.0]
    world = Node(bus, 0, "world", lambda: 1)
    robot = Robot("v1", "/v1/cmd_vel", "/v1/odom", "odometry", (10.0, 0.0, math.pi / 2), stale_after=0.5)
    plant = Ros2Robots(world, [robot], lambda: now[0])
    driver = Node(bus.sibling(), 0, "base", lambda: 2)
    odometry = driver.publisher("/v1/odom", ODOMETRY)
    commands: list[tuple[float, float]] = []
    driver.subscribe("/v1/cmd_vel", "geometry_msgs/msg/Twist", lambda m: commands.append((m.linear.x, m.angular.z)))
    state = PlantState(np.array([[0.0, 0.0, 0.0]]), np.zeros((1, 2)))
    assert not plant.heard(1).any()  # nothing reported yet: the world waits
    assert plant.remote and RowsPlant([([0], plant), ([1], UnicyclePlant())]).remote
    odometry.publish(driver.messages.odometry(0, "odom", "base_link", (2.0, 0.0, 0.0), 0.5, 0.1))
    assert plant.heard(1).all()
    assert plant.measure(state) == pytest.approx(np.array([[10.0, 2.0, math.pi / 2]]))
    moved = plant.step(state, np.array([[0.5, 0.1]]), 0.01)
    assert moved.pose == pytest.approx(np.array([[10.0, 2.0, math.pi / 2]])) and moved.applied == pytest.approx(np.array([[0.5, 0.1]]))
    plant.step(moved, np.array([[0.5, 0.1]]), 0.01)  # unchanged and recent: not sent again
    now[0] += RESEND_PERIOD + 1e-6
    plant.step(moved, np.array([[0.5, 0.1]]), 0.01)  # held for RESEND_PERIOD: sent again
    plant.step(moved, np.array([[0.7, 0.0]]), 0.01)  # changed: sent
    assert commands == [(0.5, 0.1), (0.5, 0.1), (0.7, 0.0)]
    now[0] += 0.6
    assert not plant.heard(1).any()  # stale after 0.5 s
    plant.close()
    assert commands[-STOP_REPEATS:] == [(0.0, 0.0)] * STOP_REPEATS
    driver.bus.publish(odometry.key, b"\x00\x01\x00\x00nonsense")
    assert plant.node.undecodable == 1 and plant.reports.tolist() == [1]


def test_a_pose_source_such_as_motion_capture_gives_the_pose_and_the_command_stands_for_the_velocity() -> None:
    bus = MemoryBus()
    plant = Ros2Robots(Node(bus, 0, "world", lambda: 1), [Robot("v2", "/v2/cmd_vel", "/mocap/v2", "pose", (0.0, 0.0, 0.0), 1.0)],
                       lambda: 0.0)
    mocap = Node(bus.sibling(), 0, "mocap", lambda: 2)
    mocap.publisher("/mocap/v2", POSE_STAMPED).publish(mocap.messages.pose_stamped(5, "map", (3.0, -1.0, 0.5)))
    state = PlantState(np.zeros((1, 3)), np.zeros((1, 2)))
    assert plant.measure(state) == pytest.approx(np.array([[3.0, -1.0, 0.5]]))
    assert plant.moving(state, np.array([[0.4, 0.2]])) == pytest.approx(np.array([[0.4, 0.2]]))


def _robots_config(tmp_path: Path, router: str, robots: tuple[str, ...], duration: float, **plant: object) -> Path:
    data = config_dict("triangle")
    data["run"]["duration"] = duration
    data["ros2"] = {"domain_id": 4}
    data["bus"] = {"connect": [router]}
    for vehicle in data["vehicles"]:
        if vehicle["name"] in robots:  # the robot's odometry starts at zero where it stands: its start pose is the offset
            vehicle["plant"] = {"kind": "ros2", "offset": list(vehicle["pose"]), **plant}
    path = tmp_path / "robots.toml"
    path.write_text(dump_toml(data))
    return path


def test_a_config_with_robots_is_refused_by_the_simulator_at_another_speed_and_with_secrets(tmp_path: Path) -> None:
    path = _robots_config(tmp_path, "tcp/127.0.0.1:7447", ("v1",), 10.0)
    result = CliRunner().invoke(app, ["sim", str(path), "--out", str(tmp_path / "sim.mcap")])
    assert result.exit_code == 2 and "v1 are ROS 2 robots" in result.output and "fleet up" in result.output
    assert not (tmp_path / "sim.mcap").exists()
    result = CliRunner().invoke(app, ["up", str(path), "--speed", "2", "--out", str(tmp_path / "up.mcap")])
    assert result.exit_code == 2 and "--speed 2: v1 are ROS 2 robots" in result.output
    secrets = tmp_path / "secrets"
    secrets.mkdir()
    for command in (["up", str(path), "--secrets", str(secrets)], ["agent", "world", str(path), "--secrets", str(secrets)]):
        result = CliRunner().invoke(app, command)
        assert result.exit_code == 2 and "a run with [ros2] cannot be secured yet" in result.output, command
    data = config_dict("triangle")
    data["ros2"] = {}
    data["vehicles"][0]["plant"] = {"kind": "ros2"}
    with pytest.raises(ValueError, match="the simulator has no plant for them"):
        Simulation(parse_config(data))


class Router:
    """A Zenoh router on loopback, as rmw_zenohd is."""

    def __init__(self) -> None:
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        config = zenoh.Config()
        config.insert_json5("mode", '"router"')
        config.insert_json5("listen/endpoints", json.dumps([self.endpoint]))
        config.insert_json5("scouting/multicast/enabled", "false")
        self.session = zenoh.open(config)

    def close(self) -> None:
        self.session.close()


def _start_robots(router: Router, names: tuple[str, ...], *extra: str) -> dict[str, subprocess.Popen[str]]:
    return {name: subprocess.Popen([sys.executable, str(ROBOT), name, "--connect", router.endpoint, "--domain", "4", *extra],
                                   stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for name in names}


def _stop_robots(robots: dict[str, subprocess.Popen[str]]) -> dict[str, dict]:
    reports = {}
    for name, process in robots.items():
        if process.poll() is None:
            process.terminate()
        out, err = process.communicate(timeout=20)
        assert process.returncode == 0, err
        reports[name] = json.loads(out.strip().splitlines()[-1])
    return reports


def test_the_triangle_of_ros2_robots_converges_as_in_fleet_sim_and_its_log_replays(tmp_path: Path) -> None:
    router = Router()
    names = ("v1", "v2", "v3")
    robots = _start_robots(router, names)
    try:
        path = _robots_config(tmp_path, router.endpoint, names, 30.0)
        out = tmp_path / "robots.mcap"
        argv = fleet_argv("up", str(path), "--out", str(out), "-q", "--hub", f"tcp/127.0.0.1:{free_port()}")
        with launched(argv, run_marker(out)) as process:
            output, _ = process.communicate(timeout=240)
        assert process.returncode == 0, output.decode(errors="replace")
    finally:
        reports = _stop_robots(robots)
        router.close()
    data = config_dict("triangle")
    data["run"]["duration"] = 30.0
    _t, simulated, _snaps = simulate(data)
    run = load_run(out)
    for index, name in enumerate(names):
        report = reports[name]
        assert report["codec"] in ("rclpy", "rosbags") and report["cmd_without_attachment"] == 0 and report["cmd_undecodable"] == 0
        assert report["cmd_received"] > 500  # 20 Hz for 30 s
        assert report["last_cmd"] == [0.0, 0.0]  # left at rest
        _, formation = run.formation_error(name)
        # the formation converges as in fleet sim: within 0.1 m of the simulated unicycles' after 30 s of the real robot's lag
        assert formation[-1] < simulated[-1, index] + 0.1, (name, formation[-1], simulated[-1, index])
        assert formation[0] > 1.0  # it had somewhere to go
    check = subprocess.run(fleet_argv("replay", str(out), "--check"), capture_output=True, timeout=120)
    assert check.returncode == 0, check.stdout.decode() + check.stderr.decode()
    assert "reproduced exactly" in " ".join(check.stdout.decode().split())


def test_a_robot_whose_odometry_stops_is_stopped_and_hidden_and_its_followers_fail_safe(tmp_path: Path) -> None:
    router = Router()
    robots = _start_robots(router, ("v1",), "--stop-odometry-after", "6")
    try:
        path = _robots_config(tmp_path, router.endpoint, ("v1",), 14.0)
        out = tmp_path / "stale.mcap"
        argv = fleet_argv("up", str(path), "--out", str(out), "-q", "--hub", f"tcp/127.0.0.1:{free_port()}")
        with launched(argv, run_marker(out)) as process:
            output, _ = process.communicate(timeout=240)
        text = output.decode(errors="replace")
    finally:
        reports = _stop_robots(robots)
        router.close()
    assert process.returncode == 0, text
    records = list(LogReader(out).records())
    world_events = [r.message for r in records if isinstance(r.message, Event) and r.topic == keys.world_event("triangle")]
    lost = [e for e in world_events if e.vehicle == "v1" and e.what == "plant_lost"]
    assert len(lost) == 1, [(e.vehicle, e.what) for e in world_events]
    world_poses = [r.message.header.t for r in records if r.topic == keys.world_pose("triangle", "v1")]
    assert max(world_poses) < lost[0].header.t + 0.1  # no pose of it after: withheld
    own = [r.message for r in records if isinstance(r.message, Event) and r.topic == keys.event("triangle", "v1")]
    assert any(e.what == "mode_stop" for e in own)  # its own process, blind, stops
    follower = [r.message for r in records if isinstance(r.message, Event) and r.topic == keys.event("triangle", "v3")]
    # v3 follows v1: with v1's pose gone quiet it predicts, then stops (links.on_leader_lost)
    assert any(e.what in ("mode_predict", "mode_stop") and e.header.t > lost[0].header.t for e in follower), \
        [(e.leader, e.what, e.detail) for e in follower]
    assert reports["v1"]["last_cmd"] == [0.0, 0.0]  # the robot got zero velocity
    v2 = [r.message for r in records if r.topic == keys.world_pose("triangle", "v2")]
    assert max(m.header.t for m in v2) > 13.0  # the simulated vehicles ran on to the end
    _, formation = load_run(out).formation_error("v2")
    assert formation[-1] < 0.2 < formation[0]  # and v2, simulated and following the reference only, converged beside the robot


def test_a_robot_that_never_reports_is_named_and_the_run_does_not_start(tmp_path: Path) -> None:
    router = Router()
    try:
        path = _robots_config(tmp_path, router.endpoint, ("v2",), 10.0)
        out = tmp_path / "silent.mcap"
        argv = fleet_argv("up", str(path), "--out", str(out), "-q", "--start-timeout", "4", "--hub", f"tcp/127.0.0.1:{free_port()}")
        with launched(argv, run_marker(out)) as process:
            output, _ = process.communicate(timeout=120)
    finally:
        router.close()
    text = " ".join(output.decode(errors="replace").split())
    assert process.returncode == 1, text
    assert "never heard the ROS 2 robots' poses (v2 on /v2/odom) within 4 s: the run did not start" in text
    poses = [r for r in LogReader(out).records() if r.topic == keys.world_pose("triangle", "v1")]
    assert poses == []  # nobody was driven
