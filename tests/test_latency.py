"""Streaming latency quantiles against numpy's exact ones."""

from __future__ import annotations

import numpy as np
import pytest

from bus.latency import LatencyHistogram


@pytest.mark.parametrize("shift", [0.0, -40.0])  # negative: a clock offset between hosts
def test_quantiles_are_within_the_relative_error_of_the_exact_ones(shift: float) -> None:
    rng = np.random.default_rng(1)
    values = rng.lognormal(mean=0.0, sigma=1.5, size=20_000) + shift  # ms, heavy-tailed like real links
    histogram = LatencyHistogram(relative_error=0.005)
    for value in values.tolist():
        histogram.add(value)
    for q in (0.0, 0.01, 0.5, 0.9, 0.95, 0.99, 1.0):
        exact = float(np.quantile(values, q, method="lower"))
        assert histogram.quantile(q) == pytest.approx(exact, rel=0.005, abs=1e-3), q
    assert histogram.max == values.max() and histogram.count == values.size


def test_memory_is_bounded_by_the_range_not_the_count() -> None:
    histogram = LatencyHistogram(relative_error=0.01)
    for k in range(200_000):
        histogram.add(0.1 + (k % 1000) * 0.01)  # 0.1 .. 10 ms
    assert histogram.bins < 300  # log(100) / log(1.02) ~ 233 bins


def test_empty_and_bad_arguments() -> None:
    assert LatencyHistogram().quantile(0.5) == 0.0
    with pytest.raises(ValueError, match="relative_error"):
        LatencyHistogram(relative_error=0.0)
    with pytest.raises(ValueError, match="q must be"):
        LatencyHistogram().quantile(1.5)


def test_several_quantiles_at_once_are_each_of_them_and_the_order_of_adding_does_not_matter() -> None:
    values = np.random.default_rng(2).normal(0.0, 5.0, size=5_000)  # both signs: bins grow below and above
    forward, backward = LatencyHistogram(), LatencyHistogram()
    for value in values.tolist():
        forward.add(value)
    for value in sorted(values.tolist(), reverse=True):
        backward.add(value)
    qs = (0.0, 0.25, 0.5, 0.95, 1.0)
    assert forward.quantiles(qs) == [forward.quantile(q) for q in qs] == backward.quantiles(qs)
    for q, estimate in zip(qs, forward.quantiles(qs)):
        assert estimate == pytest.approx(float(np.quantile(values, q, method="lower")), rel=0.005, abs=1e-3)
    assert LatencyHistogram().quantiles(qs) == [0.0] * len(qs)
