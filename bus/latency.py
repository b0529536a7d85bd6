"""Streaming latency quantiles: a log-binned histogram with a bounded relative error.

A link report gives percentiles over a whole run. Keeping every sample and
sorting them once a second cost 4.8 ms per topic once 100 000 had gathered,
under the vehicle's decision lock. Here each sample only increments a bin
(O(1), a fraction of a microsecond) and a quantile walks the few hundred
occupied bins; the answer is within ``relative_error`` of the exact sample
quantile (the bins are geometric, as in HdrHistogram and DDSketch). Values
may be negative (latencies between hosts whose clocks differ): the bins
mirror around zero. The maximum is exact.
"""

from __future__ import annotations

import math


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
        self._counts: dict[int, int] = {}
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
        self._counts[key] = self._counts.get(key, 0) + 1
        self.count += 1
        if value > self.max:
            self.max = value

    def _value(self, key: int) -> float:
        if key == 0:
            return 0.0
        low = self._floor * self._growth ** (abs(key) - 1)
        middle = 2.0 * low * self._growth / (1.0 + self._growth)  # within relative_error of the whole bin
        return middle if key > 0 else -middle

    def quantile(self, q: float) -> float:
        """The `q`-quantile (0 <= q <= 1) of the values so far, as ``numpy.quantile(values, q, method="lower")``; 0.0 if none."""
        if not 0.0 <= q <= 1.0:
            raise ValueError(f"q must be in [0, 1], got {q}")
        if self.count == 0:
            return 0.0
        rank = q * (self.count - 1)  # 0-based rank of the wanted value
        seen = 0
        for key in sorted(self._counts):
            seen += self._counts[key]
            if seen > rank:
                return min(self._value(key), self.max)
        return self.max
