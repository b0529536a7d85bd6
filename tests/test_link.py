"""The MAVLink-style link layer: headers out, checks in, every drop counted."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from bus.base import key_matches
from bus.clock import ManualClock
from bus.codec import encode_fields
from bus.link import MAX_PAYLOAD, LinkPublisher, LinkReceiver, RowPublisher, Sender
from bus.memory import MemoryBus
from bus.messages import Pose


def _pose(sysid: int, seq: int, x: float = 1.0) -> bytes:
    return encode_fields("pose", sysid, 1, seq, 123, 0.1 * seq, [x, 2.0, 0.3, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])


def test_publisher_numbers_and_stamps_every_message() -> None:
    bus, clock = MemoryBus(), ManualClock()
    publisher = LinkPublisher(bus, "fleet/x/v1/cmd", "cmd", Sender(sysid=7, compid=1, boot=55, instance=9), clock)
    publisher.send(0.0, (1.0, 0.1))
    clock.advance(0.25)
    publisher.send(0.05, (1.5, 0.2))
    headers = [json.loads(payload)["header"] for _, payload in bus.published]
    assert [h["seq"] for h in headers] == [0, 1]
    assert {h["sysid"] for h in headers} == {7}
    assert {(h["boot"], h["instance"]) for h in headers} == {(55, 9)}
    assert headers[1]["stamp"] - headers[0]["stamp"] == 250_000_000
    assert [h["t"] for h in headers] == [0.0, 0.05]


def test_a_row_publisher_sends_on_each_key_what_its_own_publisher_would() -> None:
    """The world's poses: one send, a message on every key, each key numbered as by a publisher of its own."""
    sender = Sender(sysid=0, compid=2, boot=55, instance=9)
    names = [f"fleet/x/world/v{i}/pose" for i in range(1, 6)]
    rows_of = [[[float(i), 2.0 * i + k, -0.5, [] if i % 2 else [[1.0, 2.0, 0.3, 1.5, -0.1, 3.0]]] for i in range(5)] for k in range(3)]
    together, alone = MemoryBus(), MemoryBus()
    row_publisher = RowPublisher(together, names, "world_pose", sender, ManualClock())
    publishers = [LinkPublisher(alone, key, "world_pose", sender, ManualClock()) for key in names]
    for k, rows in enumerate(rows_of):
        row_publisher.send(0.05 * k, rows)
        for publisher, row in zip(publishers, rows):
            publisher.send(0.05 * k, row)
    assert together.published == alone.published
    assert [key for key, _ in together.published] == names * 3
    received = {key: LinkReceiver(key, "world_pose", 0, instance=9) for key in names}
    assert all(received[key].accept(payload) is not None for key, payload in together.published)
    assert {receiver.last_seq for receiver in received.values()} == {2}
    with pytest.raises(ValueError, match="4 rows for 5 keys"):
        row_publisher.send(1.0, rows_of[0][:4])
    with pytest.raises(ValueError, match="event: encode_rows takes only cmd, pose, refvel, world_pose"):
        RowPublisher(together, names, "event", sender, ManualClock())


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
        (encode_fields("pose", 2, 1, 9, 1, 0.0, [float("inf"), 0, 0, 0, 0, 0, 0.0, 0.0, 0.0, 0.0]), "non_finite"),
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
    ahead = encode_fields("pose", 2, 1, 0, now + 5 * 10**9, 0.0, [0.0] * 10)
    assert receiver.accept(ahead, arrival_ns=now) is None and receiver.dropped == {"future": 1}
    fine = encode_fields("pose", 2, 1, 1, now - 3_000_000, 0.0, [0.0] * 10)
    assert receiver.accept(fine, arrival_ns=now) is not None
    assert receiver.last_latency_ms == 3.0 and receiver.latency_ms.count == 1


def _from(boot: int, seq: int, x: float = 1.0, instance: int = 0) -> bytes:
    return encode_fields("pose", 2, 1, seq, 123, 0.1 * seq, [x, 2.0, 0.3, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], boot=boot, instance=instance)


def test_a_restarted_sender_is_accepted_at_once_and_counted() -> None:
    receiver = LinkReceiver("fleet/x/v2/pose", "pose", sysid=2)
    for seq in range(500):
        assert receiver.accept(_from(1, seq)) is not None
    first = receiver.accept(_from(2, 0, x=7.0))  # the new incarnation numbers from 0 again
    assert first is not None and first.x == 7.0 and receiver.change == "restarted"
    assert all(receiver.accept(_from(2, seq)) is not None for seq in range(1, 50))
    assert receiver.restarts == 1 and receiver.outliers == 0 and receiver.boot == 2
    assert receiver.accept(_from(1, 500)) is None  # the dead incarnation's straggler: the new one is confirmed
    assert receiver.dropped == {"old": 1} and receiver.boot == 2 and receiver.lost == 0


def test_one_forged_sequence_number_never_locks_out_the_real_sender() -> None:
    receiver = LinkReceiver("fleet/x/v2/pose", "pose", sysid=2)
    for seq in range(100):
        receiver.accept(_from(1, seq))
    forged = receiver.accept(_from(1, 10**15, x=99.0))  # the same incarnation, seq 10^15
    assert forged is not None and receiver.change == "jumped"
    back = receiver.accept(_from(1, 100, x=3.0))  # the real sender goes on: back to its stream
    assert back is not None and back.x == 3.0 and receiver.change == "outlier"
    assert receiver.accept(_from(1, 10**15 + 1)) is None  # the outlier's stream stays rejected
    assert all(receiver.accept(_from(1, seq)) is not None for seq in range(101, 200))
    assert receiver.outliers == 1 and receiver.last_seq == 199 and receiver.lost == 0


