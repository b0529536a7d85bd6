"""fleet study on real Dask: a local cluster's rows are the serial runner's; workers lost mid-study, on one host and
across network-namespace hosts (a scheduler on one, a worker on each of two others), and the study completes."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import pytest
from hosts import make_hosts, unavailable

from fleet.deploy.generate import dump_toml
from fleet.study import open_study, study_tasks
from fleet.study.dask_runner import DaskRunner
from fleet.study.runners import SerialRunner

ROOT = Path(__file__).resolve().parents[1]


def study_file(folder: Path, delays: list[int], seeds: int, duration: float = 4.0) -> Path:
    data = tomllib.loads((ROOT / "configs" / "triangle.toml").read_text())
    data["run"]["duration"] = duration
    (folder / "triangle.toml").write_text(dump_toml(data))
    path = folder / "study.toml"
    path.write_text(f'[study]\nbase = "triangle.toml"\nseeds = {seeds}\n[study.fixed]\n"faults.0.link" = "*->v3"\n"faults.0.drop" = 0.2\n'
                    f'[study.grid]\n"faults.0.delay_ms" = {delays}\n')
    return path


def without_wall_time(rows: list[dict]) -> dict[str, dict]:
    return {row["config_hash"]: {k: v for k, v in row.items() if k != "wall_time"} for row in rows}


def test_a_local_cluster_of_two_workers_gives_the_serial_runners_rows(tmp_path: Path) -> None:
    study = open_study(study_file(tmp_path, [0, 100, 200], seeds=2))
    serial = list(SerialRunner().map_unordered(study_tasks(study, "sim")))
    runner = DaskRunner(workers=2)
    try:
        assert runner.workers == 2
        assert runner.dashboard is not None and runner.dashboard.startswith("http://127.0.0.1:")
        distributed = list(runner.map_unordered(study_tasks(study, "sim")))
    finally:
        runner.close()
    assert len(distributed) == 6 and without_wall_time(distributed) == without_wall_time(serial)


@pytest.mark.slow
def test_a_worker_killed_mid_study_has_its_runs_retried_on_the_other(tmp_path: Path) -> None:
    study = open_study(study_file(tmp_path, [0, 50, 100, 150, 200, 250], seeds=3))
    runner = DaskRunner(workers=2)
    try:
        pids = list(runner.client.run(os.getpid).values())
        assert len(pids) == 2
        rows = []
        for row in runner.map_unordered(study_tasks(study, "sim")):
            rows.append(row)
            if len(rows) == 2:  # each worker holds a window of runs now: kill one with them
                os.kill(pids[0], signal.SIGKILL)
    finally:
        runner.close()
    assert len(rows) == study.n_runs == 18
    assert {row["status"] for row in rows} == {"ok"}
    assert len({row["config_hash"] for row in rows}) == 18


CLIENT = """
import sys
from fleet import wiring
from fleet.study import open_study, run_study, study_schema
study = open_study(sys.argv[1])
results = wiring.results_writer(sys.argv[2], study_schema(study, study.validate()))
runner = wiring.study_runner(None, sys.argv[3])
runner.client.wait_for_workers(2, timeout=60)
print("workers", runner.workers, flush=True)
try:
    tally = run_study(study, runner, results, on_row=lambda t: print("row", t.done, flush=True))
finally:
    results.close()
    runner.close()
print("done", tally.done, tally.failed, flush=True)
"""


def wait_for_line(process: subprocess.Popen[bytes], prefix: str, timeout: float) -> str:
    deadline = time.monotonic() + timeout
    assert process.stdout is not None
    seen = []
    while time.monotonic() < deadline:
        line = process.stdout.readline().decode()
        if not line:
            break
        seen.append(line)
        if line.startswith(prefix):
            return line
    raise AssertionError(f"no line {prefix!r} within {timeout} s: {''.join(seen)[-3000:]}")


@pytest.mark.slow
@pytest.mark.skipif(bool(unavailable()), reason=unavailable() or "test hosts available")
def test_a_study_on_a_scheduler_and_two_workers_on_three_hosts_survives_a_killed_worker(tmp_path: Path) -> None:
    study_path = study_file(tmp_path, [0, 50, 100, 150, 200, 250], seeds=4, duration=6.0)
    out = tmp_path / "results.parquet"
    with make_hosts("a", "b", "c", subnet=233) as hosts:
        a, b, c = hosts["a"], hosts["b"], hosts["c"]
        address = f"tcp://{a.address}:8786"
        scheduler = a.start([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", a.address, "--port", "8786", "--no-dashboard"])
        workers = {}
        for host in (b, c):
            workers[host.name] = host.start([sys.executable, "-m", "distributed.cli.dask_worker", address, "--nthreads", "1", "--no-nanny",
                                             "--no-dashboard", "--host", host.address, "--name", host.name, "--death-timeout", "60"])
        client = a.start([sys.executable, "-c", CLIENT, str(study_path), str(out), address], cwd=str(tmp_path))
        wait_for_line(client, "workers", 60)
        wait_for_line(client, "row 3", 120)
        workers["c"].kill()  # host c's worker dies with its runs in flight
        done = wait_for_line(client, "done", 300)
        assert client.wait(30) == 0
        assert scheduler.poll() is None and workers["b"].poll() is None
    assert done.split()[1:] == ["24", "0"]
    from fleet.study import read_results

    rows = read_results(out).to_pylist()
    assert len(rows) == 24 and {r["status"] for r in rows} == {"ok"} and len({r["config_hash"] for r in rows}) == 24
