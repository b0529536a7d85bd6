"""fleet's vehicles as ArduPilot rovers: real Rover SITL autopilots over MAVLink, driven by real fleet processes.

They need ArduPilot's Rover SITL binary (``../shared/sitl/ardurover``, or ``FLEET_ARDUROVER``) and skip without
it, naming what is missing. SITL runs at :data:`SPEEDUP` times the wall clock, and so do the runs. One rover is
shared by the tests that leave it whole; those that kill an autopilot or break its arming have their own.
"""

from __future__ import annotations

import itertools
import math
import os
import signal
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from conftest import config_dict
from e2e import command_lines_mentioning, fleet_argv, free_port, launched, run_marker, wait_for
from pymavlink import mavutil

from agents import sitl
from bus import keys
from bus.messages import AutopilotState, Event, Setpoint
from fleet.analysis import load_run
from fleet.config import parse_config
from fleet.deploy.generate import dump_toml
from fleet.log.reader import LogReader

ROOT = Path(__file__).resolve().parents[1]
SPEEDUP = 4.0  # at 5, the run's command timeout (0.5 s) is 0.1 s of wall time, which a loaded machine can miss
SHARED_INSTANCE = 3  # the shared rover: SERIAL0 on 5790, SERIAL1 on 5792
KILLED_INSTANCE = 4
REFUSING_INSTANCE = 5


def _ardurover() -> Path | None:
    candidates = [os.environ.get("FLEET_ARDUROVER", ""), str(ROOT.parent / "shared" / "sitl" / "ardurover"), "/work/shared/sitl/ardurover"]
    for candidate in candidates:
        if candidate and Path(candidate).is_file() and os.access(candidate, os.X_OK):
            return Path(candidate)
    return None


ARDUROVER = _ardurover()
pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(ARDUROVER is None, reason="ArduPilot Rover SITL not found: set FLEET_ARDUROVER or put it at ../shared/sitl/ardurover"),
]


def _port(instance: int, serial: int = 0) -> int:
    return sitl.SITL_BASE_PORT + sitl.SITL_PORT_STEP * instance + (0 if serial == 0 else serial + 1)


def _rover_config(instances: dict[str, int], duration: float, name: str = "sitl") -> dict:
    """configs/triangle_sitl.toml (its law and limits), its vehicles in `instances` SITL rovers, the others simulated."""
    data = config_dict("triangle_sitl")
    data["run"].update(name=name, duration=duration)
    for vehicle in data["vehicles"]:
        if vehicle["name"] in instances:
            vehicle["plant"] = {"kind": "mavlink", "url": f"tcp:127.0.0.1:{_port(instances[vehicle['name']])}", "sysid": 1}
        else:
            del vehicle["plant"]
    return data


def _one_rover(instance: int, duration: float) -> dict:
    """One vehicle, the rover, on the reference's circle itself."""
    data = _rover_config({"v1": instance}, duration, "circle")
    data["vehicles"] = data["vehicles"][:1]
    data["edges"] = [{"leader": "r", "follower": "v1", "d": [0.0, 0.0]}]
    return data


@pytest.fixture(scope="module")
def shared_rover(tmp_path_factory: pytest.TempPathFactory) -> Iterator[sitl.SitlPlan]:
    """A Rover SITL homed at v1's start pose, for the tests that leave it whole (each leaves it in HOLD)."""
    assert ARDUROVER is not None
    folder = tmp_path_factory.mktemp("shared_rover")
    config = parse_config(_rover_config({"v1": SHARED_INSTANCE}, 10.0))
    plans = sitl.plan(config, ARDUROVER, [ARDUROVER.parent / "rover.parm"], SPEEDUP, folder)
    processes = sitl.start(plans)
    try:
        yield plans[0]
    finally:
        sitl.stop(processes)


def _write(tmp_path: Path, data: dict, name: str) -> Path:
    path = tmp_path / f"{name}.toml"
    path.write_text(dump_toml(data))
    return path


def _up(path: Path, out: Path, *extra: str, timeout: float = 300) -> tuple[int, str]:
    argv = fleet_argv("up", str(path), "--out", str(out), "-q", "--speed", str(SPEEDUP), "--hub", f"tcp/127.0.0.1:{free_port()}", *extra)
    with launched(argv, run_marker(out)) as process:
        output, _ = process.communicate(timeout=timeout)
    return process.returncode, output.decode(errors="replace")


