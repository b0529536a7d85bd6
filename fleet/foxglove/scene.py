"""The fleet in Foxglove's own schemas: frames and a 3D scene, from poses.

:class:`SceneBuilder` turns the latest pose of every vehicle and of the
reference (with the errors each published) into two messages of Foxglove's
well-known schemas, JSON-encoded with Foxglove's JSON Schemas
(:mod:`fleet.foxglove.schemas`):

- ``foxglove.FrameTransforms``: a frame per vehicle and for the reference,
  named after them, child of the ``world`` frame (z up, theta about z);
- ``foxglove.SceneUpdate``: per vehicle a body (a box and an arrow, in its own
  frame, with its name), its setpoint as a translucent ghost arrow, its trail;
  and the graph's edges as lines from each leader to its follower.

Messages come as their JSON payloads, with every field the schema requires.
The parts that do not change from message to message are encoded once: a
trail's points when they arrive (to the millimetre), a body in its own frame
at the start (measured: a 200-vehicle scene took 48 ms built as one dict and
serialised, the trails being most of it). The simulator's log, the recorder and the live view
(``fleet up --foxglove``, ``fleet replay --foxglove``) all call it. No I/O.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping

from pydantic_core import from_json, to_json

from bus import keys
from fleet.config import FleetConfig

WORLD_FRAME = "world"
TRAIL_POINTS = 100  # positions kept per trail
SCENE_PERIOD = 0.1  # s of wall time between two frames-and-scene messages of the recorder and the live view
SCENE_MAX_VEHICLES = 200  # above, only the frames: a 200-vehicle scene, trails full, is about 1 MB of JSON (5 ms to make)
BODY_SIZE = (0.8, 0.5, 0.3)  # m: a small ground robot
TRANSFORMS_SCHEMA = "foxglove.FrameTransforms"
SCENE_SCHEMA = "foxglove.SceneUpdate"
LINE_STRIP, LINE_LIST = 0, 2  # foxglove.LineType
_PALETTE = ((0.12, 0.47, 0.71), (1.0, 0.5, 0.05), (0.17, 0.63, 0.17), (0.84, 0.15, 0.16), (0.58, 0.4, 0.74),
            (0.55, 0.34, 0.29), (0.89, 0.47, 0.76), (0.5, 0.5, 0.5), (0.74, 0.74, 0.13), (0.09, 0.75, 0.81))
_ZERO_DURATION = {"sec": 0, "nsec": 0}

Posture = tuple[float, float, float]


def _json(value: object) -> str:
    # pydantic's serialiser: a scene's hundred-odd entities ten times a second took the recorder 4 % of a core
    # through the standard library's (N = 100)
    return to_json(value).decode()


def _stamp(t_ns: int) -> dict:
    return {"sec": t_ns // 1_000_000_000, "nsec": t_ns % 1_000_000_000}


def _vector(x: float, y: float, z: float) -> dict:
    return {"x": x, "y": y, "z": z}


def _yaw(theta: float) -> dict:
    return {"x": 0.0, "y": 0.0, "z": math.sin(theta / 2.0), "w": math.cos(theta / 2.0)}


def _pose(x: float, y: float, theta: float, z: float = 0.0) -> dict:
    return {"position": _vector(x, y, z), "orientation": _yaw(theta)}


def _color(r: float, g: float, b: float, a: float) -> dict:
    return {"r": r, "g": g, "b": b, "a": a}


def _arrow(pose: dict, color: dict) -> dict:
    return {"pose": pose, "shaft_length": 0.6, "shaft_diameter": 0.08, "head_length": 0.3, "head_diameter": 0.2, "color": color}


def _line(kind: int, points: list[dict], thickness: float, color: dict) -> dict:
    return {"type": kind, "pose": _pose(0.0, 0.0, 0.0), "thickness": thickness, "scale_invariant": True, "points": points,
            "color": color, "colors": [], "indices": []}


def _entity(stamp: dict, frame_id: str, entity_id: str, frame_locked: bool = False, arrows: list | None = None,
            cubes: list | None = None, lines: list | None = None, texts: list | None = None) -> dict:
    return {"timestamp": stamp, "frame_id": frame_id, "id": entity_id, "lifetime": _ZERO_DURATION, "frame_locked": frame_locked,
            "metadata": [], "arrows": arrows or [], "cubes": cubes or [], "spheres": [], "cylinders": [], "lines": lines or [],
            "triangles": [], "texts": texts or [], "models": []}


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
        # (solid, ghost) per vertex
        self.colors = {name: (_color(r, g, b, 1.0), _color(r, g, b, 0.35)) for name, (r, g, b) in rgb.items()}
        self.pose: dict[str, Posture] = {}
        self.error: dict[str, Posture] = {}
        self.trails: dict[str, deque[tuple[float, float]]] = {name: deque(maxlen=trail_points) for name in self.names}
        self._trail_points: dict[str, deque[str]] = {name: deque(maxlen=trail_points) for name in self.names}  # as JSON
        self._bodies: dict[str, tuple[str, str]] = {}  # made at a vertex's first scene (none above the cap)
        self._quoted = {name: _json(name) for name in self.names}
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
            self._trail_points[name].append('{"x":%.3f,"y":%.3f,"z":0}' % (pose[0], pose[1]))

    def update_from_pose(self, name: str, payload: bytes) -> bool:
        """Update `name` from a fleet ``pose`` payload (JSON); False, and nothing changed, if it is not one."""
        try:
            body = from_json(payload)
            pose = (float(body["x"]), float(body["y"]), float(body["theta"]))
            error = (float(body["xe"]), float(body["ye"]), float(body["thetae"]))
        except (ValueError, KeyError, TypeError):  # from_json's errors are ValueErrors
            return False
        if not all(math.isfinite(value) for value in pose + error):
            return False
        self.update(name, pose, error)
        return True

    def messages_from_poses(self, latest: Mapping[str, bytes], t_ns: int) -> list[tuple[str, bytes]]:
        """Take the latest ``pose`` payload of each vertex (see :meth:`update_from_pose`), then :meth:`messages` at `t_ns`:
        the step the recorder and the live view both take ten times a second."""
        for name, payload in latest.items():
            self.update_from_pose(name, payload)
        return self.messages(t_ns)

    def transforms(self, t_ns: int) -> bytes:
        """``world`` -> each vertex heard so far, at log time `t_ns`: a ``foxglove.FrameTransforms`` payload."""
        head = '{"timestamp":%s,"parent_frame_id":"%s","child_frame_id":' % (_json(_stamp(t_ns)), WORLD_FRAME)
        frames = [
            '%s%s,"translation":{"x":%r,"y":%r,"z":0.0},"rotation":{"x":0.0,"y":0.0,"z":%r,"w":%r}}'
            % (head, self._quoted[name], float(x), float(y), math.sin(theta / 2.0), math.cos(theta / 2.0))
            for name, (x, y, theta) in self.pose.items()
        ]
        return ('{"transforms":[' + ",".join(frames) + "]}").encode()

    def _body(self, name: str) -> tuple[str, str]:
        """Vertex `name`'s body entity in its own frame, as JSON around its timestamp (the only part that changes)."""
        length, width, height = BODY_SIZE
        color, _ghost = self.colors[name]
        text = _json(_entity(
            {"sec": -1, "nsec": -1}, name, name, frame_locked=True,
            cubes=[{"pose": _pose(0.0, 0.0, 0.0, height / 2), "size": _vector(length, width, height), "color": color}],
            arrows=[_arrow(_pose(0.0, 0.0, 0.0, height), color)],
            texts=[{"pose": _pose(0.0, 0.0, 0.0, 1.0), "billboard": True, "font_size": 14.0, "scale_invariant": True,
                    "color": color, "text": name}],
        ))
        before, after = text.split('{"sec":-1,"nsec":-1}')
        return before, after

    def scene(self, t_ns: int) -> bytes:
        """Bodies, setpoints, trails and graph edges of every vertex heard so far: a ``foxglove.SceneUpdate`` payload."""
        stamp = _stamp(t_ns)
        stamp_json = _json(stamp)
        height = BODY_SIZE[2]
        entities: list[str] = []
        for name, (x, y, theta) in self.pose.items():
            _color_solid, ghost = self.colors[name]
            parts = self._bodies.get(name)
            if parts is None:
                parts = self._bodies[name] = self._body(name)
            before, after = parts
            entities.append(before + stamp_json + after)
            if name != self.reference:
                sx, sy, stheta = setpoint_of((x, y, theta), self.error[name])
                entities.append(_json(_entity(stamp, WORLD_FRAME, f"{name}/setpoint", arrows=[_arrow(_pose(sx, sy, stheta, height), ghost)])))
            points = self._trail_points[name]
            if len(points) >= 2:
                trail = _json(_entity(stamp, WORLD_FRAME, f"{name}/trail", lines=[_line(LINE_STRIP, [], 2.0, ghost)]))
                entities.append(trail.replace('"points":[]', '"points":[' + ",".join(points) + "]", 1))
        points_of_edges = []
        for leader, follower in self.edges:
            if leader in self.pose and follower in self.pose:
                (lx, ly, _), (fx, fy, _) = self.pose[leader], self.pose[follower]
                points_of_edges += [_vector(lx, ly, 0.05), _vector(fx, fy, 0.05)]
        if points_of_edges:
            entities.append(_json(_entity(stamp, WORLD_FRAME, "graph",
                                          lines=[_line(LINE_LIST, points_of_edges, 1.5, _color(0.45, 0.45, 0.45, 0.8))])))
        return ('{"deletions":[],"entities":[' + ",".join(entities) + "]}").encode()

    def messages(self, t_ns: int) -> list[tuple[str, bytes]]:
        """Both payloads with their topics (only the frames above :data:`SCENE_MAX_VEHICLES`), none before any pose."""
        if not self.pose:
            return []
        out: list[tuple[str, bytes]] = [(self.transforms_topic, self.transforms(t_ns))]
        if len(self.names) - 1 <= SCENE_MAX_VEHICLES:
            out.append((self.scene_topic, self.scene(t_ns)))
        return out
