"""``fleet agent ROLE``: one process of the distributed runtime on a real Zenoh bus."""

from __future__ import annotations

from pathlib import Path

from agents import recorder, reference, vehicle, world
from agents.common import stop_on_signals
from bus.clock import SystemClock
from bus.settings import BusSettings
from fleet.config import FleetConfig

ROLES = ("world", "reference", "vehicle", "recorder")


def run_role(
    role: str,
    config: FleetConfig,
    settings: BusSettings,
    vehicle_name: str | None = None,
    out: str | Path = "run.mcap",
    speed: float = 1.0,
    duration: float | None = None,
    start_timeout: float = 30.0,
    wait_for_recorder: bool = False,
) -> str:
    """Open the bus, run `role` until it ends or a signal stops it; returns a summary line."""
    if role not in ROLES:
        raise ValueError(f"unknown role '{role}' (roles: {', '.join(ROLES)})")
    if role == "vehicle" and vehicle_name not in config.graph.vehicles:
        raise ValueError(f"--vehicle must name a vehicle of the config ({', '.join(config.graph.vehicles)}), got {vehicle_name!r}")
    from bus.zenoh_bus import ZenohBus  # only processes that talk load zenoh

    stop = stop_on_signals()
    clock = SystemClock()
    with ZenohBus(settings) as bus:
        if role == "world":
            stats = world.run(config, bus, clock, stop, speed=speed, duration=duration, start_timeout=start_timeout,
                              wait_for_recorder=wait_for_recorder)
            return f"world: {stats.ticks} ticks, {stats.late_ticks} late, max lag {stats.max_lag * 1e3:.1f} ms, {stats.stopped_events} stops"
        if role == "reference":
            ticks = reference.run(config, bus, clock, stop)
            return f"reference: {ticks} ticks"
        if role == "recorder":
            rec = recorder.run(config, bus, clock, stop, out)
            return f"recorder: {rec.written} messages to {out}"
        result = vehicle.run(config, str(vehicle_name), bus, clock, stop, speed=speed)
        return f"vehicle {vehicle_name}: {result.decisions} decisions"
