"""One vehicle's formation controller, as a state machine without I/O.

:class:`VehicleController` holds what the vehicle knows (its leaders' latest
samples, its reference-velocity estimate) and turns each measurement of its
own pose into a :class:`Decision` through the core's decision pipeline
(:mod:`fleet.core.decision`), the same function the simulator runs, with the
vehicle's own incoming edges and ``n = 1``; in the common case (every leader
fresh, no compensation, safety filter or body-frame feedforward) through
:mod:`fleet.core.one_follower`, the same decision on floats, from the same
formulas. Its commands are within the vehicle's actuator limits.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from bus.messages import Pose, RefVel, WorldPose
from fleet.config import FleetConfig
from fleet.core.decision import (
    MODE_NAMES,
    WAIT,
    EdgeSamples,
    EdgeSet,
    command_rates,
    decide_commands,
    estimate_rates,
    next_last_t,
)
from fleet.core.one_follower import (
    PoseSample,
    RefvelSample,
    decide_one,
    follower_edges,
    handles,
)
from fleet.core.safety import Neighbours, responsibility


@dataclass(frozen=True)
class Decision:
    """What the vehicle does at one measurement.

    Attributes
    ----------
    t : float
        Simulated time of the measurement, s.
    pose : tuple of float
        ``(x, y, theta)`` measured.
    error : tuple of float
        ``(x_e, y_e, theta_e)`` to its setpoint.
    command : tuple of float
        ``(v, omega)``.
    refvel_hat, refvel_rate : tuple of float
        Its estimate of ``(v_r, omega_r)`` and that estimate's rate.
    command_rate : tuple of float
        The command's rate since the previous decision (published with the pose).
    used : tuple of (str, int, int, int)
        ``(leader, pose seq, refvel seq, leader boot)`` of the samples it used.
    """

    t: float
    pose: tuple[float, float, float]
    error: tuple[float, float, float]
    command: tuple[float, float]
    refvel_hat: tuple[float, float]
    refvel_rate: tuple[float, float]
    used: tuple[tuple[str, int, int, int], ...]
    leader_age: tuple[float, ...] = ()
    mode: str = "track"  # track | predict (a leader dead-reckoned) | stop (failsafe)
    command_rate: tuple[float, float] = (0.0, 0.0)
    saturated: bool = False  # the law's command was beyond the actuator limits
    filtered: bool = False  # the safety filter changed the command
    infeasible: bool = False  # no command within the limits kept every neighbour clear


class VehicleController:
    """The control law of vehicle `name` of `config`, fed message by message.

    With `floats` (the default) the common case is decided on floats by
    :func:`fleet.core.one_follower.decide_one`, the pipeline's decisions to
    the bit in a tenth of the time (a quarter from cold caches); False:
    every decision through the pipeline (what the tests compare it with).
    """

    def __init__(self, config: FleetConfig, name: str, floats: bool = True) -> None:
        graph = config.graph
        if name not in graph.vehicles:
            raise ValueError(f"'{name}' is not a vehicle of this config (vehicles: {', '.join(graph.vehicles)})")
        self.name = name
        self.reference = graph.reference
        incoming = graph.incoming(name)
        self.leaders = tuple(edge.leader for edge in incoming)
        reference_edge = self.leaders.index(self.reference) if self.reference in self.leaders else -1
        self._edges = EdgeSet(
            follower=np.zeros(len(incoming), dtype=np.intp),
            offset=np.array([edge.offset for edge in incoming], dtype=float),
            share=np.array([edge.share for edge in incoming], dtype=float),
            weight=np.array([edge.weight for edge in incoming], dtype=float),
            reference_edge=np.array([reference_edge], dtype=np.intp),
            body=np.array([edge.frame == "body" for edge in incoming], dtype=bool),
        )
        self._law = config.law
        self._failsafe = config.links.failsafe
        self._safety = config.safety.params if config.safety is not None else None
        self._period = config.run.control_period
        limits = config.actuator_limits
        index = graph.vehicles.index(name)
        self._limits = limits.of(np.array([index], dtype=np.intp)) if limits is not None else None
        self._limit_row = self._limits.row(0) if self._limits is not None else None
        # who gives way to whom: the depth of every vehicle, by the id its sensor row carries
        self._depth = graph.depth[index]
        self._depth_by_sysid = {config.sysids[other]: depth for other, depth in zip(graph.vehicles, graph.depth)}
        # the common case on floats (fleet.core.one_follower), the same decisions as the pipeline's
        self._one = follower_edges(self._edges) if floats and handles(self._law, self._failsafe, self._safety is not None) else None
        # the decision state as floats
        self._estimate: tuple[float, float] = (float(config.controller.refvel0[0]), float(config.controller.refvel0[1]))
        self._rate: tuple[float, float] = (0.0, 0.0)
        self._command: tuple[float, float] = (0.0, 0.0)  # the latest command, for its rate
        self.last_t: float | None = None
        self.leader_pose: dict[str, Pose] = {}
        self.leader_refvel: dict[str, RefVel] = {}
        # the latest samples, one entry per leader in edge order, updated as they arrive
        self._row = {lead: i for i, lead in enumerate(self.leaders)}
        count = len(self.leaders)
        self._poses: list[PoseSample] = [PoseSample(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)] * count
        self._speeds: list[tuple[float, float, float, float]] = [(0.0, 0.0, 0.0, 0.0)] * count  # v, omega and their rates
        self._refvels: list[RefvelSample] = [RefvelSample(0.0, 0.0, 0.0, 0.0, 0.0)] * count
        self._heard = np.ones(count, dtype=bool)  # every leader heard (the pipeline runs only once ready)
        self._heard.flags.writeable = False

    def estimator_state(self) -> tuple[tuple[float, float], tuple[float, float], float]:
        """``(estimate, its rate, time of the last decision or -1)``: what a decision starts from."""
        return self._estimate, self._rate, -1.0 if self.last_t is None else float(self.last_t)

    def set_estimator_state(self, estimate: tuple[float, float], rate: tuple[float, float], t: float) -> None:
        """Restore a state from :meth:`estimator_state` (replay)."""
        self._estimate = (float(estimate[0]), float(estimate[1]))
        self._rate = (float(rate[0]), float(rate[1]))
        self.last_t = None if t < 0 else t

    def set_previous_command(self, command: tuple[float, float]) -> None:
        """The command of the previous decision, which the rate limits and the filter's shared pairs start from (replay)."""
        self._command = (float(command[0]), float(command[1]))

    def on_leader_pose(self, leader: str, message: Pose) -> None:
        self.leader_pose[leader] = message
        row = self._row[leader]
        self._poses[row] = PoseSample(message.header.t, message.x, message.y, message.theta, message.xe, message.ye, message.thetae)
        self._speeds[row] = (message.v, message.omega, message.v_rate, message.omega_rate)

    def on_leader_refvel(self, leader: str, message: RefVel) -> None:
        self.leader_refvel[leader] = message
        self._refvels[self._row[leader]] = RefvelSample(message.header.t, message.v_hat, message.omega_hat, message.v_hat_rate,
                                                        message.omega_hat_rate)

    @property
    def ready(self) -> bool:
        """Whether every leader has been heard on both its topics (entries are never removed)."""
        return len(self.leader_pose) == len(self.leaders) and len(self.leader_refvel) == len(self.leaders)

    def fresh(self, t: float) -> bool:
        """Whether every leader's latest pose and refvel are from `t` or later."""
        limit = t - 1e-9
        return (self.ready and min(sample.t for sample in self._poses) >= limit
                and min(sample.t for sample in self._refvels) >= limit)

    def missing(self) -> tuple[str, ...]:
        return tuple(lead for lead in self.leaders if lead not in self.leader_pose or lead not in self.leader_refvel)

    def leader_age(self, t: float) -> dict[str, float]:
        """Simulated seconds since each heard leader's latest pose, at time `t`."""
        return {lead: max(0.0, t - msg.header.t) for lead, msg in self.leader_pose.items()}

    def on_world_pose(
        self, message: WorldPose, on_command: Callable[[float, tuple[float, float]], None] | None = None
    ) -> Decision | None:
        """Decide on a measurement of the own pose; None until every leader is heard.

        ``on_command(t, (v, omega))``, if given, is called as soon as the
        command is known, before the estimator update (the latency path).
        """
        if not self.ready:
            return None
        t = message.header.t
        pose = (message.x, message.y, message.theta)
        one = None
        if self._one is not None:
            one = decide_one(t, pose, self._estimate, self._rate, self.last_t, self._command, self._one, self._poses, self._refvels,
                             self._law, self._failsafe, self._limit_row, self._period)
        if one is not None:
            if on_command is not None:
                on_command(t, one.command)
            self._estimate, self._rate, self._command, self.last_t = one.estimate, one.rate, one.command, t
            return self._decision(t, pose, one.error, one.command, one.estimate, one.rate, one.age, "track", one.command_rate,
                                  saturated=one.saturated)
        return self._through_pipeline(message, t, pose, on_command)

    def _through_pipeline(
        self, message: WorldPose, t: float, pose: tuple[float, float, float], on_command: Callable[[float, tuple[float, float]], None] | None,
    ) -> Decision | None:
        """The decision through the core's pipeline with n = 1 (every case)."""
        poses, speeds, refvels = self._poses, self._speeds, self._refvels
        age = np.maximum(t - np.array([sample.t for sample in poses]), 0.0)
        samples = EdgeSamples(
            np.array([(p.x, p.y, p.theta) for p in poses]), np.array([(p.x_e, p.y_e, p.theta_e) for p in poses]),
            np.array([speed[:2] for speed in speeds]), np.array([(r.v_hat, r.omega_hat) for r in refvels]),
            np.array([(r.v_hat_rate, r.omega_hat_rate) for r in refvels]),
            age, np.maximum(t - np.array([r.t for r in refvels]), 0.0), self._heard, accel=np.array([speed[2:] for speed in speeds]),
        )
        last_t = np.array([np.nan if self.last_t is None else self.last_t])
        neighbours = None
        if self._safety is not None:  # what the world's range sensor saw at this measurement
            seen = np.array(message.neighbours, dtype=float).reshape(-1, 6)
            # a neighbour of an id not in the config is taken as of this vehicle's depth: the pair is shared
            other_depth = [self._depth_by_sysid.get(int(sysid), self._depth) for sysid in seen[:, 5].tolist()]
            neighbours = Neighbours(np.zeros(len(seen), dtype=np.intp), seen[:, :2], seen[:, 2], seen[:, 3:5],
                                    responsibility(np.full(len(seen), self._depth), other_depth))
        refvel_hat, refvel_rate = np.array([self._estimate]), np.array([self._rate])
        decided = decide_commands(t, np.array([pose]), refvel_hat, refvel_rate, last_t, self._edges, samples, self._law, self._failsafe,
                                  safety=self._safety, neighbours=neighbours, limits=self._limits,
                                  previous_command=np.array([self._command]), period=self._period)
        command = (float(decided.command[0, 0]), float(decided.command[0, 1]))
        if on_command is not None:
            on_command(t, command)
        rate = estimate_rates(decided, self._edges, samples, self._law)
        mode = int(decided.mode[0])
        if mode == WAIT:  # cannot happen once ready; kept for completeness
            return None
        estimate = (float(decided.refvel_hat[0, 0]), float(decided.refvel_hat[0, 1]))
        rate_pair = (float(rate[0, 0]), float(rate[0, 1]))
        command_rate = command_rates(t, decided.mode, decided.command, np.array([self._command]), last_t)
        self._estimate, self._rate, self._command = estimate, rate_pair, command
        after = next_last_t(t, decided.mode, last_t)[0]
        self.last_t = None if np.isnan(after) else float(after)
        return self._decision(t, pose, tuple(decided.error[0].tolist()), command, estimate, rate_pair,
                              tuple(age.tolist()), MODE_NAMES[mode], (float(command_rate[0, 0]), float(command_rate[0, 1])),
                              saturated=_first(decided.saturated), filtered=_first(decided.filtered),
                              infeasible=_first(decided.infeasible))

    def _decision(
        self, t: float, pose: tuple[float, float, float], error: tuple[float, float, float], command: tuple[float, float],
        estimate: tuple[float, float], rate: tuple[float, float], age: tuple[float, ...], mode: str, command_rate: tuple[float, float],
        saturated: bool = False, filtered: bool = False, infeasible: bool = False,
    ) -> Decision:
        poses, refvels = self.leader_pose, self.leader_refvel
        used = tuple((lead, poses[lead].header.seq, refvels[lead].header.seq, poses[lead].header.boot) for lead in self.leaders)
        return Decision(t=t, pose=pose, error=error, command=command, refvel_hat=estimate, refvel_rate=rate, used=used,
                        leader_age=age, mode=mode, command_rate=command_rate, saturated=saturated, filtered=filtered,
                        infeasible=infeasible)


def _first(flags: np.ndarray | None) -> bool:
    """The one follower's flag of a decision's (n = 1) mask; False where the pipeline set none."""
    return bool(flags[0]) if flags is not None else False
