"""The tracking laws, and the registry the config names them from (``[controller].tracking``).

- :mod:`fleet.core.laws.base`: what a law is (:class:`Law`) and its parameters (:class:`LawParams`);
- :mod:`fleet.core.laws.paper`: the paper's (13) and (15);
- :mod:`fleet.core.laws.kanayama`: Kanayama's.

A new law is one module here and one entry in :data:`LAWS`.
"""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType

from fleet.core.laws.base import Law, LawParams, certify
from fleet.core.laws.kanayama import KanayamaLaw
from fleet.core.laws.paper import PaperLaw

PAPER = PaperLaw()
KANAYAMA = KanayamaLaw()
LAWS: Mapping[str, Law] = MappingProxyType({law.name: law for law in (PAPER, KANAYAMA)})


def law_named(name: str) -> Law:
    """The registered law called `name`; ValueError naming the known ones for any other."""
    try:
        return LAWS[name]
    except KeyError:
        raise ValueError(f"unknown tracking law {name!r} (known: {', '.join(LAWS)})") from None


__all__ = ["KANAYAMA", "LAWS", "PAPER", "Law", "LawParams", "certify", "law_named"]
