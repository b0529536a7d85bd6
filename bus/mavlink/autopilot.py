"""One ArduPilot autopilot over pymavlink, as a companion computer drives it.

pymavlink is the codec and the connection (TCP to a SITL or a telemetry server, UDP, serial); this module
adds what a companion computer does with them:

- the link: the autopilot's heartbeat checked for its vehicle type and firmware, our own heartbeat sent back
  (:meth:`Autopilot.heartbeat`), the link called lost when its heartbeat stops, and reconnection;
- its state in fleet's frame: GLOBAL_POSITION_INT around the run's shared origin (east, north) and
  ATTITUDE's yaw as a heading counterclockwise from east, with the autopilot's own ``time_boot_ms``;
- GUIDED and arming, in the loop ArduPilot needs (a GUIDED request before it is ready is wiped; once armed,
  Rover refuses GUIDED until its EKF fuses GPS), with a timeout and the autopilot's own reason on refusal;
- velocity and turn-rate setpoints (SET_POSITION_TARGET_LOCAL_NED in the body frame, type_mask 1511), HOLD
  and disarming;
- MAVLink 2 signing, and a telemetry log (``.tlog``: each message after its 8-byte microsecond stamp, both
  directions), which MAVProxy and MAVExplorer read.

Every wait takes the wall clock's `monotonic` (s), which the bridge injects.
"""

from __future__ import annotations

import contextlib
import math
import os
import struct
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, BinaryIO

from pymavlink import mavutil

from fleet.core.geodesy import enu_from_geodetic, heading_from_yaw

mavlink = mavutil.mavlink
GUIDED = 15  # ArduPilot Rover's custom modes
HOLD = 4
ROVER_TYPES = {mavlink.MAV_TYPE_GROUND_ROVER: "ground rover", mavlink.MAV_TYPE_SURFACE_BOAT: "surface boat"}
VELOCITY_AND_YAW_RATE = 0x05E7  # type_mask 1511: vx, vy, vz and yaw rate used; position, accelerations and yaw ignored
FORCE_DISARM = 21196  # MAV_CMD_COMPONENT_ARM_DISARM's param2: disarm even when moving
RECONNECT_PERIOD = 1.0  # s between attempts to reach a lost autopilot
READY_RETRY = 1.0  # s between GUIDED and arm requests (ArduPilot's own recipe)


class AutopilotError(RuntimeError):
    """The autopilot cannot be used: unreachable, not an ArduPilot rover, or it refused GUIDED or arming."""


@dataclass(frozen=True)
class AutopilotFix:
    """What the autopilot last reported, in fleet's frame.

    Attributes
    ----------
    east, north : float
        m from the shared origin (nan until a position came).
    heading : float
        rad, counterclockwise from east (nan until an attitude came).
    v, omega : float
        Forward speed (m/s) and counterclockwise turn rate (rad/s).
    autopilot_ms : int
        The autopilot's time of the position, ms since its boot.
    armed : bool
    mode : str
        Its mode's name (``GUIDED``, ``HOLD``, ``MANUAL``, ...).
    custom_mode : int
    """

    east: float = math.nan
    north: float = math.nan
    heading: float = math.nan
    v: float = 0.0
    omega: float = 0.0
    autopilot_ms: int = 0
    armed: bool = False
    mode: str = ""
    custom_mode: int = -1

    @property
    def located(self) -> bool:
        return math.isfinite(self.east) and math.isfinite(self.heading)

    @property
    def ready(self) -> bool:
        """Armed in GUIDED with a position: it can be driven."""
        return self.armed and self.custom_mode == GUIDED and self.located


