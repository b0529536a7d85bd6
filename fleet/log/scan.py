"""One linear pass over an MCAP file's messages: the fast way to read a whole log.

mcap's reader builds a Python object per record and, for time order, merges
chunks through a heap of Python comparisons: about 12 us a message, most of
``fleet report``'s time on a big log. A log is read whole anyway, so this
scans the file once, in file order, parsing only the message records
(``struct`` over the decompressed chunks), and leaves the time order to one
stable sort of the log times, which yields the order mcap's merge yields.

It reads finished files and files whose writer was killed alike, and
recovers what is intact of a damaged one, as ``mcap recover`` does: chunks
are independent, so a chunk whose bytes fail (its CRC, its compression, its
records) is skipped, counted from the message indexes that follow it, and the
scan resynchronises at the next chunk that checks out. :class:`Integrity`
says what it found: ``complete``, ``cut`` (the writer stopped: no data end)
or ``damaged``, with every range lost. Format: https://mcap.dev/spec
(records, chunks, opcodes).
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Callable
from dataclasses import dataclass

import lz4.frame
import numpy as np
import zstandard
from numpy.typing import NDArray

from fleet.log.mcap_records import (
    CHANNEL_ID,
    CHUNK_HEAD,
    COMPRESSIONS,
    MAGIC,
    MESSAGE,
    OP_CHANNEL,
    OP_CHUNK,
    OP_CHUNK_INDEX,
    OP_DATA_END,
    OP_MESSAGE,
    OP_MESSAGE_INDEX,
    OPCODES,
    RECORD,
    U32,
    U64,
    ScanError,
    string_at,
)
from fleet.log.summary import summary_channels_by_id, summary_records


@dataclass(frozen=True)
class LostRange:
    """A stretch of a file that could not be read.

    Attributes
    ----------
    after_ns, before_ns : int or None
        Log times of the last message read before it and the first after it (None: none).
    start_ns, end_ns : int or None
        The lost chunk's own log-time range, where its header could be read.
    messages : int or None
        Messages lost, from the message indexes that follow a lost chunk (None: the file does not say).
    offset : int
        Byte offset where the damage starts.
    reason : str
    """

    after_ns: int | None
    before_ns: int | None
    start_ns: int | None
    end_ns: int | None
    messages: int | None
    offset: int
    reason: str


@dataclass(frozen=True)
class Integrity:
    """What a scan found of a file's state.

    Attributes
    ----------
    status : str
        ``complete`` (the data section ended properly, nothing lost), ``cut`` (the writer stopped before its end,
        nothing lost before that) or ``damaged`` (ranges lost).
    lost : tuple of LostRange
    ended : bool
        Whether the data section's end was read (a file closed by its writer).
    last_ns : int or None
        Log time of the last message read.
    """

    status: str
    lost: tuple[LostRange, ...] = ()
    ended: bool = True
    last_ns: int | None = None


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
    integrity : Integrity
        What was lost, if anything.
    """

    topics: tuple[str, ...]
    channel: NDArray[np.intp]
    log_time: NDArray[np.int64]
    publish_time: NDArray[np.int64]
    data: list[bytes]
    complete: bool
    integrity: Integrity = Integrity("complete")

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


def _chunk_head(buffer: bytes, body: int) -> tuple[int, int, int, int, str, int] | None:
    """``(start, end, size, crc, compression, records_at)`` of a chunk's header at `body`, or None if it is no chunk's."""
    try:
        start, stop, size, crc = CHUNK_HEAD.unpack_from(buffer, body)
        compression, at = string_at(buffer, body + CHUNK_HEAD.size)
    except (struct.error, UnicodeDecodeError):
        return None
    if compression not in COMPRESSIONS or start > stop or size > 1 << 34:
        return None
    return start, stop, size, crc, compression, at + 8  # the records after their byte length


