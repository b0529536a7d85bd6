"""Formation tracking control laws: basic FTC (13) and consensus FTC (15), and Kanayama's.

The paper prints dots over ``v`` and ``omega`` in (13) and (15); that is a
typo: the right-hand sides are the inputs themselves, as in (7).

The paper's laws need ``omega_r`` persistently exciting, condition (8), for
the cross-track error ``y_e`` to converge: on a straight line (``omega_r =
0``) it never does, on a slow arc it decays at about ``omega_r^2 / c2``.
Kanayama et al. (1990), "A stable tracking control method for an autonomous
mobile robot", steer on ``y_e`` through ``v_r``:

    v = v_r cos(theta_e) + c2 x_e,    omega = omega_r + v_r (c3 y_e + c1 sin(theta_e))

and need only ``v_r`` bounded away from zero (forward); its consensus form
uses the estimates and the same coupling terms as (15) (see
:mod:`fleet.core.certificate` for both forms' conditions).
"""

from __future__ import annotations

from enum import Enum
from typing import TypeVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

Scalar = TypeVar("Scalar", float, NDArray[np.float64])


class Coupling(str, Enum):
    """Sign of the neighbour coupling term in (15).

    ``PAPER`` is (15) as printed: ``+ sum a_ij (e_j - e_i)``. Around the
    tracking solution it lowers vehicle i's effective gains to ``c - d_i``
    (``d_i`` its weighted in-degree) and diverges when ``min(c1, c2) < d_i``.
    ``DIFFUSIVE`` uses the opposite sign, raising the gains to ``c + d_i``:
    stable for any positive gains on a DAG.
    """

    PAPER = "paper"
    DIFFUSIVE = "diffusive"

    @property
    def sign(self) -> float:
        """The factor ``s`` multiplying the coupling sum."""
        return 1.0 if self is Coupling.PAPER else -1.0


def basic_ftc(
    error: ArrayLike, v_ref: ArrayLike, omega_ref: ArrayLike, c1: float, c2: float
) -> NDArray[np.float64]:
    """Basic FTC (13): ``v = v_r + c2 x_e``, ``omega = omega_r + c1 theta_e``.

    Parameters
    ----------
    error : array_like, shape (n, 3)
        Error coordinates ``(x_e, y_e, theta_e)`` of each vehicle, m, m, rad.
    v_ref, omega_ref : array_like, shape () or (n,)
        Reference speed (m/s) and turn rate (rad/s), heard from the
        reference vehicle.
    c1, c2 : float
        Heading gain (1/s) and along-track gain (1/s), both > 0.

    Returns
    -------
    ndarray, shape (n, 2)
        Commands ``(v, omega)``, m/s and rad/s.
    """
    error = np.asarray(error, dtype=float)
    command = np.empty(error.shape[:-1] + (2,))
    command[..., 0], command[..., 1] = basic_inputs(v_ref, omega_ref, error[..., 0], error[..., 2], c1, c2)  # type: ignore[arg-type]
    return command


