"""``fleet agent ROLE``: one process of the distributed runtime on a real Zenoh bus.

Every process ends by itself: when the world announces the end of the run,
on SIGINT/SIGTERM (within :data:`agents.common.STOP_DEADLINE` s), and, when
``fleet up`` started it, when the launcher is gone.

Run instance: ``fleet up`` gives all its processes one ``--instance``. A
process started by hand without one takes the instance of the first world it
hears (the world makes one up), so two runs of the same name never mix.
"""

from __future__ import annotations

import secrets
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from agents import bridge, recorder, reference, vehicle, world
from agents.common import FINISHED, RunWatch, Stop, die_with_launcher, stop_on_signals
from agents.scheduling import (
    check_nice,
    check_rt_priority,
    lower_priority,
    realtime_threads,
    use_realtime,
)
from bus import keys
from bus.base import Bus
from bus.clock import Clock, SystemClock
from bus.codec import decode
from bus.messages import WORLD_SYSID, Heartbeat
from fleet.config import FleetConfig
from fleet.config.mavlink import MavlinkPlantConfig
from fleet.config.ros2 import Ros2PlantConfig
from fleet.core.plant import Plant
from fleet.log import LogWriter

if TYPE_CHECKING:  # only a process under [ros2] loads the ROS 2 type store, only a bridge pymavlink
    from bus.mavlink.autopilot import Autopilot
    from bus.ros2.node import Node

ROLES = ("world", "reference", "vehicle", "recorder", "foxglove", "bridge")
VIEW_NICENESS = 10  # the foxglove process's nice increment


@dataclass(frozen=True)
class RoleResult:
    """How a process ended: exit code (0 fine, 1 it never did its job) and a summary line."""

    code: int
    summary: str


def new_instance() -> int:
    """A fresh run instance id (non-zero; 0 is the simulator's)."""
    return secrets.randbits(62) + 1


def adopt_instance(bus: Bus, run: str, clock: Clock, stop: Stop, timeout: float) -> int | None:
    """The instance of the first running world heard on `bus` within `timeout` s, else None."""
    found: list[int] = []

    def on_heartbeat(key: str, payload: bytes) -> None:
        try:
            message = decode("heartbeat", payload)
        except ValueError:
            return
        if isinstance(message, Heartbeat) and message.header.sysid == WORLD_SYSID and message.status != FINISHED:
            found.append(message.header.instance)

    bus.subscribe(keys.heartbeat(run, keys.WORLD), on_heartbeat)
    deadline = clock.monotonic() + timeout
    while not found and not stop.is_set() and clock.monotonic() < deadline:
        stop.wait(0.05)
    return found[0] if found else None


# where each role's bus callbacks run (see ZenohBus): a vehicle on Zenoh's own thread (no hand-off); the
# recorder from a queue that Zenoh fills without the GIL (a stalled write loses nothing); the others on a
# Python thread per subscription
ROLE_CALLBACKS = {"vehicle": "transport", "recorder": "queue"}


@dataclass(frozen=True)
class ProcessParts:
    """What a process is made of, built for it by :mod:`fleet.wiring` from the run's config.

    Attributes
    ----------
    open_bus : callable
        ``open_bus(callbacks)`` opens a session on the run's transport, its
        subscribers' callbacks run as `callbacks` says (see :data:`ROLE_CALLBACKS`).
    plant : callable
        ``plant(bus, ros2_node, clock, instance, speed)``: what the world moves the vehicles with (ROS 2 robots
        through its node, MAVLink vehicles through their bridges on its bus, at the run's speed).
    ros2_node : callable
        ``ros2_node(bus, wall_ns, name)``: the process's ROS 2 node on its bus (None without ``[ros2]``).
    open_log : callable
        ``open_log(path)``: the recorder's log writer at `path`.
    autopilot : callable
        ``autopilot(vehicle, clock, tlog, speed)``: a bridge's link to the autopilot of MAVLink vehicle
        `vehicle`, its telemetry log at `tlog`, the autopilot's clock `speed` times the wall clock's.
    """

    open_bus: Callable[[str], Bus]
    plant: Callable[[Bus, Node | None, Clock, int, float], Plant]
    ros2_node: Callable[[Bus, Callable[[], int], str], Node | None]
    open_log: Callable[[str | Path], LogWriter]
    autopilot: Callable[[str, Clock, Path | None, float], Autopilot] | None = None


