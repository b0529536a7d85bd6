"""The live status of a running fleet, from what the launcher hears on the bus.

Per vehicle: formation error (from its broadcast pose and the reference model
at the same simulated time), its command, the age of each leader's latest
sample and messages per second (from its heartbeat).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
from pydantic import ValidationError
from rich.table import Table

from bus import keys
from bus.messages import Clock as ClockMessage
from bus.messages import Command, Heartbeat, Pose, decode, header_instance
from fleet.config import FleetConfig

# kinds every vehicle sends at its control rate: kept raw as they come, decoded only when the table is drawn
# (at N = 100 and 20 Hz, decoding each of them took the launcher 4 to 22 % of a core, for a table drawn 4 times a second)
LATEST_ONLY = ("pose", "cmd")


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

    Poses and commands are kept raw, the latest of each vehicle, and decoded
    when :meth:`table` draws them; heartbeats and the world clock as they come.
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
        self._latest: dict[tuple[str, str], bytes] = {}  # (vehicle, kind) -> the latest raw pose or command
        # a run has a few keys per process: parse each once (bounded, so that junk keys cannot grow it)
        self._parse_key = lru_cache(maxsize=1 << 12)(keys.parse)

    def subscriptions(self) -> tuple[str, ...]:
        return (keys.of_kind(self.run, "pose"), keys.of_kind(self.run, "cmd"), keys.heartbeats(self.run), keys.world_clock(self.run))

    def on_message(self, key: str, payload: bytes) -> None:
        try:
            topic = self._parse_key(key)
        except ValueError:
            return
        if topic.kind in LATEST_ONLY:
            if topic.vehicle not in self.vehicles:
                return
            try:
                instance = header_instance(payload)
            except ValidationError:
                return
            if self.instance is None or instance == self.instance:  # else another run of the same name
                with self._lock:
                    self._latest[(topic.vehicle, topic.kind)] = payload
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

    def _absorb(self) -> None:
        """Decode the latest raw poses and commands into the statuses (under the lock)."""
        latest, self._latest = self._latest, {}
        for (vehicle, kind), payload in latest.items():
            try:
                message = decode(kind, payload)
            except ValueError:  # a malformed body behind a readable header
                continue
            self._apply(vehicle, message)

    def _apply(self, vehicle: str, message: object) -> None:
        """One decoded message of `vehicle` into its status (under the lock)."""
        status = self.vehicles.get(vehicle)
        if status is None:
            return
        if isinstance(message, Pose):
            ref = self.config.reference_model.state(message.header.t)
            status.t = message.header.t
            if self._body_frame:  # the formation turns: compose it once per instant, for every vehicle's pose of it
                if self._places is None or self._places[0] != message.header.t:
                    self._places = (message.header.t, self.config.graph.formation_positions(ref.pose, ref.refvel)[0])
                place = self._places[1][self.config.graph.index(vehicle)]
                status.formation_error = float(np.hypot(place[0] - message.x, place[1] - message.y))
            else:
                ox, oy = self._offsets[vehicle]
                status.formation_error = float(np.hypot(ref.x[0] + ox - message.x, ref.y[0] + oy - message.y))
        elif isinstance(message, Command):
            status.command = (message.v, message.omega)
        elif isinstance(message, Heartbeat):
            status.leader_age = dict(message.leader_age)
            status.rx_rate, status.tx_rate, status.status = message.rx_rate, message.tx_rate, message.status
            status.host = f"{message.host} ({message.pid})" if message.host else ""
            status.secured = message.secured

    def table(self) -> Table:
        with self._lock:
            self._absorb()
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
