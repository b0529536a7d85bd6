"""Reading a fleet log back as time series, and the figures of merit.

Works on logs of ``fleet sim`` and of the distributed ``fleet up`` alike:
per vehicle, its ``pose`` messages are the time base and the latest ``cmd``
and ``refvel`` at or before each pose (as-of join) complete the row.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from bus import keys
from bus.messages import DecisionRecord, Event, Heartbeat, LinkReport, decode
from fleet.config import FleetConfig
from fleet.core.reference import ReferenceState
from fleet.log.columns import Columns, decode_columns
from fleet.log.completeness import LogCompleteness, log_completeness
from fleet.log.integrity import (
    LogIntegrity,
    how_it_ended,
    integrity_of,
    integrity_with_clock,
    sim_time,
    world_clock,
)
from fleet.log.integrity import complete as complete_integrity
from fleet.log.reader import LogReader, LogRecord
from fleet.log.series import StoredSeries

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
    # what the log holds of what its senders numbered (logs read from their messages; None: a simulator's
    # stored series, whole by construction)
    completeness: LogCompleteness | None = None
    integrity: LogIntegrity | None = None  # complete, cut or damaged, and what was lost (None: not checked)
    restarts: tuple[Restart, ...] = ()  # processes that came back as new incarnations (logs of fleet up)
    ended: tuple[bool, str] | None = None  # whether the run ended normally, and how, in words (None: not known)
    # the reference's state and the body-frame formation at the last sample times asked for: a simulator's
    # vehicles share their times, so they are made once, not once per vehicle (the state: 0.09 s of 1000);
    # only the last is kept, as a fleet up log's vehicles each have their own times
    _at_times: dict[bytes, tuple[ReferenceState, Array | None]] = field(default_factory=dict, repr=False, compare=False)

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
        reference evaluated exactly at the vehicle's own sample times; with
        body-frame edges, the turning formation of
        :meth:`~fleet.core.graph.FormationGraph.formation_positions`.

        Returns
        -------
        t, error : ndarray, shape (K,)
            Times (s) and errors (m).
        """
        graph = self.config.graph
        s = self.series[vehicle]
        key = s.t.tobytes()
        known = self._at_times.get(key)
        if known is None:
            state = self.config.reference_model.state(s.t)
            known = (state, graph.formation_positions(state.pose, state.refvel) if graph.has_body_frame else None)
            self._at_times.clear()
            self._at_times[key] = known
        ref, places = known
        if places is not None:
            place = places[:, graph.index(vehicle)]
            return s.t, np.hypot(place[:, 0] - s.pose[:, 0], place[:, 1] - s.pose[:, 1])
        offset = graph.formation_offsets()[graph.index(vehicle)]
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


_SERIES_KINDS = ("pose", "cmd", "refvel")


