"""One vehicle's formation controller, as a state machine without I/O.

:class:`VehicleController` holds what the vehicle knows (its leaders' latest
samples, its reference-velocity estimate) and turns each measurement of its
own pose into a :class:`Decision`, using exactly the core functions the
simulator uses, with the vehicle's own incoming edges and ``n = 1``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from bus.messages import Pose, RefVel, WorldPose
from fleet.config import FleetConfig
from fleet.core.control import basic_ftc, consensus_ftc
from fleet.core.estimators import Estimator, feedforward_rate, first_order_rate
from fleet.core.formation import tracking_errors
from fleet.core.kinematics import integrate_unicycle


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
        self._offset = np.array([edge.offset for edge in incoming], dtype=float)
        self._share = np.array([edge.share for edge in incoming], dtype=float)
        self._weight = np.array([edge.weight for edge in incoming], dtype=float)
        self._follower = np.zeros(len(incoming), dtype=np.intp)
        ctrl = config.controller
        self._law = ctrl.law
        self._c1, self._c2 = ctrl.c1, ctrl.c2
        self._coupling = ctrl.coupling
        self._estimator = ctrl.estimator
        self._gamma = ctrl.gamma
        links = config.links
        self._max_age = links.max_age
        self._hold = links.hold_s
        self._predict = links.on_leader_lost == "predict"
        self._compensate = links.delay_compensation
        self.refvel_hat = np.array([ctrl.refvel0], dtype=float)
        self.refvel_rate = np.zeros((1, 2))
        self.last_t: float | None = None
        self.leader_pose: dict[str, Pose] = {}
        self.leader_refvel: dict[str, RefVel] = {}
        # the latest samples as arrays, one row per leader, updated as they arrive
        # (off the path from a measurement to its command)
        self._row = {lead: i for i, lead in enumerate(self.leaders)}
        count = len(self.leaders)
        self._leader_pose = np.zeros((count, 3))
        self._leader_error = np.zeros((count, 3))
        self._leader_refvel = np.zeros((count, 2))
        self._leader_rate = np.zeros((count, 2))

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

    def on_leader_refvel(self, leader: str, message: RefVel) -> None:
        self.leader_refvel[leader] = message
        row = self._row[leader]
        self._leader_refvel[row] = (message.v_hat, message.omega_hat)
        self._leader_rate[row] = (message.v_hat_rate, message.omega_hat_rate)

    @property
    def ready(self) -> bool:
        """Whether every leader has been heard on both its topics."""
        return all(lead in self.leader_pose and lead in self.leader_refvel for lead in self.leaders)

    def fresh(self, t: float) -> bool:
        """Whether every leader's latest pose and refvel are from `t` or later."""
        return self.ready and all(
            self.leader_pose[lead].header.t >= t - 1e-9 and self.leader_refvel[lead].header.t >= t - 1e-9
            for lead in self.leaders
        )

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
        poses = [self.leader_pose[lead] for lead in self.leaders]
        refvels = [self.leader_refvel[lead] for lead in self.leaders]
        age = np.array([max(0.0, t - p.header.t) for p in poses])
        mode = "track"
        if np.any(age > self._max_age):
            mode = "predict" if self._predict and np.all(age <= self._hold) else "stop"
        used = tuple((lead, p.header.seq, r.header.seq, p.header.boot) for lead, p, r in zip(self.leaders, poses, refvels))
        if mode == "stop":
            # failsafe: stand still, estimator frozen, until the leaders are back
            if on_command is not None:
                on_command(t, (0.0, 0.0))
            self.last_t = None
            return Decision(t, (message.x, message.y, message.theta), (0.0, 0.0, 0.0), (0.0, 0.0),
                            tuple(self.refvel_hat[0].tolist()), (0.0, 0.0), used, tuple(age.tolist()), mode)  # type: ignore[arg-type]
        if self.last_t is not None and t > self.last_t:
            # explicit Euler over the time since the last decision, as the simulator does
            self.refvel_hat = self.refvel_hat + (t - self.last_t) * self.refvel_rate
        leader_pose, leader_refvel = self._leader_pose, self._leader_refvel
        if mode == "predict" or self._compensate:
            # dead-reckon each sample to now with the leader's own v, omega (the core's exact step)
            leader_pose, leader_refvel = self.extrapolated(age)
        own = np.array([[message.x, message.y, message.theta]])
        error = tracking_errors(own, leader_pose, self._offset, self._share, self._follower)
        if self._law == "basic":
            ref = leader_refvel[self._row[self.reference]]
            command = basic_ftc(error, ref[0], ref[1], self._c1, self._c2)
            self.refvel_hat = ref[None, :].copy()
            rate = np.zeros((1, 2))
        else:
            command = consensus_ftc(
                error, self.refvel_hat, self._leader_error, self._weight, self._follower, self._c1, self._c2, self._coupling
            )
        command_pair = (float(command[0, 0]), float(command[0, 1]))
        if on_command is not None:
            on_command(t, command_pair)
        if self._law != "basic":
            if self._estimator is Estimator.FIRST_ORDER:
                rate = first_order_rate(self.refvel_hat, leader_refvel, self._weight, self._follower)
            else:
                rate = feedforward_rate(
                    self.refvel_hat, leader_refvel, self._leader_rate, self._weight, self._follower, self._gamma
                )
        self.refvel_rate = rate
        self.last_t = t
        return Decision(
            t=t,
            pose=(message.x, message.y, message.theta),
            error=tuple(error[0].tolist()),  # type: ignore[arg-type]
            command=command_pair,
            refvel_hat=tuple(self.refvel_hat[0].tolist()),  # type: ignore[arg-type]
            refvel_rate=tuple(rate[0].tolist()),  # type: ignore[arg-type]
            used=used,
            leader_age=tuple(age.tolist()),
            mode=mode,
        )

    def extrapolated(self, age: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Leader poses moved forward by `age` (s, per leader) with their published v, omega,
        and their estimates moved forward with their published rates."""
        speeds = np.array([[p.v, p.omega] for p in (self.leader_pose[lead] for lead in self.leaders)])
        pose = integrate_unicycle(self._leader_pose, speeds[:, 0] * age, speeds[:, 1] * age, 1.0)
        return pose, self._leader_refvel + age[:, None] * self._leader_rate
