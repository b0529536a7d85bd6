"""The recorder process: every message of the run into an MCAP log.

Subscribes to ``fleet/{run}/**`` and writes each payload unchanged, with
``log_time`` = its arrival (wall ns) and ``publish_time`` = the sender's
header stamp. The log is unchunked and flushed every ``flush_period`` seconds,
so a SIGKILL loses at most about that much; SIGINT/SIGTERM finalize it.
"""

from __future__ import annotations

import re
import threading
from collections import deque
from dataclasses import dataclass
from pathlib import Path

from agents.common import Heartbeater, heartbeater
from bus import keys
from bus.base import Bus
from bus.clock import Clock
from bus.messages import COMPID_RECORDER, RECORDER_SYSID
from fleet.config import FleetConfig
from fleet.logfile import LogWriter

_STAMP = re.compile(rb'"stamp":(\d+)')
_SEQ = re.compile(rb'"seq":(\d+)')


@dataclass
class RecorderStats:
    written: int = 0
    skipped: int = 0  # keys that are not fleet keys (no schema to file them under)


class RecorderAgent:
    """Writes what it hears to `out` over an injected bus and clock."""

    def __init__(self, config: FleetConfig, bus: Bus, clock: Clock, out: str | Path, flush_period: float = 0.5) -> None:
        self.config = config
        self.bus = bus
        self.clock = clock
        self.flush_period = flush_period
        self.writer = LogWriter(out, chunked=False)
        self.writer.add_config(config)
        self.writer.flush()
        self._pending: deque[tuple[str, bytes, int]] = deque()
        self.heard: set[str] = set()  # processes whose heartbeats are in the log
        self.stats = RecorderStats()
        self.heart: Heartbeater = heartbeater(bus, config.run.name, keys.RECORDER, "recorder", RECORDER_SYSID, COMPID_RECORDER, clock)
        bus.subscribe(keys.everything(config.run.name), self._on_message)

    def _on_message(self, key: str, payload: bytes) -> None:
        # transport thread: only an append (atomic on a deque)
        self._pending.append((key, payload, self.clock.wall_ns()))

    def drain(self) -> int:
        """Write everything received so far; returns how many were written."""
        written = 0
        pending = self._pending
        while pending:
            key, payload, arrival = pending.popleft()
            try:
                topic = keys.parse(key)
            except ValueError:
                self.stats.skipped += 1
                continue
            if topic.kind == "heartbeat" and topic.vehicle is not None:
                self.heard.add(topic.vehicle)
            stamp = _STAMP.search(payload)
            seq = _SEQ.search(payload)
            self.writer.write_raw(key, payload, arrival, int(stamp.group(1)) if stamp else 0, int(seq.group(1)) if seq else 0)
            written += 1
        self.stats.written += written
        self.heart.rates.rx += written
        return written

    def run(self, stop: threading.Event) -> RecorderStats:
        next_flush = self.clock.monotonic() + self.flush_period
        try:
            self.heart.beat(0.0, "recording", self.bus.subscriptions)
            while not stop.is_set():
                self.clock.sleep(0.02)
                self.drain()
                now = self.clock.monotonic()
                if now >= next_flush:
                    self.writer.flush()
                    next_flush = now + self.flush_period
                if self.heart.due():
                    self.heart.beat(0.0, f"recording: {self.stats.written} messages", self.bus.subscriptions, heard=sorted(self.heard))
        finally:
            self.drain()
            self.writer.close()
        return self.stats


def run(config: FleetConfig, bus: Bus, clock: Clock, stop: threading.Event, out: str | Path) -> RecorderStats:
    """Record until `stop` is set, then finalize the log."""
    return RecorderAgent(config, bus, clock, out).run(stop)
