"""Writes the simulator's snapshots as bus messages into a fleet log.

The in-process simulator publishes nothing; this turns each logged
:class:`~fleet.sim.simulator.Snapshot` into exactly the messages the distributed
agents would put on the bus (pose, refvel, cmd per vehicle; pose and refvel
of the reference), so ``fleet report/export/plot`` read both kinds of run.
Under faults it also writes the events a vehicle would: ``link_lost``,
``link_restored`` and its mode changes (``mode_predict``, ``mode_stop``, ...).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bus import keys
from bus.messages import COMPID_CONTROLLER, encode_fields, encode_rows
from fleet.analysis import RunLog, run_from_series
from fleet.config import FleetConfig
from fleet.core.decision import MODE_NAMES, TRACK
from fleet.log.writer import ChunkedLogWriter
from fleet.foxglove.scene import SceneBuilder
from fleet.log.series import ATTACHMENT, MEDIA_TYPE, StoredSeries
from fleet.sim.writer_process import LogWriterProcess
from fleet.log.reader import LogWriter
from fleet.sim.simulator import Simulation, Snapshot


class SnapshotLogger:
    """A simulator sink writing each snapshot to a :class:`LogWriter`.

    It also keeps the snapshots, so that :meth:`attach_series` stores them
    in the log as columns and returns them: what
    :func:`fleet.analysis.load_run` would read back from the file, without
    reading it.
    """

    def __init__(self, writer: LogWriter | ChunkedLogWriter, config: FleetConfig) -> None:
        self._writer = writer
        self._config = config
        self._snapshots: list[Snapshot] = []
        self._event_payloads: list[bytes] = []
        run = config.run.name
        self._vehicles = [
            (config.sysids[name], keys.pose(run, name), keys.refvel(run, name), keys.cmd(run, name))
            for name in config.graph.vehicles
        ]
        self._sysids = [sysid for sysid, *_ in self._vehicles]
        ref = config.reference.name
        self._reference = (config.sysids[ref], keys.pose(run, ref), keys.refvel(run, ref))
        self._names = config.graph.vehicles
        self._event_keys = {name: (config.sysids[name], keys.event(run, name)) for name in self._names}
        self._event_seq = {name: 0 for name in self._names}
        self._mode = [TRACK] * len(self._names)
        self._seq = 0
        # Foxglove's own schemas, for its 3D panel (the streaming LogWriter of tests has no such channels)
        self._scene = SceneBuilder(config) if isinstance(writer, ChunkedLogWriter) else None

    def _event(self, vehicle: str, t: float, leader: str, what: str, detail: str) -> None:
        sysid, key = self._event_keys[vehicle]
        seq, stamp = self._event_seq[vehicle], int(round(t * 1e9))
        payload = encode_fields("event", sysid, COMPID_CONTROLLER, seq, stamp, t, [vehicle, leader, what, detail])
        self._writer.write_raw(key, payload, stamp, stamp, seq)
        self._event_payloads.append(payload)
        self._event_seq[vehicle] = seq + 1

    def __call__(self, snap: Snapshot) -> None:
        self._snapshots.append(snap)
        for event in snap.events:
            self._event(event.vehicle, event.t, event.leader, event.what, event.detail)
        for i, mode in enumerate(snap.mode.tolist()):
            if mode != self._mode[i]:
                self._event(self._names[i], snap.t, "", f"mode_{MODE_NAMES[mode]}", "")
                self._mode[i] = mode
        write = self._writer.write_raw
        seq, t = self._seq, snap.t
        stamp = int(round(t * 1e9))  # no wall clock in a simulation: stamps are simulated time
        pose, error = snap.pose.tolist(), snap.error.tolist()
        command = snap.command.tolist()
        # every vehicle's messages of a kind at once (the bytes encode_fields makes, at about half the cost)
        sysids = self._sysids
        poses = encode_rows("pose", sysids, COMPID_CONTROLLER, seq, stamp, t,
                            np.hstack([snap.pose, snap.error, snap.command, snap.command_rate]).tolist())
        refvels = encode_rows("refvel", sysids, COMPID_CONTROLLER, seq, stamp, t,
                              np.hstack([snap.refvel_hat, snap.refvel_rate]).tolist())
        commands = encode_rows("cmd", sysids, COMPID_CONTROLLER, seq, stamp, t, command)
        for (_sysid, pose_key, refvel_key, cmd_key), pose_payload, refvel_payload, cmd_payload in zip(
                self._vehicles, poses, refvels, commands, strict=True):
            write(pose_key, pose_payload, stamp, stamp, seq)
            write(refvel_key, refvel_payload, stamp, stamp, seq)
            write(cmd_key, cmd_payload, stamp, stamp, seq)
        sysid, pose_key, refvel_key = self._reference
        ref = snap.reference.tolist()  # x, y, theta, v, omega, v_dot, omega_dot
        write(pose_key, encode_fields("pose", sysid, COMPID_CONTROLLER, seq, stamp, t, ref[:3] + [0.0, 0.0, 0.0] + ref[3:7]), stamp, stamp, seq)
        write(refvel_key, encode_fields("refvel", sysid, COMPID_CONTROLLER, seq, stamp, t, ref[3:7]), stamp, stamp, seq)
        self._seq += 1
        if self._scene is not None:
            scene = self._scene
            for i, name in enumerate(self._names):
                scene.update(name, tuple(pose[i]), tuple(error[i]))  # type: ignore[arg-type]
            scene.update(self._config.reference.name, tuple(ref[:3]))  # type: ignore[arg-type]
            for topic, payload in scene.messages(stamp):
                self._writer.write_foxglove(topic, payload, stamp)  # type: ignore[union-attr]

    def stored_series(self, message_count: int) -> StoredSeries:
        """The logged run's columns (the vehicles, then the reference), for a log of `message_count` messages."""
        snaps = self._snapshots
        t = np.array([snap.t for snap in snaps])
        pose = np.stack([snap.pose for snap in snaps], axis=1)  # (N, K, 3)
        error = np.stack([snap.error for snap in snaps], axis=1)
        command = np.stack([snap.command for snap in snaps], axis=1)
        refvel = np.stack([snap.refvel_hat for snap in snaps], axis=1)
        reference = np.stack([snap.reference for snap in snaps])[np.newaxis]  # (1, K, 7)
        return StoredSeries(
            names=(*self._names, self._config.reference.name), t=t,
            pose=np.concatenate([pose, reference[:, :, :3]]), error=np.concatenate([error, np.zeros((1, t.size, 3))]),
            # the reference's command is its true velocity, as is its refvel
            command=np.concatenate([command, reference[:, :, 3:5]]), refvel=np.concatenate([refvel, reference[:, :, 3:5]]),
            events=tuple(self._event_payloads), message_count=message_count,
        )

    def attach_series(self) -> StoredSeries:
        """Store the run's columns in the log (:mod:`fleet.log.series`) and return them: call last, when every
        message is written. :func:`fleet.analysis.run_from_series` of them is what
        :func:`fleet.analysis.load_run` reads back from the file (the same numbers)."""
        stamp = int(round(self._snapshots[-1].t * 1e9)) if self._snapshots else 0
        stored = self.stored_series(self._writer.count)
        self._writer.attach(ATTACHMENT, MEDIA_TYPE, stored.encode(), stamp)
        return stored


@dataclass(frozen=True)
class LoggedSimulation:
    """A finished :func:`simulate_to_log`: the simulation and its log's contents."""

    simulation: Simulation
    run: RunLog


# Messages a run logs above which a second process writes them (:mod:`fleet.sim.writer_process`). Measured, 100 s
# of a tree at dt = 0.01 and 1 Hz, two runs each: N = 30 (9 100 messages) 2.68 and 2.71 s inline against 2.61 and
# 2.79 s; N = 100 (30 300) 3.70 and 3.65 against 2.99 and 2.83; N = 1000 (303 200) 6.96 and 7.27 against 5.60 and 5.71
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

    The MCAP goes through foxglove-sdk's Rust writer
    (:class:`~fleet.log.writer.ChunkedLogWriter`). The log is finalized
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
    with ChunkedLogWriter(out) as writer:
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
