"""MAVLink-style link layer: headers on the way out, checks on the way in.

A :class:`LinkPublisher` stamps every message with the sender's sysid,
compid, a per-topic sequence number, the wall clock and simulated time. A
:class:`LinkReceiver` (one per subscribed topic) accepts a message only if it
parses, carries the topic owner's sysid and a sequence number above the last
one; anything else is counted by reason and dropped, never raised.
"""

from __future__ import annotations

from collections import Counter, deque
from collections.abc import Sequence

from pydantic import ValidationError

from bus.base import Bus
from bus.clock import Clock
from bus.messages import MESSAGE_TYPES, Header, Message, decode, encode_fields

MAX_PAYLOAD = 64 * 1024  # bytes; larger payloads are dropped unparsed


class LinkPublisher:
    """Publishes one kind of message on one key with a MAVLink-style header."""

    def __init__(self, bus: Bus, key: str, kind: str, sysid: int, compid: int, clock: Clock) -> None:
        self._bus = bus
        self.key = key
        self.kind = kind
        self.sysid = sysid
        self.compid = compid
        self._clock = clock
        self.seq = 0

    def send(self, t: float, values: Sequence[object]) -> bytes:
        """Publish the body `values` (model field order) at simulated time `t`."""
        payload = encode_fields(self.kind, self.sysid, self.compid, self.seq, self._clock.wall_ns(), t, list(values))
        self._bus.publish(self.key, payload)
        self.seq += 1
        return payload

    def send_message(self, message_body: dict[str, object], t: float) -> bytes:
        """Publish a message given as a dict of body fields (for rarer kinds)."""
        cls = MESSAGE_TYPES[self.kind]
        header = Header(sysid=self.sysid, compid=self.compid, seq=self.seq, stamp=self._clock.wall_ns(), t=t)
        payload = cls(header=header, **message_body).model_dump_json().encode()
        self._bus.publish(self.key, payload)
        self.seq += 1
        return payload


def _reason(error: ValidationError) -> str:
    kinds = {item["type"] for item in error.errors()}
    if "json_invalid" in kinds or "json_type" in kinds:
        return "malformed"
    if "finite_number" in kinds:
        return "non_finite"
    return "schema"


class LinkReceiver:
    """Checks and counts the messages of one subscribed topic.

    Attributes
    ----------
    received : int
        Payloads handed to :meth:`accept`.
    accepted : int
        Messages that passed every check.
    dropped : Counter
        Drops by reason: ``oversized``, ``malformed``, ``non_finite``,
        ``schema``, ``sysid``, ``future`` (stamp too far ahead of the
        receiver's clock), ``duplicate``, ``reordered`` (arrived after a newer
        one), ``old`` (a sequence number from before the window: a replay).
    lost : int
        Messages still missing from gaps in the sequence numbers.
    reordered, duplicated : int
        Late arrivals that filled a gap, and repeats of a seen message.
    latencies_ms : deque of float
        Stamp-to-arrival times of accepted messages (most recent 100 000).
    """

    WINDOW = 4096  # recent sequence numbers remembered for reorder/duplicate accounting

    def __init__(self, key: str, kind: str, sysid: int, future_tolerance_ns: int | None = None) -> None:
        self.key = key
        self.kind = kind
        self.sysid = sysid
        self.future_tolerance_ns = future_tolerance_ns
        self.received = 0
        self.accepted = 0
        self.dropped: Counter[str] = Counter()
        self.lost = 0
        self.reordered = 0
        self.duplicated = 0
        self.last_seq: int | None = None
        self.latest: Message | None = None
        self.last_arrival_ns: int | None = None
        self.latencies_ms: deque[float] = deque(maxlen=100_000)
        self._seen: deque[int] = deque(maxlen=self.WINDOW)
        self._seen_set: set[int] = set()
        self._missing: set[int] = set()

    def _remember(self, seq: int) -> None:
        if len(self._seen) == self._seen.maxlen:
            self._seen_set.discard(self._seen[0])
        self._seen.append(seq)
        self._seen_set.add(seq)

    def accept(self, payload: bytes, arrival_ns: int | None = None) -> Message | None:
        """The message if it passes the checks, else None (and counted)."""
        self.received += 1
        if len(payload) > MAX_PAYLOAD:
            self.dropped["oversized"] += 1
            return None
        try:
            message = decode(self.kind, payload)
        except ValidationError as error:
            self.dropped[_reason(error)] += 1
            return None
        header = message.header
        if header.sysid != self.sysid:
            self.dropped["sysid"] += 1
            return None
        if arrival_ns is not None and self.future_tolerance_ns is not None and header.stamp - arrival_ns > self.future_tolerance_ns:
            self.dropped["future"] += 1
            return None
        seq = header.seq
        if self.last_seq is not None and seq <= self.last_seq:
            if seq in self._missing:
                self._missing.discard(seq)
                self.lost -= 1
                self.reordered += 1
                self.dropped["reordered"] += 1
            elif seq in self._seen_set:
                self.duplicated += 1
                self.dropped["duplicate"] += 1
            else:
                self.dropped["old"] += 1
            self._remember(seq)
            return None
        if self.last_seq is not None and seq > self.last_seq + 1:
            gap = range(max(self.last_seq + 1, seq - self.WINDOW), seq)
            self._missing.update(gap)
            self.lost += seq - self.last_seq - 1
            if len(self._missing) > self.WINDOW:  # forget the oldest gaps
                self._missing = {s for s in self._missing if s > seq - self.WINDOW}
        self._remember(seq)
        self.last_seq = seq
        self.latest = message
        self.accepted += 1
        if arrival_ns is not None:
            self.last_arrival_ns = arrival_ns
            self.latencies_ms.append((arrival_ns - header.stamp) / 1e6)
        return message
