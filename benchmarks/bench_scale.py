"""Scale: `fleet up` of generated tree fleets at 20 Hz control.

For each N: missed control ticks (world ticks a vehicle made no decision
for), late world ticks, CPU and RSS per agent, formation error. Prints a
table, then one JSON line.

    python benchmarks/bench_scale.py [--sizes 10,25,50] [--duration 20]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from fleet.analysis import load_run, report
from fleet.config import parse_config
from fleet.generate import dump_toml, tree_config_data
from fleet.simulator import Simulation

CLOCK_TICKS = os.sysconf("SC_CLK_TCK")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def children_of(marker: str) -> dict[int, str]:
    found = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            except OSError:
                continue
            if marker in cmdline and (" agent " in cmdline or " router " in cmdline):
                found[int(entry.name)] = cmdline
    return found


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLOCK_TICKS


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return 0.0


def role_of(cmdline: str) -> str:
    match = re.search(r" agent (\w+) .*?(?:--vehicle (\S+))?", cmdline)
    if " agent vehicle " in cmdline:
        return "vehicle"
    if " router " in cmdline:
        return "router"
    return match.group(1) if match else "?"


def one_size(n: int, duration: float, tmp: Path, mode: str = "peer") -> dict[str, float]:
    data = tree_config_data(n, duration=duration, dt=0.01, log_rate=2.0, name=f"scale{n}")
    data["run"]["control_rate"] = 20.0
    data["bus"] = {"mode": mode}
    config_path = tmp / f"scale{n}.toml"
    config_path.write_text(dump_toml(data))
    hub = f"tcp/127.0.0.1:{free_port()}"
    out = tmp / f"scale{n}.mcap"
    argv = [sys.executable, "-m", "fleet", "up", str(config_path), "--out", str(out), "--hub", hub, "-q"]
    started = time.monotonic()
    process = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    cpu_start: dict[int, float] = {}
    cpu_last: dict[int, float] = {}
    rss_peak: dict[int, float] = {}
    roles: dict[int, str] = {}
    running_since = None
    while process.poll() is None:
        for pid, cmdline in children_of(hub).items():
            try:
                cpu = cpu_seconds(pid)
                rss_peak[pid] = max(rss_peak.get(pid, 0.0), rss_mb(pid))
            except (OSError, IndexError):
                continue
            roles[pid] = role_of(cmdline)
            cpu_last[pid] = cpu
            if running_since is not None:
                cpu_start.setdefault(pid, cpu)
        if running_since is None and (out.with_name(out.stem + ".logs") / "world.log").exists():
            # CPU is counted from when the world exists (imports and start-up excluded)
            running_since = time.monotonic()
        time.sleep(1.0)
    output = process.stdout.read().decode(errors="replace") if process.stdout else ""
    wall = time.monotonic() - started
    if process.returncode != 0:
        raise RuntimeError(f"fleet up failed for N = {n}:\n{output}")
    logs = out.with_name(out.stem + ".logs")
    world_line = (logs / "world.log").read_text().strip().splitlines()[-1]
    ticks, late = (int(x) for x in re.search(r"world: (\d+) ticks, (\d+) late", world_line).groups())
    decisions = []
    for name in (v["name"] for v in data["vehicles"]):
        line = (logs / f"{name}.log").read_text().strip().splitlines()[-1]
        decisions.append(int(re.search(r"(\d+) decisions", line).group(1)))
    missed = sum(max(0, ticks - d) for d in decisions)
    worst_answered = 100.0 * min(min(d, ticks) for d in decisions) / ticks
    errors = [r.final_formation_error for r in report(load_run(out))]
    config = parse_config(data)
    final = Simulation(config).run()
    sim_errors = np.hypot(*(final.reference[None, :2] + config.graph.formation_offsets() - final.pose[:, :2]).T)
    run_wall = duration
    vehicle_pids = [p for p, r in roles.items() if r == "vehicle"]
    cpu_per_vehicle = [(cpu_last[p] - cpu_start.get(p, cpu_last[p])) / run_wall for p in vehicle_pids]
    other = {r: p for p, r in roles.items() if r != "vehicle"}
    return {
        "n": n,
        "wall_s": wall,
        "world_ticks": ticks,
        "late_world_ticks": late,
        "missed_ticks_pct": 100.0 * missed / (ticks * n),
        "worst_vehicle_answered_pct": worst_answered,
        "vehicle_cpu_pct_mean": 100.0 * sum(cpu_per_vehicle) / max(1, len(cpu_per_vehicle)),
        "vehicle_rss_mb_mean": sum(rss_peak[p] for p in vehicle_pids) / max(1, len(vehicle_pids)),
        "world_cpu_pct": 100.0 * (cpu_last[other["world"]] - cpu_start.get(other["world"], 0.0)) / run_wall if "world" in other else float("nan"),
        "recorder_cpu_pct": 100.0 * (cpu_last[other["recorder"]] - cpu_start.get(other["recorder"], 0.0)) / run_wall if "recorder" in other else float("nan"),
        "world_rss_mb": rss_peak.get(other.get("world", -1), float("nan")),
        "recorder_rss_mb": rss_peak.get(other.get("recorder", -1), float("nan")),
        "router_cpu_pct": 100.0 * (cpu_last[other["router"]] - cpu_start.get(other["router"], 0.0)) / run_wall if "router" in other else 0.0,
        "max_final_formation_error_m": max(errors),
        "sim_max_final_formation_error_m": float(sim_errors.max()),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="10,25,50")
    parser.add_argument("--duration", type=float, default=20.0)
    parser.add_argument("--mode", default="peer", choices=("peer", "client"), help="Zenoh mode of the agents (client: via a router)")
    args = parser.parse_args()
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in (int(x) for x in args.sizes.split(",")):
            row = one_size(n, args.duration, Path(tmp), args.mode)
            results.append(row)
            print(f"N = {n:3d}: missed ticks {row['missed_ticks_pct']:.2f} % (the worst vehicle answered {row['worst_vehicle_answered_pct']:.1f} %), late world ticks {row['late_world_ticks']} of {row['world_ticks']}, "
                  f"vehicle CPU {row['vehicle_cpu_pct_mean']:.1f} % and RSS {row['vehicle_rss_mb_mean']:.0f} MB each, "
                  f"world CPU {row['world_cpu_pct']:.0f} %, recorder CPU {row['recorder_cpu_pct']:.0f} %, "
                  f"max final formation error {row['max_final_formation_error_m']:.3g} m (sim {row['sim_max_final_formation_error_m']:.3g}), wall {row['wall_s']:.0f} s", flush=True)
    figures = {f"n{r['n']}_{k}": v for r in results for k, v in r.items() if k != "n"}
    figures["cpu_count"] = os.cpu_count()
    figures["mode"] = args.mode
    print(json.dumps(figures))


if __name__ == "__main__":
    main()
