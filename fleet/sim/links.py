"""What the in-process simulator's vehicles hear of each other, under ``[[faults]]``
(and, without faults, whenever followers need their leaders' commands of the instant).

The runtime's link semantics, in simulated time and vectorised over edges:

- every vertex publishes one pose and one refvel sample per control tick
  (``seq`` = the tick), except a vehicle still waiting for its leaders;
- each (edge, topic) meets the fate :func:`fleet.core.links.fates` gives it,
  the same draws the runtime's receivers make (same seed, link, topic, seq);
- a sample sent at ``t_s`` with delay ``d`` is heard by a decision at ``t`` if
  ``t_s + d <= t + leader_wait`` (a vehicle whose leaders are late waits
  ``leader_wait`` before it decides, as in the runtime);
- the follower keeps the newest sample heard (a late older one is dropped, as
  a reordered message is), and its age is ``t - t_s``: a copy per edge, taken
  when it is heard, since after drops it can be older than the ring;
- a link is *lost* once nothing was heard on it for ``links.link_timeout``.

Samples live in a ring of the last ``depth`` ticks, enough for the longest
delay the faults can add.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from fleet.config import FleetConfig
from fleet.core.decision import EdgeSamples
from fleet.core.links import FaultParams, fates, stream_key

TOPICS = ("pose", "refvel")


@dataclass(frozen=True)
class LinkEvent:
    """Something a vehicle of the simulation would log as an event: a link lost or heard again, a limit reached."""

    t: float
    vehicle: str
    leader: str
    what: str  # link_lost | link_restored, or the simulator's own: saturated, unsaturated, safety_infeasible, ...
    detail: str = "simulated link model"


@dataclass(frozen=True)
class _FaultGroup:
    """Edges sharing one list of matching faults: their fates are drawn together."""

    edges: NDArray[np.intp]
    faults: tuple[FaultParams, ...]
    keys: dict[str, tuple[NDArray[np.uint64], ...]]  # topic -> one key array (per edge) per fault


class SimulatedLinks:
    """Sample history, fault fates and what each edge's follower holds.

    Parameters
    ----------
    config : FleetConfig
    sources : list of ndarray of int
        The groups of vertices that publish together (the reference, then each
        depth level), in the order they decide within a tick.
    """

    def __init__(self, config: FleetConfig, sources: list[NDArray[np.intp]]) -> None:
        graph = config.graph
        edges = graph.arrays
        self.leader = edges.leader
        self.follower = edges.follower
        self.n_edges = len(self.leader)
        names = graph.vertex_names
        self._names = names
        self.period = config.run.control_period
        self.wait = config.run.leader_wait_s
        self.link_timeout = config.links.link_timeout
        groups: dict[tuple[int, ...], list[int]] = {}
        for e in range(self.n_edges):
            lead, follow = names[self.leader[e]], names[self.follower[e]]
            matching = tuple(k for k, f in enumerate(config.faults) if f.matches(lead, follow))
            if matching:
                groups.setdefault(matching, []).append(e)
        self.groups: list[_FaultGroup] = []
        longest = 0.0
        for matching, members in groups.items():
            faults = tuple(config.faults[k].params for k in matching)
            links = [f"{names[self.leader[e]]}->{names[self.follower[e]]}" for e in members]
            keys = {
                topic: tuple(np.array([stream_key(f.seed, link, topic) for link in links], dtype=np.uint64) for f in faults)
                for topic in TOPICS
            }
            self.groups.append(_FaultGroup(np.array(members, dtype=np.intp), faults, keys))
            longest = max(longest, sum(f.max_delay for f in faults))
        self.depth = max(1, math.ceil((longest - self.wait) / self.period + 1e-9) + 2)
        vertices = graph.n_vehicles + 1
        m = self.depth
        self.pose = np.zeros((m, vertices, 3))
        self.error = np.zeros((m, vertices, 3))
        self.speed = np.zeros((m, vertices, 2))
        self.accel = np.zeros((m, vertices, 2))
        self.refvel = np.zeros((m, vertices, 2))
        self.rate = np.zeros((m, vertices, 2))
        self.slot_tick = np.full(m, -1, dtype=np.int64)
        # when each edge's sample of a slot is heard, per topic (inf: dropped or never sent)
        self.arrival = np.full((len(TOPICS), m, self.n_edges), np.inf)
        self.latest = np.full((len(TOPICS), self.n_edges), -1, dtype=np.int64)  # newest tick heard per edge, topic
        # what each edge's follower holds: pose, error, speed from the pose topic; refvel, rate from refvel
        self.held_pose = np.zeros((self.n_edges, 3))
        self.held_error = np.zeros((self.n_edges, 3))
        self.held_speed = np.zeros((self.n_edges, 2))
        self.held_accel = np.zeros((self.n_edges, 2))
        self.held_refvel = np.zeros((self.n_edges, 2))
        self.held_rate = np.zeros((self.n_edges, 2))
        self.lost = np.zeros(self.n_edges, dtype=bool)
        self.events: list[LinkEvent] = []
        # per source: its outgoing edges, and per fault group the members among them with their keys
        self._plans: list[tuple[NDArray[np.intp], list[tuple[_FaultGroup, NDArray[np.intp], dict[str, tuple[NDArray[np.uint64], ...]]]]]] = []
        for publishing in sources:
            outgoing = np.flatnonzero(np.isin(self.leader, publishing))
            parts = []
            for group in self.groups:
                chosen = np.isin(group.edges, outgoing)
                if chosen.any():
                    parts.append((group, group.edges[chosen], {topic: tuple(k[chosen] for k in keys) for topic, keys in group.keys.items()}))
            self._plans.append((outgoing, parts))

    def begin_tick(self, tick: int) -> int:
        """Start tick `tick`: its ring slot, cleared. Returns the slot."""
        slot = tick % self.depth
        self.slot_tick[slot] = tick
        self.arrival[:, slot, :] = np.inf
        return slot

    def publish(self, tick: int, source: int, sent: NDArray[np.bool_]) -> None:
        """Source `source`'s samples of `tick` are in the ring: draw their fates on its outgoing edges.

        `sent` (per vertex, all vertices) is False for a vehicle that sent nothing (waiting).
        """
        slot = tick % self.depth
        t = tick * self.period
        out, parts = self._plans[source]
        if out.size == 0:
            return
        for topic_index, topic in enumerate(TOPICS):
            arrival = np.where(sent.take(self.leader[out]), t, np.inf)
            row = self.arrival[topic_index, slot]
            row[out] = arrival
            for group, members, keys in parts:
                dropped, delay = fates(group.faults, keys[topic], np.full(members.size, tick), t)
                row[members] = np.where(dropped, np.inf, row[members] + delay)

    def samples(self, tick: int, edges: NDArray[np.intp]) -> EdgeSamples:
        """What the followers of `edges` hold of their leaders when deciding at `tick`."""
        t = tick * self.period
        horizon = t + self.wait + 1e-9
        ticks = self.slot_tick[:, None]
        leaders = self.leader[edges]
        for topic_index in range(len(TOPICS)):
            heard_now = (self.arrival[topic_index][:, edges] <= horizon) & (ticks >= 0)
            newest = np.where(heard_now, ticks, -1).max(axis=0)
            advanced = newest > self.latest[topic_index, edges]
            if advanced.any():  # copy the newly heard samples out of the ring while their slots hold them
                moved, slot = edges[advanced], newest[advanced] % self.depth
                lead = leaders[advanced]
                if topic_index == 0:
                    self.held_pose[moved] = self.pose[slot, lead]
                    self.held_error[moved] = self.error[slot, lead]
                    self.held_speed[moved] = self.speed[slot, lead]
                    self.held_accel[moved] = self.accel[slot, lead]
                else:
                    self.held_refvel[moved] = self.refvel[slot, lead]
                    self.held_rate[moved] = self.rate[slot, lead]
                self.latest[topic_index, moved] = newest[advanced]
        pose_tick, refvel_tick = self.latest[0, edges], self.latest[1, edges]
        self._watch(t, edges, np.maximum(pose_tick, refvel_tick))
        return EdgeSamples(
            pose=self.held_pose[edges],
            error=self.held_error[edges],
            speed=self.held_speed[edges],
            refvel=self.held_refvel[edges],
            refvel_rate=self.held_rate[edges],
            age=np.where(pose_tick >= 0, t - pose_tick * self.period, 0.0),
            refvel_age=np.where(refvel_tick >= 0, t - refvel_tick * self.period, 0.0),
            heard=(pose_tick >= 0) & (refvel_tick >= 0),
            accel=self.held_accel[edges],
        )

    def _watch(self, t: float, edges: NDArray[np.intp], newest: NDArray[np.int64]) -> None:
        silent = np.where(newest >= 0, t - newest * self.period, 0.0) > self.link_timeout + 1e-9
        changed = silent != self.lost[edges]
        if not changed.any():
            return
        for e, now_lost in zip(edges[changed].tolist(), silent[changed].tolist()):
            self.lost[e] = now_lost
            self.events.append(LinkEvent(t, self._names[self.follower[e]], self._names[self.leader[e]],
                                         "link_lost" if now_lost else "link_restored"))


@dataclass(frozen=True)
class LinkFigure:
    """How one link's pose topic fared in a simulation: the median delay of what arrived (ms) and the lost fraction."""

    latency_p50_ms: float
    loss: float


def link_figures(config: FleetConfig) -> dict[str, LinkFigure]:
    """Per link (``"leader->follower"``, every edge), the fates the simulator draws for its pose samples.

    Over every control tick of the run (``run.steps // run.control_every + 1``
    samples, one per tick): the same draws :class:`SimulatedLinks` makes, so a
    study's row tells the faults a run met without the log. A link without
    faults: 0 ms and nothing lost.
    """
    ticks = np.arange(config.run.steps // config.run.control_every + 1, dtype=np.int64)
    sent_t = ticks * config.run.control_period
    figures: dict[str, LinkFigure] = {}
    for edge in config.graph.edges:
        link = edge.label
        faults = tuple(f.params for f in config.faults if f.matches(edge.leader, edge.follower))
        if not faults:
            figures[link] = LinkFigure(0.0, 0.0)
            continue
        keys = tuple(stream_key(f.seed, link, "pose") for f in faults)
        dropped, delay = fates(faults, keys, ticks, sent_t)
        arrived = delay[~dropped]
        figures[link] = LinkFigure(float(np.median(arrived)) * 1000.0 if arrived.size else math.nan, float(dropped.mean()))
    return figures