def _events(out: Path, name: str) -> list[Event]:
    return [r.message for r in LogReader(out).records() if isinstance(r.message, Event) and r.topic == keys.event("circle", name)]


def _tlog(path: Path) -> list:
    log = mavutil.mavlink_connection(str(path))
    messages = []
    while (message := log.recv_match()) is not None:
        messages.append(message)
    return messages


def test_one_rover_is_armed_driven_around_the_circle_and_left_in_hold_disarmed(tmp_path: Path, shared_rover: sitl.SitlPlan) -> None:
    out = tmp_path / "circle.mcap"
    code, text = _up(_write(tmp_path, _one_rover(SHARED_INSTANCE, 30.0), "circle"), out)
    assert code == 0, text
    said = [(e.what, e.detail) for e in _events(out, "v1.mavlink")]
    whats = [what for what, _ in said]
    assert "autopilot_connected" in whats and "autopilot_ready" in whats, said
    assert said[-1] == ("autopilot_stood_down", "HOLD, disarmed"), said
    records = list(LogReader(out).records())
    reports = [r.message for r in records if isinstance(r.message, AutopilotState)]
    setpoints = [r.message for r in records if isinstance(r.message, Setpoint)]
    assert len(reports) > 30.0 * 20 and all(b.autopilot_ms >= a.autopilot_ms for a, b in itertools.pairwise(reports))
    assert not reports[0].ready and reports[-1].ready  # heard while it was made ready, then driven
    running = [m for m in reports if m.header.t > 0.0]
    # the autopilot's clock ran with the run's (SITL and fleet both at SPEEDUP): about 30 s of its time
    assert 28.0 < (running[-1].autopilot_ms - running[0].autopilot_ms) / 1e3 < 32.0
    assert len(setpoints) > 30.0 * 20 * 0.9
    _, formation = load_run(out).formation_error("v1")
    assert formation[-1] < 0.5, formation[-1]  # on the circle, with the rover's own speed and turn controllers
    # the raw MAVLink, as MAVProxy reads it: our setpoints (body frame, velocity and yaw rate) and its last word
    messages = _tlog(out.with_name("circle.v1.tlog"))
    ours = [m for m in messages if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
    assert len(ours) > 30.0 * 20 * 0.9
    assert {(m.coordinate_frame, m.type_mask) for m in ours} == {(mavutil.mavlink.MAV_FRAME_BODY_NED, 1511)}
    assert any(m.vx > 1.0 for m in ours)
    positions = [m for m in messages if m.get_type() == "GLOBAL_POSITION_INT" and m.get_srcSystem() == 1]
    assert len(positions) > 30.0 * 20
    heartbeats = [m for m in messages if m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1 and m.get_srcComponent() == 1]
    last = heartbeats[-1]
    assert last.custom_mode == 4 and not last.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED  # HOLD, disarmed
    assert any(m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 245 for m in messages)  # ours, both ways


def test_a_rover_leads_two_simulated_followers_and_the_log_replays(tmp_path: Path, shared_rover: sitl.SitlPlan) -> None:
    out = tmp_path / "mixed.mcap"
    code, text = _up(_write(tmp_path, _rover_config({"v1": SHARED_INSTANCE}, 40.0, "circle"), "mixed"), out)
    assert code == 0, text
    run = load_run(out)
    errors = {name: run.formation_error(name)[1] for name in ("v1", "v2", "v3")}
    assert errors["v2"][-1] < 0.05  # simulated, following the reference only
    assert errors["v3"][-1] < 0.5 and errors["v1"][-1] < 0.5, {name: e[-1] for name, e in errors.items()}  # v3 follows the rover
    check = subprocess.run(fleet_argv("replay", str(out), "--check"), capture_output=True, timeout=120)
    assert check.returncode == 0, check.stdout.decode() + check.stderr.decode()
    assert "reproduced exactly" in " ".join(check.stdout.decode().split())


def _observer(instance: int) -> mavutil.mavfile:
    """A second ground station on the rover's SERIAL1 (it listens once the autopilot booted, on its first client on
    SERIAL0), hearing its position at 10 Hz of its time."""
    # connected to as soon as it listens (a probe that connects and leaves would hold SITL's one client slot)
    observer = mavutil.mavlink_connection(f"tcp:127.0.0.1:{_port(instance, serial=1)}", source_system=250, source_component=190,
                                          retries=300, reconnect_delay=0.2)
    observer.wait_heartbeat(timeout=10)
    observer.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                   mavutil.mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 1e5, 0, 0, 0, 0, 0)
    return observer