def run_role(
    role: str,
    config: FleetConfig,
    parts: ProcessParts,
    vehicle_name: str | None = None,
    out: str | Path = "run.mcap",
    speed: float = 1.0,
    start_timeout: float = 30.0,
    wait_for_recorder: bool = False,
    instance: int | None = None,
    clock_offset: float = 0.0,
    foxglove_address: tuple[str, int] | None = None,
    nice: int = 0,
    rt_priority: int = 0,
) -> RoleResult:
    """Open the bus, run `role` until the run ends (``run.duration`` of `config`) or a signal stops it.

    `nice` (0 to 19) lowers this process's CPU priority by that much, before
    any thread starts: ``fleet up --vehicle-nice`` gives it to the vehicles, so
    that on an overloaded machine the world, the router and the recorder, which
    every vehicle depends on, still get the CPU they need. `rt_priority` (1 to
    99; 0: none) runs it as ``SCHED_FIFO`` at that priority instead, Zenoh's
    threads included (``fleet up --world-rt-priority``; it needs a privilege,
    see :mod:`agents.scheduling`).

    Raises ValueError for a bad role or vehicle, :class:`bus.base.BusError`
    when the bus cannot be opened.
    """
    if role not in ROLES:
        raise ValueError(f"unknown role '{role}' (roles: {', '.join(ROLES)})")
    check_nice(nice, "--nice")
    if rt_priority:
        if nice:
            raise ValueError("--nice and --rt-priority exclude each other")
        check_rt_priority(rt_priority, "--rt-priority")
    if role == "vehicle" and vehicle_name not in config.graph.vehicles:
        given = "none was given" if vehicle_name is None else f"got '{vehicle_name}'"
        raise ValueError(f"--vehicle must name a vehicle of the config ({', '.join(config.graph.vehicles)}); {given}")
    if role == "bridge" and vehicle_name not in config.mavlink_vehicles:
        given = "none was given" if vehicle_name is None else f"got '{vehicle_name}'"
        raise ValueError(f"--vehicle must name a MAVLink vehicle of the config ({', '.join(config.mavlink_vehicles) or 'it has none'}); "
                         f"{given}")
    if nice > 0 and role != "foxglove":
        lower_priority(nice)
    if rt_priority:
        use_realtime(rt_priority)  # before the bus opens: Zenoh's threads inherit it
    stop = stop_on_signals()
    die_with_launcher()
    clock = SystemClock(clock_offset)  # shifted only in tests of clocks that disagree
    run = config.run.name
    with parts.open_bus(ROLE_CALLBACKS.get(role, "thread")) as bus:
        node_name = {"world": "world", "vehicle": str(vehicle_name), "reference": config.reference.name}.get(role, role)
        # a bridge is no ROS 2 node: its vehicle's process is (and several bridges would share one name)
        ros2 = parts.ros2_node(bus, clock.wall_ns, node_name) if role != "bridge" else None
        if role == "world":
            world_instance = new_instance() if instance is None else instance
            plant = parts.plant(bus, ros2, clock, world_instance, speed)
            stats = world.run(config, bus, clock, plant, stop, speed=speed, start_timeout=start_timeout,
                              wait_for_recorder=wait_for_recorder, instance=world_instance, ros2=ros2)
            summary = f"world: {stats.ticks} ticks, {stats.late_ticks} late, max lag {stats.max_lag * 1e3:.1f} ms, {stats.stopped_events} stops"
            if stats.never_reported:
                return RoleResult(1, _never_reported(config, stats.never_reported, start_timeout))
            if rt_priority:
                fifo, threads, own = realtime_threads()
                summary += f", SCHED_FIFO priority {own} on {fifo} of its {threads} threads"
            if stats.never_heard and not stop.is_set():
                return RoleResult(1, f"{summary}; never heard {', '.join(stats.never_heard)} deciding (no command, "
                                     "or only waiting for leaders)")
            return RoleResult(0, summary)
        view = None
        if role == "foxglove":
            from agents import (
                foxglove_view,  # only this process serves Foxglove: the others never load the SDK's server
            )

            host, port = foxglove_address if foxglove_address is not None else (foxglove_view.DEFAULT_HOST, foxglove_view.DEFAULT_PORT)
            # listening before the run starts, at full priority (on a loaded machine a niced start can miss a short
            # run); then the live view is best effort: it takes the CPU the fleet leaves
            view = foxglove_view.FoxgloveView(config, bus, clock, host, port,
                                              instance=foxglove_view.NO_INSTANCE if instance is None else instance, ros2=ros2)
            lower_priority(VIEW_NICENESS)
        if instance is None:
            instance = adopt_instance(bus, run, clock, stop, start_timeout)
            if instance is None:
                if view is not None:
                    view.close()
                code = 0 if stop.is_set() else 1
                who = f"vehicle {vehicle_name}" if role == "vehicle" else role
                return RoleResult(code, f"{who}: never heard a world of run '{run}' within {start_timeout:g} s")
        if role == "bridge":
            if parts.autopilot is None:
                raise ValueError("a bridge needs an autopilot link (ProcessParts.autopilot)")
            name = str(vehicle_name)
            link = parts.autopilot(name, clock, None if out is None else _tlog_beside(out, name), speed)
            outcome = bridge.BridgeAgent(config, name, bus, clock, link, instance, speed, wait_for_recorder, start_timeout).run(stop)
            return RoleResult(outcome.code, outcome.summary)
        if role == "reference":
            agent = reference.ReferenceAgent(config, bus, clock, instance, ros2)
            ticks = agent.run(stop)
            if ticks == 0 and not stop.is_set() and _failed(agent.watch):
                return RoleResult(1, f"reference: never heard the world's clock ({agent.ended or 'stopped'})")
            return RoleResult(0, f"reference: {ticks} ticks ({agent.ended or 'stopped'})")
        if view is not None:
            shown = foxglove_view.run(config, bus, clock, stop, instance=instance, view=view)
            return RoleResult(0, f"foxglove: served {shown.served} messages and {shown.scenes} scenes at ws://{host}:{view.port}")
        if role == "recorder":
            rec = recorder.RecorderAgent(config, bus, clock, parts.open_log(out), instance=instance, ros2=ros2)
            recorded = rec.run(stop)
            return RoleResult(0, f"recorder: {recorded.written} messages to {out} ({rec.ended or 'stopped'})")
        car = vehicle.VehicleAgent(config, str(vehicle_name), bus, clock, speed, instance, ros2)
        result = car.run(stop, start_timeout)
        ended = car.ended or "stopped"
        if result.decisions == 0 and not stop.is_set() and _failed(car.watch):
            missing = car.controller.missing()
            why = f"never heard its leaders {', '.join(missing)}" if missing else "never decided"
            if car.receivers[keys.world_pose(run, str(vehicle_name))][0].accepted == 0:
                why = "never heard the world"
            return RoleResult(1, f"vehicle {vehicle_name}: {why} ({ended})")
        return RoleResult(0, f"vehicle {vehicle_name}: {result.decisions} decisions, {result.waits} waits for leaders ({ended})")


