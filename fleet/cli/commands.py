"""The ``fleet`` command line: a thin layer over the library.

Each command loads its input once, calls library functions and prints.
Exit codes: 0 success; 1 a valid input whose result is negative (not
certified, diverged); 2 invalid input (the message names the field).
"""

from __future__ import annotations

import csv
import json
import re
from pathlib import Path
from collections.abc import Callable
from typing import Optional, TypeVar

import numpy as np
import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn
from rich.table import Table

from fleet.config import ConfigError, FleetConfig, load_config
from fleet.core.control import Coupling
from fleet.log.reader import LogError

# plain click help: typer's rich panels label every flag "<bool>", as if it took a value
app = typer.Typer(add_completion=False, no_args_is_help=True, rich_markup_mode=None,
                  help="Decentralized formation tracking of unicycle fleets (Fang & Antsaklis). Exit codes: 0 success; "
                       "1 a valid input whose result is negative (not certified, diverged, a process failed); "
                       "2 invalid input (the message names what); 130 stopped by Ctrl-C.")
console = Console()
if not console.is_terminal:  # files and pipes: wide tables instead of 80 columns
    console = Console(width=200)
errors = Console(stderr=True)

INVALID = 2
NEGATIVE = 1
SUMMARY_ABOVE = 20  # vehicles; bigger fleets get the worst ten and aggregates unless --all
WORST = 10
T = TypeVar("T")


def _version(value: bool) -> None:
    if value:
        from importlib.metadata import version

        typer.echo(f"fleet {version('fleet')}")
        raise typer.Exit()


@app.callback()
def _main(
    show_version: bool = typer.Option(False, "--version", callback=_version, is_eager=True, help="Print the version and exit."),
) -> None:
    """Options of every command."""


def _fail(message: str, code: int = INVALID) -> typer.Exit:
    errors.print(f"[bold red]error:[/] {message}", highlight=False, soft_wrap=True)
    return typer.Exit(code)


def _endpoint(flag: str, text: Optional[str]) -> Optional[str]:
    """`text` if it is a Zenoh endpoint (``tcp/HOST:PORT``), else exit 2 naming `flag`."""
    from fleet.config import ENDPOINT_PATTERN

    if text is not None and re.match(ENDPOINT_PATTERN, text) is None:
        hint = f" (tcp/{text}?)" if re.match(r"^[^/]+:\d+$", text) else ""
        raise _fail(f"{flag} {text!r}: expected an endpoint PROTOCOL/ADDRESS such as tcp/127.0.0.1:7447{hint}")
    return text


RUNS = "runs"  # where a run's log goes when --out is not given
STATUS_EVERY = 5.0  # s between fleet up's status lines without a terminal


def _every(seconds: float, action: Callable[[], None]) -> Callable[[], None]:
    """A tick that runs `action` at once, then at most once every `seconds`."""
    import time

    last = [-float("inf")]

    def tick() -> None:
        now = time.monotonic()
        if now - last[0] >= seconds:
            last[0] = now
            action()

    return tick


def _new_log(out: Optional[Path], config: FleetConfig, force: bool) -> Path:
    """The log a run writes: `out`, refused (exit 2) if it exists without `force` or its folder does not; without
    `out` a new name that says what and when, under :data:`RUNS`."""
    if out is None:
        from datetime import datetime

        stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
        folder = Path(RUNS)
        folder.mkdir(exist_ok=True)
        out, k = folder / f"{config.run.name}-{stamp}.mcap", 2
        while out.exists():
            out, k = folder / f"{config.run.name}-{stamp}-{k}.mcap", k + 1
        return out
    _writable("--out", out)
    from fleet.log.reader import check_not_locked

    try:
        check_not_locked(out)  # a run writing it now: that, not --force, is the answer
    except LogError as error:
        raise _fail(str(error)) from None
    if out.exists() and not force:
        raise _fail(f"--out {out}: exists; refusing to overwrite it (--force replaces it, or give another --out)")
    return out


def _writable(flag: str, path: Path) -> None:
    """Exit 2 naming `flag` unless `path` can be a file written here: its folder exists, and it is no folder itself."""
    if path.is_dir():
        raise _fail(f"{flag} {path}: a folder, not a file")
    if not path.parent.is_dir():
        raise _fail(f"{flag} {path}: no folder {path.parent} (make it first)")


def _config(path: Path) -> FleetConfig:
    try:
        return load_config(path)
    except ConfigError as error:
        raise _fail(str(error)) from None


