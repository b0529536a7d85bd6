"""How much of what its senders numbered a log holds.

Every fleet message carries its sender's sequence number, counted per topic
from each incarnation's start (``header.seq``, with ``header.boot``). A
stream is one topic of one incarnation: between its first and its last
message the log should hold every number. The ones it lacks were sent and
never recorded: dropped between the sender and the recorder (a full queue on
a saturated machine), or by the network. Each vehicle's own link report says
what *it* heard; this says what the *log* is missing, which a study of delays
and dropouts from the log must know first. A sender's messages from before
the recorder subscribed, or after it closed, are outside the span: not counted.

The numbers are read from the payloads' bytes where fleet's encoders write
them (:data:`bus.messages.HEADER_SEQ_BOOT`), without decoding the messages.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from bus import keys
from bus.codec import HEADER_BYTES, HEADER_SEQ_BOOT


@dataclass(frozen=True)
class StreamGap:
    """One stream that lacks messages.

    Attributes
    ----------
    topic : str
    boot : int
        The sender's incarnation.
    held : int
        Distinct sequence numbers the log holds.
    expected : int
        Its last number minus its first, plus one.
    """

    topic: str
    boot: int
    held: int
    expected: int

    @property
    def missing(self) -> int:
        return self.expected - self.held

    def as_dict(self) -> dict[str, object]:
        return {"topic": self.topic, "boot": self.boot, "held": self.held, "expected": self.expected, "missing": self.missing}


@dataclass(frozen=True)
class LogCompleteness:
    """The log's messages against what their senders numbered, over every stream.

    Attributes
    ----------
    streams : int
        Streams (topic, incarnation) with numbered messages.
    held, expected : int
        Distinct messages held, and the spans' total.
    duplicates : int
        Messages held twice (or more) under one number.
    gaps : tuple of StreamGap
        The streams that lack messages, the most missing first.
    """

    streams: int
    held: int
    expected: int
    duplicates: int
    gaps: tuple[StreamGap, ...]

    @property
    def missing(self) -> int:
        return self.expected - self.held

    @property
    def held_pct(self) -> float:
        """Percent of the spans' messages held (100 for an empty log)."""
        return 100.0 * self.held / self.expected if self.expected else 100.0

    def as_dict(self) -> dict[str, object]:
        return {"streams": self.streams, "held": self.held, "expected": self.expected, "missing": self.missing,
                "held_pct": self.held_pct, "duplicates": self.duplicates, "gaps": [gap.as_dict() for gap in self.gaps]}


def log_completeness(topics: Sequence[str], channel: NDArray[np.intp], data: Sequence[bytes]) -> LogCompleteness:
    """The completeness of M messages: `channel` (shape (M,)) indexes `topics`, `data` holds the payloads.

    Topics that are not fleet keys, and payloads without a fleet header, are not counted.
    """
    fleet_topic = np.array([_is_fleet_key(topic) for topic in topics], dtype=bool)
    kept = np.flatnonzero(fleet_topic.take(channel)) if channel.size else np.zeros(0, dtype=np.intp)
    payloads = [data[i][:HEADER_BYTES] for i in kept.tolist()]
    # one regular-expression pass over their heads (a match each: 160 000 in a fraction of a second)
    numbers = HEADER_SEQ_BOOT.findall(b"\n" + b"\n".join(payloads)) if payloads else []
    if len(numbers) != len(payloads):  # some payload without a fleet header: which ones, one by one
        matched = [(i, HEADER_SEQ_BOOT.match(b"\n" + payload)) for i, payload in zip(kept.tolist(), payloads)]
        kept = np.array([i for i, found in matched if found is not None], dtype=np.intp)
        numbers = [found.groups() for _i, found in matched if found is not None]
    if not numbers:
        return LogCompleteness(0, 0, 0, 0, ())
    # the digits as fixed-width byte strings, parsed by numpy (at most 19 of them, below 2^63)
    seq = np.array([number for number, _boot in numbers], dtype="S20").astype(np.int64)
    boot = np.array([number for _seq, number in numbers], dtype="S20").astype(np.int64)
    stream_channel = channel.take(kept)
    order = np.lexsort((seq, boot, stream_channel))  # by stream (channel, boot), then number
    seq, boot, stream_channel = seq[order], boot[order], stream_channel[order]
    new_stream = np.r_[True, (stream_channel[1:] != stream_channel[:-1]) | (boot[1:] != boot[:-1])]
    repeated = ~new_stream & np.r_[False, seq[1:] == seq[:-1]]  # a number held twice in its stream
    starts = np.flatnonzero(new_stream)
    ends = np.r_[starts[1:], seq.size]
    held = np.add.reduceat(~repeated, starts)
    expected = seq[ends - 1] - seq[starts] + 1
    gaps = [StreamGap(topics[int(stream_channel[s])], int(boot[s]), int(h), int(e))
            for s, h, e in zip(starts.tolist(), held.tolist(), expected.tolist()) if h < e]
    gaps.sort(key=lambda gap: (-gap.missing, gap.topic, gap.boot))
    return LogCompleteness(int(starts.size), int(held.sum()), int(expected.sum()), int(repeated.sum()), tuple(gaps))


def _is_fleet_key(topic: str) -> bool:
    try:
        keys.parse(topic)
    except ValueError:
        return False
    return True
