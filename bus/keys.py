"""Key expressions: the one place topic names are built and parsed.

Layout (``run`` is ``[run].name`` of the config)::

    fleet/{run}/{vehicle}/pose          the vehicle's broadcast state
    fleet/{run}/{vehicle}/refvel        its reference-velocity estimate
    fleet/{run}/{vehicle}/cmd           its command to the world
    fleet/{run}/{vehicle}/heartbeat     1 Hz liveness
    fleet/{run}/{vehicle}/link          1 Hz link report (received, lost, latency per leader topic)
    fleet/{run}/{vehicle}/event         link lost / restored, failsafe
    fleet/{run}/{vehicle}/decision      the inputs of each decision (sysid and seq of what it used)
    fleet/{run}/{vehicle}/time          its clock, a queryable (clock-offset exchanges with its followers)
    fleet/{run}/world/{vehicle}/pose    the world's measurement of it
    fleet/{run}/world/clock             simulated time
    fleet/{run}/world/event             what the world did (stopped a vehicle, ...)
    fleet/{run}/recorder/heartbeat      the recorder's liveness
    fleet/{run}/{vehicle}.mavlink/...   a MAVLink vehicle's bridge: heartbeat, link, event, and
                 .../autopilot          what its autopilot reports (pose, armed, mode)
                 .../setpoint           the world's velocity setpoint for it

Logs and the live view (never the bus) also carry Foxglove's own schemas::

    foxglove/{run}/transforms           foxglove.FrameTransforms: world -> each vehicle's frame
    foxglove/{run}/scene                foxglove.SceneUpdate: bodies, setpoints, trails, graph edges

The reference vehicle publishes ``pose`` and ``refvel`` under its own name.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

# the process names, re-exported: a key is built as keys.pose(run, keys.WORLD)
from fleet.core.names import FOXGLOVE as FOXGLOVE
from fleet.core.names import LAUNCHER as LAUNCHER
from fleet.core.names import NAME_PATTERN, RESERVED_NAMES
from fleet.core.names import RECORDER as RECORDER
from fleet.core.names import ROUTER as ROUTER
from fleet.core.names import WORLD as WORLD

VEHICLE_KINDS = ("pose", "refvel", "cmd", "heartbeat", "link", "event", "decision", "autopilot", "setpoint")
_NAME = re.compile(NAME_PATTERN)


def check_name(name: str) -> str:
    """Return `name` if it can be one chunk of a key expression, else raise."""
    if name in RESERVED_NAMES:
        raise ValueError(f"'{name}' is reserved for the {name} process")
    if not _NAME.match(name):
        raise ValueError(f"'{name}' cannot be used in a key: use letters, digits, '_', '.', '-' (no '/', '*', '$', '?', '#')")
    return name


def _vehicle_key(run: str, vehicle: str, kind: str) -> str:
    return f"fleet/{run}/{vehicle}/{kind}"


def pose(run: str, vehicle: str) -> str:
    return _vehicle_key(run, vehicle, "pose")


def refvel(run: str, vehicle: str) -> str:
    return _vehicle_key(run, vehicle, "refvel")


def cmd(run: str, vehicle: str) -> str:
    return _vehicle_key(run, vehicle, "cmd")


def heartbeat(run: str, vehicle: str) -> str:
    return _vehicle_key(run, vehicle, "heartbeat")


def link(run: str, vehicle: str) -> str:
    """A vehicle's 1 Hz report on its links to its leaders."""
    return _vehicle_key(run, vehicle, "link")


def event(run: str, vehicle: str) -> str:
    """What a vehicle did about its links (lost, restored, failsafe)."""
    return _vehicle_key(run, vehicle, "event")


def decision(run: str, vehicle: str) -> str:
    """What a vehicle used for each decision (for replay --check)."""
    return _vehicle_key(run, vehicle, "decision")


def time(run: str, name: str) -> str:
    """A process's clock, answered to queries (two-way clock-offset exchanges); never published."""
    return _vehicle_key(run, name, "time")


def autopilot(run: str, bridge: str) -> str:
    """What the autopilot behind the bridge process `bridge` reports (:func:`fleet.core.names.bridge_name`)."""
    return _vehicle_key(run, bridge, "autopilot")


def setpoint(run: str, bridge: str) -> str:
    """The world's velocity setpoints for the autopilot behind `bridge`."""
    return _vehicle_key(run, bridge, "setpoint")


