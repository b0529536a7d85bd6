from __future__ import annotations

import numpy as np
import pytest

from fleet.core.control import Coupling
from fleet.core.estimators import (
    Estimator,
    chain_plan,
    chained_feedforward_rate,
    feedforward_rate,
    first_order_rate,
)
from fleet.core.laws import LAWS, PAPER, LawParams, law_named


def _params(c1: float, c2: float, coupling: Coupling = Coupling.DIFFUSIVE, law: str = "consensus") -> LawParams:
    return LawParams(law, c1, c2, coupling, Estimator.FEEDFORWARD, 1.0, PAPER)


def basic_ftc(error: np.ndarray, v_ref: float, omega_ref: float, c1: float, c2: float) -> np.ndarray:
    return PAPER.command(error, v_ref, omega_ref, _params(c1, c2, law="basic"))


def consensus_ftc(error: np.ndarray, refvel: np.ndarray, leader_error: np.ndarray, weight: np.ndarray, follower: np.ndarray,
                  c1: float, c2: float, coupling: Coupling) -> np.ndarray:
    return PAPER.consensus_command(error, refvel, leader_error, weight, follower, _params(c1, c2, coupling))


def test_the_registry_names_every_law_and_refuses_others() -> None:
    assert set(LAWS) == {"paper", "kanayama"}
    assert all(law_named(name).name == name for name in LAWS)
    with pytest.raises(ValueError, match=r"unknown tracking law 'pid' \(known: paper, kanayama\)"):
        law_named("pid")


@pytest.mark.parametrize("name", ["paper", "kanayama"])
def test_each_law_is_one_formula_on_floats_and_arrays_to_the_bit(name: str) -> None:
    """The vector kernel and the one-vehicle kernel are the same formula: the arrays' rows are the floats' values."""
    import math

    law = law_named(name)
    rng = np.random.default_rng(5)
    error = rng.normal(size=(50, 3))
    feedforward = rng.normal(size=(50, 2))
    params = LawParams("basic", 0.7, 1.3, Coupling.DIFFUSIVE, Estimator.FEEDFORWARD, 1.0, law, 0.4)
    rows = law.command(error, feedforward[:, 0], feedforward[:, 1], params)
    for (x_e, y_e, theta_e), (v_ff, omega_ff), row in zip(error.tolist(), feedforward.tolist(), rows):
        v, omega = law.inputs(v_ff, omega_ff, x_e, y_e, theta_e, math.cos(theta_e), math.sin(theta_e), 0.7, 1.3, 0.4)
        assert (v, omega) == (row[0], row[1])


def test_basic_ftc_is_equation_13_without_the_dots() -> None:
    error = np.array([[2.0, 5.0, 0.1], [-1.0, 0.0, -0.2]])
    np.testing.assert_allclose(basic_ftc(error, 2.0, 0.2, c1=0.3, c2=0.5), [[3.0, 0.23], [1.5, 0.14]])


@pytest.mark.parametrize("coupling, sign", [(Coupling.PAPER, 1.0), (Coupling.DIFFUSIVE, -1.0)])
def test_consensus_ftc_coupling_terms(coupling: Coupling, sign: float) -> None:
    # follower 0 has leaders A (error (1, 0, 0.2), a = 1) and B (error (0, 0, 0), a = 2)
    error = np.array([[0.5, 9.0, 0.1]])
    refvel = np.array([[1.5, 0.3]])
    leader_error = np.array([[1.0, 0.0, 0.2], [0.0, 0.0, 0.0]])
    weight = np.array([1.0, 2.0])
    out = consensus_ftc(error, refvel, leader_error, weight, np.array([0, 0]), c1=0.3, c2=0.5, coupling=coupling)
    coupling_x = 1.0 * (1.0 - 0.5) + 2.0 * (0.0 - 0.5)
    coupling_theta = 1.0 * (0.2 - 0.1) + 2.0 * (0.0 - 0.1)
    np.testing.assert_allclose(out, [[1.5 + 0.5 * 0.5 + sign * coupling_x, 0.3 + 0.3 * 0.1 + sign * coupling_theta]])


