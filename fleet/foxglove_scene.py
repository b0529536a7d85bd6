"""The fleet in Foxglove's own schemas: frames and a 3D scene, from poses.

:class:`SceneBuilder` turns the latest pose of every vehicle and of the
reference (with the errors each published) into two messages of Foxglove's
well-known schemas, as foxglove-sdk ships them (protobuf, the encoding the
SDK's own typed channels use; the SDK ships no JSON schemas):

- ``foxglove.FrameTransforms``: a frame per vehicle and for the reference,
  named after them, child of the ``world`` frame (z up, theta about z);
- ``foxglove.SceneUpdate``: per vehicle a body (a box and an arrow, in its own
  frame, with its name), its setpoint as a translucent ghost arrow, its trail;
  and the graph's edges as lines from each leader to its follower.

The simulator's log, the recorder and the live view (``fleet up --foxglove``,
``fleet replay --foxglove``) all call it. No I/O.
"""

from __future__ import annotations

import json
import math
from collections import deque
from collections.abc import Mapping

from foxglove.messages import (
    ArrowPrimitive,
    Color,
    CubePrimitive,
    FrameTransform,
    FrameTransforms,
    LinePrimitive,
    LinePrimitiveLineType,
    Point3,
    Pose,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    TextPrimitive,
    Timestamp,
    Vector3,
)

from bus import keys
from fleet.config import FleetConfig

WORLD_FRAME = "world"
TRAIL_POINTS = 100  # positions kept per trail
SCENE_MAX_VEHICLES = 200  # above, only the frames: a 1000-vehicle scene is about 1 MB and 30 ms a message
BODY_SIZE = (0.8, 0.5, 0.3)  # m: a small ground robot
_PALETTE = ((0.12, 0.47, 0.71), (1.0, 0.5, 0.05), (0.17, 0.63, 0.17), (0.84, 0.15, 0.16), (0.58, 0.4, 0.74),
            (0.55, 0.34, 0.29), (0.89, 0.47, 0.76), (0.5, 0.5, 0.5), (0.74, 0.74, 0.13), (0.09, 0.75, 0.81))

Posture = tuple[float, float, float]


