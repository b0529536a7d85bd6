"""A simulator log's time series, stored once more in the log as columns.

A ``fleet sim`` log holds every pose, command and refvel as a JSON message:
what Foxglove, the recorder and the replay speak. Reading them back means a
scan and a parse of every message: most of ``fleet report``'s time on a large
log. The simulator has these very numbers as arrays when it closes its log, so
it also attaches them, as raw float64 columns, zstd-compressed (an MCAP
attachment, :data:`ATTACHMENT`, a fifth of the messages' size), and ``fleet
report``, ``export`` and ``plot`` read them instead (benchmarks/RESULTS.md).

The messages stay the log's record. The columns are used only where they are
evidently this file's: a finished file (a cut one has no summary, so no
attachment), a matching CRC, as many messages in the file as when they were
attached (a tool that filtered messages out, or merged files, makes the counts
differ) and the config's vertices; else the messages are read. Either way the
numbers are the same to the bit (JSON floats round-trip): a test holds it.

Layout: a little-endian u32 length, a JSON header of that length (version,
vertex names, message count, the shape of every column), the columns' bytes in
the header's order, then the event payloads one per line; all of it zstd.
No pickle, no zip: the same run gives the same bytes.
"""

from __future__ import annotations

import json
import struct
from dataclasses import dataclass

import numpy as np
import zstandard
from numpy.typing import NDArray

Array = NDArray[np.float64]

ATTACHMENT = "fleet.series"
MEDIA_TYPE = "application/vnd.fleet.series+zstd"
VERSION = 1
_LENGTH = struct.Struct("<I")
# the columns of every vertex, with their last axis: (x, y, theta), (x_e, y_e, theta_e), (v, omega), (v_hat, omega_hat)
COLUMNS: dict[str, int] = {"pose": 3, "error": 3, "command": 2, "refvel": 2}


class SeriesFormatError(ValueError):
    """Stored series that cannot be read (damaged, or of another version)."""


@dataclass(frozen=True)
class StoredSeries:
    """V vertices' logged histories on K shared sample times.

    Attributes
    ----------
    names : tuple of str, length V
        The vertices, in the order of the arrays' first axis.
    t : ndarray, shape (K,)
        Sample times, s.
    pose, error : ndarray, shape (V, K, 3)
        m, m, rad.
    command, refvel : ndarray, shape (V, K, 2)
        m/s, rad/s.
    events : tuple of bytes
        The event messages' payloads, in the order they were logged.
    message_count : int
        Messages in the log when the series were attached.
    """

    names: tuple[str, ...]
    t: Array
    pose: Array
    error: Array
    command: Array
    refvel: Array
    events: tuple[bytes, ...]
    message_count: int

    def __post_init__(self) -> None:
        k = self.t.shape[0] if self.t.ndim == 1 else -1
        if k < 0:
            raise ValueError(f"t must have shape (K,), got {self.t.shape}")
        for column, width in COLUMNS.items():
            shape = getattr(self, column).shape
            if shape != (len(self.names), k, width):
                raise ValueError(f"{column} must have shape ({len(self.names)}, {k}, {width}), got {shape}")
        if any(b"\n" in payload for payload in self.events):
            raise ValueError("an event payload holds a newline: not one compact JSON message")

    def encode(self) -> bytes:
        """The attachment's bytes (deterministic)."""
        header = {
            "version": VERSION, "names": list(self.names), "k": int(self.t.size), "message_count": self.message_count,
            "columns": ["t", *COLUMNS], "events": len(self.events),
        }
        head = json.dumps(header, separators=(",", ":")).encode()
        parts = [_LENGTH.pack(len(head)), head, np.ascontiguousarray(self.t, dtype="<f8").tobytes()]
        parts += [np.ascontiguousarray(getattr(self, column), dtype="<f8").tobytes() for column in COLUMNS]
        parts.append(b"\n".join(self.events))
        return zstandard.ZstdCompressor(level=1).compress(b"".join(parts))


def decode(data: bytes) -> StoredSeries:
    """Series from :meth:`StoredSeries.encode`'s bytes.

    Raises
    ------
    SeriesFormatError
        Not such bytes, damaged, or another version.
    """
    try:
        raw = zstandard.ZstdDecompressor().decompress(data)
        (length,) = _LENGTH.unpack_from(raw, 0)
        header = json.loads(raw[_LENGTH.size:_LENGTH.size + length])
        version = header["version"]
        if version != VERSION:
            raise SeriesFormatError(f"stored series of version {version!r}; this fleet reads version {VERSION}")
        names, k = tuple(header["names"]), int(header["k"])
        if header["columns"] != ["t", *COLUMNS]:
            raise SeriesFormatError(f"stored series with columns {header['columns']}")
        at = _LENGTH.size + length
        arrays = {}
        for column, shape in (("t", (k,)), *((c, (len(names), k, w)) for c, w in COLUMNS.items())):
            count = int(np.prod(shape))
            arrays[column] = np.frombuffer(raw, dtype="<f8", count=count, offset=at).astype(np.float64).reshape(shape)
            at += 8 * count
        rest = raw[at:]
        events = tuple(rest.split(b"\n")) if header["events"] else ()
        if len(events) != header["events"]:
            raise SeriesFormatError(f"stored series: {len(events)} event payloads, the header says {header['events']}")
        return StoredSeries(names, events=events, message_count=int(header["message_count"]), **arrays)
    except SeriesFormatError:
        raise
    except (zstandard.ZstdError, struct.error, KeyError, TypeError, ValueError) as error:
        raise SeriesFormatError(f"damaged stored series ({error})") from None
