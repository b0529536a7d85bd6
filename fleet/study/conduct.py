"""Running a study: its runs through a runner, their rows into the results, with a tally for the progress bar."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import pyarrow as pa

from fleet.study.execute import Task
from fleet.study.points import Study, StudyShape
from fleet.study.results import ResultsWriter, parameter_type, results_schema
from fleet.study.rows import figure_columns
from fleet.study.runners import Runner
from fleet.study.spec import Range


def study_schema(study: Study, shape: StudyShape) -> pa.Schema:
    """The results' columns of `study`: a column per parameter (its type from its values), then the figures."""
    spec = study.spec
    kinds: dict[str, pa.DataType] = {path: parameter_type(values) for path, values in spec.grid.items()}
    for path, choices in spec.random.items():
        if isinstance(choices, Range):
            kinds[path] = pa.int64() if choices.integer else pa.float64()
        else:
            kinds[path] = parameter_type(choices)
    return results_schema(kinds, figure_columns(shape.vehicles, shape.links, shape.safety, shape.limits))


def study_tasks(study: Study, runner: str, keep_logs: str | None = None, skip: frozenset[str] = frozenset()) -> Iterator[Task]:
    """Every run of `study` not in `skip` (config hashes), as a task, lazily."""
    for run in study.runs():
        digest = run.config_hash
        if digest not in skip:
            yield Task(run.data, run.point, run.seed, digest, runner, keep_logs)


@dataclass
class Tally:
    """Runs of a study so far."""

    total: int
    skipped: int = 0
    done: int = 0
    failed: int = 0
    errors: list[str] = field(default_factory=list)  # the first few failures, for the summary

    @property
    def left(self) -> int:
        return self.total - self.skipped - self.done


def run_study(
    study: Study,
    runner: Runner,
    results: ResultsWriter,
    runner_kind: str = "sim",
    keep_logs: str | None = None,
    skip: frozenset[str] = frozenset(),
    on_row: Callable[[Tally], None] | None = None,
) -> Tally:
    """Run every run of `study` not in `skip` on `runner`, each row into `results` as it comes.

    The caller closes `results` (which merges its parts) and `runner`, also
    when this is interrupted: every row that came back is then on disk.
    """
    tally = Tally(study.n_runs)
    if skip:
        tally.skipped = sum(run.config_hash in skip for run in study.runs())
    for row in runner.map_unordered(study_tasks(study, runner_kind, keep_logs, skip)):
        results.add(row)
        tally.done += 1
        if row["status"] != "ok":
            tally.failed += 1
            if len(tally.errors) < 5:
                tally.errors.append(f"{row['error']}")
        if on_row is not None:
            on_row(tally)
    return tally
