"""Writes the simulator's snapshots as bus messages into a fleet log.

The in-process simulator publishes nothing; this turns each logged
:class:`~fleet.sim.simulator.Snapshot` into exactly the messages the distributed
agents would put on the bus (pose, refvel, cmd per vehicle; pose and refvel
of the reference), so ``fleet report/export/plot`` read both kinds of run.
Under faults it also writes the events a vehicle would: ``link_lost``,
``link_restored`` and its mode changes (``mode_predict``, ``mode_stop``, ...).
"""

from __future__ import annotations

import numpy as np

from bus import keys
from bus.codec import encode_fields, encode_rows
from bus.messages import COMPID_CONTROLLER
from fleet.config import FleetConfig
from fleet.core.decision import MODE_NAMES, TRACK
from fleet.foxglove.scene import SceneBuilder
from fleet.log import LogWriter
from fleet.log.series import ATTACHMENT, MEDIA_TYPE, StoredSeries
from fleet.sim.simulator import Snapshot


class SnapshotLogger:
    """A simulator sink writing each snapshot to a :class:`LogWriter`.

    It also keeps the snapshots, so that :meth:`attach_series` stores them
    in the log as columns and returns them: what
    :func:`fleet.analysis.load_run` would read back from the file, without
    reading it.
    """

    def __init__(self, writer: LogWriter, config: FleetConfig) -> None:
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
        self._event_seq = dict.fromkeys(self._names, 0)
        self._mode = [TRACK] * len(self._names)
        self._seq = 0
        self._scene = SceneBuilder(config)  # Foxglove's own schemas, for its 3D panel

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
                scene.update(name, tuple(pose[i]), tuple(error[i]))
            scene.update(self._config.reference.name, tuple(ref[:3]))
            for topic, payload in scene.messages(stamp):
                self._writer.write_foxglove(topic, payload, stamp)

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
