"""The one place a run is assembled from its config.

Every concrete object a run is made of is built here, from the config and
the command line's choices, through a small interface; the modules that use
them receive them and never build one:

- the tracking law (:class:`fleet.core.laws.Law`), from ``[controller].tracking``;
- the vehicles' plant (:class:`fleet.core.plant.Plant`): the world's simulated unicycles, ROS 2 robots, and
  MAVLink autopilots behind their bridges;
- a MAVLink vehicle's autopilot link (:class:`bus.mavlink.autopilot.Autopilot`, pymavlink), for its bridge;
- the bus (:class:`bus.base.Bus`), from the run's transport settings (Zenoh today);
- the log writer and reader (:class:`fleet.log.LogWriter`, :class:`fleet.log.LogReader`), MCAP today;
- a study's runner (:class:`fleet.study.runners.Runner`: serial, or Dask) and its results' writer (Parquet).

A new law, plant, transport or log format is one module and one registration
in its package's registry; this module picks among them.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from bus.settings import EPHEMERAL_ANY, EPHEMERAL_LOOPBACK, BusSettings, is_loopback
from fleet.config import BusConfig, FleetConfig
from fleet.config.ros2 import Ros2PlantConfig
from fleet.core.laws import Law, law_named
from fleet.core.names import bridge_name
from fleet.core.plant import Plant, RowsPlant, UnicyclePlant

if TYPE_CHECKING:  # imported where used: a vehicle process loads neither zenoh's session nor the log writer's SDK early
    import pyarrow as pa

    from bus.base import Bus
    from bus.clock import Clock
    from bus.mavlink.autopilot import Autopilot
    from bus.ros2.node import Node
    from fleet.log import LogReader, LogWriter
    from fleet.study.results import ResultsWriter
    from fleet.study.runners import Runner

CALLBACK_STYLES = ("thread", "transport", "queue")  # where a bus runs its subscribers' callbacks (see bus.zenoh_bus)


def law(config: FleetConfig) -> Law:
    """The tracking law of ``[controller].tracking``."""
    return law_named(config.controller.tracking)


class NeedsRobots(ValueError):
    """A config with robots or autopilots asked for a plant where there is no world to drive them (``fleet sim``)."""


def plant(config: FleetConfig, bus: Bus | None = None, ros2_node: Node | None = None, clock: Clock | None = None,
          instance: int = 0, speed: float = 1.0) -> Plant:
    """What moves the fleet's vehicles: unicycles within their actuator limits (the world's and the simulator's),
    the ROS 2 robots of ``plant.kind = "ros2"`` through the world's ROS 2 node, and the MAVLink vehicles of
    ``plant.kind = "mavlink"`` through their bridges on the world's `bus`, at the run's `speed` (a mixed fleet:
    each plant its own rows).

    Raises :class:`NeedsRobots` when the config has robots or autopilots and no world's bus, node and clock are given.
    """
    robots, autopilots = config.ros2_robots, config.mavlink_vehicles
    if not robots and not autopilots:
        return UnicyclePlant(config.actuator_limits)
    if clock is None or (robots and ros2_node is None) or (autopilots and bus is None):
        kinds = " and ".join(what for what, names in (("ROS 2 robots (plant kind \"ros2\")", robots),
                                                      ("MAVLink vehicles (plant kind \"mavlink\")", autopilots)) if names)
        raise NeedsRobots(f"{', '.join(robots + autopilots)}: {kinds} move in real time, driven by the world of fleet up: "
                          "run the config with fleet up (or fleet sitl)")
    parts: list[tuple[list[int], Plant]] = []
    if robots:
        parts.append(_ros2_part(config, ros2_node, clock))  # type: ignore[arg-type]  # checked above
    if autopilots:
        parts.append(_mavlink_part(config, bus, clock, instance, speed))  # type: ignore[arg-type]  # checked above
    simulated = [i for i, vehicle in enumerate(config.vehicles) if vehicle.plant.kind == "unicycle"]
    if simulated:
        limits = config.actuator_limits
        parts.append((simulated, UnicyclePlant(limits.rows(simulated) if limits is not None else None)))
    return RowsPlant(parts)


def _ros2_part(config: FleetConfig, ros2_node: Node, clock: Clock) -> tuple[list[int], Plant]:
    from bus.ros2.robots import Robot, Ros2Robots  # here: only a world with robots loads the ROS 2 type store

    driven = [i for i, vehicle in enumerate(config.vehicles) if vehicle.plant.kind == "ros2"]
    links = []
    for i in driven:
        vehicle = config.vehicles[i]
        settings = vehicle.plant
        if not isinstance(settings, Ros2PlantConfig):  # the kind says it is; for the type checker
            raise TypeError(f"{vehicle.name}: plant {settings!r}")
        cmd_vel, pose_topic = settings.topics(vehicle.name)
        links.append(Robot(vehicle.name, cmd_vel, pose_topic, settings.source, settings.offset, settings.stale_after))
    return driven, Ros2Robots(ros2_node, links, clock.monotonic)


def _mavlink_part(config: FleetConfig, bus: Bus, clock: Clock, instance: int, speed: float) -> tuple[list[int], Plant]:
    from bus.link import Sender
    from bus.mavlink.rovers import MavlinkRovers, Rover
    from bus.messages import COMPID_WORLD, WORLD_SYSID

    driven = [i for i, vehicle in enumerate(config.vehicles) if vehicle.plant.kind == "mavlink"]
    rovers = [Rover(config.vehicles[i].name, bridge_name(config.vehicles[i].name), config.sysids[config.vehicles[i].name],
                    config.mavlink_plant(config.vehicles[i].name).stale_after) for i in driven]
    sender = Sender(WORLD_SYSID, COMPID_WORLD, clock.wall_ns(), instance)
    return driven, MavlinkRovers(bus, config.run.name, rovers, clock, sender, speed)


def autopilot(config: FleetConfig, vehicle: str, clock: Clock, tlog: Path | None = None, speed: float = 1.0) -> Autopilot:
    """The link to the autopilot of MAVLink vehicle `vehicle` (pymavlink), for its bridge; not yet connected.

    Its waits run on `clock` (wall s), its timeouts in the autopilot's own time, which runs `speed` times the wall
    clock's (the run's speed: SITL's --speedup); `tlog` is where its telemetry log goes. With
    ``[mavlink].signing_keys`` it signs with the vehicle's key. ValueError for a vehicle that is not a MAVLink one
    or a key that is missing.
    """
    from bus.mavlink.autopilot import Autopilot

    settings, mavlink = config.mavlink_plant(vehicle), config.mavlink
    if mavlink is None:  # the config's check makes sure it is there; for the type checker
        raise ValueError("plant kind \"mavlink\" needs a [mavlink] table")
    signing_key = None
    if mavlink.signing_keys is not None:
        from fleet.deploy.secrets import signing_key as read_key

        signing_key = read_key(Path(mavlink.signing_keys), vehicle)
    return Autopilot(settings.url, (settings.sysid, settings.compid), (mavlink.system_id, mavlink.component_id), mavlink.origin,
                     clock.monotonic, link_timeout=mavlink.link_timeout, tlog=tlog, signing_key=signing_key, baud=settings.baud,
                     speed=speed)


def ros2_node(config: FleetConfig, bus: Bus, wall_ns: Callable[[], int], name: str) -> Node | None:
    """The process `name`'s ROS 2 node on `bus` under ``[ros2]`` (None without the table); one per process."""
    if config.ros2 is None:
        return None
    from bus.ros2.node import Node

    return Node(bus, config.ros2.domain_id, name, wall_ns)


