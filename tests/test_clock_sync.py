"""Clock offsets from two-way exchanges (NTP's arithmetic and clock filter), over the memory bus too."""

from __future__ import annotations

import json

import pytest

from bus import clock_sync
from bus.clock import ManualClock
from bus.memory import MemoryBus


def test_a_symmetric_exchange_gives_the_offset_exactly() -> None:
    filt = clock_sync.ClockFilter()
    # the leader's clock is 3 s behind; 10 ms each way, 1 ms inside the leader
    t1 = 1_000_000_000_000
    t2 = t1 + 10_000_000 - 3_000_000_000
    t3 = t2 + 1_000_000
    t4 = t1 + 21_000_000
    filt.add(t1, t2, t3, t4)
    estimate = filt.estimate()
    assert estimate is not None
    assert estimate.offset == -3_000_000_000 and estimate.uncertainty == 10_000_000


def test_the_least_delayed_exchange_wins_and_bounds_the_error() -> None:
    filt = clock_sync.ClockFilter()
    true_offset = 250_000_000
    for out_ms, back_ms in ((40, 2), (5, 5), (2, 30), (8, 9)):  # asymmetric queues bias the others
        t1 = 10**12
        t2 = t1 + out_ms * 10**6 + true_offset
        t3 = t2
        t4 = t1 + (out_ms + back_ms) * 10**6
        filt.add(t1, t2, t3, t4)
    estimate = filt.estimate()
    assert estimate is not None
    assert estimate.offset == true_offset  # the symmetric 5 + 5 ms exchange
    assert abs(estimate.offset - true_offset) <= estimate.uncertainty
    filt.add(10, 0, 100, 20)  # negative delay: impossible, ignored
    assert filt.exchanges == 4


def test_answers_over_a_bus_and_bad_requests_get_an_empty_answer() -> None:
    leader_clock, follower_clock = ManualClock(start_ns=5 * 10**18), ManualClock(start_ns=5 * 10**18 + 7 * 10**9)
    bus = MemoryBus()
    bus.serve("fleet/x/v1/time", lambda payload: clock_sync.serve(leader_clock, payload))
    filt = clock_sync.ClockFilter()
    bus.sibling().ask("fleet/x/v1/time", clock_sync.request(follower_clock.wall_ns()),
                      lambda payload: filt.add_answer(payload, follower_clock.wall_ns()))
    estimate = filt.estimate()
    assert estimate is not None and estimate.offset == -7 * 10**9 and estimate.uncertainty == 0
    assert clock_sync.serve(leader_clock, b"not json") == b"{}"
    assert not filt.add_answer(b"{}", 0) and not filt.add_answer(json.dumps({"t1": "x"}).encode(), 0)


@pytest.mark.parametrize("payload", [b"", b"[]", b'{"t2": 1}'])
def test_malformed_answers_are_ignored(payload: bytes) -> None:
    filt = clock_sync.ClockFilter()
    assert not filt.add_answer(payload, 0) and filt.estimate() is None