def _chunk_records(buffer: bytes, body: int, end: int) -> bytes | str:
    """A chunk's records, decompressed and checked against its CRC; else the reason they cannot be had."""
    head = _chunk_head(buffer, body)
    if head is None:
        return "a damaged chunk header"
    _start, _stop, size, crc, compression, records_at = head
    try:
        inner = _decompress(compression, buffer[records_at:end], size)
    except (zstandard.ZstdError, RuntimeError, ValueError, ScanError):
        return "a chunk that does not decompress"
    if len(inner) != size or (crc != 0 and zlib.crc32(inner) != crc):
        return "a chunk whose CRC does not match"
    return inner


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
        self.seen: list[int] = []  # the log time of every message read, of any topic (the integrity's times)
        self.ended = False  # the data section's end (DataEnd) was reached

    def add_channel(self, buffer: bytes, start: int) -> None:
        (channel_id,) = CHANNEL_ID.unpack_from(buffer, start)
        topic, _ = string_at(buffer, start + 4)  # after the id and the schema id
        if channel_id not in self.keep and (self.wanted is None or self.wanted(topic)):
            self.keep[channel_id] = len(self.topics)
            self.topics.append(topic)

    def parse(self, buffer: bytes, start: int, end: int) -> bool:
        """The records inside a chunk, ``buffer[start:end]``; False if they were cut off."""
        keep, channel, log_time, publish_time, data = self.keep, self.channel, self.log_time, self.publish_time, self.data
        seen = self.seen
        record, message = RECORD.unpack_from, MESSAGE.unpack_from
        position = start
        while position + 9 <= end:
            opcode, length = record(buffer, position)
            body = position + 9
            position = body + length
            if position > end:
                return False
            if opcode == OP_MESSAGE:
                channel_id, _seq, logged, published = message(buffer, body)
                seen.append(logged)
                index = keep.get(channel_id)
                if index is not None:
                    channel.append(index)
                    log_time.append(logged)
                    publish_time.append(published)
                    data.append(buffer[body + 22:position])
            elif opcode == OP_CHANNEL:
                self.add_channel(buffer, body)
        return position == end

    def parse_file(self, buffer: bytes) -> tuple[bool, list[LostRange]]:
        """The data section from after the magic: whether it ended properly, and the ranges lost on the way."""
        lost: list[LostRange] = []
        position, end = 8, len(buffer)
        while position + 9 <= end:
            opcode, length = RECORD.unpack_from(buffer, position)
            body = position + 9
            after = body + length
            if opcode not in OPCODES:
                position = self._resync(buffer, position, lost, "unreadable bytes")
                continue
            if after > end:  # a record running past the end: cut there, unless a good chunk follows (a damaged length)
                resume = self._next_chunk(buffer, position + 1)
                if resume is None:
                    return False, lost
                lost.append(self._lost(position, "a damaged record length", None))
                position = resume
                continue
            if opcode == OP_CHUNK:
                failure = self._chunk(buffer, body, after)
                if failure:
                    head = _chunk_head(buffer, body)
                    lost.append(self._lost(position, failure, head))
                    position = self._skip_indexes(buffer, after, lost)
                    continue
            elif opcode == OP_MESSAGE:
                self.parse(buffer, position, after)
            elif opcode == OP_CHANNEL:
                self.add_channel(buffer, body)
            elif opcode == OP_DATA_END:
                self.ended = True
                return True, lost
            position = after
        return False, lost

    def _chunk(self, buffer: bytes, body: int, end: int) -> str:
        """Parse one chunk's records; the reason it could not be read ("" if it was)."""
        inner = _chunk_records(buffer, body, end)
        if isinstance(inner, str):
            return inner
        marks = (len(self.channel), len(self.seen), len(self.topics), dict(self.keep))
        try:
            if self.parse(inner, 0, len(inner)):
                return ""
        except (struct.error, UnicodeDecodeError):
            pass
        # undo what the chunk's records added: none of it is trusted
        count, seen, topics, keep = marks
        for column in (self.channel, self.log_time, self.publish_time, self.data):
            del column[count:]
        del self.seen[seen:]
        del self.topics[topics:]
        self.keep = keep
        return "a chunk whose records do not parse"

    def _lost(self, offset: int, reason: str, head: tuple[int, int, int, int, str, int] | None) -> LostRange:
        after = self.seen[-1] if self.seen else None
        return LostRange(after, None, head[0] if head else None, head[1] if head else None, None, offset, reason)

    @staticmethod
    def _count_indexes(buffer: bytes, position: int) -> tuple[int, int]:
        """``(messages listed, offset after)`` of the message index records from `position` on."""
        count = 0
        while position + 9 <= len(buffer):
            opcode, length = RECORD.unpack_from(buffer, position)
            if opcode != OP_MESSAGE_INDEX or position + 9 + length > len(buffer):
                break
            (records,) = U32.unpack_from(buffer, position + 9 + 2)  # after the channel id: the entries' byte length
            count += records // 16  # (log time, offset) each
            position += 9 + length
        return count, position

    def _skip_indexes(self, buffer: bytes, position: int, lost: list[LostRange]) -> int:
        """Past the message indexes that follow a lost chunk, counting the messages they list."""
        count, position = self._count_indexes(buffer, position)
        if count:
            last = lost[-1]
            lost[-1] = LostRange(last.after_ns, last.before_ns, last.start_ns, last.end_ns, count, last.offset, last.reason)
        return position

    def _resync(self, buffer: bytes, position: int, lost: list[LostRange], reason: str) -> int:
        """The offset of the next chunk after `position` that checks out (its CRC), the range before it lost;
        the end of the buffer if there is none."""
        lost.append(self._lost(position, reason, None))
        resume = self._next_chunk(buffer, position + 1)
        return len(buffer) if resume is None else resume

    def _next_chunk(self, buffer: bytes, search: int) -> int | None:
        """The offset of the first chunk at or after `search` that checks out against its CRC, or None."""
        while True:
            found = buffer.find(bytes([OP_CHUNK]), search)
            if found < 0 or found + 9 > len(buffer):
                return None
            (length,) = U64.unpack_from(buffer, found + 1)
            after = found + 9 + length
            head = _chunk_head(buffer, found + 9) if after <= len(buffer) else None
            # only a chunk with a CRC is trusted as a place to resume
            if head is not None and head[3] != 0 and not isinstance(_chunk_records(buffer, found + 9, after), str):
                return found
            search = found + 1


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
    for channel_id, topic in summary_channels_by_id(buffer):  # a finished file's channels: also those of a lost chunk
        if channel_id not in collector.keep and (wanted is None or wanted(topic)):
            collector.keep[channel_id] = len(collector.topics)
            collector.topics.append(topic)
    ended, lost = collector.parse_file(buffer)
    complete = collector.ended
    log_time = np.array(collector.log_time, dtype=np.int64)
    if not collector.seen and not ended and lost:
        raise ScanError("nothing readable after MCAP's magic (damaged throughout, or not an MCAP file)")
    seen = np.array(collector.seen, dtype=np.int64)  # every topic's, whatever `wanted` keeps
    lost = _bounded(lost, seen)
    status = "damaged" if lost else "complete" if ended else "cut"
    integrity = Integrity(status, tuple(lost), ended, int(seen.max()) if seen.size else None)
    order = np.argsort(log_time, kind="stable")
    data = collector.data
    return Scan(
        topics=tuple(collector.topics),
        channel=np.array(collector.channel, dtype=np.intp)[order],
        log_time=log_time[order],
        publish_time=np.array(collector.publish_time, dtype=np.int64)[order],
        data=[data[i] for i in order.tolist()],
        complete=complete,
        integrity=integrity,
    )


