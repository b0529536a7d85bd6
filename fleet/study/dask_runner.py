"""A study's runs on Dask distributed: a local cluster of worker processes, or an existing scheduler.

Runs are independent tasks. A worker lost mid-study has its runs retried on
the others (Dask reschedules them; a run that kills every worker it lands
on becomes a failed row after ``distributed.scheduler.allowed-failures``).
At most a window of runs is submitted at a time, refilled as rows come
back: the scheduler never holds the whole study.
"""

from __future__ import annotations

import logging
import signal
import threading
from collections.abc import Iterable, Iterator
from importlib.metadata import version
from itertools import islice
from typing import Any

from distributed import Client, Future, LocalCluster, as_completed

from fleet.study.execute import Task, execute
from fleet.study.rows import row

WINDOW_PER_WORKER = 4  # runs in flight per worker thread: enough that none idles while its rows travel back


def _leave_interrupts_to_the_study() -> bool:
    """In a local worker: ignore SIGINT, which a terminal's Ctrl-C also sends it; the study's process stops the cluster."""
    if threading.current_thread() is not threading.main_thread():
        return False
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    return True


class DaskRunner:
    """Runs on a Dask cluster: `workers` local worker processes, or the scheduler at `scheduler`.

    Parameters
    ----------
    workers : int, optional
        Local worker processes (one thread each: a run is numpy and Python, and holds the GIL).
    scheduler : str, optional
        An existing scheduler's address (``tcp://HOST:8786``); its workers need fleet installed.
    timeout : float
        Seconds to wait for the scheduler.
    """

    def __init__(self, workers: int | None = None, scheduler: str | None = None, timeout: float = 30.0) -> None:
        if (workers is None) == (scheduler is None):
            raise ValueError("give either workers (a local cluster) or scheduler (an existing one)")
        self._cluster: LocalCluster | None = None
        if scheduler is not None:
            self.client = Client(scheduler, timeout=timeout)
        else:
            if workers is None or workers < 1:
                raise ValueError(f"workers must be >= 1, got {workers}")
            self._cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address="127.0.0.1:0",
                                         silence_logs=logging.ERROR)
            self.client = Client(self._cluster)
            self.client.run(_leave_interrupts_to_the_study)

    @property
    def workers(self) -> int:
        return max(1, sum(w.get("nthreads", 1) for w in self.client.scheduler_info().get("workers", {}).values()))

    @property
    def dashboard(self) -> str | None:
        services = self.client.scheduler_info().get("services", {})
        return self.client.dashboard_link if "dashboard" in services else None

    def map_unordered(self, tasks: Iterable[Task]) -> Iterator[dict[str, Any]]:
        pending = iter(tasks)
        running: dict[object, Task] = {}
        done = as_completed()

        def refill() -> None:
            # the window follows the workers there are now: a cluster that grows (or loses one) is kept busy
            for task in islice(pending, max(0, WINDOW_PER_WORKER * self.workers - len(running))):
                future: Future = self.client.submit(execute, task, pure=False)
                running[future.key] = task
                done.add(future)

        refill()
        for future in done:
            task = running.pop(future.key)
            try:
                result = future.result()
            except Exception as error:
                result = row(task.point, task.seed, {}, runner=task.runner, wall_time=float("nan"), status="failed",
                             error=f"{type(error).__name__}: {error}", fleet_version=version("fleet"), config_hash=task.config_hash)
            future.release()
            refill()
            yield result

    def close(self) -> None:
        self.client.close()
        if self._cluster is not None:
            self._cluster.close()

    def __repr__(self) -> str:
        where = "local" if self._cluster is not None else str(self.client.scheduler_info().get("address", "?"))
        return f"DaskRunner({where})"
