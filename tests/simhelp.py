"""Small helpers for tests that run the in-process simulator."""

from __future__ import annotations

from typing import Any

import numpy as np

from fleet.config import parse_config
from fleet.sim.simulator import Simulation, Snapshot


def run(data: dict[str, Any]) -> tuple[np.ndarray, np.ndarray, list[Snapshot]]:
    """Simulate a TOML-shaped dict; returns times (K,), formation errors (K, N) and the snapshots."""
    config = parse_config(data)
    snaps: list[Snapshot] = []
    Simulation(config).run(snaps.append)
    t = np.array([s.t for s in snaps])
    reference = np.array([s.reference for s in snaps])
    places = config.graph.formation_positions(reference[:, :3], reference[:, 3:5])
    pose = np.array([s.pose for s in snaps])
    err = np.hypot(*(places - pose[:, :, :2]).transpose(2, 0, 1))
    return t, err, snaps
