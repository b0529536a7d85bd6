"""The live status of a running fleet, from what the launcher hears on the bus.

Per vehicle, from its heartbeat (once a second): formation error (from the
latest pose it carries and the reference model at the same simulated time),
its command, the age of each leader's latest sample and messages per second.
The launcher hears no poses or commands (:func:`bus.keys.live_table`).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
from rich.table import Table

from bus import keys
from bus.messages import Clock as ClockMessage
from bus.messages import Heartbeat, decode
from fleet.config import FleetConfig


@dataclass
class VehicleStatus:
    t: float = float("nan")
    formation_error: float = float("nan")
    command: tuple[float, float] = (float("nan"), float("nan"))
    leader_age: dict[str, float] = field(default_factory=dict)
    rx_rate: float = 0.0
    tx_rate: float = 0.0
    status: str = "not heard"
    host: str = ""
    secured: bool = False


class StatusBoard:
    """Collects status from bus callbacks (any thread) and renders a table.

    Heartbeats and the world clock count as they come.
    """

    def __init__(self, config: FleetConfig, instance: int | None = None) -> None:
        self.config = config
        self.instance = instance  # None: any (a subset of a run started elsewhere)
        self.run = config.run.name
        graph = config.graph
        self._offsets = dict(zip(graph.vehicles, graph.formation_offsets().tolist()))
        self._body_frame = graph.has_body_frame
        self._places: tuple[float, np.ndarray] | None = None  # the turning formation at the latest pose time: (t, (N, 2))
        self.vehicles = {name: VehicleStatus() for name in graph.vehicles}
        self.world_t = 0.0
        self.world_finished = False
        self._lock = threading.Lock()
        # a run has a few keys per process: parse each once (bounded, so that junk keys cannot grow it)
        self._parse_key = lru_cache(maxsize=1 << 12)(keys.parse)

    def subscriptions(self) -> tuple[str, ...]:
        return keys.live_table(self.run)

    def on_message(self, key: str, payload: bytes) -> None:
        try:
            topic = self._parse_key(key)
        except ValueError:
            return
        if topic.kind not in ("heartbeat", "clock"):
            return
        try:
            message = decode(topic.kind, payload)
        except ValueError:
            return
        if self.instance is not None and message.header.instance != self.instance:
            return  # another run of the same name
        with self._lock:
            if isinstance(message, ClockMessage):
                self.world_t = message.header.t
                self.world_finished = self.world_finished or not message.running
                return
            self._apply(topic.vehicle or "", message)

    def _apply(self, vehicle: str, message: object) -> None:
        """One decoded message of `vehicle` into its status (under the lock)."""
        status = self.vehicles.get(vehicle)
        if status is None or not isinstance(message, Heartbeat):
            return
        status.leader_age = dict(message.leader_age)
        status.rx_rate, status.tx_rate, status.status = message.rx_rate, message.tx_rate, message.status
        status.host = f"{message.host} ({message.pid})" if message.host else ""
        status.secured = message.secured
        if message.pose_t is not None and message.pose is not None and message.command is not None:
            t, (x, y) = message.pose_t, message.pose[:2]
            status.t, status.command = t, message.command
            status.formation_error = self._formation_error(vehicle, t, x, y)

    def _formation_error(self, vehicle: str, t: float, x: float, y: float) -> float:
        """Distance of `vehicle` at (x, y) from its place in the formation at `t`, m."""
        ref = self.config.reference_model.state(t)
        if self._body_frame:  # the formation turns: compose it once per instant, for every vehicle's pose of it
            if self._places is None or self._places[0] != t:
                self._places = (t, self.config.graph.formation_positions(ref.pose, ref.refvel)[0])
            place = self._places[1][self.config.graph.index(vehicle)]
            return float(np.hypot(place[0] - x, place[1] - y))
        ox, oy = self._offsets[vehicle]
        return float(np.hypot(ref.x[0] + ox - x, ref.y[0] + oy - y))

    def table(self) -> Table:
        with self._lock:
            heard = [s.secured for s in self.vehicles.values() if s.host]
        secured = "secured" if heard and all(heard) else ("NOT secured" if heard else "")
        table = Table(title=f"{self.run}   t = {self.world_t:.1f} s   {secured}".rstrip())
        for column in ("vehicle", "host (pid)", "formation error [m]", "v [m/s]", "ω [rad/s]", "leader age [s]", "rx/s", "tx/s", "status"):
            table.add_column(column, justify="left" if column in ("vehicle", "host (pid)", "leader age [s]", "status") else "right")
        with self._lock:
            for name, s in self.vehicles.items():
                ages = ", ".join(f"{lead} {age:.2f}" for lead, age in s.leader_age.items())
                table.add_row(name, s.host, f"{s.formation_error:.4g}", f"{s.command[0]:.3f}", f"{s.command[1]:.3f}", ages,
                              f"{s.rx_rate:.0f}", f"{s.tx_rate:.0f}", s.status)
        return table
