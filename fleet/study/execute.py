"""One run of a study, where a runner puts it (this process, or a Dask worker): its config in, its row out.

A run that raises or diverges is a row with ``status = "failed"`` and the
error, never the end of the study. The row depends on the config and the
seed only (not on where it ran), but for ``wall_time``.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from importlib.metadata import version
from pathlib import Path
from typing import Any, get_args

from fleet.config import FleetConfig, parse_config
from fleet.study.spec import StudySpec

RUNNERS: tuple[str, ...] = get_args(StudySpec.model_fields["runner"].annotation)  # the study file's choices: sim, up


@dataclass(frozen=True)
class Task:
    """What a worker needs for one run: picklable, self-contained (no file of the study's is read there)."""

    data: dict[str, Any]  # the resolved config's TOML data
    point: dict[str, Any]
    seed: int
    config_hash: str
    runner: str = "sim"
    keep_logs: str | None = None  # a folder for the run's MCAP log (else it is deleted)

    @property
    def log_name(self) -> str:
        return f"run-{self.config_hash[:16]}.mcap"


def execute(task: Task) -> dict[str, Any]:
    """Run `task` and return its row (:func:`fleet.study.rows.row`); never raises for a failing run."""
    from fleet.study.rows import row

    if task.runner not in RUNNERS:
        raise ValueError(f"runner must be one of {', '.join(RUNNERS)}, got {task.runner!r}")
    started = time.perf_counter()
    figures: dict[str, float | None] = {}
    error = ""
    with tempfile.TemporaryDirectory(prefix="fleet-study-") as scratch:
        folder = Path(task.keep_logs) if task.keep_logs else Path(scratch)
        out = folder / task.log_name
        try:
            config = parse_config(task.data)
            if task.runner == "sim":
                figures, error = _simulate(config, out)
            else:
                figures, error = _up(config, task.data, out, Path(scratch))
        except Exception as failure:
            error = f"{type(failure).__name__}: {failure}"
    return row(task.point, task.seed, figures, runner=task.runner, wall_time=time.perf_counter() - started, status="failed" if error else "ok",
               error=error, fleet_version=version("fleet"), config_hash=task.config_hash)


def _figures_of_log(config: FleetConfig, out: Path, simulated: bool) -> dict[str, float | None]:
    from fleet.analysis import load_run
    from fleet.study.rows import run_figures

    run = load_run(out)
    return run_figures(run, _links(config, run) if not simulated else _simulated_links(config))


def _simulated_links(config: FleetConfig) -> dict[str, tuple[float, float]]:
    from fleet.sim.links import link_figures

    return {link: (f.latency_p50_ms, f.loss) for link, f in link_figures(config).items()}


def _links(config: FleetConfig, run: Any) -> dict[str, tuple[float, float]]:
    """A runtime log's links: each follower's report of its leaders' pose topics."""
    figures = {f"{r.leader}->{r.follower}": (r.latency_p50_ms, r.lost_pct / 100.0) for r in run.links if r.topic == "pose"}
    return {edge.label: figures.get(edge.label, (float("nan"), float("nan"))) for edge in config.graph.edges}


def _simulate(config: FleetConfig, out: Path) -> tuple[dict[str, float | None], str]:
    from fleet.analysis import divergence
    from fleet.sim.simulator import SimulationDiverged
    from fleet.sim.to_log import simulate_to_log
    from fleet.study.rows import run_figures

    try:
        # one process per run: a worker is already one of several
        logged = simulate_to_log(config, out, writer_process=False)
    except SimulationDiverged as error:
        return _figures_of_log(config, out, simulated=True), f"diverged: {error}"
    figures = run_figures(logged.run, _simulated_links(config))
    diverged = divergence(logged.run)
    return figures, diverged.sentence(config.run.divergence) if diverged is not None else ""


def _up(config: FleetConfig, data: dict[str, Any], out: Path, scratch: Path) -> tuple[dict[str, float | None], str]:
    """The run as a real ``fleet up`` (its own processes, a free loopback port), its figures from its log."""
    from fleet.deploy.generate import dump_toml

    path = scratch / "config.toml"
    path.write_text(dump_toml(data))
    limit = 3.0 * config.run.duration + 120.0
    argv = [sys.executable, "-m", "fleet", "up", str(path), "--out", str(out), "--force", "-q"]
    try:
        done = subprocess.run(argv, check=False, capture_output=True, text=True, timeout=limit, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    except subprocess.TimeoutExpired:
        return {}, f"fleet up did not end within {limit:g} s"
    if done.returncode not in (0, 1) or not out.exists():
        lines = (done.stderr or done.stdout).strip().splitlines()
        return {}, f"fleet up exited {done.returncode}: {lines[-1] if lines else 'no output'}"
    figures = _figures_of_log(config, out, simulated=False)
    return figures, "" if done.returncode == 0 else f"fleet up exited 1: {(done.stderr.strip().splitlines() or [''])[-1]}"
