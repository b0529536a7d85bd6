"""Delay-injection study: formation error vs delay and drop on one link, with and
without delay compensation, on configs/triangle.toml, run both by `fleet up`
(real processes) and by the in-process simulator (`fleet sim`, same faults,
same draws), and the simulator's sweep again on a generated 1000-vehicle tree.

The faults sit on v1->v3 and v2->v3 (both of v3's leaders). For each setting
the run's formation error is reported as the max over the last 10 % (v3, the
affected vehicle, and the worst of all). Prints a table and ends with one JSON
line (the sim/up ratio per setting among it). A study's figure is made by
``fleet study plot`` (docs/study.md), over seeds.

    python benchmarks/bench_study.py [--duration 30] [--speed 3] [--engine both|sim|up]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from bus.settings import free_loopback_port
from fleet.analysis import load_run, report
from fleet.config import parse_config
from fleet.deploy.generate import dump_toml, tree_config_data
from fleet.sim.simulator import Simulation

ROOT = Path(__file__).resolve().parents[1]
DELAYS_MS = (0, 50, 100, 200, 500)
DROPS = (0.0, 0.1, 0.3, 0.5)


def study_config(compensation: bool, delay_ms: float, drop: float, duration: float, base: dict | None = None,
                 link: str = "*->v3") -> dict:
    import tomllib

    data = base if base is not None else tomllib.loads((ROOT / "configs" / "triangle.toml").read_text())
    data["run"]["duration"] = duration
    data["links"] = {"delay_compensation": compensation}
    data["faults"] = [{"link": link, "delay_ms": delay_ms, "drop": drop, "seed": 1}] if (delay_ms or drop) else []
    return data


def sim_run(data: dict) -> dict[str, float]:
    """The same study point in-process: max formation error over the last 10 %, per vehicle."""
    config = parse_config(data)
    offsets = config.graph.formation_offsets()
    errors: list[np.ndarray] = []
    Simulation(config).run(lambda s: errors.append(np.hypot(*(s.reference[None, :2] + offsets - s.pose[:, :2]).T)))
    last = np.array(errors)[int(len(errors) * 0.9):].max(axis=0)
    names = config.graph.vehicles
    return {"v3": float(last[names.index("v3")]) if "v3" in names else float("nan"), "worst": float(last.max())}


def one_run(tmp: Path, compensation: bool, delay_ms: float, drop: float, duration: float, speed: float) -> dict[str, float]:
    data = study_config(compensation, delay_ms, drop, duration)
    name = f"study_{int(compensation)}_{int(delay_ms)}_{int(drop * 100)}"
    config = tmp / f"{name}.toml"
    config.write_text(dump_toml(data))
    out = tmp / f"{name}.mcap"
    argv = [sys.executable, "-m", "fleet", "up", str(config), "--duration", str(duration), "--speed", str(speed),
            "--out", str(out), "--hub", f"tcp/127.0.0.1:{free_loopback_port()}", "-q"]
    result = subprocess.run(argv, capture_output=True, timeout=600)
    if result.returncode != 0:
        raise RuntimeError(result.stdout.decode(errors="replace")[-2000:])
    rows = {r.name: r for r in report(load_run(out))}
    return {"v3": rows["v3"].max_formation_error_last_10pct, "worst": max(r.max_formation_error_last_10pct for r in rows.values())}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=30.0)
    parser.add_argument("--speed", type=float, default=3.0)
    parser.add_argument("--engine", choices=("both", "sim", "up"), default="both")
    parser.add_argument("--tree", type=int, default=1000, help="vehicles of the generated tree for the in-process sweep (0: skip)")
    args = parser.parse_args()
    engines = ("up", "sim") if args.engine == "both" else (args.engine,)
    results: dict[str, float] = {}
    table: dict[tuple[str, str, bool, float], float] = {}
    points = [("delay", d, d, 0.0) for d in DELAYS_MS] + [("drop", p, 0.0, p) for p in DROPS[1:]]
    with tempfile.TemporaryDirectory() as tmp:
        for engine in engines:
            started = time.perf_counter()
            for compensation in (False, True):
                for kind, value, delay, drop in points:
                    if engine == "up":
                        err = one_run(Path(tmp), compensation, delay, drop, args.duration, args.speed)
                    else:
                        err = sim_run(study_config(compensation, delay, drop, args.duration))
                    table[(engine, kind, compensation, value)] = err["v3"]
                    label = f"delay{int(value)}ms" if kind == "delay" else f"drop{int(value * 100)}pct"
                    results[f"{engine}_{label}_comp{int(compensation)}_v3_m"] = err["v3"]
                    setting = f"delay {int(value):4d} ms" if kind == "delay" else f"drop  {int(value * 100):3d} %"
                    print(f"{engine:3s} {setting}, compensation {'on ' if compensation else 'off'}: v3 {err['v3']:.4f} m, "
                          f"worst {err['worst']:.4f} m", flush=True)
            results[f"{engine}_sweep_wall_s"] = time.perf_counter() - started
    if len(engines) == 2:
        ratios = [table[("sim",) + key[1:]] / table[("up",) + key[1:]] for key in table if key[0] == "up"]
        results["sim_to_up_ratio_min"], results["sim_to_up_ratio_max"] = min(ratios), max(ratios)
        print(f"sim / up, over every point: {min(ratios):.2f} .. {max(ratios):.2f}")
    if args.tree:
        # the same sweep in-process on a big tree, faults on every link
        started = time.perf_counter()
        for delay in DELAYS_MS:
            base = tree_config_data(args.tree, duration=args.duration, dt=0.01, log_rate=1.0)
            base["run"]["control_rate"] = 20.0
            err = sim_run(study_config(False, delay, 0.0, args.duration, base, link="*->*"))
            results[f"tree{args.tree}_delay{delay}ms_worst_m"] = err["worst"]
            print(f"tree of {args.tree}, delay {delay:4d} ms on every link: worst {err['worst']:.3f} m", flush=True)
        results[f"tree{args.tree}_sweep_wall_s"] = time.perf_counter() - started
        print(f"tree sweep: {results[f'tree{args.tree}_sweep_wall_s']:.1f} s for {len(DELAYS_MS)} runs of {args.duration:g} s")
    results["cpu_count"] = os.cpu_count()
    print(json.dumps(results))


if __name__ == "__main__":
    main()
