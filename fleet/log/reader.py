"""The fleet log format: MCAP with one JSON-schema'd channel per topic.

- Topics are the bus key expressions (:mod:`bus.keys`); schemas are the
  message classes of :mod:`bus.messages` (schema encoding ``jsonschema``,
  message encoding ``json``), so Foxglove opens the files as they are.
- ``log_time`` is when the message was received (the simulator: its ``t``);
  the sender's stamp and seq are in each message's header. Runs and
  ``fleet sim`` write through foxglove-sdk's Rust writer
  (:mod:`fleet.log.writer`), whose ``publish_time`` is the log time; the
  :class:`LogWriter` here (mcap's Python writer) writes any binary stream.
- Readers go through one linear scan of the file (:mod:`fleet.log.scan`);
  a simulator's log also stores its series as columns, an attachment read
  instead of the messages where it is evidently the file's
  (:mod:`fleet.log.series`, :func:`read_stored_series`).
- The run's config is stored as metadata ``fleet.config`` (JSON), so a log
  alone is enough for ``fleet report``, ``export`` and ``plot``.
"""

from __future__ import annotations

import fcntl
import json
import os
import warnings
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO

from mcap.writer import CompressionType, Writer

from bus import keys
from bus.messages import MESSAGE_TYPES, Message, decode, json_schema, schema_name
from fleet.config import ConfigError, FleetConfig, parse_config
from fleet.log.series import ATTACHMENT, MEDIA_TYPE, SeriesFormatError, StoredSeries
from fleet.log.series import decode as decode_series
from fleet.log.scan import Integrity, Scan, ScanError, chunk_integrity, read_attachment, read_metadata, scan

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


class LogWriter:
    """Writes fleet messages to an MCAP stream.

    Use as a context manager, or call :meth:`close` to write the summary.

    Parameters
    ----------
    output : path or binary stream
        Where to write; a path is locked while it is written
        (:func:`open_exclusive`).
    chunk_size : int
        Bytes per MCAP chunk; a killed writer loses at most the open chunk.
    compression : {"zstd", "lz4", "none"}
        Chunk compression.
    chunked : bool
        Chunks (compressed, indexed) or records straight to the file (then
        :meth:`flush` bounds what a kill loses).
    """

    def __init__(
        self,
        output: str | Path | IO[bytes],
        chunk_size: int = 1 << 20,
        compression: str = "zstd",
        chunked: bool = True,
    ) -> None:
        self._own_stream = isinstance(output, (str, Path))
        self._stream: IO[bytes] = open_exclusive(output) if self._own_stream else output  # type: ignore[arg-type, assignment]
        self._writer = Writer(
            self._stream, chunk_size=chunk_size, compression=CompressionType[compression.upper()], use_chunking=chunked
        )
        self._writer.start(profile=PROFILE, library="fleet")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._closed = False
        self.count = 0

    def add_config(self, config: FleetConfig) -> None:
        """Store the run's config as metadata."""
        self.write_metadata_json(config.model_dump_json())

    def write_metadata_json(self, config_json: str) -> None:
        """Store an already serialised config as metadata."""
        self._writer.add_metadata(CONFIG_METADATA, {"json": config_json})

    def channel(self, topic: str) -> int:
        """Channel id of `topic`, registering it (and its schema) on first use."""
        channel_id = self._channels.get(topic)
        if channel_id is None:
            cls = MESSAGE_TYPES[keys.parse(topic).kind]
            name = schema_name(cls)
            schema_id = self._schemas.get(name)
            if schema_id is None:
                schema_id = self._writer.register_schema(name, "jsonschema", json_schema(cls))
                self._schemas[name] = schema_id
            channel_id = self._writer.register_channel(topic, "json", schema_id)
            self._channels[topic] = channel_id
        return channel_id

    def write(self, topic: str, message: Message, log_time: int | None = None) -> None:
        """Write `message` on `topic`; ``log_time`` defaults to its stamp (ns)."""
        stamp = message.header.stamp
        self.write_raw(topic, message.model_dump_json().encode(), stamp if log_time is None else log_time, stamp, message.header.seq)

    def write_raw(self, topic: str, payload: bytes, log_time: int, publish_time: int, sequence: int = 0) -> None:
        """Write an already encoded payload (the recorder does not re-encode)."""
        self._writer.add_message(self.channel(topic), log_time, payload, publish_time, sequence % (1 << 32))
        self.count += 1

    def attach(self, name: str, media_type: str, data: bytes, log_time: int) -> None:
        """Store `data` as an MCAP attachment (created at `log_time` too, ns: the same run, the same bytes)."""
        self._writer.add_attachment(create_time=log_time, log_time=log_time, name=name, media_type=media_type, data=data)

    def flush(self) -> None:
        """Push what was written so far to the operating system (unchunked mode: all of it)."""
        self._stream.flush()

    def close(self) -> None:
        """Finish the file (summary and footer); safe to call twice."""
        if self._closed:
            return
        self._closed = True
        self._writer.finish()
        if self._own_stream:
            self._stream.close()

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass(frozen=True)
class LogRecord:
    """One message read back from a log."""

    topic: str
    kind: str
    vehicle: str | None
    log_time: int
    publish_time: int
    message: Message


