"""The decision pipeline's common case for one follower, on plain floats.

A vehicle process decides for itself alone, 20 to 100 times a second. Through
:func:`fleet.core.decision.decide_commands` and
:func:`fleet.core.decision.estimate_rates` with ``n = 1`` that costs about
200 us: some 150 numpy calls on one-row arrays, each of about a microsecond.
:func:`decide_one` makes the same decision on floats, in the case a running
vehicle is in almost always: every leader heard and no sample older than
``max_age``, a decision before this one (its estimator running), the law
fed forward with the estimate (or, under the basic law, the reference's
values), no delay compensation and no collision avoidance; either law, the
paper's tracking or Kanayama's. In every other case (the failsafe's modes,
the setpoint feedforward of body-frame formations, compensation, safety) it
returns ``None`` and the caller runs the pipeline.

It is not a second copy of the law: the formulas are the core's own kernels,
which take floats and arrays alike
(:func:`fleet.core.formation.setpoint_parts`,
:func:`fleet.core.formation.error_parts`,
:func:`fleet.core.control.coupling_part`,
:meth:`fleet.core.laws.Law.inputs` (the law's one formula),
:func:`fleet.core.estimators.first_order_part`,
:func:`fleet.core.estimators.feedforward_part`,
:func:`fleet.core.decision.advanced`,
:func:`fleet.core.decision.backward_rate`); what is here is the sum over
the follower's edges that the pipeline does with ``bincount``, in the same
order, so the results are the pipeline's to the bit (tested, case by case).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from fleet.core.control import coupling_part
from fleet.core.decision import EdgeSet, FailsafeParams, advanced, backward_rate
from fleet.core.estimators import (
    Estimator,
    feedforward_part,
    first_order_part,
    in_degree_fractions,
)
from fleet.core.formation import error_parts, setpoint_parts
from fleet.core.laws.base import LawParams
from fleet.core.limits import axis_bounds, clip_between


def _atan2(y: float, x: float) -> float:
    """The angle of ``(x, y)`` in radians, rounded as the pipeline's ``np.arctan2`` rounds it.

    numpy's float64 ``arctan2`` is its own (SIMD) implementation on CPUs with
    AVX-512 and differs from libm's ``math.atan2`` by one ulp for some
    arguments; it gives the same bits for a scalar as for any element of an
    array, so calling it here keeps this kernel the pipeline's to the bit.
    """
    return float(np.arctan2(y, x))


class PoseSample(NamedTuple):
    """A leader's latest pose message: stamp (s), posture (m, m, rad) and the errors it published."""

    t: float
    x: float
    y: float
    theta: float
    x_e: float
    y_e: float
    theta_e: float


class RefvelSample(NamedTuple):
    """A leader's latest estimate of ``(v_r, omega_r)`` (m/s, rad/s) and its rate, with its stamp (s)."""

    t: float
    v_hat: float
    omega_hat: float
    v_hat_rate: float
    omega_hat_rate: float


@dataclass(frozen=True)
class FollowerEdges:
    """One follower's incoming edges as floats, E of them (build with :func:`follower_edges`).

    Attributes
    ----------
    offset : tuple of (float, float), length E
        Formation offsets, m (world frame).
    share : tuple of (float, float, float), length E
        Shares in the x, y and heading setpoints.
    weight : tuple of float, length E
        Edge weights ``a_ij``.
    fraction : tuple of float, length E
        Each weight over the weighted in-degree (the feedforward estimator's).
    reference_edge : int
        The edge from the reference (the basic law's; -1: none).
    """

    offset: tuple[tuple[float, float], ...]
    share: tuple[tuple[float, float, float], ...]
    weight: tuple[float, ...]
    fraction: tuple[float, ...]
    reference_edge: int = -1


def follower_edges(edges: EdgeSet) -> FollowerEdges:
    """The edges of a one-follower :class:`EdgeSet` as floats (the fractions: the pipeline's own)."""
    if edges.n != 1:
        raise ValueError(f"follower_edges needs the edges of one follower, got n = {edges.n}")
    return FollowerEdges(
        offset=tuple((x, y) for x, y in edges.offset.tolist()),
        share=tuple((x, y, theta) for x, y, theta in edges.share.tolist()),
        weight=tuple(edges.weight.tolist()),
        fraction=tuple(in_degree_fractions(edges.weight, edges.follower, 1).tolist()),
        reference_edge=int(edges.reference_edge[0]),
    )


def handles(law: LawParams, failsafe: FailsafeParams, with_safety: bool) -> bool:
    """Whether :func:`decide_one` can decide under these parameters (else it always returns None)."""
    return law.feedforward == "estimate" and not failsafe.compensate and not with_safety


class OneDecision(NamedTuple):
    """A follower's decision in TRACK mode, as :func:`decide_one` makes it (floats)."""

    error: tuple[float, float, float]
    command: tuple[float, float]
    estimate: tuple[float, float]
    rate: tuple[float, float]
    command_rate: tuple[float, float]
    age: tuple[float, ...]
    saturated: bool = False  # the law's command was beyond the actuator limits (the command is clipped to them)


