"""MAVLink vehicles as a :class:`fleet.core.plant.Plant` of the world: setpoints out to their bridges, poses in.

Each MAVLink vehicle has a bridge process (``agents.bridge``) that holds its autopilot's link. The world's
plant talks to the bridges over the run's bus: each step it publishes a vehicle's setpoint (when it changed,
and at least every :data:`RESEND_PERIOD` s, so that the bridge knows the world is there) and returns the pose
the bridge last reported, carried forward to now along the velocities it reported with it. An autopilot
reports its position at its own rate (25 Hz of its time, with gaps), the world samples at its control rate:
unextrapolated, a pose would be 0 to 80 ms old, a different age each sample, and at 2.4 m/s a leader would
seem to jump back and forth by a tenth of a metre along its path (its followers' setpoints with it).

A vehicle is heard while its bridge's reports are fresh, once its
autopilot has been armed in GUIDED: the world starts its clock when every one is (a rover that fleet's own
failsafe then puts in HOLD is still heard: its pose is current).
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from bus import keys
from bus.base import Bus
from bus.clock import Clock
from bus.link import LinkPublisher, LinkReceiver, Sender
from bus.messages import AutopilotState
from fleet.core.kinematics import integrate_unicycle
from fleet.core.plant import Array, CommandResender, Plant, PlantState

RESEND_PERIOD = 0.1  # s of wall time: a held setpoint is sent again this often
MAX_EXTRAPOLATION = 0.25  # s of the run's time: a report is carried forward at most this far (then it is stale)
STOP_REPEATS = 3  # zero velocity sent this many times at the end: a sample can be lost


@dataclass(frozen=True)
class Rover:
    """One MAVLink vehicle as the world sees it.

    Attributes
    ----------
    name : str
        The fleet vehicle it is.
    bridge : str
        Its bridge process's name (:func:`fleet.core.names.bridge_name`).
    sysid : int
        The fleet sysid its bridge speaks with (the vehicle's).
    stale_after : float
        s of wall time after which its last report is no longer current.
    """

    name: str
    bridge: str
    sysid: int
    stale_after: float


class MavlinkRovers(Plant):
    """The MAVLink vehicles of run `run` behind their bridges on `bus`, for the world `sender` (its header), at
    the run's `speed` (simulated s per wall s: the autopilots' too, SITL's --speedup)."""

    remote = True

    def __init__(self, bus: Bus, run: str, rovers: Sequence[Rover], clock: Clock, sender: Sender, speed: float = 1.0) -> None:
        if not speed > 0:
            raise ValueError(f"speed must be > 0, got {speed}")
        self.rovers, self._clock, self.speed = tuple(rovers), clock, speed
        n = len(self.rovers)
        self._lock = threading.Lock()
        self._pose = np.full((n, 3), np.nan)
        self._velocity = np.zeros((n, 2))
        self._heard_at = np.full(n, -np.inf)
        self._ready = np.zeros(n, dtype=bool)
        self._resend = CommandResender(n, RESEND_PERIOD)
        self.t = 0.0  # the run's time, advanced by the steps: the setpoints' header t
        self._out = [LinkPublisher(bus, keys.setpoint(run, rover.bridge), "setpoint", sender, clock) for rover in self.rovers]
        self.receivers = [LinkReceiver(keys.autopilot(run, rover.bridge), "autopilot", rover.sysid, instance=sender.instance)
                          for rover in self.rovers]
        for index, rover in enumerate(self.rovers):
            bus.subscribe(keys.autopilot(run, rover.bridge), self._listener(index))

    def _listener(self, index: int) -> Callable[[str, bytes], None]:
        def on_state(key: str, payload: bytes) -> None:
            with self._lock:  # a LinkReceiver is not thread-safe, and the bus may call from its own thread
                message = self.receivers[index].accept(payload)
                if isinstance(message, AutopilotState):
                    self._pose[index] = (message.x, message.y, message.theta)
                    self._velocity[index] = (message.v, message.omega)
                    self._ready[index] |= message.ready
                    self._heard_at[index] = self._clock.monotonic()

        return on_state

    def _send(self, command: Array, force: bool = False) -> None:
        for index, v, omega in self._resend.due(command, self._clock.monotonic(), force):
            self._out[index].send_message({"v": v, "omega": omega}, self.t)

    def step(self, state: PlantState, command: Array, dt: float) -> PlantState:
        self._send(command)
        self.t += dt
        return PlantState(self.measure(state), self.moving(state, command))

    def measure(self, state: PlantState) -> Array:
        """Each vehicle's last reported pose, carried forward by its age (at most :data:`MAX_EXTRAPOLATION` s of the
        run's time) with the velocities reported with it; where none came yet, `state`'s."""
        now = self._clock.monotonic()
        with self._lock:
            known = np.isfinite(self._pose[:, 0])
            age = np.clip((now - np.where(known, self._heard_at, now)) * self.speed, 0.0, MAX_EXTRAPOLATION)
            carried = integrate_unicycle(np.where(known[:, None], self._pose, 0.0), self._velocity[:, 0] * age,
                                         self._velocity[:, 1] * age, 1.0)  # v·age over a unit step: the arc of `age` s
            return np.where(known[:, None], carried, state.pose)

    def moving(self, state: PlantState, command: Array) -> Array:
        with self._lock:
            return self._velocity.copy()

    def heard(self, n: int) -> NDArray[np.bool_]:
        now = self._clock.monotonic()
        with self._lock:
            return np.array([self._ready[i] and now - self._heard_at[i] <= rover.stale_after for i, rover in enumerate(self.rovers)],
                            dtype=bool)

    def close(self) -> None:
        for _ in range(STOP_REPEATS):
            self._send(np.zeros((len(self.rovers), 2)), force=True)

    def __repr__(self) -> str:
        return f"MavlinkRovers({', '.join(rover.name for rover in self.rovers)})"
