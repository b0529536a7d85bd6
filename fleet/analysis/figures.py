"""The figures of merit of a run: formation errors, divergence, closest approaches, saturation, fault windows, link-lost
intervals, CSV rows."""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np

from bus.messages import Event
from fleet.analysis.links import FaultWindow
from fleet.analysis.run_log import RunLog

CSV_COLUMNS = ("t", "vehicle", "x", "y", "theta", "v", "omega", "xe", "ye", "thetae", "vr_hat", "omegar_hat")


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
                (float(s.t[k]), order, name, *s.pose[k].tolist(), *s.command[k].tolist(), *s.error[k].tolist(), *s.refvel[k].tolist())
            )
    rows.sort(key=lambda row: (row[0], row[1]))
    for row in rows:
        yield (row[0],) + row[2:]


def saturated_time(run_log: RunLog) -> dict[str, float]:
    """Seconds each vehicle's law asked for more than its actuator limits (its ``saturated`` events), every vehicle listed."""
    total = dict.fromkeys(run_log.vehicles, 0.0)
    for name, start, end in _open_intervals(run_log, "saturated", "unsaturated", lambda event: event.vehicle):
        if name in total:
            total[name] += end - start
    return total


SAFETY_EVENTS = ("safety_infeasible", "safety_stalled")


def safety_events(run_log: RunLog) -> dict[str, dict[str, int]]:
    """Per vehicle, how often its filter found no command that kept every neighbour clear, and how often it stalled."""
    counts = {name: dict.fromkeys(SAFETY_EVENTS, 0) for name in run_log.vehicles}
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
