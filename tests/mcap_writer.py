"""mcap's own Python writer, as a second, independent writer of fleet's log format (tests only).

The product writes through foxglove-sdk (:class:`fleet.log.writer.McapLogWriter`);
logs written by another library, unchunked ones included, must read back the same.
"""

from __future__ import annotations

from pathlib import Path
from typing import IO

from mcap.writer import CompressionType, Writer

from bus import keys
from bus.messages import MESSAGE_TYPES, Message, json_schema, schema_name
from fleet.config import FleetConfig
from fleet.log.format import CONFIG_METADATA, PROFILE, open_exclusive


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

    def write_raw(self, topic: str, payload: bytes, log_time: int, publish_time: int = 0, sequence: int = 0) -> None:
        """Write an already encoded payload (the recorder does not re-encode)."""
        self._writer.add_message(self.channel(topic), log_time, payload, publish_time, sequence % (1 << 32))
        self.count += 1

    def write_foxglove(self, topic: str, payload: bytes, log_time: int) -> None:
        """Write a JSON message of Foxglove's own schemas (its channel without a schema: this writer has none of them)."""
        channel_id = self._channels.get(topic)
        if channel_id is None:
            channel_id = self._channels[topic] = self._writer.register_channel(topic, "json", 0)
        self._writer.add_message(channel_id, log_time, payload, log_time, 0)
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
