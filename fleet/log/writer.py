"""The recorder's log writer: foxglove-sdk's Rust MCAP writer, chunked, flushed often.

It costs less than half of what mcap's Python writer does a message, and its
files are about a tenth of the size (benchmarks/RESULTS.md). Each :meth:`McapLogWriter.flush` closes the open chunk and hands it to the
operating system, so a SIGKILL loses at most what came since the last flush;
readers (:mod:`fleet.log.scan`) read such a cut file up to its last chunk.

The file is the fleet log format of :mod:`fleet.log.reader` (the same topics,
schemas and config metadata), except that MCAP's ``publish_time`` is the log
time and ``sequence`` the writer's count: the sender's stamp and seq are in
each message's header.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import foxglove
from foxglove.mcap import MCAPCompression, MCAPWriteOptions

from bus import keys
from bus.messages import MESSAGE_TYPES, json_schema, schema_name
from fleet.config import FleetConfig
from fleet.foxglove.schemas import json_schema_bytes
from fleet.log.format import CONFIG_METADATA, PROFILE, open_exclusive

if TYPE_CHECKING:
    from foxglove._foxglove_py import BaseChannel  # what a Channel's `base` is

# Each chunk ends with a message index per channel in it: with the 1 MiB default and a 1000-vehicle log's
# 3000 channels, nearly one index record per message (4.5 against 1.8 us a message, and twice the file).
# 8 MiB chunks hold ten messages a channel; a reader holds one chunk at a time.
DEFAULT_CHUNK_SIZE = 8 << 20
# zstd level 1 against the default 3, on 9 MB of a fleet log's messages: 15 against 33 ms a chunk, and smaller
# (1.37 against 1.53 MB); the recorder compresses on its receiving thread, so that is a stall halved
DEFAULT_COMPRESSION_LEVEL = 1
_COMPRESSION = {"zstd": MCAPCompression.Zstd, "lz4": MCAPCompression.Lz4, "none": None}


def json_channel(context: foxglove.Context, topic: str, kind: str, schemas: dict[str, foxglove.Schema]) -> foxglove.Channel:
    """A foxglove-sdk channel for a fleet topic: JSON, with its kind's JSON Schema (shared through `schemas`)."""
    cls = MESSAGE_TYPES[kind]
    name = schema_name(cls)
    schema = schemas.get(name)
    if schema is None:
        schema = schemas[name] = foxglove.Schema(name=name, encoding="jsonschema", data=json_schema(cls))
    return foxglove.Channel(topic, message_encoding="json", schema=schema, context=context)


def foxglove_channel(context: foxglove.Context, topic: str) -> foxglove.Channel:
    """A foxglove-sdk channel for a Foxglove-schema topic: JSON, with Foxglove's JSON Schema of its type."""
    name = keys.foxglove_schema(topic)
    schema = foxglove.Schema(name=name, encoding="jsonschema", data=json_schema_bytes(name))
    return foxglove.Channel(topic, message_encoding="json", schema=schema, context=context)


class McapLogWriter:
    """Writes fleet messages to an MCAP file at `path`, locked while it is written.

    Same interface as :class:`fleet.log.reader.LogWriter` (``add_config``,
    ``write_raw``, ``flush``, ``close``, ``count``).

    Parameters
    ----------
    path : path
        Where to write (truncated; refused with :class:`fleet.log.reader.LogLocked`
        if another writer holds it).
    compression : {"zstd", "lz4", "none"}
        Chunk compression.
    chunk_size : int
        Uncompressed bytes after which a chunk is closed (:meth:`flush` closes
        one sooner), > 0.
    compression_level : int
        The compressor's level, 0 for its own default (zstd: 3).
    """

    def __init__(self, path: str | Path, compression: str = "zstd", chunk_size: int = DEFAULT_CHUNK_SIZE,
                 compression_level: int = DEFAULT_COMPRESSION_LEVEL) -> None:
        if compression not in _COMPRESSION:
            raise ValueError(f"compression must be one of {', '.join(_COMPRESSION)}, got {compression!r}")
        if not 0 <= compression_level <= 22:
            raise ValueError(f"compression_level must be 0 (the compressor's default) to 22, got {compression_level}")
        if chunk_size <= 0:
            raise ValueError(f"chunk_size must be > 0 bytes, got {chunk_size}")
        # the lock (and the truncation) are ours; the SDK then writes the same file
        self._lock = open_exclusive(path)
        self._context = foxglove.Context()
        # zstd on the writing thread: by default the SDK starts a worker per core, which on two cores took the
        # CPU from the recorder's callback thread, which then lost messages (benchmarks/RESULTS.md)
        options = MCAPWriteOptions(compression=_COMPRESSION[compression], profile=PROFILE, compression_threads=0,
                                   chunk_size=chunk_size, compression_level=compression_level)
        self._writer = foxglove.open_mcap(str(path), allow_overwrite=True, context=self._context, writer_options=options)
        self._schemas: dict[str, foxglove.Schema] = {}
        self._channels: dict[str, foxglove.Channel] = {}  # Foxglove-schema topics
        self._raw_channels: dict[str, BaseChannel] = {}  # fleet topics: the SDK's Rust channel of each
        self._closed = False
        self.count = 0

    def add_config(self, config: FleetConfig) -> None:
        """Store the run's config as metadata."""
        self.write_metadata_json(config.model_dump_json())

    def write_metadata_json(self, config_json: str) -> None:
        """Store an already serialised config as metadata."""
        self._writer.write_metadata(CONFIG_METADATA, {"json": config_json})

    def _new_raw_channel(self, topic: str) -> BaseChannel:
        """A fleet topic's channel, made at its first message and kept."""
        channel = self._raw_channels[topic] = json_channel(self._context, topic, keys.parse(topic).kind, self._schemas).base
        return channel

    def write_raw(self, topic: str, payload: bytes, log_time: int, publish_time: int = 0, sequence: int = 0) -> None:
        """Write an encoded payload; `publish_time` and `sequence` are in its header (see the module's note)."""
        # the SDK's Rust channel itself (`base`): the Python wrapper's type checks were a quarter of the cost
        channel = self._raw_channels.get(topic)
        if channel is None:
            channel = self._new_raw_channel(topic)
        channel.log(payload, log_time, None)
        self.count += 1

    def write_foxglove(self, topic: str, payload: bytes, log_time: int) -> None:
        """Write a JSON-encoded message of Foxglove's own schemas (:mod:`fleet.foxglove.scene`) on a Foxglove-schema topic."""
        channel = self._channels.get(topic)
        if channel is None:
            channel = self._channels[topic] = foxglove_channel(self._context, topic)
        channel.log(payload, log_time=log_time)
        self.count += 1

    def attach(self, name: str, media_type: str, data: bytes, log_time: int) -> None:
        """Store `data` as an MCAP attachment (created at `log_time` too, ns: the same run, the same bytes)."""
        self._writer.attach(log_time=log_time, create_time=log_time, name=name, media_type=media_type, data=data)

    def flush(self) -> None:
        """Close the open chunk and push everything written to the operating system."""
        self._writer.flush()

    def close(self) -> None:
        """Finish the file (summary and footer) and release the lock; safe to call twice."""
        if self._closed:
            return
        self._closed = True
        self._writer.close()
        self._lock.close()

    def __enter__(self) -> McapLogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
