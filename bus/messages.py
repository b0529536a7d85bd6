"""Message schemas, shared by the bus and the MCAP log.

Every message carries a MAVLink-style :class:`Header`. Messages travel and
are logged as JSON; each kind's JSON Schema (from pydantic) is the MCAP
channel schema, so Foxglove can open the logs.
"""

from __future__ import annotations

import json
import re
from collections.abc import Callable, Sequence
from typing import Annotated, ClassVar, Optional

from pydantic import BaseModel, ConfigDict, Field, ValidationError
from pydantic_core import to_json

Finite = Annotated[float, Field(allow_inf_nan=False)]

COMPID_CONTROLLER = 1  # a vehicle's formation controller, or the reference
COMPID_WORLD = 2
COMPID_RECORDER = 3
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


MESSAGE_TYPES: dict[str, type[Message]] = {
    cls.kind: cls for cls in (Pose, RefVel, Command, Heartbeat, WorldPose, Clock, Event, LinkReport, DecisionRecord)
}


def schema_name(cls: type[Message]) -> str:
    """MCAP schema name of a message class, e.g. ``fleet.Pose``."""
    return f"fleet.{cls.__name__}"


def json_schema(cls: type[Message]) -> bytes:
    """JSON Schema of a message class, as MCAP schema data."""
    return json.dumps(cls.model_json_schema(), separators=(",", ":")).encode()


def encode(message: Message) -> bytes:
    """JSON bytes of a message."""
    return message.model_dump_json().encode()


# each kind's validator itself: BaseModel.model_validate_json only passes its defaults on to it, and took a
# fourth of a command's decode (3.7 -> 2.7 us; the world decodes 2000 a second at N = 100)
_VALIDATE_JSON: dict[str, Callable[[bytes], Message]] = {
    kind: cls.__pydantic_validator__.validate_json for kind, cls in MESSAGE_TYPES.items()
}


def decode(kind: str, payload: bytes) -> Message:
    """Parse and validate a payload of `kind`; raises pydantic's ValidationError."""
    return _VALIDATE_JSON[kind](payload)


# the kinds whose bodies are numbers only (what encode_rows takes), and those of numbers, then one list last
NUMERIC_KINDS = frozenset({"pose", "refvel", "cmd"})
LIST_LAST_KINDS = frozenset({"world_pose"})  # its last field: the rows its range sensor sees
ROW_KINDS = NUMERIC_KINDS | LIST_LAST_KINDS  # every kind encode_rows takes
_BODY_FIELDS: dict[str, tuple[str, ...]] = {
    kind: tuple(name for name in cls.model_fields if name != "header") for kind, cls in MESSAGE_TYPES.items()
}


def encode_fields(
    kind: str, sysid: int, compid: int, seq: int, stamp: int, t: float, values: tuple | list, boot: int = 0, instance: int = 0
) -> bytes:
    """JSON bytes of a `kind` message from plain values, without building a model.

    The fast path for bulk writers (the simulator's log): the field order and
    names come from the model, and tests decode every such payload with
    :func:`decode`, so the two cannot drift apart. `values` must hold every
    body field, in order: a short or long list raises ValueError.
    """
    fields = _BODY_FIELDS[kind]
    if len(values) != len(fields):
        raise ValueError(f"{kind}: {len(values)} values for {len(fields)} fields ({', '.join(fields)})")
    body: dict[str, object] = {
        "header": {"sysid": sysid, "compid": compid, "seq": seq, "stamp": stamp, "t": t, "boot": boot, "instance": instance}
    }
    body.update(zip(fields, values, strict=True))
    return to_json(body)


