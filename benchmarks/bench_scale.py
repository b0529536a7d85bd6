"""Scale: `fleet up` of generated tree fleets at 20 Hz control.

For each N: missed control ticks (world ticks a vehicle made no tracking
decision for; also those it did not answer with any command: a vehicle
whose leader was never heard answers by standing still, a wait, which at
the start cascades down the tree one tick a level), late world ticks (the world's largest lag behind its
schedule, and how often it stopped a vehicle whose commands had gone stale), CPU (over the run itself: the world's last
``duration`` seconds, start-up excluded) and RSS per agent, formation
error, and how much of what was sent the log holds. Prints a table, then
one JSON line.

    python benchmarks/bench_scale.py [--sizes 10,25,50] [--duration 20] [--mode client] [--vehicle-nice 5] [--leader-wait S] [--null-vehicles] [--runs K] [--world-rt-priority N]

With ``--runs K`` each size runs K times (late world ticks vary a lot from run to run on a loaded machine):
each run's line, then what held in how many runs; the JSON's figures are then the runs' medians, beside
each run's late ticks, the runs with none late and the worst vehicle's lowest answer rate of all.

With ``--null-vehicles`` the vehicles are `null_vehicle.py` processes (a vehicle's traffic on raw
zenoh-python, no control) and the rest of the fleet is its own: the floor a vehicle process pays.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import null_vehicle  # beside this file (the script's folder is on sys.path)
import numpy as np

from bus.settings import free_loopback_port
from bus.zenoh_bus import use_fleet_runtime
from fleet.analysis import load_run, report
from fleet.config import parse_config
from fleet.deploy.generate import dump_toml, tree_config_data
from fleet.log.reader import LogReader
from fleet.sim.simulator import Simulation

CLOCK_TICKS = os.sysconf("SC_CLK_TCK")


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
    if cmdline == " launcher ":
        return "launcher"
    return match.group(1) if match else "?"


def logged_pct(out: Path) -> float:
    """Percent of the messages sent that the log holds: per topic and sender incarnation, the records over
    the highest sequence number seen + 1 (each publisher numbers its messages 0, 1, 2, ...)."""
    seqs: dict[tuple[str, int], list[int]] = {}
    for record in LogReader(out).records():
        header = getattr(record.message, "header", None)
        if header is not None:
            seqs.setdefault((record.topic, header.boot), []).append(header.seq)
    held = sum(len(s) for s in seqs.values())
    sent = sum(max(s) + 1 for s in seqs.values())
    return 100.0 * held / sent if sent else float("nan")


def one_size(n: int, duration: float, tmp: Path, mode: str = "peer", vehicle_nice: int = 0, null: bool = False,
             leader_wait: float | None = None, world_rt_priority: int = 0) -> dict[str, float]:
    """One `fleet up` of an N-vehicle tree; with `null`, its vehicles are :mod:`null_vehicle` processes
    (a vehicle's traffic on raw zenoh-python) and the rest is fleet's own. `leader_wait`: ``run.leader_wait``
    (None: the default, half a control period). `world_rt_priority`: ``fleet up --world-rt-priority`` (0: none)."""
    data = tree_config_data(n, duration=duration, dt=0.01, log_rate=2.0, name=f"scale{n}")
    data["run"]["control_rate"] = 20.0
    if leader_wait is not None:
        data["run"]["leader_wait"] = leader_wait
    data["bus"] = {"mode": mode}
    config_path = tmp / f"scale{n}.toml"
    config_path.write_text(dump_toml(data))
    hub = f"tcp/127.0.0.1:{free_loopback_port()}"
    out = tmp / f"scale{n}.mcap"
    argv = [sys.executable, "-m", "fleet", "up", str(config_path), "--out", str(out), "--hub", hub, "-q", "--vehicle-nice", str(vehicle_nice)]
    if world_rt_priority:
        argv += ["--world-rt-priority", str(world_rt_priority)]
    if null:
        argv += ["--only", "world,reference,recorder"]  # the router comes with the world in client mode
    started = time.monotonic()
    process = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    nulls: dict[int, tuple[subprocess.Popen[bytes], Path]] = {}
    if null:
        for name in (v["name"] for v in data["vehicles"]):
            log = tmp / f"null-{n}-{name}.log"
            with open(log, "wb") as stream:
                child = subprocess.Popen(null_vehicle.command(config_path, name, hub),
                                         stdout=stream, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
            nulls[child.pid] = (child, log)
    # CPU time of every agent, sampled each second: (wall time, CPU seconds)
    samples: dict[int, list[tuple[float, float]]] = {}
    rss_peak: dict[int, float] = {}
    roles: dict[int, str] = {}
    while process.poll() is None:
        agents = children_of(hub)
        agents[process.pid] = " launcher "  # fleet up itself (in peer mode it also holds the hub)
        agents.update(dict.fromkeys(nulls, " agent vehicle (null) "))
        for pid, cmdline in agents.items():
            try:
                cpu = cpu_seconds(pid)
                rss_peak[pid] = max(rss_peak.get(pid, 0.0), rss_mb(pid))
            except (OSError, IndexError):
                continue
            roles[pid] = role_of(cmdline)
            samples.setdefault(pid, []).append((time.monotonic(), cpu))
        time.sleep(1.0)
    output = process.stdout.read().decode(errors="replace") if process.stdout else ""
    wall = time.monotonic() - started
    for child, _log in nulls.values():  # they end on the world's last heartbeat
        try:
            child.wait(timeout=15)
        except subprocess.TimeoutExpired:
            child.kill()
            child.wait()
    if process.returncode != 0:
        raise RuntimeError(f"fleet up failed for N = {n}:\n{output}")
    logs = out.with_name(out.stem + ".logs")
    world_line = (logs / "world.log").read_text().strip().splitlines()[-1]
    ticks, late = (int(x) for x in re.search(r"world: (\d+) ticks, (\d+) late", world_line).groups())
    # how far behind its schedule the world fell, and how often it stopped a vehicle whose commands went stale
    lag_ms, stops = re.search(r"max lag ([\d.]+) ms, (\d+) stops", world_line).groups()
    decisions, waits = [], []
    vehicle_logs = [log for _child, log in nulls.values()] if null else [logs / f"{v['name']}.log" for v in data["vehicles"]]
    for log in vehicle_logs:
        text = log.read_text().strip()
        found = re.search(r"(\d+) decisions", text.splitlines()[-1]) if text else None
        decisions.append(int(found.group(1)) if found else 0)
        found = re.search(r"(\d+) waits", text.splitlines()[-1]) if text else None
        waits.append(int(found.group(1)) if found else 0)
    missed = sum(max(0, ticks - d) for d in decisions)
    worst_answered = 100.0 * min(min(d, ticks) for d in decisions) / ticks
    # any command: a tracking decision or a wait (standing still, a leader never heard)
    worst_commanded = 100.0 * min(min(d + w, ticks) for d, w in zip(decisions, waits)) / ticks
    if null:  # null vehicles stand still: no formation to compare
        errors, sim_errors = [float("nan")], np.array([float("nan")])
    else:
        errors = [r.final_formation_error for r in report(load_run(out))]
        config = parse_config(data)
        final = Simulation(config).run()
        sim_errors = np.hypot(*(final.reference[None, :2] + config.graph.formation_offsets() - final.pose[:, :2]).T)
    # CPU over the run itself: the world's last `duration` seconds (it runs that long, then exits),
    # not its wait for the fleet, while the vehicles import and start
    world_pids = [p for p, r in roles.items() if r == "world"]
    run_end = samples[world_pids[0]][-1][0] if world_pids else time.monotonic()
    run_start = run_end - duration

    def run_cpu_pct(pid: int) -> float:
        """Percent of one core the agent used between the samples nearest the run's start and end."""
        points = samples.get(pid, [])
        first = [p for p in points if p[0] <= run_start + 0.5] or points[:1]
        last = [p for p in points if p[0] <= run_end + 0.5] or points[-1:]
        if not first or last[-1][0] <= first[-1][0]:
            return float("nan")
        return 100.0 * (last[-1][1] - first[-1][1]) / (last[-1][0] - first[-1][0])

    vehicle_pids = [p for p, r in roles.items() if r == "vehicle"]
    cpu_per_vehicle = [run_cpu_pct(p) for p in vehicle_pids]
    other = {r: p for p, r in roles.items() if r != "vehicle"}
    return {
        "n": n,
        "wall_s": wall,
        "world_ticks": ticks,
        "late_world_ticks": late,
        "world_max_lag_ms": float(lag_ms),
        "world_stops": int(stops),
        "missed_ticks_pct": 100.0 * missed / (ticks * n),
        "worst_vehicle_answered_pct": worst_answered,
        "worst_vehicle_commanded_pct": worst_commanded,
        "waits": sum(waits),
        "unanswered_ticks": sum(max(0, ticks - d - w) for d, w in zip(decisions, waits)),
        "vehicle_cpu_pct_mean": float(np.nanmean(cpu_per_vehicle)) if cpu_per_vehicle else float("nan"),
        "vehicle_cpu_pct_sum": float(np.nansum(cpu_per_vehicle)),
        "vehicle_rss_mb_mean": sum(rss_peak[p] for p in vehicle_pids) / max(1, len(vehicle_pids)),
        "world_cpu_pct": run_cpu_pct(other["world"]) if "world" in other else float("nan"),
        "recorder_cpu_pct": run_cpu_pct(other["recorder"]) if "recorder" in other else float("nan"),
        "world_rss_mb": rss_peak.get(other.get("world", -1), float("nan")),
        "recorder_rss_mb": rss_peak.get(other.get("recorder", -1), float("nan")),
        "router_cpu_pct": run_cpu_pct(other["router"]) if "router" in other else 0.0,
        "launcher_cpu_pct": run_cpu_pct(other["launcher"]) if "launcher" in other else float("nan"),
        "all_agents_cpu_pct": float(np.nansum([run_cpu_pct(p) for p in roles])),
        "logged_pct": logged_pct(out),
        "max_final_formation_error_m": max(errors),
        "sim_max_final_formation_error_m": float(sim_errors.max()),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="10,25,50")
    parser.add_argument("--duration", type=float, default=20.0)
    parser.add_argument("--mode", default="peer", choices=("peer", "client"), help="Zenoh mode of the agents (client: via a router)")
    parser.add_argument("--vehicle-nice", type=int, default=0, help="fleet up --vehicle-nice: the vehicles' nice increment")
    parser.add_argument("--leader-wait", type=float, default=None,
                        help="run.leader_wait, s (default: half a control period): how long a vehicle waits for its leaders' samples")
    parser.add_argument("--null-vehicles", action="store_true",
                        help="the floor: each vehicle a null_vehicle.py process (its traffic on raw zenoh-python, no control)")
    parser.add_argument("--runs", type=int, default=1, help="runs of each size (figures: their medians)")
    parser.add_argument("--world-rt-priority", type=int, default=0,
                        help="fleet up --world-rt-priority: the world as SCHED_FIFO at this priority (0: not; needs root, CAP_SYS_NICE or ulimit -r)")
    args = parser.parse_args()
    if args.runs < 1:
        parser.error(f"--runs must be >= 1, got {args.runs}")
    runtime = use_fleet_runtime()  # what every process of the run will use (they inherit it): recorded with the figures
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in (int(x) for x in args.sizes.split(",")):
            runs = []
            for _ in range(args.runs):
                runs.append(one_size(n, args.duration, Path(tmp), args.mode, args.vehicle_nice, args.null_vehicles, args.leader_wait,
                                     args.world_rt_priority))
                print_run(runs[-1])
            results.append(over_runs(runs))
    figures = {f"n{r['n']}_{k}": v for r in results for k, v in r.items() if k != "n"}
    figures["cpu_count"] = os.cpu_count()
    figures["zenoh_runtime"] = runtime
    figures["mode"] = args.mode
    figures["vehicle_nice"] = args.vehicle_nice
    figures["world_rt_priority"] = args.world_rt_priority
    figures["leader_wait_s"] = args.leader_wait if args.leader_wait is not None else "default"
    figures["null_vehicles"] = args.null_vehicles
    figures["runs"] = args.runs
    print(json.dumps(figures))


def over_runs(runs: list[dict[str, float]]) -> dict[str, float]:
    """One size's figures over its runs: each one's median, and what held in how many (a summary line if several)."""
    if len(runs) == 1:
        return runs[0]
    row: dict[str, float] = {key: float(np.median([run[key] for run in runs])) for key in runs[0]}
    row["n"] = runs[0]["n"]
    late = [int(run["late_world_ticks"]) for run in runs]
    row["late_world_ticks_per_run"] = late  # type: ignore[assignment]
    row["runs_without_a_late_world_tick"] = sum(1 for count in late if count == 0)
    row["worst_vehicle_answered_pct_lowest"] = min(run["worst_vehicle_answered_pct"] for run in runs)
    row["worst_vehicle_commanded_pct_lowest"] = min(run["worst_vehicle_commanded_pct"] for run in runs)
    print(f"N = {int(row['n']):3d}, {len(runs)} runs: world ticks late {', '.join(map(str, late))} (none late in "
          f"{row['runs_without_a_late_world_tick']} of {len(runs)}); the worst vehicle answered at least "
          f"{row['worst_vehicle_answered_pct_lowest']:.1f} % by tracking and {row['worst_vehicle_commanded_pct_lowest']:.1f} % "
          f"with a command in every run", flush=True)
    return row


def print_run(row: dict[str, float]) -> None:
    """A run's line."""
    n = int(row["n"])
    print(f"N = {n:3d}: missed ticks {row['missed_ticks_pct']:.2f} % (the worst vehicle answered {row['worst_vehicle_answered_pct']:.1f} % by tracking; {row['waits']} waits for leaders, {row['unanswered_ticks']} ticks unanswered, the worst vehicle commanded {row['worst_vehicle_commanded_pct']:.1f} %), late world ticks {row['late_world_ticks']} of {row['world_ticks']} (max lag {row['world_max_lag_ms']:.0f} ms, {row['world_stops']} stops of a vehicle for stale commands), "
          f"vehicle CPU {row['vehicle_cpu_pct_mean']:.1f} % and RSS {row['vehicle_rss_mb_mean']:.0f} MB each, "
          f"world CPU {row['world_cpu_pct']:.0f} %, recorder CPU {row['recorder_cpu_pct']:.0f} %, router {row['router_cpu_pct']:.0f} %, "
          f"launcher {row['launcher_cpu_pct']:.0f} %, all of them {row['all_agents_cpu_pct']:.0f} % of {100 * (os.cpu_count() or 1)} %, "
          f"the log holds {row['logged_pct']:.1f} % of the messages sent, max final formation error {row['max_final_formation_error_m']:.3g} m (sim {row['sim_max_final_formation_error_m']:.3g}), wall {row['wall_s']:.0f} s", flush=True)


if __name__ == "__main__":
    main()
