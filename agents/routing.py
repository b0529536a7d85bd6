"""``fleet router``: a Zenoh router process, optionally ending with a run."""

from __future__ import annotations

from collections.abc import Callable

from agents.common import RunWatch, die_with_launcher, stop_on_signals
from bus.base import Bus
from bus.clock import SystemClock
from fleet.config import FleetConfig

LINGER = 2.0  # s the router stays up after the run ended, so that everyone hears the end through it


def run_router(
    open_bus: Callable[[], Bus], listen: tuple[str, ...], config: FleetConfig | None = None, instance: int | None = None,
    say: Callable[[str], None] = print,
) -> None:
    """Route until SIGINT/SIGTERM, or, given `config`, until :data:`LINGER` s after its run ended.

    `open_bus()` opens the router's session (:func:`fleet.wiring.open_bus`), listening on `listen`.
    """
    stop = stop_on_signals()
    die_with_launcher()
    clock = SystemClock()
    with open_bus() as bus:
        say(f"zenoh router listening on {', '.join(listen)}")
        if config is None:
            while not stop.wait(1.0):
                pass
            return
        watch = RunWatch(config.run.name, clock, instance)
        bus.subscribe(watch.key, watch.on_payload)
        while not stop.wait(0.2):
            if watch.ended():
                say(f"{watch.ended()}: the router ends in {LINGER:g} s")
                stop.wait(LINGER)
                return
