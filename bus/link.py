"""MAVLink-style link layer: headers on the way out, checks on the way in.

A :class:`LinkPublisher` stamps every message with the sender's identity
(:class:`Sender`: sysid, compid, incarnation ``boot`` and run ``instance``), a
per-topic sequence number, the wall clock and simulated time. A
:class:`LinkReceiver` (one per subscribed topic) accepts a message only if it
parses, carries the topic owner's sysid and the receiver's run instance, and
continues the sender's sequence; anything else is counted by reason and
dropped, never raised.

Sequence numbers serve loss and duplicate accounting; they never lock a
sender out. A message that starts a new stream (another ``boot``: the sender
restarted; or a jump far past the window) is accepted at once, and if the
old stream then goes on, the new one was an outlier (a forgery, a stray
replay): the receiver returns to the old stream and counts it.
"""

from __future__ import annotations

from collections import Counter, deque
from collections.abc import Sequence
from dataclasses import dataclass, field

from pydantic import ValidationError

from bus.base import Bus
from bus.clock import Clock
from bus.codec import ROW_KINDS, decode, encode_fields, encode_rows
from bus.latency import LatencyHistogram
from bus.messages import MESSAGE_TYPES, Header, Message

MAX_PAYLOAD = 64 * 1024  # bytes; larger payloads are dropped unparsed


@dataclass(frozen=True)
class Sender:
    """Who a process is on the wire: the header fields it stamps on everything it sends.

    Attributes
    ----------
    sysid, compid : int
        MAVLink-style system and component ids.
    boot : int
        This incarnation (the process's start, wall ns): new after a restart.
    instance : int
        The run instance the process belongs to (0: unspecified).
    """

    sysid: int
    compid: int
    boot: int = 0
    instance: int = 0


class LinkPublisher:
    """Publishes one kind of message on one key with a MAVLink-style header."""

    def __init__(self, bus: Bus, key: str, kind: str, sender: Sender, clock: Clock) -> None:
        self._bus = bus
        self.key = key
        self.kind = kind
        self.sender = sender
        self._clock = clock
        self.seq = 0
        bus.advertise(key)

    def send(self, t: float, values: Sequence[object]) -> bytes:
        """Publish the body `values` (model field order) at simulated time `t`."""
        s = self.sender
        payload = encode_fields(self.kind, s.sysid, s.compid, self.seq, self._clock.wall_ns(), t, list(values), s.boot, s.instance)
        self._bus.publish(self.key, payload)
        self.seq += 1
        return payload

    def send_message(self, message_body: dict[str, object], t: float) -> bytes:
        """Publish a message given as a dict of body fields (for rarer kinds)."""
        cls = MESSAGE_TYPES[self.kind]
        s = self.sender
        header = Header(sysid=s.sysid, compid=s.compid, seq=self.seq, stamp=self._clock.wall_ns(), t=t, boot=s.boot, instance=s.instance)
        payload = cls(header=header, **message_body).model_dump_json().encode()
        self._bus.publish(self.key, payload)
        self.seq += 1
        return payload


class RowPublisher:
    """Publishes one sender's message of one kind on each of several keys at once (the world's measured pose
    of every vehicle), encoded together by :func:`bus.codec.encode_rows`: the bytes each key's own
    :class:`LinkPublisher` would send, at about half the cost.

    Every key gets one message a :meth:`send`, so one sequence number serves them all: each key's goes up by
    one a message, as its own publisher's would. The messages of a send share its stamp.
    """

    def __init__(self, bus: Bus, keys: Sequence[str], kind: str, sender: Sender, clock: Clock) -> None:
        if kind not in ROW_KINDS:  # refused here, at the start, rather than by encode_rows at the first send
            raise ValueError(f"{kind}: encode_rows takes only {', '.join(sorted(ROW_KINDS))}")
        self._bus = bus
        self.keys = tuple(keys)
        self.kind = kind
        self.sender = sender
        self._clock = clock
        self._sysids = [sender.sysid] * len(self.keys)
        self.seq = 0
        for key in self.keys:
            bus.advertise(key)

    def send(self, t: float, rows: Sequence[Sequence[object]], skip: Sequence[bool] | None = None) -> list[bytes]:
        """Publish ``rows[i]`` (the body, in model field order) on ``keys[i]``, at simulated time `t`; not the keys
        whose `skip` is true (their receivers count the message lost: it was not sent)."""
        if len(rows) != len(self.keys):
            raise ValueError(f"{self.kind}: {len(rows)} rows for {len(self.keys)} keys")
        s = self.sender
        payloads = encode_rows(self.kind, self._sysids, s.compid, self.seq, self._clock.wall_ns(), t, rows, s.boot, s.instance)
        publish = self._bus.publish
        for index, (key, payload) in enumerate(zip(self.keys, payloads)):
            if skip is None or not skip[index]:
                publish(key, payload)
        self.seq += 1
        return payloads


