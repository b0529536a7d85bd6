"""The MAVLink-style link layer: headers out, checks in, every drop counted."""

from __future__ import annotations

import json

import pytest

from bus.base import key_matches
from bus.clock import ManualClock
from bus.link import MAX_PAYLOAD, LinkPublisher, LinkReceiver
from bus.memory import MemoryBus
from bus.messages import Pose, encode_fields


def _pose(sysid: int, seq: int, x: float = 1.0) -> bytes:
    return encode_fields("pose", sysid, 1, seq, 123, 0.1 * seq, [x, 2.0, 0.3, 0.0, 0.0, 0.0])


def test_publisher_numbers_and_stamps_every_message() -> None:
    bus, clock = MemoryBus(), ManualClock()
    publisher = LinkPublisher(bus, "fleet/x/v1/cmd", "cmd", sysid=7, compid=1, clock=clock)
    publisher.send(0.0, (1.0, 0.1))
    clock.advance(0.25)
    publisher.send(0.05, (1.5, 0.2))
    headers = [json.loads(payload)["header"] for _, payload in bus.published]
    assert [h["seq"] for h in headers] == [0, 1]
    assert {h["sysid"] for h in headers} == {7}
    assert headers[1]["stamp"] - headers[0]["stamp"] == 250_000_000
    assert [h["t"] for h in headers] == [0.0, 0.05]


def test_receiver_accepts_in_order_and_counts_gaps() -> None:
    receiver = LinkReceiver("fleet/x/v2/pose", "pose", sysid=2)
    for seq in (0, 1, 4, 5):
        assert isinstance(receiver.accept(_pose(2, seq)), Pose)
    assert receiver.accepted == 4 and receiver.lost == 2 and receiver.last_seq == 5


@pytest.mark.parametrize(
    "payload, reason",
    [
        (b"\x00\xff garbage", "malformed"),
        (b'{"header": {"sysid": 2', "malformed"),
        (b'{"header":{"sysid":2,"compid":1,"seq":9,"stamp":1,"t":0},"v":1.0,"omega":0.0}', "schema"),
        (encode_fields("pose", 2, 1, 9, 1, 0.0, [float("inf"), 0, 0, 0, 0, 0]), "non_finite"),
        (b'{"header":{"sysid":2,"compid":1,"seq":9,"stamp":1,"t":0},"x":NaN,"y":0,"theta":0,"xe":0,"ye":0,"thetae":0}', "non_finite"),
        (_pose(3, 9), "sysid"),
        (_pose(2, 0), "duplicate"),
        (_pose(2, 1), "duplicate"),
        (b"{" + b" " * MAX_PAYLOAD + b"}", "oversized"),
    ],
)
def test_bad_messages_are_counted_by_reason_and_never_used(payload: bytes, reason: str) -> None:
    receiver = LinkReceiver("fleet/x/v2/pose", "pose", sysid=2)
    receiver.accept(_pose(2, 0))
    receiver.accept(_pose(2, 1))
    before = receiver.latest
    assert receiver.accept(payload) is None
    assert receiver.dropped == {reason: 1}
    assert receiver.latest is before and receiver.last_seq == 1


def test_key_matching() -> None:
    assert key_matches("fleet/r/**", "fleet/r/v1/pose")
    assert key_matches("fleet/r/*/pose", "fleet/r/v1/pose")
    assert not key_matches("fleet/r/*/pose", "fleet/r/world/v1/pose")
    assert key_matches("fleet/r/**/pose", "fleet/r/world/v1/pose")
    assert not key_matches("fleet/r/v1/pose", "fleet/r/v10/pose")


def test_reordered_duplicated_and_replayed_messages_are_told_apart() -> None:
    receiver = LinkReceiver("fleet/x/v2/pose", "pose", sysid=2)
    for seq in (0, 1, 3, 4):
        receiver.accept(_pose(2, seq))
    assert receiver.lost == 1
    assert receiver.accept(_pose(2, 2)) is None  # late: fills the gap, but a newer one is in use
    assert (receiver.lost, receiver.reordered) == (0, 1)
    assert receiver.accept(_pose(2, 3)) is None
    assert receiver.duplicated == 1
    for seq in range(5, 5000):
        receiver.accept(_pose(2, seq))
    assert receiver.accept(_pose(2, 10)) is None  # from before the window: a replay
    assert receiver.dropped == {"reordered": 1, "duplicate": 1, "old": 1}


def test_stamps_far_in_the_future_are_rejected_and_latency_is_measured() -> None:
    receiver = LinkReceiver("fleet/x/v2/pose", "pose", sysid=2, future_tolerance_ns=2_000_000_000)
    now = 10**18
    ahead = encode_fields("pose", 2, 1, 0, now + 5 * 10**9, 0.0, [0.0] * 8)
    assert receiver.accept(ahead, arrival_ns=now) is None and receiver.dropped == {"future": 1}
    fine = encode_fields("pose", 2, 1, 1, now - 3_000_000, 0.0, [0.0] * 8)
    assert receiver.accept(fine, arrival_ns=now) is not None
    assert list(receiver.latencies_ms) == [3.0]
