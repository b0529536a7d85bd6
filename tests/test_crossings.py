"""The collision filter lets feasible formations form: a family of crossing cases, with random seeds.

In every case each pair stays at least 0.95 R apart, every vehicle ends within 0.15 m of its place and no turn
rate exceeds ``omega_max``; without the filter the same fleets pass within centimetres of each other. Where a case
cannot converge, the run says so with an event.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from crossings import KINDS, LIMITS, MIN_DISTANCE, crossing
from simhelp import run

SEEDS = (0, 1, 2)


def _closest(snaps: list) -> float:
    pose = np.array([s.pose[:, :2] for s in snaps])
    return min(float(np.hypot(*(pose[:, a] - pose[:, b]).T).min()) for a, b in itertools.combinations(range(pose.shape[1]), 2))


@pytest.mark.parametrize("tracking", ["kanayama", "paper"])
@pytest.mark.parametrize("kind", KINDS)
def test_every_feasible_crossing_keeps_its_distance_converges_and_respects_the_turn_limit(kind: str, tracking: str) -> None:
    for seed in SEEDS:
        data = crossing(kind, seed, tracking)
        _, err, snaps = run(data)
        command = np.array([s.command for s in snaps])
        assert _closest(snaps) >= 0.95 * MIN_DISTANCE, (kind, seed)
        assert err[-1].max() < 0.15, (kind, seed, err[-1])
        assert np.abs(command[:, :, 1]).max() <= LIMITS["omega_max"], (kind, seed)
        assert np.abs(command[:, :, 0]).max() <= LIMITS["v_max"], (kind, seed)


@pytest.mark.parametrize("kind", KINDS)
def test_without_the_filter_the_same_fleets_collide(kind: str) -> None:
    data = crossing(kind, 0)
    del data["safety"]
    _, _err, snaps = run(data)
    assert _closest(snaps) < 0.5  # the family is a test of the filter: their paths really cross


def test_a_follower_passing_its_leader_leaves_the_leaders_command_alone() -> None:
    # the leader does not give way to its own follower: its commands are those of the same fleet without the follower
    data = crossing("pass", 0, "paper")
    _, _err, with_follower = run(data)
    alone = crossing("pass", 0, "paper")
    alone["vehicles"] = alone["vehicles"][:1]
    alone["edges"] = alone["edges"][:1]
    _, _err, without = run(alone)
    leader_with = np.array([s.command[0] for s in with_follower])
    leader_alone = np.array([s.command[0] for s in without])
    assert np.array_equal(leader_with, leader_alone)


def test_an_infeasible_formation_says_it_is_stalled_instead_of_looping_silently() -> None:
    data = crossing("pass", 0)
    data["edges"][1]["d"] = [0.5, 0.0]  # v2's place 0.5 m behind v1: closer than R + 2 l = 1.5 m
    _, err, snaps = run(data)
    events = [(e.vehicle, e.what) for s in snaps for e in s.events]
    assert ("v2", "safety_stalled") in events
    assert err[-1, 1] > 0.5 and _closest(snaps) >= 0.95 * MIN_DISTANCE
    feasible = [(e.vehicle, e.what) for s in run(crossing("pass", 0))[2] for e in s.events]
    assert not any(what == "safety_stalled" for _, what in feasible)