@pytest.mark.parametrize("coupling", list(Coupling))
def test_effective_gain_is_c_minus_s_times_in_degree(coupling: Coupling) -> None:
    """The derivative of the command w.r.t. the own errors: the certificate's c - s d_i."""
    weight = np.array([0.7, 1.6])
    d = weight.sum()
    base = np.array([[0.2, 0.0, 0.1]])

    def command(err: np.ndarray) -> np.ndarray:
        return consensus_ftc(err, np.zeros((1, 2)), np.zeros((2, 3)), weight, np.array([0, 0]), 0.3, 0.5, coupling)[0]

    h = 1e-6
    dv = (command(base + [[h, 0, 0]]) - command(base))[0] / h
    dw = (command(base + [[0, 0, h]]) - command(base))[1] / h
    assert dv == pytest.approx(0.5 - coupling.sign * d, abs=1e-6)
    assert dw == pytest.approx(0.3 - coupling.sign * d, abs=1e-6)


def test_first_order_rate() -> None:
    own = np.array([[1.0, 0.1], [0.0, 0.0]])
    leader = np.array([[2.0, 0.3], [1.0, 0.2], [3.0, 0.0]])
    out = first_order_rate(own, leader, np.array([1.0, 2.0, 0.5]), np.array([0, 0, 1]))
    np.testing.assert_allclose(out, [[1.0 * 1.0 + 2.0 * 0.0, 1.0 * 0.2 + 2.0 * 0.1], [1.5, 0.0]])


def test_feedforward_rate_is_weighted_mean_of_leader_rates_plus_correction() -> None:
    own = np.array([[1.0, 0.0]])
    leader = np.array([[2.0, 0.0], [1.0, 1.0]])
    leader_rate = np.array([[0.5, 0.1], [-0.5, 0.3]])
    out = feedforward_rate(own, leader, leader_rate, np.array([1.0, 3.0]), np.array([0, 0]), gamma=2.0)
    expected = (1.0 * (leader_rate[0] - 2.0 * (own[0] - leader[0])) + 3.0 * (leader_rate[1] - 2.0 * (own[0] - leader[1]))) / 4.0
    np.testing.assert_allclose(out, [expected])


def _track_ramp(estimator: str, slope: float = 0.2, dt: float = 1e-3, duration: float = 20.0) -> float:
    """Estimate v_r(t) = 1 + slope t through a chain r -> 1 -> 2; return the final error of vehicle 2."""
    est = np.zeros((2, 2))
    rate = np.zeros((2, 2))
    for k in range(int(duration / dt)):
        t = k * dt
        truth = np.array([1.0 + slope * t, 0.0])
        truth_rate = np.array([slope, 0.0])
        for i in range(2):
            leader = truth if i == 0 else est[0]
            leader_rate = truth_rate if i == 0 else rate[0]
            if estimator == "first-order":
                rate[i] = first_order_rate(est[i:i + 1], leader[None], np.ones(1), np.zeros(1, int))[0]
            else:
                rate[i] = feedforward_rate(est[i:i + 1], leader[None], leader_rate[None], np.ones(1), np.zeros(1, int), 1.0)[0]
        est += dt * rate
    return float(abs(est[1, 0] - (1.0 + slope * duration)))


def test_feedforward_removes_the_lag_of_first_order_consensus() -> None:
    # first order lags a ramp by slope / a per hop: 0.2 + 0.2 = 0.4 at the second vehicle
    assert _track_ramp("first-order") == pytest.approx(0.4, rel=0.01)
    assert _track_ramp("feedforward") < 1e-3


