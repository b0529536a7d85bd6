"""The world's benchmark runs and prints its figures (small, so that it cannot rot unseen)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parent.parent / "benchmarks" / "bench_world.py"


def test_the_world_benchmark_prints_its_figures_as_a_last_json_line() -> None:
    done = subprocess.run([sys.executable, str(BENCH), "--vehicles", "10", "--periods", "20", "--rounds", "1"],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    figures = json.loads(done.stdout.strip().splitlines()[-1])
    assert figures["vehicles"] == 10
    for name in ("world_us_per_period", "baseline_us_per_period", "poses_one_each_us", "poses_one_call_us"):
        assert figures[name] > 0, name
    # one round: its ratio, computed from seconds, is the microseconds' quotient up to rounding
    assert figures["world_over_baseline"] == pytest.approx(figures["world_us_per_period"] / figures["baseline_us_per_period"], rel=1e-12)
