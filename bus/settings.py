"""Which Zenoh mode and endpoints each process uses (pure: no zenoh import)."""

from __future__ import annotations

from dataclasses import dataclass

from fleet.config import BusConfig

EPHEMERAL_LOOPBACK = "tcp/127.0.0.1:0"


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


def settings_for(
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
      ephemeral loopback port and connect to the hub (gossip builds the mesh).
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
    return BusSettings("peer", extra_listen or (EPHEMERAL_LOOPBACK,), (hub,) + extra_connect, bus.multicast)
