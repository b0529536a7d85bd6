"""What a finished MCAP file holds outside its chunks: its config's metadata, its attachments, and its
summary's channels (read without decompressing a chunk)."""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass
from typing import IO

from fleet.log.mcap_records import (
    CHANNEL_ID,
    FOOTER,
    MAGIC,
    OP_ATTACHMENT,
    OP_ATTACHMENT_INDEX,
    OP_CHANNEL,
    OP_DATA_END,
    OP_FOOTER,
    OP_METADATA,
    OP_SCHEMA,
    OP_STATISTICS,
    OPCODES,
    RECORD,
    U32,
    U64,
    ScanError,
    string_at,
)


def summary_records(buffer: bytes) -> list[tuple[int, int]] | None:
    """``(opcode, body offset)`` of every record in a finished file's summary section; None if it has no readable footer
    or summary (a cut file)."""
    tail = len(MAGIC) + FOOTER.size
    if len(buffer) < len(MAGIC) + tail or buffer[-len(MAGIC):] != MAGIC:
        return None
    opcode, _length, summary_start, summary_offset_start, _crc = FOOTER.unpack_from(buffer, len(buffer) - tail)
    footer_at = len(buffer) - tail
    if opcode != OP_FOOTER or not 0 < summary_start <= footer_at:
        return None
    records = []
    position, end = summary_start, summary_offset_start or footer_at
    try:
        while position + 9 <= end:
            opcode, length = RECORD.unpack_from(buffer, position)
            records.append((opcode, position + 9))
            position += 9 + length
    except struct.error:
        return None
    return records


def summary_channels_by_id(buffer: bytes) -> list[tuple[int, str]]:
    """``(id, topic)`` of the Channel records in a finished file's summary section (none if it has no footer)."""
    found = []
    try:
        for opcode, body in summary_records(buffer) or []:
            if opcode == OP_CHANNEL:
                (channel_id,) = CHANNEL_ID.unpack_from(buffer, body)
                topic, _ = string_at(buffer, body + 4)
                found.append((channel_id, topic))
    except (struct.error, UnicodeDecodeError):
        return []
    return found


def read_metadata(stream: IO[bytes], name: str) -> dict[str, str] | None:
    """The first Metadata record called `name` in the data section of an MCAP stream, or None.

    Walks the top-level records from the start, seeking over their bodies
    (chunks are not decompressed); a fleet log stores its config first, so
    this reads a few hundred bytes of any log, finished or cut.
    """
    size = stream.seek(0, 2)
    stream.seek(0)
    if stream.read(8) != MAGIC:
        raise ScanError("not an MCAP file (no magic)")
    while True:
        head = stream.read(9)
        if len(head) < 9:
            return None
        opcode, length = RECORD.unpack(head)
        if opcode == OP_DATA_END:
            return None
        if opcode not in OPCODES or stream.tell() + length > size:
            if stream.tell() == 8 + 9:  # the very first record: nothing after the magic is MCAP
                raise ScanError("nothing readable after MCAP's magic (damaged throughout, or not an MCAP file)")
            return None  # damage, or a cut, before any config: no config to be had
        if opcode != OP_METADATA:
            stream.seek(length, 1)
            continue
        body = stream.read(length)
        if len(body) < length:
            return None
        try:
            record_name, at = string_at(body, 0)
            if record_name != name:
                continue
            (size,) = U32.unpack_from(body, at)
            at, end = at + 4, at + 4 + size
            entries: dict[str, str] = {}
            while at < end:
                key, at = string_at(body, at)
                entries[key], at = string_at(body, at)
            return entries
        except (struct.error, UnicodeDecodeError) as error:
            raise ScanError(f"damaged metadata record ({error})") from None


@dataclass(frozen=True)
class StoredAttachment:
    """An attachment of a finished MCAP file, checked against its CRC."""

    name: str
    media_type: str
    log_time: int
    data: bytes
    message_count: int  # the file's messages, from its summary's statistics


