"""MCAP's record layout (https://mcap.dev/spec): the magic, the opcodes and the fixed-size fields fleet parses."""

from __future__ import annotations

import struct


class ScanError(ValueError):
    """The bytes are not an MCAP file."""


MAGIC = b"\x89MCAP0\r\n"
OP_FOOTER, OP_CHANNEL, OP_MESSAGE, OP_CHUNK, OP_METADATA, OP_DATA_END = 0x02, 0x04, 0x05, 0x06, 0x0C, 0x0F
OP_ATTACHMENT, OP_ATTACHMENT_INDEX, OP_STATISTICS = 0x09, 0x0A, 0x0B
OP_MESSAGE_INDEX, OP_CHUNK_INDEX = 0x07, 0x08
OP_SCHEMA = 0x03
OPCODES = frozenset(range(0x01, 0x11))  # the spec's records; anything else at the top level is damage
COMPRESSIONS = ("zstd", "lz4", "")
RECORD = struct.Struct("<BQ")  # opcode, content length
MESSAGE = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
CHANNEL_ID = struct.Struct("<H")
CHUNK_HEAD = struct.Struct("<QQQI")  # start, end, uncompressed size, crc; then the compression's name
U32 = struct.Struct("<I")
U64 = struct.Struct("<Q")
FOOTER = struct.Struct("<BQQQI")  # opcode, length (20), summary start, summary offset start, summary crc


def string_at(buffer: bytes, at: int) -> tuple[str, int]:
    """The string at `at` (a u32 length, then UTF-8) and the offset after it."""
    (length,) = U32.unpack_from(buffer, at)
    return buffer[at + 4:at + 4 + length].decode(), at + 4 + length
