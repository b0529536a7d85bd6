"""``fleet check``'s analysis of a config: certificate and PE (no printing)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fleet.config import FleetConfig
from fleet.core.certificate import Certificate, Excitation, persistence_of_excitation
from fleet.core.formation import steady_formation
from fleet.core.laws import certify

PE_SAMPLE_DT = 0.01  # s


@dataclass(frozen=True)
class CheckResult:
    certificate: Certificate
    excitation: Excitation
    formation_spacing: float | None = None  # m: the formation's closest pair over the run (with [safety])
    safety_conflict: str = ""  # why the safety filter and the formation conflict, if they do
    limit_violations: tuple[str, ...] = ()  # where the steady state needs more than the actuator limits, the field first

    @property
    def warnings(self) -> list[str]:
        return [self.safety_conflict] if self.safety_conflict else []


def _slowest_place(config: FleetConfig, times: np.ndarray) -> float:
    """The least speed of any place of a body-frame formation over the run (sampled every 0.1 s), m/s."""
    graph = config.graph
    a = graph.arrays
    sample = config.reference_model.state(times[::10])
    _poses, motion = steady_formation(sample.pose, sample.refvel, a.offset, a.share, a.body, a.leader, a.follower,
                                      graph.levels(), graph.n_vehicles, with_motion=True)
    return float(motion[:, :, 0].min())


LIMIT_SAMPLE_DT = 0.1  # s: how often the formation's steady motion is sampled against the limits


def _limit_violations(config: FleetConfig, times: np.ndarray) -> tuple[str, ...]:
    """Where following the formation exactly, with no error at all, needs more than a vehicle's limits.

    Each vehicle's place moves with ``(v^r, omega^r)`` (the reference's on world-frame edges; faster on the outside
    of a body-frame turn); their rates are differences over :data:`LIMIT_SAMPLE_DT`. Each line names the field.
    """
    limits = config.actuator_limits
    if limits is None:
        return ()
    graph = config.graph
    a = graph.arrays
    sampled = times[::int(round(LIMIT_SAMPLE_DT / PE_SAMPLE_DT))]
    state = config.reference_model.state(sampled)
    _poses, motion = steady_formation(state.pose, state.refvel, a.offset, a.share, a.body, a.leader, a.follower,
                                      graph.levels(), graph.n_vehicles, with_motion=True)
    need = np.abs(motion)  # (K, N, 2)
    rates = np.abs(np.diff(motion, axis=0)) / np.diff(sampled)[:, None, None] if sampled.size > 1 else np.zeros((1, *motion.shape[1:]))
    out = []
    for i, name in enumerate(graph.vehicles):
        own = config.vehicles[i].limits
        for field, column, needed, unit in (("v_max", 0, need, "m/s"), ("omega_max", 1, need, "rad/s"),
                                           ("accel_max", 0, rates, "m/s^2"), ("alpha_max", 1, rates, "rad/s^2")):
            limit = float(getattr(limits, field)[i])
            k = int(np.argmax(needed[:, i, column]))
            worst = float(needed[k, i, column])
            if worst > limit * (1.0 + 1e-9):
                where = f"vehicles[{i}].limits.{field}" if own is not None and getattr(own, field) is not None else f"limits.{field}"
                quantity = {"v_max": "a speed", "omega_max": "a turn rate", "accel_max": "an acceleration",
                            "alpha_max": "an angular acceleration"}[field]
                out.append(f"{where}: {name}'s place in the formation needs {quantity} of {worst:.4g} {unit} (t = {float(sampled[k]):g} s), "
                           f"more than its {field} = {limit:g} {unit}")
    return tuple(out)


def _safety_conflict(config: FleetConfig, times: np.ndarray) -> tuple[float | None, str]:
    """The formation's own closest pair over the run, and a warning if the filter cannot let it form."""
    if config.safety is None or config.graph.n_vehicles < 2:
        return None, ""
    params = config.safety.params
    sample = config.reference_model.state(times[::100])  # every second
    places = config.graph.formation_positions(sample.pose, sample.refvel)  # (K, N, 2)
    gap = np.hypot(*(places[:, :, None, :] - places[:, None, :, :]).transpose(3, 0, 1, 2))
    n = places.shape[1]
    gap[:, np.arange(n), np.arange(n)] = np.inf
    spacing = float(gap.min())
    if spacing >= params.barrier_distance:
        return spacing, ""
    k, i, j = np.unravel_index(int(np.argmin(gap)), gap.shape)
    names = config.graph.vehicles
    return spacing, (
        f"the formation puts {names[i]} and {names[j]} {spacing:.3g} m apart (t = {float(times[::100][k]):g} s), closer than the safety "
        f"filter allows (min_distance + 2 lookahead = {params.barrier_distance:g} m): they will hold off their places")


def check_config(config: FleetConfig) -> CheckResult:
    """Certificate of the config's graph and gains, and condition (8) over its run."""
    times = np.arange(0.0, config.run.duration + 0.5 * PE_SAMPLE_DT, PE_SAMPLE_DT)
    reference = config.reference_model.state(times)
    v_min = float(reference.v.min())
    if config.graph.has_body_frame:  # each follower tracks its own place, which on the inner side of a turn is slower
        v_min = min(v_min, _slowest_place(config, times))
    certificate = certify(config.graph, config.law, v_min)
    omega = reference.omega
    excitation = persistence_of_excitation(omega, PE_SAMPLE_DT, config.check.pe_window, config.check.pe_threshold)
    spacing, conflict = _safety_conflict(config, times)
    return CheckResult(certificate, excitation, spacing, conflict, _limit_violations(config, times))
