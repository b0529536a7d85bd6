"""Pieces every agent process shares: inbox queue, heartbeats, stopping, the end of the run."""

from __future__ import annotations

import os
import select
import signal
import socket
import threading
import time
from collections import Counter, deque
from dataclasses import dataclass, field
from typing import Protocol

from bus import keys
from bus.base import Bus
from bus.clock import Clock
from bus.link import LinkPublisher, LinkReceiver, Sender
from bus.messages import WORLD_SYSID, Heartbeat

HEARTBEAT_PERIOD = 1.0  # s of wall time
FINISHED = "finished"  # the world's heartbeat status once the run is over: everyone ends
WORLD_SILENCE = 30.0  # s of wall time without the world's heartbeat, once heard: the run is over
STOP_DEADLINE = 4  # s a process has to end after SIGTERM before the kernel ends it (SIGALRM)
PARENT_FD_ENV = "FLEET_PARENT_FD"  # a pipe from the launcher: EOF when it is gone
PARENT_PID_ENV = "FLEET_PARENT_PID"


class Inbox:
    """Transport threads put ``(key, payload, arrival_ns)``; the agent's thread takes them, in order.

    A deque, whose append and pop are atomic under the GIL: a callback takes no lock (a queue's put takes
    two, and its get two more: at N = 100 the world takes 2000 commands a second). Only a taker waiting in
    :meth:`get` is woken through a condition. One thread takes.
    """

    def __init__(self, clock: Clock) -> None:
        self._items: deque[tuple[str, bytes, int]] = deque()
        self._clock = clock
        self._waiting = 0  # takers inside get(): only then does a callback notify
        self._arrived = threading.Condition(threading.Lock())

    def callback(self, key: str, payload: bytes) -> None:
        self._items.append((key, payload, self._clock.wall_ns()))
        # a taker that counted itself after this append finds the item before it waits
        if self._waiting:
            with self._arrived:
                self._arrived.notify()

    def get(self, timeout: float) -> tuple[str, bytes, int] | None:
        """The oldest item, waiting up to `timeout` s of wall time for one; None if none came."""
        if not self._items:
            deadline = time.monotonic() + max(0.0, timeout)
            with self._arrived:
                self._waiting += 1
                try:
                    while not self._items:
                        remaining = deadline - time.monotonic()
                        if remaining <= 0:
                            return None
                        self._arrived.wait(remaining)
                finally:
                    self._waiting -= 1
        try:
            return self._items.popleft()
        except IndexError:  # only if a second thread took it meanwhile (one should take)
            return None

    def drain(self) -> list[tuple[str, bytes, int]]:
        """Every item there is now, oldest first (without waiting)."""
        items = []
        take = self._items.popleft
        while True:
            try:
                items.append(take())
            except IndexError:
                return items


@dataclass
class Rates:
    """Message counts for the heartbeat's rx/tx rates."""

    rx: int = 0
    tx: int = 0
    _last_rx: int = 0
    _last_tx: int = 0
    _last_time: float | None = None

    def per_second(self, now: float) -> tuple[float, float]:
        if self._last_time is None or now <= self._last_time:
            rates = (0.0, 0.0)
        else:
            span = now - self._last_time
            rates = ((self.rx - self._last_rx) / span, (self.tx - self._last_tx) / span)
        self._last_rx, self._last_tx, self._last_time = self.rx, self.tx, now
        return rates


@dataclass
class Heartbeater:
    """Publishes a heartbeat every :data:`HEARTBEAT_PERIOD` of wall time."""

    publisher: LinkPublisher
    role: str
    clock: Clock
    rates: Rates = field(default_factory=Rates)
    next_due: float = 0.0
    secured: bool = False  # the process's session authenticated (fleet secrets)

    def due(self) -> bool:
        return self.clock.monotonic() >= self.next_due

    def beat(
        self,
        t: float,
        status: str,
        subscriptions: tuple[str, ...],
        leader_age: dict[str, float] | None = None,
        dropped: Counter[str] | None = None,
        heard: list[str] | None = None,
        state: tuple[float, tuple[float, float, float], tuple[float, float]] | None = None,
    ) -> None:
        """Publish one heartbeat at simulated time `t`; `state` (a vehicle's): ``(t, pose, command)`` of its latest command."""
        now = self.clock.monotonic()
        rx, tx = self.rates.per_second(now)
        self.publisher.send_message(
            {
                "role": self.role,
                "status": status,
                "subscriptions": list(subscriptions),
                "leader_age": leader_age or {},
                "rx_rate": rx,
                "tx_rate": tx,
                "dropped": dict(dropped or {}),
                "pid": os.getpid(),
                "host": socket.gethostname(),
                "secured": self.secured,
                "heard": heard or [],
                **({"pose_t": state[0], "pose": state[1], "command": state[2]} if state is not None else {}),
            },
            t,
        )
        self.rates.tx += 1
        self.next_due = now + HEARTBEAT_PERIOD


def heartbeater(bus: Bus, run: str, name: str, role: str, sender: Sender, clock: Clock) -> Heartbeater:
    return Heartbeater(LinkPublisher(bus, keys.heartbeat(run, name), "heartbeat", sender, clock), role, clock, secured=bus.secured)


