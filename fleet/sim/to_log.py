"""``fleet sim``'s whole run into a log: the simulation, its snapshots logged inline or by a second process."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from fleet.analysis import RunLog, run_from_series
from fleet.config import FleetConfig
from fleet.log import open_writer
from fleet.sim.simulator import Simulation
from fleet.sim.snapshot_log import SnapshotLogger
from fleet.sim.writer_process import LogWriterProcess


@dataclass(frozen=True)
class LoggedSimulation:
    """A finished :func:`simulate_to_log`: the simulation and its log's contents."""

    simulation: Simulation
    run: RunLog


# Messages a run logs above which a second process writes them (:mod:`fleet.sim.writer_process`): below, the second
# process's start costs what it saves (benchmarks/RESULTS.md, "Why the code is as it is")
WRITER_PROCESS_ABOVE = 15_000


def logged_messages(config: FleetConfig) -> int:
    """The messages a simulation of `config` logs without faults: 3 per vehicle and 2 for the reference an instant."""
    return (config.run.steps // config.run.log_every + 1) * (3 * len(config.graph.vehicles) + 2)


def simulate_to_log(
    config: FleetConfig,
    out: str | Path,
    progress: Callable[[int, int], None] | None = None,
    writer_process: bool | None = None,
) -> LoggedSimulation:
    """Run `config` in-process and write its log to `out`.

    The log goes through the log package's writer (:func:`fleet.log.open_writer`:
    MCAP, through foxglove-sdk's Rust writer). The log is finalized
    also when the run diverges (then
    :class:`~fleet.sim.simulator.SimulationDiverged` propagates after closing).

    Parameters
    ----------
    writer_process : bool, optional
        Encode and write the messages in a second process, beside the
        stepping (:class:`~fleet.sim.writer_process.LogWriterProcess`; the
        same file). Default: when the run logs more than
        :data:`WRITER_PROCESS_ABOVE` messages.
    """
    if writer_process is None:
        writer_process = logged_messages(config) > WRITER_PROCESS_ABOVE
    if writer_process:
        return _simulate_beside_writer(config, out, progress)
    sim = Simulation(config)
    with open_writer(out) as writer:
        writer.add_config(config)
        logger = SnapshotLogger(writer, config)
        sim.run(logger, progress)
        stored = logger.attach_series()  # not when the run diverged: then the messages are all there is
    return LoggedSimulation(sim, run_from_series(config, stored))


def _simulate_beside_writer(config: FleetConfig, out: str | Path, progress: Callable[[int, int], None] | None) -> LoggedSimulation:
    writer: LogWriterProcess | None = None
    try:
        writer = LogWriterProcess(config, out)  # first: it imports while the simulation is built
        sim = Simulation(config)
        sim.run(writer, progress)
        stored = writer.finish()
    except BaseException:
        if writer is not None:
            writer.close()  # the file closed with what it has; a failure of the writer's own is raised from here
        raise
    return LoggedSimulation(sim, run_from_series(config, stored))
