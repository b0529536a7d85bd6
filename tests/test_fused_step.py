"""bench_sim.py's bound (benchmarks/fused_step.py) runs the simulator's very loop: its trajectory is the simulator's."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import benchmark_module

from fleet.config import parse_config
from fleet.core.error_coordinates import wrap_angle
from fleet.deploy.generate import tree_config, tree_config_data
from fleet.sim.simulator import Simulation


@pytest.fixture(scope="module")
def fused_step():
    return benchmark_module("fused_step")


def test_its_trajectory_is_the_simulators_to_rounding(fused_step) -> None:
    config = tree_config(40, duration=20.0, dt=0.01)
    seconds, pose = fused_step.fused_run(config)
    final = Simulation(config).run().pose
    assert seconds > 0.0
    difference = pose - final
    difference[:, 2] = wrap_angle(difference[:, 2])
    assert np.abs(difference).max() < 1e-9
    # and the fleet did move and converge: the comparison is not of two standing fleets
    start = np.array([v.pose for v in config.vehicles])
    assert np.abs(final[:, :2] - start[:, :2]).max() > 10.0


def test_it_refuses_a_fleet_it_does_not_cover(fused_step) -> None:
    data = tree_config_data(10, duration=1.0)
    data["controller"]["estimator"] = "first-order"
    with pytest.raises(ValueError, match="feedforward estimator"):
        fused_step.fused_run(parse_config(data))


def test_compiled_bounds_loop_uncompiled_is_the_fused_loop(fused_step) -> None:
    # compiled_bound.py times this loop compiled by numba (not a dependency); here it runs as Python
    compiled_bound = benchmark_module("compiled_bound")
    config = tree_config(6, duration=5.0, dt=0.01)
    _seconds, pose = compiled_bound.compiled_run(config)
    _fused_seconds, fused_pose = fused_step.fused_run(config)
    difference = pose - fused_pose
    difference[:, 2] = wrap_angle(difference[:, 2])
    assert np.abs(difference).max() < 1e-12
    start = np.array([v.pose for v in config.vehicles])
    assert np.abs(pose[:, :2] - start[:, :2]).max() > 1.0  # they moved


def test_compiled_bound_refuses_what_the_fused_step_does_not_cover() -> None:
    compiled_bound = benchmark_module("compiled_bound")
    data = tree_config_data(4, duration=1.0)
    data["run"]["control_rate"] = 20.0
    with pytest.raises(ValueError, match="control tick every step"):
        compiled_bound.compiled_run(parse_config(data))
