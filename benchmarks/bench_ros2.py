"""What ``[ros2]`` costs the world: its work per control period with and without its ROS 2 view, in one process.

The world of ``bench_world.py`` (a command of every vehicle each control period, five steps, one publication),
on a bus that sends nothing, once plain and once with ``[ros2]``: then each publication also builds, serialises
(CDR, rosbags) and numbers a ``PoseStamped`` per vehicle and one ``/tf`` message of them all. In turns, the median
of ``--rounds`` rounds; the ratio is the cost of being seen by ROS 2. Prints a table, then one JSON line.

    python benchmarks/bench_ros2.py [--vehicles 3 100] [--periods 300] [--rounds 5]
"""

from __future__ import annotations

import argparse
import json
import statistics

from bench_world import SilentBus, world_round  # beside this file (the script's folder is on sys.path)

from bus.clock import SystemClock
from bus.ros2.node import Node
from fleet.config import parse_config
from fleet.deploy.generate import tree_config_data


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--vehicles", type=int, nargs="+", default=[3, 100])
    parser.add_argument("--periods", type=int, default=300)
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args()
    clock = SystemClock()
    results = []
    for n in args.vehicles:
        data = tree_config_data(n, dt=0.01)
        plain = parse_config(data)
        seen = parse_config({**data, "ros2": {"domain_id": 0}})
        world_round(plain, 20, clock)  # warm: imports, first-use paths
        world_round(seen, 20, clock, Node(SilentBus(), 0, "world", clock.wall_ns))
        alone, with_ros2 = [], []
        for _ in range(args.rounds):
            alone.append(world_round(plain, args.periods, clock))
            with_ros2.append(world_round(seen, args.periods, clock, Node(SilentBus(), 0, "world", clock.wall_ns)))
        ratios = [w / a for w, a in zip(with_ros2, alone)]
        row = {"vehicles": n, "world_us_per_period": statistics.median(alone) * 1e6,
               "with_ros2_us_per_period": statistics.median(with_ros2) * 1e6, "ros2_over_plain": statistics.median(ratios)}
        results.append(row)
        print(f"N = {n}: the world {row['world_us_per_period']:8.0f} us a control period, with [ros2] "
              f"{row['with_ros2_us_per_period']:8.0f} us: {row['ros2_over_plain']:.2f}x (rounds {', '.join(f'{r:.2f}' for r in ratios)})")
    print(json.dumps({"rounds": args.rounds, "periods": args.periods, "results": results}))


if __name__ == "__main__":
    main()
