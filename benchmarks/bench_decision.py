"""One vehicle's decision: the controller on floats (fleet.core.one_follower) against the n = 1 pipeline.

For each shipped config, its last vehicle's controller (the one with the most
leaders, in the deepest place of these small graphs) is fed fresh leader
samples and a measurement per tick, as in a running fleet, and timed per
decision, hot (back to back) and after a 10 ms sleep (what a vehicle at
100 Hz sees between ticks). Both controllers are fed the same messages in
the same process; the ratio is the pipeline's time over the floats'. Prints
a table, then one JSON line.

    python benchmarks/bench_decision.py [--ticks 3000]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from bus.messages import Header, Pose, RefVel, WorldPose
from fleet.config import load_config
from fleet.core.one_follower import handles
from fleet.sim.controller import VehicleController

CONFIGS = Path(__file__).resolve().parent.parent / "configs"


def _header(seq: int, t: float) -> Header:
    return Header(sysid=1, compid=1, seq=seq, stamp=0, t=t)


def per_decision(controller: VehicleController, ticks: int, pause: float) -> float:
    """Median seconds of `on_world_pose` over `ticks` ticks of fresh samples (`pause` s of sleep between them)."""
    times = []
    for k in range(ticks):
        t = 0.01 * k
        for leader in controller.leaders:
            controller.on_leader_pose(leader, Pose(header=_header(k, t), x=1.0, y=2.0, theta=0.1, xe=0.01, ye=0.02, thetae=0.0, v=2.0, omega=0.2))
            controller.on_leader_refvel(leader, RefVel(header=_header(k, t), v_hat=2.0, omega_hat=0.2, v_hat_rate=0.0, omega_hat_rate=0.0))
        measurement = WorldPose(header=_header(k, t), x=0.5, y=0.5, theta=0.2)
        if pause:
            time.sleep(pause)
        start = time.perf_counter()
        controller.on_world_pose(measurement)
        times.append(time.perf_counter() - start)
    times.sort()
    return times[len(times) // 2]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ticks", type=int, default=3000)
    args = parser.parse_args()
    figures: dict[str, float | str] = {}
    print(f"{'config':22s} {'vehicle':8s} {'floats':>7s} {'pipeline hot':>13s} {'floats hot':>11s} {'ratio':>6s} "
          f"{'pipeline cold':>14s} {'floats cold':>12s} {'ratio':>6s}")
    for path in sorted(CONFIGS.glob("*.toml")):
        config = load_config(path)
        vehicle = config.graph.vehicles[-1]
        on_floats = handles(config.law, config.links.failsafe, config.safety is not None)
        row = {}
        for pause, label in ((0.0, "hot"), (0.01, "cold")):
            ticks = args.ticks if pause == 0.0 else max(200, args.ticks // 10)
            pipeline = per_decision(VehicleController(config, vehicle, floats=False), ticks, pause)
            floats = per_decision(VehicleController(config, vehicle), ticks, pause)
            row[label] = (pipeline, floats)
            figures[f"{path.stem}_pipeline_{label}_us"] = pipeline * 1e6
            figures[f"{path.stem}_floats_{label}_us"] = floats * 1e6
            figures[f"{path.stem}_ratio_{label}"] = pipeline / floats
        (ph, fh), (pc, fc) = row["hot"], row["cold"]
        print(f"{path.stem:22s} {vehicle:8s} {'yes' if on_floats else 'no':>7s} {ph * 1e6:11.1f} us {fh * 1e6:8.1f} us {ph / fh:6.1f} "
              f"{pc * 1e6:12.1f} us {fc * 1e6:9.1f} us {pc / fc:6.1f}")
    print(json.dumps(figures))


if __name__ == "__main__":
    main()
