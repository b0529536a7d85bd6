from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from fleet.core.kinematics import integrate_unicycle, unicycle_rate


def _ode_step(pose: np.ndarray, v: float, omega: float, dt: float) -> np.ndarray:
    sol = solve_ivp(lambda t, s: [v * np.cos(s[2]), v * np.sin(s[2]), omega], (0, dt), pose, rtol=1e-12, atol=1e-12)
    return sol.y[:, -1]


@pytest.mark.parametrize("v, omega, dt", [(2.0, 0.2, 0.01), (1.0, -3.0, 0.5), (0.5, 1e-9, 1.0), (-1.0, 2.0, 0.3)])
def test_exact_arc_matches_ode(v: float, omega: float, dt: float) -> None:
    pose = np.array([[1.0, -2.0, 0.7]])
    out = integrate_unicycle(pose, np.array([v]), np.array([omega]), dt)[0]
    expected = _ode_step(pose[0], v, omega, dt)
    np.testing.assert_allclose(out[:2], expected[:2], atol=1e-9)
    assert np.isclose(np.cos(out[2] - expected[2]), 1.0)


def test_zero_turn_rate_is_a_straight_line_and_continuous() -> None:
    pose = np.array([[0.0, 0.0, np.pi / 6]])
    straight = integrate_unicycle(pose, np.array([2.0]), np.array([0.0]), 1.5)[0]
    np.testing.assert_allclose(straight, [3.0 * np.cos(np.pi / 6), 3.0 * np.sin(np.pi / 6), np.pi / 6], atol=1e-15)
    nearly = integrate_unicycle(pose, np.array([2.0]), np.array([1e-12]), 1.5)[0]
    np.testing.assert_allclose(nearly, straight, atol=1e-11)
    assert np.all(np.isfinite(nearly))


def test_full_circle_returns_to_start_with_wrapped_heading() -> None:
    pose = np.array([[3.0, 4.0, 3.0]])
    v, omega = 1.0, 0.5
    out = pose
    steps = 400
    for _ in range(steps):
        out = integrate_unicycle(out, np.array([v]), np.array([omega]), 2 * np.pi / omega / steps)
    np.testing.assert_allclose(out[0, :2], pose[0, :2], atol=1e-9)
    assert -np.pi < out[0, 2] <= np.pi
    assert np.isclose(np.cos(out[0, 2] - 3.0), 1.0)


def test_vectorised_over_vehicles() -> None:
    rng = np.random.default_rng(1)
    pose = rng.normal(size=(50, 3))
    v, omega = rng.normal(size=50), rng.normal(size=50)
    together = integrate_unicycle(pose, v, omega, 0.1)
    one_by_one = np.array([integrate_unicycle(pose[i:i + 1], v[i:i + 1], omega[i:i + 1], 0.1)[0] for i in range(50)])
    np.testing.assert_array_equal(together, one_by_one)


def test_rate_is_equation_1() -> None:
    rate = unicycle_rate(np.array([[0.0, 0.0, np.pi / 2]]), np.array([2.0]), np.array([0.3]))
    np.testing.assert_allclose(rate, [[0.0, 2.0, 0.3]], atol=1e-15)
