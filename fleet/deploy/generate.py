"""Generated configs for benchmarks and scale tests: fleets on a tree."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import tomli_w

from fleet.config import FleetConfig, parse_config


def tree_config_data(
    n: int,
    branching: int = 3,
    spacing: float = 2.0,
    duration: float = 60.0,
    dt: float = 0.01,
    log_rate: float = 1.0,
    seed: int = 0,
    name: str | None = None,
) -> dict[str, Any]:
    """TOML-shaped dict of `n` vehicles on a `branching`-ary tree under the reference.

    Vehicle ``k`` (1-based) follows vehicle ``(k - 1) // branching`` (0 is the
    reference) and sits ``spacing`` metres behind and to one side of it; the
    reference drives a circle. Initial postures are the ideal ones plus noise
    drawn from `seed`.
    """
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    if branching < 1:
        raise ValueError(f"branching must be >= 1, got {branching}")
    rng = np.random.default_rng(seed)
    radius, rate = 50.0, 0.04
    vehicles: list[dict[str, Any]] = []
    edges: list[dict[str, Any]] = []
    ideal = {0: np.array([radius, 0.0])}  # reference at t = 0, heading +y
    for k in range(1, n + 1):
        parent = (k - 1) // branching
        slot = (k - 1) % branching - (branching - 1) / 2.0
        d = [spacing * slot, spacing]  # leader minus follower: behind (in -y) and to the side
        ideal[k] = ideal[parent] - np.array(d)
        x, y = ideal[k] + rng.normal(0.0, 0.5, 2)
        vehicles.append({"name": f"v{k}", "pose": [float(x), float(y), math.pi / 2 + float(rng.normal(0.0, 0.1))]})
        edges.append({"leader": "r" if parent == 0 else f"v{parent}", "follower": f"v{k}", "d": d})
    return {
        "run": {"name": name or f"tree{n}", "duration": duration, "dt": dt, "log_rate": log_rate},
        "reference": {"name": "r", "kind": "circle", "center": [0.0, 0.0], "radius": radius, "rate": rate},
        "controller": {"law": "consensus", "c1": 1.0, "c2": 1.0, "coupling": "diffusive", "estimator": "feedforward"},
        "vehicles": vehicles,
        "edges": edges,
    }


def tree_config(n: int, **options: Any) -> FleetConfig:
    """Validated :func:`tree_config_data`."""
    return parse_config(tree_config_data(n, **options))


def _without_none(value: Any) -> Any:
    """TOML has no null: an unset (None) field is left out, as a user would leave it out."""
    if isinstance(value, dict):
        return {k: _without_none(v) for k, v in value.items() if v is not None}
    if isinstance(value, (list, tuple)):
        return [_without_none(v) for v in value]
    return value


def dump_toml(data: dict[str, Any]) -> str:
    """TOML text of a config-shaped dict, for generated configs (None values are left out)."""
    return tomli_w.dumps(_without_none(data))
