"""Body-frame formations: offsets in the leader's frame, setpoints that move with their leaders."""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import CONFIGS
from continuous_reference import simulate_moving
from e2e import fleet_argv, fleet_up_log
from simhelp import run

from fleet.analysis import load_run, report
from fleet.config import ConfigError, parse_config
from fleet.core.formation import moving_setpoints, setpoints
from fleet.core.reference import Sine
from fleet.deploy.generate import dump_toml
from fleet.sim.replay import check

WEDGE = CONFIGS / "wedge_body.toml"


def _wedge(**changes: Any) -> dict[str, Any]:
    data = tomllib.loads(WEDGE.read_text())
    for section, values in changes.items():
        data[section].update(values)
    return data


def _leader_on_sine(t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    state = Sine((0.0, 0.0), 2.0, 6.0, 0.3).state(t)
    return state.pose, state.refvel, state.refvel_rate


@pytest.mark.parametrize("body", [True, False], ids=["body", "world"])
def test_the_setpoints_motion_is_its_own_derivative(body: bool) -> None:
    """Speed, heading and turn rate of the moving setpoint agree with differentiating its path."""
    h = 1e-5
    t = np.array([3.0 - h, 3.0, 3.0 + h, 7.0 - h, 7.0, 7.0 + h])
    pose, speed, accel = _leader_on_sine(t)
    edges = len(t)
    setpoint, motion = moving_setpoints(pose, speed, accel, np.tile([2.0, -3.0], (edges, 1)), np.ones((edges, 3)),
                                        np.full(edges, body), np.arange(edges), edges)
    for centre in (1, 4):
        velocity = (setpoint[centre + 1, :2] - setpoint[centre - 1, :2]) / (2 * h)
        turn = (setpoint[centre + 1, 2] - setpoint[centre - 1, 2]) / (2 * h)
        v, omega = motion[centre]
        theta = setpoint[centre, 2]
        assert velocity == pytest.approx(v * np.array([np.cos(theta), np.sin(theta)]), abs=1e-6)
        assert turn == pytest.approx(omega, abs=1e-5)
    if not body:  # world frame, one leader: (10), moving with the leader's own v and omega
        assert setpoint == pytest.approx(setpoints(pose, np.tile([2.0, -3.0], (edges, 1)), np.ones((edges, 3)), np.arange(edges), edges))
        assert motion == pytest.approx(speed)


def test_a_body_offset_turns_with_the_leader_and_the_outer_vehicle_goes_faster() -> None:
    # a leader at the origin heading north, turning left at 0.1 rad/s at 2 m/s; d = (0, -5): 5 m to its left
    setpoint, motion = moving_setpoints([[0.0, 0.0, np.pi / 2]], [[2.0, 0.1]], [[0.0, 0.0]], [[0.0, -5.0]],
                                        [[1.0, 1.0, 1.0]], [True], [0], 1)
    assert setpoint[0] == pytest.approx([-5.0, 0.0, np.pi / 2])  # left of a north-heading leader is west
    assert motion[0] == pytest.approx([2.0 - 0.5, 0.1])  # the inner side of a left turn: slower
    _, right = moving_setpoints([[0.0, 0.0, np.pi / 2]], [[2.0, 0.1]], [[0.0, 0.0]], [[0.0, 5.0]], [[1.0, 1.0, 1.0]], [True], [0], 1)
    assert right[0] == pytest.approx([2.5, 0.1])


def test_the_wedge_converges_and_keeps_its_shape_in_the_path_frame() -> None:
    t, err, snaps = run(_wedge())
    assert err[-1].max() < 1e-6  # every vehicle at its place in the turning formation
    edge_error = np.array([np.hypot(s.error[:, 0], s.error[:, 1]) for s in snaps])
    assert edge_error[-1].max() < 1e-6
    # the shape is fixed in the reference's frame, not in the world's: it turned a whole lap
    late = [s for s in snaps if s.t >= 30.0]
    in_path_frame = []
    for s in late:
        c, sn = np.cos(s.reference[2]), np.sin(s.reference[2])
        rel = s.pose[:, :2] - s.reference[None, :2]
        in_path_frame.append(np.stack([c * rel[:, 0] + sn * rel[:, 1], -sn * rel[:, 0] + c * rel[:, 1]], axis=1))
    spread = np.ptp(np.array(in_path_frame), axis=0)
    assert spread.max() < 1e-5
    world_spread = np.ptp(np.array([s.pose[:, :2] - s.reference[None, :2] for s in late]), axis=0)
    assert world_spread.min() > 3.0
    # v1 (left, inner) slower than the reference's 2 m/s, v2 (right, outer) faster, v4 the fastest
    v = late[-1].command[:, 0]
    assert v[0] < 2.0 < v[1] < v[3]
    assert v[1] == pytest.approx(np.hypot(23.0, 3.0) * 0.1, rel=1e-6)  # radius of its place times omega_r


SINE = {"kind": "sine", "origin": [0.0, 0.0], "speed": 2.0, "amplitude": 8.0, "frequency": 0.15}
NEAR_SINE = ([-3.0, 2.0, 0.5], [-4.0, -4.0, 0.6], [-7.0, 5.0, 0.5], [-6.0, -8.0, 0.7])


def _two_leader_wedge(reference: str) -> dict[str, Any]:
    """The wedge with v4 placed by both v2 and v3 (half shares each), on the circle or a sine."""
    data = _wedge(run={"duration": 30.0, "dt": 0.002, "log_rate": 5.0})
    data["edges"][3] = {"leader": "v2", "follower": "v4", "d": [6.0, 6.0], "frame": "body",
                        "share": {"x": 0.5, "y": 0.5, "theta": 0.5}}
    data["edges"].append({"leader": "v3", "follower": "v4", "d": [3.0, -6.0], "frame": "body", "share": {"x": 0.5, "y": 0.5, "theta": 0.5}})
    if reference == "sine":
        data["reference"] = dict(SINE)
        for vehicle, pose in zip(data["vehicles"], NEAR_SINE):
            vehicle["pose"] = list(pose)
    return data


@pytest.mark.parametrize("reference", ["circle", "sine"])
@pytest.mark.parametrize("tracking", ["kanayama", "paper"])
def test_the_simulator_matches_an_independent_continuous_integration(reference: str, tracking: str) -> None:
    data = _two_leader_wedge(reference)
    data["controller"]["tracking"] = tracking
    data["run"]["duration"] = 12.0
    t, err, snaps = run(data)
    ours = np.array([s.pose for s in snaps])
    # from 2 s on, from the simulator's state: a follower's first decision cannot know its leaders' command rates
    # (zero), so the first ticks of a run differ from continuous time, where they are exact from the start; two
    # levels down the setpoint's heading swings with those rates times the offset
    k0 = int(np.searchsorted(t, 2.0))
    assert err[k0].max() > 0.1  # still far from the formation: the transient is compared, not only the rest
    theirs = simulate_moving(data, t[k0:], start=(float(t[k0]), ours[k0]))
    gap = np.hypot(*(ours[k0:, :, :2] - theirs[:, :, :2]).transpose(2, 0, 1))
    assert gap.max() < 0.01, gap.max(axis=0)


def test_two_leaders_place_a_follower_by_shares_and_it_converges() -> None:
    data = _two_leader_wedge("sine")
    data["run"].update(duration=60.0, dt=0.01)
    _, _, snaps = run(data)
    edge_error = np.hypot(snaps[-1].error[:, 0], snaps[-1].error[:, 1])
    assert edge_error.max() < 1e-3  # a time-varying path: the commands' rates are backward differences


def test_the_basic_law_tracks_a_body_frame_formation() -> None:
    data = _wedge(controller={"law": "basic"})
    data["edges"] = [{"leader": "r", "follower": name, "d": d, "frame": "body"}
                     for name, d in (("v1", [3.0, -3.0]), ("v2", [3.0, 3.0]), ("v3", [6.0, -6.0]), ("v4", [6.0, 6.0]))]
    _, err, _ = run(data)
    assert err[-1].max() < 1e-6


def test_the_estimate_feedforward_is_refused_with_body_frame_edges() -> None:
    with pytest.raises(ConfigError, match="controller.feedforward") as caught:
        parse_config(_wedge(controller={"feedforward": "estimate"}))
    assert "r->v1" in str(caught.value)
    assert parse_config(_wedge()).law.feedforward == "setpoint"
    world = _wedge()
    for edge in world["edges"]:
        edge["frame"] = "world"
    assert parse_config(world).law.feedforward == "estimate"  # the paper's laws are unchanged without body edges


def test_an_unknown_frame_exits_2_naming_the_field(tmp_path: Path) -> None:
    import subprocess

    bad = WEDGE.read_text().replace('frame = "body"', 'frame = "leader"', 1)
    path = tmp_path / "bad.toml"
    path.write_text(bad)
    done = subprocess.run(fleet_argv("check", str(path)), capture_output=True, text=True)
    assert done.returncode == 2
    assert "edges.0.frame" in done.stderr + done.stdout or "edges[0].frame" in done.stderr + done.stdout


@pytest.mark.slow
def test_fleet_up_runs_a_body_frame_formation_and_replays_exactly(tmp_path: Path) -> None:
    # at 20 Hz, as the triangle runs: the example's 100 Hz at twice real time (200 decisions a second per
    # vehicle, with the world, reference, recorder and hub) needed more than two slow cores, and the
    # followers, acting on ever older samples, lost the formation
    data = _wedge(run={"control_rate": 20.0})
    config = tmp_path / "wedge20.toml"
    config.write_text(dump_toml(data))
    out = fleet_up_log(config, tmp_path / "wedge.mcap", 40.0)
    rows = {r.name: r for r in report(load_run(out))}
    assert set(rows) == {v["name"] for v in data["vehicles"]}
    # real processes at 20 Hz with asynchronous leaders: within a few centimetres of the turning formation
    assert max(r.final_formation_error for r in rows.values()) < 0.05, rows
    checks = check(out)
    assert all(c.checked > 100 and c.max_deviation == 0.0 for c in checks), checks


def test_fleet_check_takes_the_slowest_place_of_the_turning_formation_as_v_min() -> None:
    from fleet.checking import check_config

    _, _, snaps = run(_wedge())
    slowest = float(snaps[-1].command[:, 0].min())  # v3's steady speed, two levels in on the inner side
    assert check_config(parse_config(_wedge())).certificate.v_min == pytest.approx(slowest, abs=1e-6)
    inside = _wedge()
    inside["edges"][0]["d"] = [0.0, -25.0]  # 25 m to the left of the reference on a 20 m circle: past the centre, moving backwards
    result = check_config(parse_config(inside))
    assert result.certificate.v_min <= 2.0 - 0.1 * 25.0 + 1e-9  # v1's place at -0.5 m/s (and v3's, behind it, slower still)
    assert not result.certificate.certified
