"""A study's results summarised over seeds: the median and the 10-90 % band of a figure per parameter value."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pyarrow as pa

from fleet.study.results import ResultsError


@dataclass(frozen=True)
class SummaryRow:
    """One x value of one line (`hue`) of one panel (`col`): the runs' figure over their seeds."""

    col: Any
    hue: Any
    x: Any
    runs: int
    median: float
    q10: float
    q90: float


def _order(values: Sequence[Any]) -> list[Any]:
    unique = list(dict.fromkeys(values))
    try:
        return sorted(unique)
    except TypeError:
        return unique


def summarize(table: pa.Table, x: str, y: str, hue: str | None = None, col: str | None = None) -> list[SummaryRow]:
    """The `y` figure of the runs that ended ``ok``, per value of `x` (and of `hue`, `col`), over their seeds.

    Raises :class:`~fleet.study.results.ResultsError` naming a column the results do not have.
    """
    names = table.column_names
    for role, name in (("--x", x), ("--y", y), ("--hue", hue), ("--col", col)):
        if name is not None and name not in names:
            known = [n for n in names if "." not in n or n.split(".")[0] not in ("final_formation_error", "loss", "latency_p50_ms")]
            raise ResultsError(f"{role} {name}: no such column (the results have: {', '.join(known[:20])}{', ...' if len(known) > 20 else ''})")
    data = table.to_pydict()
    ok = [k for k, status in enumerate(data["status"]) if status == "ok"]
    groups: dict[tuple[Any, Any, Any], list[float]] = {}
    for k in ok:
        value = data[y][k]
        key = (data[col][k] if col else None, data[hue][k] if hue else None, data[x][k])
        groups.setdefault(key, []).append(math.nan if value is None else float(value))
    rows = []
    for c in _order([key[0] for key in groups]):
        for h in _order([key[1] for key in groups if key[0] == c]):
            for v in _order([key[2] for key in groups if key[:2] == (c, h)]):
                values = np.array(groups[(c, h, v)])
                finite = values[np.isfinite(values)]
                if finite.size:
                    q10, median, q90 = np.quantile(finite, [0.1, 0.5, 0.9]).tolist()
                else:
                    q10 = median = q90 = math.nan
                rows.append(SummaryRow(c, h, v, int(values.size), median, q10, q90))
    return rows
