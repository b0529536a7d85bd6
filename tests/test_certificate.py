"""The corrected certificate, and simulation agreeing with it on both sides of its boundary."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np
import pytest
from conftest import config_dict
from simhelp import run

from fleet.config import parse_config
from fleet.core.certificate import persistence_of_excitation
from fleet.core.control import Coupling
from fleet.core.estimators import Estimator
from fleet.core.laws import PAPER, LawParams, certify


def _certificate(data: dict[str, Any]):
    config = parse_config(data)
    return certify(config.graph, config.law)


def test_example2_as_printed_is_not_certified_and_says_why() -> None:
    cert = _certificate(config_dict("paper_example2"))
    assert not cert.certified
    assert cert.mu2 == pytest.approx(-2.0)
    assert cert.printed_bound_holds and not cert.corrected_bound_holds
    v2 = cert.vehicles[1]
    assert v2.name == "v2" and v2.in_degree == 2.0
    assert (v2.effective_c1, v2.effective_c2) == pytest.approx((0.3 - 2.0, 0.5 - 2.0))
    assert "min(c1, c2) = 0.3 > d_i = 2" in v2.reason and "violated" in v2.reason


def test_diffusive_coupling_certified_for_any_positive_gains() -> None:
    data = config_dict("paper_example2_fixed")
    for c in (0.01, 0.3, 5.0):
        data["controller"]["c1"] = data["controller"]["c2"] = c
        cert = _certificate(data)
        assert cert.certified
        assert [v.effective_c2 for v in cert.vehicles] == pytest.approx([c + 1, c + 2, c + 1])


def test_a_vehicle_downstream_of_a_failing_one_is_not_certified() -> None:
    data = config_dict("paper_example2")
    data["controller"].update(c1=1.5, c2=1.5)  # > d = 1 for v1, v3; < d = 2 for v2
    cert = _certificate(data)
    verdict = {v.name: v for v in cert.vehicles}
    assert verdict["v3"].certified
    assert not verdict["v2"].certified
    assert not verdict["v1"].certified and "v2" in verdict["v1"].reason


@pytest.mark.parametrize("gain, certified", [(1.8, False), (2.2, True)])
def test_example2_boundary_at_two_agrees_with_simulation(gain: float, certified: bool) -> None:
    data = config_dict("paper_example2")
    data["controller"].update(c1=gain, c2=gain)
    assert _certificate(data).certified is certified
    t, err, _ = run(data)
    if certified:
        assert err[-1].max() < 1.0  # bounded: first-order estimation lags the sine a little
    else:
        assert err[-1].max() > 1e3


def _chain(gain: float, weight: float) -> dict[str, Any]:
    """r -> a -> b -> c on a circle, every weight `weight`, printed coupling."""
    return {
        "run": {"name": "chain", "duration": 100.0, "dt": 0.01, "log_rate": 2.0},
        "reference": {"kind": "circle", "center": [0, 0], "radius": 10.0, "rate": 0.2},
        "controller": {"law": "consensus", "c1": gain, "c2": gain, "coupling": "paper", "estimator": "feedforward"},
        "vehicles": [{"name": n, "pose": [10.0 + k, -2.0 - 2 * k, 1.7]} for k, n in enumerate("abc")],
        "edges": [
            {"leader": "r", "follower": "a", "d": [0, 1], "weight": weight},
            {"leader": "a", "follower": "b", "d": [0, 1], "weight": weight},
            {"leader": "b", "follower": "c", "d": [0, 1], "weight": weight},
        ],
    }


@pytest.mark.parametrize("gain, certified", [(1.3, False), (1.9, True)])
def test_weighted_chain_boundary_at_in_degree(gain: float, certified: bool) -> None:
    # d_i = 1.5 for every vehicle: effective gains -0.2 and +0.4
    data = _chain(gain, weight=1.5)
    assert _certificate(data).certified is certified
    _, err, _ = run(data)
    if certified:
        assert err[-1].max() < 1e-2
    else:
        assert err[-1].max() > 1e2


def test_per_vehicle_verdicts_agree_with_simulation_on_a_two_leader_graph() -> None:
    # d_a = 0.5, d_b = 0.5 + 0.75 = 1.25; gains 1: a certified, b not
    data = {
        "run": {"name": "two-leaders", "duration": 60.0, "dt": 0.01, "log_rate": 2.0},
        "reference": {"kind": "circle", "center": [0, 0], "radius": 10.0, "rate": 0.2},
        "controller": {"law": "consensus", "c1": 1.0, "c2": 1.0, "coupling": "paper", "estimator": "feedforward"},
        "vehicles": [{"name": "a", "pose": [11.0, -1.0, 1.5]}, {"name": "b", "pose": [12.0, 1.0, 1.6]}],
        "edges": [
            {"leader": "r", "follower": "a", "d": [0, 1], "weight": 0.5},
            {"leader": "r", "follower": "b", "d": [-1, 0], "weight": 0.5, "share": {"x": 1, "y": 0, "theta": 0.5}},
            {"leader": "a", "follower": "b", "d": [-1, -1], "weight": 0.75, "share": {"x": 0, "y": 1, "theta": 0.5}},
        ],
    }
    verdict = {v.name: v.certified for v in _certificate(data).vehicles}
    assert verdict == {"a": True, "b": False}
    _, err, _ = run(data)
    assert err[-1, 0] < 1e-2
    assert err[-1, 1] > 1e2


def test_persistence_of_excitation_measures_the_window_integral() -> None:
    dt = 0.01
    t = np.arange(0, 60, dt)
    circle = persistence_of_excitation(np.full_like(t, 0.2), dt, window=10.0, threshold=1e-3)
    assert circle.holds and circle.min_integral == pytest.approx(0.04 * 10.0)
    line = persistence_of_excitation(np.zeros_like(t), dt, window=10.0, threshold=1e-3)
    assert not line.holds and line.min_integral == 0.0
    burst = np.where(t < 20, 0.5, 0.0)  # turns, then goes straight: fails later
    assert not persistence_of_excitation(burst, dt, window=10.0, threshold=1e-3).holds


def test_certify_rejects_bad_arguments() -> None:
    graph = parse_config(config_dict("triangle")).graph
    params = LawParams("consensus", 1.0, 1.0, Coupling.PAPER, Estimator.FEEDFORWARD, 1.0, PAPER)
    with pytest.raises(ValueError, match="gains must be > 0"):
        certify(graph, replace(params, c1=0.0))
    with pytest.raises(ValueError, match="unknown law 'magic'"):
        certify(graph, replace(params, law="magic"))
