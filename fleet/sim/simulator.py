"""In-process closed-loop simulator: deterministic, vectorised, no I/O.

It advances all vehicles at ``run.dt`` with the world's exact unicycle step
and, every control period, lets every vehicle decide through the core's
decision pipeline (:mod:`fleet.core.decision`), the very function each vehicle
process runs, called here once per depth level of the graph with all of the
level's vehicles. Leaders decide before their followers, so a follower uses
its leaders' samples of the same instant, as a vehicle process does when they
arrive in time.

With ``[[faults]]``, or with the setpoint feedforward (body-frame formations:
a follower needs its leaders' commands of the instant, so levels decide in
turn), the samples go through :class:`fleet.sim.links.SimulatedLinks`:
the runtime's delays, jitter, drops and blackouts, in simulated time and with
the same draws; the failsafes (``[links]``) then act as they do in the
runtime. It hands a :class:`Snapshot` to a caller-supplied sink every
``1 / log_rate`` seconds; files, progress bars and pacing are the caller's.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from fleet.config import FleetConfig
from fleet.core.decision import (
    WAIT,
    EdgeSamples,
    EdgeSet,
    command_rates,
    decide_commands,
    estimate_rates,
    next_last_t,
)
from fleet.core.estimators import chain_plan
from fleet.core.limits import saturation_event
from fleet.core.plant import Plant, PlantState, UnicyclePlant
from fleet.core.reference import ReferenceState
from fleet.core.safety import (
    CLEARED_EVENT,
    INFEASIBLE_EVENT,
    StallWatch,
    sense,
    stall_detail,
)
from fleet.sim.links import LinkEvent, SimulatedLinks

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
    command_rate : ndarray, shape (N, 2)
        Their rates as the vehicles publish them
        (:func:`fleet.core.decision.command_rates`), m/s^2, rad/s^2.
    refvel_hat, refvel_rate : ndarray, shape (N, 2)
        Reference-velocity estimates and their rates.
    reference : ndarray, shape (7,)
        ``(x, y, theta, v, omega, v_dot, omega_dot)`` of the reference.
    mode : ndarray of int8, shape (N,)
        Each vehicle's mode at its last decision (:data:`fleet.core.decision.MODE_NAMES`).
    events : tuple of LinkEvent
        Links lost or heard again since the previous snapshot.
    """

    step: int
    t: float
    pose: Array
    error: Array
    command: Array
    command_rate: Array
    refvel_hat: Array
    refvel_rate: Array
    reference: Array
    mode: NDArray[np.int8]
    events: tuple[LinkEvent, ...] = ()


@dataclass(frozen=True)
class _Level:
    """The vehicles of one graph depth and their incoming edges."""

    vehicles: NDArray[np.intp]
    edge_ids: NDArray[np.intp]  # into the graph's edge arrays
    leaders: NDArray[np.intp]  # leader vertex of each edge
    edges: EdgeSet  # followers numbered within the level


class SimulationDiverged(RuntimeError):
    """The state left the floating-point range; ``t`` is when it was seen."""

    def __init__(self, t: float) -> None:
        super().__init__(f"the simulation diverged: state not finite at t = {t:g} s")
        self.t = t


