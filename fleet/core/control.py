"""The coupling of consensus FTC (15): its sign convention and its sums over a follower's edges.

The laws themselves (the paper's and Kanayama's) are in :mod:`fleet.core.laws`.
"""

from __future__ import annotations

from enum import Enum
from typing import TypeVar, cast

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


def coupling_part(weight: Scalar, leader_error: Scalar, own_error: Scalar) -> Scalar:
    """One edge's term ``a_ij (e_j - e_i)`` of a coupling sum (of ``x_e`` or ``theta_e``), float or shape (E,)."""
    return weight * (leader_error - own_error)


def coupling_sums(
    error: ArrayLike, leader_error: ArrayLike, weight: ArrayLike, follower: ArrayLike, coupling: Coupling,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The signed coupling sums ``s sum_j a_ij (x_ej - x_ei)`` and the same for ``theta_e``, per follower.

    Parameters
    ----------
    error : array_like, shape (n, 3)
        Own error coordinates of each follower, m, m, rad.
    leader_error : array_like, shape (E, 3)
        The error its leader published, per edge (zeros for the reference vehicle), m, m, rad.
    weight : array_like, shape (E,)
        Edge weights ``a_ij`` > 0.
    follower : array_like of int, shape (E,)
        Follower index of each edge, in ``[0, n)``.
    coupling : Coupling
        Sign convention of the coupling term.

    Returns
    -------
    tuple of ndarray, shape (n,) each
        ``(coupling_x, coupling_theta)``, m and rad.
    """
    error = np.asarray(error, dtype=float)
    leader_error = np.asarray(leader_error, dtype=float)
    weight = np.asarray(weight, dtype=float)
    follower = np.asarray(follower, dtype=np.intp)
    n = error.shape[0]
    own_x = error[:, 0].take(follower)
    own_theta = error[:, 2].take(follower)
    sign = coupling.sign
    coupling_x = np.bincount(follower, coupling_part(weight, leader_error[:, 0], own_x), minlength=n)
    coupling_theta = np.bincount(follower, coupling_part(weight, leader_error[:, 2], own_theta), minlength=n)
    return cast(NDArray[np.float64], sign * coupling_x), cast(NDArray[np.float64], sign * coupling_theta)