def read_config(path: str | Path) -> FleetConfig:
    """The config stored in a log's metadata (also from a truncated log)."""
    with open(path, "rb") as stream:
        try:
            entries = read_metadata(stream, CONFIG_METADATA)
        except ScanError as error:
            raise LogError(f"{path}: {error}") from None
    if entries is None:
        raise LogError(f"{path}: no '{CONFIG_METADATA}' metadata: not a fleet log")
    try:
        return parse_config(json.loads(entries["json"]))
    except ConfigError:
        raise
    except (KeyError, ValueError) as error:
        raise LogError(f"{path}: unreadable metadata ({error})") from None


def read_stored_series(path: str | Path) -> StoredSeries | None:
    """The series a simulator stored in its log (:mod:`fleet.log.series`), if they are evidently this file's.

    None when the log has none (a run's, a cut one), when they are not of
    this fleet's format, or when the file holds another number of messages
    than when they were stored (filtered or merged since): then read the
    messages. A damaged attachment is also None, with a warning.
    """
    with open(path, "rb") as stream:
        try:
            attachment = read_attachment(stream, ATTACHMENT)
        except ScanError as error:
            warnings.warn(f"{path}: {error}; reading its messages instead", LogWarning, stacklevel=2)
            return None
    if attachment is None or attachment.media_type != MEDIA_TYPE:
        return None
    try:
        stored = decode_series(attachment.data)
    except SeriesFormatError as error:
        warnings.warn(f"{path}: {error}; reading its messages instead", LogWarning, stacklevel=2)
        return None
    return stored if stored.message_count == attachment.message_count else None


def check_chunks(path: str | Path) -> Integrity | None:
    """``complete`` where a finished log's every chunk matches its CRC (no record parsed); None: scan it to know."""
    with open(path, "rb") as stream:
        return chunk_integrity(stream.read())


def scan_log(path: str | Path, wanted: Callable[[str], bool] | None = None) -> Scan:
    """All messages of a log on the topics `wanted` accepts, in log-time order
    (a truncated log: up to the cut), in one pass (:mod:`fleet.log.scan`)."""
    with open(path, "rb") as stream:
        buffer = stream.read()
    try:
        return scan(buffer, wanted)
    except ScanError as error:
        raise LogError(f"{path}: {error}") from None


def iter_records(path: str | Path, topics: Iterable[str] | None = None) -> Iterator[LogRecord]:
    """Decoded messages of a log, in log-time order (a truncated log: up to the cut).

    Messages on topics that are not fleet keys, or that fail validation, are
    skipped: a log is evidence, and one bad record must not hide the rest.
    """
    for topic_name, payload, log_time, publish_time in iter_raw(path, topics):
        try:
            topic = keys.parse(topic_name)
            message = decode(topic.kind, payload)
        except ValueError:
            continue
        yield LogRecord(topic_name, topic.kind, topic.vehicle, log_time, publish_time, message)


def iter_raw(path: str | Path, topics: Iterable[str] | None = None) -> Iterator[tuple[str, bytes, int, int]]:
    """``(topic, payload, log_time, publish_time)`` of the messages on `topics` (default: all),
    undecoded, in log-time order (a truncated log: up to the cut)."""
    wanted = set(topics) if topics else None
    found = scan_log(path, None if wanted is None else wanted.__contains__)
    names = found.topics
    yield from zip([names[c] for c in found.channel.tolist()], found.data, found.log_time.tolist(), found.publish_time.tolist())