def decide_one(
    t: float,
    pose: tuple[float, float, float],
    estimate: tuple[float, float],
    rate: tuple[float, float],
    last_t: float | None,
    previous_command: tuple[float, float],
    edges: FollowerEdges,
    poses: Sequence[PoseSample],
    refvels: Sequence[RefvelSample],
    law: LawParams,
    failsafe: FailsafeParams,
    limits: tuple[float, float, float, float] | None = None,
    period: float = 0.0,
) -> OneDecision | None:
    """One follower's decision at `t` in the common case; None in any other (then run the pipeline).

    Parameters
    ----------
    t : float
        Time of the measurement `pose` ``(x, y, theta)``, s (m, m, rad).
    estimate, rate : tuple of float
        ``(v_hat_r, omega_hat_r)`` as of the last decision (m/s, rad/s) and its rate.
    last_t : float or None
        Time of that decision (None: no running estimate).
    previous_command : tuple of float
        The last command ``(v, omega)``, for the command's rate.
    edges : FollowerEdges
    poses, refvels : sequence, length E
        The latest sample of each edge's leader, in the order of `edges`.
    law, failsafe
        As for the pipeline; the caller checks :func:`handles` once.
    limits : tuple of float, optional
        ``(v_max, omega_max, accel_max, alpha_max)`` (:class:`fleet.core.limits.ActuatorLimits`'s row).
    period : float
        The control period, s (the rate limits' span).

    Returns
    -------
    OneDecision or None
        The values ``decide_commands``, ``estimate_rates``, ``command_rates``
        and ``next_last_t`` give (the next ``last_t`` is `t`).
    """
    if last_t is None:
        return None  # no running estimate: the pipeline starts one from the leaders'
    age = tuple(max(t - sample.t, 0.0) for sample in poses)
    if max(age) > failsafe.max_age:
        return None  # a late leader: the failsafe modes
    elapsed = max(t - last_t, 0.0)
    v_hat, omega_hat = advanced(estimate[0], rate[0], elapsed), advanced(estimate[1], rate[1], elapsed)
    # the setpoint: each edge's parts summed in edge order, as bincount adds them
    sum_x = sum_y = heading_cos = heading_sin = 0.0
    for sample, (offset_x, offset_y), (share_x, share_y, share_theta) in zip(poses, edges.offset, edges.share):
        part_x, part_y, part_cos, part_sin = setpoint_parts(sample.x, sample.y, math.cos(sample.theta), math.sin(sample.theta),
                                                            offset_x, offset_y, share_x, share_y, share_theta)
        sum_x += part_x
        sum_y += part_y
        heading_cos += part_cos
        heading_sin += part_sin
    x, y, theta = pose
    x_e, y_e, sine, cosine = error_parts(sum_x - x, sum_y - y, heading_cos, heading_sin, math.cos(theta), math.sin(theta))
    theta_e = _atan2(sine, cosine)
    if theta_e == -math.pi:  # keep (-pi, pi], as the pipeline does
        theta_e = math.pi
    span = t - last_t
    tracking = law.tracking
    cos_e, sin_e = math.cos(theta_e), math.sin(theta_e)
    if law.law == "basic":  # on the reference's own values, which are also the estimate; no estimator
        if edges.reference_edge < 0:
            return None  # (a config check forbids it)
        reference = refvels[edges.reference_edge]
        v_ref, omega_ref = reference.v_hat, reference.omega_hat
        v, omega = tracking.inputs(v_ref, omega_ref, x_e, y_e, theta_e, cos_e, sin_e, law.c1, law.c2, law.c3)
        v, omega, saturated = _saturated(v, omega, previous_command, limits, period)
        return OneDecision((x_e, y_e, theta_e), (v, omega), (v_ref, omega_ref), (0.0, 0.0), _rate(v, omega, previous_command, span), age,
                           saturated)
    coupling_x = coupling_theta = 0.0
    for sample, weight in zip(poses, edges.weight):
        coupling_x += coupling_part(weight, sample.x_e, x_e)
        coupling_theta += coupling_part(weight, sample.theta_e, theta_e)
    sign = law.coupling.sign
    v, omega = tracking.inputs(v_hat, omega_hat, x_e, y_e, theta_e, cos_e, sin_e, law.c1, law.c2, law.c3)
    v, omega = v + sign * coupling_x, omega + sign * coupling_theta
    v, omega, saturated = _saturated(v, omega, previous_command, limits, period)
    rate_v = rate_omega = 0.0
    if law.estimator is Estimator.FIRST_ORDER:
        for heard, weight in zip(refvels, edges.weight):
            rate_v += first_order_part(weight, heard.v_hat, v_hat)
            rate_omega += first_order_part(weight, heard.omega_hat, omega_hat)
    else:
        gamma = law.gamma
        for heard, fraction in zip(refvels, edges.fraction):
            rate_v += feedforward_part(fraction, heard.v_hat_rate, v_hat, heard.v_hat, gamma)
            rate_omega += feedforward_part(fraction, heard.omega_hat_rate, omega_hat, heard.omega_hat, gamma)
    return OneDecision((x_e, y_e, theta_e), (v, omega), (v_hat, omega_hat), (rate_v, rate_omega), _rate(v, omega, previous_command, span), age,
                       saturated)


def _saturated(v: float, omega: float, previous: tuple[float, float], limits: tuple[float, float, float, float] | None,
               period: float) -> tuple[float, float, bool]:
    """The command within the limits (the pipeline's :func:`fleet.core.limits.command_box` on floats), and whether it had to be."""
    if limits is None:
        return v, omega, False
    v_max, omega_max, accel_max, alpha_max = limits
    low_v, high_v = axis_bounds(previous[0], v_max, accel_max, period)
    low_w, high_w = axis_bounds(previous[1], omega_max, alpha_max, period)
    clipped_v, clipped_w = clip_between(v, low_v, high_v), clip_between(omega, low_w, high_w)
    return clipped_v, clipped_w, clipped_v != v or clipped_w != omega


def _rate(v: float, omega: float, previous: tuple[float, float], span: float) -> tuple[float, float]:
    """The command's rate since the previous decision (``command_rates``: zero over no time)."""
    return (backward_rate(v, previous[0], span), backward_rate(omega, previous[1], span)) if span > 0.0 else (0.0, 0.0)
