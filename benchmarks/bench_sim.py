"""Simulator throughput: N vehicles on a tree, vehicle-steps per second, and whole commands.

Compares against a bare vectorised numpy unicycle step loop of the same size,
measured in the same process (the floor), beside what a step's transcendental
calls alone take (cos, sin, atan2 and the exact arc's three): the simulator's stepping, stepping
with the log, and the whole ``fleet sim`` and ``fleet report`` processes
(start-up, the log, the printed report) as a user runs them, and what the
report reads both ways (the series stored in the log, every message). Prints a table
and, last, one JSON line with the figures.

And writing the log alone from a run's snapshots (what the log's second process does beside the
stepping): however fast a step, ``fleet sim`` takes at least its start-up and that.

Beside the floor, a bound: ``fused_step.py``, the same closed loop hand-fused into the fewest
numpy calls (feedforward estimator, nothing a general pipeline carries; a test holds its
trajectory to the simulator's). Above a target, it says rearranging numpy calls will hardly meet it.

    python benchmarks/bench_sim.py [--n 1000] [--duration 100] [--dt 0.01]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np
from fused_step import (
    fused_run,  # beside this file (the script's folder is on sys.path)
)

from fleet.analysis import load_run
from fleet.config import FleetConfig, parse_config
from fleet.deploy.generate import dump_toml, tree_config_data
from fleet.log.writer import McapLogWriter
from fleet.sim.simulator import Simulation, Snapshot
from fleet.sim.snapshot_log import SnapshotLogger
from fleet.sim.to_log import simulate_to_log


def bare_unicycle_loop(n: int, steps: int, dt: float) -> float:
    """Seconds for `steps` Euler steps of n unicycles with fixed commands: the floor."""
    rng = np.random.default_rng(0)
    x, y, theta = rng.normal(size=n), rng.normal(size=n), rng.normal(size=n)
    v, omega = rng.uniform(0.5, 2.0, n), rng.normal(0, 0.2, n)
    start = time.perf_counter()
    for _ in range(steps):
        x += dt * v * np.cos(theta)
        y += dt * v * np.sin(theta)
        theta += dt * omega
    return time.perf_counter() - start


def transcendental_loop(n: int, steps: int, dt: float) -> float:
    """Seconds for the transcendental calls a simulator step makes on n-arrays, alone: what no
    rearrangement of its other operations removes. The errors' rotation needs cos and sin of the
    headings, the heading error an atan2, and the world's exact arc sin(h) of the half turn and
    cos and sin of the mid-step heading (the floor's Euler step: cos and sin only)."""
    rng = np.random.default_rng(0)
    theta, omega = rng.normal(size=n), rng.normal(0, 0.2, n)
    half = 0.5 * dt * omega
    start = time.perf_counter()
    for _ in range(steps):
        np.cos(theta)
        np.sin(theta)
        np.arctan2(theta, half)
        np.sin(half)
        np.cos(theta + half)
        np.sin(theta + half)
    return time.perf_counter() - start


def log_writing_alone(config: FleetConfig, snapshots: list[Snapshot], path: str) -> float:
    """Seconds to write a run's log from its `snapshots`, in this process, without stepping: what the
    log's second process does beside the stepping, so a lower bound of ``fleet sim`` however fast it steps."""
    start = time.perf_counter()
    with McapLogWriter(path) as writer:
        writer.add_config(config)
        logger = SnapshotLogger(writer, config)
        for snapshot in snapshots:
            logger(snapshot)
        logger.attach_series()
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=1000)
    parser.add_argument("--duration", type=float, default=100.0)
    parser.add_argument("--dt", type=float, default=0.01)
    parser.add_argument("--log-rate", type=float, default=1.0)
    args = parser.parse_args()
    steps = int(round(args.duration / args.dt))
    vehicle_steps = args.n * steps
    figures: dict[str, float | int | str] = {"n": args.n, "steps": steps, "dt": args.dt, "log_rate_hz": args.log_rate}

    floor = bare_unicycle_loop(args.n, steps, args.dt)
    figures["floor_vehicle_steps_per_s"] = vehicle_steps / floor
    transcendental = transcendental_loop(args.n, steps, args.dt)
    figures["transcendental_s"] = transcendental
    figures["transcendental_ratio_to_floor"] = transcendental / floor
    fused, _pose = fused_run(parse_config(tree_config_data(args.n, duration=args.duration, dt=args.dt, log_rate=args.log_rate)))
    figures["fused_bound_s"] = fused
    figures["fused_bound_ratio_to_floor"] = fused / floor
    for estimator in ("feedforward", "first-order"):
        data = tree_config_data(args.n, duration=args.duration, dt=args.dt, log_rate=args.log_rate)
        data["controller"]["estimator"] = estimator
        config = parse_config(data)
        snapshots: list[Snapshot] = []  # the logged instants (the simulator makes them with or without a sink)
        start = time.perf_counter()
        Simulation(config).run(snapshots.append)
        stepping = time.perf_counter() - start
        if estimator == "feedforward":
            with tempfile.TemporaryDirectory() as tmp:
                figures["log_writing_alone_s"] = log_writing_alone(config, snapshots, os.path.join(tmp, "alone.mcap"))
            figures["log_writing_alone_ratio_to_floor"] = figures["log_writing_alone_s"] / floor
        del snapshots
        with tempfile.TemporaryDirectory() as tmp:
            path = os.path.join(tmp, "bench.mcap")
            start = time.perf_counter()
            simulate_to_log(config, path)
            logged = time.perf_counter() - start
            figures[f"{estimator}_log_bytes"] = os.path.getsize(path)
        key = estimator.replace("-", "_")
        figures[f"{key}_vehicle_steps_per_s"] = vehicle_steps / logged
        figures[f"{key}_vehicle_steps_per_s_no_log"] = vehicle_steps / stepping
        figures[f"{key}_ratio_to_floor"] = logged / floor
        figures[f"{key}_ratio_to_floor_no_log"] = stepping / floor
        print(f"{estimator:12s} with log {vehicle_steps / logged:12.3e} vehicle-steps/s ({logged:.2f} s, {logged / floor:.1f}x floor); "
              f"stepping only {vehicle_steps / stepping:.3e} ({stepping / floor:.1f}x floor)")
    with tempfile.TemporaryDirectory() as tmp:
        # the commands as a user runs them: a new process each, its start-up and printed report included
        config_path, log = os.path.join(tmp, "tree.toml"), os.path.join(tmp, "tree.mcap")
        with open(config_path, "w") as stream:
            stream.write(dump_toml(tree_config_data(args.n, duration=args.duration, dt=args.dt, log_rate=args.log_rate)))
        for name, argv in (("fleet_sim", ["sim", config_path, "-o", log, "-q"]), ("fleet_report", ["report", log])):
            start = time.perf_counter()
            subprocess.run([sys.executable, "-m", "fleet", *argv], check=True, stdout=subprocess.DEVNULL)
            elapsed = time.perf_counter() - start
            figures[f"{name}_s"] = elapsed
            figures[f"{name}_ratio_to_floor"] = elapsed / floor
            print(f"{name.replace('_', ' '):12s} whole process {elapsed:.2f} s ({elapsed / floor:.1f}x floor)")
        # what fleet report reads, both ways: the series the simulator stored in its log, and every message
        for name, stored in (("read_stored_series_s", True), ("read_messages_s", False)):
            start = time.perf_counter()
            load_run(log, velocities=False, stored=stored)
            figures[name] = time.perf_counter() - start
        print(f"fleet report's reading: the stored series {figures['read_stored_series_s']:.2f} s, "
              f"every message {figures['read_messages_s']:.2f} s")
        start = time.perf_counter()
        subprocess.run([sys.executable, "-m", "fleet", "--version"], check=True, stdout=subprocess.DEVNULL)
        figures["fleet_startup_s"] = time.perf_counter() - start
    print(f"floor (bare numpy unicycle loop): {vehicle_steps / floor:.3e} vehicle-steps/s ({floor:.2f} s); "
          f"fleet --version alone {figures['fleet_startup_s']:.2f} s ({figures['fleet_startup_s'] / floor:.1f}x floor); "
          f"a step's six transcendental calls alone {transcendental:.2f} s ({transcendental / floor:.1f}x floor); "
          f"the loop hand-fused (fused_step.py, stepping only) {fused:.2f} s ({fused / floor:.1f}x floor); "
          f"writing the log alone, from the run's snapshots {figures['log_writing_alone_s']:.2f} s "
          f"({figures['log_writing_alone_ratio_to_floor']:.1f}x floor)")
    print(json.dumps(figures))


if __name__ == "__main__":
    main()
