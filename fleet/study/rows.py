"""A study's row: the figures of one run, named as the results' columns.

Columns: one per parameter (named by its path) and ``seed``; then
``max_final_formation_error`` and, per vehicle, ``final_formation_error.NAME``
and ``max_formation_error_last_10pct.NAME`` (m); ``closest_approach`` (m,
with ``[safety]``); ``saturated_time.NAME`` (s, with ``[limits]``); per link,
``latency_p50_ms.LEADER->FOLLOWER`` and ``loss.LEADER->FOLLOWER`` (its pose
topic: the median delay of what arrived, and the lost fraction); and
``runner``, ``wall_time`` (s), ``status`` (``ok`` or ``failed``), ``error``,
``fleet_version`` and ``config_hash``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from fleet.analysis import RunLog, closest_approaches, report, saturated_time

# the columns every row has, after the parameters and before the per-vehicle and per-link ones
HEAD = ("seed", "max_final_formation_error")
TAIL = ("runner", "wall_time", "status", "error", "fleet_version", "config_hash")
PER_VEHICLE = ("final_formation_error", "max_formation_error_last_10pct")


def run_figures(run: RunLog, links: Mapping[str, tuple[float, float]]) -> dict[str, float | None]:
    """The figures of merit of a finished run, as columns (NaN where a run has no value).

    Parameters
    ----------
    run : RunLog
        The run's series (from its log, or kept while writing it).
    links : mapping of str to (float, float)
        Per link, its pose topic's latency p50 (ms) and lost fraction.
    """
    rows = report(run)
    figures: dict[str, float | None] = {"max_final_formation_error": max((r.final_formation_error for r in rows), default=None)}
    for r in rows:
        figures[f"final_formation_error.{r.name}"] = r.final_formation_error
        figures[f"max_formation_error_last_10pct.{r.name}"] = r.max_formation_error_last_10pct
    if run.config.safety is not None:
        approaches = closest_approaches(run)
        figures["closest_approach"] = approaches[0].distance if approaches else None
    if run.config.actuator_limits is not None:
        for name, seconds in saturated_time(run).items():
            figures[f"saturated_time.{name}"] = seconds
    for link, (latency, loss) in links.items():
        figures[f"latency_p50_ms.{link}"] = latency
        figures[f"loss.{link}"] = loss
    return figures


def figure_columns(vehicles: tuple[str, ...], links: tuple[str, ...], safety: bool, limits: bool) -> list[str]:
    """The figures' columns of a study whose points have these vehicles and links, in the results' order."""
    columns = [f"{kind}.{name}" for name in vehicles for kind in PER_VEHICLE]
    if safety:
        columns.append("closest_approach")
    if limits:
        columns += [f"saturated_time.{name}" for name in vehicles]
    columns += [f"{kind}.{link}" for link in links for kind in ("latency_p50_ms", "loss")]
    return columns


def row(point: Mapping[str, Any], seed: int, figures: Mapping[str, float | None], **tail: Any) -> dict[str, Any]:
    """A row: the point's values, the seed, the figures and the tail columns (:data:`TAIL`)."""
    missing = set(TAIL) - set(tail)
    if missing:
        raise ValueError(f"a row needs {', '.join(sorted(missing))}")
    return {**point, "seed": seed, **figures, **tail}
