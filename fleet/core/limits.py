"""Actuator limits: the speeds, turn rates and their rates a vehicle can reach.

Two places apply them, as on a real vehicle:

- the decision pipeline saturates every command it sends
  (:func:`command_box` then :func:`saturate`), over the control period, so
  that the command is one the vehicle can follow, and the safety filter
  chooses among such commands;
- the plant (the world's simulated unicycle, the simulator's stepping)
  moves its applied velocities toward the command no faster than the limits
  allow, step by step (:func:`plant_velocity`), as motors do.

A limit of ``inf`` is no limit. The law itself has no integrator on the
tracking error, and the reference-velocity estimators take only the leaders'
estimates, never the vehicle's own command: saturation changes what the
vehicle does, not what it estimates, so nothing winds up. Once the vehicle
is near its setpoint the law's command is back within the limits and the
law's own convergence takes over (``fleet check`` refuses a run whose steady
state needs more than the limits).

Every function takes floats and arrays alike (:func:`clip_between` is the
one formula), so the vehicle's float path and the vectorised pipeline give
the same results to the bit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TypeVar

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]
Scalar = TypeVar("Scalar", float, NDArray[np.float64])


@dataclass(frozen=True)
class ActuatorLimits:
    """Per-vehicle limits, ``n`` rows (``inf``: none).

    Attributes
    ----------
    v_max : ndarray, shape (n,)
        Largest ``|v|``, m/s.
    omega_max : ndarray, shape (n,)
        Largest ``|omega|``, rad/s.
    accel_max : ndarray, shape (n,)
        Largest ``|dv/dt|``, m/s^2.
    alpha_max : ndarray, shape (n,)
        Largest ``|domega/dt|``, rad/s^2.
    """

    v_max: Array
    omega_max: Array
    accel_max: Array
    alpha_max: Array

    def __post_init__(self) -> None:
        shapes = {np.shape(a) for a in (self.v_max, self.omega_max, self.accel_max, self.alpha_max)}
        if len(shapes) != 1 or len(next(iter(shapes))) != 1:
            raise ValueError(f"limits need four arrays of one shape (n,), got shapes {sorted(shapes)}")
        for label, values in (("v_max", self.v_max), ("omega_max", self.omega_max), ("accel_max", self.accel_max),
                              ("alpha_max", self.alpha_max)):
            if not (np.asarray(values) > 0).all():
                raise ValueError(f"{label} must be > 0 (inf: no limit), got {np.asarray(values).tolist()}")

    @classmethod
    def uniform(cls, n: int, v_max: float = math.inf, omega_max: float = math.inf, accel_max: float = math.inf,
                alpha_max: float = math.inf) -> ActuatorLimits:
        """The same limits for `n` vehicles."""
        return cls(np.full(n, float(v_max)), np.full(n, float(omega_max)), np.full(n, float(accel_max)), np.full(n, float(alpha_max)))

    @property
    def n(self) -> int:
        return int(self.v_max.shape[0])

    def rows(self, indices: list[int]) -> ActuatorLimits:
        """The limits of the vehicles at `indices`, in that order."""
        take = np.asarray(indices, dtype=np.intp)
        return ActuatorLimits(self.v_max[take], self.omega_max[take], self.accel_max[take], self.alpha_max[take])

    @property
    def rate_limited(self) -> bool:
        """Whether any vehicle has an acceleration or angular-acceleration limit."""
        return bool(np.isfinite(self.accel_max).any() or np.isfinite(self.alpha_max).any())

    def of(self, rows: NDArray[np.intp]) -> ActuatorLimits:
        """The limits of `rows` (vehicle indices), in that order."""
        return ActuatorLimits(self.v_max.take(rows), self.omega_max.take(rows), self.accel_max.take(rows), self.alpha_max.take(rows))

    def row(self, i: int) -> tuple[float, float, float, float]:
        """Vehicle `i`'s ``(v_max, omega_max, accel_max, alpha_max)`` as floats."""
        return float(self.v_max[i]), float(self.omega_max[i]), float(self.accel_max[i]), float(self.alpha_max[i])


def clip_between(value: Scalar, low: Scalar, high: Scalar) -> Scalar:
    """`value` clipped to ``[low, high]`` (floats or arrays; exact: the result is one of the three)."""
    if isinstance(value, float):
        return min(max(value, low), high)
    return np.minimum(np.maximum(value, low), high)


def axis_bounds(previous: Scalar, magnitude_max: Scalar, rate_max: Scalar, span: float) -> tuple[Scalar, Scalar]:
    """The interval one input may take: ``|u| <= magnitude_max`` and ``|u - previous| <= rate_max span``.

    Parameters
    ----------
    previous : float or ndarray
        The input's previous value (within ``magnitude_max``).
    magnitude_max, rate_max : float or ndarray
        Its limits (``inf``: none).
    span : float
        Seconds since `previous`, >= 0.

    Returns
    -------
    low, high : float or ndarray
        ``low <= high`` whenever `previous` is within ``magnitude_max``.
    """
    step = rate_max * span
    if isinstance(previous, float):
        return max(-magnitude_max, previous - step), min(magnitude_max, previous + step)
    return np.maximum(-magnitude_max, previous - step), np.minimum(magnitude_max, previous + step)


def command_box(limits: ActuatorLimits, previous: Array, span: float) -> tuple[Array, Array]:
    """The commands each vehicle may send: ``(low, high)``, shape (n, 2) each, columns ``(v, omega)``.

    Parameters
    ----------
    limits : ActuatorLimits
    previous : ndarray, shape (n, 2)
        The commands sent at the previous decision, m/s, rad/s.
    span : float
        The control period, s: how far the rates may take the command.
    """
    low_v, high_v = axis_bounds(previous[:, 0], limits.v_max, limits.accel_max, span)
    low_w, high_w = axis_bounds(previous[:, 1], limits.omega_max, limits.alpha_max, span)
    return np.stack([low_v, low_w], axis=1), np.stack([high_v, high_w], axis=1)


def saturate(command: Array, low: Array, high: Array) -> tuple[Array, NDArray[np.bool_]]:
    """`command` clipped into its box, and where it had to be, shape (n, 2) and (n,)."""
    clipped = clip_between(command, low, high)
    return clipped, (clipped != command).any(axis=1)


def plant_velocity(applied: Array, command: Array, limits: ActuatorLimits, dt: float) -> Array:
    """The velocities a plant moves with over the next `dt`: `command`, reached no faster than the limits allow.

    Parameters
    ----------
    applied : ndarray, shape (n, 2)
        The velocities ``(v, omega)`` it moved with over the previous step.
    command : ndarray, shape (n, 2)
        What it is commanded now (a stopped vehicle: zeros).
    limits : ActuatorLimits
    dt : float
        The plant's step, s.

    Returns
    -------
    ndarray, shape (n, 2)
    """
    low, high = command_box(limits, applied, dt)
    return clip_between(command, low, high)


def saturation_event(saturated: bool) -> tuple[str, str]:
    """``(what, detail)`` of the event a vehicle logs when its saturation changes to `saturated`."""
    if saturated:
        return "saturated", "the law's command is beyond the actuator limits"
    return "unsaturated", "the law's command is within the limits again"