def _speed(observer: mavutil.mavfile, timeout: float = 2.0) -> tuple[int, float] | None:
    """The rover's latest ``(time_boot_ms, ground speed m/s)``: what is queued is read to its end."""
    message = latest = observer.recv_match(type="GLOBAL_POSITION_INT", blocking=True, timeout=timeout)
    while message is not None:
        latest, message = message, observer.recv_match(type="GLOBAL_POSITION_INT", blocking=False)
    return None if latest is None else (latest.time_boot_ms, math.hypot(latest.vx, latest.vy) / 100.0)


def test_a_killed_bridge_leaves_its_rover_to_stop_by_its_own_guided_timeout(tmp_path: Path, shared_rover: sitl.SitlPlan) -> None:
    out = tmp_path / "killed_bridge.mcap"
    path = _write(tmp_path, _one_rover(SHARED_INSTANCE, 60.0), "bridge")
    argv = fleet_argv("up", str(path), "--out", str(out), "-q", "--speed", str(SPEEDUP), "--hub", f"tcp/127.0.0.1:{free_port()}")
    observer = None
    try:
        with launched(argv, run_marker(out)) as process:
            observer = _observer(SHARED_INSTANCE)
            moving = []
            assert wait_for(lambda: (s := _speed(observer)) is not None and s[1] > 1.5 and not moving.append(s), 120), "never drove"
            # 15 s of its time on, it circles steadily at the reference's 2.4 m/s: the setpoint it is left with
            assert wait_for(lambda: (s := _speed(observer)) is not None and s[0] > moving[0][0] + 15_000, 60)
            bridges = [pid for pid, line in command_lines_mentioning(run_marker(out)).items() if " agent bridge " in line]
            assert len(bridges) == 1
            os.kill(bridges[0], signal.SIGKILL)
            killed_at = _speed(observer)
            assert killed_at is not None
            samples = []
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline and (not samples or samples[-1][1] > 0.2):
                if (sample := _speed(observer)) is not None:
                    samples.append(sample)
            output, _ = process.communicate(timeout=120)
        assert process.returncode == 1 and "v1.mavlink" in output.decode(errors="replace")  # fleet up says which process died
        profile = [((ms - killed_at[0]) / 1e3, round(speed, 2)) for ms, speed in samples]
        # it went on at speed for GUID_TIMEOUT (3 s of its time: no new setpoint), then braked by itself (at about
        # 1.2 m/s^2: measured, from 3 m/s to rest in 2.5 s) and came to rest
        assert min(speed for after, speed in profile if after < 2.5) > 1.5, profile[::5]
        braking = next(after for after, speed in profile if speed < 1.0)
        assert 3.0 < braking < 8.0, profile[::5]
        assert profile[-1][1] <= 0.2 and profile[-1][0] < 20.0, profile[::5]
    finally:
        # leave the shared rover as a run leaves it: HOLD and disarmed
        assert observer is not None
        observer.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 4, 0, 0, 0, 0, 0)
        observer.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0, 0, 0, 0)
        observer.close()


def _sitl_argv(path: Path, out: Path, *extra: str, speedup: float = SPEEDUP) -> list[str]:
    assert ARDUROVER is not None
    return fleet_argv("sitl", str(path), "--ardurover", str(ARDUROVER), "--speedup", str(speedup), "--out", str(out), *extra)


