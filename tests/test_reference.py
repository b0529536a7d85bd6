from __future__ import annotations

import numpy as np
import pytest

from fleet.core.error_coordinates import wrap_angle
from fleet.core.reference import Circle, Line, ReferenceState, Sine, Waypoints

REFERENCES = {
    "circle": Circle((-25.0, 0.0), 10.0, 0.2),
    "circle_cw": Circle((1.0, 2.0), 3.0, -0.7, phase=1.0),
    "sine": Sine((0.0, 0.0), 1.0, 1.0, 1.0),
    "line": Line((1.0, -1.0), 0.6, 1.5),
    "waypoints": Waypoints([(0, 0), (10, 0), (15, 8), (5, 12)], speed=2.0),
    "waypoints_closed": Waypoints([(0, 0), (10, 0), (10, 10), (0, 10)], speed=1.5, closed=True),
}


def _diff(values: np.ndarray, h: float) -> np.ndarray:
    return (values[2:] - values[:-2]) / (2 * h)


@pytest.mark.parametrize("name", list(REFERENCES))
def test_state_is_a_consistent_unicycle(name: str) -> None:
    """v, theta, omega and their derivatives agree with finite differences of the path."""
    h = 1e-4
    t = np.arange(0.3, 14.0, 0.37)
    ref = REFERENCES[name]
    for t0 in t:
        s: ReferenceState = ref.state(t0 + h * np.arange(-1, 2))
        vx, vy = _diff(s.x, h)[0], _diff(s.y, h)[0]
        assert np.hypot(vx, vy) == pytest.approx(s.v[1], rel=1e-4, abs=1e-6)
        assert np.cos(np.arctan2(vy, vx) - s.theta[1]) == pytest.approx(1.0, abs=1e-8)
        assert _diff(np.unwrap(s.theta), h)[0] == pytest.approx(s.omega[1], rel=1e-3, abs=1e-4)
        assert _diff(s.v, h)[0] == pytest.approx(s.v_dot[1], rel=1e-3, abs=1e-4)
        assert _diff(s.omega, h)[0] == pytest.approx(s.omega_dot[1], rel=1e-3, abs=1e-3)


def test_example1_circle_as_the_paper_writes_it() -> None:
    t = np.linspace(0, 100, 11)
    s = REFERENCES["circle"].state(t)
    np.testing.assert_allclose(s.x, -25 + 10 * np.cos(0.2 * t), atol=1e-12)
    np.testing.assert_allclose(s.y, 10 * np.sin(0.2 * t), atol=1e-12)
    np.testing.assert_allclose(s.v, 2.0)  # not the "10" of the text
    np.testing.assert_allclose(s.omega, 0.2)
    np.testing.assert_allclose(s.theta, wrap_angle(0.2 * t + np.pi / 2), atol=1e-12)


def test_sine_of_example2() -> None:
    t = np.linspace(0, 6, 7)
    s = REFERENCES["sine"].state(t)
    np.testing.assert_allclose(s.x, t)
    np.testing.assert_allclose(s.y, np.sin(t))
    np.testing.assert_allclose(s.v, np.sqrt(1 + np.cos(t) ** 2))


def test_waypoints_pass_through_points_at_constant_speed() -> None:
    ref = REFERENCES["waypoints"]
    t = np.linspace(0, ref.length / ref.speed, 4001)
    s = ref.state(t)
    np.testing.assert_allclose(s.v, 2.0)
    path = np.stack([s.x, s.y], axis=1)
    for point in ref.points:
        assert np.min(np.hypot(*(path - point).T)) < 0.01
    # arc length travelled equals speed * time (the table's inversion is accurate)
    travelled = np.sum(np.hypot(np.diff(s.x), np.diff(s.y)))
    assert travelled == pytest.approx(ref.length, rel=1e-4)


def test_waypoints_continue_straight_after_the_end() -> None:
    ref = REFERENCES["waypoints"]
    end = ref.length / ref.speed
    s = ref.state(np.array([end + 1.0, end + 3.0]))
    np.testing.assert_allclose(s.omega, 0.0)
    assert np.hypot(s.x[1] - s.x[0], s.y[1] - s.y[0]) == pytest.approx(4.0, rel=1e-6)


def test_closed_waypoints_repeat() -> None:
    ref = REFERENCES["waypoints_closed"]
    lap = ref.length / ref.speed
    a, b = ref.state(np.array([1.3])), ref.state(np.array([1.3 + lap]))
    assert a.x[0] == pytest.approx(b.x[0], abs=1e-6) and a.omega[0] == pytest.approx(b.omega[0], abs=1e-6)


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda: Circle((0, 0), 5.0, 0.0), "rate must be non-zero"),
        (lambda: Circle((0, 0), 0.0, 1.0), "radius must be > 0"),
        (lambda: Line((0, 0), 0.0, 0.0), "speed must be > 0"),
        (lambda: Sine((0, 0), 0.0, 1.0, 1.0), "speed must be non-zero"),
        (lambda: Waypoints([(0, 0), (0, 0), (1, 1)], 1.0), "coincide"),
        (lambda: Waypoints([(0, 0)], 1.0), "at least 2 points"),
        (lambda: Waypoints([(0, 0), (1, 0)], 0.0), "speed must be > 0"),
    ],
)
def test_references_reject_zero_speed_and_bad_shapes(make, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        make()
