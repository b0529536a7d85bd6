"""The simulator reproduces the paper's examples and our corrected findings."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import config_dict, diverging_config_dict
from continuous_reference import simulate as continuous
from simhelp import run

from fleet.config import parse_config
from fleet.sim.simulator import Simulation, SimulationDiverged


def test_example1_converges_below_a_millimetre() -> None:
    t, err, _ = run(config_dict("paper_example1"))
    assert t[-1] == pytest.approx(100.0)
    assert np.all(err[-1] < 1e-3)
    assert np.all(err[0] > 10.0)  # it starts far from the formation


def test_example1_trajectory_matches_continuous_time_integration() -> None:
    data = config_dict("paper_example1")
    t, _, snaps = run(data)
    ours = np.array([s.pose for s in snaps])
    theirs = continuous(data, t)
    distance = np.hypot(*(ours[:, :, :2] - theirs[:, :, :2]).transpose(2, 0, 1))
    assert distance.max() < 0.02  # 2 cm over 100 s


def test_example2_as_printed_diverges() -> None:
    t, err, _ = run(config_dict("paper_example2"))
    assert err[-1].max() > 1e30  # ~1e35 m at 60 s
    growth = np.log10(err[np.searchsorted(t, 50.0)].max()) - np.log10(err[np.searchsorted(t, 20.0)].max())
    assert growth > 10  # exponential, not a slow drift


def _ideal_error_window(data: dict, start: float = 40.0) -> tuple[np.ndarray, np.ndarray]:
    t, err, _ = run(data)
    return err[t >= start].max(axis=0), err[-1]


def test_example2_fixed_first_order_is_bounded_with_the_estimator_lag() -> None:
    worst, _ = _ideal_error_window(config_dict("paper_example2_fixed"))
    # reference figures (continuous time): 1.41, 0.54, 0.46 m
    np.testing.assert_allclose(worst, [1.41, 0.54, 0.46], rtol=0.03)


def test_example2_fixed_feedforward_removes_most_of_the_lag() -> None:
    data = config_dict("paper_example2_fixed")
    data["controller"]["estimator"] = "feedforward"
    worst, final = _ideal_error_window(data)
    # reference figures (continuous time): max 0.17, 0.02, 0.009 m; at 60 s 0.008, 0.001, 0.000 m.
    # At dt = 0.01 the sampled loop adds an O(dt) offset of a few mm (see the dt -> 0 test).
    np.testing.assert_allclose(worst, [0.17, 0.02, 0.009], atol=0.006)
    np.testing.assert_allclose(final, [0.008, 0.001, 0.0], atol=0.003)


@pytest.mark.slow
def test_example2_feedforward_converges_to_continuous_time_as_dt_shrinks() -> None:
    data = config_dict("paper_example2_fixed")
    data["controller"]["estimator"] = "feedforward"
    t_ref = np.arange(0, 60.0001, 0.1)
    truth = continuous(data, t_ref)
    cfg = parse_config(data)
    ref = cfg.reference_model.state(t_ref)
    offsets = cfg.graph.formation_offsets()
    truth_err = np.hypot(*(np.stack([ref.x, ref.y], 1)[:, None] + offsets - truth[:, :, :2]).transpose(2, 0, 1))
    truth_worst = truth_err[t_ref >= 40].max(axis=0)
    gaps = []
    for dt in (0.01, 0.001):
        data["run"]["dt"] = dt
        worst, _ = _ideal_error_window(data)
        gaps.append(np.abs(worst - truth_worst).max())
    assert gaps[1] < gaps[0] / 5  # first order in dt
    assert gaps[1] < 1e-3


def test_same_config_gives_identical_runs() -> None:
    data = config_dict("triangle")
    data["run"]["duration"] = 5.0
    a, b = Simulation(parse_config(data)), Simulation(parse_config(data))
    final_a, final_b = a.run(), b.run()
    np.testing.assert_array_equal(final_a.pose, final_b.pose)
    np.testing.assert_array_equal(final_a.refvel_hat, final_b.refvel_hat)


def test_triangle_demo_converges_well_inside_its_duration() -> None:
    t, err, _ = run(config_dict("triangle"))
    assert err[np.searchsorted(t, 30.0)].max() < 0.05
    assert err[-1].max() < 1e-3


def test_non_finite_state_stops_the_run_with_the_time() -> None:
    data = diverging_config_dict()
    with np.errstate(all="ignore"), pytest.raises(SimulationDiverged) as caught:
        Simulation(parse_config(data)).run()
    assert 10.0 < caught.value.t < 120.0


def test_snapshot_is_logged_every_log_period_and_at_the_end() -> None:
    data = config_dict("triangle")
    data["run"].update(duration=2.0, log_rate=4.0)
    snaps = []
    Simulation(parse_config(data)).run(snaps.append)
    assert [s.t for s in snaps] == pytest.approx(np.arange(0, 2.0001, 0.25))
