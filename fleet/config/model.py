"""The config's tables as pydantic models: :class:`FleetConfig` and what it holds."""

from __future__ import annotations

import re
from dataclasses import replace
from functools import cached_property
from typing import Annotated, Literal, Optional, Union

import numpy as np
from pydantic import (
    ConfigDict,
    Field,
    field_validator,
    model_validator,
)

from fleet.config.fields import Finite, Flag, Fraction, Integer, Name, NonNegative, Positive, Strict, Vec2, VertexName
from fleet.config.mavlink import MavlinkConfig, MavlinkPlantConfig
from fleet.config.plants import PlantConfig
from fleet.config.ros2 import Ros2Config, UnicyclePlantConfig
from fleet.core.control import Coupling
from fleet.core.decision import FailsafeParams
from fleet.core.estimators import Estimator
from fleet.core.graph import Edge, FormationGraph, GraphError
from fleet.core.laws import LawParams, law_named
from fleet.core.limits import ActuatorLimits
from fleet.core.links import FaultParams
from fleet.core.names import BRIDGE_SUFFIX, LINK_PATTERN, ROS_NAME_PATTERN
from fleet.core.reference import Circle, Line, Reference, Sine, Waypoints
from fleet.core.safety import SafetyParams


class RunConfig(Strict):
    name: Name = "fleet"
    duration: Positive = 60.0
    dt: Positive = 0.01
    log_rate: Positive = 10.0
    control_rate: Optional[Positive] = None  # Hz; default: every step (1 / dt)
    command_timeout: Positive = 0.5  # s of simulated time; the world stops a vehicle whose command is older
    leader_wait: Optional[NonNegative] = None  # s simulated; default half a control period
    divergence: Positive = 1000.0  # m: a formation error beyond this is a diverged run (fleet sim exits 1)

    @model_validator(mode="after")
    def _rates_fit(self) -> RunConfig:
        if self.log_rate * self.dt > 1.0 + 1e-9:
            raise ValueError(f"log_rate = {self.log_rate} Hz is faster than one sample per step (dt = {self.dt} s)")
        if self.dt > self.duration:
            raise ValueError(f"dt = {self.dt} s is longer than duration = {self.duration} s")
        if self.control_rate is not None:
            steps = 1.0 / (self.control_rate * self.dt)
            if steps < 1.0 - 1e-9 or abs(steps - round(steps)) > 1e-6:
                raise GraphError(
                    "run.control_rate",
                    f"{self.control_rate} Hz must divide the step rate 1 / dt = {1.0 / self.dt:g} Hz",
                )
        return self

    @property
    def steps(self) -> int:
        """World steps of the whole run."""
        return int(round(self.duration / self.dt))

    @property
    def log_every(self) -> int:
        """World steps per logged instant (the simulator's log)."""
        return max(1, int(round(1.0 / (self.log_rate * self.dt))))

    @property
    def control_every(self) -> int:
        """World steps per control tick."""
        return 1 if self.control_rate is None else int(round(1.0 / (self.control_rate * self.dt)))

    @property
    def control_period(self) -> float:
        """Seconds of simulated time between control ticks."""
        return self.control_every * self.dt

    @property
    def leader_wait_s(self) -> float:
        """Longest a vehicle waits for its leaders' samples of an instant, s simulated."""
        return 0.5 * self.control_period if self.leader_wait is None else self.leader_wait


ENDPOINT_PATTERN = r"^(tcp|udp|tls|quic|ws|unixsock-stream)/.+$"  # a Zenoh locator: PROTOCOL/ADDRESS
Endpoint = Annotated[str, Field(pattern=ENDPOINT_PATTERN)]


class BusConfig(Strict):
    """How the processes of ``fleet up`` reach each other over Zenoh.

    Peers (default): the world listens on ``hub``; every other process listens
    on an ephemeral loopback port and connects to the hub, and gossip makes
    the mesh. Clients: a router (``fleet router``) listens on ``hub``.
    """

    mode: Literal["peer", "client"] = "peer"
    hub: Endpoint = "tcp/127.0.0.1:7447"
    multicast: Flag = False
    listen: list[Endpoint] = []
    connect: list[Endpoint] = []


