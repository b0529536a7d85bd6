"""Commands on a config: ``check`` and ``sim`` (the in-process simulator)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import numpy as np
import typer
from rich.markup import escape
from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn
from rich.table import Table

from fleet.cli.common import (
    NEGATIVE,
    RUNS,
    SUMMARY_ABOVE,
    WORST,
    console,
    errors,
    fail,
    new_log,
    read_config_file,
)
from fleet.cli.printing import print_report
from fleet.config import (
    ConfigError,
    with_duration,
)
from fleet.log.format import LogError

app = typer.Typer()


@app.command()
def check(config_path: Path = typer.Argument(..., metavar="CONFIG", help="Fleet config (TOML).")) -> None:
    """Graph facts, mu2(-L_G), the stability certificate per vehicle and the PE verdict.

    Exits 0 when certified, 1 when valid but not certified, 2 when invalid.
    """
    from fleet.checking import check_config

    config = read_config_file(config_path)
    result = check_config(config)
    graph = config.graph
    console.print(f"[bold]{config.run.name}[/]: {graph.n_vehicles} vehicles, {len(graph.edges)} edges, reference '{graph.reference}' ({config.reference.kind})")
    params = config.law
    law = params.tracking
    console.print(f"law: {law.label(params)}; {law.gains(params)}", highlight=False)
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
    for line in law.conditions(params, cert, graph.has_body_frame):
        console.print(line, highlight=False)
    console.print(f"[bold]certificate[/] ({law.certificate_name}), per vehicle:")
    for v in cert.vehicles:
        verdict = "[green]certified[/]" if v.certified else "[red]NOT certified[/]"
        console.print(f"  {v.name}: {verdict}: {v.reason}", highlight=False, soft_wrap=True)
    pe = result.excitation
    if not law.needs_excitation:
        verdict = ("holds" if pe.holds else "fails") + f" (not needed by {law.label(params)})"
    else:
        verdict = "holds" if pe.holds else "[yellow]FAILS[/]: the cross-track error y_e need not converge"
    console.print(
        f"persistence of excitation (8): min over the run of ∫ω_r² over {pe.window:g} s windows = {pe.min_integral:.4g} rad²/s "
        f"(k = {pe.threshold:g}): {verdict}"
    )
    if result.formation_spacing is not None and config.safety is not None:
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
    from fleet.sim.simulator import SimulationDiverged
    from fleet.sim.to_log import simulate_to_log
    from fleet.sim.writer_process import LogWriterDied

    config = read_config_file(config_path)
    if config.real_vehicles:
        raise fail(f"{config_path}: {config.real_vehicles_text()}, which move in their own time: run the config with fleet up "
                   "(or fleet sitl)")
    try:
        config = with_duration(config, duration)
    except ConfigError as error:
        raise fail(f"--duration: {error}") from None
    out = new_log(out, config, force)
    result = check_config(config)
    if not result.certificate.certified:
        names = ", ".join(f"{v.name} ({v.reason})" for v in result.certificate.failing)
        errors.print(f"[yellow]warning:[/] not certified, expect divergence: {names}", highlight=False, soft_wrap=True)
    if not result.excitation.holds and config.law.tracking.needs_excitation:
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
        raise fail(str(error)) from None
    except (LogWriterDied, OSError) as error:  # the log's writing process killed, the disk full
        errors.print(f"[bold red]the log {out} could not be written:[/] {error}", highlight=False, soft_wrap=True)
        raise typer.Exit(NEGATIVE) from None
    console.print(f"wrote {out} ({sim_run.simulation.steps} steps of {config.run.dt:g} s, {sim_run.simulation.n} vehicles)")
    print_report(sim_run.run, str(out), show_all)  # the log's contents, kept while writing it: not read back
    from fleet.analysis import divergence

    diverged = divergence(sim_run.run)
    if diverged is not None:
        errors.print(f"[bold red]{diverged.sentence(config.run.divergence)}[/]; the log {out} holds the whole run", highlight=False,
                     soft_wrap=True)
        raise typer.Exit(NEGATIVE)
