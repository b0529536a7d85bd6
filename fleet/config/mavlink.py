"""``[mavlink]`` and the MAVLink vehicles' plant table: fleet's vehicles as autopilots (docs/mavlink.md)."""

from __future__ import annotations

import re
from typing import Annotated, Literal, Optional

from pydantic import Field, field_validator

from fleet.config.fields import Finite, Integer, Positive, Strict
from fleet.core.geodesy import check_origin

# pymavlink's connection strings for a companion computer: TCP to a SITL or a telemetry server, UDP in or out,
# or a serial device with its baud rate
MAVLINK_URL_PATTERN = r"^(tcp:[^:\s]+:\d{1,5}|tcpin:[^:\s]+:\d{1,5}|udpin:[^:\s]+:\d{1,5}|udpout:[^:\s]+:\d{1,5}|udp:[^:\s]+:\d{1,5}|/dev/\S+)$"
SYSID = Annotated[int, Field(ge=1, le=255, strict=True)]


class MavlinkConfig(Strict):
    """``[mavlink]``: what every MAVLink vehicle of the run shares.

    `origin` ``(lat deg, lon deg, alt m)`` is the origin of fleet's frame: x east, y north (each autopilot's own
    local frame starts at its own EKF origin, so only a shared one makes a formation). The bridges speak as
    MAVLink system `system_id`, component `component_id` (an onboard computer's, 191, by default).
    """

    origin: tuple[Finite, Finite, Finite]
    system_id: SYSID = 245
    component_id: Integer = Field(default=191, ge=1, le=255)
    ready_timeout: Positive = 120.0  # s of the autopilot's time to be in GUIDED and armed (SITL's EKF takes about 44 s)
    link_timeout: Positive = 3.0  # s of the autopilot's time without its heartbeat: the link is lost
    stream_rate: Positive = 25.0  # Hz of the autopilot's time: position and attitude asked for at this rate (above the control rate)
    # a folder of MAVLink 2 signing keys, NAME.key for each vehicle (fleet secrets writes them to OUT/mavlink/): each
    # bridge installs its vehicle's key and signs what it sends; None: unsigned (docs/mavlink.md)
    signing_keys: Optional[str] = None

    @field_validator("origin")
    @classmethod
    def _on_earth(cls, origin: tuple[float, float, float]) -> tuple[float, float, float]:
        return check_origin(origin)


class MavlinkPlantConfig(Strict):
    """A MAVLink autopilot (ArduPilot Rover) driven by a bridge process of its own (docs/mavlink.md).

    `url` is pymavlink's connection string (``tcp:HOST:PORT``, ``udpin:HOST:PORT``, ``/dev/ttyUSB0``, with
    `baud`), `sysid` and `compid` the autopilot's MAVLink ids. Its pose older than `stale_after` (s of the run's
    time) stops the vehicle, and fleet then publishes no pose of it.
    """

    kind: Literal["mavlink"]
    url: str = Field(pattern=MAVLINK_URL_PATTERN)
    sysid: SYSID = 1
    compid: Integer = Field(default=1, ge=1, le=255)
    baud: Integer = Field(default=57600, gt=0)
    stale_after: Positive = 1.0

    def port(self) -> int | None:
        """The TCP or UDP port of `url` (None for a serial device)."""
        match = re.search(r":(\d+)$", self.url)
        return int(match.group(1)) if match else None
