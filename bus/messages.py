"""Message schemas, shared by the bus and the MCAP log.

Every message carries a MAVLink-style :class:`Header`. This module holds the
models only; :mod:`bus.codec` puts them on the wire (JSON, as they travel and
are logged). Each kind's JSON Schema (from pydantic) is the MCAP channel
schema, so Foxglove can open the logs.
"""

from __future__ import annotations

import json
from typing import Annotated, ClassVar, Optional

from pydantic import BaseModel, ConfigDict, Field

Finite = Annotated[float, Field(allow_inf_nan=False)]

COMPID_CONTROLLER = 1  # a vehicle's formation controller, or the reference
COMPID_WORLD = 2
COMPID_RECORDER = 3
COMPID_BRIDGE = 4  # a MAVLink vehicle's bridge to its autopilot (it speaks for that vehicle: the vehicle's sysid)
WORLD_SYSID = 0  # the world process; vehicles are 1..N, the reference N + 1 by default
RECORDER_SYSID = 0


class Header(BaseModel):
    """MAVLink-style header.

    Attributes
    ----------
    sysid : int
        Sender system id (one per vehicle, unique in a run).
    compid : int
        Sender component (see the ``COMPID_*`` constants).
    seq : int
        Per publisher and topic, increasing by one per message.
    stamp : int
        Sender's wall clock at publication, ns since the epoch (the
        in-process simulator, which has no wall clock, writes ``t`` in ns).
    t : float
        Simulated time, s.
    boot : int
        Incarnation of the sender: its start time (wall ns), new at every
        restart, as a MAVLink system's boot time. Receivers take a new
        ``boot`` as a restarted sender whose ``seq`` begins again at 0.
    instance : int
        Which run this is (one id per ``fleet up``, shared by all its
        processes): two runs of the same name on one network never mix.
        0 in the in-process simulator's logs.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    sysid: int = Field(ge=0, le=65535)
    compid: int = Field(ge=0, le=255)
    seq: int = Field(ge=0)
    stamp: int = Field(ge=0)
    t: Finite
    boot: int = Field(0, ge=0)
    instance: int = Field(0, ge=0)


class Envelope(BaseModel):
    """Any fleet message read for its header only (the body is skipped, not validated)."""

    model_config = ConfigDict(extra="ignore", frozen=True)
    header: Header


class Message(BaseModel):
    """Base of all fleet messages."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    kind: ClassVar[str]
    header: Header


class Pose(Message):
    """A vehicle's broadcast state: posture (m, m, rad), own errors, the
    velocities it is moving with (m/s, rad/s; the reference: v_r, omega_r),
    which let a follower extrapolate a late or lost sample, and their rates
    (m/s^2, rad/s^2), which a body-frame follower's setpoint motion needs."""

    kind: ClassVar[str] = "pose"
    x: Finite
    y: Finite
    theta: Finite
    xe: Finite
    ye: Finite
    thetae: Finite
    v: Finite = 0.0
    omega: Finite = 0.0
    v_rate: Finite = 0.0
    omega_rate: Finite = 0.0


class RefVel(Message):
    """Reference-velocity estimate and its rate (m/s, rad/s, m/s^2, rad/s^2).

    The reference vehicle publishes the true values and true derivatives.
    """

    kind: ClassVar[str] = "refvel"
    v_hat: Finite
    omega_hat: Finite
    v_hat_rate: Finite
    omega_hat_rate: Finite


class Command(Message):
    """Velocity command to the world (m/s, rad/s)."""

    kind: ClassVar[str] = "cmd"
    v: Finite
    omega: Finite


class Heartbeat(Message):
    """1 Hz liveness of a process, with what it listens to and how its links are.

    Attributes
    ----------
    role : str
        ``vehicle``, ``reference``, ``world`` or ``recorder``.
    status : str
        ``ok``, ``waiting`` (for leaders or the world), ``running``, ...
    subscriptions : list of str
        Every key expression the process subscribed to.
    leader_age : dict of str to float
        Seconds (simulated) since the latest sample of each leader, as of the
        process's latest own measurement.
    rx_rate, tx_rate : float
        Messages per second received and sent over the last heartbeat period.
    dropped : dict of str to int
        Messages dropped so far, by reason.
    pid : int
        The sender's OS process id (which process is which, in a log).
    host : str
        The sender's host name (where each process runs, across hosts).
    secured : bool
        Whether the sender's session authenticated (``fleet secrets``).
    heard : list of str
        The recorder: the processes whose heartbeats it has recorded.
    pose_t, pose, command : float, tuple of float, tuple of float, optional
        A vehicle: its latest measured posture ``(x, y, theta)`` (m, m, rad)
        and the command ``(v, omega)`` it sent for it (m/s, rad/s), at
        simulated time `pose_t` (s). What the launcher's live table shows,
        so that it need not hear every pose and command. None: none yet, or
        not a vehicle.
    """

    kind: ClassVar[str] = "heartbeat"
    role: str
    status: str = "ok"
    subscriptions: list[str] = []
    leader_age: dict[str, Finite] = {}
    rx_rate: Finite = 0.0
    tx_rate: Finite = 0.0
    dropped: dict[str, int] = {}
    pid: int = 0
    host: str = ""
    secured: bool = False
    heard: list[str] = []
    pose_t: Optional[Finite] = None
    pose: Optional[tuple[Finite, Finite, Finite]] = None
    command: Optional[tuple[Finite, Finite]] = None


