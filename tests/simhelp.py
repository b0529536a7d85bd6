"""Small helpers for tests that run the in-process simulator."""

from __future__ import annotations

from typing import Any

import numpy as np

from fleet.config import parse_config
from fleet.simulator import Simulation, Snapshot


def run(data: dict[str, Any]) -> tuple[np.ndarray, np.ndarray, list[Snapshot]]:
    """Simulate a TOML-shaped dict; returns times (K,), formation errors (K, N) and the snapshots."""
    config = parse_config(data)
    snaps: list[Snapshot] = []
    Simulation(config).run(snaps.append)
    offsets = config.graph.formation_offsets()
    t = np.array([s.t for s in snaps])
    err = np.array([np.hypot(*(s.reference[None, :2] + offsets - s.pose[:, :2]).T) for s in snaps])
    return t, err, snaps
