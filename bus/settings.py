"""Which Zenoh mode and endpoints each process uses (pure: no zenoh import)."""

from __future__ import annotations

import errno
import random
import re
import socket
from dataclasses import dataclass
from pathlib import Path

# Batches a router's data queue holds on each link (Zenoh's default: 2). Under congestion a message waits 1 ms for
# room and is then dropped; at 100 vehicles through one router the default lost a seventh of the traffic, 8 nearly
# nothing (benchmarks/RESULTS.md, "Why the code is as it is"). Only routers: a client's queue holds its own few
# messages a tick
ROUTER_DATA_QUEUE_BATCHES = 8
EPHEMERAL_LOOPBACK = "tcp/127.0.0.1:0"
EPHEMERAL_ANY = "tcp/0.0.0.0:0"  # every interface: the addresses a peer gossips are reachable from other hosts
PORT_RANGE_FILE = "/proc/sys/net/ipv4/ip_local_port_range"


@dataclass(frozen=True)
class BusSettings:
    """Zenoh session settings of one process.

    Attributes
    ----------
    mode : {"peer", "client", "router"}
    listen, connect : tuple of str
        Zenoh endpoints, e.g. ``tcp/127.0.0.1:7447``.
    multicast : bool
        Multicast scouting (off by default: nothing leaves the host).
    """

    mode: str
    listen: tuple[str, ...]
    connect: tuple[str, ...]
    multicast: bool = False
    zenoh_json: str | None = None  # a whole Zenoh config (a `fleet secrets` file, paths absolute): used as it is
    connect_timeout: float = 15.0  # s a client keeps trying to reach its router before the session fails

    @property
    def secured(self) -> bool:
        """Whether the session authenticates (credentials from a secrets folder)."""
        return self.zenoh_json is not None


def from_secrets(data: dict) -> BusSettings:
    """Settings that open a session with a `fleet secrets` config (see :func:`fleet.deploy.secrets.load`)."""
    import json

    return BusSettings(str(data.get("mode", "client")), tuple(data.get("listen", {}).get("endpoints", [])),
                       tuple(data.get("connect", {}).get("endpoints", [])), False, json.dumps(data))


def is_loopback(endpoint: str) -> bool:
    """Whether a ``proto/HOST:PORT`` endpoint names this host's loopback (127.0.0.0/8, ::1, localhost)."""
    match = re.match(r"^[a-z-]+/(?P<host>\[[^\]]+\]|[^:/]+)", endpoint)
    if match is None:
        return False
    host = match.group("host").strip("[]")
    return host == "localhost" or host == "::1" or host.startswith("127.")


def ephemeral_port_range() -> tuple[int, int]:
    """The ports the kernel hands out for ``bind(port 0)`` and outgoing connections, inclusive (Linux reads
    ``/proc``; elsewhere IANA's dynamic range)."""
    try:
        low, high = (int(part) for part in Path(PORT_RANGE_FILE).read_text().split())
    except (OSError, ValueError):
        return 49152, 65535
    return low, high


def free_loopback_port() -> int:
    """A loopback TCP port free now and below the kernel's ephemeral range.

    Below it, because a run's processes listen on ephemeral ports (and connect from them) while the hub's
    listener starts last: a hub port the kernel could hand out may be taken by one of them first. A port no
    free one is found in falls back to the kernel's choice.
    """
    low = ephemeral_port_range()[0]
    candidates = range(max(1024, low - 16384), low)
    chooser = random.SystemRandom()
    for _ in range(64):
        port = chooser.choice(candidates) if candidates else 0
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
            try:
                probe.bind(("127.0.0.1", port))
            except OSError:
                continue
            return int(probe.getsockname()[1])
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


def free_loopback_endpoint() -> str:
    """``tcp/127.0.0.1:PORT`` on a :func:`free_loopback_port`, for a run's hub that nobody else needs to know."""
    return f"tcp/127.0.0.1:{free_loopback_port()}"


def listen_conflict(endpoint: str) -> str:
    """Why this host cannot listen on `endpoint` (a ``tcp/HOST:PORT`` locator), or "".

    Checked by binding the port and letting it go at once, before a launcher
    starts anything; other protocols are not checked.
    """
    match = re.match(r"^tcp/(?P<host>\[[^\]]+\]|[^:/]+):(?P<port>\d+)", endpoint)
    if match is None:
        return ""
    host, port = match.group("host").strip("[]"), int(match.group("port"))
    if port == 0:
        return ""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as probe:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as zenoh does: TIME_WAIT is no conflict
        try:
            probe.bind((host, port))
        except OSError as error:
            if error.errno == errno.EADDRINUSE:
                return f"{endpoint} is in use (another fleet run or router?): choose another port with --hub"
            return f"cannot listen on {endpoint}: {error.strerror}"
    return ""