def test_a_killed_autopilot_is_reported_by_its_bridge_and_its_followers_fail_safe(tmp_path: Path) -> None:
    data = _rover_config({"v1": KILLED_INSTANCE}, 40.0, "circle")
    out = tmp_path / "killed_autopilot.mcap"
    argv = _sitl_argv(_write(tmp_path, data, "killed"), out, "-q")
    with launched(argv, run_marker(out)) as process:
        observer = _observer(KILLED_INSTANCE)
        assert wait_for(lambda: (s := _speed(observer)) is not None and s[1] > 1.5, 120), "never drove"
        observer.close()
        autopilot = [pid for pid, line in command_lines_mentioning("ardurover").items() if f"-I{KILLED_INSTANCE} " in line + " "]
        assert len(autopilot) == 1
        os.kill(autopilot[0], signal.SIGKILL)
        output, _ = process.communicate(timeout=240)
    text = output.decode(errors="replace")
    records = list(LogReader(out).records())
    events = [(r.topic, r.message) for r in records if isinstance(r.message, Event)]
    bridge = [e for topic, e in events if topic == keys.event("circle", "v1.mavlink")]
    lost = [e for e in bridge if e.what == "autopilot_lost"]
    assert len(lost) == 1 and lost[0].header.t < 30.0, [(e.what, e.detail) for e in bridge]
    world = [e for topic, e in events if topic == keys.world_event("circle") and e.vehicle == "v1" and e.what == "plant_lost"]
    assert world and world[0].header.t >= lost[0].header.t - 1.0
    poses = [r.message.header.t for r in records if r.topic == keys.world_pose("circle", "v1")]
    assert max(poses) < world[0].header.t + 0.1  # its pose withheld from then on
    follower = [e for topic, e in events if topic == keys.event("circle", "v3")]
    assert any(e.what in ("mode_predict", "mode_stop") and e.header.t > world[0].header.t for e in follower), \
        [(e.what, e.detail) for e in follower]
    own = [e for topic, e in events if topic == keys.event("circle", "v1")]
    assert any(e.what == "mode_stop" for e in own)
    _, v2 = load_run(out).formation_error("v2")
    assert v2[-1] < 0.05  # the simulated vehicle that does not follow the rover ran on to the end
    # the run goes on to its end without the rover, as without any lost vehicle; its bridge says it could not stand it down
    assert process.returncode == 0, text
    assert bridge[-1].what == "autopilot_not_stood_down", [(e.what, e.detail) for e in bridge]


def test_a_rover_that_refuses_to_arm_is_named_with_its_reason_and_nothing_runs(tmp_path: Path) -> None:
    refuse = tmp_path / "refuse.parm"
    refuse.write_text("BATT_ARM_VOLT 100\n")  # SITL's battery gives 12.6 V: "below minimum arming voltage"
    data = _one_rover(REFUSING_INSTANCE, 30.0)
    data["mavlink"]["ready_timeout"] = 60.0  # s of its time: 15 s of wall time at SPEEDUP
    out = tmp_path / "refused.mcap"
    assert ARDUROVER is not None
    argv = _sitl_argv(_write(tmp_path, data, "refused"), out, "--defaults", str(ARDUROVER.parent / "rover.parm"), "--defaults", str(refuse))
    with launched(argv, run_marker(out)) as process:
        output, _ = process.communicate(timeout=240)
    text = " ".join(output.decode(errors="replace").split())
    assert process.returncode == 1, text
    assert f"bridge v1: sysid 1 at tcp:127.0.0.1:{_port(REFUSING_INSTANCE)} refused arming within 60 s of its time" in text, text
    assert "Battery 1 below minimum arming voltage" in text, text
    records = list(LogReader(out).records())
    # nothing was driven: at most the zero velocity a world stopped before its start leaves every vehicle with
    assert all(r.message.v == 0.0 and r.message.omega == 0.0 for r in records if isinstance(r.message, Setpoint))
    assert not [r for r in records if isinstance(r.message, Event) and r.message.what == "started"]
    assert [r.message.what for r in records if isinstance(r.message, Event) and r.message.what == "autopilot_refused"] == ["autopilot_refused"]


