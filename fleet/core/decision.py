"""One decision of a set of followers: failsafe mode, errors, command, estimator update.

This is the single decision pipeline of fleet. The in-process simulator calls
it for each depth level of the graph, vectorised over the level's vehicles;
a vehicle process calls it with n = 1. Both give it, per incoming edge, the
latest sample the follower holds of that leader (:class:`EdgeSamples`) with
its age; what makes a sample late or missing (delays, drops, blackouts, a
dead leader) is decided before, by the network or by the simulator's link
model, and enters only through those samples.

Per follower, with the ages of its leaders' pose samples:

- ``WAIT``: some leader was never heard: stand still, estimator untouched.
- ``TRACK``: every age <= ``max_age``.
- ``PREDICT``: an age > ``max_age`` but all <= ``hold`` (``on_leader_lost =
  "predict"``): each late sample is dead-reckoned to now with the leader's own
  v, omega (the core's exact step), and its estimate with its rate.
- ``STOP``: otherwise: stand still, estimator frozen (and restarted from the
  leaders' estimates when tracking resumes).

With ``compensate`` every sample is dead-reckoned by its age, in any mode.

Last, the command is saturated to the actuator limits (:mod:`fleet.core.limits`),
and with ``[safety]`` the collision filter chooses among the commands within
them (:mod:`fleet.core.safety`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TypeVar

import numpy as np
from numpy.typing import NDArray

from fleet.core.error_coordinates import error_coordinates
from fleet.core.estimators import (
    ChainPlan,
    Estimator,
    chained_feedforward_rate,
    feedforward_rate,
    first_order_rate,
)
from fleet.core.formation import moving_setpoints, tracking_errors
from fleet.core.kinematics import integrate_unicycle
from fleet.core.laws.base import LawParams
from fleet.core.limits import ActuatorLimits, command_box, saturate
from fleet.core.safety import Neighbours, SafetyParams, safety_filter

Array = NDArray[np.float64]
Scalar = TypeVar("Scalar", float, NDArray[np.float64])

WAIT, TRACK, PREDICT, STOP = 0, 1, 2, 3
MODE_NAMES = ("wait", "track", "predict", "stop")


@dataclass(frozen=True)
class FailsafeParams:
    """How late samples are used (simulated seconds).

    Attributes
    ----------
    max_age : float
        Older pose samples are not used as they are.
    hold : float
        ``predict``: how long a sample may be dead-reckoned before stopping.
    predict : bool
        ``on_leader_lost = "predict"`` (else ``"stop"``).
    compensate : bool
        Dead-reckon every sample by its age (delay compensation).
    """

    max_age: float = 1.0
    hold: float = 2.0
    predict: bool = True
    compensate: bool = False


@dataclass(frozen=True)
class EdgeSet:
    """The incoming edges of the followers being decided (E edges, n followers).

    Attributes
    ----------
    follower : ndarray of int, shape (E,)
        Follower of each edge, in ``[0, n)``.
    offset : ndarray, shape (E, 2)
        Formation offsets ``d`` (leader minus follower, world frame), m.
    share : ndarray, shape (E, 3)
        Shares in the follower's x, y and heading setpoints.
    weight : ndarray, shape (E,)
        Edge weights ``a_ij``.
    reference_edge : ndarray of int, shape (n,)
        For the basic law: each follower's edge from the reference (-1: none).
    body : ndarray of bool, shape (E,), optional
        Edges whose offset is in the leader's body frame (``None``: none).
    """

    follower: NDArray[np.intp]
    offset: Array
    share: Array
    weight: Array
    reference_edge: NDArray[np.intp]
    body: NDArray[np.bool_] | None = None

    @property
    def n(self) -> int:
        return int(self.reference_edge.shape[0])


@dataclass(frozen=True)
class EdgeSamples:
    """The latest sample of each edge's leader that its follower holds.

    Attributes
    ----------
    pose : ndarray, shape (E, 3)
        Leader posture at its sample, m, m, rad.
    error : ndarray, shape (E, 3)
        The errors it published (zeros for the reference vehicle).
    speed : ndarray, shape (E, 2)
        The ``(v, omega)`` it was moving with (the reference: ``v_r, omega_r``).
    refvel, refvel_rate : ndarray, shape (E, 2)
        Its estimate of ``(v_r, omega_r)`` and that estimate's rate (the
        reference: true values and derivatives).
    age : ndarray, shape (E,)
        Seconds from the pose sample to the decision, >= 0.
    refvel_age : ndarray, shape (E,)
        The same for the refvel sample (it travels on its own topic).
    heard : ndarray of bool, shape (E,)
        Whether anything was ever heard of this leader (else the row is unused).
    trig : tuple of ndarray, shape (E,) each, optional
        ``(cos, sin)`` of ``pose[:, 2]``, if the caller has them.
    decided_here : ndarray of int, shape (E,), optional
        For an edge whose leader decides in this same call, with a sample of
        this very instant: that leader's row among the call's followers (-1
        for the others). Its error, estimate and rate are then taken from this
        call's own results (``error``, ``refvel``, ``refvel_rate`` and ``speed``
        of those rows are ignored; ``pose`` must be its current posture).
        The simulator decides a whole fleet in one call this way; ``None``:
        no such edge (a vehicle process).
    depth : int
        With `decided_here`: the longest chain of such edges (the graph's depth).
    accel : ndarray, shape (E, 2), optional
        The rates ``(dv/dt, domega/dt)`` of `speed` (the setpoint feedforward
        needs them); ``None``: zeros.
    chain : ChainPlan, optional
        :func:`fleet.core.estimators.chain_plan` of `decided_here` and the
        call's edges, for a caller deciding the same graph every tick (the
        same results, without rebuilding its constants each call).
    """

    pose: Array
    error: Array
    speed: Array
    refvel: Array
    refvel_rate: Array
    age: Array
    refvel_age: Array
    heard: NDArray[np.bool_]
    trig: tuple[Array, Array] | None = None
    decided_here: NDArray[np.intp] | None = None
    depth: int = 1
    accel: Array | None = None
    chain: ChainPlan | None = None


@dataclass(frozen=True)
class Commands:
    """First half of a decision: what the followers do now.

    Attributes
    ----------
    mode : ndarray of int, shape (n,)
        ``WAIT``, ``TRACK``, ``PREDICT`` or ``STOP``.
    error : ndarray, shape (n, 3)
        Error coordinates ``(x_e, y_e, theta_e)`` (zeros where not tracking).
    command : ndarray, shape (n, 2)
        ``(v, omega)``, m/s, rad/s (zeros in WAIT and STOP).
    refvel_hat : ndarray, shape (n, 2)
        The estimates the commands used (advanced to now).
    leader_refvel : ndarray, shape (E, 2)
        Leaders' estimates as used (dead-reckoned where the mode asks).
    all_tracking : bool
        True: every mode is ``TRACK``, known without testing them (the common case); False: test the modes.
    saturated : ndarray of bool, shape (n,), optional
        Where the law's command was beyond the actuator limits (``None``: no limits, none).
    filtered : ndarray of bool, shape (n,), optional
        Where the safety filter changed the command (``None``: no filter, none).
    infeasible : ndarray of bool, shape (n,), optional
        Where no command within the limits kept every neighbour clear (the least violating was taken).
    """

    mode: NDArray[np.int8]
    error: Array
    command: Array
    refvel_hat: Array
    leader_refvel: Array
    all_tracking: bool = False
    saturated: NDArray[np.bool_] | None = None
    filtered: NDArray[np.bool_] | None = None
    infeasible: NDArray[np.bool_] | None = None


def _here(samples: EdgeSamples) -> tuple[NDArray[np.intp], NDArray[np.intp]] | None:
    """Edges whose leader decides in the same call: (each edge's leader row, 0 where not; the indices
    of the other edges), or None if there are none."""
    if samples.chain is not None:
        return (samples.chain.leader_row, samples.chain.unchained) if samples.chain.any_chained else None
    if samples.decided_here is None:
        return None
    mask = samples.decided_here >= 0
    return (np.where(mask, samples.decided_here, 0), np.flatnonzero(~mask)) if mask.any() else None


def _decided_or_sampled(decided: Array, rows: NDArray[np.intp], unchained: NDArray[np.intp], sampled: Array) -> Array:
    """Per edge, its leader's row of `decided` (this call's results), but `sampled` on the `unchained`
    edges: ``np.where(chained, decided[rows], sampled)`` with a gather and a few rows set (a new array)."""
    out = decided.take(rows, axis=0)
    if unchained.size:
        out[unchained] = sampled.take(unchained, axis=0)
    return out


def _per_follower_max(values: Array, follower: NDArray[np.intp], n: int) -> Array:
    out = np.full(n, -np.inf)
    np.maximum.at(out, follower, values)
    return out


def decide_commands(
    t: float,
    pose: Array,
    refvel_hat: Array,
    refvel_rate: Array,
    last_t: Array,
    edges: EdgeSet,
    samples: EdgeSamples,
    law: LawParams,
    failsafe: FailsafeParams,
    pose_trig: tuple[Array, Array] | None = None,
    safety: SafetyParams | None = None,
    neighbours: Neighbours | None = None,
    limits: ActuatorLimits | None = None,
    previous_command: Array | None = None,
    period: float = 0.0,
) -> Commands:
    """Modes, errors and commands of n followers at time `t`.

    Parameters
    ----------
    t : float
        Time of the decision (of the measurement `pose`), s.
    pose : ndarray, shape (n, 3)
        Measured postures, m, m, rad.
    refvel_hat, refvel_rate : ndarray, shape (n, 2)
        Each follower's estimate and its rate as of its last decision.
    last_t : ndarray, shape (n,)
        Time of each follower's last decision that ran the estimator, s;
        NaN: none (first decision, or after a stop).
    edges, samples
        The followers' incoming edges and what they hold of their leaders.
    law, failsafe
        Law and failsafe parameters.
    pose_trig : tuple of ndarray, shape (n,) each, optional
        ``(cos, sin)`` of the followers' headings, if the caller has them.
    safety, neighbours : optional
        With both, the commands (in every mode: a vehicle standing still
        also steps aside) go through :func:`fleet.core.safety.safety_filter`.
    limits : ActuatorLimits, optional
        The followers' actuator limits: every command is within them.
    previous_command : ndarray, shape (n, 2), optional
        The commands of the followers' previous decision (zeros if ``None``):
        the rate limits and the filter's shared pairs start from them.
    period : float
        The control period, s: how far the rate limits let a command move
        from the previous one.

    Returns
    -------
    Commands
    """
    n = edges.n
    follower = edges.follower
    mode = np.full(n, TRACK, dtype=np.int8)
    all_heard = bool(samples.heard.all())
    # the common case (every leader heard, nothing late) skips the failsafe's bookkeeping
    all_tracking = all_heard and float(samples.age.max(initial=0.0)) <= failsafe.max_age
    if not all_tracking:
        oldest = _per_follower_max(np.where(samples.heard, samples.age, 0.0), follower, n)
        late = oldest > failsafe.max_age
        mode[late] = PREDICT if failsafe.predict else STOP
        mode[late & (oldest > failsafe.hold)] = STOP
        if not all_heard:
            mode[np.bincount(follower, samples.heard, minlength=n) < np.bincount(follower, minlength=n)] = WAIT
    leader_pose, leader_refvel, leader_trig = samples.pose, samples.refvel, samples.trig
    leader_speed = samples.speed
    setpoint_feedforward = law.feedforward == "setpoint"
    predicting = mode == PREDICT
    if failsafe.compensate or (not all_tracking and predicting.any()):
        # dead-reckon samples to now with the leader's own v, omega (the core's exact step), and those with their rates
        reckon = np.full(follower.shape, failsafe.compensate) | predicting.take(follower)
        age = np.where(reckon, samples.age, 0.0)
        refvel_age = np.where(reckon, samples.refvel_age, 0.0)
        leader_pose = integrate_unicycle(leader_pose, samples.speed[:, 0] * age, samples.speed[:, 1] * age, 1.0)
        leader_refvel = leader_refvel + refvel_age[:, None] * samples.refvel_rate
        if setpoint_feedforward and samples.accel is not None:
            leader_speed = leader_speed + age[:, None] * samples.accel
        leader_trig = None
    acting = (mode == TRACK) | predicting
    all_acting = all_tracking or bool(acting.all())
    no_estimate = np.isnan(last_t)
    if all_acting and not no_estimate.any():
        # explicit Euler over the time since the last decision
        estimate = advanced(refvel_hat, refvel_rate, np.maximum(t - last_t, 0.0)[:, None])
    else:
        running = acting & ~no_estimate
        step = np.where(running, np.maximum(t - np.where(running, last_t, t), 0.0), 0.0)
        estimate = advanced(refvel_hat, refvel_rate, step[:, None])  # a new array: refvel_hat stays as it was
        fresh = acting & no_estimate & (t > 0.0)
        if fresh.any():
            # no running estimate (joined a run under way, or back from a stop): start from the leaders'
            weight = np.where(samples.heard, edges.weight, 0.0)
            total = np.bincount(follower, weight, minlength=n)
            mean = np.stack([np.bincount(follower, weight * leader_refvel[:, j], minlength=n) for j in (0, 1)], axis=1)
            estimate[fresh] = mean[fresh] / total[fresh, None]
    here = _here(samples)
    if here is not None:  # leaders deciding in this call: their estimates of this instant
        leader_refvel = _decided_or_sampled(estimate, *here, leader_refvel)
    if setpoint_feedforward:
        if here is not None:
            raise ValueError("the setpoint feedforward needs every leader's command of the instant: decide level by level")
        body = edges.body if edges.body is not None else np.zeros(follower.shape, dtype=bool)
        accel = samples.accel if samples.accel is not None else np.zeros_like(leader_speed)
        setpoint, motion = moving_setpoints(leader_pose, leader_speed, accel, edges.offset, edges.share, body, follower, n)
        error = error_coordinates(pose, setpoint)
    else:
        error = tracking_errors(pose, leader_pose, edges.offset, edges.share, follower, pose_trig=pose_trig, leader_trig=leader_trig)
    leader_error = samples.error
    if here is not None:  # and their errors of this instant (zeros from those not acting)
        passed = error if all_acting else np.where(acting[:, None], error, 0.0)
        leader_error = _decided_or_sampled(passed, *here, leader_error)
    if law.law == "basic":
        reference = leader_refvel.take(edges.reference_edge, axis=0)
        feedforward = motion if setpoint_feedforward else reference
        command = law.tracking.command(error, feedforward[:, 0], feedforward[:, 1], law)
        estimate = np.where(acting[:, None], reference, estimate)
    else:
        feedforward = motion if setpoint_feedforward else estimate
        command = law.tracking.consensus_command(error, feedforward, leader_error, edges.weight, follower, law)
    if not all_acting:
        idle = ~acting
        command[idle] = 0.0
        error[idle] = 0.0
        estimate[idle] = refvel_hat[idle]
    saturated = filtered = infeasible = None
    filtering = safety is not None and neighbours is not None
    if limits is not None or filtering:
        previous = np.zeros((n, 2)) if previous_command is None else previous_command
        low = high = clipped = None
        if limits is not None:
            low, high = command_box(limits, previous, period)
            clipped, saturated = saturate(command, low, high)
        if filtering:  # the filter chooses within the box, from the law's own command
            result = safety_filter(pose, command, neighbours, safety, previous, low, high)  # type: ignore[arg-type]
            command, filtered, infeasible = result.command, result.changed, result.infeasible
        elif clipped is not None:
            command = clipped
    return Commands(mode, error, command, estimate, leader_refvel, all_tracking,  # all TRACK: no mode was set
                    saturated, filtered, infeasible)


def estimate_rates(commands: Commands, edges: EdgeSet, samples: EdgeSamples, law: LawParams) -> Array:
    """Second half of a decision: the rate of each follower's estimate, shape (n, 2).

    Zero in WAIT and STOP, and under the basic law (which uses the reference's
    values themselves).
    """
    n = edges.n
    if law.law == "basic":
        return np.zeros((n, 2))
    idle = None if commands.all_tracking else (commands.mode == WAIT) | (commands.mode == STOP)
    idle_any = idle is not None and bool(idle.any())
    if law.estimator is Estimator.FIRST_ORDER:
        rate = first_order_rate(commands.refvel_hat, commands.leader_refvel, edges.weight, edges.follower)
        if idle_any:
            rate[idle] = 0.0
        return rate
    chained = samples.chain.any_chained if samples.chain is not None else (
        samples.decided_here is not None and bool((samples.decided_here >= 0).any()))
    if chained:
        # leaders deciding in this call: their rates of this instant, exact on a DAG of the call's depth
        return chained_feedforward_rate(commands.refvel_hat, commands.leader_refvel, samples.refvel_rate, edges.weight, edges.follower,
                                        law.gamma, samples.decided_here, samples.depth, idle if idle_any else None,  # type: ignore[arg-type]
                                        plan=samples.chain)
    rate = feedforward_rate(commands.refvel_hat, commands.leader_refvel, samples.refvel_rate, edges.weight, edges.follower, law.gamma)
    if idle_any:
        rate[idle] = 0.0
    return rate


def command_rates(t: float, mode: NDArray[np.int8], command: Array, previous_command: Array, last_t: Array) -> Array:
    """Rates ``(dv/dt, domega/dt)`` of the followers' commands, shape (n, 2): what a
    vehicle publishes with its velocities, for followers whose setpoints move with it.

    A backward difference over the time since the previous decision that
    acted (`last_t` as before this decision); zero for a follower not acting,
    or acting for the first time since it waited or stopped.
    """
    span = t - last_t
    if (mode == TRACK).all() and (span > 0.0).all():  # the common case, without the masks (the same values)
        return backward_rate(command, previous_command, span[:, None])
    valid = ((mode == TRACK) | (mode == PREDICT)) & (span > 0.0)  # NaN last_t compares False
    out = np.zeros(command.shape)
    if valid.any():
        out[valid] = backward_rate(command[valid], previous_command[valid], span[valid, None])
    return out


# Two formulas of the decision on floats and arrays alike (fleet.core.one_follower uses them on floats).

def advanced(estimate: Scalar, rate: Scalar, elapsed: Scalar) -> Scalar:
    """An estimate carried forward by `elapsed` seconds at its rate: the explicit Euler step of the estimators."""
    return estimate + elapsed * rate


def backward_rate(value: Scalar, previous: Scalar, span: Scalar) -> Scalar:
    """The rate of `value` since `previous`, `span` seconds before (> 0): a backward difference."""
    return (value - previous) / span


def next_last_t(t: float, mode: NDArray[np.int8], last_t: Array) -> Array:
    """Each follower's `last_t` after a decision at `t`: `t` if it ran the estimator,
    NaN after a stop (the estimate restarts from the leaders'), unchanged while waiting."""
    if (mode == TRACK).all():
        return np.full(mode.shape, t)
    return np.where((mode == TRACK) | (mode == PREDICT), t, np.where(mode == STOP, np.nan, last_t))