class _ReferenceBase(Strict):
    name: VertexName = "r"
    sysid: Integer | None = Field(default=None, ge=1, le=65535)


class CircleReference(_ReferenceBase):
    kind: Literal["circle"]
    center: Vec2 = (0.0, 0.0)
    radius: Positive
    rate: Finite
    phase: Finite = 0.0

    @field_validator("rate")
    @classmethod
    def _nonzero(cls, rate: float) -> float:
        if rate == 0:
            raise ValueError("must be non-zero: v_r = radius * |rate| would be 0")
        return rate

    def build(self) -> Reference:
        return Circle(self.center, self.radius, self.rate, self.phase)


class SineReference(_ReferenceBase):
    kind: Literal["sine"]
    origin: Vec2 = (0.0, 0.0)
    speed: Finite = 1.0
    amplitude: Finite = 1.0
    frequency: Finite = 1.0

    @field_validator("speed")
    @classmethod
    def _nonzero(cls, speed: float) -> float:
        if speed == 0:
            raise ValueError("must be non-zero: v_r would be 0 where the slope is 0")
        return speed

    def build(self) -> Reference:
        return Sine(self.origin, self.speed, self.amplitude, self.frequency)


class LineReference(_ReferenceBase):
    kind: Literal["line"]
    start: Vec2 = (0.0, 0.0)
    heading: Finite = 0.0
    speed: Positive

    def build(self) -> Reference:
        return Line(self.start, self.heading, self.speed)


class WaypointsReference(_ReferenceBase):
    kind: Literal["waypoints"]
    points: list[Vec2] = Field(min_length=2)
    speed: Positive
    closed: Flag = False

    @field_validator("points")
    @classmethod
    def _distinct(cls, points: list[tuple[float, float]]) -> list[tuple[float, float]]:
        for k in range(len(points) - 1):
            if points[k] == points[k + 1]:
                raise ValueError(f"points {k} and {k + 1} coincide")
        return points

    @model_validator(mode="after")
    def _closed_needs_three(self) -> WaypointsReference:
        if self.closed and len(self.points) < 3:
            raise GraphError("reference.points", "a closed waypoint path needs at least 3 points")
        return self

    def build(self) -> Reference:
        return Waypoints(self.points, self.speed, self.closed)


ReferenceConfig = Annotated[
    Union[CircleReference, SineReference, LineReference, WaypointsReference], Field(discriminator="kind")
]


class ControllerConfig(Strict):
    law: Literal["basic", "consensus"] = "consensus"
    tracking: str = "paper"  # a law of fleet.core.laws.LAWS; kanayama: needs v_r > 0, not omega_r persistently exciting
    c1: Positive = 1.0
    c2: Positive = 1.0
    c3: Positive = 1.0  # kanayama's cross-track gain, 1/m^2
    coupling: Coupling = Coupling.DIFFUSIVE
    estimator: Estimator = Estimator.FEEDFORWARD
    gamma: Positive = 1.0
    refvel0: Vec2 = (0.0, 0.0)
    # the tracking law's feedforward: the consensus estimate of (v_r, omega_r) (the paper), or each setpoint's own
    # motion from the leaders' published v, omega and rates; unset: "setpoint" if an edge has frame = "body"
    feedforward: Optional[Literal["estimate", "setpoint"]] = None

    @field_validator("tracking")
    @classmethod
    def _known_law(cls, tracking: str) -> str:
        law_named(tracking)  # ValueError naming the known laws
        return tracking


class VehicleLimitsConfig(Strict):
    """One vehicle's own actuator limits: each given field replaces the fleet's ``[limits]``."""

    v_max: Optional[Positive] = None  # m/s
    omega_max: Optional[Positive] = None  # rad/s
    accel_max: Optional[Positive] = None  # m/s^2
    alpha_max: Optional[Positive] = None  # rad/s^2


class LimitsConfig(Strict):
    """The fleet's actuator limits (:mod:`fleet.core.limits`): every command respects them, and so does the world."""

    v_max: Positive  # m/s: largest |v|
    omega_max: Positive  # rad/s: largest |omega|
    accel_max: Optional[Positive] = None  # m/s^2: largest |dv/dt|; unset: none
    alpha_max: Optional[Positive] = None  # rad/s^2: largest |domega/dt|; unset: none


