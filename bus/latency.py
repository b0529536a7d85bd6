"""Streaming latency quantiles: a log-binned histogram with a bounded relative error.

A link report gives percentiles over a whole run. Keeping every sample and
sorting them once a second cost 4.8 ms per topic once 100 000 had gathered,
under the vehicle's decision lock. Here each sample only increments a bin
(O(1), a fraction of a microsecond) and the quantiles of a report take one
cumulative sum over the few hundred bins and a bisection (numpy); the
answer is within ``relative_error`` of the exact sample quantile (the bins
are geometric, as in HdrHistogram and DDSketch). Values
may be negative (latencies between hosts whose clocks differ): the bins
mirror around zero. The maximum is exact.
"""

from __future__ import annotations

import math
from array import array
from collections.abc import Sequence

import numpy as np


class LatencyHistogram:
    """Quantiles of a stream of values (ms), to within a relative error.

    Parameters
    ----------
    relative_error : float
        Bound on ``|estimate - exact| / |exact|`` of any quantile, in (0, 0.5).
    floor : float
        Values with ``|x| < floor`` count as zero (ms).
    """

    def __init__(self, relative_error: float = 0.005, floor: float = 1e-3) -> None:
        if not 0.0 < relative_error < 0.5:
            raise ValueError(f"relative_error must be in (0, 0.5), got {relative_error}")
        if floor <= 0.0:
            raise ValueError(f"floor must be > 0, got {floor}")
        # bin k >= 1 holds |x| in [floor * g^(k-1), floor * g^k); its midpoint is within relative_error of all of them
        self._growth = (1.0 + relative_error) / (1.0 - relative_error)
        self._log_growth = math.log(self._growth)
        self._floor = floor
        # the counts of bins low, low + 1, ... (negative bins hold negative values): dense, so that the
        # quantiles' cumulative sum is one numpy call (a dict's sorted walk took 59 us with 600 bins), in an
        # array.array: a count goes up in a fraction of a numpy item's += (every message), and numpy reads
        # the same buffer without a copy (every report)
        self._low = 0
        self._counts = array("q")
        self.count = 0
        self.max = -math.inf

    def add(self, value: float) -> None:
        """Count one value."""
        magnitude = abs(value)
        if magnitude < self._floor:
            key = 0
        else:
            key = 1 + int(math.log(magnitude / self._floor) / self._log_growth)
            if value < 0:
                key = -key
        index = key - self._low
        if not 0 <= index < len(self._counts):
            index = self._cover(key)
        self._counts[index] += 1
        self.count += 1
        if value > self.max:
            self.max = value

    def _cover(self, key: int) -> int:
        """Widen the bins to hold `key` (rare: only a value beyond every earlier one does it); its index."""
        counts = self._counts
        if len(counts) == 0:
            self._low, self._counts = key, array("q", [0])
        elif key < self._low:
            self._counts = array("q", [0] * (self._low - key)) + counts
            self._low = key
        else:
            self._counts = counts + array("q", [0] * (key - self._low - len(counts) + 1))  # a new array: never resized under a reader
        return key - self._low

    def _value(self, key: int) -> float:
        if key == 0:
            return 0.0
        low = self._floor * self._growth ** (abs(key) - 1)
        middle = 2.0 * low * self._growth / (1.0 + self._growth)  # within relative_error of the whole bin
        return middle if key > 0 else -middle

    def quantile(self, q: float) -> float:
        """The `q`-quantile (0 <= q <= 1) of the values so far, as ``numpy.quantile(values, q, method="lower")``; 0.0 if none."""
        return self.quantiles((q,))[0]

    def quantiles(self, qs: Sequence[float]) -> list[float]:
        """:meth:`quantile` of each of `qs`, from one pass over the bins (a vehicle's link report asks several
        of every topic once a second: one walk each cost 59 us with 600 bins, and 1.5 ms a report)."""
        for q in qs:
            if not 0.0 <= q <= 1.0:
                raise ValueError(f"q must be in [0, 1], got {q}")
        if self.count == 0:
            return [0.0 for _ in qs]
        running = np.cumsum(np.frombuffer(self._counts, dtype=np.int64))  # values in the bins up to each
        # the first bin holding the value of each 0-based rank
        found = np.searchsorted(running, [q * (self.count - 1) for q in qs], side="right").tolist()
        return [min(self._value(self._low + index), self.max) if index < running.shape[0] else self.max for index in found]

    @property
    def bins(self) -> int:
        """Bins held (memory), from the lowest to the highest occupied."""
        return len(self._counts)