def read_attachment(stream: IO[bytes], name: str) -> StoredAttachment | None:
    """The attachment called `name` of a finished MCAP stream, through its summary; None if there is none.

    Only a file that was closed properly has a summary (a cut one has none:
    None). Reads the footer, the summary section (no chunk is opened) and the
    attachment's record. An attachment whose CRC does not match is damaged:
    :class:`ScanError`.
    """
    stream.seek(0, 2)
    size = stream.tell()
    tail = len(MAGIC) + FOOTER.size
    if size < len(MAGIC) + tail:
        return None
    stream.seek(size - tail)
    end = stream.read(tail)
    if end[-len(MAGIC):] != MAGIC:
        return None  # a cut file
    opcode, _length, summary_start, summary_offset_start, _crc = FOOTER.unpack_from(end)
    footer_at = size - tail
    if opcode != OP_FOOTER or not 0 < summary_start <= footer_at:
        return None
    stream.seek(summary_start)
    summary = stream.read((summary_offset_start or footer_at) - summary_start)
    found: tuple[int, int] | None = None
    message_count: int | None = None
    position = 0
    try:
        while position + 9 <= len(summary):
            opcode, length = RECORD.unpack_from(summary, position)
            body = position + 9
            position = body + length
            if opcode == OP_ATTACHMENT_INDEX and found is None:
                offset, record_length = struct.unpack_from("<QQ", summary, body)
                index_name, _ = string_at(summary, body + 40)  # after offset, length, log time, create time, data size
                if index_name == name:
                    found = (offset, record_length)
            elif opcode == OP_STATISTICS:
                (message_count,) = U64.unpack_from(summary, body)
    except (struct.error, UnicodeDecodeError) as error:
        raise ScanError(f"damaged summary section ({error})") from None
    if found is None or message_count is None:
        return None
    stream.seek(found[0])
    record = stream.read(found[1])
    try:
        opcode, length = RECORD.unpack_from(record, 0)
        if opcode != OP_ATTACHMENT or 9 + length != len(record):
            raise ScanError(f"attachment {name!r}: its index points at no attachment record")
        log_time, _create_time = struct.unpack_from("<QQ", record, 9)
        record_name, at = string_at(record, 25)
        media_type, at = string_at(record, at)
        (data_size,) = U64.unpack_from(record, at)
        data_at = at + 8
        data = record[data_at:data_at + data_size]
        (crc,) = U32.unpack_from(record, data_at + data_size)
    except (struct.error, UnicodeDecodeError) as error:
        raise ScanError(f"attachment {name!r}: damaged record ({error})") from None
    # the CRC covers the record's fields after its length; 0 means the writer computed none
    if record_name != name or (crc != 0 and zlib.crc32(record[9:data_at + data_size]) != crc):
        raise ScanError(f"attachment {name!r}: damaged (its CRC does not match)")
    return StoredAttachment(record_name, media_type, log_time, data, message_count)


@dataclass(frozen=True)
class ChannelInfo:
    """A channel of a log, with its schema (``schema_name`` empty: none)."""

    topic: str
    message_encoding: str
    schema_name: str
    schema_encoding: str
    schema_data: bytes


def summary_channels(buffer: bytes) -> list[ChannelInfo] | None:
    """Every Channel record of a finished file's summary with its Schema record, in file order; None for a
    file without a summary (cut short). Raises :class:`ScanError` for damaged records."""
    records = summary_records(buffer)
    if records is None:
        return None
    schemas: dict[int, tuple[str, str, bytes]] = {}
    channels: list[tuple[int, str, str]] = []
    try:
        for opcode, body in records:
            if opcode == OP_SCHEMA:
                (schema_id,) = CHANNEL_ID.unpack_from(buffer, body)
                name, at = string_at(buffer, body + 2)
                encoding, at = string_at(buffer, at)
                (size,) = U32.unpack_from(buffer, at)
                schemas[schema_id] = (name, encoding, bytes(buffer[at + 4:at + 4 + size]))
            elif opcode == OP_CHANNEL:
                (schema_id,) = CHANNEL_ID.unpack_from(buffer, body + 2)  # after the channel's id
                topic, at = string_at(buffer, body + 4)
                encoding, _ = string_at(buffer, at)
                channels.append((schema_id, topic, encoding))
    except (struct.error, UnicodeDecodeError) as error:
        raise ScanError(f"damaged summary section ({error})") from None
    return [ChannelInfo(topic, encoding, *schemas.get(schema_id, ("", "", b""))) for schema_id, topic, encoding in channels]
