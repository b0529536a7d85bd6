"""One linear pass over an MCAP file's messages: the fast way to read a whole log.

mcap's reader builds a Python object per record and, for time order, merges
chunks through a heap of Python comparisons: about 12 us a message, most of
``fleet report``'s time on a big log. A log is read whole anyway, so this
scans the file once, in file order, parsing only the message records
(``struct`` over the decompressed chunks), and leaves the time order to one
stable sort of the log times, which yields the order mcap's merge yields.

It reads finished files and files whose writer was killed alike: the scan
stops at the data section's end or at a cut record, so everything before a
cut is kept. Format: https://mcap.dev/spec (records, chunks, opcodes).
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import IO

import lz4.frame
import numpy as np
import zstandard
from numpy.typing import NDArray

MAGIC = b"\x89MCAP0\r\n"
_OP_FOOTER, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK, _OP_METADATA, _OP_DATA_END = 0x02, 0x04, 0x05, 0x06, 0x0C, 0x0F
_OP_ATTACHMENT, _OP_ATTACHMENT_INDEX, _OP_STATISTICS = 0x09, 0x0A, 0x0B
_RECORD = struct.Struct("<BQ")  # opcode, content length
_MESSAGE = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
_CHANNEL_ID = struct.Struct("<H")
_CHUNK_HEAD = struct.Struct("<QQQI")  # start, end, uncompressed size, crc; then the compression's name
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
_FOOTER = struct.Struct("<BQQQI")  # opcode, length (20), summary start, summary offset start, summary crc


class ScanError(ValueError):
    """The bytes are not an MCAP file."""


@dataclass(frozen=True)
class Scan:
    """The messages of a file in log-time order (ties in file order), M of them.

    Attributes
    ----------
    topics : tuple of str
        Topic of each channel id that occurs, indexed by ``channel``.
    channel : ndarray of int, shape (M,)
        Index into `topics` of each message.
    log_time, publish_time : ndarray of int64, shape (M,)
        ns.
    data : list of bytes, length M
        The payloads.
    complete : bool
        Whether the data section ended properly (else the writer was cut off).
    """

    topics: tuple[str, ...]
    channel: NDArray[np.intp]
    log_time: NDArray[np.int64]
    publish_time: NDArray[np.int64]
    data: list[bytes]
    complete: bool

    def __len__(self) -> int:
        return len(self.data)


def _decompress(compression: str, payload: bytes, size: int) -> bytes:
    if compression == "zstd":
        return zstandard.ZstdDecompressor().decompress(payload, max_output_size=size)
    if compression == "lz4":
        return lz4.frame.decompress(payload)
    if compression == "":
        return payload
    raise ScanError(f"unsupported chunk compression {compression!r}")


class _Collector:
    """Message records as they are parsed, kept only for wanted topics."""

    def __init__(self, wanted: Callable[[str], bool] | None) -> None:
        self.wanted = wanted
        self.keep: dict[int, int] = {}  # channel id -> index into topics
        self.topics: list[str] = []
        self.channel: list[int] = []
        self.log_time: list[int] = []
        self.publish_time: list[int] = []
        self.data: list[bytes] = []
        self.ended = False  # the data section's end (DataEnd) was reached

    def add_channel(self, buffer: bytes, start: int) -> None:
        (channel_id,) = _CHANNEL_ID.unpack_from(buffer, start)
        topic, _ = _string(buffer, start + 4)  # after the id and the schema id
        if channel_id not in self.keep and (self.wanted is None or self.wanted(topic)):
            self.keep[channel_id] = len(self.topics)
            self.topics.append(topic)

    def parse(self, buffer: bytes, start: int, end: int) -> bool:
        """Records of ``buffer[start:end]``; False if they were cut off (or the data section ended)."""
        keep, channel, log_time, publish_time, data = self.keep, self.channel, self.log_time, self.publish_time, self.data
        record, message = _RECORD.unpack_from, _MESSAGE.unpack_from
        position = start
        while position + 9 <= end:
            opcode, length = record(buffer, position)
            body = position + 9
            position = body + length
            if position > end:
                return False
            if opcode == _OP_MESSAGE:
                channel_id, _seq, logged, published = message(buffer, body)
                index = keep.get(channel_id)
                if index is not None:
                    channel.append(index)
                    log_time.append(logged)
                    publish_time.append(published)
                    data.append(buffer[body + 22:position])
            elif opcode == _OP_CHANNEL:
                self.add_channel(buffer, body)
            elif opcode == _OP_CHUNK:
                if not self._chunk(buffer, body, position):
                    return False
            elif opcode == _OP_DATA_END:
                self.ended = True
                return False
        return position == end

    def _chunk(self, buffer: bytes, body: int, end: int) -> bool:
        _start, _end, size, _crc = _CHUNK_HEAD.unpack_from(buffer, body)
        compression, at = _string(buffer, body + _CHUNK_HEAD.size)
        records_at = at + 8  # after the records' byte length
        inner = _decompress(compression, buffer[records_at:end], size)
        return self.parse(inner, 0, len(inner))


def scan(buffer: bytes, wanted: Callable[[str], bool] | None = None) -> Scan:
    """Messages of the MCAP file in `buffer` on the topics `wanted` accepts (default: all).

    Raises
    ------
    ScanError
        Not an MCAP file, or a chunk whose compression is unknown.
    """
    if buffer[:8] != MAGIC:
        raise ScanError("not an MCAP file (no magic)")
    collector = _Collector(wanted)
    try:
        # the data section: records up to DataEnd (a cut file: up to the cut)
        collector.parse(buffer, 8, len(buffer))
    except (struct.error, zstandard.ZstdError, RuntimeError, UnicodeDecodeError):
        pass  # a damaged record ends the readable part, as a cut does
    complete = collector.ended
    log_time = np.array(collector.log_time, dtype=np.int64)
    order = np.argsort(log_time, kind="stable")
    data = collector.data
    return Scan(
        topics=tuple(collector.topics),
        channel=np.array(collector.channel, dtype=np.intp)[order],
        log_time=log_time[order],
        publish_time=np.array(collector.publish_time, dtype=np.int64)[order],
        data=[data[i] for i in order.tolist()],
        complete=complete,
    )


def _string(buffer: bytes, at: int) -> tuple[str, int]:
    (length,) = _U32.unpack_from(buffer, at)
    return buffer[at + 4:at + 4 + length].decode(), at + 4 + length


def read_metadata(stream: IO[bytes], name: str) -> dict[str, str] | None:
    """The first Metadata record called `name` in the data section of an MCAP stream, or None.

    Walks the top-level records from the start, seeking over their bodies
    (chunks are not decompressed); a fleet log stores its config first, so
    this reads a few hundred bytes of any log, finished or cut.
    """
    stream.seek(0)
    if stream.read(8) != MAGIC:
        raise ScanError("not an MCAP file (no magic)")
    while True:
        head = stream.read(9)
        if len(head) < 9:
            return None
        opcode, length = _RECORD.unpack(head)
        if opcode == _OP_DATA_END:
            return None
        if opcode != _OP_METADATA:
            stream.seek(length, 1)
            continue
        body = stream.read(length)
        if len(body) < length:
            return None
        try:
            record_name, at = _string(body, 0)
            if record_name != name:
                continue
            (size,) = _U32.unpack_from(body, at)
            at, end = at + 4, at + 4 + size
            entries: dict[str, str] = {}
            while at < end:
                key, at = _string(body, at)
                entries[key], at = _string(body, at)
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
    tail = len(MAGIC) + _FOOTER.size
    if size < len(MAGIC) + tail:
        return None
    stream.seek(size - tail)
    end = stream.read(tail)
    if end[-len(MAGIC):] != MAGIC:
        return None  # a cut file
    opcode, _length, summary_start, summary_offset_start, _crc = _FOOTER.unpack_from(end)
    footer_at = size - tail
    if opcode != _OP_FOOTER or not 0 < summary_start <= footer_at:
        return None
    stream.seek(summary_start)
    summary = stream.read((summary_offset_start or footer_at) - summary_start)
    found: tuple[int, int] | None = None
    message_count: int | None = None
    position = 0
    try:
        while position + 9 <= len(summary):
            opcode, length = _RECORD.unpack_from(summary, position)
            body = position + 9
            position = body + length
            if opcode == _OP_ATTACHMENT_INDEX and found is None:
                offset, record_length = struct.unpack_from("<QQ", summary, body)
                index_name, _ = _string(summary, body + 40)  # after offset, length, log time, create time, data size
                if index_name == name:
                    found = (offset, record_length)
            elif opcode == _OP_STATISTICS:
                (message_count,) = _U64.unpack_from(summary, body)
    except (struct.error, UnicodeDecodeError) as error:
        raise ScanError(f"damaged summary section ({error})") from None
    if found is None or message_count is None:
        return None
    stream.seek(found[0])
    record = stream.read(found[1])
    try:
        opcode, length = _RECORD.unpack_from(record, 0)
        if opcode != _OP_ATTACHMENT or 9 + length != len(record):
            raise ScanError(f"attachment {name!r}: its index points at no attachment record")
        log_time, _create_time = struct.unpack_from("<QQ", record, 9)
        record_name, at = _string(record, 25)
        media_type, at = _string(record, at)
        (data_size,) = _U64.unpack_from(record, at)
        data_at = at + 8
        data = record[data_at:data_at + data_size]
        (crc,) = _U32.unpack_from(record, data_at + data_size)
    except (struct.error, UnicodeDecodeError) as error:
        raise ScanError(f"attachment {name!r}: damaged record ({error})") from None
    # the CRC covers the record's fields after its length; 0 means the writer computed none
    if record_name != name or (crc != 0 and zlib.crc32(record[9:data_at + data_size]) != crc):
        raise ScanError(f"attachment {name!r}: damaged (its CRC does not match)")
    return StoredAttachment(record_name, media_type, log_time, data, message_count)
