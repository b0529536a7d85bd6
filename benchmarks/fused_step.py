"""A bound for ``bench_sim.py``: the simulator's closed loop hand-fused into the fewest numpy calls.

Not product code. It is what the simulator's loop costs in numpy once everything a general
pipeline carries is dropped: one control tick a step, every vehicle with a single leader,
on a tree numbered level by level (as :func:`fleet.deploy.generate.tree_config` numbers it), the
consensus law (15) with the diffusive coupling, the feedforward estimator, no faults, no
safety filter, no failsafe modes, no command rates, no log (nor atan2's -pi taken to pi). It makes the same moves as
:class:`fleet.sim.simulator.Simulation` on such a fleet (the core's error coordinates fused as in
:func:`fleet.core.formation.tracking_errors`, the exact arc of
:func:`fleet.core.kinematics.integrate_unicycle`), and a test holds its trajectory to the
simulator's, so what it measures is that loop and nothing less.

If this bound is already above a target, rearranging the simulator's numpy calls will hardly meet it:
the bound has shed everything they carry besides the loop itself.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from fleet.config import FleetConfig
from fleet.core.control import Coupling
from fleet.core.estimators import Estimator
from fleet.core.laws import PAPER
from fleet.core.reference import ReferenceState

_TWO_PI = 2.0 * np.pi


def _levels(leader: NDArray[np.intp], n: int) -> list[tuple[slice, NDArray[np.intp]]]:
    """The tree's levels as contiguous slices of vehicles, each with its vehicles' leaders (row n: the reference)."""
    depth = np.full(n + 1, -1)
    for i in range(n):
        if leader[i] < n and leader[i] >= i:
            raise ValueError("the fused step needs every leader numbered before its followers")
        depth[i] = depth[leader[i]] + 1
    levels = []
    for level in range(int(depth[:n].max()) + 1):
        rows = np.flatnonzero(depth[:n] == level)
        if rows[-1] - rows[0] + 1 != rows.size:
            raise ValueError("the fused step needs each level's vehicles numbered together (a tree numbered level by level)")
        levels.append((slice(int(rows[0]), int(rows[-1]) + 1), leader[rows]))
    return levels


@dataclass(frozen=True)
class FusedInputs:
    """What the fused loop runs on, from a config it covers (N vehicles, K steps).

    Attributes
    ----------
    leader : ndarray of int, shape (N,)
        Each vehicle's leader (N: the reference), numbered before it.
    levels : list of (slice, ndarray of int)
        The tree's levels as contiguous slices of vehicles, with their leaders.
    offset_x, offset_y : ndarray, shape (N,)
        The formation's offsets from each leader, world frame, m.
    weight : ndarray, shape (N,)
        The edges' weights a_ij, 1/s.
    c1, c2, gamma, dt : float
        The law's gains (1/s, 1/s, 1/s) and the step, s.
    steps : int
    reference : ReferenceState
        The reference at the K + 1 instants ``k dt``.
    pose : ndarray, shape (N, 3)
        The initial postures, m, m, rad.
    refvel0 : ndarray, shape (2,)
        The initial estimate ``(v_hat_r, omega_hat_r)`` of every vehicle, m/s, rad/s.
    """

    leader: NDArray[np.intp]
    levels: list[tuple[slice, NDArray[np.intp]]]
    offset_x: NDArray[np.float64]
    offset_y: NDArray[np.float64]
    weight: NDArray[np.float64]
    c1: float
    c2: float
    gamma: float
    dt: float
    steps: int
    reference: ReferenceState
    pose: NDArray[np.float64]
    refvel0: NDArray[np.float64]


def fused_inputs(config: FleetConfig) -> FusedInputs:
    """The fused loop's inputs from `config`.

    Raises
    ------
    ValueError
        A fleet outside what the fused step covers (see the module's docstring).
    """
    graph = config.graph
    n, edges, law = graph.n_vehicles, graph.arrays, config.law
    if not (law.law == "consensus" and law.tracking is PAPER and law.feedforward == "estimate"
            and law.coupling is Coupling.DIFFUSIVE and law.estimator is Estimator.FEEDFORWARD):
        raise ValueError("the fused step covers the consensus law (15), diffusive coupling, with the feedforward estimator")
    if config.faults or config.safety is not None or config.run.control_every != 1:
        raise ValueError("the fused step covers no faults, no safety filter and a control tick every step")
    if not np.array_equal(edges.follower, np.arange(n)):
        raise ValueError("the fused step needs one edge per vehicle, in the vehicles' order")
    if not np.all(edges.share == 1.0) or (edges.body is not None and edges.body.any()):
        raise ValueError("the fused step needs world-frame offsets, every share 1 (a single leader)")
    leader = edges.leader.astype(np.intp)
    steps, dt = config.run.steps, config.run.dt
    return FusedInputs(
        leader, _levels(leader, n), edges.offset[:, 0].copy(), edges.offset[:, 1].copy(), edges.weight.copy(),
        law.c1, law.c2, law.gamma, dt, steps, config.reference_model.state(np.arange(steps + 1) * dt),
        np.array([v.pose for v in config.vehicles], dtype=float).reshape(n, 3), np.asarray(config.controller.refvel0, dtype=float))


def fused_run(config: FleetConfig) -> tuple[float, NDArray[np.float64]]:
    """Run `config` to its end with the fused step.

    Returns
    -------
    seconds : float
        Wall time of the stepping loop alone (set-up excluded), s.
    pose : ndarray, shape (N, 3)
        The final postures, m, m, rad (headings wrapped to (-pi, pi]).

    Raises
    ------
    ValueError
        A fleet outside what the fused step covers (see the module's docstring).
    """
    inputs = fused_inputs(config)
    leader, levels, n = inputs.leader, inputs.levels, inputs.leader.size
    offset_x, offset_y, weight = inputs.offset_x, inputs.offset_y, inputs.weight
    c1, c2, gamma, dt, steps, reference = inputs.c1, inputs.c2, inputs.gamma, inputs.dt, inputs.steps, inputs.reference
    # every vertex in one buffer: rows 0..n-1 the vehicles (their state itself), row n the reference
    pose = inputs.pose
    vertex_x, vertex_y, vertex_theta = (np.append(pose[:, j], 0.0) for j in range(3))
    vertex_refvel, vertex_rate = np.zeros((n + 1, 2)), np.zeros((n + 1, 2))
    vertex_refvel[:n] = inputs.refvel0
    vertex_along, vertex_heading_error = np.zeros(n + 1), np.zeros(n + 1)  # the reference's errors stay 0
    x, y, theta, refvel, rate = vertex_x[:n], vertex_y[:n], vertex_theta[:n], vertex_refvel[:n], vertex_rate[:n]
    start = time.perf_counter()
    for k in range(steps):
        vertex_x[n], vertex_y[n], vertex_theta[n] = reference.pose[k]
        vertex_refvel[n], vertex_rate[n] = reference.refvel[k], reference.refvel_rate[k]
        cos_all, sin_all = np.cos(vertex_theta), np.sin(vertex_theta)
        leader_cos, leader_sin = cos_all.take(leader), sin_all.take(leader)
        cos_t, sin_t = cos_all[:n], sin_all[:n]
        dx = vertex_x.take(leader) - offset_x - x
        dy = vertex_y.take(leader) - offset_y - y
        along = cos_t * dx + sin_t * dy
        heading_error = np.arctan2(leader_sin * cos_t - leader_cos * sin_t, leader_cos * cos_t + leader_sin * sin_t)
        vertex_along[:n], vertex_heading_error[:n] = along, heading_error
        refvel += dt * rate  # the estimate advanced to now at its rate
        # (15), diffusive: v = v_hat + c2 x_e + a (x_e - x_e of the leader), and the same for omega
        v = refvel[:, 0] + c2 * along + weight * (along - vertex_along.take(leader))
        omega = refvel[:, 1] + c1 * heading_error + weight * (heading_error - vertex_heading_error.take(leader))
        # the feedforward rates, leaders first: the leader's rate of this instant - gamma (own - leader's)
        correction = refvel - vertex_refvel.take(leader, axis=0)
        correction *= -gamma
        for rows, leaders in levels:
            rate[rows] = correction[rows] + vertex_rate.take(leaders, axis=0)
        half = (0.5 * dt) * omega
        straight = half == 0.0
        chord = np.sin(half)
        chord /= half + straight
        chord += straight
        chord *= v * dt
        mid_heading = theta + half
        x += chord * np.cos(mid_heading)
        y += chord * np.sin(mid_heading)
        theta += 2.0 * half
        theta -= _TWO_PI * np.ceil((theta - np.pi) / _TWO_PI)
    seconds = time.perf_counter() - start
    return seconds, np.stack([x, y, theta], axis=1)
