"""Tracking error coordinates, eqs. (3) and (14)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

_TWO_PI = 2.0 * np.pi


def wrap_angle(angle: ArrayLike) -> NDArray[np.float64]:
    """Wrap angles to the half-open interval (-pi, pi].

    Parameters
    ----------
    angle : array_like, any shape
        Angles, rad.

    Returns
    -------
    ndarray, same shape
        Equivalent angles in (-pi, pi], rad.
    """
    angle = np.asarray(angle, dtype=float)
    # ceil (not floor/mod) makes the interval closed at +pi and open at -pi
    return angle - _TWO_PI * np.ceil((angle - np.pi) / _TWO_PI)


def error_coordinates(pose: ArrayLike, setpoint: ArrayLike) -> NDArray[np.float64]:
    """Errors of vehicles relative to their setpoints, in the body frame.

    ``p_e = R(theta) (x^r - x)`` with the heading error wrapped.

    Parameters
    ----------
    pose : array_like, shape (N, 3)
        Vehicle postures ``(x, y, theta)``, m, m, rad.
    setpoint : array_like, shape (N, 3)
        Setpoints ``(x^r, y^r, theta^r)``, m, m, rad.

    Returns
    -------
    ndarray, shape (N, 3)
        ``(x_e, y_e, theta_e)``: along-track and cross-track position error
        in the vehicle's frame (m) and heading error in (-pi, pi] (rad).
    """
    pose = np.asarray(pose, dtype=float)
    setpoint = np.asarray(setpoint, dtype=float)
    dx = setpoint[..., 0] - pose[..., 0]
    dy = setpoint[..., 1] - pose[..., 1]
    cos_t = np.cos(pose[..., 2])
    sin_t = np.sin(pose[..., 2])
    out = np.empty(np.broadcast_shapes(pose.shape, setpoint.shape))
    out[..., 0] = cos_t * dx + sin_t * dy
    out[..., 1] = -sin_t * dx + cos_t * dy
    out[..., 2] = wrap_angle(setpoint[..., 2] - pose[..., 2])
    return out


def formation_error(error: ArrayLike) -> NDArray[np.float64]:
    """Position distance of each vehicle from its setpoint, m.

    Parameters
    ----------
    error : array_like, shape (N, 3)
        Error coordinates from :func:`error_coordinates`.

    Returns
    -------
    ndarray, shape (N,)
        ``|| (x_e, y_e) ||`` = ``|| x^r - x ||`` (rotation invariant), m.
    """
    error = np.asarray(error, dtype=float)
    return np.hypot(error[..., 0], error[..., 1])