def load_run(path: str | Path, velocities: bool = True, stored: bool = True) -> RunLog:
    """Read a fleet log into per-vehicle :class:`Series`, in one pass over the file.

    A simulator's log also stores its series as columns (:mod:`fleet.log.series`):
    those are read instead of the messages, the same numbers.

    Parameters
    ----------
    velocities : bool
        Also read the ``cmd`` and ``refvel`` topics into ``Series.command`` and
        ``Series.refvel``; without them (what ``fleet report`` needs) only the
        poses and the small topics are decoded (and ``refvel`` when the log has
        link reports, for their sent counts), and the columns not read are NaN.
        Every message's header counts for :attr:`RunLog.completeness` either way.
    stored : bool
        Use a simulator's stored series where the log has them (False: always
        the messages).
    """
    log = LogReader(path)
    config = log.config()
    names = set(config.graph.vertex_names)
    columns = log.stored_series() if stored else None
    if columns is not None and set(columns.names) == names:
        run = run_from_series(config, columns, velocities)  # a simulator's log: its columns, no message decoded
        # the columns are checked by their own CRC; the messages' state too, by the chunks' (a scan only if one fails)
        whole = log.chunk_integrity()
        integrity = complete_integrity(config, whole.last_ns, simulated=True) if whole is not None else integrity_of(log.scan(), config)
        return replace(run, integrity=integrity)
    # every message is scanned (the log's completeness counts them all); without velocities the commands
    # are not decoded (a third of a big log); refvel is kept for link reports
    found = log.scan()
    topics = []
    for name in found.topics:
        try:
            topics.append(keys.parse(name))
        except ValueError:
            topics.append(None)  # not a fleet key: skipped, as iter_records skips it
    has_link_reports = any(topic is not None and topic.kind == LinkReport.kind for topic in topics)
    # the series' kinds are decoded in bulk (refvel also feeds the link table's sent counts)
    bulk = {"pose"} | ({"cmd", "refvel"} if velocities else set()) | ({"refvel"} if has_link_reports else set())
    vertex_names = sorted(names)
    vertex = {name: index for index, name in enumerate(vertex_names)}
    channel_kind = np.array([_SERIES_KINDS.index(t.kind) if t is not None and t.kind in bulk and t.vehicle in names else -1
                             for t in topics], dtype=np.intp)
    channel_vertex = np.array([vertex[t.vehicle] if t is not None and t.vehicle in names else -1 for t in topics], dtype=np.intp)
    message_kind = channel_kind.take(found.channel) if len(found) else np.zeros(0, dtype=np.intp)
    tally = LinkTally()
    events: list[Event] = []
    secured: dict[str, bool] = {}
    small_channel = np.array([t is not None and t.kind not in _SERIES_KINDS for t in topics], dtype=bool)
    small = small_channel.take(found.channel) if len(found) else np.zeros(0, dtype=bool)
    for position in np.flatnonzero(small).tolist():  # the small topics, message by message
        topic = topics[found.channel[position]]
        try:
            m = decode(topic.kind, found.data[position])
        except ValueError:
            continue
        record = LogRecord(found.topics[found.channel[position]], topic.kind, topic.vehicle,
                           int(found.log_time[position]), int(found.publish_time[position]), m)
        tally.add(record)
        if isinstance(m, Heartbeat) and topic.vehicle is not None:
            secured[topic.vehicle] = m.secured
        elif isinstance(m, Event):
            events.append(m)
    per_kind: dict[str, tuple[NDArray[np.intp], Columns]] = {}
    for kind in sorted(bulk):
        positions = np.flatnonzero(message_kind == _SERIES_KINDS.index(kind))
        columns = decode_columns(kind, [found.data[p] for p in positions.tolist()])
        positions = positions[columns.index]
        per_kind[kind] = (channel_vertex.take(found.channel[positions]), columns)
        if kind in ("pose", "refvel"):
            owner = per_kind[kind][0]
            for vertex_index, rows in _groups(owner):
                tally.add_sent(vertex_names[vertex_index], kind, found.log_time[positions[rows]], columns.boot[rows], columns.seq[rows],
                               columns.t[rows] if kind == "pose" else None)
    series: dict[str, Series] = {}
    pose_owner, pose = per_kind["pose"]
    velocity_rows = {kind: dict(_groups(per_kind[kind][0])) for kind in ("cmd", "refvel") if kind in per_kind}
    for vertex_index, rows in _groups(pose_owner):
        name = vertex_names[vertex_index]
        order = rows[np.argsort(pose.t[rows], kind="stable")]
        t = pose.t[order]
        refvel = _velocity_as_of(t, per_kind.get("refvel"), velocity_rows.get("refvel", {}).get(vertex_index))
        if name == config.reference.name:
            command = refvel.copy()
        else:
            command = _velocity_as_of(t, per_kind.get("cmd"), velocity_rows.get("cmd", {}).get(vertex_index))
        series[name] = Series(t, pose.values[order, 0:3], pose.values[order, 3:6], command, refvel)
    clock = world_clock(found, config)
    integrity = integrity_with_clock(found, config, clock)
    return RunLog(config, series, tuple(sorted(events, key=lambda e: e.header.t)), tally.rows(), secured,
                  completeness=log_completeness(found.topics, found.channel, found.data), integrity=integrity,
                  restarts=tally.restarts(lambda log_ns: sim_time(log_ns, clock)), ended=how_it_ended(found, config, integrity))


