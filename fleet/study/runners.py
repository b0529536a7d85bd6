"""Where a study's runs execute: the interface, and the serial runner in this process.

A runner takes tasks (:class:`fleet.study.execute.Task`) and yields their
rows as they finish, in any order; it holds only a bounded window of tasks
at a time, so that a study of any size runs in flat memory.
:class:`SerialRunner` serves tests and ``--workers 1``;
:class:`fleet.study.dask_runner.DaskRunner` a Dask cluster, local or not.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from typing import Any, Protocol

from fleet.study.execute import Task, execute


class Runner(Protocol):
    """Runs a study's tasks and yields their rows as they finish."""

    @property
    def workers(self) -> int:
        """How many runs go at once."""
        ...

    @property
    def dashboard(self) -> str | None:
        """Where the runs can be watched (a Dask dashboard's address), or None."""
        ...

    def map_unordered(self, tasks: Iterable[Task]) -> Iterator[dict[str, Any]]:
        """Each task's row, in the order they finish."""
        ...

    def close(self) -> None:
        """Release the workers (a local cluster is shut down; a remote scheduler is left running)."""
        ...


class SerialRunner:
    """Every run in this process, one after the other."""

    workers = 1
    dashboard = None

    def map_unordered(self, tasks: Iterable[Task]) -> Iterator[dict[str, Any]]:
        for task in tasks:
            yield execute(task)

    def close(self) -> None:
        return None

    def __repr__(self) -> str:
        return "SerialRunner()"
