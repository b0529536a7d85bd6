"""How the links of a run fared: each follower's receptions and losses per leader topic, and the processes' restarts."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from itertools import pairwise

import numpy as np
from numpy.typing import NDArray

from bus.messages import DecisionRecord, Event, LinkReport
from fleet.log.reader import LogRecord

Array = NDArray[np.float64]


@dataclass(frozen=True)
class LinkRow:
    """One leader topic as heard by one follower, over a whole log.

    ``sent`` is what the leader sent over the span the follower listened (its
    link reports' accepted and lost, by sequence number, summed over the
    follower's incarnations): messages before the follower first heard the
    leader, after its last report, or while the follower itself was down
    (a restart, reported apart) are no loss of the link.
    ``sent_by_leader`` is what the recorder heard the leader publish up to the
    follower's last report; ``longest_gap_s`` is the oldest leader sample any
    of the follower's decisions had to use (simulated s).
    """

    leader: str
    follower: str
    topic: str
    sent: int
    received: int
    lost_pct: float
    latency_p50_ms: float
    latency_p95_ms: float
    latency_max_ms: float
    longest_gap_s: float
    link_lost_events: int
    dropped: dict[str, int]
    sent_by_leader: int = 0

    def as_dict(self) -> dict[str, object]:
        return dict(self.__dict__)


@dataclass(frozen=True)
class Restart:
    """A process of the run that came back as a new incarnation (a new ``boot``)."""

    process: str
    down_from: float  # s of log time: its old incarnation's last heartbeat
    back_at: float  # s of log time: its new incarnation's first
    down_from_t: float | None  # the same in simulated time (None: not known)
    back_at_t: float | None

    @property
    def downtime(self) -> float:
        """s of log time (wall) it was not heard."""
        return self.back_at - self.down_from

    def as_dict(self) -> dict[str, object]:
        return {"process": self.process, "down_from_t": self.down_from_t, "back_at_t": self.back_at_t, "downtime_s": self.downtime}


@dataclass(frozen=True)
class FaultWindow:
    """Formation error of the affected followers during and after one fault interval."""

    link: str
    start: float
    end: float
    during_max: dict[str, float]
    after_max: dict[str, float]

    def as_dict(self) -> dict[str, object]:
        return dict(self.__dict__)


class LinkTally:
    """Gathers what the per-link table needs (one pass with :func:`load_run`): the small topics
    record by record (:meth:`add`), the leaders' pose and refvel headers as columns (:meth:`add_sent`)."""

    def __init__(self) -> None:
        # (leader, topic) -> parts of (heard at ns, boot, seq), in log-time order
        self._sent_at: dict[tuple[str, str], list[tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]]] = {}
        self._samples: dict[str, list[tuple[NDArray[np.int64], NDArray[np.int64], Array]]] = {}  # leader -> (boot, seq, t)
        self._reports: dict[str, dict[int, tuple[LinkReport, int]]] = {}  # follower -> boot -> latest report, when heard
        self._beats: dict[str, dict[int, list[int]]] = {}  # process -> boot -> log times of its heartbeats
        self._lost_events: dict[tuple[str, str], int] = {}
        self._decisions: list[tuple[str, float, list[tuple[str, int, int]]]] = []

    def add_sent(self, leader: str, topic: str, heard_at: NDArray[np.int64], boot: NDArray[np.int64], seq: NDArray[np.int64],
                 t: Array | None = None) -> None:
        """Messages `leader` sent on `topic` (pose, refvel): when the recorder heard them and their headers;
        for poses also their ``t`` (the decisions' sample ages come from them)."""
        self._sent_at.setdefault((leader, topic), []).append((np.asarray(heard_at), np.asarray(boot), np.asarray(seq)))
        if t is not None:
            self._samples.setdefault(leader, []).append((np.asarray(boot), np.asarray(seq), np.asarray(t)))

    def add(self, record: LogRecord) -> None:
        m = record.message
        if record.kind == "heartbeat" and record.vehicle is not None:
            self.add_sent(record.vehicle, record.kind, np.array([record.log_time]), np.array([m.header.boot]), np.array([m.header.seq]))
            self._beats.setdefault(record.vehicle, {}).setdefault(m.header.boot, []).append(record.log_time)
        elif isinstance(m, LinkReport) and record.vehicle is not None:
            self._reports.setdefault(record.vehicle, {})[m.header.boot] = (m, record.log_time)
        elif isinstance(m, Event) and m.what == "link_lost":
            key = (m.leader, m.vehicle)
            self._lost_events[key] = self._lost_events.get(key, 0) + 1
        elif isinstance(m, DecisionRecord) and record.vehicle is not None and m.used:
            self._decisions.append((record.vehicle, m.header.t, [(u.leader, u.boot, u.pose_seq) for u in m.used]))

    def _sample_times(self) -> dict[tuple[str, int, int], float]:
        """(leader, boot, pose seq) -> t, for the leaders the decisions name."""
        leaders = {leader for _follower, _t, used in self._decisions for leader, _boot, _seq in used}
        times: dict[tuple[str, int, int], float] = {}
        for leader in leaders:
            for boot, seq, t in self._samples.get(leader, []):
                times.update(zip(zip([leader] * t.size, boot.tolist(), seq.tolist()), t.tolist()))
        return times

    def rows(self) -> tuple[LinkRow, ...]:
        if not self._reports:
            return ()
        sample_t = self._sample_times()
        gaps: dict[tuple[str, str], float] = {}
        for follower, t, used in self._decisions:  # after the pass: a sample may be logged after its use
            for leader, boot, seq in used:
                sent = sample_t.get((leader, boot, seq))
                if sent is not None:
                    gaps[(leader, follower)] = max(gaps.get((leader, follower), 0.0), t - sent)
        rows = []
        for follower, by_boot in sorted(self._reports.items()):
            incarnations = [by_boot[boot] for boot in sorted(by_boot)]
            reported_at = max(at for _report, at in incarnations)
            latest = max(incarnations, key=lambda item: item[1])[0]
            for entry in latest.links:
                # the follower's own count over each of its incarnations: what it accepted, and the gaps in the
                # leader's sequence numbers between what it heard
                same = [e for report_msg, _at in incarnations for e in report_msg.links if (e.leader, e.topic) == (entry.leader, entry.topic)]
                accepted, lost = sum(e.accepted for e in same), sum(e.lost for e in same)
                injected = sum(e.injected_drops for e in same)
                total = accepted + lost
                pose = entry.topic == "pose"
                rows.append(LinkRow(
                    leader=entry.leader, follower=follower, topic=entry.topic, sent=total, received=accepted,
                    lost_pct=100.0 * lost / total if total else 0.0,
                    latency_p50_ms=entry.latency_p50_ms, latency_p95_ms=entry.latency_p95_ms, latency_max_ms=entry.latency_max_ms,
                    longest_gap_s=gaps.get((entry.leader, follower), 0.0) if pose else 0.0,
                    link_lost_events=self._lost_events.get((entry.leader, follower), 0) if pose else 0,
                    dropped={**entry.dropped, **({"injected": injected} if injected else {})},
                    sent_by_leader=_sent(self._sent_at.get((entry.leader, entry.topic), []), reported_at),
                ))
        return tuple(rows)

    def restarts(self, to_sim: Callable[[int], float | None]) -> tuple[Restart, ...]:
        """Every process that came back as a new incarnation, with how long it was not heard."""
        found = []
        for process, by_boot in sorted(self._beats.items()):
            spans = sorted((min(times), max(times)) for times in by_boot.values())
            for (_first, last), (first, _end) in pairwise(spans):
                found.append(Restart(process, last / 1e9, first / 1e9, to_sim(last), to_sim(first)))
        return tuple(sorted(found, key=lambda r: r.back_at))


def _sent(parts: list[tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]], until: int) -> int:
    """Messages a publisher sent up to `until`: its highest seq + 1 per incarnation (boot), summed."""
    if not parts:
        return 0
    heard_at = np.concatenate([part[0] for part in parts])
    boot = np.concatenate([part[1] for part in parts])
    seq = np.concatenate([part[2] for part in parts])
    before = heard_at <= until
    return sum(int(seq[before & (boot == b)].max()) + 1 for b in np.unique(boot[before]).tolist())
