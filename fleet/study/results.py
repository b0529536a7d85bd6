"""A study's results: one Parquet row per run, streamed to disk as runs finish.

Rows go in batches to ``RESULTS.parquet.parts/``, each part written whole
and then renamed into place, so that a study killed at any moment keeps
every row it had written; closing the study merges the parts (and, on
``--resume``, the rows already there) into ``RESULTS.parquet``, one row group
per part, without holding them all. :func:`read_results` reads a finished
file, and also what a killed study left.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from fleet.study.rows import HEAD, TAIL

STRING_COLUMNS = ("runner", "status", "error", "fleet_version", "config_hash")


class ResultsError(ValueError):
    """Results that cannot be written or read as asked (an existing file, another study's columns, not Parquet)."""


def parts_folder(path: Path) -> Path:
    return path.with_name(path.name + ".parts")


def _parts(path: Path) -> list[Path]:
    """The parts written for the results at `path` and not merged yet (a study running, or killed), in order."""
    return sorted(parts_folder(path).glob("part-*.parquet"))


def result_files(path: Path) -> list[Path]:
    """What holds the rows of the results at `path`: the merged file (if any), then its parts (if any)."""
    return ([path] if path.exists() else []) + _parts(path)


def parameter_type(values: Iterable[Any]) -> pa.DataType:
    """The Arrow type of a parameter's column: bool, int64, float64, or string (lists and mixed values as JSON)."""
    values = list(values)
    if values and all(isinstance(v, bool) for v in values):
        return pa.bool_()
    if values and all(isinstance(v, int) and not isinstance(v, bool) for v in values):
        return pa.int64()
    if values and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
        return pa.float64()
    return pa.string()


def results_schema(parameters: dict[str, pa.DataType], figures: Sequence[str]) -> pa.Schema:
    """The columns of a study's results: its parameters, the head, the figures (float64) and the tail."""
    fields = [pa.field(name, kind) for name, kind in parameters.items()]
    fields.append(pa.field("seed", pa.int64()))
    fields += [pa.field(name, pa.float64()) for name in (*HEAD[1:], *figures)]
    fields += [pa.field(name, pa.string() if name in STRING_COLUMNS else pa.float64()) for name in TAIL]
    return pa.schema(fields)


def _cell(value: Any, kind: pa.DataType) -> Any:
    if value is None:
        return None
    if pa.types.is_string(kind) and not isinstance(value, str):
        return json.dumps(value)
    if pa.types.is_floating(kind):
        return float(value)
    return value


class ResultsWriter:
    """Rows to ``path`` in batches (a part per `batch` rows or `flush_s` seconds); :meth:`close` merges them.

    Parameters
    ----------
    path : Path
        The results file (``.parquet``).
    schema : pyarrow.Schema
        Every row's columns (:func:`results_schema`); a row's missing ones are null.
    resume : bool
        Keep the rows already at `path` (and a killed study's parts): they go into the merged file first.
    force : bool
        Replace what is at `path`.
    """

    def __init__(self, path: Path, schema: pa.Schema, resume: bool = False, force: bool = False,
                 batch: int = 256, flush_s: float = 5.0) -> None:
        self.path = Path(path)
        self.schema = schema
        self.batch = batch
        self.flush_s = flush_s
        self._parts = parts_folder(self.path)
        self._rows: list[dict[str, Any]] = []
        self._flushed_at = time.monotonic()
        self.written = 0
        leftovers = bool(_parts(self.path))
        if (self.path.exists() or leftovers) and not (resume or force):
            raise ResultsError(f"{self.path} exists{' (with the parts of a study that did not finish)' if leftovers else ''}: "
                               "--resume to go on with it, --force to replace it")
        if force and not resume:
            shutil.rmtree(self._parts, ignore_errors=True)
            self.path.unlink(missing_ok=True)
        if resume:
            for old in result_files(self.path):
                found = pq.read_schema(old)
                if not found.equals(schema):
                    raise ResultsError(f"{old} has other columns than this study's (another study, or one changed): "
                                       "give another --out, or --force to replace it")
        self._parts.mkdir(parents=True, exist_ok=True)
        self._next = 1 + max((int(p.stem.split("-")[1]) for p in _parts(self.path)), default=0)

    def add(self, row: dict[str, Any]) -> None:
        """One run's row; written with the next part."""
        unknown = set(row) - set(self.schema.names)
        if unknown:
            raise ResultsError(f"a row with columns the study has not: {', '.join(sorted(unknown))}")
        self._rows.append(row)
        if len(self._rows) >= self.batch or time.monotonic() - self._flushed_at >= self.flush_s:
            self.flush()

    def flush(self) -> None:
        """Write the rows held as one part (whole, then renamed: a part is there complete or not at all)."""
        self._flushed_at = time.monotonic()
        if not self._rows:
            return
        columns = {f.name: [_cell(r.get(f.name), f.type) for r in self._rows] for f in self.schema}
        table = pa.table(columns, schema=self.schema)
        part = self._parts / f"part-{self._next:06d}.parquet"
        partial = part.with_suffix(".partial")
        pq.write_table(table, partial)
        os.replace(partial, part)
        self._next += 1
        self.written += len(self._rows)
        self._rows = []

    def close(self) -> None:
        """Flush, then merge every part (after the rows already there) into the results file (none: no file)."""
        self.flush()
        sources = result_files(self.path)
        if not sources:  # nothing ran (the cluster unreachable, stopped at once): no empty file left behind
            shutil.rmtree(self._parts, ignore_errors=True)
            return
        merged = self.path.with_name(self.path.name + ".merging")
        with pq.ParquetWriter(merged, self.schema) as writer:
            for source in sources:
                file = pq.ParquetFile(source)
                for group in range(file.num_row_groups):
                    writer.write_table(file.read_row_group(group))
        os.replace(merged, self.path)
        shutil.rmtree(self._parts, ignore_errors=True)

    def __enter__(self) -> ResultsWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_results(path: str | Path, columns: Sequence[str] | None = None) -> pa.Table:
    """A study's rows: the results file and, if a study was killed, the parts it had written."""
    path = Path(path)
    files = result_files(path)
    if not files:
        raise ResultsError(f"{path}: no such results")
    try:
        tables = [pq.read_table(file, columns=list(columns) if columns is not None else None) for file in files]
    except (pa.ArrowInvalid, OSError) as error:
        raise ResultsError(f"{path}: not a study's results ({error})") from None
    except KeyError as error:
        raise ResultsError(f"{path}: no column {error}") from None
    return pa.concat_tables(tables) if len(tables) > 1 else tables[0]


def finished(path: Path, runner: str) -> set[str]:
    """The config hashes of the runs at `path` that ended ``ok`` with `runner` (what ``--resume`` skips)."""
    path = Path(path)
    if not result_files(path):
        return set()
    table = read_results(path, ["config_hash", "status", "runner"]).to_pydict()
    return {h for h, s, r in zip(table["config_hash"], table["status"], table["runner"]) if s == "ok" and r == runner}
