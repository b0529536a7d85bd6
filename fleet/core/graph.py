"""Formation graph: vehicles plus the reference vehicle as root.

Vertices are ordered as the paper orders them in (22): the vehicles first, in
the order given, then the reference vehicle last. Vertex ``i < N`` is vehicle
``i``; vertex ``N`` is the reference.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import cast

import numpy as np
from numpy.typing import NDArray

from fleet.core.formation import formation_offsets, steady_formation

SHARE_TOLERANCE = 1e-9
COMPONENTS = ("x", "y", "theta")


class GraphError(ValueError):
    """A formation graph that cannot be used; ``where`` names the config field."""

    def __init__(self, where: str, message: str) -> None:
        super().__init__(f"{where}: {message}")
        self.where = where
        self.message = message


@dataclass(frozen=True)
class Edge:
    """Formation specification on edge ``leader -> follower``.

    Attributes
    ----------
    leader, follower : str
        Vertex names; the leader may be the reference vehicle.
    offset : tuple of float, shape (2,)
        ``d`` = leader position minus follower position, m, in the frame `frame` says.
    weight : float
        Coupling and consensus weight ``a_ij`` > 0, 1/s.
    share : tuple of float, shape (3,)
        Share of this edge in the follower's x, y and heading setpoints.
    frame : {"world", "body"}
        Frame of ``offset``: the world's, or the leader's body frame (x ahead,
        y left), turning with the leader
        (:func:`fleet.core.formation.moving_setpoints`).
    """

    leader: str
    follower: str
    offset: tuple[float, float] = (0.0, 0.0)
    weight: float = 1.0
    share: tuple[float, float, float] = (1.0, 1.0, 1.0)
    frame: str = "world"

    @property
    def label(self) -> str:
        return f"{self.leader}->{self.follower}"


@dataclass(frozen=True)
class EdgeArrays:
    """The edges as arrays, in edge order.

    Attributes
    ----------
    leader : ndarray of int, shape (E,)
        Leader vertex (``N`` for the reference).
    follower : ndarray of int, shape (E,)
        Follower vehicle index in ``[0, N)``.
    offset : ndarray, shape (E, 2)
        Formation specifications, m.
    weight : ndarray, shape (E,)
        Weights ``a_ij``.
    share : ndarray, shape (E, 3)
        Setpoint shares of x, y, heading.
    body : ndarray of bool, shape (E,)
        Whether each offset is in the leader's body frame.
    """

    leader: NDArray[np.intp]
    follower: NDArray[np.intp]
    offset: NDArray[np.float64]
    weight: NDArray[np.float64]
    share: NDArray[np.float64]
    body: NDArray[np.bool_]


def _grouped(edges: tuple[Edge, ...], end: str) -> dict[str, tuple[Edge, ...]]:
    """The edges by the vertex at their `end` ("leader" or "follower"), each group in edge order."""
    grouped: dict[str, list[Edge]] = {}
    for edge in edges:
        grouped.setdefault(getattr(edge, end), []).append(edge)
    return {name: tuple(group) for name, group in grouped.items()}


@dataclass(frozen=True)
class FormationGraph:
    """A validated formation graph (a DAG rooted at the reference).

    Construct with :meth:`build`, which raises :class:`GraphError` naming the
    offending field for unknown names, self-loops, cycles, vehicles the
    reference cannot reach, non-positive weights and shares that do not sum
    to one.
    """

    reference: str
    vehicles: tuple[str, ...]
    edges: tuple[Edge, ...]
    arrays: EdgeArrays = field(repr=False, compare=False)
    depth: tuple[int, ...] = field(repr=False, compare=False)

    @classmethod
    def build(cls, reference: str, vehicles: list[str] | tuple[str, ...], edges: list[Edge] | tuple[Edge, ...]) -> FormationGraph:
        vehicles = tuple(vehicles)
        edges = tuple(edges)
        _check_names(reference, vehicles, edges)
        vertex = {name: i for i, name in enumerate(vehicles)}
        vertex[reference] = len(vehicles)
        _check_cycles(vehicles, edges)
        _check_reachable(reference, vehicles, edges)
        _check_shares(vehicles, edges)
        for k, e in enumerate(edges):
            if e.frame not in ("world", "body"):
                raise GraphError(f"edges[{k}].frame", f"'{e.frame}' is not 'world' or 'body'")
        arrays = EdgeArrays(
            leader=np.array([vertex[e.leader] for e in edges], dtype=np.intp),
            follower=np.array([vertex[e.follower] for e in edges], dtype=np.intp),
            offset=np.array([e.offset for e in edges], dtype=float).reshape(-1, 2),
            weight=np.array([e.weight for e in edges], dtype=float),
            share=np.array([e.share for e in edges], dtype=float).reshape(-1, 3),
            body=np.array([e.frame == "body" for e in edges], dtype=bool),
        )
        return cls(reference, vehicles, edges, arrays, _depths(reference, vehicles, edges))

    @property
    def n_vehicles(self) -> int:
        return len(self.vehicles)

    @property
    def vertex_names(self) -> tuple[str, ...]:
        """Vertex order of :meth:`laplacian`: vehicles, then the reference."""
        return self.vehicles + (self.reference,)

    def index(self, name: str) -> int:
        """Vertex index of `name` (``N`` for the reference); ValueError for a name not in the graph."""
        try:
            return self._vertex_index[name]
        except KeyError:
            raise ValueError(f"{name!r} is not a vertex of the graph") from None

    def leaders(self, vehicle: str) -> tuple[str, ...]:
        """Leaders of `vehicle`, in edge order."""
        return tuple(e.leader for e in self.incoming(vehicle))

    def followers(self, name: str) -> tuple[str, ...]:
        """Followers of vertex `name`, in edge order."""
        return tuple(e.follower for e in self._outgoing.get(name, ()))

    def incoming(self, vehicle: str) -> tuple[Edge, ...]:
        """Edges into `vehicle`, in edge order."""
        return self._incoming.get(vehicle, ())

    # per-vertex lookups, built once: callers ask for every vehicle in turn (O(N) each by scanning the edges)
    @cached_property
    def _vertex_index(self) -> dict[str, int]:
        return {name: i for i, name in enumerate(self.vertex_names)}

    @cached_property
    def _incoming(self) -> dict[str, tuple[Edge, ...]]:
        return _grouped(self.edges, "follower")

    @cached_property
    def _outgoing(self) -> dict[str, tuple[Edge, ...]]:
        return _grouped(self.edges, "leader")

    def in_degree(self) -> NDArray[np.float64]:
        """Weighted in-degree ``d_i = sum_j a_ij`` per vehicle, shape (N,)."""
        a = self.arrays
        return cast(NDArray[np.float64], np.bincount(a.follower, a.weight, minlength=self.n_vehicles))  # weighted: floats

    def laplacian(self) -> NDArray[np.float64]:
        """Laplacian ``L_G`` as defined in the proof of Theorem 4.

        Returns
        -------
        ndarray, shape (N + 1, N + 1)
            Rows and columns in :attr:`vertex_names` order; row ``i`` holds
            ``d_i`` on the diagonal and ``-a_ij`` for each leader ``j``; the
            reference's row is zero.
        """
        n = self.n_vehicles
        lap = np.zeros((n + 1, n + 1))
        a = self.arrays
        np.add.at(lap, (a.follower, a.leader), -a.weight)
        lap[np.arange(n), np.arange(n)] += self.in_degree()
        return lap

    @property
    def has_body_frame(self) -> bool:
        """Whether any edge's offset is in its leader's body frame."""
        return bool(self.arrays.body.any())

    def formation_offsets(self) -> NDArray[np.float64]:
        """Ideal position of each vehicle relative to the reference, shape (N, 2), m (a copy)."""
        return self._formation_offsets.copy()

    @cached_property
    def _formation_offsets(self) -> NDArray[np.float64]:
        # computed once per graph: reports ask for it once per vehicle
        a = self.arrays
        order = np.argsort(self.depth, kind="stable")
        return formation_offsets(a.offset, a.share, a.leader, a.follower, order, self.n_vehicles)

    def formation_positions(self, reference_pose: NDArray[np.float64], reference_speed: NDArray[np.float64]) -> NDArray[np.float64]:
        """Where the formation puts each vehicle at K instants of the reference, shape (K, N, 2), m.

        World-frame offsets only: the reference's position plus
        :meth:`formation_offsets`. With body-frame edges the formation turns:
        :func:`fleet.core.formation.steady_formation` composes it from the
        reference's posture (K, 3) and ``(v_r, omega_r)`` (K, 2).
        """
        reference_pose = np.asarray(reference_pose, dtype=float).reshape(-1, 3)
        if not self.has_body_frame:
            return reference_pose[:, None, :2] + self._formation_offsets[None, :, :]
        a = self.arrays
        poses = steady_formation(reference_pose, np.asarray(reference_speed, dtype=float).reshape(-1, 2), a.offset, a.share,
                                 a.body, a.leader, a.follower, self.levels(), self.n_vehicles)
        return cast(NDArray[np.float64], np.asarray(poses)[:, :, :2])

    def levels(self) -> list[NDArray[np.intp]]:
        """Vehicle indices grouped by depth (1 = hears only the reference)."""
        depth = np.array(self.depth, dtype=np.intp)
        return [np.flatnonzero(depth == level) for level in range(1, int(depth.max(initial=0)) + 1)]


def _check_names(reference: str, vehicles: tuple[str, ...], edges: tuple[Edge, ...]) -> None:
    if not vehicles:
        raise GraphError("vehicles", "at least one vehicle is needed")
    seen: set[str] = set()
    for i, name in enumerate(vehicles):
        if name == reference:
            raise GraphError(f"vehicles[{i}].name", f"'{name}' is the reference vehicle's name")
        if name in seen:
            raise GraphError(f"vehicles[{i}].name", f"duplicate vehicle name '{name}'")
        seen.add(name)
    known = seen | {reference}
    pairs: set[tuple[str, str]] = set()
    for k, edge in enumerate(edges):
        if edge.leader not in known:
            raise GraphError(f"edges[{k}].leader", f"unknown vehicle '{edge.leader}' (known: {', '.join(sorted(known))})")
        if edge.follower not in known:
            raise GraphError(f"edges[{k}].follower", f"unknown vehicle '{edge.follower}' (known: {', '.join(sorted(known))})")
        if edge.follower == reference:
            raise GraphError(f"edges[{k}].follower", f"the reference vehicle '{reference}' cannot follow anyone")
        if edge.leader == edge.follower:
            raise GraphError(f"edges[{k}]", f"self-loop {edge.label}: a vehicle cannot lead itself")
        if (edge.leader, edge.follower) in pairs:
            raise GraphError(f"edges[{k}]", f"duplicate edge {edge.label}")
        pairs.add((edge.leader, edge.follower))
        if not edge.weight > 0 or not np.isfinite(edge.weight):
            raise GraphError(f"edges[{k}].weight", f"must be a finite number > 0, got {edge.weight}")
        if any(not (0.0 <= s <= 1.0) for s in edge.share):
            raise GraphError(f"edges[{k}].share", f"shares must lie in [0, 1], got {edge.share}")


def _check_cycles(vehicles: tuple[str, ...], edges: tuple[Edge, ...]) -> None:
    successors: dict[str, list[str]] = {name: [] for name in vehicles}
    for edge in edges:
        if edge.leader in successors:
            successors[edge.leader].append(edge.follower)
    state: dict[str, int] = dict.fromkeys(vehicles, 0)  # 0 new, 1 on stack, 2 done
    for start in vehicles:
        if state[start]:
            continue
        stack: list[tuple[str, int]] = [(start, 0)]
        path: list[str] = [start]
        state[start] = 1
        while stack:
            node, child = stack[-1]
            if child < len(successors[node]):
                stack[-1] = (node, child + 1)
                nxt = successors[node][child]
                if state[nxt] == 1:
                    cycle = path[path.index(nxt):] + [nxt]
                    raise GraphError("edges", f"the graph has a cycle {' -> '.join(cycle)}; formation graphs must be acyclic")
                if state[nxt] == 0:
                    state[nxt] = 1
                    stack.append((nxt, 0))
                    path.append(nxt)
            else:
                state[node] = 2
                stack.pop()
                path.pop()


def _check_reachable(reference: str, vehicles: tuple[str, ...], edges: tuple[Edge, ...]) -> None:
    successors: dict[str, list[str]] = {}
    for edge in edges:
        successors.setdefault(edge.leader, []).append(edge.follower)
    reached = {reference}
    frontier = [reference]
    while frontier:
        for follower in successors.get(frontier.pop(), []):
            if follower not in reached:
                reached.add(follower)
                frontier.append(follower)
    missing = [name for name in vehicles if name not in reached]
    if missing:
        raise GraphError(
            "edges",
            f"no spanning tree: {', '.join(missing)} cannot be reached from the reference '{reference}'",
        )


def _incoming(edges: tuple[Edge, ...]) -> dict[str, list[Edge]]:
    incoming: dict[str, list[Edge]] = {}
    for edge in edges:
        incoming.setdefault(edge.follower, []).append(edge)
    return incoming


def _check_shares(vehicles: tuple[str, ...], edges: tuple[Edge, ...]) -> None:
    by_follower = _incoming(edges)
    for name in vehicles:
        incoming = by_follower.get(name, [])
        for c, component in enumerate(COMPONENTS):
            total = sum(e.share[c] for e in incoming)
            if abs(total - 1.0) > SHARE_TOLERANCE:
                labels = ", ".join(e.label for e in incoming)
                raise GraphError(
                    "edges",
                    f"vehicle '{name}': shares of {component} over its incoming edges ({labels}) sum to {total:g}, must sum to 1",
                )


def _depths(reference: str, vehicles: tuple[str, ...], edges: tuple[Edge, ...]) -> tuple[int, ...]:
    """Longest path from the reference to each vehicle (Kahn's order)."""
    pending = dict.fromkeys(vehicles, 0)
    successors: dict[str, list[str]] = {}
    for edge in edges:
        pending[edge.follower] += 1
        successors.setdefault(edge.leader, []).append(edge.follower)
    depth = {reference: 0}
    ready = [reference]
    while ready:
        leader = ready.pop()
        for follower in successors.get(leader, []):
            depth[follower] = max(depth.get(follower, 0), depth[leader] + 1)
            pending[follower] -= 1
            if pending[follower] == 0:
                ready.append(follower)
    return tuple(depth[name] for name in vehicles)
