"""Reading a fleet log back as time series, and the figures of merit.

Works on logs of ``fleet sim`` and of the distributed ``fleet up`` alike:
per vehicle, its ``pose`` messages are the time base and the latest ``cmd``
and ``refvel`` at or before each pose (as-of join) complete the row.

- :mod:`fleet.analysis.run_log`: a log as a :class:`RunLog` (:func:`load_run`);
- :mod:`fleet.analysis.links`: the links' receptions and losses, the restarts;
- :mod:`fleet.analysis.figures`: the figures of merit ``fleet report`` prints.
"""

from __future__ import annotations

from fleet.analysis.figures import (
    CSV_COLUMNS,
    closest_approaches,
    csv_rows,
    divergence,
    fault_windows,
    link_lost_intervals,
    report,
    safety_events,
    saturated_time,
)
from fleet.analysis.run_log import RunLog, Series, load_run, run_from_series

__all__ = ["CSV_COLUMNS", "RunLog", "Series", "closest_approaches", "csv_rows", "divergence", "fault_windows", "link_lost_intervals",
           "load_run", "report", "run_from_series", "safety_events", "saturated_time"]
