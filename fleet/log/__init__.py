"""Logs: one writer interface and one reader, with what is read from them.

- :mod:`fleet.log.format`: the format (MCAP, JSON-schema'd channels), its errors and the writer's lock;
- :mod:`fleet.log.writer`: :class:`~fleet.log.writer.McapLogWriter`, foxglove-sdk's Rust writer;
- :mod:`fleet.log.reader`: :class:`~fleet.log.reader.LogReader`, the one reader;
- :mod:`fleet.log.scan`, :mod:`fleet.log.summary`, :mod:`fleet.log.mcap_records`: the MCAP parsing under it;
- :mod:`fleet.log.integrity`, :mod:`fleet.log.completeness`: what was lost, and how the run ended;
- :mod:`fleet.log.columns`, :mod:`fleet.log.series`: messages as columns, and a simulator's stored series;
- :mod:`fleet.log.process_logs`: the processes' own text logs of ``fleet up``.

A new log format is a module with a class of the :class:`LogWriter`
interface (and a reader of its files), and one entry in :data:`WRITERS`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from types import MappingProxyType
from typing import Protocol

from fleet.config import FleetConfig
from fleet.log.reader import LogReader


class LogWriter(Protocol):
    """What every log writer does (mcap's own ``Writer`` lifecycle: messages in, then a finished file)."""

    count: int  # messages written so far

    def add_config(self, config: FleetConfig) -> None:
        """Store the run's config (the one that ran) in the log."""

    def write_raw(self, topic: str, payload: bytes, log_time: int, publish_time: int = 0, sequence: int = 0) -> None:
        """Write an encoded fleet message on `topic` at `log_time` (ns)."""

    def write_foxglove(self, topic: str, payload: bytes, log_time: int) -> None:
        """Write a message of Foxglove's own schemas (the scene) on `topic`."""

    def attach(self, name: str, media_type: str, data: bytes, log_time: int) -> None:
        """Store `data` beside the messages (a simulator's series)."""

    def flush(self) -> None:
        """Push what was written to the operating system (a killed writer loses at most what came after)."""

    def close(self) -> None:
        """Finish the file; safe to call twice."""

    def __enter__(self) -> LogWriter: ...

    def __exit__(self, *exc: object) -> None: ...


def _mcap_writer(path: str | Path) -> LogWriter:
    from fleet.log.writer import McapLogWriter  # here: foxglove-sdk is loaded by the processes that write

    return McapLogWriter(path)


WRITERS: Mapping[str, Callable[[str | Path], LogWriter]] = MappingProxyType({"mcap": _mcap_writer})


def open_writer(path: str | Path, log_format: str = "mcap") -> LogWriter:
    """A writer of `log_format` at `path` (truncated, locked while it is written).

    Raises ValueError for an unknown format, :class:`~fleet.log.format.LogLocked` when another writer holds `path`.
    """
    try:
        make = WRITERS[log_format]
    except KeyError:
        raise ValueError(f"unknown log format {log_format!r} (known: {', '.join(WRITERS)})") from None
    return make(path)


def open_reader(path: str | Path) -> LogReader:
    """The reader of the log at `path` (read on demand)."""
    return LogReader(path)


__all__ = ["WRITERS", "LogReader", "LogWriter", "open_reader", "open_writer"]
