"""The output of a run's processes, as ``ros2 launch`` shows it: each line prefixed with its process's name.

``fleet up`` writes each process's output to its own file in the run's folder of logs (``RUN.logs/NAME.log``, a
restarted process ``NAME.restartK.log``); :func:`lines` reads them back merged, and :func:`follow` keeps reading as
they grow.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from pathlib import Path


def log_dir(run: Path) -> Path:
    """The folder of process logs of `run`: a log (``RUN.mcap``) or the folder itself."""
    return run if run.is_dir() else run.with_name(run.stem + ".logs")


def process_name(path: Path) -> str:
    """``v1`` of ``v1.log``, ``v1 (restart 1)`` of ``v1.restart1.log``."""
    stem = path.name.removesuffix(".log")
    name, _, restart = stem.partition(".restart")
    return f"{name} (restart {restart})" if restart else name


def files(folder: Path, names: tuple[str, ...] = ()) -> list[Path]:
    """The process logs in `folder`, of the processes `names` (default: all), in name order."""
    found = sorted(folder.glob("*.log"))
    if names:
        found = [path for path in found if process_name(path).split(" ")[0] in names]
    return found


def lines(folder: Path, names: tuple[str, ...] = ()) -> Iterator[tuple[str, str]]:
    """``(process, line)`` of every line written so far, process by process."""
    for path in files(folder, names):
        name = process_name(path)
        for line in path.read_text(errors="replace").splitlines():
            yield name, line


def follow(folder: Path, names: tuple[str, ...] = (), stop: Callable[[], bool] = lambda: False, poll: float = 0.2,
           sleep: Callable[[float], None] = time.sleep) -> Iterator[tuple[str, str]]:
    """``(process, line)`` as lines are written, from the start, until `stop()` (new files, restarts, are picked up)."""
    offsets: dict[Path, int] = {}
    partial: dict[Path, str] = {}
    while True:
        for path in files(folder, names):
            with open(path, "rb") as stream:
                stream.seek(offsets.get(path, 0))
                chunk = stream.read()
                offsets[path] = stream.tell()
            if not chunk:
                continue
            text = partial.pop(path, "") + chunk.decode(errors="replace")
            *complete, rest = text.split("\n")
            if rest:
                partial[path] = rest
            for line in complete:
                yield process_name(path), line
        if stop():
            return
        sleep(poll)