def _stamp(t_ns: int) -> Timestamp:
    return Timestamp(sec=t_ns // 1_000_000_000, nsec=t_ns % 1_000_000_000)


def _yaw(theta: float) -> Quaternion:
    return Quaternion(x=0.0, y=0.0, z=math.sin(theta / 2.0), w=math.cos(theta / 2.0))


def _pose(x: float, y: float, theta: float, z: float = 0.0) -> Pose:
    return Pose(position=Vector3(x=x, y=y, z=z), orientation=_yaw(theta))


def setpoint_of(pose: Posture, error: Posture) -> Posture:
    """Where a vehicle's setpoint is, from its posture and its error coordinates (3)."""
    x, y, theta = pose
    xe, ye, thetae = error
    c, s = math.cos(theta), math.sin(theta)
    return (x + c * xe - s * ye, y + s * xe + c * ye, theta + thetae)


class SceneBuilder:
    """Frames and scene of one run, updated pose by pose.

    Parameters
    ----------
    config : FleetConfig
    trail_points : int
        Positions kept per trail.
    """

    def __init__(self, config: FleetConfig, trail_points: int = TRAIL_POINTS) -> None:
        graph = config.graph
        self.run = config.run.name
        self.reference = graph.reference
        self.names = graph.vertex_names  # vehicles, then the reference
        self.edges = tuple((e.leader, e.follower) for e in graph.edges)
        rgb = dict(zip(graph.vehicles, (_PALETTE[k % len(_PALETTE)] for k in range(graph.n_vehicles))))
        rgb[self.reference] = (0.1, 0.1, 0.1)
        # (solid, ghost) per vertex (the SDK's messages have no getters: built once here)
        self.colors = {name: (Color(r=r, g=g, b=b, a=1.0), Color(r=r, g=g, b=b, a=0.35)) for name, (r, g, b) in rgb.items()}
        self.pose: dict[str, Posture] = {}
        self.error: dict[str, Posture] = {}
        self.trails: dict[str, deque[tuple[float, float]]] = {name: deque(maxlen=trail_points) for name in self.names}
        self.transforms_topic = keys.foxglove_transforms(self.run)
        self.scene_topic = keys.foxglove_scene(self.run)

    def update(self, name: str, pose: Posture, error: Posture = (0.0, 0.0, 0.0)) -> None:
        """The latest posture (m, m, rad) and errors of vertex `name` (unknown names are ignored)."""
        if name not in self.trails:
            return
        self.pose[name] = pose
        self.error[name] = error
        trail = self.trails[name]
        if not trail or trail[-1] != (pose[0], pose[1]):
            trail.append((pose[0], pose[1]))

    def update_from_pose(self, name: str, payload: bytes) -> bool:
        """Update `name` from a fleet ``pose`` payload (JSON); False, and nothing changed, if it is not one."""
        try:
            body = json.loads(payload)
            pose = (float(body["x"]), float(body["y"]), float(body["theta"]))
            error = (float(body["xe"]), float(body["ye"]), float(body["thetae"]))
        except (ValueError, KeyError, TypeError):
            return False
        if not all(math.isfinite(value) for value in pose + error):
            return False
        self.update(name, pose, error)
        return True

    def messages_from_poses(self, latest: Mapping[str, bytes], t_ns: int) -> list[tuple[str, FrameTransforms | SceneUpdate]]:
        """Take the latest ``pose`` payload of each vertex (see :meth:`update_from_pose`), then :meth:`messages` at `t_ns`:
        the step the recorder and the live view both take ten times a second."""
        for name, payload in latest.items():
            self.update_from_pose(name, payload)
        return self.messages(t_ns)

    def transforms(self, t_ns: int) -> FrameTransforms:
        """``world`` -> each vertex heard so far, at log time `t_ns`."""
        stamp = _stamp(t_ns)
        return FrameTransforms(transforms=[
            FrameTransform(timestamp=stamp, parent_frame_id=WORLD_FRAME, child_frame_id=name,
                           translation=Vector3(x=x, y=y, z=0.0), rotation=_yaw(theta))
            for name, (x, y, theta) in self.pose.items()
        ])

    def scene(self, t_ns: int) -> SceneUpdate:
        """Bodies, setpoints, trails and graph edges of every vertex heard so far."""
        stamp = _stamp(t_ns)
        length, width, height = BODY_SIZE
        entities = []
        for name, (x, y, theta) in self.pose.items():
            color, ghost = self.colors[name]
            body = SceneEntity(
                timestamp=stamp, frame_id=name, id=name, frame_locked=True,
                cubes=[CubePrimitive(pose=_pose(0.0, 0.0, 0.0, height / 2), size=Vector3(x=length, y=width, z=height), color=color)],
                arrows=[ArrowPrimitive(pose=_pose(0.0, 0.0, 0.0, height), shaft_length=0.6, shaft_diameter=0.08, head_length=0.3,
                                       head_diameter=0.2, color=color)],
                texts=[TextPrimitive(pose=_pose(0.0, 0.0, 0.0, 1.0), billboard=True, font_size=14.0, scale_invariant=True,
                                     color=color, text=name)],
            )
            entities.append(body)
            if name != self.reference:
                sx, sy, stheta = setpoint_of((x, y, theta), self.error[name])
                entities.append(SceneEntity(
                    timestamp=stamp, frame_id=WORLD_FRAME, id=f"{name}/setpoint",
                    arrows=[ArrowPrimitive(pose=_pose(sx, sy, stheta, height), shaft_length=0.6, shaft_diameter=0.08, head_length=0.3,
                                           head_diameter=0.2, color=ghost)],
                ))
            trail = self.trails[name]
            if len(trail) >= 2:
                entities.append(SceneEntity(
                    timestamp=stamp, frame_id=WORLD_FRAME, id=f"{name}/trail",
                    lines=[LinePrimitive(type=LinePrimitiveLineType.LineStrip, pose=_pose(0.0, 0.0, 0.0), thickness=2.0,
                                         scale_invariant=True, points=[Point3(x=px, y=py, z=0.0) for px, py in trail], color=ghost)],
                ))
        points = []
        for leader, follower in self.edges:
            if leader in self.pose and follower in self.pose:
                (lx, ly, _), (fx, fy, _) = self.pose[leader], self.pose[follower]
                points += [Point3(x=lx, y=ly, z=0.05), Point3(x=fx, y=fy, z=0.05)]
        if points:
            entities.append(SceneEntity(
                timestamp=stamp, frame_id=WORLD_FRAME, id="graph",
                lines=[LinePrimitive(type=LinePrimitiveLineType.LineList, pose=_pose(0.0, 0.0, 0.0), thickness=1.5, scale_invariant=True,
                                     points=points, color=Color(r=0.45, g=0.45, b=0.45, a=0.8))],
            ))
        return SceneUpdate(entities=entities)

    def messages(self, t_ns: int) -> list[tuple[str, FrameTransforms | SceneUpdate]]:
        """Both messages with their topics (only the frames above :data:`SCENE_MAX_VEHICLES`), none before any pose."""
        if not self.pose:
            return []
        out: list[tuple[str, FrameTransforms | SceneUpdate]] = [(self.transforms_topic, self.transforms(t_ns))]
        if len(self.names) - 1 <= SCENE_MAX_VEHICLES:
            out.append((self.scene_topic, self.scene(t_ns)))
        return out
