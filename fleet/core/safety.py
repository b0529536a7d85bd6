"""Collision avoidance: a control barrier function on look-ahead points, within the actuator limits.

A unicycle cannot move sideways, but its look-ahead point ``q = p + l e(theta)``
(``l`` ahead of it) moves with any velocity ``u = M(theta) (v, omega)``,
``M = [[cos, -l sin], [sin, l cos]]``. For every pair within sensing range,
``h_ij = |q_i - q_j|^2 - (R + 2 l)^2 >= 0`` keeps the vehicles themselves at
least ``R`` apart (``|p_i - p_j| >= |q_i - q_j| - 2 l``). The pair's barrier
condition ``dh/dt >= -alpha h`` reads ``a . (u_i - u_j) >= -alpha h / 2`` with
``a = q_i - q_j``; who meets it is set by the pair's *responsibility*
(:func:`responsibility`), from each vehicle's depth in the formation graph:

- a vehicle nearer the reference does not give way to one deeper (its
  follower, or a follower's follower): the deeper one takes all of the
  condition, with the other's velocity as it is measured,
  ``a . u_i >= a . u_j - alpha h / 2``, and can slow down or pass;
- two vehicles of the same depth share it: each changes the pair's relative
  velocity by half of what it must change, around the velocities both moved
  with at the previous decision ``u_i^p, u_j^p``:
  ``a . u_i >= (a . (u_i^p + u_j^p) - alpha h / 2) / 2``, and the mirror for
  ``j``; together they meet it, and a pair moving together keeps moving.

Both rules break the loop that made filters of this kind chatter: with each
vehicle taking all of the condition against the other's latest velocity,
each answers the other's previous answer and the pair's commands alternate
tick by tick (a leader turning at +-12 rad/s away from a follower closing in).
Here a leader's command never depends on its follower's, and a shared pair
settles on its condition in one decision.

Of the commands meeting every condition and the actuator limits (a box in
``(v, omega)``: :mod:`fleet.core.limits`), the filter takes the one closest to
the formation's command in ``|u - u_nom|^2 = dv^2 + l^2 domega^2`` (a QP in two
variables, solved exactly by its active sets). Before that, the part of the
nominal velocity that a neighbour blocks (exactly the part the condition
removes, so the rule is continuous where a condition becomes active) is
turned to the right, the "keep right" rule that breaks the deadlock of
vehicles swapping sides. Where no command within the limits meets every
condition (already too close, hemmed in, or a neighbour faster than the
limits allow to escape), the one within the limits that violates them least
(the largest violation, in m/s at the look-ahead point, smallest) is taken,
and :class:`FilterResult` says so.

Limits of the design: vehicles meeting exactly head-on on one line can stall
(the known deadlock of CBF filters), as can a vehicle hemmed in on every side;
:class:`StallWatch` notices a vehicle the filter holds away from its place.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]


@dataclass(frozen=True)
class SafetyParams:
    """The filter's parameters.

    Attributes
    ----------
    min_distance : float
        ``R``, m: the least distance kept between any two vehicles.
    sensing_range : float
        m: neighbours farther than this are not seen.
    lookahead : float
        ``l``, m, > 0.
    gain : float
        ``alpha``, 1/s: how fast a pair may approach its barrier.
    """

    min_distance: float
    sensing_range: float
    lookahead: float
    gain: float

    @property
    def barrier_distance(self) -> float:
        """``R + 2 l``: the look-ahead points' least distance, m."""
        return self.min_distance + 2.0 * self.lookahead


@dataclass(frozen=True)
class Neighbours:
    """What each follower senses of the vehicles around it (M rows in all).

    Attributes
    ----------
    owner : ndarray of int, shape (M,)
        Which follower (in ``[0, n)``) senses this neighbour.
    offset : ndarray, shape (M, 2)
        The neighbour's position minus the owner's, world axes, m.
    heading : ndarray, shape (M,)
        The neighbour's heading, rad.
    speed : ndarray, shape (M, 2)
        The ``(v, omega)`` it moves with, m/s, rad/s.
    share : ndarray, shape (M,), optional
        The owner's responsibility for the pair (:func:`responsibility`):
        1 all of it, 0.5 half, 0 none. ``None``: 1 for every row.
    other : ndarray of int, shape (M,), optional
        Which vehicle the neighbour is (:func:`sense` knows; a vehicle's sensor gives its id instead).
    """

    owner: NDArray[np.intp]
    offset: Array
    heading: Array
    speed: Array
    share: Array | None = None
    other: NDArray[np.intp] | None = None

    @classmethod
    def none(cls) -> Neighbours:
        return cls(np.zeros(0, dtype=np.intp), np.zeros((0, 2)), np.zeros(0), np.zeros((0, 2)))

    def of(self, owners: NDArray[np.intp]) -> Neighbours:
        """The rows of `owners` (sorted vehicle indices), renumbered ``0..len(owners)-1``."""
        keep = np.isin(self.owner, owners)
        return Neighbours(np.searchsorted(owners, self.owner[keep]).astype(np.intp), self.offset[keep], self.heading[keep],
                          self.speed[keep], None if self.share is None else self.share[keep],
                          None if self.other is None else self.other[keep])