def world_pose(run: str, vehicle: str) -> str:
    return f"fleet/{run}/{WORLD}/{vehicle}/pose"


def world_clock(run: str) -> str:
    return f"fleet/{run}/{WORLD}/clock"


def world_event(run: str) -> str:
    return f"fleet/{run}/{WORLD}/event"


def heartbeats(run: str) -> str:
    """Wildcard over every process's heartbeat."""
    return f"fleet/{run}/*/heartbeat"


def of_kind(run: str, kind: str) -> str:
    """Wildcard over one kind of every vehicle's topic, e.g. every ``pose``."""
    if kind not in VEHICLE_KINDS:
        raise ValueError(f"not a vehicle topic kind: {kind!r}")
    return f"fleet/{run}/*/{kind}"


def live_table(run: str) -> tuple[str, ...]:
    """What the launcher's live table hears: every heartbeat (a vehicle's carries its latest pose and
    command) and the world's clock; at N = 100 and 20 Hz, hearing every pose and command instead took
    the launcher 5 % of a core."""
    return (heartbeats(run), world_clock(run))


def everything(run: str) -> str:
    """Wildcard over a whole run (the recorder's subscription)."""
    return f"fleet/{run}/**"


def run_topics(run: str, vehicles: tuple[str, ...] | list[str], reference: str) -> list[str]:
    """Every key a run's processes publish on (the queryable ``time`` keys aside)."""
    out = [world_clock(run), world_event(run), heartbeat(run, WORLD), heartbeat(run, RECORDER)]
    out += [f(run, reference) for f in (pose, refvel, heartbeat)]
    for vehicle in vehicles:
        out += [f(run, vehicle) for f in (pose, refvel, cmd, heartbeat, link, event, decision, world_pose)]
    return out


def foxglove_transforms(run: str) -> str:
    """The run's frames in Foxglove's schema (logs and the live view only)."""
    return f"foxglove/{check_name(run)}/transforms"


def foxglove_scene(run: str) -> str:
    """The run's 3D scene in Foxglove's schema (logs and the live view only)."""
    return f"foxglove/{check_name(run)}/scene"


def is_foxglove(key: str) -> bool:
    """Whether `key` is one of the Foxglove-schema topics (not a fleet message)."""
    return key.startswith("foxglove/")


_FOXGLOVE_SCHEMAS = {"transforms": "foxglove.FrameTransforms", "scene": "foxglove.SceneUpdate"}


def foxglove_schema(key: str) -> str:
    """The Foxglove schema name of a Foxglove-schema topic; ValueError if `key` is not one."""
    parts = key.split("/")
    if len(parts) != 3 or parts[0] != "foxglove" or parts[2] not in _FOXGLOVE_SCHEMAS:
        raise ValueError(f"'{key}' is not a Foxglove-schema topic (foxglove/{{run}}/transforms or foxglove/{{run}}/scene)")
    return _FOXGLOVE_SCHEMAS[parts[2]]


@dataclass(frozen=True)
class Topic:
    """A parsed key: ``kind`` is one of :data:`VEHICLE_KINDS`, ``world_pose`` or ``clock``."""

    run: str
    kind: str
    vehicle: str | None


def parse(key: str) -> Topic:
    """Parse a key built by this module; raise ValueError for anything else."""
    parts = key.split("/")
    if len(parts) == 4 and parts[0] == "fleet" and parts[2] == WORLD and parts[3] == "clock":
        return Topic(parts[1], "clock", None)
    if len(parts) == 4 and parts[0] == "fleet" and parts[2] == WORLD and parts[3] == "event":
        return Topic(parts[1], "event", None)
    if len(parts) == 4 and parts[0] == "fleet" and parts[2] == WORLD and parts[3] == "heartbeat":
        return Topic(parts[1], "heartbeat", WORLD)
    if len(parts) == 5 and parts[0] == "fleet" and parts[2] == WORLD and parts[4] == "pose":
        return Topic(parts[1], "world_pose", parts[3])
    if len(parts) == 4 and parts[0] == "fleet" and parts[3] in VEHICLE_KINDS and parts[2] != WORLD:
        return Topic(parts[1], parts[3], parts[2])
    raise ValueError(f"not a fleet key: {key!r}")
