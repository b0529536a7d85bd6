"""Reading a fleet log back as time series, and the figures of merit.

Works on logs of ``fleet sim`` and of the distributed ``fleet up`` alike:
per vehicle, its ``pose`` messages are the time base and the latest ``cmd``
and ``refvel`` at or before each pose (as-of join) complete the row.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from bus.messages import Command, DecisionRecord, Event, Heartbeat, LinkReport, Pose, RefVel
from fleet.config import FleetConfig
from fleet.logfile import LogRecord, iter_records, read_config

Array = NDArray[np.float64]

CSV_COLUMNS = ("t", "vehicle", "x", "y", "theta", "v", "omega", "xe", "ye", "thetae", "vr_hat", "omegar_hat")


@dataclass(frozen=True)
class Series:
    """One vehicle's logged history; K rows in time order.

    Attributes
    ----------
    t : ndarray, shape (K,)
        Simulated time of each pose, s.
    pose : ndarray, shape (K, 3)
        ``(x, y, theta)``, m, m, rad.
    error : ndarray, shape (K, 3)
        ``(x_e, y_e, theta_e)`` it published (zeros for the reference).
    command : ndarray, shape (K, 2)
        Latest ``(v, omega)`` at each pose (the reference's true velocities);
        NaN before the first one.
    refvel : ndarray, shape (K, 2)
        Latest ``(v_hat_r, omega_hat_r)`` at each pose; NaN before the first.
    """

    t: Array
    pose: Array
    error: Array
    command: Array
    refvel: Array


@dataclass(frozen=True)
class RunLog:
    """A whole log: its config and a :class:`Series` per vehicle and the reference."""

    config: FleetConfig
    series: dict[str, Series]
    events: tuple[Event, ...] = ()
    links: tuple[LinkRow, ...] = ()  # the per-link table (logs of fleet up)
    secured: dict[str, bool] = field(default_factory=dict)  # per process heard: did its session authenticate

    @property
    def vehicles(self) -> tuple[str, ...]:
        return tuple(name for name in self.config.graph.vehicles if name in self.series)

    @property
    def reference(self) -> str:
        return self.config.reference.name

    def formation_error(self, vehicle: str) -> tuple[Array, Array]:
        """Distance from where the formation puts `vehicle` around the reference.

        ``|| p_ref(t) + o_i - p_i(t) ||`` with ``o_i`` from
        :meth:`~fleet.core.graph.FormationGraph.formation_offsets` and the
        reference evaluated exactly at the vehicle's own sample times.

        Returns
        -------
        t, error : ndarray, shape (K,)
            Times (s) and errors (m).
        """
        graph = self.config.graph
        offset = graph.formation_offsets()[graph.index(vehicle)]
        s = self.series[vehicle]
        ref = self.config.reference_model.state(s.t)
        return s.t, np.hypot(ref.x + offset[0] - s.pose[:, 0], ref.y + offset[1] - s.pose[:, 1])


def _as_of(base_t: Array, t: Array, values: Array) -> Array:
    """Latest row of `values` (times `t`) at or before each of `base_t`; NaN where none."""
    out = np.full((base_t.size, values.shape[1]), np.nan)
    if t.size:
        order = np.argsort(t, kind="stable")
        t, values = t[order], values[order]
        index = np.searchsorted(t, base_t, side="right") - 1
        ok = index >= 0
        out[ok] = values[index[ok]]
    return out


def load_run(path: str | Path) -> RunLog:
    """Read a fleet log into per-vehicle :class:`Series`."""
    config = read_config(path)
    names = set(config.graph.vertex_names)
    poses: dict[str, list[tuple[float, ...]]] = {name: [] for name in names}
    cmds: dict[str, list[tuple[float, ...]]] = {name: [] for name in names}
    refvels: dict[str, list[tuple[float, ...]]] = {name: [] for name in names}
    events: list[Event] = []
    tally = LinkTally()
    secured: dict[str, bool] = {}
    for record in iter_records(path):
        tally.add(record)
        name, m = record.vehicle, record.message
        if isinstance(m, Heartbeat) and name is not None:
            secured[name] = m.secured
            continue
        if isinstance(m, Event):
            events.append(m)
            continue
        if name not in names:
            continue
        if isinstance(m, Pose):
            poses[name].append((m.header.t, m.x, m.y, m.theta, m.xe, m.ye, m.thetae))
        elif isinstance(m, Command):
            cmds[name].append((m.header.t, m.v, m.omega))
        elif isinstance(m, RefVel):
            refvels[name].append((m.header.t, m.v_hat, m.omega_hat))
    series: dict[str, Series] = {}
    for name in names:
        if not poses[name]:
            continue
        p = np.array(sorted(poses[name]), dtype=float)
        c = np.array(cmds[name], dtype=float).reshape(-1, 3)
        r = np.array(refvels[name], dtype=float).reshape(-1, 3)
        refvel = _as_of(p[:, 0], r[:, 0], r[:, 1:])
        command = refvel.copy() if name == config.reference.name else _as_of(p[:, 0], c[:, 0], c[:, 1:])
        series[name] = Series(p[:, 0], p[:, 1:4], p[:, 4:7], command, refvel)
    return RunLog(config, series, tuple(sorted(events, key=lambda e: e.header.t)), tally.rows(), secured)


@dataclass(frozen=True)
class VehicleReport:
    """Figures of merit of one vehicle (m, rad)."""

    name: str
    final_formation_error: float
    max_formation_error_last_10pct: float
    final_tracking_error: float
    final_heading_error: float

    def as_dict(self) -> dict[str, float | str]:
        return {
            "name": self.name,
            "final_formation_error": self.final_formation_error,
            "max_formation_error_last_10pct": self.max_formation_error_last_10pct,
            "final_tracking_error": self.final_tracking_error,
            "final_heading_error": self.final_heading_error,
        }


def report(run: RunLog) -> list[VehicleReport]:
    """Formation error per vehicle: final, and max over the last 10 % of the log."""
    rows = []
    for name in run.vehicles:
        t, err = run.formation_error(name)
        s = run.series[name]
        tail = t >= t[-1] - 0.1 * (t[-1] - t[0])
        rows.append(
            VehicleReport(
                name=name,
                final_formation_error=float(err[-1]),
                max_formation_error_last_10pct=float(err[tail].max()),
                final_tracking_error=float(math.hypot(s.error[-1, 0], s.error[-1, 1])),
                final_heading_error=float(abs(s.error[-1, 2])),
            )
        )
    return rows


def csv_rows(run: RunLog) -> Iterator[tuple[float | str, ...]]:
    """Rows of :data:`CSV_COLUMNS`: per logged instant, the reference then each vehicle."""
    names = (run.reference,) + run.vehicles
    rows: list[tuple[float | str, ...]] = []
    for order, name in enumerate(names):
        s = run.series.get(name)
        if s is None:
            continue
        for k in range(s.t.size):
            rows.append(
                (float(s.t[k]), order, name, *s.pose[k].tolist(), *s.command[k].tolist(), *s.error[k].tolist(), *s.refvel[k].tolist())  # type: ignore[arg-type]
            )
    rows.sort(key=lambda row: (row[0], row[1]))
    for row in rows:
        yield (row[0],) + row[2:]


@dataclass(frozen=True)
class LinkRow:
    """One leader topic as heard by one follower, over a whole log.

    ``sent`` is what the recorder heard the leader publish; the rest is the
    follower's final link report; ``longest_gap_s`` is the oldest leader
    sample any of the follower's decisions had to use (simulated s).
    """

    leader: str
    follower: str
    topic: str
    sent: int
    received: int
    lost_pct: float
    latency_p50_ms: float
    latency_p95_ms: float
    latency_max_ms: float
    longest_gap_s: float
    link_lost_events: int
    dropped: dict[str, int]

    def as_dict(self) -> dict[str, object]:
        return dict(self.__dict__)


@dataclass(frozen=True)
class FaultWindow:
    """Formation error of the affected followers during and after one fault interval."""

    link: str
    start: float
    end: float
    during_max: dict[str, float]
    after_max: dict[str, float]

    def as_dict(self) -> dict[str, object]:
        return dict(self.__dict__)


class LinkTally:
    """Gathers, record by record, what the per-link table needs (one pass with :func:`load_run`)."""

    def __init__(self) -> None:
        self._sent_at: dict[tuple[str, str], list[tuple[int, int, int]]] = {}  # (leader, topic) -> (heard at ns, boot, seq)
        self._sample_t: dict[tuple[str, int, int], float] = {}  # (leader, boot, pose seq) -> t
        self._reports: dict[str, tuple[LinkReport, int]] = {}  # follower -> latest report and when it was heard
        self._lost_events: dict[tuple[str, str], int] = {}
        self._decisions: list[tuple[str, float, list[tuple[str, int, int]]]] = []

    def add(self, record: LogRecord) -> None:
        m = record.message
        if record.kind in ("pose", "refvel", "heartbeat") and record.vehicle is not None:
            self._sent_at.setdefault((record.vehicle, record.kind), []).append((record.log_time, m.header.boot, m.header.seq))
            if isinstance(m, Pose):
                self._sample_t[(record.vehicle, m.header.boot, m.header.seq)] = m.header.t
        elif isinstance(m, LinkReport) and record.vehicle is not None:
            self._reports[record.vehicle] = (m, record.log_time)
        elif isinstance(m, Event) and m.what == "link_lost":
            key = (m.leader, m.vehicle)
            self._lost_events[key] = self._lost_events.get(key, 0) + 1
        elif isinstance(m, DecisionRecord) and record.vehicle is not None and m.used:
            self._decisions.append((record.vehicle, m.header.t, [(u.leader, u.boot, u.pose_seq) for u in m.used]))

    def rows(self) -> tuple[LinkRow, ...]:
        gaps: dict[tuple[str, str], float] = {}
        for follower, t, used in self._decisions:  # after the pass: a sample may be logged after its use
            for leader, boot, seq in used:
                sent = self._sample_t.get((leader, boot, seq))
                if sent is not None:
                    gaps[(leader, follower)] = max(gaps.get((leader, follower), 0.0), t - sent)
        rows = []
        for follower, (report_msg, reported_at) in sorted(self._reports.items()):
            for entry in report_msg.links:
                # what the leader sent up to the follower's last report, from its sequence numbers
                # (not the recorder's count, which misses what came before its routes were up)
                total = _sent(self._sent_at.get((entry.leader, entry.topic), []), reported_at)
                pose = entry.topic == "pose"
                rows.append(LinkRow(
                    leader=entry.leader, follower=follower, topic=entry.topic, sent=total, received=entry.accepted,
                    # clamped: a message can reach the follower a hair before the recorder
                    lost_pct=max(0.0, 100.0 * (1.0 - entry.accepted / total)) if total else 0.0,
                    latency_p50_ms=entry.latency_p50_ms, latency_p95_ms=entry.latency_p95_ms, latency_max_ms=entry.latency_max_ms,
                    longest_gap_s=gaps.get((entry.leader, follower), 0.0) if pose else 0.0,
                    link_lost_events=self._lost_events.get((entry.leader, follower), 0) if pose else 0,
                    dropped={**entry.dropped, **({"injected": entry.injected_drops} if entry.injected_drops else {})},
                ))
        return tuple(rows)


def _sent(heard: list[tuple[int, int, int]], until: int) -> int:
    """Messages a publisher sent up to `until`: its highest seq + 1 per incarnation (boot), summed."""
    top: dict[int, int] = {}
    for at, boot, seq in heard:
        if at > until:
            break
        top[boot] = max(top.get(boot, -1), seq)
    return sum(seq + 1 for seq in top.values())


def fault_windows(run_log: RunLog, settle: float = 5.0) -> list[FaultWindow]:
    """Formation error during each blackout, and over `settle` s after it, of its followers."""
    windows = []
    graph = run_log.config.graph
    for fault in run_log.config.faults:
        followers = [v for v in graph.vehicles if any(fault.matches(e.leader, v) for e in graph.incoming(v))]
        for start, end in fault.blackout:
            during, after = {}, {}
            for name in followers:
                t, err = run_log.formation_error(name)
                inside = (t >= start) & (t < end)
                later = (t >= end) & (t < end + settle)
                if inside.any():
                    during[name] = float(err[inside].max())
                if later.any():
                    after[name] = float(err[later].max())
            windows.append(FaultWindow(fault.link, start, end, during, after))
    return windows


def link_lost_intervals(run_log: RunLog) -> list[tuple[str, float, float]]:
    """``(leader->follower, lost at, restored at)`` from the vehicles' events (end of log if never)."""
    end = max((s.t[-1] for s in run_log.series.values()), default=0.0)
    open_since: dict[str, float] = {}
    intervals = []
    for event in run_log.events:
        link = f"{event.leader}->{event.vehicle}"
        if event.what == "link_lost":
            open_since.setdefault(link, event.header.t)
        elif event.what == "link_restored" and link in open_since:
            intervals.append((link, open_since.pop(link), event.header.t))
    intervals += [(link, start, end) for link, start in open_since.items()]
    return sorted(intervals, key=lambda item: item[1])