class VehicleConfig(Strict):
    name: VertexName
    pose: tuple[Finite, Finite, Finite]
    sysid: Integer | None = Field(default=None, ge=1, le=65535)
    limits: Optional[VehicleLimitsConfig] = None
    plant: PlantConfig = UnicyclePlantConfig()


class ShareConfig(Strict):
    x: Fraction = 1.0
    y: Fraction = 1.0
    theta: Fraction = 1.0


class EdgeConfig(Strict):
    leader: str
    follower: str
    d: Vec2 = (0.0, 0.0)
    weight: Positive = 1.0
    share: ShareConfig = ShareConfig()
    frame: Literal["world", "body"] = "world"  # body: d in the leader's frame (x ahead, y left), turning with it


class LinksConfig(Strict):
    """How a vehicle watches and survives its links to its leaders (simulated seconds)."""

    link_timeout: Positive = 3.0  # no heartbeat and no data for this long: the link is lost
    on_leader_lost: Literal["predict", "stop"] = "predict"
    hold_s: Positive = 2.0  # predict: dead-reckon a leader at most this long, then stop
    max_age: Positive = 1.0  # a leader sample older than this is not used as it is
    delay_compensation: Flag = False  # extrapolate every sample by its age with the leader's v, omega
    future_tolerance: Positive = 2.0  # s of wall time; stamps further ahead are rejected

    @property
    def failsafe(self) -> FailsafeParams:
        """The decision pipeline's failsafe parameters."""
        return FailsafeParams(self.max_age, self.hold_s, self.on_leader_lost == "predict", self.delay_compensation)




class FaultConfig(Strict):
    """Faults injected where a follower receives a leader's messages (simulated time)."""

    link: Annotated[str, Field(pattern=LINK_PATTERN)]  # "leader->follower", either side may be "*"
    delay_ms: NonNegative = 0.0
    jitter_ms: NonNegative = 0.0
    drop: Fraction = 0.0
    blackout: list[tuple[Finite, Finite]] = []
    seed: Integer = 0

    @field_validator("blackout")
    @classmethod
    def _ordered(cls, blackout: list[tuple[float, float]]) -> list[tuple[float, float]]:
        for k, (start, end) in enumerate(blackout):
            if not end > start:
                raise ValueError(f"blackout {k}: end {end} must be after start {start}")
        return blackout

    @property
    def leader(self) -> str:
        return self.link.split("->")[0]

    @property
    def follower(self) -> str:
        return self.link.split("->")[1]

    def matches(self, leader: str, follower: str) -> bool:
        return self.leader in ("*", leader) and self.follower in ("*", follower)

    @property
    def params(self) -> FaultParams:
        """The link fault model's parameters."""
        return FaultParams(self.delay_ms, self.jitter_ms, self.drop, tuple(self.blackout), self.seed)


class SafetyConfig(Strict):
    """Collision avoidance (:mod:`fleet.core.safety`): every pair kept ``min_distance`` apart."""

    min_distance: Positive  # R, m
    sensing_range: Optional[Positive] = None  # m; default 4 (R + 2 lookahead)
    lookahead: Optional[Positive] = None  # m; default R / 4
    gain: Positive = 1.0  # alpha, 1/s

    @property
    def params(self) -> SafetyParams:
        lookahead = self.lookahead if self.lookahead is not None else self.min_distance / 4.0
        params = SafetyParams(self.min_distance, self.sensing_range or 0.0, lookahead, self.gain)
        if self.sensing_range is None:  # the default, from the filter's own barrier distance
            params = replace(params, sensing_range=4.0 * params.barrier_distance)
        return params

    @model_validator(mode="after")
    def _sees_far_enough(self) -> SafetyConfig:
        params = self.params
        if params.sensing_range <= params.barrier_distance:
            raise GraphError("safety.sensing_range", f"{params.sensing_range:g} m must exceed min_distance + 2 lookahead "
                             f"= {params.barrier_distance:g} m, or neighbours are seen only once too close")
        return self


class CheckConfig(Strict):
    """Settings of the persistence-of-excitation check (8)."""

    pe_window: Positive = 10.0
    pe_threshold: NonNegative = 1e-3


