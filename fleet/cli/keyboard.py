"""A key pressed on the terminal as a toggle (``fleet replay``'s pause and resume), read apart from the work."""

from __future__ import annotations

import os
import select
import sys
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager


class Toggle:
    """On or off, flipped from a reading thread; call it to ask (the replay's ``paused()``)."""

    def __init__(self, active: bool) -> None:
        self.active = active  # whether a terminal is read at all
        self._on = threading.Event()

    def __call__(self) -> bool:
        return self._on.is_set()

    def flip(self) -> bool:
        if self._on.is_set():
            self._on.clear()
        else:
            self._on.set()
        return self._on.is_set()


@contextmanager
def space_toggles(say: Callable[[bool], None]) -> Iterator[Toggle]:
    """A :class:`Toggle` flipped by the space bar while the block runs, if standard input is a terminal (else never).

    The terminal is put in cbreak mode (keys arrive one by one, unechoed; Ctrl-C still interrupts) and restored on
    the way out.
    """
    if not sys.stdin.isatty():
        yield Toggle(False)
        return
    import termios
    import tty

    fd = sys.stdin.fileno()
    saved = termios.tcgetattr(fd)
    toggle = Toggle(True)
    done = threading.Event()

    def read() -> None:
        while not done.is_set():
            ready, _, _ = select.select([fd], [], [], 0.1)
            if ready and os.read(fd, 1) == b" ":
                say(toggle.flip())

    tty.setcbreak(fd)
    reader = threading.Thread(target=read, name="keyboard", daemon=True)
    reader.start()
    try:
        yield toggle
    finally:
        done.set()
        reader.join(timeout=1.0)
        termios.tcsetattr(fd, termios.TCSADRAIN, saved)
