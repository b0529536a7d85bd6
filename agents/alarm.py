"""A timer that any thread sets or clears without waking anyone, and a sleeping thread selects on.

A vehicle's main thread sleeps until its next duty (a heartbeat, a delayed
message to release, the deadline of a measurement waiting for its leaders),
while messages arrive on Zenoh's thread. A deadline set there, after the main
thread went to sleep, must still wake it in time, and a deadline met early (the
leaders' samples came) should cost nothing: a pipe nudged at each deadline would
wake the main thread twice a tick for nothing in most ticks, a few percent of a
core at N = 100. A kernel timer (Linux ``timerfd``) is set and cleared by one
system call each, and its file descriptor becomes readable only when it fires.

Elsewhere (no ``timerfd``) the alarm is a pipe: setting it writes a byte, so the
sleeper wakes and sleeps again to its new deadline; correct, at one wake more.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import sys
import threading
import time

_CLOCK_MONOTONIC = getattr(time, "CLOCK_MONOTONIC", 1)
_TFD_NONBLOCK = os.O_NONBLOCK
_TFD_CLOEXEC = getattr(os, "O_CLOEXEC", 0o2000000)


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


class _Itimerspec(ctypes.Structure):
    _fields_ = [("it_interval", _Timespec), ("it_value", _Timespec)]


def _libc_timerfd() -> tuple[ctypes.CDLL, int] | None:
    """libc and a new timerfd, through ctypes (Python < 3.13 has no ``os.timerfd_create``); None if not Linux."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)
        fd = libc.timerfd_create(_CLOCK_MONOTONIC, _TFD_NONBLOCK | _TFD_CLOEXEC)
    except (OSError, AttributeError):
        return None
    return (libc, fd) if fd >= 0 else None


class Alarm:
    """Fires once, `delay` seconds after :meth:`set`, unless set again or cleared first.

    :meth:`fileno` is readable from the moment it fires until :meth:`acknowledge`.
    Safe from any thread; after :meth:`close` every call is a no-op.
    """

    def __init__(self, kernel_timer: bool = True) -> None:
        """`kernel_timer` False: the pipe, as where there is no ``timerfd`` (for tests)."""
        self._lock = threading.Lock()
        self._closed = False
        self._libc: ctypes.CDLL | None = None
        self._pipe_write: int | None = None
        made = getattr(os, "timerfd_create", None) if kernel_timer else None
        if made is not None:
            self._fd = made(_CLOCK_MONOTONIC, flags=_TFD_NONBLOCK | _TFD_CLOEXEC)
            self.kernel_timer = True
            return
        found = _libc_timerfd() if kernel_timer else None
        if found is not None:
            self._libc, self._fd = found
            # built once: a struct and a call made anew each time cost 10 us a set-and-clear, a vehicle's every tick
            settime = self._libc.timerfd_settime
            settime.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.POINTER(_Itimerspec), ctypes.c_void_p]
            settime.restype = ctypes.c_int
            self._settime = settime
            self._spec = _Itimerspec()
            self._value = self._spec.it_value  # a view into _spec
            self._cleared = _Itimerspec()
            self.kernel_timer = True
            return
        self._fd, self._pipe_write = os.pipe()
        os.set_blocking(self._fd, False)
        os.set_blocking(self._pipe_write, False)
        self.kernel_timer = False

    def fileno(self) -> int:
        return self._fd

    def set(self, delay: float | None) -> None:
        """Fire in `delay` s (<= 0: at once); None clears it."""
        with self._lock:
            if self._closed:
                return
            if not self.kernel_timer:
                if delay is not None:
                    try:
                        os.write(self._pipe_write, b"\0")  # type: ignore[arg-type]
                    except BlockingIOError:  # the pipe is full: the sleeper is woken anyway
                        pass
                return
            if self._libc is None:
                # a zero value disarms a timerfd: "at once" is one nanosecond
                os.timerfd_settime(self._fd, initial=0.0 if delay is None else max(delay, 1e-9))  # type: ignore[attr-defined]
                return
            if delay is None:
                spec = self._cleared
            else:
                nanoseconds = max(int(delay * 1e9), 1)
                self._value.tv_sec, self._value.tv_nsec = divmod(nanoseconds, 1_000_000_000)
                spec = self._spec
            if self._settime(self._fd, 0, spec, None) != 0:
                raise OSError(ctypes.get_errno(), "timerfd_settime failed")

    def acknowledge(self) -> None:
        """Take the alarm's expiry (or the pipe's bytes) so that its descriptor is quiet again."""
        with self._lock:
            if self._closed:
                return
            try:
                os.read(self._fd, 4096)
            except (BlockingIOError, InterruptedError):  # nothing fired
                pass

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
            for fd in (self._fd, self._pipe_write):
                if fd is not None:
                    try:
                        os.close(fd)
                    except OSError:
                        pass
