"""Actuator limits: every command respects them, the world enforces them, and the law converges afterwards."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import config_dict
from simhelp import run
from typer.testing import CliRunner

from agents.world import WorldAgent
from bus.clock import ManualClock
from bus.memory import MemoryBus
from fleet.cli import app
from fleet.config import ConfigError, parse_config
from fleet.core.limits import ActuatorLimits, command_box, plant_velocity, saturate
from fleet.core.plant import UnicyclePlant
from fleet.deploy.generate import dump_toml
from fleet.sim.simulator import Simulation

LIMITS = {"v_max": 2.8, "omega_max": 0.45, "accel_max": 1.0, "alpha_max": 1.0}  # the triangle needs 2.4 m/s, 0.4 rad/s


def _triangle(limits: dict | None = LIMITS) -> dict:
    data = config_dict("triangle")
    if limits is not None:
        data["limits"] = dict(limits)
    return data


def test_limits_come_from_the_fleet_table_and_each_vehicle_may_have_its_own() -> None:
    data = _triangle()
    data["vehicles"][1]["limits"] = {"v_max": 2.5}
    limits = parse_config(data).actuator_limits
    assert limits is not None
    assert limits.v_max.tolist() == [2.8, 2.5, 2.8] and limits.omega_max.tolist() == [0.45] * 3
    assert parse_config(_triangle(None)).actuator_limits is None
    only_one = _triangle(None)
    only_one["vehicles"][2]["limits"] = {"omega_max": 1.0}
    limits = parse_config(only_one).actuator_limits
    assert limits is not None and limits.omega_max.tolist() == [np.inf, np.inf, 1.0] and np.isinf(limits.v_max).all()
    for bad, field in (({"v_max": 0.0, "omega_max": 1.0}, "limits.v_max"), ({"omega_max": 1.0}, "limits.v_max"),
                       ({"v_max": 1.0, "omega_max": 1.0, "accel_max": -1.0}, "limits.accel_max")):
        with pytest.raises(ConfigError, match=field):
            parse_config(_triangle(bad))


def test_the_box_holds_both_the_magnitudes_and_the_rates() -> None:
    limits = ActuatorLimits.uniform(2, v_max=2.0, omega_max=1.0, accel_max=1.0, alpha_max=10.0)
    previous = np.array([[1.9, 0.0], [0.0, -1.0]])
    low, high = command_box(limits, previous, 0.1)
    assert np.allclose(low, [[1.8, -1.0], [-0.1, -1.0]]) and np.allclose(high, [[2.0, 1.0], [0.1, 0.0]])
    clipped, saturated = saturate(np.array([[5.0, 0.5], [0.05, -0.5]]), low, high)
    assert clipped.tolist() == [[2.0, 0.5], [0.05, -0.5]] and saturated.tolist() == [True, False]
    # a plant ramps its velocity toward the command: 1 m/s^2 over 0.01 s steps
    applied = np.zeros((2, 2))
    for _ in range(50):
        applied = plant_velocity(applied, np.array([[5.0, 5.0], [-5.0, 0.0]]), limits, 0.01)
    assert np.allclose(applied, [[0.5, 1.0], [-0.5, 0.0]])


def test_every_command_and_every_motion_of_fleet_sim_respects_the_limits_and_the_fleet_still_forms() -> None:
    data = _triangle()
    _, err_free, snaps_free = run(_triangle(None))
    sim = Simulation(parse_config(data))
    snaps: list = []
    sim.run(snaps.append)
    command = np.array([s.command for s in snaps])
    assert np.abs(command[:, :, 0]).max() <= LIMITS["v_max"] and np.abs(command[:, :, 1]).max() <= LIMITS["omega_max"]
    rate = np.abs(np.diff(command, axis=0)) / (snaps[1].t - snaps[0].t)
    assert rate[:, :, 0].max() <= LIMITS["accel_max"] + 1e-9 and rate[:, :, 1].max() <= LIMITS["alpha_max"] + 1e-9
    free = np.array([s.command for s in snaps_free])
    assert np.abs(free[:, :, 0]).max() > 1.2 * LIMITS["v_max"]  # without limits the law asks for more
    assert (np.abs(np.diff(free, axis=0)) / (snaps[1].t - snaps[0].t)).max() > 4 * LIMITS["accel_max"]
    # saturated for a while at the start, then within the limits and converging as without them
    assert (sim.saturated_time > 1.0).all() and (sim.saturated_time < 20.0).all(), sim.saturated_time
    _, err, _ = run(data)
    assert err[-1].max() < 0.05 and err_free[-1].max() < 0.05
    # saturation winds nothing up: the estimators take only the leaders' estimates, never the own command
    assert np.array_equal(np.array([s.refvel_hat for s in snaps]), np.array([s.refvel_hat for s in snaps_free]))


def test_the_world_moves_each_vehicle_within_its_limits_whatever_it_is_commanded() -> None:
    data = _triangle()
    data["run"]["duration"] = 1.0
    config = parse_config(data)
    world = WorldAgent(config, MemoryBus().sibling(), ManualClock(), UnicyclePlant(config.actuator_limits))
    world.command[:] = [[10.0, 10.0], [-10.0, 0.0], [0.0, -10.0]]
    world.command_time[:] = 0.0
    world.stopped[:] = False
    start = world.pose.copy()
    speeds = []
    for _ in range(100):
        world.step()
        speeds.append(world.applied.copy())
    applied = np.array(speeds)
    assert np.abs(applied[:, :, 0]).max() <= LIMITS["v_max"] and np.abs(applied[:, :, 1]).max() <= LIMITS["omega_max"]
    assert np.allclose(applied[-1], [[1.0, 0.45], [-1.0, 0.0], [0.0, -0.45]])  # 1 s at 1 m/s^2; the turn rate at its limit
    assert np.hypot(*(world.pose[0, :2] - start[0, :2])) < 0.51  # a ramp: at most 0.5 m in the first second


def test_fleet_check_refuses_a_run_whose_steady_state_needs_more_than_the_limits(tmp_path: Path) -> None:
    runner = CliRunner()
    cases = [
        ({"v_max": 2.0, "omega_max": 1.0}, "limits.v_max", "triangle"),  # the reference itself is faster (2.4 m/s)
        ({"v_max": 3.0, "omega_max": 0.3}, "limits.omega_max", "triangle"),
        ({"v_max": 3.0, "omega_max": 1.0, "accel_max": 0.05}, "limits.accel_max", "paper_example2_fixed"),  # the sine's v_r changes  # and turns faster (0.4 rad/s)
        ({"v_max": 2.2, "omega_max": 1.0}, "limits.v_max", "wedge_body"),  # the outer places of a 2 m/s turn
    ]
    for limits, field, name in cases:
        data = config_dict(name)
        data["limits"] = limits
        path = tmp_path / f"{name}.toml"
        path.write_text(dump_toml(data))
        outcome = runner.invoke(app, ["check", str(path)])
        assert outcome.exit_code == 1, outcome.output
        assert f"beyond the limits: {field}" in outcome.output
    data = config_dict("wedge_body")
    data["limits"] = {"v_max": 3.0, "omega_max": 1.0}
    data["vehicles"][3]["limits"] = {"v_max": 2.2}  # one vehicle's own limit: the field named is its own
    path = tmp_path / "own.toml"
    path.write_text(dump_toml(data))
    outcome = runner.invoke(app, ["check", str(path)])
    assert outcome.exit_code == 1 and "vehicles[3].limits.v_max" in outcome.output, outcome.output
    data["vehicles"][3]["limits"] = {"v_max": 3.0}
    path.write_text(dump_toml(data))
    assert runner.invoke(app, ["check", str(path)]).exit_code == 0


def test_fleet_report_gives_the_time_each_vehicle_spent_saturated(tmp_path: Path) -> None:
    path, out = tmp_path / "limited.toml", tmp_path / "limited.mcap"
    path.write_text(dump_toml(_triangle()))
    runner = CliRunner()
    assert runner.invoke(app, ["sim", str(path), "--out", str(out), "-q"]).exit_code == 0
    doc = json.loads(runner.invoke(app, ["report", str(out), "--json"]).output)
    sim = Simulation(parse_config(_triangle()))
    sim.run()
    for i, name in enumerate(("v1", "v2", "v3")):
        assert doc["saturated_s"][name] == pytest.approx(sim.saturated_time[i], abs=1e-6)
    text = runner.invoke(app, ["report", str(out)]).output
    assert "time saturated" in text and "saturated [s]" in text
