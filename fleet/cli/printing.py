"""How the log commands print a run: the report's tables, the links, the log's integrity."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
from rich.markup import escape
from rich.table import Table

from fleet.cli.common import SUMMARY_ABOVE, WORST, console, errors, reading
from fleet.config import (
    FleetConfig,
)


def load_log(path: Path, velocities: bool = True):  # -> RunLog
    from fleet.analysis import load_run

    run = reading(path, lambda: load_run(path, velocities=velocities))
    warn_integrity(run.integrity, path)
    return run


def warn_integrity(integrity, path: Path) -> None:  # integrity: LogIntegrity | None
    """One warning where a log is cut or damaged, saying where."""
    warning = integrity.warning(path) if integrity is not None else None
    if warning is not None:
        errors.print(f"[yellow]warning:[/] {warning}", highlight=False, soft_wrap=True)


def log_integrity(path: Path):  # -> LogIntegrity
    """The log's state, read apart from its contents (``fleet info``, ``fleet replay``)."""
    from fleet.log import open_reader
    from fleet.log.integrity import complete, integrity_of

    config = reading(path, lambda: open_reader(path).config())
    whole = reading(path, lambda: open_reader(path).chunk_integrity())
    return complete(config, whole.last_ns, simulated=False) if whole is not None else reading(path, lambda: integrity_of(open_reader(path).scan(), config))


def log_config(path: Path) -> FleetConfig:
    from fleet.log import open_reader

    return reading(path, lambda: open_reader(path).config())


def secured_line(secured: dict[str, bool]) -> str:
    plain = sorted(name for name, ok in secured.items() if not ok)
    if not plain:
        return f"secured: every process heard ({len(secured)}) authenticated (fleet secrets)"
    if len(plain) == len(secured):
        return "secured: no (no process authenticated; see fleet secrets)"
    return f"secured: partly: {', '.join(plain)} did not authenticate"


def print_approaches(run, show_all: bool) -> None:  # run: RunLog
    from fleet.analysis import closest_approaches

    safety = run.config.safety
    approaches = closest_approaches(run)
    below = sum(a.distance < safety.min_distance for a in approaches)
    shown = approaches if show_all else approaches[:WORST]
    title = (f"closest approach of {'every pair' if len(shown) == len(approaches) else f'the closest {len(shown)} of {len(approaches)} pairs'}"
             f", min_distance R = {safety.min_distance:g} m: {below} below R")
    table = Table(title=title)
    for column in ("pair", "distance [m]", "distance / R", "at t [s]"):
        table.add_column(escape(column), justify="right")
    for a in shown:
        table.add_row(f"{a.a}-{a.b}", f"{a.distance:.4g}", f"{a.distance / safety.min_distance:.3f}", f"{a.t:.4g}")
    console.print(table)


def print_report(run, label: str, show_all: bool = False) -> None:  # run: RunLog
    from fleet.analysis import fault_windows
    from fleet.analysis import report as run_report

    if run.secured:
        console.print(secured_line(run.secured), highlight=False)
    if run.completeness is not None:
        console.print(completeness_line(run.completeness), highlight=False, soft_wrap=True)
    finished = [event for event in run.events if event.what == "finished" and not event.vehicle]
    if finished:  # a runtime's log: how the world kept its schedule
        console.print(world_line(finished[-1].detail), highlight=False, soft_wrap=True)
    if run.ended is not None and not run.ended[0]:
        errors.print(f"[yellow]the run did not end normally:[/] {run.ended[1]}", highlight=False, soft_wrap=True)
    for restart in run.restarts:
        at = f"sim t {restart.down_from_t:.4g}–{restart.back_at_t:.4g} s" if restart.down_from_t is not None and restart.back_at_t is not None else ""
        console.print(f"restart: {restart.process} was down {restart.downtime:.3g} s (wall) {at}, then came back as a new process; "
                      "its links' loss counts only while it ran", highlight=False, soft_wrap=True)
    rows = run_report(run)
    columns = ("final [m]", "max last 10 % [m]", "final |(x_e, y_e)| [m]", "final |θ_e| [rad]")
    values = [(r.final_formation_error, r.max_formation_error_last_10pct, r.final_tracking_error, r.final_heading_error) for r in rows]
    summarise = len(rows) > SUMMARY_ABOVE and not show_all
    shown = sorted(range(len(rows)), key=lambda i: -values[i][0])[:WORST] if summarise else range(len(rows))
    title = f"formation error, {label}" + (f": the worst {WORST} of {len(rows)} vehicles (--all for every one)" if summarise else "")
    console.print(title, highlight=False, soft_wrap=True)  # a line of its own: a title wrapped to the table's width splits its words
    table = Table()
    for column in ("vehicle",) + columns:
        table.add_column(escape(column), justify="right")
    for i in shown:
        table.add_row(rows[i].name, *(f"{value:.4g}" for value in values[i]))
    console.print(table)
    if summarise:
        table = Table(title=f"over all {len(rows)} vehicles")
        for column in ("",) + columns:
            table.add_column(escape(column), justify="right")
        matrix = np.array(values)
        for name, figure in (("mean", np.mean(matrix, axis=0)), ("median", np.median(matrix, axis=0)),
                             ("p95", np.percentile(matrix, 95, axis=0)), ("max", np.max(matrix, axis=0))):
            table.add_row(name, *(f"{value:.4g}" for value in figure))
        console.print(table)
    if run.config.actuator_limits is not None:
        print_saturation(run)
    if run.config.safety is not None:
        print_approaches(run, show_all)
    print_links(run.links, show_all)
    for window in fault_windows(run):
        during = ", ".join(f"{k} {v:.3g}" for k, v in window.during_max.items())
        after = ", ".join(f"{k} {v:.3g}" for k, v in window.after_max.items())
        console.print(f"blackout {window.link} {window.start:g}-{window.end:g} s: max formation error during: {during}; in the 5 s after: {after} m")