def run_from_series(config: FleetConfig, stored: StoredSeries, velocities: bool = True) -> RunLog:
    """The :class:`RunLog` of a simulator's series: what :func:`load_run` reads from its messages, to the bit.

    Without `velocities`, ``command`` and ``refvel`` are NaN, as :func:`load_run` leaves them
    when it does not read those topics.
    """
    series: dict[str, Series] = {}
    for name, i in sorted((name, i) for i, name in enumerate(stored.names)):  # load_run's order: by name
        if velocities:
            command, refvel = stored.command[i], stored.refvel[i]
        else:
            command = refvel = np.full((stored.t.size, 2), np.nan)
        series[name] = Series(stored.t, stored.pose[i], stored.error[i], command.copy(), refvel.copy())
    events: list[Event] = []
    for payload in stored.events:
        try:
            message = decode("event", payload)
        except ValueError:
            continue  # as load_run skips a message that fails validation
        if isinstance(message, Event):
            events.append(message)
    return RunLog(config, series, tuple(sorted(events, key=lambda e: e.header.t)))


def _groups(owner: NDArray[np.intp]) -> list[tuple[int, NDArray[np.intp]]]:
    """``(value, positions)`` for each value of `owner` (positions in order), one sort for all."""
    order = np.argsort(owner, kind="stable")
    values, starts = np.unique(owner[order], return_index=True)
    return list(zip(values.tolist(), np.split(order, starts[1:])))


def _velocity_as_of(t: Array, kind: tuple[NDArray[np.intp], Columns] | None, rows: NDArray[np.intp] | None) -> Array:
    """The first two columns of a vertex's cmd or refvel messages as of each time of `t`; NaN without any."""
    if kind is None or rows is None:
        return np.full((t.size, 2), np.nan)
    columns = kind[1]
    return _as_of(t, columns.t[rows], columns.values[rows, :2])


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


@dataclass(frozen=True)
class Divergence:
    """The first vehicle whose formation error passed ``run.divergence``."""

    vehicle: str
    t: float  # s: the first logged instant beyond the bound
    error: float  # m: its error then
    worst: float  # m: its largest error over the run

    def sentence(self, bound: float) -> str:
        return (f"diverged: {self.vehicle}'s formation error passed run.divergence = {bound:g} m at t = {self.t:g} s "
                f"({self.error:.3g} m; {self.worst:.3g} m at its worst)")


