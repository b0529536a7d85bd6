"""fleet sim's log written by a second process: the same file, failures raised, no child left behind."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from conftest import config_dict, diverging_config_dict
from mcap.reader import make_reader

from fleet.config import parse_config
from fleet.log.format import LogLocked, open_exclusive
from fleet.sim.simulator import Simulation, SimulationDiverged
from fleet.sim.to_log import WRITER_PROCESS_ABOVE, logged_messages, simulate_to_log
from fleet.sim.writer_process import LogWriterDied, LogWriterProcess

ROOT = Path(__file__).resolve().parent.parent


def _config(name: str, **run: float):
    data = config_dict(name)
    data["run"].update(run)
    return parse_config(data)


def _children(pid: int) -> list[int]:
    try:
        text = Path(f"/proc/{pid}/task/{pid}/children").read_text()
    except FileNotFoundError:
        return []
    return [int(word) for word in text.split()]


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    # a zombie of ours has ended too
    return Path(f"/proc/{pid}/stat").read_text().split(") ")[1].startswith("Z")


def test_the_writer_process_writes_the_inline_file_byte_for_byte(tmp_path: Path) -> None:
    before = set(_children(os.getpid()))
    config = _config("triangle", duration=6.0, log_rate=20.0)
    inline, beside = tmp_path / "inline.mcap", tmp_path / "beside.mcap"
    kept_inline = simulate_to_log(config, inline, writer_process=False)
    kept_beside = simulate_to_log(config, beside, writer_process=True)
    assert inline.stat().st_size > 10_000
    assert inline.read_bytes() == beside.read_bytes()
    for name, series in kept_inline.run.series.items():
        np.testing.assert_array_equal(series.pose, kept_beside.run.series[name].pose)
    assert kept_inline.run.events == kept_beside.run.events
    assert set(_children(os.getpid())) <= before


def test_a_run_with_link_events_is_the_same_file_too(tmp_path: Path) -> None:
    data = config_dict("triangle")
    data["run"]["duration"] = 8.0
    data["faults"] = [{"link": "v1->v3", "blackout": [[2.0, 5.0]]}]
    data["links"] = {"link_timeout": 1.0, "max_age": 0.5, "hold_s": 1.0}
    config = parse_config(data)
    inline, beside = tmp_path / "inline.mcap", tmp_path / "beside.mcap"
    kept = simulate_to_log(config, inline, writer_process=False)
    simulate_to_log(config, beside, writer_process=True)
    assert {event.what for event in kept.run.events} >= {"link_lost", "link_restored", "mode_stop"}
    assert inline.read_bytes() == beside.read_bytes()


def test_a_diverged_run_is_closed_with_what_it_had_as_inline(tmp_path: Path) -> None:
    before = set(_children(os.getpid()))
    config = parse_config(diverging_config_dict())
    inline, beside = tmp_path / "inline.mcap", tmp_path / "beside.mcap"
    with np.errstate(all="ignore"):
        for path, process in ((inline, False), (beside, True)):
            with pytest.raises(SimulationDiverged):
                simulate_to_log(config, path, writer_process=process)
    assert inline.read_bytes() == beside.read_bytes()
    with open(beside, "rb") as stream:
        reader = make_reader(stream)
        assert reader.get_summary() is not None  # finished: summary and footer written
        assert sum(1 for _ in reader.iter_messages()) > 100
    assert set(_children(os.getpid())) <= before


def test_a_file_another_run_writes_is_refused_before_any_work(tmp_path: Path) -> None:
    before = set(_children(os.getpid()))
    path = tmp_path / "busy.mcap"
    with open_exclusive(path), pytest.raises(LogLocked, match="busy.mcap is being written by another run"):
        simulate_to_log(_config("triangle", duration=2.0), path, writer_process=True)
    assert set(_children(os.getpid())) <= before


def test_the_childs_own_failure_is_raised_in_the_parent(tmp_path: Path) -> None:
    before = set(_children(os.getpid()))
    missing = tmp_path / "no" / "such" / "dir" / "x.mcap"  # the parent's lock probe lets it through; the child cannot open it
    with pytest.raises(FileNotFoundError):
        simulate_to_log(_config("triangle", duration=2.0), missing, writer_process=True)
    assert set(_children(os.getpid())) <= before


def test_a_killed_child_is_reported_not_waited_for(tmp_path: Path) -> None:
    config = _config("triangle", duration=20.0, log_rate=50.0)
    writer = LogWriterProcess(config, tmp_path / "x.mcap")
    sim = Simulation(config)
    child = writer._process.pid
    killed = False

    def sink(snap) -> None:
        nonlocal killed
        writer(snap)
        if snap.t >= 1.0 and not killed:
            os.kill(child, signal.SIGKILL)
            killed = True

    with pytest.raises(LogWriterDied, match=r"exit code -9"):
        try:
            sim.run(sink)
            writer.finish()
        finally:
            writer.close()
    assert _gone(child)


KILLED_PARENT = """
import sys
from fleet.config import parse_config
from fleet.deploy.generate import tree_config_data
from fleet.sim.writer_process import LogWriterProcess
from fleet.sim.simulator import Simulation
config = parse_config(tree_config_data(200, duration=1000.0, dt=0.01, log_rate=20.0))
writer = LogWriterProcess(config, sys.argv[1])
said = False
def sink(snap):
    global said
    writer(snap)
    if writer.started and snap.t >= 5.0 and not said:
        print("running", flush=True)
        said = True