def consensus_ftc(
    error: ArrayLike,
    refvel_hat: ArrayLike,
    leader_error: ArrayLike,
    weight: ArrayLike,
    follower: ArrayLike,
    c1: float,
    c2: float,
    coupling: Coupling,
) -> NDArray[np.float64]:
    """Consensus FTC (15) with a selectable coupling sign.

    ``v_i = v_hat_i + c2 x_ei + s sum_j a_ij (x_ej - x_ei)`` and
    ``omega_i = omega_hat_i + c1 theta_ei + s sum_j a_ij (theta_ej - theta_ei)``
    with ``s = +1`` (printed) or ``-1`` (diffusive).

    Parameters
    ----------
    error : array_like, shape (n, 3)
        Own error coordinates of each follower, m, m, rad.
    refvel_hat : array_like, shape (n, 2)
        Each follower's own estimates ``(v_hat_r, omega_hat_r)``, m/s, rad/s.
    leader_error : array_like, shape (E, 3)
        The error its leader published, per edge (zeros for the reference
        vehicle), m, m, rad.
    weight : array_like, shape (E,)
        Edge weights ``a_ij`` > 0.
    follower : array_like of int, shape (E,)
        Follower index of each edge, in ``[0, n)``.
    c1, c2 : float
        Heading and along-track gains, 1/s.
    coupling : Coupling
        Sign convention of the coupling term.

    Returns
    -------
    ndarray, shape (n, 2)
        Commands ``(v, omega)``, m/s and rad/s.
    """
    error, refvel_hat, coupling_x, coupling_theta = _consensus_terms(error, refvel_hat, leader_error, weight, follower, coupling)
    command = np.empty((error.shape[0], 2))
    command[:, 0], command[:, 1] = consensus_inputs(refvel_hat[:, 0], refvel_hat[:, 1], error[:, 0], error[:, 2], coupling_x, coupling_theta, c1, c2)
    return command


# The laws' formulas, on floats and arrays alike: the functions above apply them to whole columns,
# fleet.core.one_follower.decide_one to one follower's floats (summing coupling_part over its edges).

def coupling_part(weight: Scalar, leader_error: Scalar, own_error: Scalar) -> Scalar:
    """One edge's term ``a_ij (e_j - e_i)`` of a coupling sum (of ``x_e`` or ``theta_e``), float or shape (E,)."""
    return weight * (leader_error - own_error)


def basic_inputs(v_ref: Scalar, omega_ref: Scalar, x_e: Scalar, theta_e: Scalar, c1: float, c2: float) -> tuple[Scalar, Scalar]:
    """``(v, omega)`` of (13), float or shape (n,) each."""
    return v_ref + c2 * x_e, omega_ref + c1 * theta_e


def kanayama_inputs(
    v_ref: Scalar, omega_ref: Scalar, x_e: Scalar, y_e: Scalar, cos_e: Scalar, sin_e: Scalar, c1: float, c2: float, c3: float,
) -> tuple[Scalar, Scalar]:
    """``(v, omega)`` of Kanayama's law (``cos_e``, ``sin_e``: of ``theta_e``), float or shape (n,) each; its
    consensus form adds the coupling sums."""
    return v_ref * cos_e + c2 * x_e, omega_ref + v_ref * (c3 * y_e + c1 * sin_e)


def consensus_kanayama_inputs(
    v_hat: Scalar, omega_hat: Scalar, x_e: Scalar, y_e: Scalar, cos_e: Scalar, sin_e: Scalar, coupling_x: Scalar, coupling_theta: Scalar,
    c1: float, c2: float, c3: float,
) -> tuple[Scalar, Scalar]:
    """``(v, omega)`` of Kanayama's law on the estimates plus the signed coupling sums, float or shape (n,) each."""
    v, omega = kanayama_inputs(v_hat, omega_hat, x_e, y_e, cos_e, sin_e, c1, c2, c3)
    return v + coupling_x, omega + coupling_theta


def consensus_inputs(
    v_hat: Scalar, omega_hat: Scalar, x_e: Scalar, theta_e: Scalar, coupling_x: Scalar, coupling_theta: Scalar, c1: float, c2: float,
) -> tuple[Scalar, Scalar]:
    """``(v, omega)`` of (15) from the estimates, the errors and the signed coupling sums, float or shape (n,) each."""
    return v_hat + c2 * x_e + coupling_x, omega_hat + c1 * theta_e + coupling_theta