def test_the_triangle_of_three_sitl_rovers_ends_in_formation_and_replays(tmp_path: Path) -> None:
    out = tmp_path / "triangle.mcap"
    argv = _sitl_argv(ROOT / "configs" / "triangle_sitl.toml", out, "-q", speedup=3.0)  # twelve processes and three SITLs on the cores
    with launched(argv, run_marker(out)) as process:
        output, _ = process.communicate(timeout=300)
    assert process.returncode == 0, output.decode(errors="replace")
    run = load_run(out)
    final = {name: float(run.formation_error(name)[1][-1]) for name in ("v1", "v2", "v3")}
    assert all(error < 0.5 for error in final.values()), final
    check = subprocess.run(fleet_argv("replay", str(out), "--check"), capture_output=True, timeout=120)
    assert check.returncode == 0, check.stdout.decode() + check.stderr.decode()
    assert "reproduced exactly" in " ".join(check.stdout.decode().split())
    for name in ("v1", "v2", "v3"):
        assert (out.with_name(f"triangle.{name}.tlog")).stat().st_size > 10_000


SIGNING_INSTANCE = 6


def _acknowledged(link: mavutil.mavfile, command: int, timeout: float = 3.0) -> bool:
    """Whether the autopilot acknowledges `command` (AUTOPILOT_VERSION asked for) within `timeout` s of wall time."""
    link.mav.command_long_send(1, 1, command, 0, mavutil.mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        ack = link.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.2)
        if ack is not None and ack.command == command:
            return True
    return False


def test_signing_keys_from_fleet_secrets_are_installed_and_the_rover_then_refuses_unsigned_commands(tmp_path: Path) -> None:
    assert ARDUROVER is not None
    secrets = tmp_path / "secrets"
    made = subprocess.run(fleet_argv("secrets", str(ROOT / "configs" / "triangle_sitl.toml"), "--hub", "tcp/127.0.0.1:7447", "--out",
                                     str(secrets)), capture_output=True, timeout=60)
    assert made.returncode == 0, made.stderr.decode()
    key_file = secrets / "mavlink" / "v1.key"
    key = bytes.fromhex(key_file.read_text().strip())
    assert len(key) == 32 and (key_file.stat().st_mode & 0o777) == 0o600
    data = _one_rover(SIGNING_INSTANCE, 10.0)
    plans = sitl.plan(parse_config(data), ARDUROVER, [ARDUROVER.parent / "rover.parm"], SPEEDUP, tmp_path / "sitl")
    autopilots = sitl.start(plans)
    try:
        # SITL boots on its first client on SERIAL0, a trusted link that always takes unsigned packets: signing is
        # tested on SERIAL1, where the bridge connects (the first client leaves: unread, its queue would stall SITL)
        booter = mavutil.mavlink_connection(f"tcp:127.0.0.1:{_port(SIGNING_INSTANCE)}", source_system=251, retries=20)
        booter.wait_heartbeat(timeout=10)
        booter.close()
        serial1 = f"tcp:127.0.0.1:{_port(SIGNING_INSTANCE, serial=1)}"  # the bridge retries until it listens
        data["vehicles"][0]["plant"]["url"] = serial1
        data["mavlink"]["signing_keys"] = str(secrets / "mavlink")
        out = tmp_path / "signed.mcap"
        code, text = _up(_write(tmp_path, data, "signed"), out)
        assert code == 0, text
        said = [e.what for e in _events(out, "v1.mavlink")]
        assert "autopilot_signing" in said and "autopilot_ready" in said, said
        ours = [m for m in _tlog(out.with_name("signed.v1.tlog")) if m.get_srcSystem() == 245]
        # everything the bridge sent is MAVLink 2 (0xFD) with the signed flag in its incompat flags (the third byte)
        assert ours and all(m.get_msgbuf()[0] == 0xFD and m.get_msgbuf()[2] & mavutil.mavlink.MAVLINK_IFLAG_SIGNED for m in ours)
        unsigned = mavutil.mavlink_connection(serial1, source_system=252, source_component=190)
        unsigned.wait_heartbeat(timeout=10)
        assert not _acknowledged(unsigned, mavutil.mavlink.MAV_CMD_REQUEST_MESSAGE)  # dropped: not signed
        unsigned.setup_signing(key, sign_outgoing=True)
        assert _acknowledged(unsigned, mavutil.mavlink.MAV_CMD_REQUEST_MESSAGE)  # the same command, signed with the key
        unsigned.close()
    finally:
        sitl.stop(autopilots)