Simulation(config).run(sink)
"""


@pytest.mark.slow
def test_a_killed_parent_leaves_a_finished_file_and_no_child(tmp_path: Path) -> None:
    path = tmp_path / "cut.mcap"
    parent = subprocess.Popen([sys.executable, "-c", KILLED_PARENT, str(path)], stdout=subprocess.PIPE, cwd=ROOT)
    try:
        assert parent.stdout is not None
        assert parent.stdout.readline() == b"running\n"  # 5 s simulated and sent to its child
        children = _children(parent.pid)
        assert len(children) == 1
        parent.kill()
        parent.wait(30)
        deadline = time.monotonic() + 60.0
        while not _gone(children[0]) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert _gone(children[0]), "the writer outlived its parent"
    finally:
        parent.kill()
        parent.wait()
    with open(path, "rb") as stream:
        reader = make_reader(stream)
        assert reader.get_summary() is not None  # the child closed it: summary and footer
        topics = [channel.topic for _schema, channel, _message in reader.iter_messages()]
    assert len(topics) >= 101 * (3 * 200 + 2)  # at least what was sent: the first 5 s at 20 Hz


FRESH_CONFIG = """
import sys
from fleet.config import parse_config
from fleet.deploy.generate import tree_config_data
from fleet.sim.to_log import simulate_to_log
kept = simulate_to_log(parse_config(tree_config_data(1000, duration=0.05, log_rate=20.0)), sys.argv[1], writer_process=True)
print(len(kept.run.series))
"""


def test_a_config_fresh_from_parsing_is_sent_whole_while_the_simulation_is_built(tmp_path: Path) -> None:
    """Building the simulation fills the config's cached properties: the config was pickled beside it, in
    a thread, which then failed (a dict changed size) and left the child waiting for ever (2 of 2 runs)."""
    path = tmp_path / "fresh.mcap"
    done = subprocess.run([sys.executable, "-c", FRESH_CONFIG, str(path)], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "dictionary changed size" not in done.stderr
    assert done.stdout.split() == ["1001"]  # the vehicles and the reference
    with open(path, "rb") as stream:
        reader = make_reader(stream)
        assert reader.get_summary() is not None
        kinds = Counter(channel.topic.rsplit("/", 1)[-1] for _schema, channel, _message in reader.iter_messages())
    assert kinds["cmd"] == 2 * 1000 and kinds["pose"] == 2 * 1001  # t = 0 and 0.05 at 20 Hz, every vehicle (and the reference's pose)


def test_long_runs_take_the_writer_process_by_default() -> None:
    assert logged_messages(_config("triangle", duration=2.0)) < WRITER_PROCESS_ABOVE
    big = _config("triangle", duration=1000.0, log_rate=10.0)
    assert logged_messages(big) == 10_001 * (3 * 3 + 2)
    assert logged_messages(big) > WRITER_PROCESS_ABOVE


@pytest.mark.slow
@pytest.mark.parametrize("when", ["child started", "chunks written"])
def test_ctrl_c_in_fleet_sim_finishes_the_log_and_leaves_no_child(tmp_path: Path, when: str) -> None:
    from fleet.deploy.generate import dump_toml, tree_config_data

    config_path, path = tmp_path / "tree.toml", tmp_path / "run.mcap"
    config_path.write_text(dump_toml(tree_config_data(300, duration=1000.0, dt=0.01, log_rate=10.0)))
    # its own session, SIGINT at its default (as a terminal's Ctrl-C reaches the whole foreground group)
    sim = subprocess.Popen([sys.executable, "-m", "fleet", "sim", str(config_path), "--out", str(path), "-q"], cwd=ROOT,
                           start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                           preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        deadline = time.monotonic() + 120.0
        def due() -> bool:
            return bool(_children(sim.pid)) and (when == "child started" or (path.exists() and path.stat().st_size > 1_000_000))

        while not due() and time.monotonic() < deadline:
            assert sim.poll() is None, sim.stderr.read() if sim.stderr else ""
            time.sleep(0.01)
        children = _children(sim.pid)
        assert len(children) == 1
        os.killpg(sim.pid, signal.SIGINT)
        assert sim.wait(60) == 130, sim.stderr.read() if sim.stderr else ""
        deadline = time.monotonic() + 30.0  # the parent waits for it, or (interrupted while starting it) it ends on EOF
        while not _gone(children[0]) and time.monotonic() < deadline:
            time.sleep(0.01)
        assert _gone(children[0])
        assert b"Traceback" not in (sim.stderr.read() if sim.stderr else b"")  # neither process's
    finally:
        if sim.poll() is None:
            os.killpg(sim.pid, signal.SIGKILL)
            sim.wait()
    if when == "child started" and not path.exists():
        return  # interrupted before the child opened it: nothing was written, nothing is left
    with open(path, "rb") as stream:
        reader = make_reader(stream)
        assert reader.get_summary() is not None  # finished, not cut
        poses = Counter(channel.topic for _schema, channel, _message in reader.iter_messages() if channel.topic.endswith("/pose"))
    # whole instants only (none, if interrupted before the first was sent): every vertex's pose as often
    assert len(poses) in ((0, 301) if when == "child started" else (301,)) and len(set(poses.values())) <= 1
