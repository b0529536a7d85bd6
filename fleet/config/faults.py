"""The fault flags of ``fleet up`` and ``fleet sim`` (``--delay v2->v1=200ms`` and friends) as fault tables."""

from __future__ import annotations

import re
from collections.abc import Sequence
from typing import Any

from pydantic import ValidationError

from fleet.config.model import FaultConfig
from fleet.core.names import LINK_PATTERN

_FLAG = re.compile(r"^(?P<link>[^=]+)=(?P<value>.+)$")
_LINK = re.compile(LINK_PATTERN)
_EXAMPLE = {"delay": "'v2->v1=200ms'", "jitter": "'v2->v1=20ms'", "drop": "'v2->v1=0.3'", "blackout": "'v2->v1=10:15'"}


def parse_fault_flags(
    delay: Sequence[str] = (), jitter: Sequence[str] = (), drop: Sequence[str] = (), blackout: Sequence[str] = ()
) -> list[FaultConfig]:
    """``--delay v2->v1=200ms`` and friends, as one :class:`FaultConfig` per link.

    Raises ValueError naming the flag for anything it cannot read.
    """
    per_link: dict[str, dict[str, Any]] = {}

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
        per_link.setdefault(link, {}).setdefault("blackout", []).append((start, end))
    faults = []
    for link, fields in per_link.items():
        try:
            faults.append(FaultConfig(link=link, **fields))
        except ValidationError as error:  # one line: the field and pydantic's own words, without its address
            first = error.errors()[0]
            field = ".".join(str(part) for part in first["loc"])
            raise ValueError(f"the fault on {link!r}: {field}: {first['msg']}") from None
    return faults
