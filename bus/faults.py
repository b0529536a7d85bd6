"""Deterministic fault injection at the receiving end of a link.

A link is one leader topic as heard by one follower. The faults of
:class:`~fleet.config.FaultConfig` that match a link decide each message's
fate through :func:`fleet.core.links.fates`, the model the in-process
simulator applies too: a blackout window (simulated time of sending) drops,
``drop`` drops with that probability, ``delay_ms`` plus a uniform
``±jitter_ms`` delays (simulated milliseconds). The draws depend only on
(seed, link, topic, seq), so the same message meets the same fate in every
run, in every process and in ``fleet sim``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from pydantic import ValidationError

from bus.messages import decode_header
from fleet.config import LINK_PATTERN, FaultConfig
from fleet.core.links import fates, stream_key


@dataclass(frozen=True)
class Fate:
    """What happens to one message: dropped, or delivered after `delay` simulated seconds."""

    dropped: bool
    delay: float
    reason: str = ""


class LinkFaults:
    """The faults of one link (`leader` as heard by `follower`, on `topic`)."""

    def __init__(self, faults: list[FaultConfig], leader: str, follower: str, topic: str) -> None:
        matching = [f for f in faults if f.matches(leader, follower)]
        self.faults = tuple(f.params for f in matching)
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


_FLAG = re.compile(r"^(?P<link>[^=]+)=(?P<value>.+)$")
_LINK = re.compile(LINK_PATTERN)
_EXAMPLE = {"delay": "'v2->v1=200ms'", "jitter": "'v2->v1=20ms'", "drop": "'v2->v1=0.3'", "blackout": "'v2->v1=10:15'"}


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
            raise ValueError(f"--{flag} {text!r}: expected LEADER->FOLLOWER=VALUE, e.g. {_EXAMPLE[flag]}")
        link = match.group("link").strip()
        if _LINK.match(link) is None:
            raise ValueError(f"--{flag} {text!r}: the link {link!r} is not LEADER->FOLLOWER (vehicle names or *), e.g. {_EXAMPLE[flag]}")
        return link, match.group("value").strip()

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
            raise ValueError(f"--drop {text!r}: expected a probability such as 0.3 or 30%") from None
        if not 0.0 <= probability <= 1.0:
            raise ValueError(f"--drop {text!r}: a probability is from 0 to 1 (or 0% to 100%), e.g. {_EXAMPLE['drop']}")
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
        except ValidationError as error:  # one line: the field and pydantic's own words, without its address
            first = error.errors()[0]
            field = ".".join(str(part) for part in first["loc"])
            raise ValueError(f"the fault on {link!r}: {field}: {first['msg']}") from None
    return faults
