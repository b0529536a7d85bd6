"""fleet study's engine: what a run costs beyond ``fleet sim`` alone, two local Dask workers against one, and the
study's memory against its number of runs.

1. Overhead: the triangle (``configs/triangle.toml``) simulated and logged as ``fleet sim`` does it
   (``simulate_to_log``), against the same run as a study's task (``execute``: the config parsed,
   simulated, logged to a scratch file, its figures and its links' fates), in turns, in this
   process; and per run through a one-worker Dask cluster against the serial runner.
2. Speed-up: a 36-run study of the triangle (6 delays x 2 compensations x 3 seeds) on a local cluster
   of two workers against one.
3. Memory: the resident memory of the study's own process (the client, with the scheduler and two workers in
   processes of their own, as on a cluster) over a long study of short runs, sampled as rows come back:
   flat means the window, not the study, is held.

Prints a table, then one JSON line.

    python benchmarks/bench_study_engine.py [--duration 60] [--rounds 5] [--memory-runs 2000]
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path

import psutil

from fleet.config import parse_config
from fleet.deploy.generate import dump_toml
from fleet.sim.to_log import simulate_to_log
from fleet.study import ResultsWriter, open_study, run_study, study_schema, study_tasks
from fleet.study.dask_runner import DaskRunner
from fleet.study.execute import Task, execute
from fleet.study.runners import SerialRunner

ROOT = Path(__file__).resolve().parents[1]


def triangle(duration: float) -> dict:
    data = tomllib.loads((ROOT / "configs" / "triangle.toml").read_text())
    data["run"]["duration"] = duration
    return data


def write_study(folder: Path, duration: float, delays: list[int], seeds: int) -> Path:
    (folder / "triangle.toml").write_text(dump_toml(triangle(duration)))
    path = folder / "study.toml"
    path.write_text(f'[study]\nbase = "triangle.toml"\nseeds = {seeds}\n[study.fixed]\n"faults.0.link" = "*->v3"\n"faults.0.drop" = 0.1\n'
                    f'[study.grid]\n"faults.0.delay_ms" = {delays}\n"links.delay_compensation" = [false, true]\n')
    return path


def start_cluster(workers: int) -> tuple[str, list[subprocess.Popen[bytes]]]:
    """A scheduler and `workers` one-thread workers as their own processes on loopback (as on a cluster)."""
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    address = f"tcp://127.0.0.1:{port}"
    quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL}
    processes = [subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1", "--port", str(port),
                                   "--no-dashboard"], **quiet)]  # type: ignore[call-overload]
    processes += [subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", address, "--nthreads", "1", "--no-dashboard"],
                                   **quiet) for _ in range(workers)]  # type: ignore[call-overload]
    return address, processes


def wall(runner: object, study: object) -> float:
    started = time.perf_counter()
    rows = list(runner.map_unordered(study_tasks(study, "sim")))  # type: ignore[attr-defined]
    elapsed = time.perf_counter() - started
    if len(rows) != study.n_runs or {r["status"] for r in rows} != {"ok"}:  # type: ignore[attr-defined]
        raise RuntimeError(f"a run failed: {[r['error'] for r in rows if r['status'] != 'ok'][:3]}")
    return elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=60.0, help="simulated s of each triangle run")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--memory-runs", type=int, default=2000, help="runs of the memory study (0.5 s each)")
    parser.add_argument("--study-rounds", type=int, default=2, help="rounds of the 36-run study on each runner")
    args = parser.parse_args()
    results: dict[str, float] = {"cpu_count": float(os.cpu_count() or 0)}
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        data = triangle(args.duration)
        data["faults"] = [{"link": "*->v3", "delay_ms": 100.0, "drop": 0.1}]
        config = parse_config(data)
        alone, task_times = [], []
        for k in range(args.rounds):
            started = time.perf_counter()
            simulate_to_log(config, folder / f"alone{k}.mcap", writer_process=False)
            alone.append(time.perf_counter() - started)
            started = time.perf_counter()
            row = execute(Task(data, {}, 0, f"bench{k}"))
            task_times.append(time.perf_counter() - started)
            if row["status"] != "ok":
                raise RuntimeError(row["error"])
        results["sim_alone_s"] = statistics.median(alone)
        results["task_s"] = statistics.median(task_times)
        results["task_overhead_ms"] = 1000.0 * (results["task_s"] - results["sim_alone_s"])
        results["task_over_sim_ratio"] = results["task_s"] / results["sim_alone_s"]
        print(f"one triangle run of {args.duration:g} s: fleet sim alone {results['sim_alone_s']:.3f} s, as a study task "
              f"{results['task_s']:.3f} s (+{results['task_overhead_ms']:.1f} ms, {results['task_over_sim_ratio']:.3f}x); "
              f"medians of {args.rounds}", flush=True)

        study = open_study(write_study(folder, args.duration, [0, 50, 100, 150, 200, 250], seeds=3))
        times: dict[str, list[float]] = {"serial": [], "dask1": [], "dask2": []}
        for _ in range(args.study_rounds):  # in turns: this VM's speed drifts by a fifth between minutes
            times["serial"].append(wall(SerialRunner(), study))
            for workers in (1, 2):
                runner = DaskRunner(workers=workers)
                try:
                    times[f"dask{workers}"].append(wall(runner, study))
                finally:
                    runner.close()
        serial, one, two = (statistics.median(times[k]) for k in ("serial", "dask1", "dask2"))
        results["study36_serial_s"] = serial
        results["study36_dask1_s"] = one
        results["study36_dask2_s"] = two
        results["dask_overhead_per_run_ms"] = 1000.0 * (one - serial) / study.n_runs
        results["speedup_2_over_1"] = one / two
        results["speedup_2_over_serial"] = serial / two
        print(f"36 runs, medians of {args.study_rounds} rounds in turns: serial {serial:.1f} s; Dask, one worker {one:.1f} s "
              f"({results['dask_overhead_per_run_ms']:+.1f} ms a run), two workers {two:.1f} s: {results['speedup_2_over_1']:.2f}x "
              f"one worker, {results['speedup_2_over_serial']:.2f}x serial (all: {times})", flush=True)

        seeds = max(1, args.memory_runs // 12)
        memory_study_path = write_study(folder, 0.5, [0, 50, 100, 150, 200, 250], seeds=seeds)
        memory_study = open_study(memory_study_path)
        own = psutil.Process()
        samples: list[tuple[int, float]] = []
        cluster = start_cluster(2)
        runner = DaskRunner(scheduler=cluster[0])
        runner.client.wait_for_workers(2, timeout=60)
        results_path = folder / "memory.parquet"
        writer = ResultsWriter(results_path, study_schema(memory_study, memory_study.validate()))
        step = max(1, memory_study.n_runs // 20)
        try:
            def sample(tally: object) -> None:
                done = tally.done  # type: ignore[attr-defined]
                if done % step == 0:
                    samples.append((done, own.memory_info().rss / 2**20))

            run_study(memory_study, runner, writer, on_row=sample)
        finally:
            writer.close()
            runner.close()
            for process in cluster[1]:
                process.terminate()
                process.wait(30)
        tenth = next(mb for done, mb in samples if done >= memory_study.n_runs // 10)
        results["memory_runs"] = float(memory_study.n_runs)
        results["client_rss_at_10pct_mb"] = tenth
        results["client_rss_at_end_mb"] = samples[-1][1]
        results["client_rss_growth_mb"] = samples[-1][1] - tenth
        print(f"{memory_study.n_runs} runs of 0.5 s on two workers: the client's memory {tenth:.1f} MB at a tenth, "
              f"{samples[-1][1]:.1f} MB at the end ({results['client_rss_growth_mb']:+.1f} MB)", flush=True)
    print(json.dumps(results))


if __name__ == "__main__":
    main()