def responsibility(owner_depth: ArrayLike, other_depth: ArrayLike) -> Array:
    """The owner's share of a pair's avoidance, from the two vehicles' depths in the formation graph.

    Parameters
    ----------
    owner_depth, other_depth : array_like of int, shape (M,)
        Depths (the reference's followers: 1).

    Returns
    -------
    ndarray, shape (M,)
        1 where the owner is deeper (it gives way), 0 where the other is (it does not), 0.5 at equal depths.
    """
    owner_depth, other_depth = np.asarray(owner_depth), np.asarray(other_depth)
    return np.where(owner_depth > other_depth, 1.0, np.where(owner_depth < other_depth, 0.0, 0.5))


def sense(pose: ArrayLike, speed: ArrayLike, sensing_range: float, depth: ArrayLike | None = None) -> Neighbours:
    """Every pair of vehicles within `sensing_range` of each other, both ways.

    Parameters
    ----------
    pose : array_like, shape (N, 3)
        Postures, m, m, rad.
    speed : array_like, shape (N, 2)
        ``(v, omega)`` each moves with, m/s, rad/s.
    sensing_range : float
        m.
    depth : array_like of int, shape (N,), optional
        Each vehicle's depth in the graph: with it, each row's share (:func:`responsibility`).

    Returns
    -------
    Neighbours
        Rows ordered by owner, then by neighbour index.
    """
    pose = np.asarray(pose, dtype=float)
    delta = pose[None, :, :2] - pose[:, None, :2]  # [i, j] = p_j - p_i
    distance = np.hypot(delta[..., 0], delta[..., 1])
    np.fill_diagonal(distance, np.inf)
    owner, other = np.nonzero(distance <= sensing_range)
    share = None
    if depth is not None:
        depth = np.asarray(depth)
        share = responsibility(depth[owner], depth[other])
    return Neighbours(owner.astype(np.intp), delta[owner, other], pose[other, 2], np.asarray(speed, dtype=float)[other], share,
                      other.astype(np.intp))


@dataclass(frozen=True)
class FilterResult:
    """The filter's commands and what it did.

    Attributes
    ----------
    command : ndarray, shape (n, 2)
        Filtered ``(v, omega)``, within the limits' box.
    changed : ndarray of bool, shape (n,)
        Where a barrier condition changed the command.
    infeasible : ndarray of bool, shape (n,)
        Where no command within the limits met every condition (the least violating was taken).
    """

    command: Array
    changed: NDArray[np.bool_]
    infeasible: NDArray[np.bool_]


