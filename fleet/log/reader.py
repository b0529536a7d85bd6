"""The one reader of fleet's logs (:mod:`fleet.log.format`): config, stored series, integrity and messages."""

from __future__ import annotations

import json
import warnings
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

from bus import keys
from bus.codec import decode
from bus.messages import Message
from fleet.config import ConfigError, FleetConfig, parse_config
from fleet.log.format import CONFIG_METADATA, LogError, LogWarning
from fleet.log.mcap_records import ScanError
from fleet.log.scan import Integrity, Scan, chunk_integrity, scan
from fleet.log.series import ATTACHMENT, MEDIA_TYPE, SeriesFormatError, StoredSeries
from fleet.log.series import decode as decode_series
from fleet.log.summary import (
    ChannelInfo,
    read_attachment,
    read_metadata,
    summary_channels,
)


@dataclass(frozen=True)
class LogRecord:
    """One message read back from a log."""

    topic: str
    kind: str
    vehicle: str | None
    log_time: int
    publish_time: int
    message: Message


class LogReader:
    """A fleet log at `path`, read on demand (each call reads the file: a log being written grows)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)

    def __repr__(self) -> str:
        return f"LogReader({str(self.path)!r})"

    def config(self) -> FleetConfig:
        """The config stored in a log's metadata (also from a truncated log)."""
        with open(self.path, "rb") as stream:
            try:
                entries = read_metadata(stream, CONFIG_METADATA)
            except ScanError as error:
                raise LogError(f"{self.path}: {error}") from None
        if entries is None:
            raise LogError(f"{self.path}: no '{CONFIG_METADATA}' metadata: not a fleet log")
        try:
            return parse_config(json.loads(entries["json"]))
        except ConfigError:
            raise
        except (KeyError, ValueError) as error:
            raise LogError(f"{self.path}: unreadable metadata ({error})") from None

    def stored_series(self) -> StoredSeries | None:
        """The series a simulator stored in its log (:mod:`fleet.log.series`), if they are evidently this file's.

        None when the log has none (a run's, a cut one), when they are not of
        this fleet's format, or when the file holds another number of messages
        than when they were stored (filtered or merged since): then read the
        messages. A damaged attachment is also None, with a warning.
        """
        with open(self.path, "rb") as stream:
            try:
                attachment = read_attachment(stream, ATTACHMENT)
            except ScanError as error:
                warnings.warn(f"{self.path}: {error}; reading its messages instead", LogWarning, stacklevel=2)
                return None
        if attachment is None or attachment.media_type != MEDIA_TYPE:
            return None
        try:
            stored = decode_series(attachment.data)
        except SeriesFormatError as error:
            warnings.warn(f"{self.path}: {error}; reading its messages instead", LogWarning, stacklevel=2)
            return None
        return stored if stored.message_count == attachment.message_count else None

    def chunk_integrity(self) -> Integrity | None:
        """``complete`` where a finished log's every chunk matches its CRC (no record parsed); None: scan it to know."""
        with open(self.path, "rb") as stream:
            return chunk_integrity(stream.read())

    def scan(self, wanted: Callable[[str], bool] | None = None) -> Scan:
        """All messages of a log on the topics `wanted` accepts, in log-time order
        (a truncated log: up to the cut), in one pass (:mod:`fleet.log.scan`)."""
        with open(self.path, "rb") as stream:
            buffer = stream.read()
        try:
            return scan(buffer, wanted)
        except ScanError as error:
            raise LogError(f"{self.path}: {error}") from None

    def records(self, topics: Iterable[str] | None = None) -> Iterator[LogRecord]:
        """Decoded messages of a log, in log-time order (a truncated log: up to the cut).

        Messages on topics that are not fleet keys, or that fail validation, are
        skipped: a log is evidence, and one bad record must not hide the rest.
        """
        for topic_name, payload, log_time, publish_time in self.raw(topics):
            try:
                topic = keys.parse(topic_name)
                message = decode(topic.kind, payload)
            except ValueError:
                continue
            yield LogRecord(topic_name, topic.kind, topic.vehicle, log_time, publish_time, message)

    def raw(self, topics: Iterable[str] | None = None) -> Iterator[tuple[str, bytes, int, int]]:
        """``(topic, payload, log_time, publish_time)`` of the messages on `topics` (default: all),
        undecoded, in log-time order (a truncated log: up to the cut)."""
        wanted = set(topics) if topics else None
        found = self.scan(None if wanted is None else wanted.__contains__)
        names = found.topics
        yield from zip([names[c] for c in found.channel.tolist()], found.data, found.log_time.tolist(), found.publish_time.tolist())

    def channels(self) -> list[ChannelInfo]:
        """Every channel of a finished log, with its schema, from the summary (no chunk is read).

        Raises :class:`~fleet.log.format.LogError` for a log without a summary (cut short, e.g. by a killed recorder).
        """
        with open(self.path, "rb") as stream:
            buffer = stream.read()
        try:
            found = summary_channels(buffer)
        except ScanError as error:
            raise LogError(f"{self.path}: {error}") from None
        if found is None:
            raise LogError(f"{self.path}: no summary section (a log cut short, e.g. by a killed recorder): its channels' schemas are unknown")
        return found