def bus_settings(
    bus: BusConfig,
    role: str,
    connect: list[str] | tuple[str, ...] = (),
    listen: list[str] | tuple[str, ...] = (),
    hub: str | None = None,
) -> BusSettings:
    """Settings of a process of `role` under a config's ``[bus]`` table.

    Command-line ``connect``/``listen`` endpoints are added to the config's;
    ``hub`` overrides ``bus.hub``.

    - router: listens on the hub.
    - peer mode: the world listens on the hub; the others listen on an
      ephemeral port and connect to the hub (gossip builds the mesh). The
      port is on loopback for a loopback hub (nothing leaves the host), on
      every interface otherwise: peers on other hosts must reach it, since
      Zenoh peers do not relay between each other.
    - client mode: everyone connects to the hub, where a router runs.
    """
    hub = hub or bus.hub
    extra_connect = tuple(bus.connect) + tuple(connect)
    extra_listen = tuple(bus.listen) + tuple(listen)
    if role == "router":
        return BusSettings("router", (hub,) + extra_listen, extra_connect, bus.multicast)
    if bus.mode == "client":
        return BusSettings("client", (), (hub,) + extra_connect, bus.multicast)
    if role == "world":
        return BusSettings("peer", (hub,) + extra_listen, extra_connect, bus.multicast)
    ephemeral = EPHEMERAL_LOOPBACK if is_loopback(hub) else EPHEMERAL_ANY
    return BusSettings("peer", extra_listen or (ephemeral,), (hub,) + extra_connect, bus.multicast)


def open_bus(settings: BusSettings, callbacks: str = "thread") -> Bus:
    """A session on the run's transport (Zenoh), open; close it (or use it as a context manager) when done.

    Raises :class:`bus.base.BusError` when it cannot be opened, ValueError for an unknown `callbacks`.
    """
    if callbacks not in CALLBACK_STYLES:
        raise ValueError(f"callbacks must be one of {', '.join(CALLBACK_STYLES)}, got {callbacks!r}")
    from bus.zenoh_bus import (  # here: only processes that talk load zenoh
        ZenohBus,
        log_access_denials,
    )

    if settings.mode == "router" and settings.secured:
        log_access_denials()  # what the access-control list stops, where the operator looks: the router's log
    return ZenohBus(settings, callbacks=callbacks)


def log_writer(path: str | Path) -> LogWriter:
    """The run's log writer at `path` (MCAP), locked while it is written."""
    from fleet.log import open_writer

    return open_writer(path)


def log_reader(path: str | Path) -> LogReader:
    """The reader of the log at `path`."""
    from fleet.log import open_reader

    return open_reader(path)


def study_runner(workers: int | None, scheduler: str | None = None) -> Runner:
    """Where a study's runs go: this process for one worker, else a local Dask cluster of `workers`, or `scheduler`'s.

    Raises OSError or TimeoutError when the scheduler cannot be reached.
    """
    if scheduler is None and (workers or 1) <= 1:
        from fleet.study.runners import SerialRunner

        return SerialRunner()
    from fleet.study.dask_runner import DaskRunner

    return DaskRunner(workers=None if scheduler else workers, scheduler=scheduler)


def results_writer(path: Path, schema: pa.Schema, resume: bool = False, force: bool = False) -> ResultsWriter:
    """A study's results file (Parquet, streamed in parts; :class:`fleet.study.results.ResultsError` for one that is there)."""
    from fleet.study.results import ResultsWriter

    return ResultsWriter(path, schema, resume=resume, force=force)
