"""Pieces every agent process shares: inbox queue, heartbeats, stop flag."""

from __future__ import annotations

import os
import queue
import signal
import threading
from collections import Counter
from dataclasses import dataclass, field

from bus import keys
from bus.base import Bus
from bus.clock import Clock
from bus.link import LinkPublisher, LinkReceiver

HEARTBEAT_PERIOD = 1.0  # s of wall time


class Inbox:
    """Transport threads put ``(key, payload, arrival_ns)``; the agent's thread takes them."""

    def __init__(self, clock: Clock) -> None:
        self._queue: queue.Queue[tuple[str, bytes, int]] = queue.Queue()
        self._clock = clock

    def callback(self, key: str, payload: bytes) -> None:
        self._queue.put((key, payload, self._clock.wall_ns()))

    def get(self, timeout: float) -> tuple[str, bytes, int] | None:
        try:
            return self._queue.get(timeout=max(0.0, timeout))
        except queue.Empty:
            return None

    def drain(self) -> list[tuple[str, bytes, int]]:
        items = []
        while True:
            try:
                items.append(self._queue.get_nowait())
            except queue.Empty:
                return items


@dataclass
class Rates:
    """Message counts for the heartbeat's rx/tx rates."""

    rx: int = 0
    tx: int = 0
    _last_rx: int = 0
    _last_tx: int = 0
    _last_time: float | None = None

    def per_second(self, now: float) -> tuple[float, float]:
        if self._last_time is None or now <= self._last_time:
            rates = (0.0, 0.0)
        else:
            span = now - self._last_time
            rates = ((self.rx - self._last_rx) / span, (self.tx - self._last_tx) / span)
        self._last_rx, self._last_tx, self._last_time = self.rx, self.tx, now
        return rates


@dataclass
class Heartbeater:
    """Publishes a heartbeat every :data:`HEARTBEAT_PERIOD` of wall time."""

    publisher: LinkPublisher
    role: str
    clock: Clock
    rates: Rates = field(default_factory=Rates)
    next_due: float = 0.0

    def due(self) -> bool:
        return self.clock.monotonic() >= self.next_due

    def beat(
        self,
        t: float,
        status: str,
        subscriptions: tuple[str, ...],
        leader_age: dict[str, float] | None = None,
        dropped: Counter[str] | None = None,
        heard: list[str] | None = None,
    ) -> None:
        now = self.clock.monotonic()
        rx, tx = self.rates.per_second(now)
        self.publisher.send_message(
            {
                "role": self.role,
                "status": status,
                "subscriptions": list(subscriptions),
                "leader_age": leader_age or {},
                "rx_rate": rx,
                "tx_rate": tx,
                "dropped": dict(dropped or {}),
                "pid": os.getpid(),
                "heard": heard or [],
            },
            t,
        )
        self.rates.tx += 1
        self.next_due = now + HEARTBEAT_PERIOD


def heartbeater(bus: Bus, run: str, name: str, role: str, sysid: int, compid: int, clock: Clock) -> Heartbeater:
    return Heartbeater(LinkPublisher(bus, keys.heartbeat(run, name), "heartbeat", sysid, compid, clock), role, clock)


def total_dropped(receivers: list[LinkReceiver]) -> Counter[str]:
    total: Counter[str] = Counter()
    for receiver in receivers:
        total.update(receiver.dropped)
    return total


def stop_on_signals() -> threading.Event:
    """An event set by SIGINT or SIGTERM (the main thread of a process only)."""
    stop = threading.Event()

    def handler(signum: int, frame: object) -> None:
        stop.set()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
    return stop