def safety_filter(
    pose: ArrayLike,
    command: ArrayLike,
    neighbours: Neighbours,
    params: SafetyParams,
    previous: ArrayLike | None = None,
    low: ArrayLike | None = None,
    high: ArrayLike | None = None,
) -> FilterResult:
    """The commands closest to `command` that meet every pair's barrier condition, within ``[low, high]``.

    Parameters
    ----------
    pose : array_like, shape (n, 3)
        The followers' postures, m, m, rad.
    command : array_like, shape (n, 2)
        Their formation commands ``(v, omega)``, m/s, rad/s (not yet saturated).
    neighbours : Neighbours
        What each senses around it.
    params : SafetyParams
    previous : array_like, shape (n, 2), optional
        The commands of their previous decision (the shared pairs' rule needs them); ``None``: every pair
        is taken whole, as with share 1.
    low, high : array_like, shape (n, 2), optional
        The box of commands within the actuator limits (:func:`fleet.core.limits.command_box`); ``None``:
        no limits.

    Returns
    -------
    FilterResult
    """
    pose = np.asarray(pose, dtype=float)
    nominal_command = np.asarray(command, dtype=float)
    n = pose.shape[0]
    low_box = np.full((n, 2), -np.inf) if low is None else np.asarray(low, dtype=float)
    high_box = np.full((n, 2), np.inf) if high is None else np.asarray(high, dtype=float)
    out = np.minimum(np.maximum(nominal_command, low_box), high_box)
    changed = np.zeros(n, dtype=bool)
    infeasible = np.zeros(n, dtype=bool)
    share = np.ones(neighbours.owner.shape) if neighbours.share is None or previous is None else neighbours.share
    rows = np.flatnonzero(share > 0.0)
    if rows.size == 0:
        return FilterResult(out, changed, infeasible)
    ell = params.lookahead
    owner = neighbours.owner[rows]
    share = share[rows]
    cos_t, sin_t = np.cos(pose[:, 2]), np.sin(pose[:, 2])
    # q_i - q_j = -(p_j - p_i) + l (e_i - e_j), in the owner's body axes (forward, left): the box is axis-aligned there
    other_cos, other_sin = np.cos(neighbours.heading[rows]), np.sin(neighbours.heading[rows])
    world = -neighbours.offset[rows] + ell * np.stack([cos_t[owner] - other_cos, sin_t[owner] - other_sin], axis=1)
    barrier = np.sum(world * world, axis=1) - params.barrier_distance ** 2
    normal = np.stack([cos_t[owner] * world[:, 0] + sin_t[owner] * world[:, 1],
                       -sin_t[owner] * world[:, 0] + cos_t[owner] * world[:, 1]], axis=1)
    v_j, omega_j = neighbours.speed[rows, 0], neighbours.speed[rows, 1]
    other_u = np.stack([other_cos * v_j - ell * other_sin * omega_j, other_sin * v_j + ell * other_cos * omega_j], axis=1)
    other_along = np.sum(world * other_u, axis=1)  # a . u_j
    bound = other_along - params.gain * barrier / 2.0  # share 1: a . u_i >= a . u_j - alpha h / 2
    if previous is not None:
        prev = np.asarray(previous, dtype=float)
        own_along = normal[:, 0] * prev[owner, 0] + normal[:, 1] * ell * prev[owner, 1]  # a . u_i^p
        # a . u_i >= a . u_i^p + share (-alpha h / 2 - a . (u_i^p - u_j)); share 1 is the bound above
        bound = np.where(share < 1.0, own_along + share * (bound - own_along), bound)
    # commands in body coordinates z = (v, l omega): a . u = normal . z, and |u - u_nom|^2 = |z - z_nom|^2
    scale = np.array([1.0, ell])
    slack = np.sum(normal * (out[owner] * scale), axis=1) - bound
    for i in np.unique(owner[slack < 0.0]).tolist():
        mine = owner == i
        target = _keep_right(nominal_command[i] * scale, normal[mine], bound[mine])
        z, met = _closest_within(target, normal[mine], bound[mine], low_box[i] * scale, high_box[i] * scale)
        out[i] = np.minimum(np.maximum(z / scale, low_box[i]), high_box[i])  # exactly within the limits (the solve rounds)
        changed[i] = True
        infeasible[i] = not met
    return FilterResult(out, changed, infeasible)


def _keep_right(nominal: Array, normal: Array, bound: Array) -> Array:
    """The nominal velocity with, for each neighbour it runs into, the part the condition removes turned right.

    Without it two vehicles wanting each other's side meet and stall side by
    side (each one's projection keeps only the motion both already share);
    turned right, the one passes ahead and the other behind, as drivers keep
    right. The part turned is the smaller of the speed toward the neighbour
    and the condition's shortfall: zero where the condition is just met, so
    the rule does not switch on and off with the active set.
    """
    out = nominal.copy()
    for a, b in zip(normal, bound):
        norm = float(np.hypot(a[0], a[1]))
        if norm == 0.0:
            continue
        shortfall = (float(b) - float(a @ nominal)) / norm
        if shortfall <= 0.0:
            continue
        toward = -a / norm
        turned = min(max(0.0, float(toward @ nominal)), shortfall)
        out += turned * np.array([toward[1], -toward[0]])
    return out


def _lines(normal: Array, bound: Array, low: Array, high: Array) -> tuple[Array, Array]:
    """The box's finite sides as half-planes ``g . z >= c`` after the barrier's rows."""
    rows, values = [normal], [bound]
    for axis in (0, 1):
        unit = np.zeros(2)
        unit[axis] = 1.0
        if np.isfinite(low[axis]):
            rows.append(unit[None, :])
            values.append(np.array([low[axis]]))
        if np.isfinite(high[axis]):
            rows.append(-unit[None, :])
            values.append(np.array([-high[axis]]))
    return np.concatenate(rows), np.concatenate(values)


def _candidates(target: Array, lines: Array, values: Array) -> Array:
    """``target``, its projection on each line ``g . z = c``, and the crossing of every two lines."""
    points = [target]
    for g, c in zip(lines, values):
        norm2 = float(g @ g)
        if norm2 > 0.0:
            points.append(target + (float(c) - float(g @ target)) / norm2 * g)
    for k, m in itertools.combinations(range(len(values)), 2):
        matrix = np.array([lines[k], lines[m]])
        if abs(np.linalg.det(matrix)) > 1e-12:
            points.append(np.linalg.solve(matrix, np.array([values[k], values[m]])))
    return np.array(points)