class Tlog:
    """A telemetry log: every message both ways, each after its 8-byte big-endian microsecond wall stamp."""

    def __init__(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self._file: BinaryIO = open(path, "wb")  # noqa: SIM115 (open for the bridge's life)
        self._lock = threading.Lock()
        self.path = path

    def write(self, message_bytes: bytes) -> None:
        stamp = int(time.time() * 1e6) & ~3  # MAVProxy's convention: the low bits are free
        with self._lock:
            if not self._file.closed:
                self._file.write(struct.pack(">Q", stamp) + message_bytes)

    def close(self) -> None:
        with self._lock:
            self._file.close()


@dataclass
class LinkCounts:
    """The link as pymavlink counts it: messages received from the autopilot, lost (sequence gaps); our reconnections."""

    received: int = 0
    lost: int = 0
    reconnects: int = 0


class Autopilot:
    """One autopilot at `url` (pymavlink's connection string), MAVLink system `target` = ``(sysid, compid)``.

    Parameters
    ----------
    url : str
        ``tcp:HOST:PORT``, ``udpin:HOST:PORT``, ``udpout:HOST:PORT`` or a serial device.
    target : tuple of int
        The autopilot's system and component ids.
    source : tuple of int
        Ours (a companion computer: component 191).
    origin : tuple of float
        ``(lat deg, lon deg, alt m)`` of fleet's frame.
    monotonic : callable
        The clock of every wait and age, s.
    link_timeout : float
        s of the autopilot's time without its heartbeat after which the link is lost.
    tlog : Path, optional
        Where to write the telemetry log.
    signing_key : bytes, optional
        32 bytes: sign everything sent with MAVLink 2 signing (:meth:`install_signing` gives the autopilot the key).
    baud : int
        For a serial device.
    speed : float
        How much faster than the wall clock the autopilot's own clock runs (SITL's ``--speedup``; 1 for a real
        one): `link_timeout` and :meth:`make_ready`'s timeout are in its seconds.
    """

    def __init__(self, url: str, target: tuple[int, int], source: tuple[int, int], origin: tuple[float, float, float],
                 monotonic: Callable[[], float], link_timeout: float = 3.0, tlog: Path | None = None, signing_key: bytes | None = None,
                 baud: int = 57600, speed: float = 1.0) -> None:
        if not speed > 0:
            raise ValueError(f"speed must be > 0, got {speed}")
        if signing_key is not None and len(signing_key) != 32:
            raise ValueError(f"a MAVLink 2 signing key is 32 bytes, got {len(signing_key)}")
        self.url, self.target, self.source, self.origin = url, target, source, origin
        self._monotonic, self.link_timeout, self.baud, self.speed = monotonic, link_timeout, baud, speed
        self._events: deque[tuple[str, str]] = deque(maxlen=256)  # (what, detail), from the reader thread too
        self.tlog = Tlog(tlog) if tlog is not None else None
        self.signing_key = signing_key
        self.fix = AutopilotFix()  # replaced whole, by the reader thread alone: other threads read it in one step
        self.counts = LinkCounts()
        self.heartbeat_at = -math.inf  # our monotonic time of its latest heartbeat
        self.link_up = False
        self.vehicle_type = ""
        self.statustexts: list[str] = []  # what it said, newest last (a refusal's reason: "PreArm: ...")
        self.acks: dict[int, int] = {}  # command id -> its latest MAV_RESULT
        self._connection: Any = None
        self._broken = False
        self._send_lock = threading.Lock()
        self._closed = threading.Event()
        self._reader: threading.Thread | None = None
        self._reconnect_at = -math.inf
        self._lost_once = False
        self._asked_at = -math.inf
        self.signed = False  # the autopilot has our signing key: only signed messages are heard
        self._said_at: dict[str, float] = {}  # each text it said, when it last said it

    # ---- the link ---------------------------------------------------------------------------------------------

    def open(self, timeout: float) -> None:
        """Connect and wait for the autopilot's heartbeat; check that it is an ArduPilot rover.

        Raises :class:`AutopilotError` naming what is wrong.
        """
        deadline = self._monotonic() + timeout
        while True:
            try:
                self._connect()
                break
            except OSError as error:
                if self._monotonic() >= deadline:
                    raise AutopilotError(f"cannot reach the autopilot at {self.url}: {error.strerror or error}") from None
                time.sleep(0.5)
        self._reader = threading.Thread(target=self._read, name=f"mavlink {self.url}", daemon=True)
        self._reader.start()
        while self._monotonic() < deadline and not self.vehicle_type and not self._closed.is_set():
            self.heartbeat()  # a TCP SITL boots on its first client; an autopilot on UDP learns where we are
            self._closed.wait(0.2)
        if self.vehicle_type.startswith("not "):
            raise AutopilotError(f"the autopilot at {self.url} (sysid {self.target[0]}) is {self.vehicle_type[4:]}: fleet drives "
                                 "ArduPilot rovers (type 10 or 11, autopilot 3)")
        if not self.vehicle_type:
            raise AutopilotError(f"no heartbeat from sysid {self.target[0]} component {self.target[1]} at {self.url} "
                                 f"within {timeout:g} s")

    def _connect(self) -> None:
        # MAVLink 2 from the first packet, as ArduPilot speaks it: pymavlink otherwise starts in MAVLink 1 and, on the
        # first MAVLink 2 byte it hears, replaces its codec (and with it the signing set up below); this is how
        # pymavlink itself switches (its environment variable, in this process of one autopilot's bridge)
        os.environ["MAVLINK20"] = "1"
        connection = mavutil.mavlink_connection(self.url, baud=self.baud, source_system=self.source[0], source_component=self.source[1],
                                                retries=0, dialect="ardupilotmega", autoreconnect=False)
        # a closed TCP peer: pymavlink prints and, without autoreconnect, would read an empty socket forever
        connection.handle_eof = connection.handle_disconnect = self._mark_broken
        connection.message_hooks.append(self._log_incoming)
        if self.signing_key is not None:
            # what it sends unsigned is heard until it has our key (from then on it signs, and only signed is heard)
            connection.setup_signing(self.signing_key, sign_outgoing=True, allow_unsigned_callback=lambda conn, msg_id: not self.signed)
        connection.target_system, connection.target_component = self.target
        self._connection, self._broken = connection, False

    def _on_event(self, what: str, detail: str) -> None:
        self._events.append((what, detail))

    def take_events(self) -> list[tuple[str, str]]:
        """What an operator should see since the last call, ``(what, detail)``: the link found, lost and restored,
        mode and arming changes, the autopilot's warnings."""
        taken = []
        while self._events:
            taken.append(self._events.popleft())
        return taken

    def _mark_broken(self) -> None:
        self._broken = True

    def _log_incoming(self, connection: Any, message: Any) -> None:
        if self.tlog is not None and message.get_type() != "BAD_DATA":
            self.tlog.write(message.get_msgbuf())

    def _read(self) -> None:
        while not self._closed.is_set():
            connection = self._connection
            if connection is None or self._broken:
                self._reconnect()
                continue
            try:
                message = connection.recv_match(blocking=True, timeout=0.1)
            except OSError:
                self._broken = True
                continue
            if message is not None:
                self._handle(message)
                self.counts.received, self.counts.lost = connection.mav_count, connection.mav_loss

    def _reconnect(self) -> None:
        if self._connection is not None:
            with contextlib.suppress(OSError):
                self._connection.close()
            self._connection = None
        now = self._monotonic()
        if now < self._reconnect_at:
            self._closed.wait(min(0.1, self._reconnect_at - now))
            return
        self._reconnect_at = now + RECONNECT_PERIOD
        try:
            self._connect()
            self.counts.reconnects += 1
        except OSError:
            pass

    def _handle(self, message: Any) -> None:
        if message.get_srcSystem() != self.target[0]:
            return
        kind = message.get_type()
        if kind == "HEARTBEAT" and message.get_srcComponent() == self.target[1]:
            self._on_heartbeat(message)
        elif kind == "GLOBAL_POSITION_INT":
            east, north, _up = enu_from_geodetic(message.lat * 1e-7, message.lon * 1e-7, message.alt * 1e-3, self.origin)
            heading = self.fix.heading
            ground = (message.vy * 0.01, message.vx * 0.01)  # NED cm/s -> east, north m/s
            v = ground[0] * math.cos(heading) + ground[1] * math.sin(heading) if math.isfinite(heading) else 0.0
            self.fix = replace(self.fix, east=float(east), north=float(north), v=v, autopilot_ms=int(message.time_boot_ms))
        elif kind == "ATTITUDE":
            self.fix = replace(self.fix, heading=heading_from_yaw(message.yaw), omega=-float(message.yawspeed))
        elif kind == "COMMAND_ACK":
            self.acks[int(message.command)] = int(message.result)
        elif kind == "STATUSTEXT":
            text = message.text if isinstance(message.text, str) else bytes(message.text).decode(errors="replace")
            text = text.strip("\0 ")
            repeated = text in self.statustexts  # the arming loop hears the same refusal every second: said once
            self.statustexts = (self.statustexts + [text])[-20:]
            self._said_at[text] = self._monotonic()
            if message.severity <= mavlink.MAV_SEVERITY_WARNING and not repeated:
                self._on_event("autopilot_warning", text)

    def _on_heartbeat(self, message: Any) -> None:
        if not self.vehicle_type:
            kind = ROVER_TYPES.get(message.type)
            if kind is None or message.autopilot != mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA:
                self.vehicle_type = f"not type {message.type}, autopilot {message.autopilot}"
                return
            self.vehicle_type = kind
        if self.vehicle_type.startswith("not "):
            return
        armed = bool(message.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        mode = mavutil.mode_string_v10(message)
        before = self.fix
        self.fix = replace(self.fix, armed=armed, mode=mode, custom_mode=int(message.custom_mode))
        self.heartbeat_at = self._monotonic()
        if not self.link_up:
            self.link_up = True
            restored = self._lost_once
            self._on_event("autopilot_restored" if restored else "autopilot_link",
                           f"heartbeat from sysid {self.target[0]} ({self.vehicle_type}) at {self.url}")
        if before.mode and (before.mode != mode or before.armed != armed):
            self._on_event("autopilot_mode", f"{mode}, {'armed' if armed else 'disarmed'}")

    def check_link(self) -> bool:
        """Whether the link is up: a heartbeat within `link_timeout` (an event says when it changes)."""
        if self.link_up and (self._monotonic() - self.heartbeat_at) * self.speed > self.link_timeout:
            self.link_up = False
            self._lost_once = True
            self._on_event("autopilot_lost", f"no heartbeat for {self.link_timeout:g} s from {self.url}")
        return self.link_up

    def close(self) -> None:
        self._closed.set()
        if self._reader is not None:
            self._reader.join(timeout=2.0)
        if self._connection is not None:
            with contextlib.suppress(OSError):
                self._connection.close()
        if self.tlog is not None:
            self.tlog.close()

    # ---- what we send -----------------------------------------------------------------------------------------

    def _send(self, build: Callable[[Any], Any]) -> None:
        """Send the message `build` makes from the connection's own codec (``lambda mav: mav.heartbeat_encode(...)``)."""
        connection = self._connection
        if connection is None:
            return
        with self._send_lock:
            try:
                message = build(connection.mav)
                connection.mav.send(message)
            except OSError:
                self._broken = True
                return
        if self.tlog is not None:
            self.tlog.write(message.get_msgbuf())

    def _command(self, command: int, *params: float) -> None:
        values = list(params) + [0.0] * (7 - len(params))
        self._send(lambda mav: mav.command_long_encode(self.target[0], self.target[1], command, 0, *values))

    def heartbeat(self) -> None:
        """Our heartbeat: a companion computer's (MAV_TYPE_ONBOARD_CONTROLLER), once a second."""
        self._send(lambda mav: mav.heartbeat_encode(mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                                    mavlink.MAV_STATE_ACTIVE))

    def request_streams(self, rate_hz: float) -> None:
        """Ask for GLOBAL_POSITION_INT and ATTITUDE at `rate_hz` of the autopilot's time (SERIAL0 streams neither
        until asked)."""
        interval_us = 1e6 / rate_hz
        for message_id in (mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, mavlink.MAVLINK_MSG_ID_ATTITUDE):
            self._command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, message_id, interval_us)

    def make_ready(self, timeout: float, stop: Callable[[], bool] = lambda: False, streams: float = 10.0) -> None:
        """Put it in GUIDED and arm it: ask once every :data:`READY_RETRY` s, GUIDED first, until it is both.

        Raises :class:`AutopilotError` after `timeout` s of the autopilot's time, saying which step it refused and
        the autopilot's reason.
        """
        deadline = self._monotonic() + timeout / self.speed
        while not stop():
            fix = self.fix
            if fix.ready:
                return
            if self._monotonic() >= deadline:
                raise AutopilotError(self._refusal(fix, timeout))
            self.make_ready_step(streams)
            time.sleep(0.05)

    def make_ready_step(self, streams: float = 10.0) -> None:
        """One step of :meth:`make_ready`: at most once every :data:`READY_RETRY` s, ask for the streams and for
        GUIDED, or, in GUIDED, to arm."""
        now = self._monotonic()
        if now - self._asked_at < READY_RETRY:
            return
        self._asked_at = now
        fix = self.fix
        self.request_streams(streams)
        if fix.custom_mode != GUIDED:
            self._command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, GUIDED)
        elif not fix.armed:
            self._command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)

    def _refusal(self, fix: AutopilotFix, timeout: float) -> str:
        step = "GUIDED" if fix.custom_mode != GUIDED else ("arming" if not fix.armed else "a position (GLOBAL_POSITION_INT)")
        # the reasons it gave at its last tries (it checks several things each), once each, oldest first
        prefixes = ("flight mode", "mode") if step == "GUIDED" else ("prearm:", "arm:")
        lately = self._monotonic() - 3 * READY_RETRY
        heard = sorted((said, text) for text, said in self._said_at.items() if said >= lately and text.lower().startswith(prefixes))
        reasons = [text for _said, text in heard]
        why = (": it said " + "; ".join(f'"{text}"' for text in reasons) if reasons
               else (f": its last words \"{self.statustexts[-1]}\"" if self.statustexts else ""))
        command = mavlink.MAV_CMD_DO_SET_MODE if step == "GUIDED" else mavlink.MAV_CMD_COMPONENT_ARM_DISARM
        result = self.acks.get(command)
        ack = f" (acknowledged {mavlink.enums['MAV_RESULT'][result].name})" if result is not None and result in mavlink.enums["MAV_RESULT"] else ""
        return (f"sysid {self.target[0]} at {self.url} refused {step} within {timeout:g} s of its time, in {fix.mode or 'no mode'}, "
                f"{'armed' if fix.armed else 'disarmed'}{ack}{why}")

    def send_velocity(self, v: float, omega: float) -> None:
        """Drive at `v` m/s forward and `omega` rad/s counterclockwise (a body-frame setpoint; GUID_TIMEOUT stops a
        rover whose setpoints stop)."""
        time_boot_ms = int(self.fix.autopilot_ms) & 0xFFFFFFFF
        self._send(lambda mav: mav.set_position_target_local_ned_encode(
            time_boot_ms, self.target[0], self.target[1], mavlink.MAV_FRAME_BODY_NED, VELOCITY_AND_YAW_RATE,
            0.0, 0.0, 0.0, float(v), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -float(omega)))

    def hold(self) -> None:
        """HOLD: the rover stops and stays."""
        self._command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, HOLD)

    def disarm(self, force: bool = False) -> None:
        self._command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, FORCE_DISARM if force else 0)

    def stand_down(self, timeout: float) -> bool:
        """Zero velocity, then HOLD, then disarm (forced if it will not), each asked until it shows in the heartbeat;
        whether it ended in HOLD and disarmed within `timeout` s."""
        deadline = self._monotonic() + timeout
        self.send_velocity(0.0, 0.0)
        asked_at = -math.inf
        while self._monotonic() < deadline and self.check_link():  # a lost autopilot is not waited for
            fix = self.fix
            if fix.custom_mode == HOLD and not fix.armed:
                return True
            now = self._monotonic()
            if now - asked_at >= 0.5:
                asked_at = now
                if fix.custom_mode != HOLD:
                    self.send_velocity(0.0, 0.0)
                    self.hold()
                else:
                    self.disarm(force=now > deadline - timeout / 2)
            time.sleep(0.05)
        return False

    def install_signing(self, timeout: float = 10.0) -> None:
        """Give the autopilot our signing key (SETUP_SIGNING, which ArduPilot takes only disarmed: an armed one is
        disarmed first, within `timeout` s): from then on it refuses unsigned commands on every link but a trusted
        one (SITL's SERIAL0, a USB port)."""
        if self.signing_key is None:
            raise ValueError("no signing key to install")
        connection = self._connection
        if connection is None:
            raise AutopilotError(f"the autopilot at {self.url} is not connected")
        deadline = self._monotonic() + timeout
        asked_at = -math.inf
        while self.fix.armed:
            now = self._monotonic()
            if now >= deadline:
                raise AutopilotError(f"sysid {self.target[0]} at {self.url} stayed armed for {timeout:g} s: its signing key is "
                                     "installed only disarmed")
            if now - asked_at >= READY_RETRY:
                asked_at = now
                self.send_velocity(0.0, 0.0)
                self.disarm()
            time.sleep(0.05)
        timestamp = int((time.time() - 1420070400) * 1e5)  # 10 µs units since 2015, as MAVLink 2 signing counts
        key = self.signing_key
        self._send(lambda mav: mav.setup_signing_encode(self.target[0], self.target[1], key, timestamp))
        self.signed = True
