"""Deterministic fault injection at the receiving end of a link.

A link is one leader topic as heard by one follower. The faults of
:class:`~fleet.config.FaultConfig` that match a link (their
:class:`~fleet.core.links.FaultParams`) decide each message's
fate through :func:`fleet.core.links.fates`, the model the in-process
simulator applies too: a blackout window (simulated time of sending) drops,
``drop`` drops with that probability, ``delay_ms`` plus a uniform
``±jitter_ms`` delays (simulated milliseconds). The draws depend only on
(seed, link, topic, seq), so the same message meets the same fate in every
run, in every process and in ``fleet sim``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from pydantic import ValidationError

from bus.codec import decode_header
from fleet.core.links import FaultParams, fates, stream_key


@dataclass(frozen=True)
class Fate:
    """What happens to one message: dropped, or delivered after `delay` simulated seconds."""

    dropped: bool
    delay: float
    reason: str = ""


class LinkFaults:
    """The faults of one link (`leader` as heard by `follower`, on `topic`): those of the run that match it."""

    def __init__(self, faults: Sequence[FaultParams], leader: str, follower: str, topic: str) -> None:
        self.faults = tuple(faults)
        self.link = f"{leader}->{follower}"
        self.topic = topic
        self._keys = tuple(stream_key(f.seed, self.link, topic) for f in self.faults)

    def __bool__(self) -> bool:
        return bool(self.faults)

    def fate(self, payload: bytes) -> Fate:
        """The fate of `payload`; messages without a readable header pass untouched
        (the link layer counts them as bad)."""
        if not self.faults:
            return Fate(False, 0.0)
        try:
            header = decode_header(payload)
        except ValidationError:
            return Fate(False, 0.0)
        dropped, delay = fates(self.faults, self._keys, [header.seq], header.t)
        if dropped[0]:
            blackout = any(start <= header.t < end for f in self.faults for start, end in f.blackout)
            return Fate(True, 0.0, "blackout" if blackout else "drop")
        return Fate(False, float(delay[0]))