def _closest_within(target: Array, normal: Array, bound: Array, low: Array, high: Array) -> tuple[Array, bool]:
    """argmin |z - target|^2 subject to normal @ z >= bound and low <= z <= high, in two dimensions.

    The optimum has at most two active constraints: every candidate (one or
    two held as equalities) is tried, and the feasible one closest to
    `target` kept. Where the barrier rows cannot all be met within the box,
    the point of the box whose worst violation (normalised: m/s at the
    look-ahead point) is least, the closest to `target` among equals: that
    minimax optimum lies where lines of the box, or lines of equal violation
    of two rows, cross. Returns the point and whether every row is met.
    """
    lines, values = _lines(normal, bound, low, high)
    points = _candidates(target, lines, values)
    inside = np.all((points >= low - 1e-9) & (points <= high + 1e-9), axis=1)
    cost = np.sum((points - target) ** 2, axis=1)
    met = inside & np.all(points @ normal.T >= bound - 1e-9, axis=1)
    if met.any():
        return points[np.flatnonzero(met)[np.argmin(cost[met])]], True
    norms = np.hypot(normal[:, 0], normal[:, 1])
    unit, level = normal / norms[:, None], bound / norms
    # lines of equal violation of two rows: (a_k - a_m) . z = b_k - b_m (normalised)
    pairs = list(itertools.combinations(range(len(level)), 2))
    equal = np.array([unit[k] - unit[m] for k, m in pairs]).reshape(-1, 2)
    equal_values = np.array([level[k] - level[m] for k, m in pairs])
    box_lines, box_values = lines[len(bound):], values[len(bound):]
    points = _candidates(np.minimum(np.maximum(target, low), high),
                         np.concatenate([unit, equal, box_lines]), np.concatenate([level, equal_values, box_values]))
    points = np.minimum(np.maximum(points, low), high)  # the box is hard: every candidate is brought into it
    violation = np.round(np.max(level[None, :] - points @ unit.T, axis=1), 9)
    cost = np.sum((points - target) ** 2, axis=1)
    best = np.lexsort((cost, violation))[0]
    return points[best], False


@dataclass
class StallWatch:
    """Notices vehicles that the filter keeps from their places: a deadlock or a loop, said rather than silent.

    A vehicle is *stalled* when, at a decision where the filter changed its
    command, its formation error is above `tolerance` and has not come
    `progress` below its best since `window` seconds. It is *clear* again once
    its error falls `progress` below that best, or below `tolerance`. Each
    :meth:`update` returns the vehicles that became stalled and those that
    became clear, so that a caller emits one event for each change.

    Attributes
    ----------
    n : int
        Vehicles watched.
    window : float
        s of simulated time without progress.
    progress : float
        m: what counts as progress.
    tolerance : float
        m: an error this small is a place reached.
    """

    n: int
    window: float = 10.0
    progress: float = 0.05
    tolerance: float = 0.15

    def __post_init__(self) -> None:
        if not (self.window > 0 and self.progress > 0 and self.tolerance >= 0):
            raise ValueError(f"StallWatch needs window, progress > 0 and tolerance >= 0, got {self.window}, {self.progress}, "
                             f"{self.tolerance}")
        self.best = np.full(self.n, np.inf)
        self.since = np.zeros(self.n)
        self.stalled = np.zeros(self.n, dtype=bool)

    def update(self, t: float, rows: NDArray[np.intp], error: Array, filtered: NDArray[np.bool_]) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
        """Take one decision of the vehicles `rows` at `t` (the others keep their state).

        Parameters
        ----------
        t : float
            s.
        rows : ndarray of int, shape (k,)
            The vehicles deciding.
        error : ndarray, shape (k,)
            Their formation errors ``|(x_e, y_e)|``, m.
        filtered : ndarray of bool, shape (k,)
            Where the filter changed their commands.

        Returns
        -------
        became_stalled, became_clear : ndarray of int
            Vehicles (of `rows`) whose state changed.
        """
        best, since, was = self.best[rows], self.since[rows], self.stalled[rows]
        improved = (error < best - self.progress) | (error <= self.tolerance)
        self.best[rows] = np.where(improved, error, best)
        self.since[rows] = np.where(improved, t, since)
        now = (was | (filtered & (t - since >= self.window))) & ~improved
        self.stalled[rows] = now
        return rows[now & ~was], rows[was & ~now]


# (what, detail) of the filter's events that need no figure
INFEASIBLE_EVENT = ("safety_infeasible", "no command within the limits keeps every neighbour clear: the least violating taken")
CLEARED_EVENT = ("safety_cleared", "closing on its place again")


def stall_detail(watch: StallWatch, best: float) -> str:
    """The text of a ``safety_stalled`` event."""
    return (f"the safety filter has kept it {best:.2f} m or more from its place for {watch.window:g} s "
            "without progress: a deadlock (head-on, hemmed in) or a loop")
