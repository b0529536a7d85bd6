"""Kanayama's tracking law: no persistent excitation needed, certified on both sides of its boundary."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np
import pytest
from continuous_reference import simulate as continuous
from simhelp import run

from fleet.checking import check_config
from fleet.config import parse_config
from fleet.core.control import Coupling
from fleet.core.estimators import Estimator
from fleet.core.laws import KANAYAMA, LawParams, certify

HALF = {"x": 0.5, "y": 0.5, "theta": 0.5}


def _dag(reference: dict[str, Any], tracking: str, law: str = "consensus", duration: float = 60.0, **gains: float) -> dict[str, Any]:
    """r -> a, r -> b, {a, b} -> c, c -> d: four vehicles, c with two leaders, starting off their places
    (the basic law: the same places, every vehicle hearing the reference)."""
    data = {
        "run": {"name": "kanayama", "duration": duration, "dt": 0.01, "log_rate": 2.0},
        "reference": reference,
        "controller": {"law": law, "tracking": tracking, "c1": 1.0, "c2": 1.0, "c3": 1.0, "coupling": "diffusive",
                       "estimator": "feedforward", "refvel0": [1.0, 0.0], **gains},
        "vehicles": [{"name": "a", "pose": [-3.0, 3.5, 0.3]}, {"name": "b", "pose": [-2.0, -2.0, -0.4]},
                     {"name": "c", "pose": [-7.0, 1.0, 0.2]}, {"name": "d", "pose": [-9.0, -1.5, 0.0]}],
        "edges": [{"leader": "r", "follower": "a", "d": [2.0, -2.0]}, {"leader": "r", "follower": "b", "d": [2.0, 2.0]},
                  {"leader": "a", "follower": "c", "d": [2.0, -2.0], "share": HALF},
                  {"leader": "b", "follower": "c", "d": [2.0, 2.0], "share": HALF},
                  {"leader": "c", "follower": "d", "d": [3.0, 0.0]}],
    }
    if law == "basic":
        data["edges"] = [{"leader": "r", "follower": name, "d": d} for name, d in
                         (("a", [2.0, -2.0]), ("b", [2.0, 2.0]), ("c", [4.0, 0.0]), ("d", [7.0, 0.0]))]
    return data


LINE = {"kind": "line", "start": [0.0, 0.0], "heading": 0.0, "speed": 1.5}
CIRCLE = {"kind": "circle", "center": [0.0, 30.0], "radius": 30.0, "rate": 0.05, "phase": -1.5707963267948966}


def test_on_a_straight_line_the_papers_law_stalls_and_kanayamas_converges() -> None:
    _, paper, _ = run(_dag(LINE, "paper"))
    _, kanayama, _ = run(_dag(LINE, "kanayama"))
    assert paper[-1].max() > 0.2  # omega_r = 0: no PE, the cross-track error stays
    assert kanayama[-1].max() < 0.01  # every vehicle within 1 cm of its place


@pytest.mark.parametrize("law", ["basic", "consensus"])
def test_on_a_slow_circle_kanayama_converges_below_a_centimetre(law: str) -> None:
    _, err, _ = run(_dag(CIRCLE, "kanayama", law=law, duration=80.0))
    assert err[-1].max() < 0.01


@pytest.mark.parametrize("reference", [LINE, CIRCLE], ids=["line", "circle"])
@pytest.mark.parametrize("law", ["basic", "consensus"])
def test_the_simulator_matches_an_independent_continuous_integration(reference: dict[str, Any], law: str) -> None:
    data = _dag(reference, "kanayama", law=law, duration=30.0)
    data["run"]["dt"] = 0.002
    t, _, snaps = run(data)
    ours = np.array([s.pose for s in snaps])
    theirs = continuous(data, t)
    assert np.hypot(*(ours[:, :, :2] - theirs[:, :, :2]).transpose(2, 0, 1)).max() < 0.01


def test_the_law_is_kanayamas() -> None:
    error = np.array([[0.3, -0.2, 0.4]])
    params = LawParams("basic", 0.5, 1.5, Coupling.DIFFUSIVE, Estimator.FEEDFORWARD, 1.0, KANAYAMA, 0.7)
    v, w = KANAYAMA.command(error, 2.0, 0.1, params)[0]
    assert v == pytest.approx(2.0 * np.cos(0.4) + 1.5 * 0.3)
    assert w == pytest.approx(0.1 + 2.0 * (0.7 * -0.2 + 0.5 * np.sin(0.4)))


def _printed(c1: float) -> dict[str, Any]:
    """The DAG with the printed coupling on a line at 1.5 m/s: vehicle c has in-degree 2, so c1 v_min = 1.5 c1 vs 2."""
    data = _dag(LINE, "kanayama", duration=80.0, c1=c1, c2=3.0)
    data["controller"]["coupling"] = "paper"
    return data


@pytest.mark.parametrize("c1, certified", [(1.2, False), (1.5, True)])  # c1 v_min = 1.8 < 2, 2.25 > 2
def test_the_printed_coupling_boundary_agrees_with_simulation(c1: float, certified: bool) -> None:
    data = _printed(c1)
    verdict = {v.name: v for v in check_config(parse_config(data)).certificate.vehicles}
    assert verdict["c"].certified is certified and verdict["a"].certified
    assert verdict["d"].certified is certified  # downstream of c
    t, err, _ = run(data)
    if certified:
        assert err[-1].max() < 0.01
    else:
        # c's linearised heading gain c1 v_r - d_i is negative: it keeps oscillating (0.1-0.5 m), it never settles
        assert err[t >= 40.0, 2].max() > 0.1


def test_certificate_names_the_condition_on_the_reference_speed() -> None:
    config = parse_config(_dag(LINE, "kanayama"))
    cert = certify(config.graph, replace(config.law, c1=1.0, c2=1.0, coupling=Coupling.DIFFUSIVE, c3=1.0), v_min=0.0)
    assert not cert.certified and "v_min = 0" in cert.vehicles[0].reason
    cert = check_config(config).certificate
    assert cert.certified and cert.tracking == "kanayama" and cert.v_min == pytest.approx(1.5)
    assert "diffusive" in cert.vehicles[2].reason
    with pytest.raises(ValueError, match="v_min"):
        certify(config.graph, replace(config.law, law="basic"))
