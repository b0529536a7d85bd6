"""Collision avoidance: a reciprocal control barrier function on look-ahead points.

A unicycle cannot move sideways, but its look-ahead point ``q = p + l e(theta)``
(``l`` ahead of it) moves with any velocity ``u = M(theta) (v, omega)``,
``M = [[cos, -l sin], [sin, l cos]]``. For every pair within sensing range,
``h_ij = |q_i - q_j|^2 - (R + 2 l)^2 >= 0`` keeps the vehicles themselves at
least ``R`` apart (``|p_i - p_j| >= |q_i - q_j| - 2 l``). Each vehicle makes
the pair's barrier condition ``dh/dt >= -alpha h`` hold on its own, taking its
neighbour's motion as it is:

    (q_i - q_j) . u_i >= (q_i - q_j) . u_j - alpha h_ij / 2

so when both act each does at least its part, with no message between them:
each needs the relative position, heading and velocities of its neighbours,
as a range sensor with a tracker gives them. (Splitting the condition in
halves with the neighbours taken as standing would need no velocities, but
holds back every vehicle driving behind another, as formations do.) Of the commands meeting every such
condition, the filter takes the one closest to the formation's command in
``|u - u_nom|^2 = dv^2 + l^2 domega^2`` (a QP in two variables, solved exactly
by its active sets), after turning right the part of the nominal velocity
that runs into a neighbour (the "keep right" rule that breaks the side-by-side
deadlock of vehicles swapping sides).

Conflicts: where the formation's own spacing is below ``R + 2 l`` the filter
keeps the fleet off its formation (``fleet check`` warns); vehicles meeting
exactly head-on can still stall (a deadlock, the known limit of CBF
filters), as can a vehicle hemmed in on every side; where the conditions cannot all be met
(already closer than allowed, hemmed in), the least violating candidate is
taken.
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
    """

    owner: NDArray[np.intp]
    offset: Array
    heading: Array
    speed: Array

    @classmethod
    def none(cls) -> Neighbours:
        return cls(np.zeros(0, dtype=np.intp), np.zeros((0, 2)), np.zeros(0), np.zeros((0, 2)))

    def of(self, owners: NDArray[np.intp]) -> Neighbours:
        """The rows of `owners` (sorted vehicle indices), renumbered ``0..len(owners)-1``."""
        keep = np.isin(self.owner, owners)
        return Neighbours(np.searchsorted(owners, self.owner[keep]).astype(np.intp), self.offset[keep], self.heading[keep],
                          self.speed[keep])


def sense(pose: ArrayLike, speed: ArrayLike, sensing_range: float) -> Neighbours:
    """Every pair of vehicles within `sensing_range` of each other, both ways.

    Parameters
    ----------
    pose : array_like, shape (N, 3)
        Postures, m, m, rad.
    speed : array_like, shape (N, 2)
        ``(v, omega)`` each moves with, m/s, rad/s.
    sensing_range : float
        m.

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
    return Neighbours(owner.astype(np.intp), delta[owner, other], pose[other, 2], np.asarray(speed, dtype=float)[other])


def safety_filter(pose: ArrayLike, command: ArrayLike, neighbours: Neighbours, params: SafetyParams) -> tuple[Array, NDArray[np.bool_]]:
    """The commands closest to `command` that meet every pair's barrier condition.

    Parameters
    ----------
    pose : array_like, shape (n, 3)
        The followers' postures, m, m, rad.
    command : array_like, shape (n, 2)
        Their formation commands ``(v, omega)``, m/s, rad/s.
    neighbours : Neighbours
        What each senses around it.
    params : SafetyParams

    Returns
    -------
    command : ndarray, shape (n, 2)
        Filtered ``(v, omega)``.
    changed : ndarray of bool, shape (n,)
        Where the filter changed the command.
    """
    pose = np.asarray(pose, dtype=float)
    command = np.array(command, dtype=float)
    n = pose.shape[0]
    changed = np.zeros(n, dtype=bool)
    if neighbours.owner.size == 0:
        return command, changed
    ell = params.lookahead
    cos_t, sin_t = np.cos(pose[:, 2]), np.sin(pose[:, 2])
    owner = neighbours.owner
    # q_i - q_j = -(p_j - p_i) + l (e_i - e_j)
    other_cos, other_sin = np.cos(neighbours.heading), np.sin(neighbours.heading)
    rel = -neighbours.offset + ell * np.stack([cos_t[owner] - other_cos, sin_t[owner] - other_sin], axis=1)
    barrier = np.sum(rel * rel, axis=1) - params.barrier_distance ** 2
    v_j, omega_j = neighbours.speed[:, 0], neighbours.speed[:, 1]
    other_u = np.stack([other_cos * v_j - ell * other_sin * omega_j, other_sin * v_j + ell * other_cos * omega_j], axis=1)
    bound = np.sum(rel * other_u, axis=1) - params.gain * barrier / 2.0
    nominal = np.stack([cos_t * command[:, 0] - ell * sin_t * command[:, 1], sin_t * command[:, 0] + ell * cos_t * command[:, 1]], axis=1)
    slack = np.sum(rel * nominal[owner], axis=1) - bound
    for i in np.unique(owner[slack < 0.0]).tolist():
        mine = owner == i
        u = _closest_feasible(_keep_right(nominal[i], rel[mine], slack[mine]), rel[mine], bound[mine])
        command[i, 0] = cos_t[i] * u[0] + sin_t[i] * u[1]
        command[i, 1] = (-sin_t[i] * u[0] + cos_t[i] * u[1]) / ell
        changed[i] = True
    return command, changed


def _keep_right(nominal: Array, normal: Array, slack: Array) -> Array:
    """The nominal velocity with, for each neighbour it runs into, the blocked part turned right.

    Without it two vehicles wanting each other's side meet and stall side by
    side (each one's projection keeps only the motion both already share);
    turned right, the one passes ahead and the other behind, as drivers keep
    right. ``blocked`` is the speed toward the neighbour, turned by -90 deg.
    """
    out = nominal.copy()
    for a, gap in zip(normal, slack):
        norm = float(np.hypot(a[0], a[1]))
        if gap >= 0.0 or norm == 0.0:
            continue
        toward = -a / norm
        blocked = max(0.0, float(toward @ nominal))
        out += blocked * np.array([toward[1], -toward[0]])
    return out


def _closest_feasible(nominal: Array, normal: Array, bound: Array) -> Array:
    """argmin |u - nominal|^2 subject to normal @ u >= bound, in two dimensions.

    The optimum has at most two active constraints: every candidate (one or two
    constraints held as equalities) is tried, and the feasible one closest to
    `nominal` kept; if none is feasible, the least violating.
    """
    candidates = []
    for k in range(len(bound)):
        a = normal[k]
        norm2 = float(a @ a)
        if norm2 > 0.0:
            candidates.append(nominal + max(0.0, bound[k] - float(a @ nominal)) / norm2 * a)
    for k, m in itertools.combinations(range(len(bound)), 2):
        matrix = np.array([normal[k], normal[m]])
        if abs(np.linalg.det(matrix)) > 1e-12:
            candidates.append(np.linalg.solve(matrix, np.array([bound[k], bound[m]])))
    if not candidates:
        return nominal
    stacked = np.array(candidates)
    violation = np.maximum(bound[None, :] - stacked @ normal.T, 0.0).max(axis=1)
    cost = np.sum((stacked - nominal) ** 2, axis=1)
    feasible = violation <= 1e-9
    if feasible.any():
        return stacked[np.flatnonzero(feasible)[np.argmin(cost[feasible])]]
    return stacked[np.argmin(violation)]