def divergence(run: RunLog) -> Divergence | None:
    """Where a vehicle's formation error first exceeds the config's ``run.divergence`` (None: nowhere)."""
    bound = run.config.run.divergence
    first: Divergence | None = None
    for name in run.vehicles:
        t, err = run.formation_error(name)
        beyond = np.flatnonzero(~(err <= bound))  # NaN counts as beyond
        if beyond.size and (first is None or t[beyond[0]] < first.t):
            finite = err[np.isfinite(err)]
            first = Divergence(name, float(t[beyond[0]]), float(err[beyond[0]]), float(finite.max()) if finite.size else float("inf"))
    return first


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

    ``sent`` is what the leader sent over the span the follower listened (its
    link reports' accepted and lost, by sequence number, summed over the
    follower's incarnations): messages before the follower first heard the
    leader, after its last report, or while the follower itself was down
    (a restart, reported apart) are no loss of the link.
    ``sent_by_leader`` is what the recorder heard the leader publish up to the
    follower's last report; ``longest_gap_s`` is the oldest leader sample any
    of the follower's decisions had to use (simulated s).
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
    sent_by_leader: int = 0

    def as_dict(self) -> dict[str, object]:
        return dict(self.__dict__)


@dataclass(frozen=True)
class Restart:
    """A process of the run that came back as a new incarnation (a new ``boot``)."""

    process: str
    down_from: float  # s of log time: its old incarnation's last heartbeat
    back_at: float  # s of log time: its new incarnation's first
    down_from_t: float | None  # the same in simulated time (None: not known)
    back_at_t: float | None

    @property
    def downtime(self) -> float:
        """s of log time (wall) it was not heard."""
        return self.back_at - self.down_from

    def as_dict(self) -> dict[str, object]:
        return {"process": self.process, "down_from_t": self.down_from_t, "back_at_t": self.back_at_t, "downtime_s": self.downtime}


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
    """Gathers what the per-link table needs (one pass with :func:`load_run`): the small topics
    record by record (:meth:`add`), the leaders' pose and refvel headers as columns (:meth:`add_sent`)."""

    def __init__(self) -> None:
        # (leader, topic) -> parts of (heard at ns, boot, seq), in log-time order
        self._sent_at: dict[tuple[str, str], list[tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]]] = {}
        self._samples: dict[str, list[tuple[NDArray[np.int64], NDArray[np.int64], Array]]] = {}  # leader -> (boot, seq, t)
        self._reports: dict[str, dict[int, tuple[LinkReport, int]]] = {}  # follower -> boot -> latest report, when heard
        self._beats: dict[str, dict[int, list[int]]] = {}  # process -> boot -> log times of its heartbeats
        self._lost_events: dict[tuple[str, str], int] = {}
        self._decisions: list[tuple[str, float, list[tuple[str, int, int]]]] = []

    def add_sent(self, leader: str, topic: str, heard_at: NDArray[np.int64], boot: NDArray[np.int64], seq: NDArray[np.int64],
                 t: Array | None = None) -> None:
        """Messages `leader` sent on `topic` (pose, refvel): when the recorder heard them and their headers;
        for poses also their ``t`` (the decisions' sample ages come from them)."""
        self._sent_at.setdefault((leader, topic), []).append((np.asarray(heard_at), np.asarray(boot), np.asarray(seq)))
        if t is not None:
            self._samples.setdefault(leader, []).append((np.asarray(boot), np.asarray(seq), np.asarray(t)))

    def add(self, record: LogRecord) -> None:
        m = record.message
        if record.kind == "heartbeat" and record.vehicle is not None:
            self.add_sent(record.vehicle, record.kind, np.array([record.log_time]), np.array([m.header.boot]), np.array([m.header.seq]))
            self._beats.setdefault(record.vehicle, {}).setdefault(m.header.boot, []).append(record.log_time)
        elif isinstance(m, LinkReport) and record.vehicle is not None:
            self._reports.setdefault(record.vehicle, {})[m.header.boot] = (m, record.log_time)
        elif isinstance(m, Event) and m.what == "link_lost":
            key = (m.leader, m.vehicle)
            self._lost_events[key] = self._lost_events.get(key, 0) + 1
        elif isinstance(m, DecisionRecord) and record.vehicle is not None and m.used:
            self._decisions.append((record.vehicle, m.header.t, [(u.leader, u.boot, u.pose_seq) for u in m.used]))

    def _sample_times(self) -> dict[tuple[str, int, int], float]:
        """(leader, boot, pose seq) -> t, for the leaders the decisions name."""
        leaders = {leader for _follower, _t, used in self._decisions for leader, _boot, _seq in used}
        times: dict[tuple[str, int, int], float] = {}
        for leader in leaders:
            for boot, seq, t in self._samples.get(leader, []):
                times.update(zip(zip([leader] * t.size, boot.tolist(), seq.tolist()), t.tolist()))
        return times

    def rows(self) -> tuple[LinkRow, ...]:
        if not self._reports:
            return ()
        sample_t = self._sample_times()
        gaps: dict[tuple[str, str], float] = {}
        for follower, t, used in self._decisions:  # after the pass: a sample may be logged after its use
            for leader, boot, seq in used:
                sent = sample_t.get((leader, boot, seq))
                if sent is not None:
                    gaps[(leader, follower)] = max(gaps.get((leader, follower), 0.0), t - sent)
        rows = []
        for follower, by_boot in sorted(self._reports.items()):
            incarnations = [by_boot[boot] for boot in sorted(by_boot)]
            reported_at = max(at for _report, at in incarnations)
            latest = max(incarnations, key=lambda item: item[1])[0]
            for entry in latest.links:
                # the follower's own count over each of its incarnations: what it accepted, and the gaps in the
                # leader's sequence numbers between what it heard
                same = [e for report_msg, _at in incarnations for e in report_msg.links if (e.leader, e.topic) == (entry.leader, entry.topic)]
                accepted, lost = sum(e.accepted for e in same), sum(e.lost for e in same)
                injected = sum(e.injected_drops for e in same)
                total = accepted + lost
                pose = entry.topic == "pose"
                rows.append(LinkRow(
                    leader=entry.leader, follower=follower, topic=entry.topic, sent=total, received=accepted,
                    lost_pct=100.0 * lost / total if total else 0.0,
                    latency_p50_ms=entry.latency_p50_ms, latency_p95_ms=entry.latency_p95_ms, latency_max_ms=entry.latency_max_ms,
                    longest_gap_s=gaps.get((entry.leader, follower), 0.0) if pose else 0.0,
                    link_lost_events=self._lost_events.get((entry.leader, follower), 0) if pose else 0,
                    dropped={**entry.dropped, **({"injected": injected} if injected else {})},
                    sent_by_leader=_sent(self._sent_at.get((entry.leader, entry.topic), []), reported_at),
                ))
        return tuple(rows)

    def restarts(self, to_sim: Callable[[int], float | None]) -> tuple[Restart, ...]:
        """Every process that came back as a new incarnation, with how long it was not heard."""
        found = []
        for process, by_boot in sorted(self._beats.items()):
            spans = sorted((min(times), max(times)) for times in by_boot.values())
            for (_first, last), (first, _end) in zip(spans, spans[1:]):
                found.append(Restart(process, last / 1e9, first / 1e9, to_sim(last), to_sim(first)))
        return tuple(sorted(found, key=lambda r: r.back_at))


