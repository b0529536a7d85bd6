"""Reading a fleet log back as time series.

Works on logs of ``fleet sim`` and of the distributed ``fleet up`` alike:
per vehicle, its ``pose`` messages are the time base and the latest ``cmd``
and ``refvel`` at or before each pose (as-of join) complete the row.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from bus import keys
from bus.codec import decode
from bus.messages import Event, Heartbeat, LinkReport
from fleet.analysis.links import LinkRow, LinkTally, Restart
from fleet.config import FleetConfig
from fleet.core.reference import ReferenceState
from fleet.log import open_reader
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
from fleet.log.reader import LogRecord
from fleet.log.series import StoredSeries

Array = NDArray[np.float64]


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
    log = open_reader(path)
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
    topics: list[keys.Topic | None] = []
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
        decoded = decode_columns(kind, [found.data[p] for p in positions.tolist()])
        positions = positions[decoded.index]
        per_kind[kind] = (channel_vertex.take(found.channel[positions]), decoded)
        if kind in ("pose", "refvel"):
            owner = per_kind[kind][0]
            for vertex_index, rows in _groups(owner):
                tally.add_sent(vertex_names[vertex_index], kind, found.log_time[positions[rows]], decoded.boot[rows], decoded.seq[rows],
                               decoded.t[rows] if kind == "pose" else None)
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
