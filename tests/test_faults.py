"""Fault injection: deterministic, at the rates asked for; flags parsed with clear errors."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import CONFIGS
from typer.testing import CliRunner

from bus.codec import encode_fields
from bus.faults import LinkFaults as MatchedLinkFaults
from fleet.cli import app
from fleet.config import FaultConfig
from fleet.config.faults import parse_fault_flags


def _payload(seq: int, t: float) -> bytes:
    return encode_fields("pose", 2, 1, seq, 0, t, [0.0] * 10)


def LinkFaults(faults: list[FaultConfig], leader: str, follower: str, topic: str) -> MatchedLinkFaults:
    """The link's faults as a vehicle process builds them: those of the run that match it."""
    return MatchedLinkFaults([f.params for f in faults if f.matches(leader, follower)], leader, follower, topic)


def test_fates_are_deterministic_and_at_the_asked_rates() -> None:
    faults = [FaultConfig(link="v2->v1", delay_ms=200, jitter_ms=20, drop=0.3, seed=7)]
    link = LinkFaults(faults, "v2", "v1", "pose")
    fates = [link.fate(_payload(seq, 0.05 * seq)) for seq in range(10_000)]
    again = [LinkFaults(faults, "v2", "v1", "pose").fate(_payload(seq, 0.05 * seq)) for seq in range(10_000)]
    assert fates == again
    dropped = np.mean([f.dropped for f in fates])
    assert dropped == pytest.approx(0.3, abs=0.015)
    delays = np.array([f.delay for f in fates if not f.dropped])
    assert delays.min() >= 0.18 and delays.max() <= 0.22
    assert np.median(delays) == pytest.approx(0.2, abs=0.002)
    other_seed = [LinkFaults([faults[0].model_copy(update={"seed": 8})], "v2", "v1", "pose").fate(_payload(s, 0.0)) for s in range(200)]
    assert other_seed != fates[:200]


def test_blackout_drops_by_send_time_and_wildcards_match() -> None:
    faults = [FaultConfig(link="*->v1", blackout=[(10.0, 15.0)])]
    assert LinkFaults(faults, "v2", "v1", "pose").fate(_payload(1, 12.0)).reason == "blackout"
    assert not LinkFaults(faults, "v2", "v1", "pose").fate(_payload(1, 15.0)).dropped
    assert not LinkFaults(faults, "v2", "v3", "pose")  # not v1's link: no faults at all
    assert LinkFaults([FaultConfig(link="v2->*", drop=1.0)], "v2", "v9", "refvel").fate(_payload(3, 1.0)).dropped


def test_garbage_passes_to_the_link_layer_untouched() -> None:
    link = LinkFaults([FaultConfig(link="v2->v1", drop=1.0)], "v2", "v1", "pose")
    assert not link.fate(b"not json at all").dropped


def test_flags_become_one_fault_per_link() -> None:
    faults = parse_fault_flags(["v2->v1=200ms", "r->v2=0.1s"], ["v2->v1=20ms"], ["v2->v1=30%"], ["v2->v1=10:15", "v2->v1=20:21"])
    by_link = {f.link: f for f in faults}
    assert by_link["v2->v1"].delay_ms == 200 and by_link["v2->v1"].jitter_ms == 20
    assert by_link["v2->v1"].drop == pytest.approx(0.3)
    assert by_link["v2->v1"].blackout == [(10.0, 15.0), (20.0, 21.0)]
    assert by_link["r->v2"].delay_ms == pytest.approx(100.0)


@pytest.mark.parametrize(
    "args, message",
    [
        (["--delay", "v1->v3"], "--delay 'v1->v3': expected LEADER->FOLLOWER=VALUE"),
        (["--delay", "v1->v3=soon"], "expected a duration such as 200ms"),
        (["--drop", "v1->v3=lots"], "expected a probability"),
        (["--drop", "v1->v3=1.5"], "a probability is from 0 to 1"),
        (["--blackout", "v1->v3=10"], "expected START:END"),
        (["--blackout", "v1->v3=15:10"], "end 10.0 must be after start 15.0"),
        (["--delay", "v9->v3=10ms"], "faults[0].link: unknown leader 'v9'"),
        (["--delay", "v2->v1=10ms"], "'v2->v1' matches no edge of the graph"),
    ],
)
def test_bad_fault_flags_exit_2_naming_the_flag(args: list[str], message: str) -> None:
    result = CliRunner().invoke(app, ["up", str(CONFIGS / "triangle.toml"), *args])
    assert result.exit_code == 2, result.output
    assert message in " ".join(result.output.split())