def _tlog_beside(log: str | Path, vehicle: str) -> Path:
    """The bridge's telemetry log beside the run's log: ``NAME.VEHICLE.tlog``."""
    log = Path(log)
    return log.with_name(f"{log.stem}.{vehicle}.tlog")


def _never_reported(config: FleetConfig, names: list[str], start_timeout: float) -> str:
    """The world's one line for real vehicles it never heard before its start: no run."""
    plants = {v.name: v.plant for v in config.vehicles}
    robots = ", ".join(f"{name} on {plant.topics(name)[1]}" for name in names if isinstance(plant := plants[name], Ros2PlantConfig))
    autopilots = ", ".join(f"{name} at {plant.url}" for name in names if isinstance(plant := plants[name], MavlinkPlantConfig))
    heard, hints = [], []
    if robots:
        heard.append(f"the ROS 2 robots' poses ({robots})")
        hints.append("is the robot's driver up, on the domain and router of [ros2] and bus.connect?")
    if autopilots:
        heard.append(f"the MAVLink vehicles armed in GUIDED ({autopilots})")
        hints.append("each bridge's log says what its autopilot did or refused")
    return f"world: never heard {' nor '.join(heard)} within {start_timeout:g} s: the run did not start ({'; '.join(hints)})"


def _failed(watch: RunWatch) -> bool:
    """A process that did nothing failed if the world ran without it or was never heard;
    not when the run ended before it started."""
    return watch.ran or watch.heard_at is None
