"""What a tracking law is to fleet: one formula on floats and arrays, its certificate and its label.

A law turns a follower's error coordinates and a feedforward of the
reference's velocities into a command ``(v, omega)``. Its formula is written
once, on floats and arrays alike (:meth:`Law.inputs`): the vectorised
pipeline (:mod:`fleet.core.decision`) applies it to whole columns, the
one-vehicle fast path (:mod:`fleet.core.one_follower`) to floats, so the two
cannot drift apart. The consensus form of every law adds the same coupling
sums of (15) (:func:`fleet.core.control.coupling_sums`).

A new law is a module of this package defining a :class:`Law`, and one line
in :data:`fleet.core.laws.LAWS`.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import TypeVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from fleet.core.certificate import Certificate
from fleet.core.control import Coupling, coupling_sums
from fleet.core.estimators import Estimator
from fleet.core.graph import FormationGraph

Scalar = TypeVar("Scalar", float, NDArray[np.float64])


@dataclass(frozen=True)
class LawParams:
    """Which law and estimator, and their gains.

    Attributes
    ----------
    law : {"basic", "consensus"}
        The structure: the reference's own velocities (13), or each follower's
        estimates with the coupling of (15).
    c1, c2 : float
        Heading and along-track gains (the paper's: 1/s; Kanayama's c1: 1/m).
    coupling : Coupling
    estimator : Estimator
    gamma : float
        Feedforward correction gain, 1/s.
    tracking : Law
        The tracking law's formula (:data:`fleet.core.laws.LAWS`).
    c3 : float
        Kanayama's cross-track gain, 1/m^2.
    feedforward : {"estimate", "setpoint"}
        What the tracking law feeds forward: the estimate of ``(v_r, omega_r)``
        (the paper; the basic law: the reference's true values), or each
        setpoint's own motion from the leaders' ``(v, omega)`` and rates
        (:func:`fleet.core.formation.moving_setpoints`; needed by body-frame
        edges). The estimator runs either way: followers use it.
    """

    law: str
    c1: float
    c2: float
    coupling: Coupling
    estimator: Estimator
    gamma: float
    tracking: Law
    c3: float = 1.0
    feedforward: str = "estimate"


class Law(ABC):
    """A tracking law: its formula, the conditions under which it converges, and how it is named.

    Attributes
    ----------
    name : str
        The config's ``[controller].tracking`` value.
    needs_excitation : bool
        Whether the cross-track error needs ``omega_r`` persistently exciting, condition (8).
    certificate_name : str
        What its certificate rests on, e.g. ``Theorem 4, corrected``.
    """

    name: str
    needs_excitation: bool
    certificate_name: str  # what its certificate rests on, e.g. "Theorem 4, corrected"

    @abstractmethod
    def inputs(
        self, v_ff: Scalar, omega_ff: Scalar, x_e: Scalar, y_e: Scalar, theta_e: Scalar, cos_e: Scalar, sin_e: Scalar,
        c1: float, c2: float, c3: float,
    ) -> tuple[Scalar, Scalar]:
        """The command ``(v, omega)`` (m/s, rad/s), float or shape (n,) each.

        Parameters
        ----------
        v_ff, omega_ff : float or ndarray, shape (n,)
            The feedforward: the reference's velocities, their estimates, or the setpoint's own motion, m/s and rad/s.
        x_e, y_e, theta_e : float or ndarray, shape (n,)
            Error coordinates, m, m, rad.
        cos_e, sin_e : float or ndarray, shape (n,)
            ``cos(theta_e)`` and ``sin(theta_e)``, computed by the caller (``math`` on floats, numpy on arrays).
        c1, c2, c3 : float
            The gains of :class:`LawParams`.
        """

    @abstractmethod
    def certify(self, graph: FormationGraph, params: LawParams, v_min: float) -> Certificate:
        """The closed loop's certificate under this law (arguments checked by :func:`fleet.core.certificate.certify`).

        `v_min` is the least speed, m/s, of any place the formation's vehicles track over the run (NaN: not
        known; a law that needs it raises ValueError).
        """

    @abstractmethod
    def label(self, params: LawParams) -> str:
        """The law as a figure's title or a report names it, e.g. ``consensus FTC (15), diffusive coupling``."""

    @abstractmethod
    def conditions(self, params: LawParams, certificate: Certificate, body_frame: bool) -> list[str]:
        """What the law needs of the gains and the run, as lines of text with whether they hold (``fleet check``).

        `body_frame`: the formation has body-frame edges (its places turn with their leaders)."""

    @abstractmethod
    def gains(self, params: LawParams) -> str:
        """The gains it uses, e.g. ``c1 = 0.3, c2 = 0.5``."""

    def command(self, error: ArrayLike, v_ff: ArrayLike, omega_ff: ArrayLike, params: LawParams) -> NDArray[np.float64]:
        """The basic form on arrays: commands of followers with errors `error`, shape (n, 3), fed forward
        `v_ff`, `omega_ff` (shape () or (n,)); returns shape (n, 2), m/s and rad/s."""
        error = np.asarray(error, dtype=float)
        theta_e = error[..., 2]
        command = np.empty(error.shape[:-1] + (2,))
        command[..., 0], command[..., 1] = self.inputs(
            np.asarray(v_ff, dtype=float), np.asarray(omega_ff, dtype=float), error[..., 0], error[..., 1], theta_e,
            np.cos(theta_e), np.sin(theta_e), params.c1, params.c2, params.c3)
        return command

    def consensus_command(
        self, error: ArrayLike, refvel_hat: ArrayLike, leader_error: ArrayLike, weight: ArrayLike, follower: ArrayLike,
        params: LawParams,
    ) -> NDArray[np.float64]:
        """The consensus form on arrays: the law on each follower's feedforward `refvel_hat` (shape (n, 2)) plus the
        signed coupling sums of (15) over its edges (`leader_error` (E, 3), `weight` (E,), `follower` (E,) in
        ``[0, n)``); returns shape (n, 2), m/s and rad/s."""
        error = np.asarray(error, dtype=float)
        refvel_hat = np.asarray(refvel_hat, dtype=float)
        coupling_x, coupling_theta = coupling_sums(error, leader_error, weight, follower, params.coupling)
        theta_e = error[:, 2]
        command = np.empty((error.shape[0], 2))
        v, omega = self.inputs(refvel_hat[:, 0], refvel_hat[:, 1], error[:, 0], error[:, 1], theta_e, np.cos(theta_e),
                               np.sin(theta_e), params.c1, params.c2, params.c3)
        command[:, 0], command[:, 1] = v + coupling_x, omega + coupling_theta
        return command

    def __repr__(self) -> str:
        return f"<tracking law {self.name!r}>"

    def __eq__(self, other: object) -> bool:  # a law has no state: a copy (a pickled config's) is the same law
        return type(self) is type(other)

    def __hash__(self) -> int:
        return hash(type(self))


def certify(graph: FormationGraph, params: LawParams, v_min: float | None = None) -> Certificate:
    """Certify the closed loop of `graph` under the law and gains of `params`.

    Parameters
    ----------
    graph : FormationGraph
        Validated formation graph.
    params : LawParams
        The structure (basic FTC (13) or consensus FTC (15)), the tracking
        law, its gains (> 0) and the coupling.
    v_min : float, optional
        Least speed of any place tracked over the run, m/s; required by a
        law that needs the reference to move (Kanayama's).

    Returns
    -------
    Certificate
    """
    if not (params.c1 > 0 and params.c2 > 0):
        raise ValueError(f"gains must be > 0, got c1 = {params.c1}, c2 = {params.c2}")
    if params.law not in ("basic", "consensus"):
        raise ValueError(f"unknown law {params.law!r}")
    return params.tracking.certify(graph, params, math.nan if v_min is None else v_min)  # NaN: not given
