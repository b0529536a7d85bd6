"""``fleet router``: a Zenoh router process, optionally ending with a run."""

from __future__ import annotations

from collections.abc import Callable

from agents.common import RunWatch, die_with_launcher, stop_on_signals
from bus.clock import SystemClock
from bus.settings import BusSettings
from fleet.config import FleetConfig

LINGER = 2.0  # s the router stays up after the run ended, so that everyone hears the end through it


def run_router(
    settings: BusSettings, config: FleetConfig | None = None, instance: int | None = None,
    say: Callable[[str], None] = print,
) -> None:
    """Route until SIGINT/SIGTERM, or, given `config`, until :data:`LINGER` s after its run ended."""
    stop = stop_on_signals()
    die_with_launcher()
    from bus.zenoh_bus import ZenohBus, log_access_denials  # only processes that talk load zenoh

    if settings.secured:
        log_access_denials()  # what the access-control list stops, where the operator looks: the router's log
    clock = SystemClock()
    with ZenohBus(settings) as bus:
        say(f"zenoh router listening on {', '.join(settings.listen)}")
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
