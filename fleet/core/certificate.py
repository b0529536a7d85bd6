"""Stability certificate for the formation tracking laws (Theorem 4, corrected).

What the paper gets wrong, and what this module checks instead
---------------------------------------------------------------
Write (15) with a coupling sign ``s``. Vehicle i's own error enters its
command as ``(c2 - s d_i) x_ei`` and ``(c1 - s d_i) theta_ei``, ``d_i`` its
weighted in-degree; its leaders' errors enter as inputs. On a DAG the closed
loop is a cascade, so vehicle i tracks (Theorem 1 with the effective gains)
iff ``c1 - s d_i > 0`` and ``c2 - s d_i > 0`` and all its leaders track.

- Printed coupling (``s = +1``): needs ``min(c1, c2) > d_i`` for every i. For
  a DAG ``L_G`` is triangular, its eigenvalues are the ``d_i`` (and 0 for the
  reference), so ``mu2(-L_G) = -max_i d_i`` and the uniform condition is
  ``min(c1, c2) > -mu2(-L_G)``. The paper's (21) reads
  ``min(c1, c2) > mu2(-L_G)``: a sign slip, satisfied by any positive gains,
  which is how Example 2 (``mu2 = -2``, gains 0.3 and 0.5) came to diverge.
- Diffusive coupling (``s = -1``): effective gains ``c + d_i > 0`` for any
  positive gains.

Both estimators converge on a DAG with positive weights (first order:
``d/dt e_i = -d_i e_i + ...``; feedforward: ``-gamma e_i + ...``).
The cross-track error additionally needs ``omega_r`` persistently exciting,
condition (8); :func:`persistence_of_excitation` measures it.

Kanayama's law (``tracking = "kanayama"``, :mod:`fleet.core.laws.kanayama`)
---------------------------------------------------------------------
With ``V = (x_e^2 + y_e^2) / 2 + (1 - cos theta_e) / c3`` and the error
dynamics ``x_e' = omega y_e - v + v_r cos theta_e``, ``y_e' = -omega x_e +
v_r sin theta_e``, ``theta_e' = omega_r - omega``, the basic form gives
``V' = -c2 x_e^2 - (c1 / c3) v_r sin^2 theta_e``: every error converges for
positive gains if ``v_r(t) >= v_min > 0`` (Kanayama et al. 1990); no PE is
needed. The consensus form adds, for vehicle i, ``-s d_i x_e`` to ``v`` and
``-s d_i theta_e`` to ``omega`` (its leaders' errors are inputs of the
cascade), so ``V' = -(c2 - s d_i) x_e^2 - (c1 v_r - s d_i theta_e / sin
theta_e) sin^2 theta_e / c3``:

- diffusive (``s = -1``): both terms stay negative: any positive gains;
- printed (``s = +1``): needs ``c2 > d_i`` and, near ``theta_e = 0``,
  ``c1 v_min > d_i`` (further out ``theta_e / sin theta_e > 1`` asks more:
  the certificate is local in the heading there, as the linearisation is).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from fleet.core.control import Coupling
from fleet.core.graph import FormationGraph


@dataclass(frozen=True)
class VehicleVerdict:
    """Certificate of one vehicle.

    Attributes
    ----------
    name : str
        Vehicle name.
    in_degree : float
        Weighted in-degree ``d_i``.
    effective_c1, effective_c2 : float
        Gains on its own heading and along-track errors, ``c - s d_i``, 1/s.
    certified : bool
        Its errors converge (given the PE condition for the cross-track part).
    reason : str
        Why, in words, with the inequality and its numbers.
    """

    name: str
    in_degree: float
    effective_c1: float
    effective_c2: float
    certified: bool
    reason: str


@dataclass(frozen=True)
class Certificate:
    """Certificate of a whole fleet.

    Attributes
    ----------
    law : str
        ``"basic"`` or ``"consensus"``.
    mu2 : float
        ``mu2(-L_G)``: least real part over the eigenvalues of ``-L_G`` other
        than the reference's 0.
    printed_bound_holds : bool
        Whether the paper's printed (21), ``min(c1, c2) > mu2``, holds.
    corrected_bound_holds : bool
        Whether ``min(c1, c2) > -mu2`` holds (sufficient with the printed
        coupling; with the diffusive one nothing is needed).
    vehicles : tuple of VehicleVerdict
        One verdict per vehicle, in vehicle order.
    tracking : {"paper", "kanayama"}
        The tracking law certified.
    v_min : float or None
        Kanayama's law: the least reference speed over the run, m/s.
    """

    law: str
    coupling: Coupling | None
    c1: float
    c2: float
    mu2: float
    printed_bound_holds: bool
    corrected_bound_holds: bool
    vehicles: tuple[VehicleVerdict, ...]
    tracking: str = "paper"
    v_min: float | None = None  # Kanayama's law: the least reference speed over the run, m/s

    @property
    def certified(self) -> bool:
        return all(v.certified for v in self.vehicles)

    @property
    def failing(self) -> tuple[VehicleVerdict, ...]:
        return tuple(v for v in self.vehicles if not v.certified)


def mu2(graph: FormationGraph) -> float:
    """``mu2(-L_G)`` = min real part of the eigenvalues of ``-L_G`` except the
    reference's zero (eigenvector ``e``)."""
    eigenvalues = np.linalg.eigvals(-graph.laplacian())
    order = np.argsort(np.abs(eigenvalues))
    rest = np.delete(eigenvalues, order[0])
    return float(np.min(rest.real)) if rest.size else 0.0


@dataclass(frozen=True)
class Excitation:
    """Persistence-of-excitation measurement of ``omega_r``, condition (8).

    Attributes
    ----------
    window : float
        ``delta``, s.
    min_integral : float
        ``min_t int_t^{t + delta} omega_r^2``, rad^2/s, over the run.
    threshold : float
        ``k`` that the minimum must reach, rad^2/s.
    """

    window: float
    min_integral: float
    threshold: float

    @property
    def holds(self) -> bool:
        return self.min_integral >= self.threshold


def persistence_of_excitation(omega: ArrayLike, dt: float, window: float, threshold: float) -> Excitation:
    """Measure condition (8) on samples of ``omega_r``.

    Parameters
    ----------
    omega : array_like, shape (K,)
        ``omega_r`` sampled every `dt` from the start of the run, rad/s.
    dt : float
        Sample spacing, s.
    window : float
        ``delta`` of (8), s; shortened to the run's length if longer.
    threshold : float
        ``k`` of (8), rad^2/s.

    Returns
    -------
    Excitation
    """
    omega = np.asarray(omega, dtype=float)
    if omega.ndim != 1 or omega.size < 2:
        raise ValueError("need at least two samples of omega_r")
    squared = omega**2
    cumulative = np.concatenate([[0.0], np.cumsum(0.5 * (squared[1:] + squared[:-1]) * dt)])
    steps = max(1, min(int(round(window / dt)), omega.size - 1))
    windowed = cumulative[steps:] - cumulative[:-steps]
    return Excitation(window=steps * dt, min_integral=float(windowed.min()), threshold=threshold)