def _consensus_terms(
    error: ArrayLike, refvel_hat: ArrayLike, leader_error: ArrayLike, weight: ArrayLike, follower: ArrayLike, coupling: Coupling,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """The consensus laws' inputs as arrays, and their coupling terms ``s sum_j a_ij (x_ej - x_ei)``
    and the same for ``theta_e``, per follower: ``(error, refvel_hat, coupling_x, coupling_theta)``."""
    error = np.asarray(error, dtype=float)
    refvel_hat = np.asarray(refvel_hat, dtype=float)
    leader_error = np.asarray(leader_error, dtype=float)
    weight = np.asarray(weight, dtype=float)
    follower = np.asarray(follower, dtype=np.intp)
    n = error.shape[0]
    own_x = error[:, 0].take(follower)
    own_theta = error[:, 2].take(follower)
    sign = coupling.sign
    coupling_x = np.bincount(follower, coupling_part(weight, leader_error[:, 0], own_x), minlength=n)
    coupling_theta = np.bincount(follower, coupling_part(weight, leader_error[:, 2], own_theta), minlength=n)
    return error, refvel_hat, sign * coupling_x, sign * coupling_theta


def kanayama_ftc(
    error: ArrayLike, v_ref: ArrayLike, omega_ref: ArrayLike, c1: float, c2: float, c3: float
) -> NDArray[np.float64]:
    """Kanayama's tracking law on the true reference velocities (the basic form).

    ``v = v_r cos(theta_e) + c2 x_e``, ``omega = omega_r + v_r (c3 y_e + c1 sin(theta_e))``.

    Parameters
    ----------
    error : array_like, shape (n, 3)
        Error coordinates ``(x_e, y_e, theta_e)``, m, m, rad.
    v_ref, omega_ref : array_like, shape () or (n,)
        Reference speed (m/s, > 0 for the guarantee) and turn rate (rad/s).
    c1 : float
        Heading gain, per m (it multiplies ``v_r sin(theta_e)``).
    c2 : float
        Along-track gain, 1/s.
    c3 : float
        Cross-track gain, 1/m^2 (it multiplies ``v_r y_e``).

    Returns
    -------
    ndarray, shape (n, 2)
        Commands ``(v, omega)``, m/s and rad/s.
    """
    error = np.asarray(error, dtype=float)
    v_ref = np.asarray(v_ref, dtype=float)
    command = np.empty(error.shape[:-1] + (2,))
    command[..., 0], command[..., 1] = kanayama_inputs(v_ref, omega_ref, error[..., 0], error[..., 1],  # type: ignore[arg-type]
                                                       np.cos(error[..., 2]), np.sin(error[..., 2]), c1, c2, c3)
    return command


def consensus_kanayama_ftc(
    error: ArrayLike,
    refvel_hat: ArrayLike,
    leader_error: ArrayLike,
    weight: ArrayLike,
    follower: ArrayLike,
    c1: float,
    c2: float,
    c3: float,
    coupling: Coupling,
) -> NDArray[np.float64]:
    """Kanayama's law on each follower's estimates, with the coupling terms of (15).

    ``v_i = v_hat_i cos(theta_ei) + c2 x_ei + s sum_j a_ij (x_ej - x_ei)`` and
    ``omega_i = omega_hat_i + v_hat_i (c3 y_ei + c1 sin(theta_ei)) + s sum_j a_ij (theta_ej - theta_ei)``.

    Parameters
    ----------
    error, refvel_hat, leader_error, weight, follower, coupling
        As for :func:`consensus_ftc`.
    c1, c2, c3 : float
        As for :func:`kanayama_ftc`.

    Returns
    -------
    ndarray, shape (n, 2)
        Commands ``(v, omega)``, m/s and rad/s.
    """
    error, refvel_hat, coupling_x, coupling_theta = _consensus_terms(error, refvel_hat, leader_error, weight, follower, coupling)
    command = np.empty((error.shape[0], 2))
    command[:, 0], command[:, 1] = consensus_kanayama_inputs(refvel_hat[:, 0], refvel_hat[:, 1], error[:, 0], error[:, 1],
                                                             np.cos(error[:, 2]), np.sin(error[:, 2]), coupling_x, coupling_theta,
                                                             c1, c2, c3)
    return command
