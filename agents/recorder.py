"""The recorder process: every message of the run into an MCAP log.

Subscribes to ``fleet/{run}/**`` and writes each payload unchanged, with
``log_time`` = its arrival (wall ns); the sender's stamp and seq are in the
payload's header. It writes through foxglove-sdk's Rust MCAP writer
(:class:`fleet.chunked_log.ChunkedLogWriter`, zstd chunks) and closes a chunk
every ``flush_period`` seconds, so a SIGKILL loses at most about that much;
SIGINT/SIGTERM finalize the log, and so
does the end of the run (the world's ``finished``), after :data:`LINGER` s for
the last messages. Only messages of its own run instance are written.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

from pydantic import ValidationError

from agents.common import Heartbeater, RunWatch, Stop, heartbeater
from bus import keys
from bus.base import Bus
from bus.clock import Clock
from bus.link import Sender
from bus.messages import COMPID_RECORDER, RECORDER_SYSID, decode_header
from fleet.config import FleetConfig
from fleet.chunked_log import ChunkedLogWriter

LINGER = 1.0  # s of wall time it keeps recording after the world finished: the last decisions and reports


@dataclass
class RecorderStats:
    written: int = 0
    skipped: int = 0  # keys that are not fleet keys (no schema to file them under)
    foreign: int = 0  # another run instance's messages, or no readable header


class RecorderAgent:
    """Writes what it hears to `out` over an injected bus and clock."""

    def __init__(
        self, config: FleetConfig, bus: Bus, clock: Clock, out: str | Path, flush_period: float = 0.5, instance: int = 0
    ) -> None:
        self.config = config
        self.instance = instance
        self.bus = bus
        self.clock = clock
        self.flush_period = flush_period
        self.writer = ChunkedLogWriter(out)
        self.writer.add_config(config)
        self.writer.flush()
        # a run has a few keys per process: parse each once (bounded, so that junk keys cannot grow it)
        self._parse_key = lru_cache(maxsize=1 << 16)(keys.parse)
        self._pending: deque[tuple[str, bytes, int]] = deque()
        self.heard: set[str] = set()  # processes whose heartbeats are in the log
        self.stats = RecorderStats()
        sender = Sender(RECORDER_SYSID, COMPID_RECORDER, clock.wall_ns(), instance)
        self.heart: Heartbeater = heartbeater(bus, config.run.name, keys.RECORDER, "recorder", sender, clock)
        self.watch = RunWatch(config.run.name, clock, instance)
        self.ended = ""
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
                topic = self._parse_key(key)
            except ValueError:
                self.stats.skipped += 1
                continue
            try:
                header = decode_header(payload)
            except ValidationError:
                header = None
            if header is None or header.instance != self.instance:
                self.stats.foreign += 1
                continue
            if topic.kind == "heartbeat" and topic.vehicle is not None:
                self.heard.add(topic.vehicle)
                if topic.vehicle == keys.WORLD:
                    self.watch.on_payload(key, payload)
            self.writer.write_raw(key, payload, arrival, header.stamp, header.seq)
            written += 1
        self.stats.written += written
        self.heart.rates.rx += written
        return written

    def run(self, stop: Stop) -> RecorderStats:
        """Record until `stop` is set or :data:`LINGER` s after the run ended; then finalize."""
        next_flush = self.clock.monotonic() + self.flush_period
        linger_until: float | None = None
        try:
            self.heart.beat(0.0, "recording", self.bus.subscriptions)
            while not stop.is_set():
                if linger_until is None and self.watch.ended():
                    self.ended = self.watch.ended()
                    linger_until = self.clock.monotonic() + LINGER
                if linger_until is not None and self.clock.monotonic() >= linger_until:
                    break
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


def run(config: FleetConfig, bus: Bus, clock: Clock, stop: Stop, out: str | Path, instance: int = 0) -> RecorderStats:
    """Record until `stop` is set or the run ends, then finalize the log."""
    return RecorderAgent(config, bus, clock, out, instance=instance).run(stop)
