"""Setpoints of followers from their leaders, eq. (10)."""

from __future__ import annotations

from typing import TypeVar, cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

Scalar = TypeVar("Scalar", float, NDArray[np.float64])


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
    part_x, part_y, part_cos, part_sin = setpoint_parts(leader_pose[:, 0], leader_pose[:, 1], lead_cos, lead_sin, offset[:, 0], offset[:, 1],
                                                        share[:, 0], share[:, 1], share[:, 2])
    dx = np.bincount(follower, part_x, minlength=n) - pose[:, 0]
    dy = np.bincount(follower, part_y, minlength=n) - pose[:, 1]
    heading_cos = np.bincount(follower, part_cos, minlength=n)
    heading_sin = np.bincount(follower, part_sin, minlength=n)
    out = np.empty((n, 3))
    out[:, 0], out[:, 1], sine, cosine = error_parts(dx, dy, heading_cos, heading_sin, cos_t, sin_t)
    theta_e = out[:, 2]
    np.arctan2(sine, cosine, out=theta_e)
    theta_e[theta_e == -np.pi] = np.pi  # atan2 can return -pi; keep (-pi, pi]
    return out


# The two formulas of the fused errors, on floats and arrays alike: tracking_errors sums the first over
# each follower's edges with bincount, fleet.core.one_follower.decide_one (one follower) with a loop.

def setpoint_parts(
    leader_x: Scalar, leader_y: Scalar, leader_cos: Scalar, leader_sin: Scalar,
    offset_x: Scalar, offset_y: Scalar, share_x: Scalar, share_y: Scalar, share_theta: Scalar,
) -> tuple[Scalar, Scalar, Scalar, Scalar]:
    """One edge's share of its follower's setpoint: ``(x, y, cos, sin)`` parts, float or shape (E,) each.

    Summed over the follower's edges they give the setpoint's position (m) and
    the share-weighted heading vector (its angle is the setpoint's heading).
    """
    return share_x * (leader_x - offset_x), share_y * (leader_y - offset_y), share_theta * leader_cos, share_theta * leader_sin


def error_parts(
    dx: Scalar, dy: Scalar, heading_cos: Scalar, heading_sin: Scalar, cos_t: Scalar, sin_t: Scalar,
) -> tuple[Scalar, Scalar, Scalar, Scalar]:
    """``(x_e, y_e, sine, cosine)`` of a follower at heading ``(cos_t, sin_t)``, float or shape (n,) each.

    `dx`, `dy`: its setpoint's position minus its own, m; `heading_cos`,
    `heading_sin`: its setpoint's heading vector. ``theta_e = atan2(sine,
    cosine)``, taken in (-pi, pi] (atan2's -pi is pi).
    """
    return cos_t * dx + sin_t * dy, cos_t * dy - sin_t * dx, heading_sin * cos_t - heading_cos * sin_t, heading_cos * cos_t + heading_sin * sin_t


