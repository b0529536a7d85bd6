"""Kanayama et al. (1990), "A stable tracking control method for an autonomous mobile robot".

It steers on ``y_e`` through ``v_r``::

    v = v_r cos(theta_e) + c2 x_e,    omega = omega_r + v_r (c3 y_e + c1 sin(theta_e))

and needs only ``v_r`` bounded away from zero (forward), not ``omega_r``
persistently exciting. Its consensus form uses the estimates and the same
coupling sums as (15). Both forms' conditions are in :mod:`fleet.core.certificate`.
"""

from __future__ import annotations

import math

import numpy as np

from fleet.core.certificate import Certificate, VehicleVerdict, mu2
from fleet.core.graph import FormationGraph
from fleet.core.laws.base import Law, LawParams, Scalar


class KanayamaLaw(Law):
    """Kanayama's tracking law, on the reference's velocities or on each follower's estimates."""

    name = "kanayama"
    needs_excitation = False
    certificate_name = "Kanayama's Lyapunov function, with the coupling"

    def inputs(
        self, v_ff: Scalar, omega_ff: Scalar, x_e: Scalar, y_e: Scalar, theta_e: Scalar, cos_e: Scalar, sin_e: Scalar,
        c1: float, c2: float, c3: float,
    ) -> tuple[Scalar, Scalar]:
        """``(v_ff cos(theta_e) + c2 x_e, omega_ff + v_ff (c3 y_e + c1 sin(theta_e)))``; c1 per m, c2 1/s, c3 1/m^2."""
        return v_ff * cos_e + c2 * x_e, omega_ff + v_ff * (c3 * y_e + c1 * sin_e)

    def label(self, params: LawParams) -> str:
        if params.law == "basic":
            return "Kanayama's law"
        return f"Kanayama's law with consensus, {params.coupling.value} coupling, {params.estimator.value} estimator"

    def conditions(self, params: LawParams, certificate: Certificate, body_frame: bool) -> list[str]:
        slowest = ", the slowest place of the turning formation" if body_frame else ""
        return [(f"tracking law: Kanayama et al. (1990), {params.law} form: needs v_r >= v_min > 0 over the run "
                 f"(here v_min = {certificate.v_min:g} m/s{slowest}), not omega_r persistently exciting")]

    def gains(self, params: LawParams) -> str:
        return f"c1 = {params.c1:g}, c2 = {params.c2:g}, c3 = {params.c3:g}"

    def certify(self, graph: FormationGraph, params: LawParams, v_min: float) -> Certificate:
        """Per vehicle: ``v_min`` > 0, its gains ``c1 v_min - s d_i`` and ``c2 - s d_i`` > 0, and its leaders certified."""
        law, c1, c2, c3, coupling = params.law, params.c1, params.c2, params.c3, params.coupling
        if not c3 > 0:
            raise ValueError(f"gains must be > 0, got c3 = {c3}")
        if math.isnan(v_min):
            raise ValueError("Kanayama's law needs v_min, the least reference speed over the run")
        degree = graph.in_degree()
        mu = mu2(graph)
        speed = f"v_min = {v_min:g} m/s"
        verdicts: dict[str, VehicleVerdict] = {}
        for i in np.argsort(graph.depth, kind="stable"):  # leaders before followers
            name = graph.vehicles[i]
            d = float(degree[i])
            sign = coupling.sign if law == "consensus" else 0.0
            eff1, eff2 = c1 * v_min - sign * d, c2 - sign * d
            bad_leaders = [lead for lead in graph.leaders(name) if lead in verdicts and not verdicts[lead].certified]
            if v_min <= 0:
                ok, reason = False, f"Kanayama's law needs the reference to move forward, v_r >= v_min > 0: {speed}, violated"
            elif eff1 <= 0 or eff2 <= 0:
                ok, reason = False, (f"printed coupling lowers its gains to c1 v_min - d_i = {eff1:g}, c2 - d_i = {eff2:g}: "
                                     f"needs c1 v_min and c2 > d_i = {d:g}, violated")
            elif bad_leaders:
                ok, reason = False, f"own gains {eff1:g}, {eff2:g} > 0, but its leader(s) {', '.join(bad_leaders)} diverge and drive it"
            elif law == "basic":
                ok, reason = True, f"Kanayama's law on the true v_r, omega_r: {speed} > 0 and c1, c2, c3 > 0 (no PE needed)"
            elif sign > 0:
                ok, reason = True, (f"Kanayama, printed coupling: c1 v_min = {c1 * v_min:g} and c2 = {c2:g} > d_i = {d:g} "
                                    f"(local in theta_e), {speed}")
            else:
                ok, reason = True, f"Kanayama, diffusive coupling: gains c1 v_min + d_i = {eff1:g}, c2 + d_i = {eff2:g} > 0, {speed}"
            verdicts[name] = VehicleVerdict(name, d, eff1, eff2, ok, reason)
        c_min = min(c1 * v_min, c2)
        return Certificate(
            law=law, coupling=coupling if law == "consensus" else None, c1=c1, c2=c2, mu2=mu,
            printed_bound_holds=c_min > mu, corrected_bound_holds=c_min > -mu,
            vehicles=tuple(verdicts[name] for name in graph.vehicles), tracking="kanayama", v_min=v_min,
        )
