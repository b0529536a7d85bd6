"""Consensus estimators of the reference velocities ``(v_r, omega_r)``.

Each follower keeps its own estimate ``(v_hat_r, omega_hat_r)`` and hears its
leaders' estimates (the reference vehicle publishes the true values).

- First order, as printed in (15): ``d/dt w_i = sum_j a_ij (w_j - w_i)``.
  On a DAG it converges to a constant reference but lags a time-varying one.
- Derivative feedforward: ``d/dt w_i = sum_j a_ij [d/dt w_j - gamma (w_i - w_j)]
  / sum_j a_ij``. Every vehicle also publishes the rate of its estimate, and
  the reference its true derivatives, so the error ``w_i - w_r`` obeys
  ``d/dt e_i = -gamma e_i + (weighted mean of leaders' e_j rates)`` and the lag
  vanishes.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from enum import Enum
from typing import TypeVar, cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

Scalar = TypeVar("Scalar", float, NDArray[np.float64])


class Estimator(str, Enum):
    """Which reference-velocity estimator a follower runs."""

    FIRST_ORDER = "first-order"
    FEEDFORWARD = "feedforward"


def _pair_bins(follower: NDArray[np.intp]) -> NDArray[np.intp]:
    """Bins of the flattened (E, 2) rows of `follower`'s edges: row i's two columns go to 2i and 2i + 1."""
    bins = np.empty(2 * follower.size, dtype=np.intp)
    np.multiply(follower, 2, out=bins[0::2])
    np.add(bins[0::2], 1, out=bins[1::2])
    return bins


def _weighted_sum(values: NDArray[np.float64], follower: NDArray[np.intp], n: int, bins: NDArray[np.intp] | None = None) -> NDArray[np.float64]:
    """Sum edge rows ``values`` (shape (E, 2)) into their followers -> (n, 2).

    One ``bincount`` over both columns (`bins` from :func:`_pair_bins`, if the
    caller has them): each bin adds its edges in the same order as a bincount
    per column would, so the sums are the same to the bit.
    """
    if bins is None:
        bins = _pair_bins(follower)
    return cast(NDArray[np.float64], np.bincount(bins, values.ravel(), minlength=2 * n).reshape(n, 2))  # weighted: floats


def first_order_rate(
    own: ArrayLike, leader: ArrayLike, weight: ArrayLike, follower: ArrayLike
) -> NDArray[np.float64]:
    """Rate of the first-order consensus estimator, as printed in (15).

    Parameters
    ----------
    own : array_like, shape (n, 2)
        Followers' estimates ``(v_hat_r, omega_hat_r)``, m/s, rad/s.
    leader : array_like, shape (E, 2)
        The estimate (or, for the reference, the true value) of each edge's
        leader, m/s, rad/s.
    weight : array_like, shape (E,)
        Edge weights ``a_ij`` > 0, 1/s.
    follower : array_like of int, shape (E,)
        Follower index of each edge.

    Returns
    -------
    ndarray, shape (n, 2)
        ``d/dt (v_hat_r, omega_hat_r)``, m/s^2, rad/s^2.
    """
    own = np.asarray(own, dtype=float)
    leader = np.asarray(leader, dtype=float)
    weight = np.asarray(weight, dtype=float)
    follower = np.asarray(follower, dtype=np.intp)
    return _weighted_sum(first_order_part(weight[:, None], leader, own.take(follower, axis=0)), follower, own.shape[0])


def feedforward_rate(
    own: ArrayLike,
    leader: ArrayLike,
    leader_rate: ArrayLike,
    weight: ArrayLike,
    follower: ArrayLike,
    gamma: float,
) -> NDArray[np.float64]:
    """Rate of the derivative-feedforward consensus estimator.

    Parameters
    ----------
    own : array_like, shape (n, 2)
        Followers' estimates, m/s, rad/s.
    leader : array_like, shape (E, 2)
        Each edge's leader estimate (true value for the reference), m/s, rad/s.
    leader_rate : array_like, shape (E, 2)
        Time derivative the leader published with it, m/s^2, rad/s^2.
    weight : array_like, shape (E,)
        Edge weights ``a_ij`` > 0 (only their ratios matter here).
    follower : array_like of int, shape (E,)
        Follower index of each edge.
    gamma : float
        Correction gain, 1/s, > 0.

    Returns
    -------
    ndarray, shape (n, 2)
        ``d/dt (v_hat_r, omega_hat_r)``, m/s^2, rad/s^2.
    """
    own = np.asarray(own, dtype=float)
    leader = np.asarray(leader, dtype=float)
    leader_rate = np.asarray(leader_rate, dtype=float)
    weight = np.asarray(weight, dtype=float)
    follower = np.asarray(follower, dtype=np.intp)
    fraction = in_degree_fractions(weight, follower, own.shape[0])
    return _feedforward_sum(own, leader, leader_rate, fraction, follower, gamma)


def in_degree_fractions(weight: NDArray[np.float64], follower: NDArray[np.intp], n: int) -> NDArray[np.float64]:
    """Each edge's weight over its follower's weighted in-degree, shape (E,) (the feedforward estimator's ``f_ij``)."""
    # normalise per edge first: one pass of sums instead of a sum and a divide
    in_degree = np.bincount(follower, weight, minlength=n)
    return weight / in_degree.take(follower)


def _feedforward_sum(
    own: NDArray[np.float64], leader: NDArray[np.float64], leader_rate: NDArray[np.float64], fraction: NDArray[np.float64],
    follower: NDArray[np.intp], gamma: float,
) -> NDArray[np.float64]:
    """The feedforward law's weighted mean of ``leader_rate - gamma (w_i - w_j)``, shape (n, 2)."""
    return _weighted_sum(feedforward_part(fraction[:, None], leader_rate, own.take(follower, axis=0), leader, gamma), follower, own.shape[0])


# The estimators' formulas per edge, on floats and arrays alike: the functions above sum them over each
# follower's edges with bincount, fleet.core.one_follower.decide_one (one follower) with a loop.

def first_order_part(weight: Scalar, leader: Scalar, own: Scalar) -> Scalar:
    """One edge's term ``a_ij (w_j - w_i)`` of the first-order rate, float or array."""
    return weight * (leader - own)


def feedforward_part(fraction: Scalar, leader_rate: Scalar, own: Scalar, leader: Scalar, gamma: float) -> Scalar:
    """One edge's term ``f_ij [d/dt w_j - gamma (w_i - w_j)]`` of the feedforward rate (``f_ij``: its
    weight over the follower's weighted in-degree), float or array."""
    return fraction * (leader_rate - gamma * (own - leader))


@dataclass(frozen=True)
class ChainPlan:
    """What a fixed DAG of chained edges makes constant: built once by a caller that decides the same
    followers every tick (the simulator), for :func:`chained_feedforward_rate` and the decision pipeline.

    E edges, C of them chained, n followers. Build with :func:`chain_plan`.

    Attributes
    ----------
    chained : ndarray of bool, shape (E,)
        Edges whose leader is one of the followers.
    leader_row : ndarray of int, shape (E,)
        That leader's row; 0 on the other edges (for gathers masked by `chained`).
    any_chained : bool
    fraction : ndarray, shape (E,)
        Each edge's weight over its follower's weighted in-degree.
    rows, chained_follower : ndarray of int, shape (C,)
        Leader and follower rows of the chained edges.
    chained_fraction : ndarray, shape (C, 1)
    bins : ndarray of int, shape (2C,)
        :func:`_pair_bins` of `chained_follower`.
    path_row, path_col : ndarray of int, shape (K,)
        The closed form of the sweeps: ``rate_i = sum_k path_coef[k] base[path_col[k]]`` over the
        k with ``path_row[k] = i``, from ``(I - F)^-1 = I + F + F^2 + ...`` (``F`` the chained
        fractions, nilpotent on a DAG); K is the number of (follower, ancestor-or-self) pairs.
        Empty (K = 0: the sweeps are used) where that would be more work than the sweeps.
    path_coef : ndarray, shape (K, 1)
    path_bins : ndarray of int, shape (2K,)
    unchained : ndarray of int, shape (E - C,)
        The other edges, ascending (where the pipeline keeps the samples' own values).
    """

    chained: NDArray[np.bool_]
    leader_row: NDArray[np.intp]
    any_chained: bool
    fraction: NDArray[np.float64]
    rows: NDArray[np.intp]
    chained_follower: NDArray[np.intp]
    chained_fraction: NDArray[np.float64]
    bins: NDArray[np.intp]
    path_row: NDArray[np.intp]
    path_col: NDArray[np.intp]
    path_coef: NDArray[np.float64]
    path_bins: NDArray[np.intp]
    unchained: NDArray[np.intp]


def chain_plan(weight: ArrayLike, follower: ArrayLike, chained_leader: ArrayLike, n: int, max_terms: int = 1 << 21) -> ChainPlan:
    """The :class:`ChainPlan` of edges (`weight`, `follower`, `chained_leader`: shape (E,) each; -1:
    a leader outside the followers) into `n` followers.

    The closed form is kept only while it has at most `max_terms` terms (2^21: 50 MB of arrays and
    a second to build) and is no more work than the sweeps; otherwise ``path_row`` is empty.

    Raises
    ------
    ValueError
        Rows out of range, or chained edges that form a cycle.
    """
    weight = np.asarray(weight, dtype=float)
    follower = np.asarray(follower, dtype=np.intp)
    chained_leader = np.asarray(chained_leader, dtype=np.intp)
    if not (follower.shape == chained_leader.shape == weight.shape) or follower.ndim != 1:
        raise ValueError("weight, follower and chained_leader must have the same shape (E,)")
    if ((follower < 0) | (follower >= n)).any() or (chained_leader >= n).any():
        raise ValueError(f"follower and chained leader rows must be in [0, {n})")
    sweeps = _sweep_plan(weight, follower, chained_leader, n)
    rows, chained_follower, chained_fraction = sweeps.rows, sweeps.chained_follower, sweeps.chained_fraction[:, 0]
    order, level = _topological(n, rows.tolist(), chained_follower.tolist())
    # (I - F)^-1 row by row in topological order: a follower's row is itself plus its leaders' rows, weighted;
    # kept only while it is no more work than the sweeps (a deep chain's rows hold every ancestor)
    leaders_of: list[list[tuple[int, float]]] = [[] for _ in range(n)]
    for lead, own, share in zip(rows.tolist(), chained_follower.tolist(), chained_fraction.tolist()):
        leaders_of[own].append((lead, share))
    budget = min(max_terms, n + max(level, default=0) * (rows.size + _CALL_ENTRIES))
    path: list[dict[int, float]] = [{} for _ in range(n)]
    terms = 0
    for i in order:
        mine: dict[int, float] = {i: 1.0}
        for lead, share in leaders_of[i]:
            for ancestor, coef in path[lead].items():
                mine[ancestor] = mine.get(ancestor, 0.0) + share * coef
        path[i] = mine
        terms += len(mine)
        if terms > budget:
            path = [{}] * n  # the sweeps then (the closed form is what `path_row` holds: nothing)
            break
    path_row = np.array([i for i in range(n) for _ in path[i]], dtype=np.intp)
    path_col = np.array([j for i in range(n) for j in path[i]], dtype=np.intp)
    path_coef = np.array([c for i in range(n) for c in path[i].values()], dtype=float)
    return replace(sweeps, path_row=path_row, path_col=path_col, path_coef=path_coef[:, None], path_bins=_pair_bins(path_row))


def _sweep_plan(weight: NDArray[np.float64], follower: NDArray[np.intp], chained_leader: NDArray[np.intp], n: int) -> ChainPlan:
    """The plan's constants without the closed form (empty paths): what the sweeps use."""
    fraction = in_degree_fractions(weight, follower, n)
    chained = chained_leader >= 0
    chained_follower = follower[chained]
    empty = np.zeros(0, dtype=np.intp)
    return ChainPlan(chained, np.where(chained, chained_leader, 0), bool(chained.any()), fraction, chained_leader[chained],
                     chained_follower, fraction[chained][:, None], _pair_bins(chained_follower), empty, empty,
                     np.zeros((0, 1)), empty, np.flatnonzero(~chained))


# a numpy call's overhead in array entries (a few microseconds against a few nanoseconds an entry):
# what the closed form saves per sweep it replaces, beside the entries themselves
_CALL_ENTRIES = 1000


def _topological(n: int, leaders: list[int], followers: list[int]) -> tuple[list[int], list[int]]:
    """Rows in an order where every chained leader comes before its followers, and each row's
    level (0: no chained leader); raises ValueError on a cycle."""
    waiting = [0] * n
    followers_of: list[list[int]] = [[] for _ in range(n)]
    for lead, own in zip(leaders, followers):
        followers_of[lead].append(own)
        waiting[own] += 1
    level = [0] * n
    ready = [i for i in range(n) if waiting[i] == 0]
    order: list[int] = []
    while ready:
        i = ready.pop()
        order.append(i)
        for own in followers_of[i]:
            level[own] = max(level[own], level[i] + 1)
            waiting[own] -= 1
            if waiting[own] == 0:
                ready.append(own)
    if len(order) != n:
        raise ValueError("the chained edges form a cycle: the followers are not a DAG")
    return order, level


def chained_feedforward_rate(
    own: NDArray[np.float64],
    leader: NDArray[np.float64],
    leader_rate: NDArray[np.float64],
    weight: NDArray[np.float64],
    follower: NDArray[np.intp],
    gamma: float,
    chained_leader: NDArray[np.intp],
    depth: int,
    idle: NDArray[np.bool_] | None = None,
    plan: ChainPlan | None = None,
) -> NDArray[np.float64]:
    """:func:`feedforward_rate` of followers some of whose leaders are among them.

    For an edge with ``chained_leader[e] >= 0`` the leader is that follower
    row, and its rate is the one being computed here (`leader_rate` of those
    edges is ignored): the rates of a DAG of `depth` levels, exact after
    ``depth - 1`` sweeps of the chained part only. `idle` followers (shape
    (n,)) have rate zero, and pass zero on.

    `plan`, :func:`chain_plan` of these edges, saves rebuilding their constants; with no follower
    idle it also replaces the sweeps by their closed form (one gather and one sum; equal to
    rounding).

    Shapes and units as for :func:`feedforward_rate`; `chained_leader` has shape (E,).
    """
    n = own.shape[0]
    any_idle = idle is not None and bool(idle.any())
    if plan is None:
        plan = _sweep_plan(weight, follower, chained_leader, n)
    # the rates the samples bring: those of leaders outside the call (zero on chained edges, resolved below)
    sampled_rate = np.zeros(leader_rate.shape)
    sampled_rate[plan.unchained] = leader_rate.take(plan.unchained, axis=0)
    base = _feedforward_sum(own, leader, sampled_rate, plan.fraction, follower, gamma)
    if not any_idle and plan.path_row.size:
        return _weighted_sum(plan.path_coef * base.take(plan.path_col, axis=0), plan.path_row, n, plan.path_bins)
    if any_idle:
        base[idle] = 0.0
    rate = base
    for _sweep in range(depth - 1):
        rate = base + _weighted_sum(plan.chained_fraction * rate.take(plan.rows, axis=0), plan.chained_follower, n, plan.bins)
        if any_idle:
            rate[idle] = 0.0
    return rate