def print_saturation(run) -> None:  # run: RunLog
    """The time each vehicle's law asked for more than its limits, and its safety filter's events."""
    from fleet.analysis import safety_events, saturated_time

    duration = max((s.t[-1] - s.t[0] for s in run.series.values()), default=0.0)
    saturated, events = saturated_time(run), safety_events(run)
    table = Table(title="actuator limits: time saturated")
    for column in ("vehicle", "saturated [s]", "of the run [%]", "no clear command", "stalled"):
        table.add_column(escape(column), justify="right")
    for name in run.vehicles:
        share = 100.0 * saturated[name] / duration if duration > 0 else 0.0
        table.add_row(name, f"{saturated[name]:.3g}", f"{share:.3g}", str(events[name]["safety_infeasible"]),
                      str(events[name]["safety_stalled"]))
    console.print(table)


def world_line(detail: str) -> str:
    """The world's word on its schedule (its ``finished`` event), and what to do if its ticks came late."""
    late = re.search(r"late ticks (\d+) of", detail)
    hint = ""
    if late and int(late.group(1)) > 0 and not detail.endswith("real-time"):
        hint = ("; its ticks came late: on a machine short of CPU, fleet up --world-rt-priority N keeps them on time "
                "(docs/runtime.md: The world in real time)")
    return f"world: {detail}{hint}"


def completeness_line(completeness) -> str:  # completeness: LogCompleteness
    """What the log holds of what its senders numbered, and where it lacks most."""
    c = completeness
    line = (f"log: {c.held} of the {c.expected} messages its senders numbered ({c.held_pct:.2f} %) on {c.streams} streams"
            + (f", {c.duplicates} held twice" if c.duplicates else ""))
    if not c.gaps:
        return line + ": none missing"
    worst = ", ".join(f"{gap.topic} {gap.missing}" for gap in c.gaps[:3])
    return line + f"; {c.missing} missing on {len(c.gaps)} of them (the most: {worst}), never recorded"


def print_links(links, show_all: bool) -> None:  # links: tuple of LinkRow
    if not links:
        return
    summarise = len(links) > 3 * SUMMARY_ABOVE and not show_all
    shown = sorted(links, key=lambda row: (-row.lost_pct, -row.latency_p95_ms))[:WORST] if summarise else links
    title = "links (leader -> follower, as heard by the follower; latency in simulated ms)"
    if summarise:
        title += f": the {WORST} of {len(links)} with the most loss (--all for every one)"
    table = Table(title=title)
    for column in ("link", "topic", "sent", "received", "lost %", "p50", "p95", "max", "longest gap [s]", "lost events", "dropped"):
        table.add_column(escape(column), justify="left" if column in ("link", "topic", "dropped") else "right")
    for row in shown:
        table.add_row(f"{row.leader}->{row.follower}", row.topic, str(row.sent), str(row.received), f"{row.lost_pct:.1f}",
                      f"{row.latency_p50_ms:.1f}", f"{row.latency_p95_ms:.1f}", f"{row.latency_max_ms:.1f}",
                      f"{row.longest_gap_s:.2f}" if row.topic == "pose" else "", str(row.link_lost_events) if row.topic == "pose" else "",
                      ", ".join(f"{k} {v}" for k, v in sorted(row.dropped.items())))
    console.print(table)
    if summarise:
        lost = np.array([row.lost_pct for row in links])
        p95 = np.array([row.latency_p95_ms for row in links])
        console.print(f"over all {len(links)} links: lost % mean {lost.mean():.2f}, max {lost.max():.2f}; "
                      f"p95 latency median {np.median(p95):.1f} ms, max {p95.max():.1f} ms", highlight=False)