def test_chained_feedforward_rate_equals_deciding_leaders_first() -> None:
    """Followers whose leaders are among them (the simulator's one call per tick): the same rates as
    computing level by level, each level hearing its leaders' fresh rates; idle ones pass zero on."""
    rng = np.random.default_rng(3)
    # a DAG of 6 followers in 4 levels; leader -1 is the reference (an outside leader)
    edges = [(-1, 0), (-1, 1), (0, 2), (1, 2), (2, 3), (0, 4), (3, 5), (4, 5)]
    leader_of = np.array([e[0] for e in edges])
    follower = np.array([e[1] for e in edges], dtype=np.intp)
    weight = rng.uniform(0.5, 2.0, len(edges))
    own, leader = rng.normal(size=(6, 2)), rng.normal(size=(len(edges), 2))
    reference_rate = rng.normal(size=2)
    for idle in (np.zeros(6, dtype=bool), np.array([False, False, True, False, False, False])):
        expected = np.zeros((6, 2))
        for vehicle in range(6):  # numbered in topological order
            mine = np.flatnonzero(follower == vehicle)
            rates = np.array([reference_rate if leader_of[e] < 0 else expected[leader_of[e]] for e in mine])
            expected[vehicle] = 0.0 if idle[vehicle] else feedforward_rate(
                own[[vehicle]], leader[mine], rates, weight[mine], np.zeros(len(mine), dtype=np.intp), 0.7)[0]
        stale = rng.normal(size=(len(edges), 2))  # ignored where the leader is chained
        stale[leader_of < 0] = reference_rate
        rate = chained_feedforward_rate(own, leader, stale, weight, follower, 0.7, np.where(leader_of >= 0, leader_of, -1), depth=4,
                                        idle=idle)
        np.testing.assert_allclose(rate, expected, rtol=1e-13, atol=1e-15)
        assert (rate[idle] == 0.0).all()
        assert np.abs(rate[5]).max() > 0.01  # the deepest vehicle's rate is not trivially zero
        # a plan of the same edges (the simulator's, built once): the sweeps' closed form, the same rates
        plan = chain_plan(weight, follower, np.where(leader_of >= 0, leader_of, -1), 6)
        planned = chained_feedforward_rate(own, leader, stale, weight, follower, 0.7, np.where(leader_of >= 0, leader_of, -1), depth=4,
                                           idle=idle, plan=plan)
        np.testing.assert_allclose(planned, expected, rtol=1e-13, atol=1e-15)
        assert (planned[idle] == 0.0).all()
    # 5 is reached from the reference along three paths (0-2-3-5, 1-2-3-5, 0-4-5): one term per
    # (follower, ancestor or itself) pair
    assert plan.path_row.size == 1 + 1 + 3 + 4 + 2 + 6
    # a closed form over its budget is not built: the sweeps then, the same rates
    sweeping = chain_plan(weight, follower, np.where(leader_of >= 0, leader_of, -1), 6, max_terms=10)
    assert sweeping.path_row.size == 0
    swept = chained_feedforward_rate(own, leader, stale, weight, follower, 0.7, np.where(leader_of >= 0, leader_of, -1), depth=4,
                                     plan=sweeping)
    np.testing.assert_array_equal(swept, chained_feedforward_rate(own, leader, stale, weight, follower, 0.7,
                                                                  np.where(leader_of >= 0, leader_of, -1), depth=4))
    with pytest.raises(ValueError, match="cycle"):
        chain_plan(np.ones(3), np.array([0, 1, 2]), np.array([-1, 2, 1]), 3)
    with pytest.raises(ValueError, match=r"\[0, 3\)"):
        chain_plan(np.ones(2), np.array([0, 3]), np.array([-1, 0]), 3)


def test_the_one_bincount_sum_over_both_columns_is_a_bincount_per_column_to_the_bit() -> None:
    from fleet.core.estimators import _weighted_sum

    rng = np.random.default_rng(3)
    follower = rng.integers(0, 40, size=500).astype(np.intp)  # unsorted, with repeats, some followers without edges
    values = rng.normal(size=(500, 2)) * 10.0 ** rng.integers(-8, 8, size=(500, 2))  # rounding order matters
    expected = np.stack([np.bincount(follower, values[:, j], minlength=45) for j in (0, 1)], axis=1)
    assert np.array_equal(_weighted_sum(values, follower, 45), expected)