class Simulation:
    """Closed loop of a :class:`~fleet.config.FleetConfig`.

    State: the vehicles' postures and, per vehicle, the estimate, its rate and
    the time of its last running decision; the reference is a function of
    time. Call :meth:`step` to advance one ``dt`` or :meth:`run`.

    Parameters
    ----------
    config : FleetConfig
    plant : Plant, optional
        What moves the vehicles (:func:`fleet.wiring.plant` gives the run's);
        default: unicycles within the config's actuator limits, as the world
        process moves them.
    """

    def __init__(self, config: FleetConfig, plant: Plant | None = None) -> None:
        self.config = config
        graph = config.graph
        self.n = graph.n_vehicles
        self.dt = config.run.dt
        self.steps = config.run.steps
        self.log_every = config.run.log_every
        self.control_every = config.run.control_every
        self.period = config.run.control_period
        self._law = config.law
        self._failsafe = config.links.failsafe
        edges = graph.arrays
        times = np.arange(self.steps + 1) * self.dt
        ref: ReferenceState = config.reference_model.state(times)
        self._ref_pose = ref.pose
        self._ref_refvel = ref.refvel
        self._ref_rate = ref.refvel_rate
        n = self.n
        self._pose = np.array([v.pose for v in config.vehicles], dtype=float).reshape(n, 3)
        self._refvel = np.tile(np.asarray(config.controller.refvel0, dtype=float), (n, 1))
        self._rate = np.zeros((n, 2))
        self._last_t = np.full(n, np.nan)
        self._error = np.zeros((n, 3))
        self._command = np.zeros((n, 2))
        self._command_rate = np.zeros((n, 2))
        self._mode = np.full(n, WAIT, dtype=np.int8)
        self._levels = []
        for vehicles in graph.levels():
            edge_ids = np.flatnonzero(np.isin(edges.follower, vehicles))
            local = np.searchsorted(vehicles, edges.follower[edge_ids])
            from_reference = np.full(len(vehicles), -1, dtype=np.intp)
            reference_edges = np.flatnonzero(edges.leader[edge_ids] == n)
            from_reference[local[reference_edges]] = reference_edges
            self._levels.append(_Level(vehicles, edge_ids, edges.leader[edge_ids], EdgeSet(
                local.astype(np.intp), edges.offset[edge_ids], edges.share[edge_ids], edges.weight[edge_ids], from_reference,
                edges.body[edge_ids])))
        # the latest sample of every vertex (rows 0..N-1 the vehicles, row N the reference),
        # in a ring of recent ticks when faults delay them
        sources = [np.array([n], dtype=np.intp)] + [level.vehicles for level in self._levels]
        self._links = SimulatedLinks(config, sources) if config.faults or self._law.feedforward == "setpoint" else None
        # without faults every follower hears its leaders' samples of the instant: the whole fleet
        # decides in one call, leaders' results resolved within it (decided_here)
        from_reference = np.full(n, -1, dtype=np.intp)
        reference_edges = np.flatnonzero(edges.leader == n)
        from_reference[edges.follower[reference_edges]] = reference_edges
        self._all = EdgeSet(edges.follower, edges.offset, edges.share, edges.weight, from_reference)
        self._leader = edges.leader
        self._decided_here = np.where(edges.leader < n, edges.leader, -1).astype(np.intp)
        # the one-call path decides the same graph every tick: its constants once
        self._chain = chain_plan(edges.weight, edges.follower, self._decided_here, n) if self._links is None else None
        self._depth = len(self._levels)
        self._edge_zeros = np.zeros(len(edges.leader))
        self._edge_errors = np.zeros((len(edges.leader), 3))  # the pipeline resolves (and copies) the vehicles' rows
        self._edge_heard = np.ones(len(edges.leader), dtype=bool)
        self._vertex_pose, self._vertex_refvel, self._vertex_rate = np.empty((n + 1, 3)), np.empty((n + 1, 2)), np.empty((n + 1, 2))
        self._safety = config.safety.params if config.safety is not None else None
        self._depth_of = np.array(graph.depth, dtype=np.intp)
        self._limits = config.actuator_limits
        # the plant's velocities: the command, reached no faster than the limits allow (without limits: the command)
        self._applied = np.zeros((n, 2))
        if plant is None and config.real_vehicles:
            raise ValueError(f"{config.real_vehicles_text()}: the simulator has no plant for them (fleet up drives them)")
        self._plant = plant if plant is not None else UnicyclePlant(self._limits)
        self.saturated_time = np.zeros(n)  # s each vehicle's law asked for more than its limits
        self._saturated = np.zeros(n, dtype=bool)
        self._infeasible = np.zeros(n, dtype=bool)
        self._stalls = StallWatch(n) if self._safety is not None else None
        self._own_events: list[LinkEvent] = []  # the decisions' own events (the links' are the link model's)
        self._events_seen = 0
        self._own_seen = 0
        self._decided_at = -1  # step of the latest decision
        self.k = 0

    @property
    def t(self) -> float:
        return self.k * self.dt

    @property
    def pose(self) -> Array:
        return self._pose

    @property
    def refvel_hat(self) -> Array:
        return self._refvel

    def _decide(self) -> None:
        """Every vehicle decides at the current step (a control tick), leaders first."""
        if self._links is None:
            self._decide_together()
        else:
            self._decide_by_level(self._links)
        self._decided_at = self.k

    def _reference_row(self) -> tuple[Array, Array, Array, Array]:
        k = self.k
        return self._ref_pose[k], self._ref_refvel[k], self._ref_rate[k], self._ref_refvel[k]  # moves with (v_r, omega_r)

    def _store(self, vehicles: NDArray[np.intp] | slice, decided, rate: Array, last_t: Array) -> None:
        if isinstance(vehicles, slice):  # the whole fleet: the decision's own new arrays become the state
            self._command_rate = command_rates(self.t, decided.mode, decided.command, self._command, last_t)
            self._error, self._command, self._refvel, self._rate = decided.error, decided.command, decided.refvel_hat, rate
            self._last_t, self._mode = next_last_t(self.t, decided.mode, last_t), decided.mode
            return
        self._error[vehicles] = decided.error
        self._command_rate[vehicles] = command_rates(self.t, decided.mode, decided.command, self._command[vehicles], last_t)
        self._command[vehicles] = decided.command
        self._refvel[vehicles] = decided.refvel_hat
        self._rate[vehicles] = rate
        self._last_t[vehicles] = next_last_t(self.t, decided.mode, last_t)
        self._mode[vehicles] = decided.mode

    def _decide_together(self) -> None:
        """No faults: one pipeline call for the whole fleet."""
        n, leader = self.n, self._leader
        ref_pose, ref_refvel, ref_rate, _speed = self._reference_row()
        # the vertices' rows (row N the reference) in buffers of the run: only gathered from below
        vertex_pose, vertex_refvel, vertex_rate = self._vertex_pose, self._vertex_refvel, self._vertex_rate
        vertex_pose[:n], vertex_pose[n] = self._pose, ref_pose
        vertex_refvel[:n], vertex_refvel[n] = self._refvel, ref_refvel  # vehicle rows are resolved in the call
        vertex_rate[:n], vertex_rate[n] = self._rate, ref_rate
        # np.take is several times faster than fancy indexing for row gathers
        vertex_cos = np.cos(vertex_pose[:, 2])
        vertex_sin = np.sin(vertex_pose[:, 2])
        leader_refvel = vertex_refvel.take(leader, axis=0)
        samples = EdgeSamples(
            vertex_pose.take(leader, axis=0), self._edge_errors, leader_refvel, leader_refvel,
            vertex_rate.take(leader, axis=0), self._edge_zeros, self._edge_zeros, self._edge_heard,
            trig=(vertex_cos.take(leader), vertex_sin.take(leader)), decided_here=self._decided_here, depth=self._depth,
            chain=self._chain,
        )
        last_t = self._last_t
        neighbours = self._sensed()
        decided = decide_commands(self.t, self._pose, self._refvel, self._rate, last_t, self._all, samples, self._law,
                                  self._failsafe, pose_trig=(vertex_cos[:n], vertex_sin[:n]), safety=self._safety, neighbours=neighbours,
                                  limits=self._limits, previous_command=self._command, period=self.period)
        rate = estimate_rates(decided, self._all, samples, self._law)
        self._note(np.arange(n), decided)
        self._store(slice(None), decided, rate, last_t)

    def _decide_by_level(self, links: SimulatedLinks) -> None:
        """Faults: level by level, each hearing what the link model delivers."""
        k, n, t = self.k, self.n, self.t
        tick = k // self.control_every
        slot = links.begin_tick(tick)
        vertex_pose, vertex_error, vertex_speed = links.pose[slot], links.error[slot], links.speed[slot]
        vertex_refvel, vertex_rate, vertex_accel = links.refvel[slot], links.rate[slot], links.accel[slot]
        vertex_pose[:n] = self._pose
        vertex_pose[n], vertex_refvel[n], vertex_rate[n], vertex_speed[n] = self._reference_row()
        vertex_accel[n] = vertex_rate[n]  # the reference's velocities change at the true derivatives
        vertex_error[n] = 0.0
        sent = np.ones(n + 1, dtype=bool)
        links.publish(tick, 0, sent)
        # what each vehicle's range sensor sees at this tick (the world's measurement, as the runtime's world sends it)
        sensed = self._sensed()
        for source, level in enumerate(self._levels, start=1):
            vehicles = level.vehicles
            samples = links.samples(tick, level.edge_ids)
            last_t = self._last_t.take(vehicles)
            decided = decide_commands(t, self._pose.take(vehicles, axis=0), self._refvel.take(vehicles, axis=0),
                                      self._rate.take(vehicles, axis=0), last_t, level.edges, samples, self._law, self._failsafe,
                                      safety=self._safety, neighbours=sensed.of(vehicles) if sensed is not None else None,
                                      limits=self._limits.of(vehicles) if self._limits is not None else None,
                                      previous_command=self._command.take(vehicles, axis=0), period=self.period)
            rate = estimate_rates(decided, level.edges, samples, self._law)
            self._note(vehicles, decided)
            self._store(vehicles, decided, rate, last_t)
            # this level's samples of the instant, for the levels below and for later ticks
            vertex_error[vehicles] = decided.error
            vertex_speed[vehicles] = decided.command
            vertex_accel[vehicles] = self._command_rate.take(vehicles, axis=0)
            vertex_refvel[vehicles] = decided.refvel_hat
            vertex_rate[vehicles] = rate
            sent[vehicles] = decided.mode != WAIT  # a waiting vehicle publishes nothing
            links.publish(tick, source, sent)

    def _sensed(self):  # -> Neighbours | None
        """What each vehicle's range sensor sees now: the others' postures and the velocities they move with."""
        if self._safety is None:
            return None
        moving = self._plant.moving(PlantState(self._pose, self._applied), self._command)
        return sense(self._pose, moving, self._safety.sensing_range, self._depth_of)

    def _note(self, vehicles: NDArray[np.intp], decided) -> None:  # decided: Commands
        """The time saturated, and an event where a vehicle's saturation, feasibility or stall changes."""
        t, names = self.t, self.config.graph.vehicles
        if decided.saturated is not None:
            self.saturated_time[vehicles] += np.where(decided.saturated, self.period, 0.0)
            for i in vehicles[decided.saturated != self._saturated[vehicles]].tolist():
                self._own_events.append(LinkEvent(t, names[i], "", *saturation_event(not self._saturated[i])))
            self._saturated[vehicles] = decided.saturated
        if decided.infeasible is not None:
            for i in vehicles[decided.infeasible & ~self._infeasible[vehicles]].tolist():
                self._own_events.append(LinkEvent(t, names[i], "", *INFEASIBLE_EVENT))
            self._infeasible[vehicles] = decided.infeasible
        if self._stalls is not None and decided.filtered is not None:
            error = np.hypot(decided.error[:, 0], decided.error[:, 1])
            stalled, clear = self._stalls.update(t, vehicles, error, decided.filtered)
            for i in stalled.tolist():
                self._own_events.append(LinkEvent(t, names[i], "", "safety_stalled", stall_detail(self._stalls, self._stalls.best[i])))
            for i in clear.tolist():
                self._own_events.append(LinkEvent(t, names[i], "", *CLEARED_EVENT))

    def snapshot(self) -> Snapshot:
        """The current instant (decides first if this is a control tick not yet decided)."""
        if self._decided_at != self.k and self.k % self.control_every == 0:
            self._decide()
        return self._snapshot()

    def _snapshot(self) -> Snapshot:
        k = self.k
        reference = np.concatenate([self._ref_pose[k], self._ref_refvel[k], self._ref_rate[k]])
        events: tuple[LinkEvent, ...] = ()
        if self._links is not None and len(self._links.events) > self._events_seen:
            events = tuple(self._links.events[self._events_seen:])
            self._events_seen = len(self._links.events)
        if len(self._own_events) > self._own_seen:
            events += tuple(self._own_events[self._own_seen:])
            self._own_seen = len(self._own_events)
        return Snapshot(k, self.t, self._pose.copy(), self._error.copy(), self._command.copy(), self._command_rate.copy(), self._refvel.copy(),
                        self._rate.copy(), reference, self._mode.copy(), events)

    def step(self) -> Snapshot | None:
        """Advance one ``dt``; returns the pre-step snapshot on logged steps.

        Decisions happen every ``control_every`` steps; in between the
        commands are held (zero-order hold), as in the world.
        """
        if self.k % self.control_every == 0 and self._decided_at != self.k:
            self._decide()
        snap = self._snapshot() if self.k % self.log_every == 0 else None
        # the plant: its velocities follow the command (within the limits), step by step
        self._pose, self._applied = self._plant.step(PlantState(self._pose, self._applied), self._command, self.dt)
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
