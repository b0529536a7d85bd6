"""ArduPilot Rover SITL for the MAVLink vehicles of a config: one autopilot process each (``fleet sitl``).

Each MAVLink vehicle's ``url`` must be ``tcp:127.0.0.1:PORT`` with PORT = 5760 + 10·I: SITL instance I listens
there (its SERIAL0). Its home is the vehicle's start pose in the run's frame: ``[mavlink].origin`` moved by the
pose's east and north, heading the pose's (a NED heading in degrees for SITL). SITL runs ``speedup`` times
faster than the wall clock, and so must the run (``fleet up --speed``).

SITL is a test peer, not part of fleet: its binary is the user's (``--ardurover``), with its defaults file.
"""

from __future__ import annotations

import math
import os
import socket
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

from fleet.config import FleetConfig
from fleet.core.geodesy import geodetic_from_enu, yaw_from_heading

SITL_BASE_PORT = 5760  # SERIAL0 of instance I: 5760 + 10·I
SITL_PORT_STEP = 10
STOP_GRACE = 5.0  # s an autopilot gets to exit after SIGTERM


class SitlError(ValueError):
    """The config's MAVLink vehicles cannot be given SITL autopilots (one line: which and why)."""


@dataclass(frozen=True)
class SitlPlan:
    """One SITL autopilot: which vehicle, its instance and port, and its command line."""

    vehicle: str
    instance: int
    port: int
    sysid: int
    home: tuple[float, float, float, float]  # lat deg, lon deg, alt m, heading deg (NED)
    argv: tuple[str, ...]
    directory: Path


def home_of(pose: tuple[float, float, float], origin: tuple[float, float, float]) -> tuple[float, float, float, float]:
    """SITL's ``--home`` (lat deg, lon deg, alt m, heading deg clockwise from north in [0, 360)) of a start `pose`
    ``(x east m, y north m, theta rad)`` around `origin`."""
    lat, lon, alt = geodetic_from_enu(pose[0], pose[1], 0.0, origin)
    return lat, lon, alt, math.degrees(yaw_from_heading(pose[2])) % 360.0


def plan(config: FleetConfig, ardurover: Path, defaults: list[Path], speedup: float, directory: Path) -> list[SitlPlan]:
    """The SITL autopilots of `config`'s MAVLink vehicles, with the parameter files `defaults` (later ones win);
    :class:`SitlError` for a vehicle SITL cannot be."""
    if config.mavlink is None or not config.mavlink_vehicles:
        raise SitlError("the config has no MAVLink vehicles (plant kind \"mavlink\") to run SITL for")
    if not ardurover.is_file() or not os.access(ardurover, os.X_OK):
        raise SitlError(f"--ardurover {ardurover}: not an executable file (ArduPilot's Rover SITL binary)")
    for path in defaults:
        if not path.is_file() or "," in str(path):
            raise SitlError(f"--defaults {path}: no such file (SITL's parameter defaults, such as ArduPilot's rover.parm)")
    if not defaults:
        raise SitlError("no --defaults: SITL needs its parameter defaults (ArduPilot's rover.parm)")
    if not speedup > 0:
        raise SitlError(f"--speedup must be > 0, got {speedup:g}")
    plans = []
    poses = {vehicle.name: vehicle.pose for vehicle in config.vehicles}
    for name in config.mavlink_vehicles:
        plant = config.mavlink_plant(name)
        host, _, port_text = plant.url.removeprefix("tcp:").rpartition(":")
        port = int(port_text) if port_text.isdigit() else -1
        instance, rest = divmod(port - SITL_BASE_PORT, SITL_PORT_STEP)
        if not plant.url.startswith("tcp:") or host not in ("127.0.0.1", "localhost") or port < SITL_BASE_PORT or rest != 0:
            raise SitlError(f"{name}: url {plant.url} is not a SITL's: use tcp:127.0.0.1:PORT with PORT = 5760 + 10·I "
                            "(SITL instance I)")
        home = home_of(poses[name], config.mavlink.origin)
        folder = directory / name
        parameters = ",".join(str(path.resolve()) for path in defaults)
        argv = (str(ardurover.resolve()), "--model", "rover", "--speedup", f"{speedup:g}", "--defaults", parameters,
                f"-I{instance}", "--sysid", str(plant.sysid), "-w", "--home", ",".join(f"{value:.9f}" for value in home))
        plans.append(SitlPlan(name, instance, port, plant.sysid, home, argv, folder))
    instances = [p.instance for p in plans]
    if len(set(instances)) != len(instances):
        raise SitlError(f"two MAVLink vehicles share a SITL port: {', '.join(f'{p.vehicle} {p.port}' for p in plans)}")
    return plans


def port_taken(port: int) -> bool:
    """Whether something listens on loopback `port` (another SITL, or anything)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.settimeout(0.5)
        return probe.connect_ex(("127.0.0.1", port)) == 0


# the autopilot dies with the process that started it: a small Python sets its parent-death signal, which outlives
# exec, and becomes SITL (no preexec_fn: the starting process may have threads, a test's or Zenoh's)
_DIE_WITH_PARENT = ("import ctypes, os, signal, sys; ctypes.CDLL(None).prctl(1, signal.SIGTERM); "
                    "os.execv(sys.argv[1], sys.argv[1:])")


def start(plans: list[SitlPlan]) -> list[subprocess.Popen[bytes]]:
    """Start every planned autopilot, each in its folder (its eeprom.bin and logs), its output in ``sitl.log`` there.

    :class:`SitlError` if a port is taken: nothing is started then.
    """
    taken = [f"{p.vehicle}'s {p.port}" for p in plans if port_taken(p.port)]
    if taken:
        raise SitlError(f"SITL ports already in use ({', '.join(taken)}): another SITL or run is on them")
    started = []
    try:
        for p in plans:
            p.directory.mkdir(parents=True, exist_ok=True)
            with open(p.directory / "sitl.log", "wb") as log:
                started.append(subprocess.Popen([sys.executable, "-c", _DIE_WITH_PARENT, *p.argv], cwd=p.directory, stdout=log,
                                                stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL))
    except OSError as error:
        stop(started)
        raise SitlError(f"cannot start SITL: {error}") from None
    return started


def stop(processes: list[subprocess.Popen[bytes]]) -> None:
    """SIGTERM every autopilot, then SIGKILL what is left after :data:`STOP_GRACE` s."""
    for process in processes:
        if process.poll() is None:
            process.terminate()
    for process in processes:
        try:
            process.wait(STOP_GRACE)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()