def _reason(error: ValidationError) -> str:
    kinds = {item["type"] for item in error.errors()}
    if "json_invalid" in kinds or "json_type" in kinds:
        return "malformed"
    if "finite_number" in kinds:
        return "non_finite"
    return "schema"


@dataclass
class _Stream:
    """One incarnation's run of sequence numbers, as far as a receiver has followed it."""

    boot: int
    last_seq: int
    seen: deque[int] = field(default_factory=lambda: deque(maxlen=LinkReceiver.WINDOW))
    seen_set: set[int] = field(default_factory=set)
    missing: set[int] = field(default_factory=set)

    def continues(self, boot: int, seq: int) -> bool:
        """Whether (boot, seq) is the next message of this stream, gaps within the window allowed."""
        return boot == self.boot and self.last_seq < seq <= self.last_seq + LinkReceiver.WINDOW

    def remember(self, seq: int) -> None:
        if len(self.seen) == self.seen.maxlen:
            self.seen_set.discard(self.seen[0])
        self.seen.append(seq)
        self.seen_set.add(seq)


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
        ``schema``, ``sysid``, ``instance`` (another run's message),
        ``future`` (stamp too far ahead of the receiver's clock, the sender's
        clock offset taken out once known),
        ``duplicate``, ``reordered`` (arrived after a newer one), ``old`` (a
        sequence number from before the window: a replay).
    lost : int
        Messages still missing from gaps in the sequence numbers.
    reordered, duplicated : int
        Late arrivals that filled a gap, and repeats of a seen message.
    restarts : int
        New incarnations of the sender accepted (another ``boot``).
    outliers : int
        Messages that started a stream which the sender's real stream then
        contradicted (accepted once, then the receiver went back).
    change : str
        What the latest accepted message did to the stream: ``""``,
        ``"restarted"`` (a new incarnation), ``"jumped"`` (a sequence jump
        past the window), or ``"outlier"`` (back to the real stream).
    latency_ms : LatencyHistogram
        Stamp-to-arrival times of all accepted messages, ms, as streaming
        quantiles (:mod:`bus.latency`); raw: across hosts they include the
        clock offset.
    last_latency_ms : float or None
        The latest of them.
    """

    WINDOW = 4096  # recent sequence numbers remembered for reorder/duplicate accounting

    def __init__(
        self, key: str, kind: str, sysid: int, future_tolerance_ns: int | None = None, instance: int | None = None
    ) -> None:
        self.key = key
        self.kind = kind
        self.sysid = sysid
        self.future_tolerance_ns = future_tolerance_ns
        self.instance = instance  # None: accept any run instance
        self.clock_offset_ns = 0  # the sender's clock minus ours, once estimated (bus.clock_sync)
        self.received = 0
        self.accepted = 0
        self.dropped: Counter[str] = Counter()
        self.lost = 0
        self.reordered = 0
        self.duplicated = 0
        self.restarts = 0
        self.outliers = 0
        self.change = ""
        self.latest: Message | None = None
        self.last_arrival_ns: int | None = None
        self.latency_ms = LatencyHistogram()
        self.last_latency_ms: float | None = None
        self._stream: _Stream | None = None
        self._previous: _Stream | None = None  # the stream before an unconfirmed switch
        self._retired: deque[_Stream] = deque(maxlen=8)  # superseded incarnations and outlier streams

    def change_event(self) -> tuple[str, str] | None:
        """The event the latest accepted message calls for, ``(what, detail)``, or None:
        ``sender_restarted`` (a new incarnation) or ``outlier_rejected`` (back to the real stream)."""
        if self.change == "restarted":
            return "sender_restarted", f"{self.kind}: new incarnation (boot {self.boot}), heard again at once"
        if self.change == "outlier":
            return "outlier_rejected", f"{self.kind}: back to the sender's own stream at seq {self.last_seq}"
        return None

    @property
    def last_seq(self) -> int | None:
        return None if self._stream is None else self._stream.last_seq

    @property
    def boot(self) -> int | None:
        return None if self._stream is None else self._stream.boot

    def accept(self, payload: bytes, arrival_ns: int | None = None) -> Message | None:
        """The message if it passes the checks, else None (and counted)."""
        self.received += 1
        self.change = ""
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
        if self.instance is not None and header.instance != self.instance:
            self.dropped["instance"] += 1
            return None
        ahead = header.stamp - self.clock_offset_ns - arrival_ns if arrival_ns is not None else 0
        if self.future_tolerance_ns is not None and ahead > self.future_tolerance_ns:
            self.dropped["future"] += 1
            return None
        if not self._follow(header.boot, header.seq):
            return None
        self.latest = message
        self.accepted += 1
        if arrival_ns is not None:
            self.last_arrival_ns = arrival_ns
            self.last_latency_ms = (arrival_ns - header.stamp) / 1e6
            self.latency_ms.add(self.last_latency_ms)
        return message

    def _follow(self, boot: int, seq: int) -> bool:
        """Sequence bookkeeping; False when the message is dropped."""
        stream = self._stream
        if stream is None:
            self._start(boot, seq)
            return True
        if stream.continues(boot, seq):
            if self._previous is not None:  # the new stream goes on: it is the real one
                self._retired.append(self._previous)
                self._previous = None
            self._advance(stream, seq)
            return True
        previous = self._previous
        if previous is not None and previous.continues(boot, seq):
            # the stream from before the switch goes on: the switch was an outlier
            self.outliers += 1
            if stream.boot != previous.boot:
                self.restarts -= 1
            self._retired.append(stream)
            self._stream, self._previous = previous, None
            self._advance(previous, seq)
            self.change = "outlier"
            return True
        for known in (stream, previous):
            if known is not None and boot == known.boot and seq <= known.last_seq:
                self._late(known, seq)
                return False
        for retired in self._retired:
            if retired.continues(boot, seq) or (boot == retired.boot != stream.boot):
                self.dropped["old"] += 1  # a superseded incarnation, or a stream found to be an outlier
                return False
        # a new stream: another incarnation, or a jump past the window; accepted at once
        if previous is None:
            self._previous = stream
        self.change = "restarted" if boot != stream.boot else "jumped"
        if boot != stream.boot:
            self.restarts += 1
        self._start(boot, seq)
        return True

    def _start(self, boot: int, seq: int) -> None:
        self._stream = _Stream(boot, seq)
        self._stream.remember(seq)

    def _advance(self, stream: _Stream, seq: int) -> None:
        if seq > stream.last_seq + 1:
            stream.missing.update(range(max(stream.last_seq + 1, seq - self.WINDOW), seq))
            self.lost += seq - stream.last_seq - 1
            if len(stream.missing) > self.WINDOW:  # forget the oldest gaps
                stream.missing = {s for s in stream.missing if s > seq - self.WINDOW}
        stream.remember(seq)
        stream.last_seq = seq

    def _late(self, stream: _Stream, seq: int) -> None:
        if seq in stream.missing:
            stream.missing.discard(seq)
            self.lost -= 1
            self.reordered += 1
            self.dropped["reordered"] += 1
        elif seq in stream.seen_set:
            self.duplicated += 1
            self.dropped["duplicate"] += 1
        else:
            self.dropped["old"] += 1
        stream.remember(seq)
