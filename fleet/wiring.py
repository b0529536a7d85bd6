"""The one place a run is assembled from its config.

Every concrete object a run is made of is built here, from the config and
the command line's choices, through a small interface; the modules that use
them receive them and never build one:

- the tracking law (:class:`fleet.core.laws.Law`), from ``[controller].tracking``;
- the vehicles' plant (:class:`fleet.core.plant.Plant`): the world's simulated unicycles, and ROS 2 robots;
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
from fleet.core.plant import Plant, RowsPlant, UnicyclePlant

if TYPE_CHECKING:  # imported where used: a vehicle process loads neither zenoh's session nor the log writer's SDK early
    import pyarrow as pa

    from bus.base import Bus
    from bus.ros2.node import Node
    from fleet.log import LogReader, LogWriter
    from fleet.study.results import ResultsWriter
    from fleet.study.runners import Runner

CALLBACK_STYLES = ("thread", "transport", "queue")  # where a bus runs its subscribers' callbacks (see bus.zenoh_bus)


def law(config: FleetConfig) -> Law:
    """The tracking law of ``[controller].tracking``."""
    return law_named(config.controller.tracking)


class NeedsRobots(ValueError):
    """A config with ROS 2 robots asked for a plant where there is no world to drive them (``fleet sim``)."""


def plant(config: FleetConfig, ros2_node: Node | None = None, monotonic: Callable[[], float] | None = None) -> Plant:
    """What moves the fleet's vehicles: unicycles within their actuator limits (the world's and the simulator's),
    and the ROS 2 robots of ``plant.kind = "ros2"`` through the world's ROS 2 node and clock (a mixed fleet: each
    plant its own rows).

    Raises :class:`NeedsRobots` when the config has robots and no node is given.
    """
    robots = config.ros2_robots
    if not robots:
        return UnicyclePlant(config.actuator_limits)
    if ros2_node is None or monotonic is None:
        raise NeedsRobots(f"{', '.join(robots)}: ROS 2 robots (plant kind \"ros2\") move in real time, driven by the world "
                          "of fleet up: run the config with fleet up --speed 1")
    from bus.ros2.robots import Robot, Ros2Robots  # here: only a world with robots loads the ROS 2 type store

    simulated = [i for i, vehicle in enumerate(config.vehicles) if vehicle.plant.kind == "unicycle"]
    driven = [i for i, vehicle in enumerate(config.vehicles) if vehicle.plant.kind == "ros2"]
    links = []
    for i in driven:
        vehicle = config.vehicles[i]
        settings = vehicle.plant
        if not isinstance(settings, Ros2PlantConfig):  # the kind says it is; for the type checker
            raise TypeError(f"{vehicle.name}: plant {settings!r}")
        cmd_vel, pose_topic = settings.topics(vehicle.name)
        links.append(Robot(vehicle.name, cmd_vel, pose_topic, settings.source, settings.offset, settings.stale_after))
    limits = config.actuator_limits
    parts: list[tuple[list[int], Plant]] = [(driven, Ros2Robots(ros2_node, links, monotonic))]
    if simulated:
        parts.append((simulated, UnicyclePlant(limits.rows(simulated) if limits is not None else None)))
    return RowsPlant(parts)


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
