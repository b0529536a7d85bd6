"""What a log says of its own state: complete, cut or damaged, and every range lost, in log and simulated time.

:mod:`fleet.log.scan` finds the lost ranges in the file's bytes and the log times around them. Here they are put
in the run's terms: simulated time (a simulator's log stamps messages with it; a runtime's log maps its log times
to the world's clock messages), and one warning sentence that ``report``, ``export``, ``plot`` and ``replay`` print.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from bus import keys
from bus.codec import decode_header
from fleet.config import FleetConfig
from fleet.log.scan import Integrity, Scan

COMPLETE, CUT, DAMAGED = "complete", "cut", "damaged"


@dataclass(frozen=True)
class LostSpan:
    """One range of a log that could not be read (times in s; None: not known)."""

    log_from: float | None  # the last message read before it, log time
    log_to: float | None  # the first read after it
    sim_from: float | None  # the same in simulated time
    sim_to: float | None
    messages: int | None  # lost, where the file's message indexes say
    reason: str

    def as_dict(self) -> dict[str, object]:
        return {"log_time_s": [self.log_from, self.log_to], "sim_time_s": [self.sim_from, self.sim_to], "messages": self.messages,
                "reason": self.reason}

    def where(self) -> str:
        def span(start: float | None, end: float | None) -> str:
            return f"{'start' if start is None else f'{start:.4g}'}–{'end' if end is None else f'{end:.4g}'} s"

        count = f", {self.messages} messages" if self.messages is not None else ""
        return f"sim t {span(self.sim_from, self.sim_to)} (log time {span(self.log_from, self.log_to)}{count}: {self.reason})"


@dataclass(frozen=True)
class LogIntegrity:
    """A log's state.

    Attributes
    ----------
    status : str
        ``complete``, ``cut`` (its writer stopped before the end: no data end) or ``damaged`` (ranges lost).
    lost : tuple of LostSpan
    last_log, last_sim : float or None
        s: the last message read, in log and simulated time.
    duration : float
        s: the run's configured duration.
    """

    status: str
    lost: tuple[LostSpan, ...] = ()
    last_log: float | None = None
    last_sim: float | None = None
    duration: float = 0.0

    @property
    def messages_lost(self) -> int | None:
        counts = [span.messages for span in self.lost]
        return sum(c for c in counts if c is not None) if any(c is not None for c in counts) else None

    def as_dict(self) -> dict[str, object]:
        return {"status": self.status, "lost": [span.as_dict() for span in self.lost], "messages_lost": self.messages_lost,
                "last_log_time_s": self.last_log, "last_sim_time_s": self.last_sim, "duration_s": self.duration}

    def warning(self, path: object) -> str | None:
        """One sentence saying where the log is cut or damaged; None for a complete log."""
        if self.status == COMPLETE:
            return None
        end = f"sim t {self.last_sim:.4g} s" if self.last_sim is not None else "its start"
        if self.status == CUT:
            return (f"{path} is cut: its writer stopped at {end} of the run's {self.duration:g} s (no data end); "
                    "what follows is only what was written before")
        spans = "; ".join(span.where() for span in self.lost)
        return f"{path} is damaged: {len(self.lost)} range{'s' if len(self.lost) > 1 else ''} lost, {spans}; the rest was read"


def world_clock(scan: Scan, config: FleetConfig) -> tuple[NDArray[np.int64], NDArray[np.float64]] | None:
    """``(log time ns, simulated t s)`` of the world's clock messages, sorted; None in a log without them (a simulator's)."""
    topic = keys.world_clock(config.run.name)
    if topic not in scan.topics:
        return None
    channel = scan.topics.index(topic)
    rows = np.flatnonzero(scan.channel == channel)
    if rows.size == 0:
        return None
    t = []
    for row in rows.tolist():
        try:
            t.append(decode_header(scan.data[row]).t)
        except ValueError:
            t.append(np.nan)
    sim = np.array(t)
    good = np.isfinite(sim)
    return scan.log_time[rows][good], sim[good]


def sim_time(log_ns: int | None, clock: tuple[NDArray[np.int64], NDArray[np.float64]] | None) -> float | None:
    """The simulated time of log time `log_ns`, by the world's clock messages (:func:`world_clock`; None: a simulator's log)."""
    if log_ns is None:
        return None
    if clock is None:
        return log_ns / 1e9  # a simulator stamps its messages with simulated time
    log, sim = clock
    if log.size == 0:
        return None
    return float(np.interp(log_ns, log, sim))


def integrity_of(scan: Scan, config: FleetConfig) -> LogIntegrity:
    """The log's state from its scan, in the run's terms."""
    return integrity_with_clock(scan, config, world_clock(scan, config))


def integrity_with_clock(scan: Scan, config: FleetConfig, clock: tuple[NDArray[np.int64], NDArray[np.float64]] | None) -> LogIntegrity:
    """:func:`integrity_of`, the world's clock (:func:`world_clock` of the same scan) already at hand."""
    found: Integrity = scan.integrity
    spans = tuple(LostSpan(None if r.after_ns is None else r.after_ns / 1e9, None if r.before_ns is None else r.before_ns / 1e9,
                           sim_time(r.after_ns, clock), sim_time(r.before_ns, clock), r.messages, r.reason) for r in found.lost)
    last = found.last_ns
    return LogIntegrity(found.status, spans, None if last is None else last / 1e9, sim_time(last, clock), config.run.duration)


def complete(config: FleetConfig, last_ns: int | None, simulated: bool) -> LogIntegrity:
    """A log found whole (:func:`fleet.log.scan.chunk_integrity`), its messages not read. `simulated`: its log times
    are simulated time (a simulator's log); else its last simulated time is not known without its messages."""
    last = None if last_ns is None else last_ns / 1e9
    return LogIntegrity(COMPLETE, (), last, last if simulated else None, config.run.duration)


def how_it_ended(scan: Scan, config: FleetConfig, integrity: LogIntegrity) -> tuple[bool, str]:
    """Whether the run the log holds ended normally, and how it ended, in words.

    A runtime's log: the world's ``finished`` event says at what simulated time it ended (before the run's
    duration: stopped, by Ctrl-C or a signal). A simulator's log: its last instant is the run's duration.
    """
    if integrity.status == CUT:
        if integrity.last_sim is None:
            return False, "cut before any message"
        return False, f"cut at sim t {integrity.last_sim:.4g} s: its writer stopped (killed, or the disk full)"
    topic = keys.world_event(config.run.name)
    finished_t = None
    if topic in scan.topics:
        channel = scan.topics.index(topic)
        for row in np.flatnonzero(scan.channel == channel).tolist():
            payload = scan.data[row]
            if b'"finished"' in payload:
                try:
                    finished_t = decode_header(payload).t
                except ValueError:
                    continue
    unheard = topic in scan.topics and finished_t is None  # a runtime's log without the world's end (its recorder stopped first)
    if finished_t is None:
        finished_t = integrity.last_sim
    if finished_t is None:
        return False, "no message read"
    period = config.run.control_period
    if unheard:
        if finished_t + period + 1e-9 < config.run.duration:
            return False, (f"stopped at sim t {finished_t:.4g} s of {config.run.duration:g} s (Ctrl-C, a signal, or a process lost; "
                           "the world's end was not recorded)")
        return False, "the world never announced the end of the run"
    if finished_t + period + 1e-9 < config.run.duration:
        return False, f"stopped at sim t {finished_t:.4g} s of {config.run.duration:g} s (Ctrl-C, a signal, or a process lost)"
    return True, f"ended at sim t {finished_t:.4g} s, as configured"