class FleetConfig(Strict):
    """A whole fleet: run settings, reference, controller, vehicles, graph."""

    model_config = ConfigDict(extra="forbid", frozen=True, ignored_types=(cached_property,))

    run: RunConfig = RunConfig()
    reference: ReferenceConfig
    controller: ControllerConfig = ControllerConfig()
    vehicles: list[VehicleConfig] = Field(min_length=1)
    edges: list[EdgeConfig] = Field(min_length=1)
    check: CheckConfig = CheckConfig()
    bus: BusConfig = BusConfig()
    links: LinksConfig = LinksConfig()
    faults: list[FaultConfig] = []
    safety: Optional[SafetyConfig] = None
    limits: Optional[LimitsConfig] = None
    ros2: Optional[Ros2Config] = None
    mavlink: Optional[MavlinkConfig] = None

    @model_validator(mode="after")
    def _consistent(self) -> FleetConfig:
        graph = self.graph  # raises GraphError naming the field
        robots = self.ros2_robots
        if robots and self.ros2 is None:
            raise GraphError("ros2", f"{', '.join(robots)}: plant kind \"ros2\" needs a [ros2] table (its domain_id is the robots')")
        if self.ros2 is not None:
            unfit = [name for name in graph.vertex_names if not re.match(ROS_NAME_PATTERN, name)]
            if unfit:
                raise GraphError("ros2", f"{', '.join(unfit)}: not ROS 2 names (letters, digits and '_', not starting with a "
                                         "digit), which [ros2] gives nodes and topics")
        self._check_mavlink()
        if self.controller.law == "basic":
            missing = [name for name in graph.vehicles if self.reference.name not in graph.leaders(name)]
            if missing:
                raise GraphError(
                    "controller.law",
                    f"basic FTC (13) needs an edge from the reference '{self.reference.name}' to every vehicle; "
                    f"missing for {', '.join(missing)} (use law = \"consensus\")",
                )
        if self.controller.feedforward == "estimate" and graph.has_body_frame:
            body = [e.label for e in graph.edges if e.frame == "body"]
            raise GraphError(
                "controller.feedforward",
                f"body-frame edges ({', '.join(body)}) move their followers' setpoints with the leaders' own motion, "
                "which the estimate of (v_r, omega_r) does not give: use feedforward = \"setpoint\" (or leave it unset)",
            )
        for k, fault in enumerate(self.faults):
            if fault.leader != "*" and fault.leader not in graph.vertex_names:
                raise GraphError(f"faults[{k}].link", f"unknown leader '{fault.leader}'")
            if fault.follower != "*" and fault.follower not in graph.vehicles:
                raise GraphError(f"faults[{k}].link", f"unknown follower '{fault.follower}'")
            if not any(fault.matches(e.leader, e.follower) for e in graph.edges):
                raise GraphError(f"faults[{k}].link", f"'{fault.link}' matches no edge of the graph")
        sysids = self.sysids
        if len(set(sysids.values())) != len(sysids):
            raise GraphError("vehicles[].sysid", f"sysids must be unique, got {sysids}")
        return self

    def _check_mavlink(self) -> None:
        autopilots = self.mavlink_vehicles
        if autopilots and self.mavlink is None:
            raise GraphError("mavlink", f"{', '.join(autopilots)}: plant kind \"mavlink\" needs a [mavlink] table (its origin is "
                                        "the frame every autopilot's position is placed in)")
        clashing = [name for name in self.graph.vertex_names if name.endswith(BRIDGE_SUFFIX)]
        if clashing and autopilots:
            raise GraphError("vehicles[].name", f"{', '.join(clashing)}: names ending in {BRIDGE_SUFFIX} are the bridges' of MAVLink vehicles")
        targets: dict[tuple[str, int], str] = {}
        for name in autopilots:
            plant = self.mavlink_plant(name)
            target = (plant.url, plant.sysid)
            if target in targets:
                raise GraphError("vehicles[].plant", f"{targets[target]} and {name} are the same autopilot ({plant.url}, sysid {plant.sysid})")
            targets[target] = name
        if self.mavlink is not None and self.mavlink.system_id in {self.mavlink_plant(name).sysid for name in autopilots}:
            raise GraphError("mavlink.system_id", f"{self.mavlink.system_id} is an autopilot's sysid: the bridges need their own")

    @property
    def real_vehicles(self) -> tuple[str, ...]:
        """The vehicles the simulator cannot move: ROS 2 robots and MAVLink autopilots, in vehicle order."""
        return tuple(v.name for v in self.vehicles if v.plant.kind != "unicycle")

    def real_vehicles_text(self) -> str:
        """The real vehicles in words, by kind: 'v1 are ROS 2 robots (plant kind "ros2") and v2 are MAVLink ...'."""
        kinds = (("ROS 2 robots", "ros2", self.ros2_robots), ("MAVLink vehicles", "mavlink", self.mavlink_vehicles))
        return " and ".join(f"{', '.join(names)} are {what} (plant kind \"{kind}\")" for what, kind, names in kinds if names)

    @property
    def mavlink_vehicles(self) -> tuple[str, ...]:
        """The vehicles that are MAVLink autopilots (``plant.kind = "mavlink"``), in vehicle order."""
        return tuple(v.name for v in self.vehicles if v.plant.kind == "mavlink")

    def mavlink_plant(self, vehicle: str) -> MavlinkPlantConfig:
        """The plant table of the MAVLink vehicle `vehicle` (ValueError for any other)."""
        for candidate in self.vehicles:
            if candidate.name == vehicle and isinstance(candidate.plant, MavlinkPlantConfig):
                return candidate.plant
        raise ValueError(f"{vehicle!r} is not a MAVLink vehicle of the config ({', '.join(self.mavlink_vehicles) or 'it has none'})")

    @property
    def ros2_robots(self) -> tuple[str, ...]:
        """The vehicles that are ROS 2 robots (``plant.kind = "ros2"``), in vehicle order."""
        return tuple(v.name for v in self.vehicles if v.plant.kind == "ros2")

    @cached_property
    def graph(self) -> FormationGraph:
        edges = [
            Edge(e.leader, e.follower, e.d, e.weight, (e.share.x, e.share.y, e.share.theta), e.frame) for e in self.edges
        ]
        return FormationGraph.build(self.reference.name, [v.name for v in self.vehicles], edges)

    @property
    def law(self) -> LawParams:
        """The decision pipeline's law parameters."""
        c = self.controller
        return LawParams(c.law, c.c1, c.c2, c.coupling, c.estimator, c.gamma, law_named(c.tracking), c.c3, self.feedforward)

    @property
    def feedforward(self) -> str:
        """``controller.feedforward``, or its default: ``"setpoint"`` with body-frame edges, else ``"estimate"``."""
        if self.controller.feedforward is not None:
            return self.controller.feedforward
        return "setpoint" if self.graph.has_body_frame else "estimate"

    @cached_property
    def actuator_limits(self) -> ActuatorLimits | None:
        """Every vehicle's limits, in vehicle order (``inf``: none); ``None`` when no vehicle has any."""
        if self.limits is None and all(v.limits is None for v in self.vehicles):
            return None
        fleet = self.limits
        columns: dict[str, list[float]] = {field: [] for field in VehicleLimitsConfig.model_fields}
        for vehicle in self.vehicles:
            for field, values in columns.items():
                own = getattr(vehicle.limits, field) if vehicle.limits is not None else None
                shared = getattr(fleet, field) if fleet is not None else None
                values.append(own if own is not None else shared if shared is not None else float("inf"))
        return ActuatorLimits(*(np.array(columns[field]) for field in ("v_max", "omega_max", "accel_max", "alpha_max")))

    @cached_property
    def reference_model(self) -> Reference:
        return self.reference.build()

    @cached_property
    def sysids(self) -> dict[str, int]:
        """Sysid of every vertex: given, or 1..N in vehicle order and N + 1 for the reference."""
        ids = {v.name: v.sysid if v.sysid is not None else i + 1 for i, v in enumerate(self.vehicles)}
        ids[self.reference.name] = self.reference.sysid if self.reference.sysid is not None else len(self.vehicles) + 1
        return ids

    def link_faults(self, leader: str, follower: str) -> tuple[FaultParams, ...]:
        """The faults of ``[[faults]]`` that match the link `leader` -> `follower`, in their order."""
        return tuple(fault.params for fault in self.faults if fault.matches(leader, follower))
