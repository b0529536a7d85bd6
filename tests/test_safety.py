"""Collision avoidance: the safety filter keeps every pair apart and the formation still forms."""

from __future__ import annotations

import itertools
import json
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import CONFIGS
from e2e import fleet_up_log
from simhelp import run
from typer.testing import CliRunner

from fleet.analysis import closest_approaches, load_run
from fleet.checking import check_config
from fleet.cli import app
from fleet.config import ConfigError, parse_config
from fleet.core.safety import Neighbours, SafetyParams, safety_filter, sense
from fleet.deploy.generate import dump_toml
from fleet.sim.replay import check

SWAP = CONFIGS / "swap_safety.toml"


def _swap(safety: bool = True) -> dict[str, Any]:
    data = tomllib.loads(SWAP.read_text())
    if not safety:
        del data["safety"]
    return data


def _closest(snaps: list) -> float:
    pose = np.array([s.pose[:, :2] for s in snaps])
    return min(float(np.hypot(*(pose[:, a] - pose[:, b]).T).min()) for a, b in itertools.combinations(range(pose.shape[1]), 2))


def test_a_fleet_that_collides_without_the_filter_keeps_its_distance_with_it_and_still_converges() -> None:
    _, err_without, snaps_without = run(_swap(safety=False))
    assert _closest(snaps_without) < 0.1  # two vehicles pass within 10 cm of each other
    assert err_without[-1].max() < 1e-6
    _, err, snaps = run(_swap())
    assert _closest(snaps) >= 0.95 * 1.0
    assert err[-1].max() < 1e-6  # and every vehicle reaches its place


def test_the_filter_leaves_safe_commands_alone_and_meets_every_barrier_condition() -> None:
    params = SafetyParams(min_distance=1.0, sensing_range=6.0, lookahead=0.25, gain=1.0)
    # two vehicles 2 m apart driving at each other at 1 m/s
    pose = np.array([[0.0, 0.0, 0.0], [2.0, 0.0, np.pi]])
    command = np.array([[1.0, 0.0], [1.0, 0.0]])
    seen = sense(pose, command, 6.0)
    result = safety_filter(pose, command, seen, params)
    filtered, changed = result.command, result.changed
    assert changed.all() and not result.infeasible.any()
    for i in range(2):  # (q_i - q_j) . u_i >= (q_i - q_j) . u_j - alpha h / 2, for the filtered commands
        j = 1 - i
        q = pose[:, :2] + 0.25 * np.stack([np.cos(pose[:, 2]), np.sin(pose[:, 2])], axis=1)
        u = np.stack([np.cos(pose[:, 2]) * filtered[:, 0] - 0.25 * np.sin(pose[:, 2]) * filtered[:, 1],
                      np.sin(pose[:, 2]) * filtered[:, 0] + 0.25 * np.cos(pose[:, 2]) * filtered[:, 1]], axis=1)
        u_other = np.array([np.cos(pose[j, 2]) * command[j, 0], np.sin(pose[j, 2]) * command[j, 0]])
        rel = q[i] - q[j]
        h = rel @ rel - params.barrier_distance**2
        assert rel @ u[i] >= rel @ u_other - params.gain * h / 2 - 1e-9
    # far apart, or moving apart: the formation's command as it is
    away = np.array([[-1.0, 0.0], [-1.0, 0.0]])
    same = safety_filter(pose, away, sense(pose, away, 6.0), params)
    assert not same.changed.any() and np.array_equal(same.command, away)
    alone = safety_filter(pose, command, Neighbours.none(), params)
    assert not alone.changed.any() and np.array_equal(alone.command, command)


def test_fleet_check_warns_when_the_formation_is_tighter_than_the_filter_allows(tmp_path: Path) -> None:
    data = _swap()
    assert check_config(parse_config(data)).warnings == []
    data["safety"]["min_distance"] = 3.8  # R + 2 l = 5.7 m > the formation's 4 m
    result = check_config(parse_config(data))
    assert result.formation_spacing == pytest.approx(4.0)
    assert len(result.warnings) == 1 and "closer than the safety filter allows" in result.warnings[0]
    tight = tmp_path / "tight.toml"
    tight.write_text(SWAP.read_text().replace("min_distance = 1.0", "min_distance = 3.8"))
    outcome = CliRunner().invoke(app, ["check", str(tight)])
    assert "closer than the safety filter allows" in outcome.output


def test_a_sensing_range_within_the_barrier_is_refused_naming_the_field() -> None:
    data = _swap()
    data["safety"]["sensing_range"] = 1.2
    with pytest.raises(ConfigError, match="safety.sensing_range"):
        parse_config(data)


