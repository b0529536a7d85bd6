"""The scale benchmark's floor (benchmarks/null_vehicle.py) sends what fleet's receivers take as a vehicle's."""

from __future__ import annotations

import pytest
from conftest import benchmark_module

from bus.codec import encode_fields
from bus.link import LinkReceiver
from bus.messages import COMPID_CONTROLLER, Command, DecisionRecord, Pose, RefVel


@pytest.fixture(scope="module")
def null_vehicle():
    return benchmark_module("null_vehicle")


def test_its_messages_pass_a_fleet_receiver_in_sequence(null_vehicle) -> None:
    bodies = null_vehicle.bodies_of(["v1", "v2"], boot=77)
    expected = {"cmd": Command, "pose": Pose, "refvel": RefVel, "decision": DecisionRecord}
    for kind, cls in expected.items():
        receiver = LinkReceiver(f"fleet/run/{kind}", kind, 5, instance=9)
        for seq in range(3):
            payload = null_vehicle.message_of(bodies[kind], 5, seq, 1_000 + seq, 0.05 * seq, 77, 9)
            message = receiver.accept(payload, 2_000 + seq)
            assert isinstance(message, cls), (kind, receiver.dropped)
            assert (message.header.seq, message.header.t, message.header.boot, message.header.instance) == (seq, 0.05 * seq, 77, 9)
        assert receiver.accepted == 3 and receiver.lost == 0
    decision = LinkReceiver("fleet/run/decision", "decision", 5, instance=9).accept(
        null_vehicle.message_of(bodies["decision"], 5, 0, 1, 0.0, 77, 9), 2)
    assert [used.leader for used in decision.used] == ["v1", "v2"]
    # the body is as long as a vehicle's: the same encoder, the same field count
    real = encode_fields("pose", 5, 1, 0, 1, 0.0, [0.123456789] * 10, 77, 9)
    assert len(null_vehicle.message_of(bodies["pose"], 5, 0, 1, 0.0, 77, 9)) == len(real)


def test_with_fleets_codec_it_sends_the_same_bytes(null_vehicle) -> None:
    """--codec only adds fleet's encoder's work: the payloads are those of the constant bodies."""
    values = null_vehicle.body_values(["r"], boot=3)
    bodies = null_vehicle.bodies_of(["r"], boot=3)
    for kind in null_vehicle.KINDS:
        for seq in range(3):
            t = 0.05 * seq
            encoded = encode_fields(kind, 4, COMPID_CONTROLLER, seq, 10**18 + seq, t, values[kind], 3, 8)
            assert encoded == null_vehicle.message_of(bodies[kind], 4, seq, 10**18 + seq, t, 3, 8), kind


def test_it_reads_the_time_of_any_fleet_payload(null_vehicle) -> None:
    payload = encode_fields("world_pose", 0, 2, 3, 4, 12.345, [1.0, 2.0, 0.5, []], 6, 7)
    assert null_vehicle.time_of(payload) == 12.345
    assert null_vehicle.time_of(encode_fields("pose", 1, 1, 0, 0, 1e-05, [0.0] * 10)) == 1e-05
