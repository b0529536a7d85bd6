"""A family of crossing cases for the collision filter: fleets whose paths to their places cross.

Every case is feasible: each place is at least ``R + 2 l`` (1.5 m, with R = 1 m) from every other all run, so a
filter that does its job lets the formation form. Start poses are drawn around each case's geometry from a seed.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

KINDS = ("swap", "pass", "ahead", "converge")
MIN_DISTANCE = 1.0
LIMITS = {"v_max": 3.0, "omega_max": 2.0}


def crossing(kind: str, seed: int, tracking: str = "kanayama") -> dict[str, Any]:
    """A TOML-shaped config of crossing case `kind` (:data:`KINDS`) drawn from `seed`.

    - ``swap``: four vehicles start on the wrong sides of their formation (``configs/swap_safety.toml``);
    - ``pass``: a follower starts behind its leader and its place is ahead of it;
    - ``ahead``: a follower starts ahead of its leader and its place is behind it;
    - ``converge``: three vehicles whose straight paths to their places cross at one point.

    `tracking`: ``"kanayama"`` on a straight line at 1 m/s, or ``"paper"``: the paper's consensus law
    (diffusive, feedforward) around a circle of 8 m at 0.3 rad/s, the fleet the issue was found on.
    """
    rng = np.random.default_rng(seed)

    def jitter(size: float = 0.3) -> float:
        return float(rng.uniform(-size, size))

    if kind == "swap":
        vehicles = [("v1", (-4 + jitter(), -3 + jitter(), jitter())), ("v2", (-4 + jitter(), 3 + jitter(), jitter())),
                    ("v3", (-8 + jitter(), -3.2 + jitter(), jitter())), ("v4", (-8 + jitter(), 2.8 + jitter(), jitter()))]
        edges = [("r", "v1", (4.0, -3.0)), ("r", "v2", (4.0, 3.0)), ("v1", "v3", (4.0, 0.0)), ("v2", "v4", (4.0, 0.0))]
    elif kind == "pass":
        vehicles = [("v1", (-2 + jitter(), jitter(0.1), jitter(0.1))), ("v2", (-5 + jitter(), jitter(0.2), jitter(0.1)))]
        edges = [("r", "v1", (2.0, 0.0)), ("v1", "v2", (-3.0, 0.0))]
    elif kind == "ahead":
        vehicles = [("v1", (-4 + jitter(), jitter(0.1), jitter(0.1))), ("v2", (jitter(), jitter(0.2), jitter(0.1)))]
        edges = [("r", "v1", (2.0, 0.0)), ("v1", "v2", (3.0, 0.0))]
    elif kind == "converge":
        angles = np.deg2rad([90.0, 210.0, 330.0]) + jitter(0.2)
        vehicles = [(f"v{k + 1}", (-6 + 4 * math.cos(a), 4 * math.sin(a), jitter())) for k, a in enumerate(angles)]
        places = np.deg2rad([270.0, 30.0, 150.0])  # each across the point from where it starts
        edges = [("r", f"v{k + 1}", (2.0 - 2.2 * math.cos(a), -2.2 * math.sin(a))) for k, a in enumerate(places)]
    else:
        raise ValueError(f"unknown crossing case '{kind}' (one of {', '.join(KINDS)})")
    duration = 60.0
    reference: dict[str, Any] = {"kind": "line", "start": [0.0, 0.0], "heading": 0.0, "speed": 1.0}
    controller: dict[str, Any] = {"law": "consensus", "tracking": "kanayama", "c1": 1.0, "c2": 1.0, "c3": 1.0, "refvel0": [1.0, 0.0]}
    if tracking == "paper":
        reference = {"kind": "circle", "center": [0.0, 8.0], "radius": 8.0, "rate": 0.3, "phase": -math.pi / 2}
        controller = {"law": "consensus", "c1": 0.6, "c2": 0.3, "coupling": "diffusive", "estimator": "feedforward",
                      "refvel0": [2.4, 0.3]}
        duration = 90.0  # the paper's law closes cross-track errors at about omega_r^2 / c2
    return {
        "run": {"name": f"{kind}{seed}", "duration": duration, "dt": 0.01, "log_rate": 20.0, "control_rate": 20.0},
        "reference": reference, "controller": controller,
        "safety": {"min_distance": MIN_DISTANCE}, "limits": dict(LIMITS),
        "vehicles": [{"name": name, "pose": list(pose)} for name, pose in vehicles],
        "edges": [{"leader": leader, "follower": follower, "d": list(d)} for leader, follower, d in edges],
    }
