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
from rich.markup import escape
from rich.table import Table

from bus import keys
from bus.codec import decode
from bus.messages import Clock as ClockMessage
from bus.messages import Heartbeat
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

    def __init__(self, config: FleetConfig, instance: int | None = None, processes: tuple[str, ...] = (), speed: float = 1.0) -> None:
        self.config = config
        self.instance = instance  # None: any (a subset of a run started elsewhere)
        self.processes = processes  # the processes started here, for "4/6 processes up"
        self.speed = speed
        self.heard: set[str] = set()  # processes whose heartbeat came
        self.run = config.run.name
        graph = config.graph
        self._offsets = dict(zip(graph.vehicles, graph.formation_offsets().tolist()))
        self._body_frame = graph.has_body_frame
        self._places: tuple[float, np.ndarray] | None = None  # the turning formation at the latest pose time: (t, (N, 2))
        self.vehicles = {name: VehicleStatus() for name in graph.vehicles}
        self.world_t = 0.0
        self.world_started = False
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
                self.world_started = True
                self.world_finished = self.world_finished or not message.running
                return
            if topic.vehicle:
                self.heard.add(topic.vehicle)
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

    def progress(self) -> str:
        """``t = 12.3 of 60 s, 24 s left`` once the world runs; ``4/6 processes up`` while the fleet starts."""
        with self._lock:
            started, t, heard = self.world_started, self.world_t, len(self.heard & set(self.processes))
        duration = self.config.run.duration
        if not started:
            return f"starting: {heard}/{len(self.processes)} processes up" if self.processes else "waiting for the world"
        left = max(0.0, duration - t) / self.speed
        return f"t = {t:.1f} of {duration:g} s, {left:.0f} s left"

    def status(self) -> dict[str, object]:
        """The board as one JSON-ready record (``fleet up --json-status``)."""
        with self._lock:
            vehicles = {name: {"t": _finite(s.t), "formation_error": _finite(s.formation_error), "v": _finite(s.command[0]),
                               "omega": _finite(s.command[1]), "leader_age": dict(s.leader_age), "status": s.status}
                        for name, s in self.vehicles.items()}
            started, t, heard = self.world_started, self.world_t, sorted(self.heard & set(self.processes))
        return {"run": self.run, "started": started, "t": t, "duration": self.config.run.duration, "processes_up": heard,
                "processes": list(self.processes), "vehicles": vehicles}

    def status_line(self) -> str:
        """One plain line of the board, for a log or a pipe: progress, then the worst formation error."""
        with self._lock:
            errors = [(s.formation_error, name) for name, s in self.vehicles.items() if np.isfinite(s.formation_error)]
            waiting = [name for name, s in self.vehicles.items() if s.status.startswith("waiting")]
        worst = f"; worst formation error {max(errors)[0]:.3g} m ({max(errors)[1]})" if errors else ""
        return f"{self.run}: {self.progress()}{worst}" + (f"; waiting: {', '.join(waiting)}" if waiting else "")

    # the table's columns, the first that a narrow console drops first (the values are never cut)
    COLUMNS = ("vehicle", "host (pid)", "formation error [m]", "v [m/s]", "ω [rad/s]", "leader age [s]", "rx/s", "tx/s", "status")
    DROP_ORDER = ("host (pid)", "tx/s", "rx/s", "leader age [s]", "v [m/s]", "ω [rad/s]")

    def table(self, width: int | None = None) -> Table:
        """The live table; within `width` columns of text, by dropping whole columns (:attr:`DROP_ORDER`)."""
        with self._lock:
            heard = [s.secured for s in self.vehicles.values() if s.host]
            rows = []
            for name, s in self.vehicles.items():
                ages = ", ".join(f"{lead} {age:.2f}" for lead, age in s.leader_age.items())
                rows.append({"vehicle": name, "host (pid)": s.host, "formation error [m]": _shown(s.formation_error, "{:.4g}"),
                             "v [m/s]": _shown(s.command[0], "{:.3f}"), "ω [rad/s]": _shown(s.command[1], "{:.3f}"),
                             "leader age [s]": ages, "rx/s": f"{s.rx_rate:.0f}", "tx/s": f"{s.tx_rate:.0f}", "status": s.status})
        secured = "secured" if heard and all(heard) else ("NOT secured" if heard else "")
        columns = list(self.COLUMNS)
        if width is not None:
            for dropped in self.DROP_ORDER:
                if _table_width(columns, rows) <= width:
                    break
                columns.remove(dropped)
        table = Table(title=f"{self.run}   {self.progress()}   {secured}".rstrip())
        for column in columns:
            table.add_column(escape(column), justify="left" if column in ("vehicle", "host (pid)", "leader age [s]", "status") else "right",
                             no_wrap=True, overflow="ignore")
        for row in rows:
            table.add_row(*(row[column] for column in columns))
        return table


def _shown(value: float, form: str) -> str:
    """A figure, or a dash where there is none yet (never "nan")."""
    return form.format(value) if np.isfinite(value) else "–"


def _finite(value: float) -> float | None:
    return float(value) if np.isfinite(value) else None


def _table_width(columns: list[str], rows: list[dict[str, str]]) -> int:
    """The text width a rich table of these columns takes: each column's widest cell, padding and borders."""
    widths = [max([len(column)] + [len(row[column]) for row in rows]) for column in columns]
    return sum(widths) + 3 * len(widths) + 1
