"""`fleet sim` under [[faults]] and [links]: the runtime's semantics, in simulated time."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import config_dict
from simhelp import run
from typer.testing import CliRunner

from bus import keys
from bus.codec import encode_fields
from bus.faults import LinkFaults
from bus.messages import Event
from fleet.cli import app
from fleet.config import FaultConfig, parse_config
from fleet.core.links import FaultParams, fates, stream_key
from fleet.log.reader import LogReader
from fleet.sim.simulator import Simulation


def _triangle(duration: float = 30.0, faults: list[dict[str, Any]] | None = None, links: dict[str, Any] | None = None) -> dict[str, Any]:
    data = config_dict("triangle")
    data["run"]["duration"] = duration
    if faults:
        data["faults"] = faults
    if links:
        data["links"] = links
    return data


def _on_v3(**fault: Any) -> list[dict[str, Any]]:
    return [{"link": "v1->v3", **fault}, {"link": "v2->v3", **fault}]


def _steady(data: dict[str, Any]) -> np.ndarray:
    """Max formation error per vehicle over the last 10 % of the run."""
    _t, err, _snaps = run(data)
    return err[int(len(err) * 0.9):].max(axis=0)


def test_faults_that_never_fire_change_nothing() -> None:
    # the level-by-level path with the link model and the one-call path without it agree
    _t, clean, _ = run(_triangle(10.0))
    _t, idle, _ = run(_triangle(10.0, [{"link": "*->*", "delay_ms": 0.0, "drop": 0.0}]))
    assert np.abs(clean - idle).max() < 1e-12


def test_a_delay_puts_the_follower_behind_and_compensation_brings_it_back() -> None:
    clean = _steady(_triangle())
    delayed = _steady(_triangle(faults=_on_v3(delay_ms=200.0)))
    compensated = _steady(_triangle(faults=_on_v3(delay_ms=200.0), links={"delay_compensation": True}))
    assert clean[2] < 0.02
    # about v_r * tau behind: 2.4 m/s * 0.2 s = 0.48 m (the process-based study measures 0.475 m)
    assert delayed[2] == pytest.approx(0.48, rel=0.1)
    assert delayed[:2] == pytest.approx(clean[:2], abs=1e-9)  # only v3's links are faulted
    assert compensated[2] < 1.3 * clean[2]


def test_drops_hold_older_samples_and_compensation_removes_their_age() -> None:
    clean = _steady(_triangle())
    dropped = _steady(_triangle(faults=_on_v3(drop=0.3, seed=3)))
    compensated = _steady(_triangle(faults=_on_v3(drop=0.3, seed=3), links={"delay_compensation": True}))
    assert dropped[2] > 3 * clean[2]
    assert compensated[2] < 1.3 * clean[2]


def test_same_seed_same_run_other_seed_other_run() -> None:
    data = _triangle(10.0, _on_v3(delay_ms=100.0, jitter_ms=40.0, drop=0.2, seed=5))
    _t, first, _ = run(data)
    _t, again, _ = run(data)
    assert np.array_equal(first, again)
    _t, other, _ = run(_triangle(10.0, _on_v3(delay_ms=100.0, jitter_ms=40.0, drop=0.2, seed=6)))
    assert not np.array_equal(first, other)


def test_a_blackout_loses_the_link_fails_safe_and_recovers() -> None:
    data = _triangle(40.0, [{"link": "v1->v3", "blackout": [[10.0, 15.0]]}],
                     {"link_timeout": 1.0, "max_age": 0.5, "hold_s": 1.5, "on_leader_lost": "predict"})
    t, err, snaps = run(data)
    events = [e for s in snaps for e in s.events]
    assert [(e.what, e.leader, e.vehicle) for e in events] == [("link_lost", "v1", "v3"), ("link_restored", "v1", "v3")]
    assert events[0].t == pytest.approx(11.05, abs=0.06)  # last sample heard at 9.95 s, lost 1 s later
    assert events[1].t == pytest.approx(15.0, abs=0.06)
    modes = {round(s.t, 2): int(s.mode[2]) for s in snaps}
    assert modes[10.3] == 1 and modes[10.8] == 2 and modes[12.0] == 3  # track, predict (age > 0.5), stop (> 1.5)
    assert modes[16.0] == 1
    worst = err[(t > 10.0) & (t < 20.0), 2].max()
    assert worst > 1.0  # it stood still for a while
    assert err[t > 35.0, 2].max() < 0.1 and err[-1, 2] < 0.05  # and is back in formation, still closing


def test_the_sim_and_the_runtime_draw_the_same_fates() -> None:
    config = parse_config(_triangle(faults=_on_v3(delay_ms=200.0, jitter_ms=30.0, drop=0.25, seed=11)))
    runtime = LinkFaults(config.link_faults("v1", "v3"), "v1", "v3", "pose")
    params = (FaultParams(200.0, 30.0, 0.25, (), 11),)
    dropped, delay = fates(params, (stream_key(11, "v1->v3", "pose"),), np.arange(500), 1.0)
    for seq in range(500):
        fate = runtime.fate(encode_fields("pose", 1, 1, seq, 0, 1.0, [0.0] * 10))
        assert fate.dropped == dropped[seq] and fate.delay == pytest.approx(delay[seq], abs=1e-12)


def test_a_stopped_follower_restarts_its_estimate_from_its_leaders() -> None:
    data = _triangle(30.0, [{"link": "*->v3", "blackout": [[10.0, 14.0]]}],
                     {"link_timeout": 1.0, "max_age": 0.5, "hold_s": 1.0, "on_leader_lost": "stop"})
    snaps: list = []
    Simulation(parse_config(data)).run(snaps.append)
    at = {round(s.t, 2): s for s in snaps}
    assert int(at[13.0].mode[2]) == 3 and np.array_equal(at[13.0].command[2], [0.0, 0.0])
    # back at 14 s: the estimate starts from the leaders' (v_r = 2.4 m/s), not from where it froze
    assert at[14.1].refvel_hat[2, 0] == pytest.approx(at[14.1].refvel_hat[0, 0], abs=0.05)


def test_sim_log_has_the_link_events_and_report_and_plot_read_them(tmp_path: Path) -> None:
    config = tmp_path / "faulted.toml"
    from fleet.deploy.generate import dump_toml

    config.write_text(dump_toml(_triangle(30.0, [{"link": "v1->v3", "blackout": [[10.0, 15.0]]}], {"link_timeout": 1.0})))
    out = tmp_path / "run.mcap"
    result = CliRunner().invoke(app, ["sim", str(config), "--out", str(out), "-q"])
    assert result.exit_code == 0, result.output
    events = [r.message for r in LogReader(out).records() if isinstance(r.message, Event)]
    assert [(e.what, e.leader) for e in events if e.what.startswith("link")] == [("link_lost", "v1"), ("link_restored", "v1")]
    assert {e.what for e in events} >= {"mode_predict", "mode_stop", "mode_track"}
    assert all(r.topic == keys.event("triangle", "v3") for r in LogReader(out).records() if isinstance(r.message, Event))
    assert "blackout v1->v3 10-15 s" in " ".join(result.output.split())


@pytest.mark.parametrize("fault", [FaultConfig(link="v1->v3", delay_ms=500.0, jitter_ms=200.0)])
def test_long_jittered_delays_never_deliver_an_overwritten_sample(fault: FaultConfig) -> None:
    # delays up to 0.7 s: every sample v3 uses is one v1 really sent, with its true age
    data = _triangle(8.0, [fault.model_dump(mode="json")])
    config = parse_config(data)
    sim = Simulation(config)
    ages: list[float] = []
    while sim.k < sim.steps:
        sim.step()
        links = sim._links
        if links is not None and links.latest[0, 2] >= 0:  # edge 2: v1 -> v3
            ages.append(sim.k // sim.control_every * links.period - links.latest[0, 2] * links.period)
    assert min(ages) >= 0.25 and max(ages) <= 0.75
