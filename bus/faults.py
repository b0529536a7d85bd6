"""Deterministic fault injection at the receiving end of a link.

A link is one leader topic as heard by one follower. Each
:class:`~fleet.config.FaultConfig` that matches a link is applied in order:
a blackout window (simulated time of sending) drops, ``drop`` drops with that
probability, ``delay_ms`` plus a uniform ``±jitter_ms`` delays (simulated
milliseconds). The draws are a hash of (seed, link, topic, seq), so the same
message meets the same fate in every run and in every process.
"""

from __future__ import annotations

import hashlib
import re
import struct
from dataclasses import dataclass

from fleet.config import FaultConfig

_SEQ = re.compile(rb'"seq":(\d+)')
_T = re.compile(rb'"t":(-?[0-9.eE+-]+)')


@dataclass(frozen=True)
class Fate:
    """What happens to one message: dropped, or delivered after `delay` simulated seconds."""

    dropped: bool
    delay: float
    reason: str = ""


def _uniforms(seed: int, link: str, topic: str, seq: int) -> tuple[float, float]:
    digest = hashlib.blake2b(f"{seed}|{link}|{topic}|{seq}".encode(), digest_size=16).digest()
    a, b = struct.unpack("<QQ", digest)
    return a / 2**64, b / 2**64


class LinkFaults:
    """The faults of one link (`leader` as heard by `follower`, on `topic`)."""

    def __init__(self, faults: list[FaultConfig], leader: str, follower: str, topic: str) -> None:
        self.faults = [f for f in faults if f.matches(leader, follower)]
        self.link = f"{leader}->{follower}"
        self.topic = topic

    def __bool__(self) -> bool:
        return bool(self.faults)

    def fate(self, payload: bytes) -> Fate:
        """The fate of `payload`; messages without a readable header pass untouched
        (the link layer counts them as bad)."""
        seq_match, t_match = _SEQ.search(payload), _T.search(payload)
        if not self.faults or seq_match is None or t_match is None:
            return Fate(False, 0.0)
        seq = int(seq_match.group(1))
        try:
            sent = float(t_match.group(1))
        except ValueError:
            return Fate(False, 0.0)
        delay = 0.0
        for fault in self.faults:
            if any(start <= sent < end for start, end in fault.blackout):
                return Fate(True, 0.0, "blackout")
            drop_draw, jitter_draw = _uniforms(fault.seed, self.link, self.topic, seq)
            if drop_draw < fault.drop:
                return Fate(True, 0.0, "drop")
            delay += (fault.delay_ms + fault.jitter_ms * (2.0 * jitter_draw - 1.0)) / 1000.0
        return Fate(False, max(0.0, delay))


_FLAG = re.compile(r"^(?P<link>[^=]+)=(?P<value>.+)$")


def parse_fault_flags(
    delay: list[str] = (), jitter: list[str] = (), drop: list[str] = (), blackout: list[str] = ()
) -> list[FaultConfig]:
    """``--delay v2->v1=200ms`` and friends, as one :class:`FaultConfig` per link.

    Raises ValueError naming the flag for anything it cannot read.
    """
    per_link: dict[str, dict[str, object]] = {}

    def entry(flag: str, text: str) -> tuple[str, str]:
        match = _FLAG.match(text.strip())
        if match is None:
            raise ValueError(f"--{flag} {text!r}: expected LEADER->FOLLOWER=VALUE")
        return match.group("link").strip(), match.group("value").strip()

    def milliseconds(flag: str, value: str) -> float:
        number = value[:-2] if value.endswith("ms") else value[:-1] if value.endswith("s") else value
        try:
            result = float(number) * (1.0 if value.endswith("ms") else 1000.0 if value.endswith("s") else 1.0)
        except ValueError:
            raise ValueError(f"--{flag} {value!r}: expected a duration such as 200ms or 0.2s") from None
        if result < 0:
            raise ValueError(f"--{flag} {value!r}: must be >= 0")
        return result

    for text in delay:
        link, value = entry("delay", text)
        per_link.setdefault(link, {})["delay_ms"] = milliseconds("delay", value)
    for text in jitter:
        link, value = entry("jitter", text)
        per_link.setdefault(link, {})["jitter_ms"] = milliseconds("jitter", value)
    for text in drop:
        link, value = entry("drop", text)
        try:
            probability = float(value.rstrip("%")) / (100.0 if value.endswith("%") else 1.0)
        except ValueError:
            raise ValueError(f"--drop {value!r}: expected a probability such as 0.3 or 30%") from None
        per_link.setdefault(link, {})["drop"] = probability
    for text in blackout:
        link, value = entry("blackout", text)
        try:
            start, end = (float(part) for part in value.split(":"))
        except ValueError:
            raise ValueError(f"--blackout {value!r}: expected START:END in simulated seconds, e.g. 10:15") from None
        per_link.setdefault(link, {}).setdefault("blackout", []).append((start, end))  # type: ignore[union-attr]
    faults = []
    for link, fields in per_link.items():
        try:
            faults.append(FaultConfig(link=link, **fields))
        except Exception as error:  # pydantic's message names the field
            raise ValueError(f"fault on {link!r}: {error}") from None
    return faults