def moving_setpoints(
    leader_pose: ArrayLike,
    leader_speed: ArrayLike,
    leader_accel: ArrayLike,
    offset: ArrayLike,
    share: ArrayLike,
    body: ArrayLike,
    follower: ArrayLike,
    n_followers: int,
    min_speed: float = 1e-3,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Setpoints that move with their leaders, and how they move (body-frame formations).

    Each edge places the follower at ``p_k - R(theta_k)^b d`` (``b = 1``: the
    offset in the leader's body frame, x ahead and y left, so it turns with
    the leader; ``b = 0``: the world frame, as in (10)); the position setpoint
    is the share-weighted sum. It moves with
    ``U = sum S (v_k e(theta_k) - b omega_k J R d)`` and accelerates with
    ``A = dU/dt`` (``J`` the rotation by +90 deg, ``e`` the unit heading), so
    it is a unicycle's path only if it heads along ``U``: the heading setpoint
    is the direction of ``U`` (turned by pi when ``U`` points against the
    leaders' mean heading: reversing), its speed ``|U|`` and its turn rate
    ``(U x A) / |U|^2``. On a turn the outer vehicles thus go faster, and a
    vehicle behind its leader heads along the chord it must drive.

    Below `min_speed` the direction of ``U`` means nothing: the heading is the
    leaders' share-weighted circular mean (as in (10)) and the turn rate their
    share-weighted mean. With world-frame edges and one leader this is the
    leader's own heading and velocities: (10) with the leader's motion.

    Parameters
    ----------
    leader_pose : array_like, shape (E, 3)
        Posture of each edge's leader, m, m, rad.
    leader_speed : array_like, shape (E, 2)
        Its ``(v, omega)``, m/s, rad/s.
    leader_accel : array_like, shape (E, 2)
        Their rates ``(dv/dt, domega/dt)``, m/s^2, rad/s^2.
    offset : array_like, shape (E, 2)
        ``d`` of each edge (leader minus follower), m, in the frame `body` says.
    share : array_like, shape (E, 3)
        Shares in x, y and heading, as in :func:`setpoints`.
    body : array_like of bool, shape (E,)
        Whether each edge's offset is in the leader's body frame.
    follower : array_like of int, shape (E,)
        Follower of each edge, in ``[0, n_followers)``.
    n_followers : int
    min_speed : float
        Speed (m/s) below which the heading falls back to the leaders'.

    Returns
    -------
    setpoint : ndarray, shape (n_followers, 3)
        ``(x^r, y^r, theta^r)``, m, m, rad.
    motion : ndarray, shape (n_followers, 2)
        The setpoint's own ``(v^r, omega^r)``, m/s, rad/s: the feedforward of
        a tracking law.
    """
    leader_pose = np.asarray(leader_pose, dtype=float)
    v, omega = np.asarray(leader_speed, dtype=float).T
    v_dot, omega_dot = np.asarray(leader_accel, dtype=float).T
    offset = np.asarray(offset, dtype=float)
    share = np.asarray(share, dtype=float)
    b = np.asarray(body, dtype=bool).astype(float)
    follower = np.asarray(follower, dtype=np.intp)
    n = n_followers
    cos_k, sin_k = np.cos(leader_pose[:, 2]), np.sin(leader_pose[:, 2])
    # the offset in the world frame: rotated by the leader's heading on body edges
    rot_x = np.where(b > 0, cos_k * offset[:, 0] - sin_k * offset[:, 1], offset[:, 0])
    rot_y = np.where(b > 0, sin_k * offset[:, 0] + cos_k * offset[:, 1], offset[:, 1])
    # d/dt R d = omega J R d: the rotating offset's velocity and acceleration
    u_x = v * cos_k + b * omega * rot_y
    u_y = v * sin_k - b * omega * rot_x
    a_x = v_dot * cos_k - v * omega * sin_k + b * (omega_dot * rot_y + omega * omega * rot_x)
    a_y = v_dot * sin_k + v * omega * cos_k + b * (omega * omega * rot_y - omega_dot * rot_x)

    def total(values: NDArray[np.float64], column: int) -> NDArray[np.float64]:
        return cast(NDArray[np.float64], np.bincount(follower, share[:, column] * values, minlength=n))  # weighted: floats

    setpoint = np.empty((n, 3))
    setpoint[:, 0] = total(leader_pose[:, 0] - rot_x, 0)
    setpoint[:, 1] = total(leader_pose[:, 1] - rot_y, 1)
    velocity_x, velocity_y = total(u_x, 0), total(u_y, 1)
    accel_x, accel_y = total(a_x, 0), total(a_y, 1)
    mean_heading = np.arctan2(total(sin_k, 2), total(cos_k, 2))
    mean_omega = total(omega, 2)
    speed = np.hypot(velocity_x, velocity_y)
    along = velocity_x * np.cos(mean_heading) + velocity_y * np.sin(mean_heading)
    sign = np.where(along < 0.0, -1.0, 1.0)
    moving = speed >= min_speed
    safe = np.where(moving, speed, 1.0)
    setpoint[:, 2] = np.where(moving, np.arctan2(sign * velocity_y, sign * velocity_x), mean_heading)
    motion = np.empty((n, 2))
    motion[:, 0] = np.where(moving, sign * speed, along)
    motion[:, 1] = np.where(moving, (velocity_x * accel_y - velocity_y * accel_x) / (safe * safe), mean_omega)
    return setpoint, motion


def steady_formation(
    reference_pose: ArrayLike,
    reference_speed: ArrayLike,
    offset: ArrayLike,
    share: ArrayLike,
    body: ArrayLike,
    leader: ArrayLike,
    follower: ArrayLike,
    levels: list[NDArray[np.intp]],
    n_followers: int,
    with_motion: bool = False,
) -> NDArray[np.float64] | tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Where a moving formation puts every vehicle, at K instants of the reference.

    The formation with every vehicle at its :func:`moving_setpoints` setpoint
    and moving with it, composed from the reference down the graph's levels,
    with the velocities' rates taken as zero: the shape a fleet settles into
    while ``v_r`` and ``omega_r`` are constant (lines, circles), and the
    instantaneous such shape where they change.

    Parameters
    ----------
    reference_pose : array_like, shape (K, 3)
        The reference's postures, m, m, rad.
    reference_speed : array_like, shape (K, 2)
        Its ``(v_r, omega_r)``, m/s, rad/s.
    offset, share, body, leader, follower
        The graph's edges (``leader == n_followers``: the reference).
    levels : list of ndarray of int
        The vehicles by depth, leaders' levels first.
    n_followers : int
    with_motion : bool
        Also return how each place moves.

    Returns
    -------
    ndarray, shape (K, n_followers, 3)
        Ideal postures, m, m, rad.
    motion : ndarray, shape (K, n_followers, 2)
        With `with_motion`: each place's ``(v^r, omega^r)``, m/s, rad/s.
    """
    reference_pose = np.asarray(reference_pose, dtype=float)
    reference_speed = np.asarray(reference_speed, dtype=float)
    offset = np.asarray(offset, dtype=float)
    share = np.asarray(share, dtype=float)
    body = np.asarray(body, dtype=bool)
    leader = np.asarray(leader, dtype=np.intp)
    follower = np.asarray(follower, dtype=np.intp)
    k = reference_pose.shape[0]
    pose = np.zeros((k, n_followers + 1, 3))
    speed = np.zeros((k, n_followers + 1, 2))
    pose[:, n_followers] = reference_pose
    speed[:, n_followers] = reference_speed
    for level in levels:
        edge_ids = np.flatnonzero(np.isin(follower, level))
        local = np.searchsorted(level, follower[edge_ids])
        count = len(level)
        # all K instants at once: instant j's edges are numbered j * E_level + e
        lead = leader[edge_ids]
        instants = np.repeat(np.arange(k), len(edge_ids))
        setpoint, motion = moving_setpoints(
            pose[:, lead].reshape(-1, 3), speed[:, lead].reshape(-1, 2), np.zeros((k * len(edge_ids), 2)),
            np.tile(offset[edge_ids], (k, 1)), np.tile(share[edge_ids], (k, 1)), np.tile(body[edge_ids], k),
            instants * count + np.tile(local, k), k * count,
        )
        pose[:, level] = setpoint.reshape(k, count, 3)
        speed[:, level] = motion.reshape(k, count, 2)
    if with_motion:
        return pose[:, :n_followers], speed[:, :n_followers]
    return pose[:, :n_followers]