def encode_rows(
    kind: str, sysids: Sequence[int], compid: int, seq: int, stamp: int, t: float, rows: Sequence[Sequence[float]],
    boot: int = 0, instance: int = 0,
) -> list[bytes]:
    """:func:`encode_fields` of many senders' `kind` messages of one instant, the same bytes, at about half the cost.

    For the simulator's log: a tick writes a pose, a refvel and a command of
    every vehicle; for the world: a measured pose of every vehicle. Row ``i``
    holds sender ``sysids[i]``'s body values, in the model's order; every value
    must be a number (the kinds of :data:`NUMERIC_KINDS`), but for the last of a
    kind of :data:`LIST_LAST_KINDS` (a world pose's sensed neighbours), which is
    serialised on its own (an empty list costs nothing). The numbers of all rows
    are serialised by one call of the JSON serialiser that
    :func:`encode_fields` uses, and each message is filled into a template of
    its kind from their text.
    """
    if kind not in ROW_KINDS:
        raise ValueError(f"{kind}: not a kind of numbers only ({', '.join(sorted(NUMERIC_KINDS))}), nor of numbers and "
                         f"a list last ({', '.join(sorted(LIST_LAST_KINDS))})")
    fields = _BODY_FIELDS[kind]
    if len(sysids) != len(rows):
        raise ValueError(f"{kind}: {len(sysids)} senders for {len(rows)} rows")
    if not rows:
        return []
    if set(map(len, rows)) != {len(fields)}:
        raise ValueError(f"{kind}: rows of {sorted(set(map(len, rows)))} values for {len(fields)} fields ({', '.join(fields)})")
    header = b'"compid":%d,"seq":%d,"stamp":%d,"t":%b,"boot":%d,"instance":%d}' % (compid, seq, stamp, to_json(t), boot, instance)
    template = (b'{"header":{"sysid":%b,' + header.replace(b"%", b"%%")
                + b"".join(b',"%b":%%b' % name.encode() for name in fields) + b"}")
    list_last = kind in LIST_LAST_KINDS
    width = len(fields) - 1 if list_last else len(fields)
    # [[sysid,v,...],[...]]: numbers and commas only
    text = to_json([[sysid, *row[:width]] for sysid, row in zip(sysids, rows)])
    numbers = [row.split(b",") for row in text[2:-2].split(b"],[")]
    # a list or a string among the numbers: its quotes, or brackets beyond the rows' own
    if b'"' in text or text.count(b"[") != len(rows) + 1 or len(numbers) != len(rows) or set(map(len, numbers)) != {width + 1}:
        raise ValueError(f"{kind}: a value that is not a number")
    if list_last:
        for row, values in zip(numbers, rows):
            last = values[width]
            row.append(b"[]" if type(last) is list and not last else to_json(last))
    return [template % tuple(row) for row in numbers]


_HEADER_FIRST = b'{"header":{'


def decode_header(payload: bytes) -> Header:
    """The header of any fleet message (for the recorder and fault injection); raises
    pydantic's ValidationError. The body is neither parsed nor validated.

    Fleet's encoders write the header first: then only its own bytes are
    validated (up to its closing brace: a header holds numbers only), a
    third of the cost of the whole message; any other layout is parsed whole.
    """
    if payload.startswith(_HEADER_FIRST):
        end = payload.find(b"}", len(_HEADER_FIRST))
        if end > 0:
            try:
                return Header.model_validate_json(payload[len(_HEADER_FIRST) - 1:end + 1])
            except ValidationError:
                pass  # the whole message's parse decides (and names the error)
    return Envelope.model_validate_json(payload).header


_HEADER_FIRST_LEN = len(_HEADER_FIRST)
_INSTANCE_KEY = b'"instance":'
# seq and boot where fleet's encoders write them (the header first, its fields in the model's order), at a
# payload's start after a newline: JSON holds no raw newline, so in payloads joined by newlines each match
# starts a payload and none spans two. Numbers beyond 63 bits (the model allows them) do not match
HEADER_SEQ_BOOT = re.compile(
    rb'\n\{"header":\{"sysid":\d+,"compid":\d+,"seq":(\d{1,18}),"stamp":\d+,"t":[^,]*,"boot":(\d{1,18}|[1-8]\d{18})[,}]')
HEADER_BYTES = 200  # a header's longest, every number at its widest, is about 150 bytes
_INSTANCE_KEY_LEN = len(_INSTANCE_KEY)


def header_instance(payload: bytes) -> int:
    """The run instance in a payload's header (what the recorder files by); raises
    pydantic's ValidationError when there is no readable header.

    Fleet's encoders end the header with ``"instance":N}``: then the number is
    read from those bytes, about a seventh of the cost of
    :func:`decode_header`, and the header's other fields are not checked (the
    readers of a log check every message). Any other layout is validated.
    """
    if payload.startswith(_HEADER_FIRST):
        end = payload.find(b"}", _HEADER_FIRST_LEN)
        start = payload.rfind(_INSTANCE_KEY, _HEADER_FIRST_LEN, end)
        if start > 0 and payload[start - 1] == 0x2C:  # a comma before it: the key itself, not inside a string
            digits = payload[start + _INSTANCE_KEY_LEN:end]
            if digits.isdigit():  # ASCII digits only, for bytes
                return int(digits)
    return decode_header(payload).instance


def instance_test(instance: int) -> Callable[[bytes], bool]:
    """A function telling whether a payload's header holds run instance `instance`.

    ``instance_test(n)(payload)`` is ``header_instance(payload) == n``, and
    False where that raises (no readable header). For fleet's own layout (the
    header ending ``,"instance":n}``) it is one search and one comparison of
    bytes, a third of the cost of :func:`header_instance`: the recorder files
    every message of a run by it.
    """
    if instance < 0:
        raise ValueError(f"a run instance is >= 0, got {instance}")
    ending = b',"instance":%d}' % instance

    def holds(payload: bytes) -> bool:
        end = payload.find(b"}", _HEADER_FIRST_LEN)
        if end > 0 and payload.endswith(ending, 0, end + 1) and payload.startswith(_HEADER_FIRST):
            return True
        try:
            return header_instance(payload) == instance
        except ValidationError:
            return False

    return holds
