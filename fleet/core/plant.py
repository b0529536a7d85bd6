"""What moves the vehicles: a plant integrates their commands and measures their poses.

Modelled on python-control's systems: a plant is an object holding a pure
update function (:meth:`Plant.step`: the next state from this one and the
commands) and an output function (:meth:`Plant.measure`: the poses a sensor
reports). The world process and the in-process simulator move every vehicle
through the same plant, so both runtimes see the same vehicles. A plant with a
robot behind it (:mod:`bus.ros2.robots`) is not pure: its step sends the command
and returns what the robot last reported.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from fleet.core.kinematics import integrate_unicycle
from fleet.core.limits import ActuatorLimits, plant_velocity

Array = NDArray[np.float64]


class PlantState(NamedTuple):
    """The vehicles' state: poses ``(x, y, theta)``, shape (n, 3), m, m, rad, and the velocities
    ``(v, omega)`` they moved with over the last step, shape (n, 2), m/s and rad/s."""

    pose: Array
    applied: Array


class Plant(ABC):
    """n vehicles, moved one step at a time by their commands."""

    # whether its vehicles' poses can go unreported (robots behind a link): only then is :meth:`heard` worth asking
    remote: bool = False

    @abstractmethod
    def step(self, state: PlantState, command: Array, dt: float) -> PlantState:
        """The state `dt` seconds on, with `command` ``(v, omega)`` (shape (n, 2)) held over the step (pure)."""

    def measure(self, state: PlantState) -> Array:
        """The poses a sensor reports, shape (n, 3): the true poses (a noiseless sensor)."""
        return state.pose

    def moving(self, state: PlantState, command: Array) -> Array:
        """The velocities each vehicle moves with now, shape (n, 2) (what a range sensor reports)."""
        return state.applied

    def heard(self, n: int) -> NDArray[np.bool_]:
        """Which of the `n` vehicles have a current pose, shape (n,): a simulated plant's always do; a robot's
        only while it reports (the world starts once all do, and stops and hides the vehicles that do not)."""
        return np.ones(n, dtype=bool)

    def close(self) -> None:
        """The run is over: leave every vehicle at rest (a robot is sent zero velocity). Nothing for a simulation."""
        return None


class CommandResender:
    """Which of n robots' held commands to send now: those that changed, and those unchanged for `period` s.

    A robot behind a link (a ROS 2 velocity controller, an autopilot's bridge) stops one whose commands go quiet,
    so a command held by the world is sent again; one that changed is sent at once. Times are the caller's, s.
    """

    def __init__(self, n: int, period: float) -> None:
        if not period > 0:
            raise ValueError(f"period must be > 0, got {period}")
        self.period = period
        self._sent: list[tuple[float, float] | None] = [None] * n
        self._sent_at = np.full(n, -np.inf)

    def due(self, command: Array, now: float, force: bool = False) -> list[tuple[int, float, float]]:
        """``(index, v, omega)`` of each row of `command` (shape (n, 2), m/s and rad/s) to send at `now`, taken as
        sent then; `force`: every row."""
        due = []
        for index, row in enumerate(command.tolist()):
            wanted = (float(row[0]), float(row[1]))
            if force or wanted != self._sent[index] or now - self._sent_at[index] >= self.period:
                due.append((index, *wanted))
                self._sent[index], self._sent_at[index] = wanted, now
        return due


class RowsPlant(Plant):
    """Several plants, each moving its own rows of the fleet (a mixed fleet: simulated vehicles and robots).

    Parameters
    ----------
    parts : sequence of (rows, Plant)
        Each plant and the vehicle indices it moves; together the rows are ``0..n-1``, each once.
    """

    def __init__(self, parts: list[tuple[list[int], Plant]]) -> None:
        rows = sorted(row for part_rows, _plant in parts for row in part_rows)
        if rows != list(range(len(rows))):
            raise ValueError(f"the plants' rows must be 0..n-1, each once; got {rows}")
        self.parts = [(np.asarray(part_rows, dtype=np.intp), plant) for part_rows, plant in parts if part_rows]
        self.remote = any(plant.remote for _rows, plant in self.parts)

    def step(self, state: PlantState, command: Array, dt: float) -> PlantState:
        pose, applied = state.pose.copy(), state.applied.copy()
        for rows, plant in self.parts:
            pose[rows], applied[rows] = plant.step(PlantState(state.pose[rows], state.applied[rows]), command[rows], dt)
        return PlantState(pose, applied)

    def measure(self, state: PlantState) -> Array:
        measured = state.pose.copy()
        for rows, plant in self.parts:
            measured[rows] = plant.measure(PlantState(state.pose[rows], state.applied[rows]))
        return measured

    def moving(self, state: PlantState, command: Array) -> Array:
        moving = state.applied.copy()
        for rows, plant in self.parts:
            moving[rows] = plant.moving(PlantState(state.pose[rows], state.applied[rows]), command[rows])
        return moving

    def heard(self, n: int) -> NDArray[np.bool_]:
        heard = np.ones(n, dtype=bool)
        for rows, plant in self.parts:
            heard[rows] = plant.heard(rows.size)
        return heard

    def close(self) -> None:
        for _rows, plant in self.parts:
            plant.close()

    def __repr__(self) -> str:
        return "RowsPlant(" + ", ".join(f"{plant!r} on rows {rows.tolist()}" for rows, plant in self.parts) + ")"


class UnicyclePlant(Plant):
    """Unicycles integrated exactly over each step (:func:`fleet.core.kinematics.integrate_unicycle`).

    Parameters
    ----------
    limits : ActuatorLimits, optional
        Each vehicle's limits: its velocities follow the command no faster
        than they allow (:func:`fleet.core.limits.plant_velocity`). None: the
        command is the velocity.
    """

    def __init__(self, limits: ActuatorLimits | None = None) -> None:
        self.limits = limits

    def step(self, state: PlantState, command: Array, dt: float) -> PlantState:
        if self.limits is None:
            return PlantState(integrate_unicycle(state.pose, command[:, 0], command[:, 1], dt), state.applied)
        applied = plant_velocity(state.applied, command, self.limits, dt)
        return PlantState(integrate_unicycle(state.pose, applied[:, 0], applied[:, 1], dt), applied)

    def moving(self, state: PlantState, command: Array) -> Array:
        return command if self.limits is None else state.applied

    def __repr__(self) -> str:
        return f"UnicyclePlant(limits={'none' if self.limits is None else 'per vehicle'})"
