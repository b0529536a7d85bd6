"""Virtual reference vehicles (eq. (2)) built from flat outputs.

A reference is a planar curve ``p(t) = (x(t), y(t))``; the unicycle that
follows it exactly has ``v = |p'|``, ``theta = atan2(y', x')`` and
``omega = (x' y'' - y' x'') / v^2``. Each kind provides ``p`` and its first
three time derivatives so that ``v_dot`` and ``omega_dot`` (needed by the
feedforward estimator) are exact too.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]


@dataclass(frozen=True)
class ReferenceState:
    """State of the virtual vehicle at times ``t``; every field has shape (K,).

    Attributes
    ----------
    x, y : ndarray
        Position, m.
    theta : ndarray
        Heading, rad, in (-pi, pi].
    v, omega : ndarray
        Speed (m/s) and turn rate (rad/s).
    v_dot, omega_dot : ndarray
        Their time derivatives, m/s^2 and rad/s^2.
    """

    x: Array
    y: Array
    theta: Array
    v: Array
    omega: Array
    v_dot: Array
    omega_dot: Array

    @property
    def pose(self) -> Array:
        """Postures, shape (K, 3)."""
        return np.stack([self.x, self.y, self.theta], axis=-1)

    @property
    def refvel(self) -> Array:
        """``(v, omega)``, shape (K, 2)."""
        return np.stack([self.v, self.omega], axis=-1)

    @property
    def refvel_rate(self) -> Array:
        """``(v_dot, omega_dot)``, shape (K, 2)."""
        return np.stack([self.v_dot, self.omega_dot], axis=-1)


class Reference(Protocol):
    """Anything that yields the virtual vehicle's state at given times."""

    def state(self, t: ArrayLike) -> ReferenceState:
        """State at times `t` (s, shape (K,) or scalar -> fields of shape (K,))."""
        ...


def from_flat_outputs(p: Array, p1: Array, p2: Array, p3: Array) -> ReferenceState:
    """Unicycle state from a curve and its derivatives.

    Parameters
    ----------
    p, p1, p2, p3 : ndarray, shape (K, 2)
        Position (m) and its first three time derivatives (m/s, m/s^2, m/s^3).

    Returns
    -------
    ReferenceState

    Raises
    ------
    ValueError
        Where the speed ``|p'|`` vanishes (the heading is undefined).
    """
    speed_sq = p1[:, 0] ** 2 + p1[:, 1] ** 2
    if np.any(speed_sq <= 1e-18):
        raise ValueError("reference speed v_r is 0 somewhere: the virtual vehicle must keep moving")
    v = np.sqrt(speed_sq)
    cross = p1[:, 0] * p2[:, 1] - p1[:, 1] * p2[:, 0]
    dot = p1[:, 0] * p2[:, 0] + p1[:, 1] * p2[:, 1]
    cross_rate = p1[:, 0] * p3[:, 1] - p1[:, 1] * p3[:, 0]
    omega = cross / speed_sq
    return ReferenceState(
        x=p[:, 0].copy(),
        y=p[:, 1].copy(),
        theta=np.arctan2(p1[:, 1], p1[:, 0]),
        v=v,
        omega=omega,
        v_dot=dot / v,
        omega_dot=cross_rate / speed_sq - 2.0 * cross * dot / speed_sq**2,
    )


def _times(t: ArrayLike) -> Array:
    return np.atleast_1d(np.asarray(t, dtype=float))


@dataclass(frozen=True)
class Circle:
    """``p = center + radius (cos(rate t + phase), sin(rate t + phase))``.

    Paper Example 1: center (-25, 0), radius 10, rate 0.2 rad/s, so
    ``v_r = radius |rate| = 2`` m/s (the text's "v_r = 10" is the radius).
    """

    center: tuple[float, float]
    radius: float
    rate: float
    phase: float = 0.0

    def __post_init__(self) -> None:
        if not self.radius > 0:
            raise ValueError(f"circle radius must be > 0, got {self.radius}")
        if self.rate == 0:
            raise ValueError("circle rate must be non-zero (v_r = radius * |rate| would be 0)")

    def state(self, t: ArrayLike) -> ReferenceState:
        t = _times(t)
        angle = self.rate * t + self.phase
        c, s = np.cos(angle), np.sin(angle)
        r, w = self.radius, self.rate
        p = np.stack([self.center[0] + r * c, self.center[1] + r * s], axis=-1)
        p1 = np.stack([-r * w * s, r * w * c], axis=-1)
        p2 = np.stack([-r * w**2 * c, -r * w**2 * s], axis=-1)
        p3 = np.stack([r * w**3 * s, -r * w**3 * c], axis=-1)
        return from_flat_outputs(p, p1, p2, p3)


