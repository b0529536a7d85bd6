"""``fleet check``'s analysis of a config: certificate and PE (no printing)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fleet.config import FleetConfig
from fleet.core.certificate import Certificate, Excitation, certify, persistence_of_excitation

PE_SAMPLE_DT = 0.01  # s


@dataclass(frozen=True)
class CheckResult:
    certificate: Certificate
    excitation: Excitation


def check_config(config: FleetConfig) -> CheckResult:
    """Certificate of the config's graph and gains, and condition (8) over its run."""
    ctrl = config.controller
    times = np.arange(0.0, config.run.duration + 0.5 * PE_SAMPLE_DT, PE_SAMPLE_DT)
    reference = config.reference_model.state(times)
    certificate = certify(config.graph, ctrl.law, ctrl.c1, ctrl.c2, ctrl.coupling, ctrl.tracking, ctrl.c3, float(reference.v.min()))
    omega = reference.omega
    excitation = persistence_of_excitation(omega, PE_SAMPLE_DT, config.check.pe_window, config.check.pe_threshold)
    return CheckResult(certificate, excitation)
