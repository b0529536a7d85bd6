"""Clock offsets between processes from two-way exchanges, in the manner of NTP (pure: no I/O).

A follower sends its wall clock ``t1``; the leader answers with ``t2`` (when it
received the request) and ``t3`` (when it answered), by its own clock; the
follower notes ``t4`` on receipt. Then

- offset ``theta = ((t2 - t1) + (t3 - t4)) / 2`` (leader clock minus follower clock),
- round-trip delay ``delta = (t4 - t1) - (t3 - t2)``,

and the true offset lies within ``theta ± delta / 2``. As NTP's clock filter
does, the estimate is the exchange of least delay among the recent ones (the
least queued, so the least asymmetric).
"""

from __future__ import annotations

import json
from collections import deque
from dataclasses import dataclass

from bus.clock import Clock


@dataclass(frozen=True)
class OffsetEstimate:
    """A clock offset, ns: ``offset`` (leader minus follower) within ``± uncertainty``."""

    offset: int
    uncertainty: int
    exchanges: int


def request(t1: int) -> bytes:
    """A follower's request payload."""
    return json.dumps({"t1": t1}).encode()


def answer(payload: bytes, t2: int, t3: int) -> bytes:
    """The leader's answer to `payload` (received at its `t2`, answered at its `t3`)."""
    t1 = int(json.loads(payload)["t1"])
    return json.dumps({"t1": t1, "t2": t2, "t3": t3}).encode()


def serve(clock: Clock, payload: bytes) -> bytes:
    """Answer a request with `clock` (a queryable's handler); a malformed one gets ``{}``."""
    received = clock.wall_ns()
    try:
        return answer(payload, received, clock.wall_ns())
    except (ValueError, KeyError, TypeError):
        return b"{}"


class ClockFilter:
    """The recent exchanges with one peer, and the offset they give."""

    def __init__(self, keep: int = 8) -> None:
        self._samples: deque[tuple[int, int]] = deque(maxlen=keep)  # (delay, offset)
        self.exchanges = 0

    def add(self, t1: int, t2: int, t3: int, t4: int) -> None:
        """One exchange (ns); impossible ones (negative delay) are ignored."""
        delay = (t4 - t1) - (t3 - t2)
        if delay < 0:
            return
        self._samples.append((delay, ((t2 - t1) + (t3 - t4)) // 2))
        self.exchanges += 1

    def add_answer(self, payload: bytes, t4: int) -> bool:
        """An answer payload received at `t4`; False (and ignored) if it does not parse."""
        try:
            data = json.loads(payload)
            self.add(int(data["t1"]), int(data["t2"]), int(data["t3"]), t4)
        except (ValueError, KeyError, TypeError):
            return False
        return True

    def estimate(self) -> OffsetEstimate | None:
        if not self._samples:
            return None
        delay, offset = min(self._samples)
        return OffsetEstimate(offset, delay // 2, self.exchanges)
