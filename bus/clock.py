"""Clocks, injected into agents so that tests can drive time."""

from __future__ import annotations

import time
from typing import Protocol


class Clock(Protocol):
    """Wall time for stamps and pacing."""

    def wall_ns(self) -> int:
        """Wall clock, ns since the epoch (header stamps)."""
        ...

    def monotonic(self) -> float:
        """Monotonic seconds (pacing, timeouts)."""
        ...

    def sleep(self, seconds: float) -> None:
        ...


class SystemClock:
    """The real clock; `offset_s` shifts its wall clock (tests of hosts whose clocks disagree)."""

    def __init__(self, offset_s: float = 0.0) -> None:
        self._offset_ns = int(round(offset_s * 1e9))

    def wall_ns(self) -> int:
        return time.time_ns() + self._offset_ns

    def monotonic(self) -> float:
        return time.monotonic()

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds)


class ManualClock:
    """A clock that moves only when told to (unit tests)."""

    def __init__(self, start_ns: int = 1_700_000_000_000_000_000) -> None:
        self._ns = start_ns
        self._start = start_ns

    def wall_ns(self) -> int:
        return self._ns

    def monotonic(self) -> float:
        return (self._ns - self._start) / 1e9

    def sleep(self, seconds: float) -> None:
        self.advance(seconds)

    def advance(self, seconds: float) -> None:
        self._ns += int(round(seconds * 1e9))
