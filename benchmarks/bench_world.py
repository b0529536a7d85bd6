"""The world's own work per control period at N vehicles, in one process, against its messages' baseline.

A :class:`agents.world.WorldAgent` on a bus that sends nothing is fed what a
fleet at 20 Hz control and dt = 0.01 s sends it: a command of every vehicle
each control period, a fifth of them before each of its five steps. Timed:
what the world's thread does with them (taking the commands, five steps, one
publication of the clock and every vehicle's measured pose), the median of
``--rounds`` rounds. In the same process, two baselines:

- the messages' baseline: decoding those commands, encoding the poses one by
  one (``encode_fields``) and five integrations of the kinematics, with
  nothing else;
- the poses published one publisher per vehicle (``LinkPublisher``), as before
  the world sent them all in one call (``RowPublisher``).

At N = 100 on two cores the world's ticks compete with 100 vehicle processes
for the CPU (``bench_scale.py``): the shorter its burst, the less often it is
late. Prints a table, then one JSON line.

    python benchmarks/bench_world.py [--vehicles 100] [--periods 1000] [--rounds 5]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import numpy as np

from agents.world import WorldAgent
from bus import keys
from bus.clock import SystemClock
from bus.codec import decode, encode_fields
from bus.link import LinkPublisher
from bus.memory import MemoryBus
from bus.messages import COMPID_CONTROLLER
from bus.ros2.node import Node
from fleet.config import FleetConfig, parse_config
from fleet.core.kinematics import integrate_unicycle
from fleet.core.plant import UnicyclePlant
from fleet.deploy.generate import tree_config_data

STEPS = 5  # world steps a control period (dt = 0.01 s, 20 Hz control)
INSTANCE = 7


class SilentBus(MemoryBus):
    """Sends nothing: what is timed is the world's own work, not a transport's."""

    def publish(self, key: str, payload: bytes, attachment: bytes | None = None) -> None:
        return None


def commands(config: FleetConfig, period: int, clock: SystemClock, boot: int) -> list[tuple[str, bytes]]:
    """Every vehicle's command answering the measurement of control period `period`."""
    run, t = config.run.name, period * config.run.control_period
    return [(keys.cmd(run, name), encode_fields("cmd", config.sysids[name], COMPID_CONTROLLER, period, clock.wall_ns(), t,
                                                [1.0, 0.1], boot, INSTANCE))
            for name in config.graph.vehicles]


def world_round(config: FleetConfig, periods: int, clock: SystemClock, ros2: Node | None = None) -> float:
    """Seconds of the world's own work a control period (its inputs made beforehand, outside the timing); with
    `ros2` (a node on a silent bus, and a config with ``[ros2]``) its ROS 2 view too."""
    bus = ros2.bus if ros2 is not None else SilentBus()
    world = WorldAgent(config, bus, clock, UnicyclePlant(config.actuator_limits), instance=INSTANCE, ros2=ros2)
    boot = clock.wall_ns()
    n = len(config.graph.vehicles)
    share = -(-n // STEPS)
    spent = 0.0
    for period in range(periods):
        batch = commands(config, period, clock, boot)
        slices = [batch[j * share:(j + 1) * share] for j in range(STEPS)]
        for j in range(STEPS):
            for key, payload in slices[j]:
                world.inbox.callback(key, payload)
            start = time.perf_counter()
            if j == 0:
                world.take_commands()
                world.publish()
            world.take_commands()
            world.step()
            spent += time.perf_counter() - start
            world.t += config.run.dt
    return spent / periods


def baseline_round(config: FleetConfig, periods: int, clock: SystemClock) -> float:
    """Seconds a control period of decoding the commands, encoding the poses one by one and five integrations."""
    boot = clock.wall_ns()
    pose = np.array([v.pose for v in config.vehicles], dtype=float)
    spent = 0.0
    for period in range(periods):
        batch = commands(config, period, clock, boot)
        start = time.perf_counter()
        command = np.array([(message.v, message.omega) for message in (decode("cmd", payload) for _, payload in batch)])  # type: ignore[attr-defined]
        for row in pose.tolist():
            encode_fields("world_pose", 0, 2, period, clock.wall_ns(), 0.0, row + [[]], boot, INSTANCE)
        for _ in range(STEPS):
            pose = integrate_unicycle(pose, command[:, 0], command[:, 1], config.run.dt)
        spent += time.perf_counter() - start
    return spent / periods


def publishers_round(config: FleetConfig, periods: int, clock: SystemClock) -> tuple[float, float]:
    """Seconds a publication of every pose: one publisher per vehicle, and the world's own (one call)."""
    world = WorldAgent(config, SilentBus(), clock, UnicyclePlant(config.actuator_limits), instance=INSTANCE)
    run = config.run.name
    one_each = [LinkPublisher(world.bus, keys.world_pose(run, name), "world_pose", world.pose_out.sender, clock)
                for name in config.graph.vehicles]
    alone = together = 0.0
    for _ in range(periods):
        start = time.perf_counter()
        for publisher, row in zip(one_each, world.pose.tolist()):
            publisher.send(world.t, row + [[]])
        middle = time.perf_counter()
        world.pose_out.send(world.t, [row + [[]] for row in world.pose.tolist()])
        together += time.perf_counter() - middle
        alone += middle - start
    return alone / periods, together / periods


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--vehicles", type=int, default=100)
    parser.add_argument("--periods", type=int, default=1000)
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args()
    config = parse_config(tree_config_data(args.vehicles, dt=0.01))
    clock = SystemClock()
    world_round(config, 50, clock)  # warm: imports, first-use paths
    worlds, baselines, alone, together = [], [], [], []
    for _ in range(args.rounds):  # in turns, so that the machine's drift falls on each alike
        worlds.append(world_round(config, args.periods, clock))
        baselines.append(baseline_round(config, args.periods, clock))
        one_each, one_call = publishers_round(config, args.periods, clock)
        alone.append(one_each)
        together.append(one_call)
    world, baseline = statistics.median(worlds), statistics.median(baselines)
    ratios = [w / b for w, b in zip(worlds, baselines)]
    pub_ratios = [a / t for a, t in zip(alone, together)]
    print(f"N = {args.vehicles}, a control period (a command of every vehicle, {STEPS} steps, a pose of every vehicle), "
          f"medians of {args.rounds} rounds:")
    print(f"  the world's own work  {world * 1e6:8.0f} us")
    print(f"  the messages' baseline {baseline * 1e6:7.0f} us   ratio {statistics.median(ratios):.2f} (rounds {', '.join(f'{r:.2f}' for r in ratios)})")
    print(f"  poses, one publisher per vehicle {statistics.median(alone) * 1e6:6.0f} us, the world's one call "
          f"{statistics.median(together) * 1e6:6.0f} us: {statistics.median(pub_ratios):.2f}x")
    print(json.dumps({
        "vehicles": args.vehicles, "world_us_per_period": world * 1e6, "baseline_us_per_period": baseline * 1e6,
        "world_over_baseline": statistics.median(ratios), "poses_one_each_us": statistics.median(alone) * 1e6,
        "poses_one_call_us": statistics.median(together) * 1e6, "one_each_over_one_call": statistics.median(pub_ratios),
    }))


if __name__ == "__main__":
    main()
