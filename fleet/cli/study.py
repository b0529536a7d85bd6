"""``fleet study``: delay and dropout studies over a grid or random draws, on Dask; ``study plot`` and ``study table``."""

from __future__ import annotations

import json
import os
from enum import Enum
from pathlib import Path
from typing import Any, Optional

import typer
import typer.core
from rich.markup import escape
from rich.table import Table

from fleet import wiring
from fleet.cli.common import INVALID, NEGATIVE, check_writable, console, errors, fail


class StudyGroup(typer.core.TyperGroup):
    """``fleet study STUDY.toml`` runs a study; ``fleet study plot|table RESULTS`` looks at one."""

    def parse_args(self, ctx: Any, args: list[str]) -> list[str]:
        if args and args[0] not in self.commands and not args[0].startswith("-"):
            args = ["run", *args]
        return super().parse_args(ctx, args)


app = typer.Typer()
study_app = typer.Typer(cls=StudyGroup, no_args_is_help=True, help="Delay and dropout studies: fleet study STUDY.toml --out "
                        "RESULTS.parquet runs one (a grid or random draws over any config field, replicated over seeds, on Dask); "
                        "fleet study plot|table RESULTS looks at one.")
app.add_typer(study_app, name="study")

class Runner(str, Enum):
    """The study's runners (fleet.study.execute.RUNNERS), spelled here: importing fleet.study loads pyarrow, which every
    command would pay at start-up."""

    sim = "sim"
    up = "up"


