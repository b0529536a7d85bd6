"""Replaying a log: re-execute every decision offline, or put the log back on a bus.

``check`` feeds each vehicle's controller exactly the inputs its decision
records name (its world pose by seq, each leader's pose and refvel by seq, all
read from the log) and compares the commands it computes with the ones the
vehicle sent. The log alone reproduces every decision: the deviation is zero.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

from bus import keys
from bus.base import Bus, key_matches
from bus.messages import DecisionRecord, Message, Pose, RefVel, WorldPose
from fleet.log import open_reader
from fleet.sim.controller import VehicleController


@dataclass
class VehicleCheck:
    """How one vehicle's recorded decisions compare with their re-execution."""

    name: str
    decisions: int = 0
    checked: int = 0
    waiting: int = 0
    missing_inputs: int = 0
    max_dv: float = 0.0
    max_domega: float = 0.0
    max_state_gap: float = 0.0  # re-executed estimator state vs the next record's starting state
    modes: dict[str, int] = field(default_factory=dict)

    @property
    def max_deviation(self) -> float:
        return max(self.max_dv, self.max_domega, self.max_state_gap)


def check(path: str | Path) -> list[VehicleCheck]:
    """Re-execute every vehicle's decisions from the log at `path`.

    A vehicle that restarted has one run of decisions per incarnation
    (header ``boot``), each numbered from 0; samples are found by their
    sender's (boot, seq), so the incarnations never mix.
    """
    config = open_reader(path).config()
    vehicles = config.graph.vehicles
    decisions: dict[str, list[DecisionRecord]] = {v: [] for v in vehicles}
    world: dict[str, dict[int, WorldPose]] = {v: {} for v in vehicles}
    poses: dict[str, dict[tuple[int, int], Pose]] = {}
    refvels: dict[str, dict[tuple[int, int], RefVel]] = {}
    for record in open_reader(path).records():
        message: Message = record.message
        header = message.header
        if isinstance(message, DecisionRecord) and record.vehicle in decisions:
            decisions[record.vehicle].append(message)
        elif isinstance(message, WorldPose) and record.vehicle in world:
            world[record.vehicle][header.seq] = message
        elif isinstance(message, Pose):  # (world measurements are WorldPose, not Pose)
            poses.setdefault(record.vehicle or "", {})[(header.boot, header.seq)] = message
        elif isinstance(message, RefVel):
            refvels.setdefault(record.vehicle or "", {})[(header.boot, header.seq)] = message
    results = []
    for name in vehicles:
        result = VehicleCheck(name)
        controller = VehicleController(config, name)
        after: tuple[tuple[int, int], tuple[tuple[float, float], tuple[float, float], float]] | None = None  # (boot, seq), state
        boot: int | None = None
        previous_command = (0.0, 0.0)  # what the vehicle sent at its previous decision (the limits' rates start from it)
        for rec in sorted(decisions[name], key=lambda d: (d.header.boot, d.header.seq)):
            if boot is not None and boot != rec.header.boot:
                # a new incarnation: a fresh controller, as the restarted process had
                controller, after, previous_command = VehicleController(config, name), None, (0.0, 0.0)
            boot = rec.header.boot
            prior = previous_command
            if rec.mode != "wait":  # a waiting vehicle's controller keeps its last command
                previous_command = (rec.v, rec.omega)
            result.decisions += 1
            start_state = None
            if rec.estimate is not None and rec.estimate_rate is not None and rec.estimate_t is not None:
                start_state = (tuple(rec.estimate), tuple(rec.estimate_rate), rec.estimate_t)
            if start_state is not None and after is not None and after[0] == (rec.header.boot, rec.header.seq - 1):
                # the estimator evolved from the previous decision exactly as re-executed
                gap = max(abs(a - b) for a, b in zip(_flat(after[1]), _flat(start_state)))  # type: ignore[arg-type]
                result.max_state_gap = max(result.max_state_gap, gap)
            after = None
            result.modes[rec.mode] = result.modes.get(rec.mode, 0) + 1
            if rec.mode == "wait":
                result.waiting += 1
                continue
            measurement = world[name].get(rec.world_seq)
            inputs = [(u.leader, poses.get(u.leader, {}).get((u.boot, u.pose_seq)), refvels.get(u.leader, {}).get((u.boot, u.refvel_seq)))
                      for u in rec.used]
            if measurement is None or any(p is None or r is None for _, p, r in inputs):
                result.missing_inputs += 1
                continue
            for leader, pose, refvel in inputs:
                controller.on_leader_pose(leader, pose)  # type: ignore[arg-type]
                controller.on_leader_refvel(leader, refvel)  # type: ignore[arg-type]
            if start_state is not None:  # else (older logs) the state carries over from the last decision
                controller.set_estimator_state(*start_state)  # type: ignore[arg-type]
            controller.set_previous_command(prior)
            decision = controller.on_world_pose(measurement)
            after = ((rec.header.boot, rec.header.seq), controller.estimator_state())
            if decision is None:
                result.missing_inputs += 1
                continue
            result.checked += 1
            result.max_dv = max(result.max_dv, abs(decision.command[0] - rec.v))
            result.max_domega = max(result.max_domega, abs(decision.command[1] - rec.omega))
        results.append(result)
    return results


def _flat(state: tuple[tuple[float, float], tuple[float, float], float]) -> list[float]:
    return [*state[0], *state[1], state[2]]


def republish(
    path: str | Path,
    bus: Bus,
    speed: float = 1.0,
    topics: Iterable[str] = (),
    sleep: Callable[[float], None] = time.sleep,
    clock: Callable[[], float] = time.monotonic,
    start: float = 0.0,
    loop: bool = False,
    paused: Callable[[], bool] = lambda: False,
    stop: Callable[[], bool] = lambda: False,
) -> int:
    """Publish the log's messages on `bus` with their recorded timing (log time), like
    ``ros2 bag play``; `topics` are key expressions (``*``, ``**``) to keep. Returns the count.

    `start` skips the log's first seconds (log time from its first message); `loop` starts again at `start` after
    the last message, until `stop()`; while `paused()` nothing is published and the log's clock stands still.
    The world's heartbeats always go along: agents started against the replay
    take the run's instance from them, and end with the replayed run.
    """
    if not speed > 0:
        raise ValueError(f"speed must be > 0, got {speed}")
    if not start >= 0:
        raise ValueError(f"start must be >= 0, got {start}")
    patterns = list(topics)
    if patterns:
        patterns.append(keys.heartbeat(open_reader(path).config().run.name, keys.WORLD))
    count = 0
    while True:
        first_log: int | None = None
        start_log: int | None = None
        start_wall = clock()
        for topic, payload, log_time, _publish_time in open_reader(path).raw():
            if keys.is_foxglove(topic):  # Foxglove's own channels are for Foxglove, not the bus (fleet replay --foxglove)
                continue
            if patterns and not any(key_matches(p, topic) for p in patterns):
                continue
            if first_log is None:
                first_log = log_time
            if log_time < first_log + start * 1e9:
                continue
            if start_log is None:
                start_log = log_time
            while paused() and not stop():  # the log's clock stands still: the wait shifts the schedule
                held = clock()
                sleep(0.05)
                start_wall += clock() - held
            if stop():
                return count
            ahead = start_wall + (log_time - start_log) / 1e9 / speed - clock()
            if ahead > 0:
                sleep(ahead)
            bus.publish(topic, payload)
            count += 1
        if not loop or stop() or start_log is None:
            return count