@dataclass(frozen=True)
class Sine:
    """``p = (x0 + speed t, y0 + amplitude sin(frequency t))`` (paper Example 2)."""

    origin: tuple[float, float]
    speed: float
    amplitude: float
    frequency: float

    def __post_init__(self) -> None:
        if self.speed == 0:
            raise ValueError("sine speed must be non-zero (v_r would vanish where the slope is 0)")

    def state(self, t: ArrayLike) -> ReferenceState:
        t = _times(t)
        a, f = self.amplitude, self.frequency
        s, c = np.sin(f * t), np.cos(f * t)
        zero = np.zeros_like(t)
        p = np.stack([self.origin[0] + self.speed * t, self.origin[1] + a * s], axis=-1)
        p1 = np.stack([np.full_like(t, self.speed), a * f * c], axis=-1)
        p2 = np.stack([zero, -a * f**2 * s], axis=-1)
        p3 = np.stack([zero, -a * f**3 * c], axis=-1)
        return from_flat_outputs(p, p1, p2, p3)


@dataclass(frozen=True)
class Line:
    """Straight line from ``start`` along ``heading`` (rad) at ``speed`` (m/s).

    ``omega_r = 0``: the persistence-of-excitation condition (8) fails, so the
    cross-track error need not converge.
    """

    start: tuple[float, float]
    heading: float
    speed: float

    def __post_init__(self) -> None:
        if not self.speed > 0:
            raise ValueError(f"line speed must be > 0, got {self.speed}")

    def state(self, t: ArrayLike) -> ReferenceState:
        t = _times(t)
        direction = np.array([np.cos(self.heading), np.sin(self.heading)])
        p = np.asarray(self.start, dtype=float) + self.speed * t[:, None] * direction
        p1 = np.broadcast_to(self.speed * direction, p.shape).copy()
        zero = np.zeros_like(p)
        return from_flat_outputs(p, p1, zero, zero)


