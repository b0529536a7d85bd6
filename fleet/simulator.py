"""In-process closed-loop simulator: deterministic, vectorised, no I/O.

It advances all vehicles in lock-step at ``run.dt`` with the core's laws and
hands a :class:`Snapshot` to a caller-supplied sink every ``1 / log_rate``
seconds. Writing files, progress bars and pacing are the caller's business.

Every vehicle uses its leaders' values of the same instant, which is the
idealised synchronous version of what the distributed agents do with the
latest samples they heard.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from fleet.config import FleetConfig
from fleet.core.control import basic_ftc, consensus_ftc
from fleet.core.estimators import Estimator, feedforward_rate, first_order_rate
from fleet.core.formation import tracking_errors
from fleet.core.kinematics import integrate_unicycle
from fleet.core.reference import ReferenceState

Array = NDArray[np.float64]


@dataclass(frozen=True)
class Snapshot:
    """The fleet at one logged instant (arrays are copies).

    Attributes
    ----------
    step : int
        Step index; ``t = step * dt``.
    t : float
        Simulated time, s.
    pose : ndarray, shape (N, 3)
        Vehicle postures, m, m, rad.
    error : ndarray, shape (N, 3)
        Error coordinates ``(x_e, y_e, theta_e)``.
    command : ndarray, shape (N, 2)
        Commands ``(v, omega)`` applied over the next step.
    refvel_hat, refvel_rate : ndarray, shape (N, 2)
        Reference-velocity estimates and their rates.
    reference : ndarray, shape (7,)
        ``(x, y, theta, v, omega, v_dot, omega_dot)`` of the reference.
    """

    step: int
    t: float
    pose: Array
    error: Array
    command: Array
    refvel_hat: Array
    refvel_rate: Array
    reference: Array


@dataclass(frozen=True)
class _Level:
    """Edges into the followers of one graph depth (feedforward estimator)."""

    vehicles: NDArray[np.intp]
    edges: NDArray[np.intp]
    leaders: NDArray[np.intp]
    local_follower: NDArray[np.intp]


class SimulationDiverged(RuntimeError):
    """The state left the floating-point range; ``t`` is when it was seen."""

    def __init__(self, t: float) -> None:
        super().__init__(f"the simulation diverged: state not finite at t = {t:g} s")
        self.t = t


class Simulation:
    """Closed loop of a :class:`~fleet.config.FleetConfig`.

    State: ``pose`` (N, 3) and ``refvel_hat`` (N, 2); the reference is a
    function of time. Call :meth:`step` to advance one ``dt`` or :meth:`run`.
    """

    def __init__(self, config: FleetConfig) -> None:
        self.config = config
        graph = config.graph
        ctrl = config.controller
        self.n = graph.n_vehicles
        self.dt = config.run.dt
        self.steps = int(round(config.run.duration / self.dt))
        self.log_every = max(1, int(round(1.0 / (config.run.log_rate * self.dt))))
        self.control_every = config.run.control_every
        self._held: tuple[Array, Array, Array] | None = None
        edges = graph.arrays
        self._leader = edges.leader
        self._follower = edges.follower
        self._offset = edges.offset
        self._share = edges.share
        self._weight = edges.weight
        self._law = ctrl.law
        self._c1, self._c2 = ctrl.c1, ctrl.c2
        self._coupling = ctrl.coupling
        self._estimator = ctrl.estimator
        self._gamma = ctrl.gamma
        times = np.arange(self.steps + 1) * self.dt
        ref: ReferenceState = config.reference_model.state(times)
        self._ref_pose = ref.pose
        self._ref_refvel = ref.refvel
        self._ref_rate = ref.refvel_rate
        # vertex buffers: rows 0..N-1 the vehicles, row N the reference (paper order)
        self._vertex_pose = np.zeros((self.n + 1, 3))
        self._vertex_error = np.zeros((self.n + 1, 3))
        self._vertex_refvel = np.zeros((self.n + 1, 2))
        self._vertex_rate = np.zeros((self.n + 1, 2))
        self._vertex_pose[: self.n] = [v.pose for v in config.vehicles]
        self._vertex_refvel[: self.n] = ctrl.refvel0
        self._levels = [
            _Level(vehicles, edge_ids, self._leader[edge_ids], np.searchsorted(vehicles, self._follower[edge_ids]))
            for vehicles in graph.levels()
            for edge_ids in [np.flatnonzero(np.isin(self._follower, vehicles))]
        ]
        self.k = 0

    @property
    def t(self) -> float:
        return self.k * self.dt

    @property
    def pose(self) -> Array:
        return self._vertex_pose[: self.n]

    @property
    def refvel_hat(self) -> Array:
        return self._vertex_refvel[: self.n]

    def _control(self) -> tuple[Array, Array, Array]:
        """Errors, commands and estimator rates at the current step."""
        k, n = self.k, self.n
        self._vertex_pose[n] = self._ref_pose[k]
        self._vertex_refvel[n] = self._ref_refvel[k]
        self._vertex_rate[n] = self._ref_rate[k]
        leader = self._leader
        # np.take is several times faster than fancy indexing for row gathers
        vertex_cos = np.cos(self._vertex_pose[:, 2])
        vertex_sin = np.sin(self._vertex_pose[:, 2])
        error = tracking_errors(
            self._vertex_pose[:n], self._vertex_pose.take(leader, axis=0), self._offset, self._share, self._follower,
            pose_trig=(vertex_cos[:n], vertex_sin[:n]), leader_trig=(vertex_cos.take(leader), vertex_sin.take(leader)),
        )
        if self._law == "basic":
            refvel = self._ref_refvel[k]
            self._vertex_refvel[:n] = refvel
            return error, basic_ftc(error, refvel[0], refvel[1], self._c1, self._c2), np.zeros((n, 2))
        self._vertex_error[:n] = error
        own_refvel = self._vertex_refvel[:n]
        command = consensus_ftc(
            error, own_refvel, self._vertex_error.take(leader, axis=0), self._weight, self._follower,
            self._c1, self._c2, self._coupling,
        )
        if self._estimator is Estimator.FIRST_ORDER:
            rate = first_order_rate(own_refvel, self._vertex_refvel.take(leader, axis=0), self._weight, self._follower)
        else:
            # leaders' rates are needed first: go down the graph level by level
            for level in self._levels:
                lead = level.leaders
                self._vertex_rate[level.vehicles] = feedforward_rate(
                    self._vertex_refvel.take(level.vehicles, axis=0), self._vertex_refvel.take(lead, axis=0),
                    self._vertex_rate.take(lead, axis=0),
                    self._weight[level.edges], level.local_follower, self._gamma,
                )
            rate = self._vertex_rate[:n].copy()
        return error, command, rate

    def snapshot(self) -> Snapshot:
        """The current instant (computes, does not advance)."""
        error, command, rate = self._control()
        return self._snapshot(error, command, rate)

    def _snapshot(self, error: Array, command: Array, rate: Array) -> Snapshot:
        k = self.k
        reference = np.concatenate([self._ref_pose[k], self._ref_refvel[k], self._ref_rate[k]])
        return Snapshot(k, self.t, self.pose.copy(), error, command, self.refvel_hat.copy(), rate, reference)

    def step(self) -> Snapshot | None:
        """Advance one ``dt``; returns the pre-step snapshot on logged steps.

        Control runs every ``control_every`` steps; in between the command
        and the estimator rate are held (zero-order hold), as in the world.
        """
        if self._held is None or self.k % self.control_every == 0:
            self._held = self._control()
        error, command, rate = self._held
        snap = self._snapshot(error, command, rate) if self.k % self.log_every == 0 else None
        n = self.n
        self._vertex_pose[:n] = integrate_unicycle(self._vertex_pose[:n], command[:, 0], command[:, 1], self.dt)
        self._vertex_refvel[:n] += self.dt * rate
        self.k += 1
        return snap

    def run(
        self,
        sink: Callable[[Snapshot], None] | None = None,
        progress: Callable[[int, int], None] | None = None,
    ) -> Snapshot:
        """Run to ``run.duration``; returns the final snapshot.

        Parameters
        ----------
        sink : callable, optional
            Receives each logged :class:`Snapshot`, the final instant included.

        Raises
        ------
        SimulationDiverged
            When a logged state is not finite; the sink has every earlier one.
        progress : callable, optional
            ``progress(step, steps)``, called about a hundred times a run.
        """
        report_every = max(1, self.steps // 100)
        with np.errstate(over="ignore", invalid="ignore"):  # divergence is detected and reported below
            return self._run(sink, progress, report_every)

    def _run(
        self,
        sink: Callable[[Snapshot], None] | None,
        progress: Callable[[int, int], None] | None,
        report_every: int,
    ) -> Snapshot:
        while self.k < self.steps:
            snap = self.step()
            if snap is not None:
                if not (np.isfinite(snap.pose).all() and np.isfinite(snap.command).all()):
                    raise SimulationDiverged(snap.t)
                if sink is not None:
                    sink(snap)
            if progress is not None and self.k % report_every == 0:
                progress(self.k, self.steps)
        final = self.snapshot()
        if sink is not None and self.k % self.log_every == 0:
            sink(final)
        return final