def total_dropped(receivers: list[LinkReceiver]) -> Counter[str]:
    total: Counter[str] = Counter()
    for receiver in receivers:
        total.update(receiver.dropped)
    return total


class Stop(Protocol):
    """What agents need of a stop request (:class:`StopFlag`, or ``threading.Event`` in tests)."""

    def is_set(self) -> bool: ...

    def wait(self, timeout: float | None = None) -> bool: ...


class RunWatch:
    """Follows the world's heartbeat to tell when the run is over.

    The world says so (status ``finished``), or falls silent for
    :data:`WORLD_SILENCE` after having been heard. Feed it the payloads of
    :func:`bus.keys.heartbeat` of the world (safe from a transport thread:
    only assignments).
    """

    def __init__(self, run: str, clock: Clock, instance: int | None, silence: float = WORLD_SILENCE) -> None:
        self.key = keys.heartbeat(run, keys.WORLD)
        self.receiver = LinkReceiver(self.key, "heartbeat", WORLD_SYSID, instance=instance)
        self._clock = clock
        self._silence = silence
        self.heard_at: float | None = None
        self.finished = False
        self.ran = False  # the world's clock ran (it said "running"): a process that did nothing then failed

    def on_payload(self, key: str, payload: bytes) -> None:
        message = self.receiver.accept(payload)
        if isinstance(message, Heartbeat):
            self.heard_at = self._clock.monotonic()
            if message.status.startswith("running"):
                self.ran = True
            if message.status == FINISHED:
                self.finished = True

    def world_finished(self) -> None:
        """The world said on another topic that the run is over (its clock's last message): it was heard."""
        self.finished = True
        if self.heard_at is None:
            self.heard_at = self._clock.monotonic()

    def ended(self) -> str:
        """Why the run is over, or "" while it goes on."""
        if self.finished:
            return "the world finished the run"
        if self.heard_at is not None and self._clock.monotonic() - self.heard_at > self._silence:
            return f"the world fell silent for more than {self._silence:g} s"
        return ""


class StopFlag:
    """A stop request that a signal handler may set.

    ``threading.Event.set`` takes a lock, and a handler that runs while the
    main thread holds it in ``Event.wait`` deadlocks the process. This sets
    a plain flag and writes a byte to a pipe (both async-signal-safe);
    :meth:`wait` sleeps in ``select`` on that pipe. Same interface as the
    parts of ``threading.Event`` the agents use.
    """

    def __init__(self) -> None:
        self._read, self._write = os.pipe()
        os.set_blocking(self._read, False)
        os.set_blocking(self._write, False)
        self._set = False

    def set(self) -> None:
        self._set = True
        try:
            os.write(self._write, b"\0")
        except OSError:  # the pipe is full or closed: the flag alone does it
            pass

    def is_set(self) -> bool:
        return self._set

    def fileno(self) -> int:
        """Readable once set: for a select that also waits on something else (a vehicle's :class:`agents.alarm.Alarm`)."""
        return self._read

    def wait(self, timeout: float | None = None) -> bool:
        if not self._set:
            try:
                select.select([self._read], [], [], timeout)
            except (OSError, ValueError):  # closed
                pass
        return self._set

    def close(self) -> None:
        for fd in (self._read, self._write):
            try:
                os.close(fd)
            except OSError:
                pass


def stop_on_signals() -> StopFlag:
    """A flag set by SIGINT or SIGTERM (install from the main thread).

    The handler only sets the flag and arms ``alarm(STOP_DEADLINE)``: if the
    process has not ended by then, SIGALRM's default action ends it, so a
    stop request always ends the process within :data:`STOP_DEADLINE` s.
    """
    stop = StopFlag()

    def handler(signum: int, frame: object) -> None:
        stop.set()
        signal.alarm(STOP_DEADLINE)

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
    return stop


def die_with_launcher() -> None:
    """When started by ``fleet up``: end this process when the launcher is gone.

    Two independent ways, both set up here in the child itself (no
    ``preexec_fn`` in the multi-threaded launcher): the kernel's parent-death
    signal (SIGTERM, whose handler stops the process), and a pipe from the
    launcher, inherited by this process only, that reads EOF when the
    launcher dies for any reason. A launcher that is already gone is noticed
    here too.
    """
    fd_text, parent_text = os.environ.get(PARENT_FD_ENV), os.environ.get(PARENT_PID_ENV)
    if not fd_text or not parent_text:
        return  # started by hand
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass
    if os.getppid() != int(parent_text):  # the launcher died before the line above
        os.kill(os.getpid(), signal.SIGTERM)
    fd = int(fd_text)

    def watch() -> None:
        try:
            while os.read(fd, 64):  # the launcher never writes: returns b"" at its death
                pass
        except OSError:
            pass
        os.kill(os.getpid(), signal.SIGTERM)  # the handler stops the process cleanly
        time.sleep(STOP_DEADLINE + 1.0)
        os._exit(1)  # nothing ran the handler: end regardless

    threading.Thread(target=watch, name="launcher-watch", daemon=True).start()
