"""The vehicle's alarm: set and cleared from any thread, selected on by the sleeping one."""

from __future__ import annotations

import select
import sys
import threading
import time

import pytest

from agents.alarm import Alarm


def _fires_within(alarm: Alarm, seconds: float) -> bool:
    readable, _, _ = select.select([alarm.fileno()], [], [], seconds)
    return bool(readable)


@pytest.mark.parametrize("kernel_timer", [True, False])
def test_a_set_alarm_wakes_a_sleeper_and_is_quiet_once_acknowledged(kernel_timer: bool) -> None:
    alarm = Alarm(kernel_timer=kernel_timer)
    try:
        assert alarm.kernel_timer == (kernel_timer and sys.platform.startswith("linux"))
        assert not _fires_within(alarm, 0.0)
        started = time.monotonic()
        threading.Thread(target=alarm.set, args=(0.05,)).start()  # set from another thread, as a transport's
        assert _fires_within(alarm, 10.0)
        if alarm.kernel_timer:
            assert time.monotonic() - started >= 0.045  # when it was set for, not at once
        alarm.acknowledge()
        assert not _fires_within(alarm, 0.0)
        alarm.set(0.0)  # due already: at once
        assert _fires_within(alarm, 10.0)
    finally:
        alarm.close()
    alarm.set(0.01)  # closed: nothing, and no error
    alarm.acknowledge()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the kernel timer (timerfd) is Linux's")
def test_a_cleared_or_reset_kernel_alarm_does_not_fire() -> None:
    alarm = Alarm()
    try:
        alarm.set(0.05)
        alarm.set(None)  # a deadline met early: nobody is woken
        assert not _fires_within(alarm, 0.3)
        alarm.set(0.05)
        alarm.set(5.0)  # moved: not at the first time
        assert not _fires_within(alarm, 0.3)
    finally:
        alarm.close()
