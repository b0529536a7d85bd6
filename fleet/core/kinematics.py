"""Unicycle kinematics, eq. (1) of the paper."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from fleet.core.error_coordinates import wrap_angle


def unicycle_rate(pose: ArrayLike, v: ArrayLike, omega: ArrayLike) -> NDArray[np.float64]:
    """Time derivative of the unicycle posture, eq. (1).

    Parameters
    ----------
    pose : array_like, shape (N, 3) or (3,)
        Postures ``(x, y, theta)`` in m, m, rad.
    v : array_like, shape (N,) or ()
        Forward speeds, m/s.
    omega : array_like, shape (N,) or ()
        Turn rates, rad/s.

    Returns
    -------
    ndarray, same shape as `pose`
        ``(x_dot, y_dot, theta_dot)`` in m/s, m/s, rad/s.
    """
    pose = np.asarray(pose, dtype=float)
    v = np.asarray(v, dtype=float)
    theta = pose[..., 2]
    return np.stack([v * np.cos(theta), v * np.sin(theta), np.broadcast_to(omega, v.shape)], axis=-1)


def integrate_unicycle(
    pose: ArrayLike, v: ArrayLike, omega: ArrayLike, dt: float
) -> NDArray[np.float64]:
    """Advance unicycles by `dt` with ``v`` and ``omega`` held constant.

    Uses the exact arc solution, written as a chord along the mid-step
    heading so that the straight-line limit ``omega -> 0`` is exact and free
    of 0/0.

    Parameters
    ----------
    pose : array_like, shape (N, 3)
        Postures ``(x, y, theta)`` at the start of the step, m, m, rad.
    v : array_like, shape (N,)
        Forward speeds, m/s.
    omega : array_like, shape (N,)
        Turn rates, rad/s.
    dt : float
        Step length, s.

    Returns
    -------
    ndarray, shape (N, 3)
        Postures at the end of the step; headings wrapped to (-pi, pi].
    """
    pose = np.asarray(pose, dtype=float)
    v = np.asarray(v, dtype=float)
    omega = np.asarray(omega, dtype=float)
    turn = omega * dt
    half = 0.5 * turn
    # chord of the arc: v dt sin(half)/half; sin(h)/h is exact in floating
    # point for tiny h, so only h == 0 needs guarding: there the divisor is 1
    # (h + True) and sin(0)/1 + True = 1 (elsewhere + False adds an exact 0)
    straight = half == 0.0
    sinc = np.sin(half)
    sinc /= half + straight
    sinc += straight
    chord = v * dt * sinc
    mid_heading = pose[..., 2] + half
    # the usual shapes, (N, 3) with (N,), without broadcast_shapes (microseconds a call)
    shape = pose.shape if v.shape == pose.shape[:-1] else np.broadcast_shapes(pose.shape, v.shape + (3,))
    out = np.empty(shape)
    out[..., 0] = pose[..., 0] + chord * np.cos(mid_heading)
    out[..., 1] = pose[..., 1] + chord * np.sin(mid_heading)
    out[..., 2] = wrap_angle(pose[..., 2] + turn)
    return out


def compose_poses(frame: ArrayLike, pose: ArrayLike) -> NDArray[np.float64]:
    """Planar poses given in a frame placed at `frame`, expressed in the outer frame (SE(2) composition).

    Parameters
    ----------
    frame : array_like, shape (3,) or (N, 3)
        Pose ``(x, y, theta)`` of the inner frame in the outer one, m, m, rad (e.g. a robot's odometry
        frame in the fleet's).
    pose : array_like, shape (3,) or (N, 3)
        Poses in the inner frame, m, m, rad.

    Returns
    -------
    ndarray, broadcast shape of the two
        The poses in the outer frame; headings wrapped to (-pi, pi].
    """
    frame = np.asarray(frame, dtype=float)
    pose = np.asarray(pose, dtype=float)
    cos, sin = np.cos(frame[..., 2]), np.sin(frame[..., 2])
    x = frame[..., 0] + cos * pose[..., 0] - sin * pose[..., 1]
    y = frame[..., 1] + sin * pose[..., 0] + cos * pose[..., 1]
    return np.stack([x, y, wrap_angle(frame[..., 2] + pose[..., 2])], axis=-1)
