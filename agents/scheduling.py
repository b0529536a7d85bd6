"""CPU scheduling of an agent process: a lower priority (nice), or real-time (SCHED_FIFO) for the world.

On an overloaded machine (100 vehicle processes on two cores) the world, which
every vehicle depends on, waits for a core among the runnable vehicles and
its ticks come late. Nice values only weigh its share of the CPU; a real-time
policy runs it as soon as it wakes. Linux needs a privilege for that (root,
``CAP_SYS_NICE``, or a real-time priority limit, ``ulimit -r``), so it is
asked for explicitly: ``fleet up --world-rt-priority N``.

On Linux a thread inherits its creator's policy and niceness, and both are
set per thread: what is set before a process's bus opens is what Zenoh's
threads get.
"""

from __future__ import annotations

import os
import resource
import threading
from pathlib import Path

MAX_NICE = 19  # the largest nice increment Linux applies
MAX_RT_PRIORITY = 99  # SCHED_FIFO's priorities are 1 to 99 on Linux
_CAP_SYS_NICE = 23  # its bit in /proc/self/status's CapEff


def check_nice(increment: int, option: str) -> None:
    """Raise ValueError naming `option` unless `increment` is a nice increment fleet applies (0 to 19)."""
    if not 0 <= increment <= MAX_NICE:
        raise ValueError(f"{option} must be from 0 to {MAX_NICE}, got {increment}")


def _thread_ids() -> list[int]:
    """The ids of this process's threads (Linux /proc; none elsewhere)."""
    tasks = Path("/proc/self/task")
    return [int(task.name) for task in tasks.iterdir()] if tasks.is_dir() else []


def lower_priority(increment: int) -> None:
    """Lower this process's CPU priority by `increment`, every thread of it.

    ``os.nice`` sets the calling thread's only: the threads already there
    (numpy's BLAS pool, zenoh's, a server's) are set one by one, and those
    started later inherit it. (The view process calls it once its server
    listens, the others before their threads start.)
    """
    os.nice(increment)
    me = threading.get_native_id()
    for tid in _thread_ids():
        if tid == me:
            continue
        try:
            os.setpriority(os.PRIO_PROCESS, tid, min(MAX_NICE, os.getpriority(os.PRIO_PROCESS, tid) + increment))
        except OSError:  # a thread that ended meanwhile
            pass


def _has_sys_nice() -> bool:
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("CapEff:"):
                return bool(int(line.split()[1], 16) >> _CAP_SYS_NICE & 1)
    except (OSError, ValueError, IndexError):
        pass
    return False


def check_rt_priority(priority: int, option: str) -> None:
    """Raise ValueError naming `option` unless this process may run at real-time `priority` (1 to 99).

    Permitted with ``CAP_SYS_NICE`` (root has it) or a real-time priority
    limit (``RLIMIT_RTPRIO``, ``ulimit -r``) of at least `priority`; the
    processes a launcher starts inherit both.
    """
    if not 1 <= priority <= MAX_RT_PRIORITY:
        raise ValueError(f"{option} must be from 1 to {MAX_RT_PRIORITY}, got {priority}")
    limit, _hard = resource.getrlimit(resource.RLIMIT_RTPRIO)
    if not _has_sys_nice() and not (limit == resource.RLIM_INFINITY or limit >= priority):
        raise ValueError(f"{option} {priority} needs root, CAP_SYS_NICE or a real-time priority limit of at least {priority} "
                         f"(ulimit -r is {limit} here)")


def use_realtime(priority: int) -> None:
    """Run the calling thread, and the threads it starts from now on, as ``SCHED_FIFO`` at `priority`.

    The threads already there (numpy's BLAS pool) keep their policy: a pool that
    spins while waiting for work must not do it at a real-time priority. The
    caller checks first (:func:`check_rt_priority`, naming its option).

    Raises
    ------
    ValueError
        The kernel refused it (e.g. a container's root without CAP_SYS_NICE in
        effect for it, or a priority out of range).
    """
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except OSError as error:
        raise ValueError(f"SCHED_FIFO priority {priority} was refused: {error}") from None


def running_realtime() -> bool:
    """Whether the calling thread runs at a real-time policy (``SCHED_FIFO`` or ``SCHED_RR``)."""
    return os.sched_getscheduler(0) in (os.SCHED_FIFO, os.SCHED_RR)


def realtime_threads() -> tuple[int, int, int]:
    """``(threads at SCHED_FIFO, all threads, the calling thread's priority or 0)`` of this process."""
    fifo = total = 0
    for tid in _thread_ids():
        try:
            policy = os.sched_getscheduler(tid)
        except OSError:  # a thread that ended meanwhile
            continue
        total += 1
        fifo += policy == os.SCHED_FIFO
    own = os.sched_getparam(0).sched_priority if os.sched_getscheduler(0) == os.SCHED_FIFO else 0
    return fifo, total, own
