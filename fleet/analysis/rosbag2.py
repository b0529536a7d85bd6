"""A run as a rosbag2 (MCAP storage, ``cdr`` messages with ``ros2msg`` schemas), for ``ros2 bag play`` and Foxglove.

Topics, with ROS 2's conventions (REP 103: x forward, z up, angles counter-clockwise; REP 105: one world
frame, ``map`` by default):

- ``/NAME/pose`` (``geometry_msgs/msg/PoseStamped``): every vehicle's and the reference's pose, z = 0;
- ``/NAME/cmd_vel`` (``geometry_msgs/msg/Twist``): a vehicle's command (linear.x = v, angular.z = omega);
- ``/tf`` (``tf2_msgs/msg/TFMessage``): the world frame to each vehicle's and the reference's frame, an instant a message;
- ``/NAME/formation_error`` (``std_msgs/msg/Float64``, m) and ``/NAME/tracking_error``
  (``geometry_msgs/msg/Vector3Stamped``: x_e, y_e in m, theta_e in rad as z) of each vehicle.

Stamps and bag times are the run's simulated time (the ``t`` of ``fleet export --csv``), from 0.
Messages are built and serialised as ``[ros2]`` sends them live (:mod:`bus.ros2.messages`: rosbags' type
store, ROS 2 Kilted's definitions; these messages are the same in every ROS 2 release since Humble).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from fleet.analysis.run_log import RunLog

POSE, TWIST, TF, FLOAT, VECTOR = ("geometry_msgs/msg/PoseStamped", "geometry_msgs/msg/Twist", "tf2_msgs/msg/TFMessage",
                                  "std_msgs/msg/Float64", "geometry_msgs/msg/Vector3Stamped")


@dataclass(frozen=True)
class Rosbag2Export:
    """What :func:`export_rosbag2` wrote: per topic, its messages."""

    path: Path
    messages: dict[str, int]


def _stamp(t: float) -> int:
    return max(0, round(t * 1e9))


def export_rosbag2(run: RunLog, out: str | Path, frame: str = "map") -> Rosbag2Export:
    """Write `run` as a rosbag2 folder `out` (it must not exist; rosbags makes it).

    Raises FileExistsError when `out` exists.
    """
    from rosbags.rosbag2 import StoragePlugin, Writer

    from bus.ros2.messages import Messages

    messages = Messages()
    store = messages.store
    Float64, Vector3Stamped, Vector3 = store.types[FLOAT], store.types[VECTOR], store.types["geometry_msgs/msg/Vector3"]

    out = Path(out)
    if out.exists():
        raise FileExistsError(f"{out} exists")
    names = (run.reference,) + run.vehicles
    written: dict[str, int] = {}
    # every message of an instant at its time: rosbag2 orders by time, and players expect it
    events: list[tuple[int, int, str, str, object]] = []
    for order, name in enumerate(names):
        series = run.series.get(name)
        if series is None:
            continue
        vehicle = name != run.reference
        if vehicle:
            _, formation = run.formation_error(name)
        for k in range(series.t.size):
            t = float(series.t[k])
            stamp = _stamp(t)
            pose = (float(series.pose[k, 0]), float(series.pose[k, 1]), float(series.pose[k, 2]))
            events.append((stamp, order, f"/{name}/pose", POSE, messages.pose_stamped(stamp, frame, pose)))
            events.append((stamp, order, "/tf", TF, messages.tf_message(stamp, frame, [(name, pose)])))
            if vehicle:
                v, omega = (float(u) for u in series.command[k])
                events.append((stamp, order, f"/{name}/cmd_vel", TWIST, messages.twist(v, omega)))
                x_e, y_e, theta_e = (float(e) for e in series.error[k])
                events.append((stamp, order, f"/{name}/tracking_error", VECTOR,
                               Vector3Stamped(header=messages.header(stamp, frame), vector=Vector3(x=x_e, y=y_e, z=theta_e))))
                events.append((stamp, order, f"/{name}/formation_error", FLOAT, Float64(data=float(formation[k]))))
    events.sort(key=lambda event: (event[0], event[1]))
    with Writer(out, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        connections = {}
        for stamp, _order, topic, msgtype, message in events:
            if topic not in connections:
                connections[topic] = writer.add_connection(topic, msgtype, typestore=store)
            writer.write(connections[topic], stamp, store.serialize_cdr(message, msgtype))
            written[topic] = written.get(topic, 0) + 1
    return Rosbag2Export(out, written)