def test_one_forged_incarnation_never_locks_out_the_real_sender() -> None:
    receiver = LinkReceiver("fleet/x/v2/pose", "pose", sysid=2)
    for seq in range(100):
        receiver.accept(_from(1, seq))
    assert receiver.accept(_from(777, 10**15)) is not None and receiver.change == "restarted"
    assert receiver.accept(_from(1, 100)) is not None and receiver.change == "outlier"
    assert receiver.restarts == 0 and receiver.outliers == 1 and receiver.boot == 1
    assert all(receiver.accept(_from(1, seq)) is not None for seq in range(101, 150))


def test_a_long_outage_is_a_jump_the_real_stream_then_confirms() -> None:
    receiver = LinkReceiver("fleet/x/v2/pose", "pose", sysid=2)
    for seq in range(10):
        receiver.accept(_from(1, seq))
    assert receiver.accept(_from(1, 10 + 2 * LinkReceiver.WINDOW)) is not None  # past the window: a jump
    assert receiver.accept(_from(1, 11 + 2 * LinkReceiver.WINDOW)) is not None and receiver.change == ""
    assert receiver.outliers == 0 and receiver.accept(_from(1, 10)) is None  # the old stream is forgotten now


def test_another_run_instance_is_dropped_and_counted() -> None:
    receiver = LinkReceiver("fleet/x/v2/pose", "pose", sysid=2, instance=5)
    assert receiver.accept(_from(1, 0, instance=6)) is None
    assert receiver.accept(_from(1, 1, instance=5)) is not None
    assert receiver.dropped == {"instance": 1} and receiver.accepted == 1


def test_encode_fields_refuses_a_short_or_long_body() -> None:
    with pytest.raises(ValueError, match="6 values for 10 fields"):
        encode_fields("pose", 2, 1, 0, 0, 0.0, [0.0] * 6)
    with pytest.raises(ValueError, match="3 values for 2 fields"):
        encode_fields("cmd", 2, 1, 0, 0, 0.0, [0.0] * 3)


def test_zenoh_open_errors_become_one_line_reasons_naming_the_endpoint() -> None:
    from bus.settings import BusSettings, listen_conflict
    from bus.zenoh_bus import describe_open_error

    settings = BusSettings("client", (), ("tcp/10.9.9.9:7447",))
    in_use = ("Can not create a new TCP listener bound to tcp/127.0.0.1:7991: [127.0.0.1:7991: Address already in use "
              "(os error 98) at /root/.cargo/git/checkouts/zenoh/io/tcp.rs:61.] at /root/x.rs:338.")
    assert describe_open_error(RuntimeError(in_use), settings).startswith("cannot listen on tcp/127.0.0.1:7991: the address is in use")
    unreachable = "Unable to connect to any of [Single(tcp/10.9.9.9:7447)]. Timeout! at /root/orchestrator.rs:388."
    assert describe_open_error(RuntimeError(unreachable), settings) == "cannot reach tcp/10.9.9.9:7447: no router or world answers there"
    import socket

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        assert "is in use" in listen_conflict(f"tcp/127.0.0.1:{port}")
    assert listen_conflict(f"tcp/127.0.0.1:{port}") == ""  # free again
    assert listen_conflict("udp/127.0.0.1:1") == ""  # only tcp is checked


def test_a_runs_own_hub_port_is_free_and_outside_the_ports_the_kernel_hands_its_processes(tmp_path: Path,
                                                                                          monkeypatch: pytest.MonkeyPatch) -> None:
    """The hub listens last: a port the kernel could give a peer's listener first made a run fail 'address in use'."""
    import socket

    from bus import settings

    low, high = settings.ephemeral_port_range()
    assert 1024 < low <= high
    ports = {settings.free_loopback_port() for _ in range(50)}
    assert all(max(1024, low - 16384) <= port < low for port in ports) and len(ports) > 40
    for port in list(ports)[:5]:
        with socket.socket() as probe:
            probe.bind(("127.0.0.1", port))  # free when chosen
    narrow = tmp_path / "ip_local_port_range"
    narrow.write_text("20000\t20001\n")
    monkeypatch.setattr(settings, "PORT_RANGE_FILE", str(narrow))
    assert settings.ephemeral_port_range() == (20000, 20001)
    assert 3616 <= settings.free_loopback_port() < 20000
    monkeypatch.setattr(settings, "PORT_RANGE_FILE", str(tmp_path / "absent"))
    assert settings.ephemeral_port_range() == (49152, 65535)  # IANA's, where there is no /proc


def test_a_stream_change_names_its_event() -> None:
    receiver = LinkReceiver("fleet/x/v2/pose", "pose", sysid=2)
    receiver.accept(_from(1, 0))
    assert receiver.change_event() is None
    receiver.accept(_from(2, 0))
    assert receiver.change_event() == ("sender_restarted", "pose: new incarnation (boot 2), heard again at once")
    receiver.accept(_from(1, 1))  # the old incarnation goes on: the new one was an outlier
    assert receiver.change_event() == ("outlier_rejected", "pose: back to the sender's own stream at seq 1")