def test_fleet_report_gives_every_pairs_closest_approach(tmp_path: Path) -> None:
    out = tmp_path / "swap.mcap"
    runner = CliRunner()
    assert runner.invoke(app, ["sim", str(SWAP), "--out", str(out), "-q"]).exit_code == 0
    doc = json.loads(runner.invoke(app, ["report", str(out), "--json"]).output)
    pairs = {a["pair"]: a["distance"] for a in doc["closest_approach"]}
    assert len(pairs) == 6 and min(pairs.values()) >= 0.95
    text = runner.invoke(app, ["report", str(out)]).output
    assert "closest approach of every pair" in text and "0 below R" in text
    assert runner.invoke(app, ["plot", str(out), "--out", str(tmp_path / "swap.png")]).exit_code == 0


@pytest.mark.slow
def test_fleet_up_keeps_the_distance_through_the_world_and_replays_exactly(tmp_path: Path) -> None:
    # at 20 Hz control, as the triangle runs: at the example's 100 Hz and twice real time, beside CI's busy
    # core, the processes fell behind, acted on old measurements and two vehicles came within 8 cm
    data = _swap()
    data["run"]["control_rate"] = 20.0
    data["limits"] = {"v_max": 3.0, "omega_max": 2.0, "accel_max": 4.0}  # and within actuator limits, rates too
    config = tmp_path / "swap20.toml"
    config.write_text(dump_toml(data))
    out = fleet_up_log(config, tmp_path / "swap.mcap", 30.0)
    run_log = load_run(out)
    closest = closest_approaches(run_log)
    assert len(closest) == 6 and closest[0].distance >= 0.95 * 1.0, closest[0]
    for name in run_log.vehicles:  # every command the vehicles sent
        command = run_log.series[name].command
        assert np.abs(command[:, 0]).max() <= 3.0 and np.abs(command[:, 1]).max() <= 2.0, name
    checks = check(out)  # the neighbours the world sent are in the log: decisions re-execute exactly
    assert all(c.checked > 100 and c.max_deviation == 0.0 for c in checks), checks


def _look_ahead(pose: np.ndarray, command: np.ndarray, ell: float) -> tuple[np.ndarray, np.ndarray]:
    """Look-ahead points and their velocities, shape (n, 2) each."""
    heading = np.stack([np.cos(pose[:, 2]), np.sin(pose[:, 2])], axis=1)
    left = np.stack([-np.sin(pose[:, 2]), np.cos(pose[:, 2])], axis=1)
    return pose[:, :2] + ell * heading, heading * command[:, :1] + ell * left * command[:, 1:]


def test_a_deeper_vehicle_gives_way_alone_and_vehicles_of_one_depth_meet_the_condition_together() -> None:
    params = SafetyParams(min_distance=1.0, sensing_range=6.0, lookahead=0.25, gain=1.0)
    pose = np.array([[0.0, 0.0, 0.0], [2.0, 0.0, np.pi]])
    command = np.array([[1.0, 0.0], [1.0, 0.0]])  # driving at each other
    previous = command.copy()
    # depths 1 and 2: the first does not give way, the second takes the whole condition
    ranked = safety_filter(pose, command, sense(pose, command, 6.0, depth=[1, 2]), params, previous)
    assert ranked.changed.tolist() == [False, True] and np.array_equal(ranked.command[0], command[0])
    q, u = _look_ahead(pose, ranked.command, 0.25)
    _, u_before = _look_ahead(pose, command, 0.25)
    a = q[1] - q[0]
    h = a @ a - params.barrier_distance ** 2
    assert a @ u[1] >= a @ u_before[0] - params.gain * h / 2 - 1e-9
    # equal depths: each does half, and together the pair's condition holds
    shared = safety_filter(pose, command, sense(pose, command, 6.0, depth=[1, 1]), params, previous)
    assert shared.changed.all()
    q, u = _look_ahead(pose, shared.command, 0.25)
    a = q[0] - q[1]
    assert a @ (u[0] - u[1]) >= -params.gain * (a @ a - params.barrier_distance ** 2) / 2 - 1e-9


def test_where_no_command_within_the_limits_keeps_clear_the_least_violating_one_within_them_is_taken() -> None:
    params = SafetyParams(min_distance=1.0, sensing_range=6.0, lookahead=0.25, gain=1.0)
    # already inside the barrier, and the neighbour (not giving way) drives at this vehicle faster than it may back off
    pose = np.array([[0.0, 0.0, 0.0], [1.2, 0.0, np.pi]])
    command = np.array([[0.0, 0.0], [2.0, 0.0]])
    seen = sense(pose, command, 6.0, depth=[2, 1])
    low, high = np.array([[-0.5, -1.0], [-0.5, -1.0]]), np.array([[0.5, 1.0], [0.5, 1.0]])
    result = safety_filter(pose, command, seen, params, command, low, high)
    assert result.infeasible.tolist() == [True, False]
    assert (result.command[0] >= low[0]).all() and (result.command[0] <= high[0]).all()
    assert result.command[0, 0] == -0.5  # backing away as fast as the limits allow: the least violation