def _bounded(lost: list[LostRange], log_time: NDArray[np.int64]) -> list[LostRange]:
    """Each lost range with the first log time read after it (the messages are in file order: the next one read)."""
    out = []
    for item in lost:
        after = item.after_ns if item.after_ns is not None else -1
        later = log_time[log_time > (item.end_ns if item.end_ns is not None else after)]
        out.append(LostRange(item.after_ns, int(later.min()) if later.size else None, item.start_ns, item.end_ns, item.messages,
                             item.offset, item.reason))
    return out


CHUNK_INDEX = struct.Struct("<QQQQ")  # message start time, end time, chunk start offset, chunk length


def chunk_integrity(buffer: bytes) -> Integrity | None:
    """``complete`` for a finished file whose every chunk (by its summary) decompresses and matches its CRC,
    without parsing a record (fast); None otherwise (no summary, a cut file, a chunk that fails): scan it.
    """
    records = summary_records(buffer)
    if records is None:
        return None
    try:
        chunks = [CHUNK_INDEX.unpack_from(buffer, body) for opcode, body in records if opcode == OP_CHUNK_INDEX]
    except struct.error:
        return None
    last = None
    for _start, stop, offset, length in sorted(chunks, key=lambda c: c[2]):
        if not (offset + 9 <= len(buffer) and buffer[offset] == OP_CHUNK and offset + length <= len(buffer)):
            return None
        if isinstance(_chunk_records(buffer, offset + 9, offset + length), str):
            return None  # the details (which messages, the times read around the loss) come from a scan
        last = stop if last is None else max(last, stop)
    return Integrity("complete", (), True, last)