def _sent(parts: list[tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]], until: int) -> int:
    """Messages a publisher sent up to `until`: its highest seq + 1 per incarnation (boot), summed."""
    if not parts:
        return 0
    heard_at = np.concatenate([part[0] for part in parts])
    boot = np.concatenate([part[1] for part in parts])
    seq = np.concatenate([part[2] for part in parts])
    before = heard_at <= until
    return sum(int(seq[before & (boot == b)].max()) + 1 for b in np.unique(boot[before]).tolist())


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


def _open_intervals(run_log: RunLog, opens: str, closes: str, label: Callable[[Event], str]) -> list[tuple[str, float, float]]:
    """``(label, start, end)`` of every span between an `opens` event and the next `closes` of the same label
    (the end of the log if none)."""
    end = max((s.t[-1] for s in run_log.series.values()), default=0.0)
    open_since: dict[str, float] = {}
    intervals = []
    for event in run_log.events:
        if event.what == opens:
            open_since.setdefault(label(event), event.header.t)
        elif event.what == closes and label(event) in open_since:
            intervals.append((label(event), open_since.pop(label(event)), event.header.t))
    intervals += [(name, start, end) for name, start in open_since.items()]
    return sorted(intervals, key=lambda item: item[1])


def link_lost_intervals(run_log: RunLog) -> list[tuple[str, float, float]]:
    """``(leader->follower, lost at, restored at)`` from the vehicles' events (end of log if never)."""
    return _open_intervals(run_log, "link_lost", "link_restored", lambda event: f"{event.leader}->{event.vehicle}")


def saturated_time(run_log: RunLog) -> dict[str, float]:
    """Seconds each vehicle's law asked for more than its actuator limits (its ``saturated`` events), every vehicle listed."""
    total = {name: 0.0 for name in run_log.vehicles}
    for name, start, end in _open_intervals(run_log, "saturated", "unsaturated", lambda event: event.vehicle):
        if name in total:
            total[name] += end - start
    return total


SAFETY_EVENTS = ("safety_infeasible", "safety_stalled")


def safety_events(run_log: RunLog) -> dict[str, dict[str, int]]:
    """Per vehicle, how often its filter found no command that kept every neighbour clear, and how often it stalled."""
    counts = {name: {what: 0 for what in SAFETY_EVENTS} for name in run_log.vehicles}
    for event in run_log.events:
        if event.what in SAFETY_EVENTS and event.vehicle in counts:
            counts[event.vehicle][event.what] += 1
    return counts


@dataclass(frozen=True)
class Approach:
    """How close two vehicles came over a run (at the logged instants)."""

    a: str
    b: str
    distance: float  # m
    t: float  # s, when

    def as_dict(self) -> dict[str, object]:
        return {"pair": f"{self.a}-{self.b}", "distance": self.distance, "t": self.t}


def closest_approaches(run: RunLog) -> list[Approach]:
    """Every pair's least distance at the logged instants, closest first.

    Vehicles are compared at the first vehicle's logged times (the others'
    positions interpolated linearly onto them); between logged instants two
    vehicles may come closer, by up to their speed times the log period.
    """
    names = run.vehicles
    if len(names) < 2:
        return []
    base = run.series[names[0]].t
    position = np.stack([
        np.stack([np.interp(base, run.series[name].t, run.series[name].pose[:, k]) for k in (0, 1)], axis=1) for name in names
    ])  # (N, K, 2)
    out = []
    for i in range(len(names)):
        gap = np.hypot(*(position[i + 1:] - position[i][None]).transpose(2, 0, 1))  # (N - i - 1, K)
        for j, row in enumerate(gap, start=i + 1):
            k = int(np.argmin(row))
            out.append(Approach(names[i], names[j], float(row[k]), float(base[k])))
    return sorted(out, key=lambda approach: approach.distance)