@app.command()
def check(config_path: Path = typer.Argument(..., metavar="CONFIG", help="Fleet config (TOML).")) -> None:
    """Graph facts, mu2(-L_G), the stability certificate per vehicle and the PE verdict.

    Exits 0 when certified, 1 when valid but not certified, 2 when invalid.
    """
    from fleet.checking import check_config

    config = _config(config_path)
    result = check_config(config)
    ctrl = config.controller
    graph = config.graph
    console.print(f"[bold]{config.run.name}[/]: {graph.n_vehicles} vehicles, {len(graph.edges)} edges, reference '{graph.reference}' ({config.reference.kind})")
    law = "basic FTC (13)" if ctrl.law == "basic" else f"consensus FTC (15), coupling = {ctrl.coupling.value}, estimator = {ctrl.estimator.value}"
    console.print(f"law: {law}; c1 = {ctrl.c1:g}, c2 = {ctrl.c2:g}")
    if config.feedforward == "setpoint":
        console.print("feedforward: each setpoint's own motion (body-frame edges: the places turn with their leaders)", highlight=False)
    table = Table(title="formation graph")
    for column in ("vehicle", "leaders", "depth", "in-degree d_i"):
        table.add_column(escape(column))
    degree = graph.in_degree()
    for i, name in enumerate(graph.vehicles):
        table.add_row(name, ", ".join(graph.leaders(name)), str(graph.depth[i]), f"{degree[i]:g}")
    console.print(table)
    console.print(f"Laplacian L_G (rows/cols {', '.join(graph.vertex_names)}):")
    console.print(np.array2string(graph.laplacian(), precision=3, suppress_small=True), highlight=False)
    cert = result.certificate
    console.print(f"mu2(-L_G) = {cert.mu2:g}")
    kanayama = ctrl.tracking == "kanayama"
    if kanayama:
        console.print(
            f"tracking law: Kanayama et al. (1990), {ctrl.law} form: needs v_r >= v_min > 0 over the run "
            f"(here v_min = {cert.v_min:g} m/s{', the slowest place of the turning formation' if config.graph.has_body_frame else ''}), "
            "not omega_r persistently exciting", highlight=False)
    elif ctrl.law == "consensus":
        c_min = min(ctrl.c1, ctrl.c2)
        console.print(
            f"printed bound (21): min(c1, c2) = {c_min:g} > mu2 = {cert.mu2:g}: {'holds' if cert.printed_bound_holds else 'fails'} "
            f"[dim](a sign slip: it holds for any positive gains)[/]"
        )
        if ctrl.coupling is Coupling.PAPER:
            console.print(
                f"corrected bound: min(c1, c2) = {c_min:g} > -mu2 = {-cert.mu2:g}: {'holds' if cert.corrected_bound_holds else 'fails'}"
            )
        else:
            console.print("corrected bound: none needed: the diffusive coupling is stable for any c1, c2 > 0")
    console.print("[bold]certificate[/] " + ("(Kanayama's Lyapunov function, with the coupling)" if kanayama else "(Theorem 4, corrected)")
                  + ", per vehicle:")
    for v in cert.vehicles:
        verdict = "[green]certified[/]" if v.certified else "[red]NOT certified[/]"
        console.print(f"  {v.name}: {verdict}: {v.reason}", highlight=False, soft_wrap=True)
    pe = result.excitation
    if kanayama:
        verdict = ("holds" if pe.holds else "fails") + " (not needed by Kanayama's law)"
    else:
        verdict = "holds" if pe.holds else "[yellow]FAILS[/]: the cross-track error y_e need not converge"
    console.print(
        f"persistence of excitation (8): min over the run of ∫ω_r² over {pe.window:g} s windows = {pe.min_integral:.4g} rad²/s "
        f"(k = {pe.threshold:g}): {verdict}"
    )
    if result.formation_spacing is not None:
        safety = config.safety.params
        console.print(f"safety: min_distance R = {safety.min_distance:g} m, look-ahead {safety.lookahead:g} m, sensing range "
                      f"{safety.sensing_range:g} m; the formation's closest pair: {result.formation_spacing:.4g} m", highlight=False)
    for warning in result.warnings:
        errors.print(f"[yellow]warning:[/] {warning}", highlight=False, soft_wrap=True)
    for violation in result.limit_violations:
        errors.print(f"[bold red]beyond the limits:[/] {violation}", highlight=False, soft_wrap=True)
    if result.limit_violations:
        raise typer.Exit(NEGATIVE)
    if not cert.certified:
        names = ", ".join(v.name for v in cert.failing)
        errors.print(f"[bold red]not certified:[/] {names}", highlight=False)
        raise typer.Exit(NEGATIVE)
    console.print("[bold green]certified[/]")


