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

from enum import Enum

import numpy as np
from numpy.typing import ArrayLike, NDArray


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
    return np.bincount(bins, values.ravel(), minlength=2 * n).reshape(n, 2)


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
    return _weighted_sum(weight[:, None] * (leader - own.take(follower, axis=0)), follower, own.shape[0])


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
    fraction = _fractions(weight, follower, own.shape[0])
    return _feedforward_sum(own, leader, leader_rate, fraction, follower, gamma)


def _fractions(weight: NDArray[np.float64], follower: NDArray[np.intp], n: int) -> NDArray[np.float64]:
    """Each edge's weight over its follower's weighted in-degree, shape (E,)."""
    # normalise per edge first: one pass of sums instead of a sum and a divide
    in_degree = np.bincount(follower, weight, minlength=n)
    return weight / in_degree.take(follower)


def _feedforward_sum(
    own: NDArray[np.float64], leader: NDArray[np.float64], leader_rate: NDArray[np.float64], fraction: NDArray[np.float64],
    follower: NDArray[np.intp], gamma: float,
) -> NDArray[np.float64]:
    """The feedforward law's weighted mean of ``leader_rate - gamma (w_i - w_j)``, shape (n, 2)."""
    return _weighted_sum(fraction[:, None] * (leader_rate - gamma * (own.take(follower, axis=0) - leader)), follower, own.shape[0])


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
) -> NDArray[np.float64]:
    """:func:`feedforward_rate` of followers some of whose leaders are among them.

    For an edge with ``chained_leader[e] >= 0`` the leader is that follower
    row, and its rate is the one being computed here (`leader_rate` of those
    edges is ignored): the rates of a DAG of `depth` levels, exact after
    ``depth - 1`` sweeps of the chained part only. `idle` followers (shape
    (n,)) have rate zero, and pass zero on.

    Shapes and units as for :func:`feedforward_rate`; `chained_leader` has shape (E,).
    """
    n = own.shape[0]
    fraction = _fractions(weight, follower, n)
    chained = chained_leader >= 0
    base = _feedforward_sum(own, leader, np.where(chained[:, None], 0.0, leader_rate), fraction, follower, gamma)
    any_idle = idle is not None and bool(idle.any())
    if any_idle:
        base[idle] = 0.0
    rows, chained_fraction, chained_follower = chained_leader[chained], fraction[chained][:, None], follower[chained]
    bins = _pair_bins(chained_follower)
    rate = base
    for _sweep in range(depth - 1):
        rate = base + _weighted_sum(chained_fraction * rate.take(rows, axis=0), chained_follower, n, bins)
        if any_idle:
            rate[idle] = 0.0
    return rate
