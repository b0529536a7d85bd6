"""One vehicle's formation controller, as a state machine without I/O.

:class:`VehicleController` holds what the vehicle knows (its leaders' latest
samples, its reference-velocity estimate) and turns each measurement of its
own pose into a :class:`Decision` through the core's decision pipeline
(:mod:`fleet.core.decision`), the same function the simulator runs, with the
vehicle's own incoming edges and ``n = 1``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from bus.messages import Pose, RefVel, WorldPose
from fleet.config import FleetConfig
from fleet.core.decision import MODE_NAMES, WAIT, EdgeSamples, EdgeSet, command_rates, decide_commands, estimate_rates, next_last_t
from fleet.core.safety import Neighbours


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


class VehicleController:
    """The control law of vehicle `name` of `config`, fed message by message."""

    def __init__(self, config: FleetConfig, name: str) -> None:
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
        self.refvel_hat = np.array([config.controller.refvel0], dtype=float)
        self.refvel_rate = np.zeros((1, 2))
        self.last_t: float | None = None
        self.command = np.zeros((1, 2))  # the latest command, for its rate
        self.leader_pose: dict[str, Pose] = {}
        self.leader_refvel: dict[str, RefVel] = {}
        # the latest samples as arrays, one row per leader, updated as they arrive
        # (off the path from a measurement to its command)
        self._row = {lead: i for i, lead in enumerate(self.leaders)}
        count = len(self.leaders)
        self._leader_pose = np.zeros((count, 3))
        self._leader_error = np.zeros((count, 3))
        self._leader_speed = np.zeros((count, 2))
        self._leader_accel = np.zeros((count, 2))
        self._leader_refvel = np.zeros((count, 2))
        self._leader_rate = np.zeros((count, 2))
        self._pose_t = np.zeros(count)
        self._refvel_t = np.zeros(count)

    def estimator_state(self) -> tuple[tuple[float, float], tuple[float, float], float]:
        """``(estimate, its rate, time of the last decision or -1)``: what a decision starts from."""
        return (
            (float(self.refvel_hat[0, 0]), float(self.refvel_hat[0, 1])),
            (float(self.refvel_rate[0, 0]), float(self.refvel_rate[0, 1])),
            -1.0 if self.last_t is None else float(self.last_t),
        )

    def set_estimator_state(self, estimate: tuple[float, float], rate: tuple[float, float], t: float) -> None:
        """Restore a state from :meth:`estimator_state` (replay)."""
        self.refvel_hat = np.array([estimate], dtype=float)
        self.refvel_rate = np.array([rate], dtype=float)
        self.last_t = None if t < 0 else t

    def on_leader_pose(self, leader: str, message: Pose) -> None:
        self.leader_pose[leader] = message
        row = self._row[leader]
        self._leader_pose[row] = (message.x, message.y, message.theta)
        self._leader_error[row] = (message.xe, message.ye, message.thetae)
        self._leader_speed[row] = (message.v, message.omega)
        self._leader_accel[row] = (message.v_rate, message.omega_rate)
        self._pose_t[row] = message.header.t

    def on_leader_refvel(self, leader: str, message: RefVel) -> None:
        self.leader_refvel[leader] = message
        row = self._row[leader]
        self._leader_refvel[row] = (message.v_hat, message.omega_hat)
        self._leader_rate[row] = (message.v_hat_rate, message.omega_hat_rate)
        self._refvel_t[row] = message.header.t

    @property
    def ready(self) -> bool:
        """Whether every leader has been heard on both its topics (entries are never removed)."""
        return len(self.leader_pose) == len(self.leaders) and len(self.leader_refvel) == len(self.leaders)

    def fresh(self, t: float) -> bool:
        """Whether every leader's latest pose and refvel are from `t` or later."""
        # plain floats: asked on every message, and numpy's reductions cost microseconds on two-element arrays
        limit = t - 1e-9
        return self.ready and min(self._pose_t.tolist()) >= limit and min(self._refvel_t.tolist()) >= limit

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
        age = np.maximum(t - self._pose_t, 0.0)
        samples = EdgeSamples(
            self._leader_pose, self._leader_error, self._leader_speed, self._leader_refvel, self._leader_rate,
            age, np.maximum(t - self._refvel_t, 0.0), np.ones(len(self.leaders), dtype=bool), accel=self._leader_accel,
        )
        last_t = np.array([np.nan if self.last_t is None else self.last_t])
        pose = np.array([[message.x, message.y, message.theta]])
        neighbours = None
        if self._safety is not None:  # what the world's range sensor saw at this measurement
            seen = np.array(message.neighbours, dtype=float).reshape(-1, 5)
            neighbours = Neighbours(np.zeros(len(seen), dtype=np.intp), seen[:, :2], seen[:, 2], seen[:, 3:5])
        decided = decide_commands(t, pose, self.refvel_hat, self.refvel_rate, last_t, self._edges, samples, self._law, self._failsafe,
                                  safety=self._safety, neighbours=neighbours)
        command = (float(decided.command[0, 0]), float(decided.command[0, 1]))
        if on_command is not None:
            on_command(t, command)
        rate = estimate_rates(decided, self._edges, samples, self._law)
        mode = int(decided.mode[0])
        if mode == WAIT:  # cannot happen once ready; kept for completeness
            return None
        self.refvel_hat = decided.refvel_hat
        self.refvel_rate = rate
        command_rate = command_rates(t, decided.mode, decided.command, self.command, last_t)
        self.command = decided.command
        after = next_last_t(t, decided.mode, last_t)[0]
        self.last_t = None if np.isnan(after) else float(after)
        poses = [self.leader_pose[lead] for lead in self.leaders]
        refvels = [self.leader_refvel[lead] for lead in self.leaders]
        return Decision(
            t=t,
            pose=(message.x, message.y, message.theta),
            error=tuple(decided.error[0].tolist()),  # type: ignore[arg-type]
            command=command,
            refvel_hat=tuple(decided.refvel_hat[0].tolist()),  # type: ignore[arg-type]
            refvel_rate=tuple(rate[0].tolist()),  # type: ignore[arg-type]
            used=tuple((lead, p.header.seq, r.header.seq, p.header.boot) for lead, p, r in zip(self.leaders, poses, refvels)),
            leader_age=tuple(age.tolist()),
            mode=MODE_NAMES[mode],
            command_rate=(float(command_rate[0, 0]), float(command_rate[0, 1])),
        )
