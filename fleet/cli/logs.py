"""Commands on logs: ``report``, ``info``, ``logs``, ``export``, ``plot`` and ``replay``."""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Optional

import numpy as np
import typer
from rich.markup import escape
from rich.table import Table

from fleet import wiring
from fleet.cli.common import (
    NEGATIVE,
    SUMMARY_ABOVE,
    WORST,
    check_endpoint,
    check_port_free,
    check_writable,
    console,
    errors,
    fail,
    foxglove_address,
    positive,
    reading,
)
from fleet.cli.printing import (
    load_log,
    log_config,
    log_integrity,
    print_report,
    warn_integrity,
)

app = typer.Typer()


@app.command()
def report(
    log: Path = typer.Argument(..., metavar="RUN.mcap", help="A fleet log."),
    as_json: bool = typer.Option(False, "--json", help="Machine-readable output (every vehicle and link)."),
    show_all: bool = typer.Option(False, "--all", help=f"Every vehicle and link (above {SUMMARY_ABOVE} vehicles: the worst {WORST} and aggregates)."),
) -> None:
    """Formation error per vehicle (final, max over the last 10 %)."""
    from fleet.analysis import report as run_report

    run = load_log(log, velocities=False)
    if as_json:
        from fleet.analysis import (
            closest_approaches,
            fault_windows,
            safety_events,
            saturated_time,
        )

        rows = run_report(run)
        typer.echo(json.dumps({
            "run": run.config.run.name, "log": str(log), "secured": bool(run.secured) and all(run.secured.values()),
            "vehicles": [r.as_dict() for r in rows],
            "links": [r.as_dict() for r in run.links], "faults": [w.as_dict() for w in fault_windows(run)],
            **({"log_completeness": run.completeness.as_dict()} if run.completeness is not None else {}),
            **({"closest_approach": [a.as_dict() for a in closest_approaches(run)]} if run.config.safety is not None else {}),
            **({"saturated_s": saturated_time(run)} if run.config.actuator_limits is not None else {}),
            **({"integrity": run.integrity.as_dict()} if run.integrity is not None else {}),
            **({"ended_normally": run.ended[0], "ended": run.ended[1]} if run.ended is not None else {}),
            "restarts": [r.as_dict() for r in run.restarts],
            **({"safety_events": safety_events(run)} if run.config.safety is not None else {}),
        }, indent=2))
        return
    print_report(run, str(log), show_all)


