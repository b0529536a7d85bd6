"""The common case on floats (fleet.core.one_follower) makes the pipeline's decisions, to the bit."""

from __future__ import annotations

import copy
import dataclasses
import tomllib
import zlib
from pathlib import Path

import numpy as np
import pytest

from bus.messages import Header, Pose, RefVel, WorldPose
from fleet.config import parse_config
from fleet.core.laws import KANAYAMA
from fleet.core.one_follower import (
    PoseSample,
    RefvelSample,
    decide_one,
    follower_edges,
    handles,
)
from fleet.sim.controller import Decision, VehicleController

CONFIGS = sorted(path.stem for path in (Path(__file__).parent.parent / "configs").glob("*.toml"))


def _header(seq: int, t: float) -> Header:
    return Header(sysid=1, compid=1, seq=seq, stamp=0, t=t)


def _bits(decision: Decision | None) -> object:
    """Every field, each float as its exact hex form (so -0.0 and 0.0 differ, and NaN equals NaN)."""
    def canon(value: object) -> object:
        if isinstance(value, (tuple, list)):
            return tuple(canon(item) for item in value)
        return float(value).hex() if isinstance(value, float) else value
    return None if decision is None else canon(dataclasses.astuple(decision))


_MODE, _SATURATED = ([field.name for field in dataclasses.fields(Decision)].index(name) for name in ("mode", "saturated"))


def _feed(config, name: str, seed: int, ticks: int = 40) -> tuple[list[object], int]:
    """The same random messages to a controller on floats and to one through the pipeline: their decisions, and
    how many the floats decided themselves."""
    fast, slow = VehicleController(config, name), VehicleController(config, name, floats=False)
    rng = np.random.default_rng(seed)
    t, seq, decided_on_floats = 0.0, 0, 0
    seen: list[object] = []
    for k in range(ticks):
        t += 0.05
        for leader in fast.leaders:
            if rng.random() < 0.8 or leader not in fast.leader_pose:
                stamp = max(t - rng.choice([0.0, 0.01, 0.3, 1.5, 3.0], p=[0.5, 0.2, 0.1, 0.1, 0.1]), 0.0)
                pose = Pose(header=_header(seq, stamp), x=rng.normal() * 5, y=rng.normal() * 5, theta=rng.normal() * 3,
                            xe=rng.normal() * 0.1, ye=rng.normal() * 0.1, thetae=rng.normal() * 0.1, v=rng.normal(),
                            omega=rng.normal() * 0.2, v_rate=rng.normal() * 0.1, omega_rate=rng.normal() * 0.1)
                fast.on_leader_pose(leader, pose)
                slow.on_leader_pose(leader, pose)
            if rng.random() < 0.8 or leader not in fast.leader_refvel:
                stamp = max(t - rng.choice([0.0, 0.02, 1.5], p=[0.7, 0.2, 0.1]), 0.0)
                refvel = RefVel(header=_header(seq, stamp), v_hat=2 + rng.normal() * 0.1, omega_hat=0.2 + rng.normal() * 0.01,
                                v_hat_rate=rng.normal() * 0.01, omega_hat_rate=rng.normal() * 0.01)
                fast.on_leader_refvel(leader, refvel)
                slow.on_leader_refvel(leader, refvel)
            seq += 1
        # rows (dx, dy, theta, v, omega, sysid): the sysids of the fleet's vehicles, and one the config does not know
        ids = [*config.sysids.values(), 999]
        neighbours = [(*rng.normal(size=5).tolist(), float(rng.choice(ids))) for _ in range(int(rng.integers(0, 3)))
                      ] if config.safety is not None else []
        measurement = WorldPose(header=_header(k, t), x=rng.normal() * 5, y=rng.normal() * 5, theta=rng.normal() * 3, neighbours=neighbours)
        sent_fast: list[tuple[float, tuple[float, float]]] = []
        sent_slow: list[tuple[float, tuple[float, float]]] = []
        ready, before = fast.ready, fast.estimator_state()
        a = fast.on_world_pose(measurement, on_command=lambda t, command: sent_fast.append((t, command)))
        b = slow.on_world_pose(measurement, on_command=lambda t, command: sent_slow.append((t, command)))
        if ready and fast._one is not None and decide_one(t, (measurement.x, measurement.y, measurement.theta), before[0], before[1],
                                                          None if before[2] < 0 else before[2], (0.0, 0.0), fast._one, fast._poses,
                                                          fast._refvels, config.law, config.links.failsafe) is not None:
            decided_on_floats += 1
        assert _bits(a) == _bits(b), (name, k)
        assert [(t.hex(), tuple(c.hex() for c in command)) for t, command in sent_fast] == \
            [(t.hex(), tuple(c.hex() for c in command)) for t, command in sent_slow]
        assert fast.estimator_state() == slow.estimator_state()
        seen.append(_bits(a))
    return seen, decided_on_floats


