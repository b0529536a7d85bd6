"""Setpoints of followers from their leaders, eq. (10)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray


def setpoints(
    leader_pose: ArrayLike,
    offset: ArrayLike,
    share: ArrayLike,
    follower: ArrayLike,
    n_followers: int,
) -> NDArray[np.float64]:
    """Share-weighted setpoints ``x_i^r = sum_k S_ki (x_k - d_ki)``.

    Positions are share-weighted sums; the heading is the share-weighted
    circular mean of the leaders' headings (atan2 of weighted sin and cos),
    so leaders at +179 deg and -179 deg give 180 deg, not 0.

    Parameters
    ----------
    leader_pose : array_like, shape (E, 3)
        Posture of the leader of each edge, m, m, rad.
    offset : array_like, shape (E, 2)
        Formation specification ``d_ki`` of each edge (leader minus follower,
        world frame), m.
    share : array_like, shape (E, 3)
        Share of each edge in the follower's x, y and heading setpoints;
        for each follower each column sums to 1 over its edges.
    follower : array_like of int, shape (E,)
        Index in ``[0, n_followers)`` of the follower of each edge.
    n_followers : int
        Number of followers.

    Returns
    -------
    ndarray, shape (n_followers, 3)
        Setpoints ``(x^r, y^r, theta^r)``, m, m, rad.
    """
    leader_pose = np.asarray(leader_pose, dtype=float)
    offset = np.asarray(offset, dtype=float)
    share = np.asarray(share, dtype=float)
    follower = np.asarray(follower, dtype=np.intp)
    out = np.empty((n_followers, 3))
    out[:, 0] = np.bincount(
        follower, share[:, 0] * (leader_pose[:, 0] - offset[:, 0]), minlength=n_followers
    )
    out[:, 1] = np.bincount(
        follower, share[:, 1] * (leader_pose[:, 1] - offset[:, 1]), minlength=n_followers
    )
    sin_sum = np.bincount(follower, share[:, 2] * np.sin(leader_pose[:, 2]), minlength=n_followers)
    cos_sum = np.bincount(follower, share[:, 2] * np.cos(leader_pose[:, 2]), minlength=n_followers)
    out[:, 2] = np.arctan2(sin_sum, cos_sum)
    return out


def formation_offsets(
    offset: ArrayLike,
    share: ArrayLike,
    leader: ArrayLike,
    follower: ArrayLike,
    order: ArrayLike,
    n_followers: int,
) -> NDArray[np.float64]:
    """Where the formation puts each vehicle relative to the reference.

    Solves (10) with every vehicle at its setpoint and the reference at the
    origin: ``o_i = sum_k S_ki (o_k - d_ki)``, ``o_ref = 0``.

    Parameters
    ----------
    offset : array_like, shape (E, 2)
        Edge specifications ``d``, m.
    share : array_like, shape (E, 3)
        Edge shares (only the x and y columns are used).
    leader : array_like of int, shape (E,)
        Leader vertex of each edge; ``n_followers`` is the reference.
    follower : array_like of int, shape (E,)
        Follower of each edge.
    order : array_like of int, shape (N,)
        Followers in an order where leaders come first (e.g. by depth).
    n_followers : int
        Number of vehicles ``N``.

    Returns
    -------
    ndarray, shape (N, 2)
        Ideal position of each vehicle minus the reference position, m.
    """
    offset = np.asarray(offset, dtype=float)
    share = np.asarray(share, dtype=float)
    leader = np.asarray(leader, dtype=np.intp)
    follower = np.asarray(follower, dtype=np.intp)
    ideal = np.zeros((n_followers + 1, 2))
    # each follower's edges as one slice of the edges sorted by follower: one pass, O(E) in all
    by_follower = np.argsort(follower, kind="stable")
    bounds = np.searchsorted(follower[by_follower], np.arange(n_followers + 1))
    for i in np.asarray(order, dtype=np.intp).tolist():
        mine = by_follower[bounds[i]:bounds[i + 1]]
        ideal[i] = np.sum(share[mine, :2] * (ideal[leader[mine]] - offset[mine]), axis=0)
    return ideal[:n_followers]


def tracking_errors(
    pose: ArrayLike,
    leader_pose: ArrayLike,
    offset: ArrayLike,
    share: ArrayLike,
    follower: ArrayLike,
    pose_trig: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None,
    leader_trig: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None,
) -> NDArray[np.float64]:
    """Error coordinates of followers relative to their setpoints, fused.

    Equal to ``error_coordinates(pose, setpoints(...))`` but with fewer
    transcendental calls (the hot path of the simulator): the heading error is
    ``atan2`` of the rotated share-weighted heading vector, which also wraps
    it, and callers may pass the cosines and sines they already have.

    Parameters
    ----------
    pose : array_like, shape (n, 3)
        Follower postures, m, m, rad.
    leader_pose : array_like, shape (E, 3)
        Leader posture of each edge.
    offset, share, follower
        As in :func:`setpoints`.
    pose_trig : tuple of ndarray, shape (n,) each, optional
        ``(cos, sin)`` of the followers' headings.
    leader_trig : tuple of ndarray, shape (E,) each, optional
        ``(cos, sin)`` of the leaders' headings.

    Returns
    -------
    ndarray, shape (n, 3)
        ``(x_e, y_e, theta_e)``, m, m, rad in (-pi, pi].
    """
    pose = np.asarray(pose, dtype=float)
    leader_pose = np.asarray(leader_pose, dtype=float)
    offset = np.asarray(offset, dtype=float)
    share = np.asarray(share, dtype=float)
    follower = np.asarray(follower, dtype=np.intp)
    n = pose.shape[0]
    cos_t, sin_t = pose_trig if pose_trig is not None else (np.cos(pose[:, 2]), np.sin(pose[:, 2]))
    lead_cos, lead_sin = leader_trig if leader_trig is not None else (np.cos(leader_pose[:, 2]), np.sin(leader_pose[:, 2]))
    dx = np.bincount(follower, share[:, 0] * (leader_pose[:, 0] - offset[:, 0]), minlength=n) - pose[:, 0]
    dy = np.bincount(follower, share[:, 1] * (leader_pose[:, 1] - offset[:, 1]), minlength=n) - pose[:, 1]
    heading_cos = np.bincount(follower, share[:, 2] * lead_cos, minlength=n)
    heading_sin = np.bincount(follower, share[:, 2] * lead_sin, minlength=n)
    out = np.empty((n, 3))
    out[:, 0] = cos_t * dx + sin_t * dy
    out[:, 1] = cos_t * dy - sin_t * dx
    theta_e = out[:, 2]
    np.arctan2(heading_sin * cos_t - heading_cos * sin_t, heading_cos * cos_t + heading_sin * sin_t, out=theta_e)
    theta_e[theta_e == -np.pi] = np.pi  # atan2 can return -pi; keep (-pi, pi]
    return out