@app.command()
def sim(
    config_path: Path = typer.Argument(..., metavar="CONFIG", help="Fleet config (TOML)."),
    out: Optional[Path] = typer.Option(None, "--out", "-o", help=f"MCAP log to write (default: {RUNS}/NAME-YYYYmmdd-HHMMSS.mcap)."),
    force: bool = typer.Option(False, "--force", help="Replace the --out log if it exists (else the run is refused)."),
    duration: Optional[float] = typer.Option(None, "--duration", help="Simulated seconds (default: run.duration)."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar."),
    show_all: bool = typer.Option(False, "--all", help=f"Report every vehicle (above {SUMMARY_ABOVE}: the worst {WORST} and aggregates)."),
) -> None:
    """Run the closed loop in-process (deterministic) and write an MCAP log."""
    from fleet.checking import check_config
    from fleet.sim.writer_process import LogWriterDied
    from fleet.sim.to_log import simulate_to_log
    from fleet.sim.simulator import SimulationDiverged

    config = _config(config_path)
    try:
        config = config.with_duration(duration)
    except ConfigError as error:
        raise _fail(f"--duration: {error}") from None
    out = _new_log(out, config, force)
    result = check_config(config)
    if not result.certificate.certified:
        names = ", ".join(f"{v.name} ({v.reason})" for v in result.certificate.failing)
        errors.print(f"[yellow]warning:[/] not certified, expect divergence: {names}", highlight=False, soft_wrap=True)
    if not result.excitation.holds and config.controller.tracking == "paper":
        errors.print("[yellow]warning:[/] ω_r is not persistently exciting (8): y_e need not converge "
                     "(tracking = \"kanayama\" does not need it)", highlight=False)
    for warning in result.warnings:
        errors.print(f"[yellow]warning:[/] {warning}", highlight=False, soft_wrap=True)
    try:
        with Progress(TextColumn("simulating"), BarColumn(), TextColumn("{task.fields[t]} s"), TimeRemainingColumn(),
                      console=errors, disable=quiet, transient=True) as bar:
            task = bar.add_task("sim", total=1.0, t="0")
            sim_run = simulate_to_log(
                config, out, lambda k, n: bar.update(task, completed=k / n, t=f"{k * config.run.dt:.1f}")
            )
    except SimulationDiverged as error:
        errors.print(f"[bold red]{error}[/]; the log {out} holds everything up to then", highlight=False)
        raise typer.Exit(NEGATIVE) from None
    except LogError as error:  # the file is being written by a run
        raise _fail(str(error)) from None
    except (LogWriterDied, OSError) as error:  # the log's writing process killed, the disk full
        errors.print(f"[bold red]the log {out} could not be written:[/] {error}", highlight=False, soft_wrap=True)
        raise typer.Exit(NEGATIVE) from None
    console.print(f"wrote {out} ({sim_run.simulation.steps} steps of {config.run.dt:g} s, {sim_run.simulation.n} vehicles)")
    _print_report(sim_run.run, str(out), show_all)  # the log's contents, kept while writing it: not read back
    from fleet.analysis import divergence

    diverged = divergence(sim_run.run)
    if diverged is not None:
        errors.print(f"[bold red]{diverged.sentence(config.run.divergence)}[/]; the log {out} holds the whole run", highlight=False,
                     soft_wrap=True)
        raise typer.Exit(NEGATIVE)


def _load(path: Path, velocities: bool = True):  # -> RunLog
    from fleet.analysis import load_run

    run = _reading(path, lambda: load_run(path, velocities=velocities))
    _warn_integrity(run.integrity, path)
    return run


def _warn_integrity(integrity, path: Path) -> None:  # integrity: LogIntegrity | None
    """One warning where a log is cut or damaged, saying where."""
    warning = integrity.warning(path) if integrity is not None else None
    if warning is not None:
        errors.print(f"[yellow]warning:[/] {warning}", highlight=False, soft_wrap=True)


def _integrity(path: Path):  # -> LogIntegrity
    """The log's state, read apart from its contents (``fleet info``, ``fleet replay``)."""
    from fleet.log.integrity import complete, integrity_of
    from fleet.log.reader import check_chunks, read_config, scan_log

    config = _reading(path, lambda: read_config(path))
    whole = _reading(path, lambda: check_chunks(path))
    return complete(config, whole.last_ns, simulated=False) if whole is not None else _reading(path, lambda: integrity_of(scan_log(path), config))


def _log_config(path: Path) -> FleetConfig:
    from fleet.log.reader import read_config

    return _reading(path, lambda: read_config(path))


def _reading(path: Path, read: Callable[[], T]) -> T:
    """`read()` of the log at `path`, its failures as one clear line (exit 2)."""
    try:
        return read()
    except FileNotFoundError:
        raise _fail(f"{path}: no such file") from None
    except IsADirectoryError:
        raise _fail(f"{path}: a directory, not a log (an .mcap file)") from None
    except (LogError, ConfigError) as error:
        text = str(error)
        raise _fail(text if text.startswith(str(path)) else f"{path}: {text}") from None


def _foxglove_address(text: str) -> tuple[str, int]:
    from agents.foxglove_view import parse_address

    try:
        return parse_address(text)
    except ValueError as error:
        raise _fail(str(error)) from None


def _port_free(host: str, port: int) -> None:
    """Refuse, naming it, an address something already listens on (else its process would fail later)."""
    import socket

    if port == 0:
        return
    with socket.socket() as probe:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            probe.bind((host, port))
        except OSError as error:
            raise _fail(f"--foxglove {host}:{port}: cannot listen there ({error.strerror})") from None


def _secured_line(secured: dict[str, bool]) -> str:
    plain = sorted(name for name, ok in secured.items() if not ok)
    if not plain:
        return f"secured: every process heard ({len(secured)}) authenticated (fleet secrets)"
    if len(plain) == len(secured):
        return "secured: no (no process authenticated; see fleet secrets)"
    return f"secured: partly: {', '.join(plain)} did not authenticate"


def _print_approaches(run, show_all: bool) -> None:  # run: RunLog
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


def _print_report(run, label: str, show_all: bool = False) -> None:  # run: RunLog
    from fleet.analysis import fault_windows
    from fleet.analysis import report as run_report

    if run.secured:
        console.print(_secured_line(run.secured), highlight=False)
    if run.completeness is not None:
        console.print(_completeness_line(run.completeness), highlight=False, soft_wrap=True)
    finished = [event for event in run.events if event.what == "finished" and not event.vehicle]
    if finished:  # a runtime's log: how the world kept its schedule
        console.print(_world_line(finished[-1].detail), highlight=False, soft_wrap=True)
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
        _print_saturation(run)
    if run.config.safety is not None:
        _print_approaches(run, show_all)
    _print_links(run.links, show_all)
    for window in fault_windows(run):
        during = ", ".join(f"{k} {v:.3g}" for k, v in window.during_max.items())
        after = ", ".join(f"{k} {v:.3g}" for k, v in window.after_max.items())
        console.print(f"blackout {window.link} {window.start:g}-{window.end:g} s: max formation error during: {during}; in the 5 s after: {after} m")


def _print_saturation(run) -> None:  # run: RunLog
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


def _world_line(detail: str) -> str:
    """The world's word on its schedule (its ``finished`` event), and what to do if its ticks came late."""
    late = re.search(r"late ticks (\d+) of", detail)
    hint = ""
    if late and int(late.group(1)) > 0 and not detail.endswith("real-time"):
        hint = ("; its ticks came late: on a machine short of CPU, fleet up --world-rt-priority N keeps them on time "
                "(README: The world in real time)")
    return f"world: {detail}{hint}"


def _completeness_line(completeness) -> str:  # completeness: LogCompleteness
    """What the log holds of what its senders numbered, and where it lacks most."""
    c = completeness
    line = (f"log: {c.held} of the {c.expected} messages its senders numbered ({c.held_pct:.2f} %) on {c.streams} streams"
            + (f", {c.duplicates} held twice" if c.duplicates else ""))
    if not c.gaps:
        return line + ": none missing"
    worst = ", ".join(f"{gap.topic} {gap.missing}" for gap in c.gaps[:3])
    return line + f"; {c.missing} missing on {len(c.gaps)} of them (the most: {worst}), never recorded"


def _print_links(links, show_all: bool) -> None:  # links: tuple of LinkRow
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


@app.command()
def report(
    log: Path = typer.Argument(..., metavar="RUN.mcap", help="A fleet log."),
    as_json: bool = typer.Option(False, "--json", help="Machine-readable output (every vehicle and link)."),
    show_all: bool = typer.Option(False, "--all", help=f"Every vehicle and link (above {SUMMARY_ABOVE} vehicles: the worst {WORST} and aggregates)."),
) -> None:
    """Formation error per vehicle (final, max over the last 10 %)."""
    from fleet.analysis import report as run_report

    run = _load(log, velocities=False)
    if as_json:
        from fleet.analysis import closest_approaches, fault_windows, safety_events, saturated_time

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
    _print_report(run, str(log), show_all)


@app.command()
def info(
    log: Path = typer.Argument(..., metavar="RUN.mcap", help="A fleet log."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON instead of text."),
) -> None:
    """What a log holds, as ros2 bag info and mcap info say: run, duration, time range, messages per topic, how the run
    ended, and the log's integrity (complete, cut or damaged, with every range lost)."""
    from fleet.log.integrity import how_it_ended, integrity_of
    from fleet.log.reader import read_config, scan_log

    config = _reading(log, lambda: read_config(log))
    found = _reading(log, lambda: scan_log(log))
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
    console.print(f"duration {config.run.duration:g} s configured; log time {_span(first, last)}; "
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


def _span(first: Optional[float], last: Optional[float]) -> str:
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
        raise _fail(f"{run}: no folder of process logs {folder} (fleet up writes one beside its log)")
    found = process_logs.files(folder, tuple(names or ()))
    if not found:
        raise _fail(f"{folder}: no process log" + (f" of {', '.join(names)}" if names else ""))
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
    csv_path: Path = typer.Option(..., "--csv", help="CSV file to write."),
) -> None:
    """One CSV row per vehicle (the reference included) per logged instant."""
    from fleet.analysis import CSV_COLUMNS, csv_rows

    _writable("--csv", csv_path)
    run = _load(log)
    with open(csv_path, "w", newline="") as stream:
        writer = csv.writer(stream)
        writer.writerow(CSV_COLUMNS)
        count = 0
        for row in csv_rows(run):
            writer.writerow(row)
            count += 1
    console.print(f"wrote {csv_path} ({count} rows)")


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
        raise _fail(f"--out {out}: unknown figure format '{out.suffix}' (use one of {', '.join('.' + f for f in formats)})")
    _writable("--out", out)
    run = _load(log)
    if scene:
        plot_scene(run, out, at)
    else:
        plot_run(run, out)
    console.print(f"wrote {out}")


@app.command("foxglove-layout")
def foxglove_layout(
    config_path: Path = typer.Argument(..., metavar="CONFIG", help="Fleet config (TOML)."),
    out: Path = typer.Option(Path("foxglove-layout.json"), "--out", "-o", help="Layout file to write."),
) -> None:
    """A Foxglove layout for this config's runs: the 3D panel, error, latency and loss plots (import it in Foxglove)."""
    from fleet.foxglove.layout import layout_json

    _writable("--out", out)
    out.write_text(layout_json(_config(config_path)))
    console.print(f"wrote {out} (Foxglove: Layouts, Import from file)")


def _with_fault_flags(config: FleetConfig, delay: list[str], jitter: list[str], drop: list[str], blackout: list[str]) -> FleetConfig:
    from bus.faults import parse_fault_flags

    try:
        return config.with_faults(parse_fault_flags(delay, jitter, drop, blackout))
    except (ValueError, ConfigError) as error:
        raise _fail(str(error)) from None


DELAY_HELP = "Inject a delay on a link, e.g. 'v2->v1=200ms' (simulated time; repeatable; '*' allowed)."
JITTER_HELP = "Uniform jitter on a link's delay, e.g. 'v2->v1=20ms'."
DROP_HELP = "Drop probability on a link, e.g. 'v2->v1=0.3'."
BLACKOUT_HELP = "A link down from T1 to T2 (simulated s), e.g. 'v2->v1=10:15'."


@app.command()
def replay(
    log: Path = typer.Argument(..., metavar="RUN.mcap", help="A log of fleet up."),
    check_only: bool = typer.Option(False, "--check", help="Re-execute every decision offline and report the deviation."),
    speed: float = typer.Option(1.0, "--speed", help="Replay pace (republishing)."),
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

    _warn_integrity(_integrity(log), log)
    if foxglove is not None and not check_only:
        from agents.foxglove_view import serve_log

        host, port = _foxglove_address(foxglove)
        if speed <= 0:
            raise _fail(f"--speed must be > 0, got {speed}")
        _log_config(log)  # a fleet log, readable
        _port_free(host, port)
        try:
            count = serve_log(log, host, port, speed, on_started=lambda bound: console.print(
                f"serving {log} to Foxglove at ws://{host}:{bound} (open it in Foxglove: Open connection, Foxglove WebSocket)"))
        except ValueError as error:
            raise _fail(str(error)) from None
        console.print(f"served {count} messages from {log}")
        return

    if check_only:
        results = _reading(log, lambda: check(log))
        if not any(r.decisions for r in results):
            raise _fail("no decision records in this log (a log of fleet sim has none): nothing to check")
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
            raise _fail(f"replay deviates: max {worst:.3g}", NEGATIVE)
        if missing:  # not a deviation: the recorder did not hear some inputs, those decisions are unchecked
            errors.print(f"[yellow]warning:[/] {missing} decisions not checked: the log lacks an input they used", highlight=False)
            console.print(f"every decision with its inputs in the log reproduced exactly ({missing} lacked an input)")
            return
        console.print("every decision reproduced exactly from the log")
        return
    if speed <= 0:
        raise _fail(f"--speed must be > 0, got {speed}")
    from bus.settings import settings_for
    from bus.zenoh_bus import ZenohBus

    config = _log_config(log)
    from fleet.cli.keyboard import space_toggles

    try:
        with ZenohBus(settings_for(config.bus, "world", hub=hub)) as bus, space_toggles(
                lambda paused: errors.print("paused (space resumes)" if paused else "resumed", highlight=False)) as paused:
            if paused.active:
                errors.print("space pauses and resumes; Ctrl-C stops", highlight=False)
            count = republish(log, bus, speed, [t.strip() for t in topics.split(",")] if topics else (), start=start, loop=loop,
                              paused=paused)
    except KeyboardInterrupt:
        raise typer.Exit(130) from None
    console.print(f"republished {count} messages from {log}" + (f" from {start:g} s on" if start else ""))


def _bus_options(config: FleetConfig, role: str, hub: Optional[str], connect: list[str], listen: list[str], mode: Optional[str] = None):
    from bus.settings import settings_for

    _endpoint("--hub", hub)
    for flag, endpoints in (("--connect", connect), ("--listen", listen)):
        for endpoint in endpoints:
            _endpoint(flag, endpoint)
    bus = config.bus if mode is None else config.bus.model_copy(update={"mode": mode})
    return settings_for(bus, role, connect=connect, listen=listen, hub=hub)


@app.command()
def agent(
    role: str = typer.Argument(..., help="world | reference | vehicle | recorder | foxglove"),
    config_path: Path = typer.Argument(..., metavar="CONFIG", help="Fleet config (TOML)."),
    vehicle: Optional[str] = typer.Option(None, "--vehicle", help="Which vehicle (role vehicle)."),
    hub: Optional[str] = typer.Option(None, "--hub", help="Endpoint of the world (peers) or router (clients); default bus.hub."),
    connect: list[str] = typer.Option([], "--connect", help="Extra Zenoh endpoint to connect to (repeatable)."),
    listen: list[str] = typer.Option([], "--listen", help="Zenoh endpoint to listen on (repeatable)."),
    mode: Optional[str] = typer.Option(None, "--mode", help="peer | client (default bus.mode)."),
    out: Path = typer.Option(Path("run.mcap"), "--out", help="Log to write (role recorder)."),
    speed: float = typer.Option(1.0, "--speed", help="Simulated seconds per wall second (role world)."),
    duration: Optional[float] = typer.Option(None, "--duration", help="Simulated seconds (role world)."),
    start_timeout: float = typer.Option(30.0, "--start-timeout", help="Seconds the world waits for the fleet's heartbeats."),
    wait_for_recorder: bool = typer.Option(False, "--wait-for-recorder", help="The world starts once a recorder has heard everyone."),
    instance: Optional[int] = typer.Option(None, "--instance", help="Run instance id shared by the run's processes (default: the world makes one, the others take the world's)."),
    clock_offset: float = typer.Option(0.0, "--clock-offset", hidden=True, help="Test only: shift this process's wall clock by S seconds."),
    secrets_dir: Optional[Path] = typer.Option(None, "--secrets", help="A fleet secrets folder: connect with this process's own credentials."),
    delay: list[str] = typer.Option([], "--delay", help=DELAY_HELP),
    jitter: list[str] = typer.Option([], "--jitter", help=JITTER_HELP),
    drop: list[str] = typer.Option([], "--drop", help=DROP_HELP),
    blackout: list[str] = typer.Option([], "--blackout", help=BLACKOUT_HELP),
    foxglove: Optional[str] = typer.Option(None, "--foxglove", metavar="[HOST:]PORT", help="Where to serve (role foxglove; default 127.0.0.1:8765)."),
    nice: int = typer.Option(0, "--nice", help="Lower this process's CPU priority by 0 to 19 (as nice(1))."),
    rt_priority: int = typer.Option(0, "--rt-priority", help="Run this process as SCHED_FIFO at priority 1 to 99 (as chrt -f; needs root, CAP_SYS_NICE or ulimit -r). Meant for the world."),
) -> None:
    """Run one process of the fleet by hand, on this or any host."""
    from agents.process import run_role

    config = _with_fault_flags(_config(config_path), delay, jitter, drop, blackout)
    try:  # every process knows the run's duration: the recorder logs the config that ran
        config = config.with_duration(duration)
    except ConfigError as error:
        raise _fail(f"--duration: {error}") from None
    foxglove_address = _foxglove_address(foxglove) if foxglove is not None else None
    if speed <= 0:
        raise _fail(f"--speed must be > 0, got {speed}")
    if mode not in (None, "peer", "client"):
        raise _fail(f"--mode must be peer or client, got {mode!r}")
    if instance is not None and instance <= 0:
        raise _fail(f"--instance must be > 0, got {instance}")
    from bus.base import BusError
    from fleet.log.reader import LogLocked

    try:
        if secrets_dir is not None:
            from bus.settings import from_secrets
            from fleet.deploy.secrets import load

            settings = from_secrets(load(secrets_dir, str(vehicle) if role == "vehicle" and vehicle else
                                         (config.reference.name if role == "reference" else role)))
        else:
            from dataclasses import replace

            # a client gives up on its router within the start timeout, not Zenoh's own 15 s
            settings = replace(_bus_options(config, role, hub, connect, listen, mode), connect_timeout=min(15.0, start_timeout))
        result = run_role(role, config, settings, vehicle, out, speed, duration, start_timeout, wait_for_recorder, instance,
                          clock_offset, foxglove_address, nice, rt_priority)
    except (ValueError, BusError, LogLocked) as error:  # SecretsError is a ValueError
        raise _fail(str(error)) from None
    errors.print(result.summary, highlight=False, soft_wrap=True)  # one line, however long: logs are grepped
    if result.code != 0:
        raise typer.Exit(result.code)


@app.command()
def router(
    config_path: Optional[Path] = typer.Argument(None, metavar="[CONFIG]", help="Fleet config (for bus.hub)."),
    hub: Optional[str] = typer.Option(None, "--hub", help="Endpoint to listen on (default bus.hub or tcp/127.0.0.1:7447)."),
    listen: list[str] = typer.Option([], "--listen", help="More endpoints to listen on, e.g. tcp/0.0.0.0:7447."),
    until_end: bool = typer.Option(False, "--until-end", help="End once the world of CONFIG's run has finished (docker-compose)."),
    instance: Optional[int] = typer.Option(None, "--instance", help="With --until-end: the run instance to follow (default: the first world heard)."),
    secrets_dir: Optional[Path] = typer.Option(None, "--secrets", help="A fleet secrets folder: authentication and the access-control list."),
) -> None:
    """Run a Zenoh router, for clients and for agents spread over several hosts."""
    from agents.routing import run_router
    from bus.base import BusError
    from bus.settings import settings_for
    from fleet.config import BusConfig

    if until_end and config_path is None:
        raise _fail("--until-end needs CONFIG (whose run to follow)")
    _endpoint("--hub", hub)
    for endpoint in listen:
        _endpoint("--listen", endpoint)
    config = _config(config_path) if config_path is not None else None
    settings = settings_for(config.bus if config is not None else BusConfig(), "router", listen=listen, hub=hub)
    if secrets_dir is not None:
        from bus.settings import from_secrets
        from fleet.deploy.secrets import ROUTER_FILE, SecretsError, load

        try:
            settings = from_secrets(load(secrets_dir, ROUTER_FILE.removesuffix(".json5")))
        except SecretsError as error:
            raise _fail(str(error)) from None
    try:
        run_router(settings, config if until_end else None, instance, say=lambda text: errors.print(text, highlight=False))
    except BusError as error:
        raise _fail(str(error)) from None


@app.command()
def up(
    config_path: Path = typer.Argument(..., metavar="CONFIG", help="Fleet config (TOML)."),
    duration: Optional[float] = typer.Option(None, "--duration", help="Simulated seconds (default: run.duration)."),
    speed: float = typer.Option(1.0, "--speed", help="Simulated seconds per wall second."),
    out: Optional[Path] = typer.Option(None, "--out", "-o", help=f"MCAP log the recorder writes (default: {RUNS}/NAME-YYYYmmdd-HHMMSS.mcap)."),
    force: bool = typer.Option(False, "--force", help="Replace the --out log if it exists (else the run is refused)."),
    only: Optional[str] = typer.Option(None, "--only", help="Start only these roles or vehicles, comma-separated (the rest run elsewhere)."),
    hub: Optional[str] = typer.Option(None, "--hub", help="Override bus.hub."),
    connect: list[str] = typer.Option([], "--connect", help="Extra endpoint every process connects to (repeatable)."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No live table."),
    json_status: bool = typer.Option(False, "--json-status", help=f"A JSON line of the run's status every few seconds ({'{'}run, t, processes_up, vehicles{'}'}), instead of the table."),
    delay: list[str] = typer.Option([], "--delay", help=DELAY_HELP),
    jitter: list[str] = typer.Option([], "--jitter", help=JITTER_HELP),
    drop: list[str] = typer.Option([], "--drop", help=DROP_HELP),
    blackout: list[str] = typer.Option([], "--blackout", help=BLACKOUT_HELP),
    restart: int = typer.Option(3, "--restarts", help="How often a killed vehicle, or a router started here, is restarted (0: never)."),
    start_timeout: Optional[float] = typer.Option(None, "--start-timeout", help="Seconds the processes wait for each other (default 30 + 2 per vehicle)."),
    vehicle_nice: int = typer.Option(0, "--vehicle-nice", help="Lower the vehicles' CPU priority by 0 to 19: on an overloaded machine the world, router and recorder keep up (see the README's scale figures)."),
    world_rt_priority: int = typer.Option(0, "--world-rt-priority", help="Run the world as SCHED_FIFO at priority 1 to 99, so that its ticks keep time on an overloaded machine (needs root, CAP_SYS_NICE or ulimit -r; see the README's scale figures)."),
    clock_offset: list[str] = typer.Option([], "--clock-offset", hidden=True, help="Test only: NAME=S shifts that process's wall clock by S seconds."),
    secrets_dir: Optional[Path] = typer.Option(None, "--secrets", help="A fleet secrets folder: a router with its access-control list, every process with its own credentials."),
    foxglove: Optional[str] = typer.Option(None, "--foxglove", metavar="[HOST:]PORT",
                                           help="Serve the run live to Foxglove (WebSocket) at [HOST:]PORT, e.g. 8765 (host 127.0.0.1)."),
) -> None:
    """Start the fleet as separate OS processes over Zenoh, with a live status table."""
    from rich.live import Live

    from agents.launcher import default_log_dir, plan
    from agents.launcher import up as launch
    from agents.status import StatusBoard
    from bus import keys
    from bus.zenoh_bus import ZenohBus

    config = _with_fault_flags(_config(config_path), delay, jitter, drop, blackout)
    _endpoint("--hub", hub)
    for endpoint in connect:
        _endpoint("--connect", endpoint)
    if hub is not None and secrets_dir is not None:
        raise _fail(f"--hub {hub}: a run with --secrets goes through the router its folder was made for; leave --hub out")
    foxglove_at = None
    if foxglove is not None:
        host, port = _foxglove_address(foxglove)
        _port_free(host, port)
        foxglove_at = f"{host}:{port}"
    watcher_settings = None
    if secrets_dir is not None:  # through the router of the secrets folder, each process with its own file
        from bus.settings import from_secrets
        from fleet.deploy.secrets import SecretsError, load, processes

        try:
            for name in processes(config):
                if name != keys.FOXGLOVE or foxglove_at is not None:
                    load(secrets_dir, name)  # every file is there and readable, before anything starts
            router_hub = load(secrets_dir, "router")["listen"]["endpoints"][0]
            watcher_settings = from_secrets(load(secrets_dir, keys.LAUNCHER))
        except SecretsError as error:
            raise _fail(str(error)) from None
        except (KeyError, IndexError):
            raise _fail(f"{secrets_dir}/router.json5: no listen endpoint (run fleet secrets)") from None
        config = config.model_copy(update={"bus": config.bus.model_copy(update={"mode": "client", "hub": router_hub})})
        hub = router_hub
    if speed <= 0:
        raise _fail(f"--speed must be > 0, got {speed}")
    if restart < 0:
        raise _fail(f"--restarts must be >= 0, got {restart}")
    from agents.scheduling import check_nice, check_rt_priority

    try:
        check_nice(vehicle_nice, "--vehicle-nice")
    except ValueError as error:
        raise _fail(str(error)) from None
    try:
        config = config.with_duration(duration)
    except ConfigError as error:
        raise _fail(f"--duration: {error}") from None
    fault_args = [f"--{flag}={value}" for flag, values in (("delay", delay), ("jitter", jitter), ("drop", drop), ("blackout", blackout)) for value in values]
    offsets: dict[str, float] = {}
    for text in clock_offset:
        name, _, seconds = text.partition("=")
        try:
            offsets[name.strip()] = float(seconds)
        except ValueError:
            raise _fail(f"--clock-offset {text!r}: expected NAME=SECONDS") from None
    roles = None
    if only:
        roles = {part.strip() for part in only.split(",") if part.strip()}
        known = {"router", "recorder", "foxglove", "reference", "vehicle", "world", config.reference.name, *config.graph.vehicles}
        unknown = sorted(roles - known)
        if unknown:
            raise _fail(f"--only: unknown role or vehicle {', '.join(unknown)} (known: {', '.join(sorted(known))})")
    if world_rt_priority:
        if roles is not None and "world" not in roles:
            raise _fail(f"--world-rt-priority: the world does not run here (--only {only})")
        try:
            check_rt_priority(world_rt_priority, "--world-rt-priority")
        except ValueError as error:
            raise _fail(str(error)) from None
    if hub is None and roles is None and secrets_dir is None and "hub" not in config.bus.model_fields_set:
        # a whole run on this machine: its own free loopback port, so that two runs at once do not meet
        from bus.settings import free_loopback_endpoint

        hub = free_loopback_endpoint()
    if roles is None or "recorder" in roles:
        out = _new_log(out, config, force)
    elif out is None:
        out = Path("run.mcap")  # written where the recorder runs; only the process logs' folder is named after it here
    log_dir = default_log_dir(out)
    from agents.launcher import LaunchRefused
    from agents.process import new_instance

    # a subset of a run started elsewhere takes that run's instance from its world
    instance = new_instance() if roles is None or "world" in roles else None
    if start_timeout is not None and not start_timeout > 0:
        raise _fail(f"--start-timeout must be > 0, got {start_timeout}")
    children = plan(config, config_path, out, log_dir, speed, config.run.duration, hub, roles, tuple(connect), tuple(fault_args),
                    instance, start_timeout, secrets_dir, foxglove_at)
    for child in children:
        if child.name in offsets and child.role != "router":
            child.argv += ["--clock-offset", repr(offsets[child.name])]
        if child.role == "vehicle" and vehicle_nice:
            child.argv += ["--nice", str(vehicle_nice)]
        if child.role == "world" and world_rt_priority:
            child.argv += ["--rt-priority", str(world_rt_priority)]
    try:
        run_lock = _refuse_conflicts(config, children, out, log_dir, hub)
    except LaunchRefused as error:
        raise _fail(str(error)) from None
    board = StatusBoard(config, instance, tuple(c.name for c in children if c.role != "router"), speed)
    watchers: list[ZenohBus] = []

    def watch() -> None:  # the launcher's own session, for the live table (after the router is up)
        watcher = ZenohBus(watcher_settings or _bus_options(config, keys.LAUNCHER, hub, connect, []))
        watchers.append(watcher)
        for key in board.subscriptions():
            watcher.subscribe(key, board.on_message)

    console.print(f"starting {len(children)} processes ({', '.join(c.name for c in children)}); their output in {log_dir}/ "
                  f"(fleet logs {out} -f follows it, each line prefixed with its process)", highlight=False, soft_wrap=True)
    try:
        done = lambda: board.world_finished  # noqa: E731 - a remote world's end, for subset runs
        if quiet:
            result = launch(children, world_done=done, after_router=watch, restarts=restart, say=errors.print)
        elif json_status or not console.is_terminal:  # a log or a pipe: a status line every few seconds
            result = launch(children, tick=_every(STATUS_EVERY, lambda: print(json.dumps(board.status()) if json_status else board.status_line(),
                                                                                flush=True)),
                            world_done=done, after_router=watch, restarts=restart, say=errors.print)
        else:
            with Live(board.table(console.width), console=console, refresh_per_second=4) as live:
                result = launch(children, tick=lambda: live.update(board.table(live.console.width)), world_done=done, after_router=watch,
                                restarts=restart, say=live.console.print)
    finally:
        for watcher in watchers:
            watcher.close()
        run_lock.release()
    if not json_status:
        console.print(board.table(console.width))
    if secrets_dir is not None:
        denied = _access_denials(log_dir)
        what = "; ".join(f"{user} {message} on {key} ({count})" for (user, message, key), count in sorted(denied.items())[:5])
        console.print(f"access control: {sum(denied.values())} messages denied by the router"
                      + (f": {what} (all in {log_dir}/router*.log)" if denied else ""), highlight=False)
    if result.code != 0:
        raise _fail(result.message, NEGATIVE if result.code == 1 else result.code)
    if "recorder" in {c.role for c in children}:
        console.print(f"{result.message}: log {out}")
        _print_report(_load(out, velocities=False), str(out))
    else:
        console.print(f"{result.message}: the log is written where the recorder runs")


def _access_denials(log_dir: Path) -> dict[tuple[str, str, str], int]:
    """Messages the router's access control denied, from its logs (`fleet router --secrets` logs them)."""
    from fleet.deploy.secrets import denials

    counts: dict[tuple[str, str, str], int] = {}
    for path in sorted(log_dir.glob("router*.log")):
        for what, count in denials(path.read_text(errors="replace").splitlines()).items():
            counts[what] = counts.get(what, 0) + count
    return counts


def _refuse_conflicts(config: FleetConfig, children, out: Path, log_dir: Path, hub: Optional[str]):  # -> RunDirLock
    """Refuse, before anything starts, a run that would harm another: its log, its folder or its port taken."""
    from agents.launcher import LaunchRefused, RunDirLock
    from bus.settings import listen_conflict
    from fleet.log.reader import LogLocked, check_not_locked

    roles = {c.role for c in children}
    if "recorder" in roles:
        try:
            check_not_locked(out)
        except LogLocked as error:
            raise LaunchRefused(str(error)) from None
    listens = ("router" in roles) if config.bus.mode == "client" else ("world" in roles)
    if listens:
        conflict = listen_conflict(hub or config.bus.hub)
        if conflict:
            raise LaunchRefused(conflict)
    return RunDirLock(log_dir)


@app.command("secrets")
def secrets_command(
    config_path: Path = typer.Argument(..., metavar="CONFIG", help="Fleet config (TOML)."),
    hub: str = typer.Option(..., "--hub", help="The endpoint clients reach the router at: tcp/HOST:PORT or tls/HOST:PORT."),
    out: Path = typer.Option(..., "--out", help="Folder to write (0700; every file 0600)."),
    force: bool = typer.Option(False, "--force", help="Replace the credentials already in --out (every process then needs the new ones)."),
) -> None:
    """Credentials and a default-deny access-control list generated from the formation graph."""
    from fleet.deploy.secrets import SecretsError, processes, write_secrets

    config = _config(config_path)
    _endpoint("--hub", hub)
    if out.is_dir() and any(out.iterdir()) and not force:
        raise _fail(f"--out {out}: already holds credentials; refusing to replace them (--force does, and every process then needs the "
                    "new files)")
    try:
        written = write_secrets(config, hub, out)
    except SecretsError as error:
        raise _fail(str(error)) from None
    console.print(f"wrote {len(written)} files to {out}/: router.json5 and users.txt for the router, a client config for each of "
                  f"{', '.join(processes(config))}{'; a CA and the router certificate' if hub.startswith('tls/') else ''}")


@app.command()
def compose(
    config_path: Path = typer.Argument(..., metavar="CONFIG", help="Fleet config (TOML)."),
    out: Optional[Path] = typer.Option(None, "--out", "-o", help="Write here instead of standard output."),
    secrets_dir: Optional[Path] = typer.Option(None, "--secrets", help="A fleet secrets folder made for --hub tcp/router:7447 (or tls/): each service gets its own files as compose secrets."),
) -> None:
    """A docker-compose file running CONFIG as one service per process plus a Zenoh router."""
    from fleet.deploy.compose import compose_yaml

    config = _config(config_path)
    if secrets_dir is not None and not (secrets_dir / "router.json5").exists():
        raise _fail(f"--secrets {secrets_dir}: no router.json5 (make it with fleet secrets CONFIG --hub tcp/router:7447 --out DIR)")
    text = compose_yaml(config, config_path, secrets_dir.resolve() if secrets_dir is not None else None)
    if out is None:
        typer.echo(text, nl=False)
    else:
        out.write_text(text)
        console.print(f"wrote {out}")


def main() -> None:  # pragma: no cover - console entry
    app()


if __name__ == "__main__":  # pragma: no cover
    app()
