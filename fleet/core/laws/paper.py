"""The paper's laws: basic FTC (13) and consensus FTC (15).

``v = v_r + c2 x_e``, ``omega = omega_r + c1 theta_e`` (13); (15) feeds
forward each follower's estimates and adds the coupling sums. The paper
prints dots over ``v`` and ``omega`` in (13) and (15); that is a typo: the
right-hand sides are the inputs themselves, as in (7).

They need ``omega_r`` persistently exciting, condition (8), for the
cross-track error ``y_e`` to converge: on a straight line (``omega_r = 0``)
it never does, on a slow arc it decays at about ``omega_r^2 / c2``. The
certificate is Theorem 4, corrected (:mod:`fleet.core.certificate`).
"""

from __future__ import annotations

import numpy as np

from fleet.core.certificate import Certificate, VehicleVerdict, mu2
from fleet.core.control import Coupling
from fleet.core.graph import FormationGraph
from fleet.core.laws.base import Law, LawParams, Scalar


class PaperLaw(Law):
    """Fang & Antsaklis's tracking law, (13) and (15)."""

    name = "paper"
    needs_excitation = True
    certificate_name = "Theorem 4, corrected"

    def inputs(
        self, v_ff: Scalar, omega_ff: Scalar, x_e: Scalar, y_e: Scalar, theta_e: Scalar, cos_e: Scalar, sin_e: Scalar,
        c1: float, c2: float, c3: float,
    ) -> tuple[Scalar, Scalar]:
        """``(v_ff + c2 x_e, omega_ff + c1 theta_e)``: (13), or (15) before its coupling sums."""
        return v_ff + c2 * x_e, omega_ff + c1 * theta_e

    def label(self, params: LawParams) -> str:
        if params.law == "basic":
            return "basic FTC (13)"
        return f"consensus FTC (15), {params.coupling.value} coupling, {params.estimator.value} estimator"

    def conditions(self, params: LawParams, certificate: Certificate, body_frame: bool) -> list[str]:
        if params.law != "consensus":
            return []
        c_min = min(params.c1, params.c2)
        lines = [(f"printed bound (21): min(c1, c2) = {c_min:g} > mu2 = {certificate.mu2:g}: "
                  f"{'holds' if certificate.printed_bound_holds else 'fails'} (a sign slip: it holds for any positive gains)")]
        if params.coupling is Coupling.PAPER:
            lines.append(f"corrected bound: min(c1, c2) = {c_min:g} > -mu2 = {-certificate.mu2:g}: "
                         f"{'holds' if certificate.corrected_bound_holds else 'fails'}")
        else:
            lines.append("corrected bound: none needed: the diffusive coupling is stable for any c1, c2 > 0")
        return lines

    def gains(self, params: LawParams) -> str:
        return f"c1 = {params.c1:g}, c2 = {params.c2:g}"

    def certify(self, graph: FormationGraph, params: LawParams, v_min: float) -> Certificate:
        """Theorem 4, corrected: per vehicle, its effective gains ``c - s d_i`` > 0 and its leaders certified."""
        law, c1, c2, coupling = params.law, params.c1, params.c2, params.coupling
        degree = graph.in_degree()
        mu = mu2(graph)
        c_min = min(c1, c2)
        verdicts: dict[str, VehicleVerdict] = {}
        for i in np.argsort(graph.depth, kind="stable"):  # leaders before followers
            name = graph.vehicles[i]
            d = float(degree[i])
            if law == "basic":
                verdicts[name] = VehicleVerdict(
                    name, d, c1, c2, True, f"basic FTC (13) tracks the reference directly: c1 = {c1:g} > 0, c2 = {c2:g} > 0 (Theorem 1)"
                )
                continue
            sign = coupling.sign
            eff1, eff2 = c1 - sign * d, c2 - sign * d
            bad_leaders = [lead for lead in graph.leaders(name) if lead in verdicts and not verdicts[lead].certified]
            if eff1 <= 0 or eff2 <= 0:
                reason = (
                    f"printed coupling (15) lowers its gains to c - d_i = {eff1:g}, {eff2:g}: "
                    f"needs min(c1, c2) = {c_min:g} > d_i = {d:g} (weighted in-degree), violated"
                )
                ok = False
            elif bad_leaders:
                reason = f"own gains c - s d_i = {eff1:g}, {eff2:g} > 0, but its leader(s) {', '.join(bad_leaders)} diverge and drive it"
                ok = False
            elif sign > 0:
                reason = f"printed coupling: min(c1, c2) = {c_min:g} > d_i = {d:g}, effective gains {eff1:g}, {eff2:g} > 0"
                ok = True
            else:
                reason = f"diffusive coupling raises its gains to c + d_i = {eff1:g}, {eff2:g} > 0"
                ok = True
            verdicts[name] = VehicleVerdict(name, d, eff1, eff2, ok, reason)
        return Certificate(
            law=law,
            coupling=coupling if law == "consensus" else None,
            c1=c1,
            c2=c2,
            mu2=mu,
            printed_bound_holds=c_min > mu,
            corrected_bound_holds=c_min > -mu,
            vehicles=tuple(verdicts[name] for name in graph.vehicles),
        )
