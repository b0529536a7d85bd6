"""The fleet log format: MCAP with one JSON-schema'd channel per topic.

- Topics are the bus key expressions (:mod:`bus.keys`); schemas are the
  message classes of :mod:`bus.messages` (schema encoding ``jsonschema``,
  message encoding ``json``), so Foxglove opens the files as they are.
- ``log_time`` is when the message was received (the simulator: its ``t``);
  the sender's stamp and seq are in each message's header. Runs and
  ``fleet sim`` write through foxglove-sdk's Rust writer
  (:class:`fleet.log.writer.McapLogWriter`), whose ``publish_time`` is the log time.
- :class:`fleet.log.reader.LogReader` reads them, through one linear scan of the file (:mod:`fleet.log.scan`);
  a simulator's log also stores its series as columns, an attachment read
  instead of the messages where it is evidently the file's
  (:mod:`fleet.log.series`, :func:`read_stored_series`).
- The run's config is stored as metadata ``fleet.config`` (JSON), so a log
  alone is enough for ``fleet report``, ``export`` and ``plot``.
"""

from __future__ import annotations

import fcntl
import os
from pathlib import Path
from typing import IO

CONFIG_METADATA = "fleet.config"
PROFILE = "fleet"


class LogError(ValueError):
    """A file that is not a readable fleet log."""


class LogWarning(UserWarning):
    """A log readable only in part, or only the slow way."""


class LogLocked(LogError):
    """The log file is being written by another writer (another run, or ``fleet sim``)."""


def _locked_message(path: str | Path) -> str:
    return f"{path} is being written by another run: choose another file with --out"


def open_exclusive(path: str | Path) -> IO[bytes]:
    """Open `path` for writing, truncated, holding an exclusive lock on it for as long as it is open.

    The lock is taken before truncating, so a file another writer holds is
    never touched; the kernel releases it when the writer exits, even by
    SIGKILL. Raises :class:`LogLocked`.
    """
    fd = os.open(path, os.O_WRONLY | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        raise LogLocked(_locked_message(path)) from None
    os.ftruncate(fd, 0)
    return os.fdopen(fd, "wb")


def check_not_locked(path: str | Path) -> None:
    """Raise :class:`LogLocked` if a writer holds `path` now (nothing is changed)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except FileNotFoundError:
        return
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        raise LogLocked(_locked_message(path)) from None
    finally:
        os.close(fd)  # releases the probe's lock
