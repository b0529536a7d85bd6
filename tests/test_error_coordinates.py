from __future__ import annotations

import numpy as np

from fleet.core.error_coordinates import error_coordinates, formation_error, wrap_angle
from fleet.core.formation import formation_offsets, setpoints, tracking_errors


def test_wrap_angle_is_half_open_at_minus_pi() -> None:
    np.testing.assert_allclose(wrap_angle([np.pi, -np.pi, 3 * np.pi, 0.0, 7.0]), [np.pi, np.pi, np.pi, 0.0, 7.0 - 2 * np.pi])
    rng = np.random.default_rng(0)
    a = rng.uniform(-50, 50, 10_000)
    w = wrap_angle(a)
    assert np.all(w > -np.pi) and np.all(w <= np.pi)
    np.testing.assert_allclose(np.cos(w), np.cos(a), atol=1e-9)


def test_error_coordinates_in_body_frame() -> None:
    # vehicle at origin heading +y; setpoint 2 m ahead and 1 m to its right
    pose = np.array([[0.0, 0.0, np.pi / 2]])
    setpoint = np.array([[1.0, 2.0, np.pi / 2 + 0.1]])
    np.testing.assert_allclose(error_coordinates(pose, setpoint), [[2.0, -1.0, 0.1]], atol=1e-12)
    assert formation_error(error_coordinates(pose, setpoint))[0] == np.hypot(2.0, 1.0)


def test_heading_error_wraps_across_pi() -> None:
    pose = np.array([[0.0, 0.0, np.pi - 0.05]])
    setpoint = np.array([[0.0, 0.0, -np.pi + 0.05]])
    assert np.isclose(error_coordinates(pose, setpoint)[0, 2], 0.1)


def test_setpoint_heading_is_circular_mean() -> None:
    leader = np.array([[0.0, 0.0, np.deg2rad(179.0)], [0.0, 0.0, np.deg2rad(-179.0)]])
    out = setpoints(leader, np.zeros((2, 2)), np.array([[1.0, 0.0, 0.5], [0.0, 1.0, 0.5]]), np.array([0, 0]), 1)
    assert np.isclose(abs(out[0, 2]), np.pi)


def test_setpoint_components_follow_shares() -> None:
    leader = np.array([[10.0, 20.0, 0.0], [30.0, 40.0, 0.0]])
    offset = np.array([[1.0, 2.0], [3.0, 4.0]])
    share = np.array([[1.0, 0.0, 1.0], [0.0, 1.0, 0.0]])
    out = setpoints(leader, offset, share, np.array([0, 0]), 1)
    np.testing.assert_allclose(out, [[9.0, 36.0, 0.0]])


def test_fused_tracking_errors_equal_setpoints_then_errors() -> None:
    rng = np.random.default_rng(3)
    n, e = 40, 70
    follower = np.concatenate([np.arange(n), rng.integers(0, n, e - n)])
    share = rng.uniform(0, 1, (e, 3))
    sums = np.array([np.bincount(follower, share[:, c], minlength=n) for c in range(3)]).T
    share /= sums[follower]  # each follower's shares sum to 1 per component
    leader_pose = rng.uniform(-10, 10, (e, 3)) * [1, 1, 0.6]
    offset = rng.normal(size=(e, 2))
    pose = rng.uniform(-10, 10, (n, 3)) * [1, 1, 0.6]
    composed = error_coordinates(pose, setpoints(leader_pose, offset, share, follower, n))
    fused = tracking_errors(pose, leader_pose, offset, share, follower)
    np.testing.assert_allclose(fused, composed, atol=1e-12)


def test_formation_offsets_of_example2() -> None:
    # r -> v3 (3, -3); r -> v2 x (3, 3); v3 -> v2 y (0, 6); v2 -> v1 (-3, -3); vertex 3 is r
    offsets = formation_offsets(
        offset=[[3, -3], [3, 3], [0, 6], [-3, -3]],
        share=[[1, 1, 1], [1, 0, 1], [0, 1, 0], [1, 1, 1]],
        leader=[3, 3, 2, 1],
        follower=[2, 1, 1, 0],
        order=[2, 1, 0],
        n_followers=3,
    )
    np.testing.assert_allclose(offsets, [[0, 0], [-3, -3], [-3, 3]])