@pytest.mark.parametrize("name", CONFIGS)
def test_floats_decide_as_the_pipeline_to_the_bit_in_every_mode_and_option(name: str) -> None:
    base = tomllib.loads((Path(__file__).parent.parent / "configs" / f"{name}.toml").read_text())
    on_floats = saturated = 0
    # without limits, and with limits the random commands often reach (the rate limits too)
    for limits in (None, {"v_max": 1.5, "omega_max": 0.5, "accel_max": 4.0, "alpha_max": 6.0}):
        for lost in ("predict", "stop"):
            for compensate in (False, True):
                for estimator in ("feedforward", "first-order"):
                    data = copy.deepcopy(base)
                    data.setdefault("links", {}).update(on_leader_lost=lost, delay_compensation=compensate)
                    data.setdefault("controller", {})["estimator"] = estimator
                    if limits is not None:
                        data["limits"] = limits
                    config = parse_config(data)
                    for vehicle in config.graph.vehicles:
                        seed = zlib.crc32(repr((name, lost, compensate, estimator, vehicle, limits)).encode())
                        decisions, floats = _feed(config, vehicle, seed)
                        on_floats += floats
                        modes = {decision[_MODE] for decision in decisions if decision is not None}
                        assert "track" in modes
                        saturated += sum(bool(decision[_SATURATED]) for decision in decisions if decision is not None)
    assert saturated > 50, saturated  # the limits were reached, on both paths alike
    uses_floats = handles(parse_config(base).law, parse_config(base).links.failsafe, parse_config(base).safety is not None)
    if uses_floats:
        assert on_floats > 100, on_floats  # the comparison covered the floats' own decisions
    else:
        assert on_floats == 0


def test_the_common_case_is_decided_on_floats_and_the_others_are_not() -> None:
    config = parse_config(tomllib.loads((Path(__file__).parent.parent / "configs" / "triangle.toml").read_text()))
    controller = VehicleController(config, "v3")
    edges = follower_edges(controller._edges)
    assert edges.weight == (0.5, 0.5) and edges.fraction == (0.5, 0.5)  # fractions: each weight over the in-degree 1.0
    poses = [PoseSample(1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)] * 2
    refvels = [RefvelSample(1.0, 2.0, 0.2, 0.0, 0.0)] * 2
    law, failsafe = config.law, config.links.failsafe

    def decide(t: float, last_t: float | None, leader_t: float = 1.0):
        leaders = [sample._replace(t=leader_t) for sample in poses]
        return decide_one(t, (0.0, 0.0, 0.0), (2.0, 0.2), (0.0, 0.0), last_t, (0.0, 0.0), edges, leaders, refvels, law, failsafe)

    assert decide(1.0, 0.95) is not None
    assert decide(1.0, None) is None  # no running estimate yet
    assert decide(1.0 + failsafe.max_age + 0.01, 0.95) is None  # a late leader: the failsafe's modes
    assert decide(1.0 + failsafe.max_age, 0.95) is not None  # exactly max_age old still tracks, as in the pipeline
    assert not handles(law, dataclasses.replace(failsafe, compensate=True), False)
    assert not handles(law, failsafe, True)
    assert handles(dataclasses.replace(law, tracking=KANAYAMA), failsafe, False)
    assert handles(dataclasses.replace(law, law="basic"), failsafe, False)
    assert not handles(dataclasses.replace(law, feedforward="setpoint"), failsafe, False)  # body-frame formations
    with pytest.raises(ValueError, match="one follower"):
        follower_edges(dataclasses.replace(controller._edges, reference_edge=np.array([-1, -1])))