@app.command()
def info(
    log: Path = typer.Argument(..., metavar="RUN.mcap", help="A fleet log."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON instead of text."),
) -> None:
    """What a log holds, as ros2 bag info and mcap info say: run, duration, time range, messages per topic, how the run
    ended, and the log's integrity (complete, cut or damaged, with every range lost)."""
    from fleet.log import open_reader
    from fleet.log.integrity import how_it_ended, integrity_of

    config = reading(log, lambda: open_reader(log).config())
    found = reading(log, lambda: open_reader(log).scan())
    integrity = integrity_of(found, config)
    normal, ended = how_it_ended(found, config, integrity)
    counts = np.bincount(found.channel, minlength=len(found.topics)) if len(found) else np.zeros(len(found.topics), dtype=int)
    per_topic = dict(sorted(zip(found.topics, (int(c) for c in counts))))
    first, last = (float(found.log_time.min()) / 1e9, float(found.log_time.max()) / 1e9) if len(found) else (None, None)
    from bus import keys

    kind = "fleet up" if keys.world_clock(config.run.name) in found.topics else "fleet sim"
    if as_json:
        typer.echo(json.dumps({
            "log": str(log), "run": config.run.name, "kind": kind, "size_bytes": log.stat().st_size,
            "duration_s": config.run.duration, "log_time_s": [first, last], "sim_time_s": [0.0 if first is not None else None, integrity.last_sim],
            "messages": len(found), "topics": per_topic, "ended_normally": normal, "ended": ended,
            "integrity": integrity.status, "integrity_detail": integrity.as_dict(),
        }, indent=2))
        return
    console.print(f"[bold]{log}[/]: run '{config.run.name}' ({kind}), {log.stat().st_size / 1e6:.3g} MB", highlight=False)
    console.print(f"duration {config.run.duration:g} s configured; log time {span(first, last)}; "
                  f"sim time to {integrity.last_sim:.4g} s" if integrity.last_sim is not None else "no message read", highlight=False)
    console.print(f"ended: {'normally' if normal else 'NOT normally'}: {ended}", highlight=False)
    verdict = {"complete": "[green]complete[/]", "cut": "[yellow]cut[/]", "damaged": "[red]damaged[/]"}[integrity.status]
    console.print(f"integrity: {verdict}" + (f": {integrity.warning(log)}" if integrity.status != "complete" else ""), highlight=False,
                  soft_wrap=True)
    table = Table(title=f"{len(found)} messages on {len(per_topic)} topics")
    table.add_column("topic")
    table.add_column("messages", justify="right")
    for topic, count in per_topic.items():
        table.add_row(topic, str(count))
    console.print(table)


def span(first: Optional[float], last: Optional[float]) -> str:
    return "none" if first is None or last is None else f"{first:.4f}–{last:.4f} s ({last - first:.4g} s)"


@app.command()
def logs(
    run: Path = typer.Argument(..., metavar="RUN", help="A run's log (RUN.mcap) or its folder of process logs (RUN.logs)."),
    names: list[str] = typer.Argument(None, metavar="[NAME]...", help="Only these processes (e.g. world v1)."),
    follow_on: bool = typer.Option(False, "--follow", "-f", help="Keep printing lines as the processes write them (Ctrl-C ends)."),
) -> None:
    """The output of a run's processes, each line prefixed with its process's name (in colour on a terminal), as ros2 launch
    shows it. fleet up writes them to RUN.logs/NAME.log."""
    from fleet.log import process_logs

    folder = process_logs.log_dir(run)
    if not folder.is_dir():
        raise fail(f"{run}: no folder of process logs {folder} (fleet up writes one beside its log)")
    found = process_logs.files(folder, tuple(names or ()))
    if not found:
        raise fail(f"{folder}: no process log" + (f" of {', '.join(names)}" if names else ""))
    width = max(len(process_logs.process_name(path)) for path in found)
    colours = {process_logs.process_name(path): f"color({1 + k % 14})" for k, path in enumerate(found)}
    source = process_logs.follow(folder, tuple(names or ())) if follow_on else process_logs.lines(folder, tuple(names or ()))
    try:
        for name, line in source:
            prefix = f"[{name}]".ljust(width + 2)
            if console.is_terminal:
                console.print(f"[{colours.get(name, 'white')}]{escape(prefix)}[/] {escape(line)}", highlight=False, soft_wrap=True)
            else:
                typer.echo(f"{prefix} {line}")
    except KeyboardInterrupt:
        raise typer.Exit(0) from None


@app.command()
def export(
    log: Path = typer.Argument(..., metavar="RUN.mcap", help="A fleet log."),
    csv_path: Optional[Path] = typer.Option(None, "--csv", help="CSV file to write."),
    rosbag2: Optional[Path] = typer.Option(None, "--rosbag2", metavar="DIR",
                                           help="A rosbag2 folder to write (MCAP storage, CDR): poses, cmd_vel, /tf, formation errors."),
    frame: str = typer.Option("map", "--frame", help="With --rosbag2: the world frame's name (REP 105)."),
) -> None:
    """One CSV row per vehicle (the reference included) per logged instant; or the run as a rosbag2 for ROS 2 tools."""
    from fleet.analysis import CSV_COLUMNS, csv_rows

    if csv_path is None and rosbag2 is None:
        raise fail("give --csv FILE or --rosbag2 DIR (or both)")
    if csv_path is not None:
        check_writable("--csv", csv_path)
    if rosbag2 is not None:
        if rosbag2.exists():
            raise fail(f"--rosbag2 {rosbag2}: exists (a rosbag2 is a new folder)")
        if not rosbag2.parent.is_dir():
            raise fail(f"--rosbag2 {rosbag2}: no folder {rosbag2.parent} (make it first)")
    if not frame or not frame.replace("_", "a").isalnum():
        raise fail(f"--frame {frame!r}: a frame name is letters, digits and underscores")
    run = load_log(log)
    if csv_path is not None:
        with open(csv_path, "w", newline="") as stream:
            writer = csv.writer(stream)
            writer.writerow(CSV_COLUMNS)
            count = 0
            for row in csv_rows(run):
                writer.writerow(row)
                count += 1
        console.print(f"wrote {csv_path} ({count} rows)")
    if rosbag2 is not None:
        from fleet.analysis.rosbag2 import export_rosbag2

        bag = export_rosbag2(run, rosbag2, frame)
        console.print(f"wrote {rosbag2} ({sum(bag.messages.values())} messages on {len(bag.messages)} topics)")


@app.command()
def plot(
    log: Path = typer.Argument(..., metavar="RUN.mcap", help="A fleet log."),
    out: Path = typer.Option(Path("run.png"), "--out", "-o", help="Figure to write (.png, .svg, .pdf)."),
    scene: bool = typer.Option(False, "--scene", help="Instead: the Foxglove 3D panel's view from above (bodies, setpoints, trails, edges)."),
    at: Optional[float] = typer.Option(None, "--at", help="With --scene: the instant (simulated s; default the end)."),
) -> None:
    """The paper's figures: trajectories and formation, v and ω, formation error (or --scene: what Foxglove shows)."""
    from fleet.plotting import plot_formats, plot_run, plot_scene

    formats = plot_formats()
    if out.suffix.lstrip(".").lower() not in formats:
        raise fail(f"--out {out}: unknown figure format '{out.suffix}' (use one of {', '.join('.' + f for f in formats)})")
    check_writable("--out", out)
    run = load_log(log)
    if scene:
        plot_scene(run, out, at)
    else:
        plot_run(run, out)
    console.print(f"wrote {out}")


@app.command()
def replay(
    log: Path = typer.Argument(..., metavar="RUN.mcap", help="A log of fleet up."),
    check_only: bool = typer.Option(False, "--check", help="Re-execute every decision offline and report the deviation."),
    speed: float = typer.Option(1.0, "--speed", parser=positive, help="Replay pace (republishing), > 0."),
    topics: Optional[str] = typer.Option(None, "--topics", help="Key expressions to republish, comma-separated (e.g. 'fleet/*/r/**')."),
    hub: Optional[str] = typer.Option(None, "--hub", help="Endpoint to listen on for agents (default: the log's bus.hub)."),
    foxglove: Optional[str] = typer.Option(None, "--foxglove", metavar="[HOST:]PORT",
                                           help="Serve the log to Foxglove (WebSocket) at [HOST:]PORT instead of the bus."),
    start: float = typer.Option(0.0, "--start", min=0.0, help="Republish from T seconds into the log (log time)."),
    loop: bool = typer.Option(False, "--loop", help="Republish again from --start after the end, until Ctrl-C."),
) -> None:
    """Republish a log on the bus with its timing, or (--check) re-execute its decisions, or (--foxglove) serve it to Foxglove.

    Republishing on a terminal, the space bar pauses and resumes, as ros2 bag play's does."""
    from fleet.sim.replay import check, republish

    warn_integrity(log_integrity(log), log)
    if foxglove is not None and not check_only:
        from agents.foxglove_view import serve_log

        host, port = foxglove_address(foxglove)
        log_config(log)  # a fleet log, readable
        check_port_free(host, port)
        try:
            count = serve_log(log, host, port, speed, on_started=lambda bound: console.print(
                f"serving {log} to Foxglove at ws://{host}:{bound} (open it in Foxglove: Open connection, Foxglove WebSocket)"))
        except ValueError as error:
            raise fail(str(error)) from None
        console.print(f"served {count} messages from {log}")
        return

    if check_only:
        results = reading(log, lambda: check(log))
        if not any(r.decisions for r in results):
            raise fail("no decision records in this log (a log of fleet sim has none): nothing to check")
        table = Table(title=f"replay --check {log}")
        for column in ("vehicle", "decisions", "re-executed", "waiting", "missing inputs", "max |Δv| [m/s]", "max |Δω| [rad/s]",
                       "max state gap", "modes"):
            table.add_column(escape(column), justify="right" if column not in ("vehicle", "modes") else "left")
        for r in results:
            table.add_row(r.name, str(r.decisions), str(r.checked), str(r.waiting), str(r.missing_inputs), f"{r.max_dv:.3g}",
                          f"{r.max_domega:.3g}", f"{r.max_state_gap:.3g}", ", ".join(f"{k} {v}" for k, v in sorted(r.modes.items())))
        console.print(table)
        worst = max((r.max_deviation for r in results), default=0.0)
        missing = sum(r.missing_inputs for r in results)
        if worst > 1e-9:
            raise fail(f"replay deviates: max {worst:.3g}", NEGATIVE)
        if missing:  # not a deviation: the recorder did not hear some inputs, those decisions are unchecked
            errors.print(f"[yellow]warning:[/] {missing} decisions not checked: the log lacks an input they used", highlight=False)
            console.print(f"every decision with its inputs in the log reproduced exactly ({missing} lacked an input)")
            return
        console.print("every decision reproduced exactly from the log")
        return
    check_endpoint("--hub", hub)
    config = log_config(log)
    from fleet.cli.keyboard import space_toggles

    try:
        with wiring.open_bus(wiring.bus_settings(config.bus, "world", hub=hub)) as bus, space_toggles(
                lambda paused: errors.print("paused (space resumes)" if paused else "resumed", highlight=False)) as paused:
            if paused.active:
                errors.print("space pauses and resumes; Ctrl-C stops", highlight=False)
            count = republish(log, bus, speed, [t.strip() for t in topics.split(",")] if topics else (), start=start, loop=loop,
                              paused=paused)
    except KeyboardInterrupt:
        raise typer.Exit(130) from None
    console.print(f"republished {count} messages from {log}" + (f" from {start:g} s on" if start else ""))