@study_app.command("run")
def run(
    study_path: Path = typer.Argument(..., metavar="STUDY", help="Study file (TOML, a [study] table)."),
    out: Path = typer.Option(..., "--out", "-o", help="Results (Parquet): one row per run, streamed as runs finish."),
    workers: Optional[int] = typer.Option(None, "--workers", min=1, help="Local Dask worker processes (default: the cores; 1: serially in this process)."),
    scheduler: Optional[str] = typer.Option(None, "--scheduler", metavar="tcp://HOST:8786", help="An existing Dask scheduler (its workers need fleet installed)."),
    runner: Optional[Runner] = typer.Option(None, "--runner", help="sim: the in-process simulator (the study's runner, or sim); up: each run as a real fleet up."),
    resume: bool = typer.Option(False, "--resume", help="Skip every run already in --out with status ok, add the rest."),
    force: bool = typer.Option(False, "--force", help="Replace --out if it exists."),
    keep_logs: Optional[Path] = typer.Option(None, "--keep-logs", metavar="DIR", help="Keep each run's MCAP log in DIR (run-HASH.mcap, HASH its config_hash)."),
    check_only: bool = typer.Option(False, "--check", help="Validate every point and say what would run; run nothing."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar."),
) -> None:
    """Run a study: every point of its grid (or random draws) times its seeds; one Parquet row per run."""
    from fleet.study import StudyError, finished, open_study, study_schema
    from fleet.study.results import ResultsError

    if workers is not None and scheduler is not None:
        raise fail("--workers and --scheduler: give one (a local cluster, or an existing scheduler)")
    if scheduler is not None and not scheduler.startswith(("tcp://", "tls://", "inproc://", "ucx://", "ws://", "wss://")):
        raise fail(f"--scheduler {scheduler!r}: expected an address such as tcp://HOST:8786")
    check_writable("--out", out)
    if keep_logs is not None and not keep_logs.is_dir():
        raise fail(f"--keep-logs {keep_logs}: no such folder (make it first)")
    try:
        study = open_study(study_path)
        shape = study.validate()
    except StudyError as error:
        raise fail(str(error)) from None
    kind = runner.value if runner is not None else study.spec.runner
    console.print(f"{study_path}: {study.n_points} point(s) x {len(study.spec.seed_list)} seed(s) = {study.n_runs} run(s) "
                  f"({kind}); {len(shape.vehicles)} vehicle(s)", highlight=False)
    if check_only:
        console.print("[green]every point is valid[/]")
        return
    schema = study_schema(study, shape)
    try:
        skip = frozenset(finished(out, kind)) if resume else frozenset()
        results = wiring.results_writer(out, schema, resume=resume, force=force)
    except ResultsError as error:
        raise fail(str(error)) from None
    try:
        engine = wiring.study_runner(workers if workers is not None else (None if scheduler else os.cpu_count() or 1), scheduler)
    except (OSError, TimeoutError, ValueError) as error:
        results.close()
        raise fail(f"--scheduler {scheduler}: {error}" if scheduler else str(error)) from None
    if engine.dashboard:
        console.print(f"Dask dashboard: {engine.dashboard}", highlight=False)
    tally = None
    try:
        tally = _run_with_progress(study, engine, results, kind, keep_logs, skip, quiet)
    except KeyboardInterrupt:
        results.close()
        engine.close()
        errors.print(f"stopped: {results.written} row(s) in {out}; --resume goes on from there", highlight=False, soft_wrap=True)
        raise typer.Exit(130) from None
    results.close()
    engine.close()
    skipped = f", {tally.skipped} already there" if tally.skipped else ""
    console.print(f"wrote {out}: {tally.done} run(s), {tally.failed} failed{skipped}", highlight=False)
    for failure in tally.errors:
        errors.print(f"[yellow]failed:[/] {escape(failure)}", highlight=False, soft_wrap=True)
    if tally.failed:
        raise typer.Exit(NEGATIVE)


PROGRESS_EVERY = 10.0  # s between progress lines without a terminal (CI logs, nohup)


def _run_with_progress(study: Any, engine: Any, results: Any, kind: str, keep_logs: Optional[Path], skip: frozenset[str],
                       quiet: bool) -> Any:
    """The study's runs: a bar of runs done, failed and time left on a terminal, a line every few seconds elsewhere."""
    import time

    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    from fleet.study import run_study

    terminal = errors.is_terminal
    started = time.monotonic()

    def line(tally: Any) -> None:
        finished = tally.done + tally.skipped
        rate = tally.done / max(time.monotonic() - started, 1e-9)
        left = f"{tally.left / rate:.0f} s left" if tally.done else "time left not known yet"
        errors.print(f"runs {finished}/{tally.total}, {tally.failed} failed, {left}", highlight=False, soft_wrap=True)

    with Progress(TextColumn("runs"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[failed]} failed"),
                  TimeElapsedColumn(), TextColumn("left"), TimeRemainingColumn(), console=errors, disable=quiet or not terminal,
                  transient=True) as bar:
        task = bar.add_task("study", total=study.n_runs, failed=0)
        last_line = [started]

        def on_row(tally: Any) -> None:
            bar.update(task, completed=tally.done + tally.skipped, failed=tally.failed)
            if not terminal and not quiet and time.monotonic() - last_line[0] >= PROGRESS_EVERY:
                last_line[0] = time.monotonic()
                line(tally)

        return run_study(study, engine, results, kind, str(keep_logs) if keep_logs else None, skip, on_row)


def _summary(results: Path, x: str, y: str, hue: Optional[str], col: Optional[str]) -> list[Any]:
    from fleet.study.results import ResultsError, read_results
    from fleet.study.summary import summarize

    try:
        return summarize(read_results(results), x, y, hue, col)
    except ResultsError as error:
        raise fail(str(error)) from None


@study_app.command("table")
def table(
    results: Path = typer.Argument(..., metavar="RESULTS", help="A study's results (Parquet)."),
    x: str = typer.Option(..., "--x", help="The parameter along the rows."),
    y: str = typer.Option("max_final_formation_error", "--y", help="The figure summarised over seeds."),
    hue: Optional[str] = typer.Option(None, "--hue", help="A parameter: a group of rows per value."),
    col: Optional[str] = typer.Option(None, "--col", help="A third parameter: a group per value."),
    as_json: bool = typer.Option(False, "--json", help="JSON lines instead of a table."),
) -> None:
    """A study's figure per parameter value: the median and the 10-90 % band over the seeds that ended ok."""
    rows = _summary(results, x, y, hue, col)
    if as_json:
        for r in rows:
            typer.echo(json.dumps({**({col: r.col} if col else {}), **({hue: r.hue} if hue else {}), x: r.x, "runs": r.runs,
                                   "median": r.median, "q10": r.q10, "q90": r.q90}))
        return
    shown = Table(title=f"{y}: median and 10-90 % over seeds")
    for name in [c for c in (col, hue) if c] + [x, "runs", "median", "10 %", "90 %"]:
        shown.add_column(escape(name), justify="right")
    for r in rows:
        shown.add_row(*[str(v) for v in ((r.col,) if col else ()) + ((r.hue,) if hue else ())], str(r.x), str(r.runs),
                      f"{r.median:.4g}", f"{r.q10:.4g}", f"{r.q90:.4g}")
    console.print(shown)


@study_app.command("plot")
def plot(
    results: Path = typer.Argument(..., metavar="RESULTS", help="A study's results (Parquet)."),
    x: str = typer.Option(..., "--x", help="The parameter along the x axis."),
    y: str = typer.Option("max_final_formation_error", "--y", help="The figure summarised over seeds."),
    hue: Optional[str] = typer.Option(None, "--hue", help="A parameter: a line per value."),
    col: Optional[str] = typer.Option(None, "--col", help="A third parameter: a panel per value."),
    out: Path = typer.Option(Path("study.png"), "--out", "-o", help="The figure (PNG, SVG or PDF)."),
    log_y: bool = typer.Option(False, "--log-y", help="A logarithmic y axis."),
) -> None:
    """The median of a figure against a parameter, with its 10-90 % band over seeds; a line per --hue, a panel per --col."""
    from fleet.study.figure import plot_summary

    check_writable("--out", out)
    rows = _summary(results, x, y, hue, col)
    if not rows:
        raise fail(f"{results}: no run ended ok: nothing to plot", INVALID)
    plot_summary(rows, x, y, out, hue, col, log_y, title=str(results.name))
    console.print(f"wrote {out}")