class WorldPose(Message):
    """The world's measurement of one vehicle (m, m, rad).

    With ``[safety]``, also what its range sensor sees: one row per vehicle
    within ``safety.sensing_range``, ``(dx, dy, theta, v, omega, sysid)`` = that
    vehicle's position minus this one's (world axes, m), its heading (rad),
    the velocities it moves with (m/s, rad/s), as a tracker gives them, and
    the id it broadcasts (which tells the filter who gives way to whom).
    """

    kind: ClassVar[str] = "world_pose"
    x: Finite
    y: Finite
    theta: Finite
    neighbours: list[tuple[Finite, Finite, Finite, Finite, Finite, Finite]] = []


class Clock(Message):
    """Simulated time of the world (in the header) and its pace."""

    kind: ClassVar[str] = "clock"
    speed: Finite = 1.0
    running: bool = True


class Event(Message):
    """Something a process did that a log reader should see (world: stopped a vehicle;
    vehicle: lost or regained a leader)."""

    kind: ClassVar[str] = "event"
    vehicle: str = ""
    leader: str = ""
    what: str
    detail: str = ""


class LinkEntry(BaseModel):
    """One leader topic as heard by the reporting vehicle (cumulative since start).

    Latencies are sender stamp to arrival, in simulated milliseconds (wall
    time times the run's speed), injected delays included, corrected for the
    clock offset between the two processes (``clock_offset_ms``, leader minus
    follower, wall ms, within ``± clock_offset_uncertainty_ms``, from two-way
    exchanges; 0 until the first one). ``latency_raw_p50_ms`` is uncorrected.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)
    leader: str
    topic: str
    received: int
    accepted: int
    lost: int
    reordered: int
    duplicated: int
    dropped: dict[str, int] = {}
    restarts: int = 0
    outliers: int = 0
    injected_drops: int = 0
    latency_p50_ms: Finite = 0.0
    latency_p95_ms: Finite = 0.0
    latency_max_ms: Finite = 0.0
    latency_raw_p50_ms: Finite = 0.0
    clock_offset_ms: Finite = 0.0
    clock_offset_uncertainty_ms: Finite = 0.0
    clock_exchanges: int = 0
    age_s: Finite = 0.0
    state: str = "up"


class LinkReport(Message):
    """A vehicle's 1 Hz report on its links."""

    kind: ClassVar[str] = "link"
    links: list[LinkEntry]


class UsedSample(BaseModel):
    """A leader's samples a decision used, by the leader's incarnation and sequence numbers."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    leader: str
    pose_seq: int
    refvel_seq: int
    boot: int = 0


class DecisionRecord(Message):
    """The inputs and outcome of one decision: enough to re-execute it from the log.

    ``estimate``, ``estimate_rate`` and ``estimate_t`` are the controller's
    estimator state before the decision (``estimate_t`` < 0: none yet), so
    each decision can be re-executed on its own, even when the log misses
    earlier ones.
    """

    kind: ClassVar[str] = "decision"
    world_seq: int
    mode: str  # track | predict | stop | wait
    used: list[UsedSample] = []
    v: Finite
    omega: Finite
    # None in records written before the state was recorded: replay then carries it over
    estimate: Optional[tuple[Finite, Finite]] = None
    estimate_rate: Optional[tuple[Finite, Finite]] = None
    estimate_t: Optional[Finite] = None


class AutopilotState(Message):
    """What a MAVLink vehicle's bridge last heard from its autopilot, in fleet's frame.

    Attributes
    ----------
    x, y, theta : float
        Its pose (m, m, rad): GLOBAL_POSITION_INT's position east and north of ``[mavlink].origin``, and
        ATTITUDE's yaw as a heading counterclockwise from east.
    v, omega : float
        Its forward speed (m/s, negative backwards) and turn rate (rad/s, counterclockwise).
    autopilot_ms : int
        The autopilot's own time of that position (``time_boot_ms``), ms since its boot.
    armed : bool
        Whether the autopilot is armed.
    mode : str
        Its flight mode (ArduPilot Rover's name, e.g. ``GUIDED``, ``HOLD``).
    ready : bool
        Armed in GUIDED, with a position: the world may drive it.
    """

    kind: ClassVar[str] = "autopilot"
    x: Finite
    y: Finite
    theta: Finite
    v: Finite = 0.0
    omega: Finite = 0.0
    autopilot_ms: int = Field(0, ge=0)
    armed: bool = False
    mode: str = ""
    ready: bool = False


class Setpoint(Message):
    """The world's velocity setpoint for a MAVLink vehicle (m/s, rad/s), which its bridge sends the autopilot."""

    kind: ClassVar[str] = "setpoint"
    v: Finite
    omega: Finite


MESSAGE_TYPES: dict[str, type[Message]] = {
    cls.kind: cls for cls in (Pose, RefVel, Command, Heartbeat, WorldPose, Clock, Event, LinkReport, DecisionRecord, AutopilotState,
                              Setpoint)
}


def schema_name(cls: type[Message]) -> str:
    """MCAP schema name of a message class, e.g. ``fleet.Pose``."""
    return f"fleet.{cls.__name__}"


def json_schema(cls: type[Message]) -> bytes:
    """JSON Schema of a message class, as MCAP schema data."""
    return json.dumps(cls.model_json_schema(), separators=(",", ":")).encode()