class Waypoints:
    """Cubic spline through ``points``, travelled at constant ``speed``.

    The spline is parameterised by chord length and re-parameterised by arc
    length (a dense table of Gauss-Legendre integrals, refined by Newton
    steps), so ``v_r = speed`` and ``omega_r = speed * curvature`` to
    round-off. An open path continues straight along
    its final tangent after the last point; a closed one repeats.

    Parameters
    ----------
    points : array_like, shape (M, 2)
        Waypoints, m; M >= 2, consecutive points distinct.
    speed : float
        Constant speed along the path, m/s, > 0.
    closed : bool
        Periodic spline through the points and back to the first.
    """

    _SAMPLES_PER_SEGMENT = 64
    _GAUSS_NODES, _GAUSS_WEIGHTS = np.polynomial.legendre.leggauss(5)

    def __init__(self, points: ArrayLike, speed: float, closed: bool = False) -> None:
        pts = np.asarray(points, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 2 or pts.shape[0] < 2:
            raise ValueError("waypoints need at least 2 points of 2 coordinates each")
        if closed:
            if pts.shape[0] < 3:
                raise ValueError("a closed waypoint path needs at least 3 points")
            pts = np.vstack([pts, pts[:1]])
        chords = np.hypot(*np.diff(pts, axis=0).T)
        if np.any(chords <= 0):
            k = int(np.flatnonzero(chords <= 0)[0])
            raise ValueError(f"waypoints {k} and {k + 1} coincide")
        if not speed > 0:
            raise ValueError(f"waypoint speed must be > 0, got {speed}")
        self.points = pts
        self.speed = float(speed)
        self.closed = closed
        self._knots = np.concatenate([[0.0], np.cumsum(chords)])
        self._moments = np.stack(
            [_spline_moments(self._knots, pts[:, k], closed) for k in range(2)], axis=-1
        )
        u = np.concatenate(
            [np.linspace(a, b, self._SAMPLES_PER_SEGMENT, endpoint=False) for a, b in zip(self._knots[:-1], self._knots[1:])]
            + [self._knots[-1:]]
        )
        self._u_table = u
        self._s_table = np.concatenate([[0.0], np.cumsum(self._arc(u[:-1], u[1:]))])
        self.length = float(self._s_table[-1])

    def _arc(self, start: Array, end: Array) -> Array:
        """Arc length of the spline between parameters `start` and `end` (Gauss-Legendre)."""
        mid, half = 0.5 * (end + start), 0.5 * (end - start)
        total = np.zeros_like(mid)
        for node, weight in zip(self._GAUSS_NODES, self._GAUSS_WEIGHTS):
            total += weight * np.hypot(*self._eval(mid + half * node, 1).T)
        return half * total

    def _parameter(self, s: Array) -> Array:
        """Spline parameter at arc length `s` (in [0, length])."""
        u = np.interp(s, self._s_table, self._u_table)
        for _ in range(2):  # Newton on s(u) - s, from the nearest table node
            j = np.clip(np.searchsorted(self._u_table, u, side="right") - 1, 0, len(self._u_table) - 2)
            arc = self._s_table[j] + self._arc(self._u_table[j], u)
            u = np.clip(u - (arc - s) / np.hypot(*self._eval(u, 1).T), 0.0, self._knots[-1])
        return u

    def _eval(self, u: Array, order: int) -> Array:
        """Spline derivative of `order` (0..3) at parameters `u` -> (K, 2)."""
        knots, pts, m = self._knots, self.points, self._moments
        k = np.clip(np.searchsorted(knots, u, side="right") - 1, 0, len(knots) - 2)
        h = (knots[k + 1] - knots[k])[:, None]
        a = (u - knots[k])[:, None]
        b = (knots[k + 1] - u)[:, None]
        m0, m1, y0, y1 = m[k], m[k + 1], pts[k], pts[k + 1]
        lin0 = y0 / h - m0 * h / 6.0
        lin1 = y1 / h - m1 * h / 6.0
        if order == 0:
            return m0 * b**3 / (6 * h) + m1 * a**3 / (6 * h) + lin0 * b + lin1 * a
        if order == 1:
            return -m0 * b**2 / (2 * h) + m1 * a**2 / (2 * h) - lin0 + lin1
        if order == 2:
            return m0 * b / h + m1 * a / h
        return np.broadcast_to((m1 - m0) / h, a.shape[:1] + (2,)).copy()

    def state(self, t: ArrayLike) -> ReferenceState:
        t = _times(t)
        s = self.speed * t
        if self.closed:
            s = np.mod(s, self.length)
        beyond = np.maximum(s - self.length, 0.0)
        u = self._parameter(np.minimum(s, self.length))
        d1, d2, d3 = self._eval(u, 1), self._eval(u, 2), self._eval(u, 3)
        norm = np.hypot(d1[:, 0], d1[:, 1])
        tangent = d1 / norm[:, None]
        position = self._eval(u, 0) + beyond[:, None] * tangent
        cross = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]
        dot = d1[:, 0] * d2[:, 0] + d1[:, 1] * d2[:, 1]
        curvature = cross / norm**3
        curvature_rate = ((d1[:, 0] * d3[:, 1] - d1[:, 1] * d3[:, 0]) / norm**3 - 3 * cross * dot / norm**5) / norm
        straight = beyond > 0
        curvature = np.where(straight, 0.0, curvature)
        curvature_rate = np.where(straight, 0.0, curvature_rate)
        return ReferenceState(
            x=position[:, 0],
            y=position[:, 1],
            theta=np.arctan2(d1[:, 1], d1[:, 0]),
            v=np.full_like(t, self.speed),
            omega=self.speed * curvature,
            v_dot=np.zeros_like(t),
            omega_dot=self.speed**2 * curvature_rate,
        )


def _spline_moments(knots: Array, values: Array, closed: bool) -> Array:
    """Second derivatives at the knots of a natural (or periodic) cubic spline."""
    n = len(knots) - 1
    h = np.diff(knots)
    slope = np.diff(values) / h
    system = np.zeros((n + 1, n + 1))
    rhs = np.zeros(n + 1)
    for k in range(1, n):
        system[k, k - 1] = h[k - 1]
        system[k, k] = 2 * (h[k - 1] + h[k])
        system[k, k + 1] = h[k]
        rhs[k] = 6 * (slope[k] - slope[k - 1])
    if closed:
        # first and last knot are the same point: equal moments, matching slopes
        # (M_n = M_0, so the last row's 2 h_0 M_0 + 2 h_{n-1} M_n is 2 (h_0 + h_{n-1}) M_0)
        system[0, 0], system[0, n] = 1.0, -1.0
        system[n, 0], system[n, 1] = 2 * h[0], h[0]
        system[n, n - 1], system[n, n] = h[n - 1], 2 * h[n - 1]
        rhs[n] = 6 * (slope[0] - slope[n - 1])
    else:
        system[0, 0] = system[n, n] = 1.0
    return cast(NDArray[np.float64], np.linalg.solve(system, rhs))
