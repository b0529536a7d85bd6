"""Message encoding: the header read alone agrees with the whole message's validation, and so does the instance read alone."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError

from bus.clock import ManualClock
from bus.codec import (
    decode,
    decode_header,
    encode_fields,
    header_instance,
    instance_test,
)
from bus.link import LinkPublisher, Sender
from bus.memory import MemoryBus
from bus.messages import Envelope

GOOD = encode_fields("pose", 3, 1, 12345, 1_765_000_000_000_000_000, 12.5, [1.0, 2.0, 0.5, 0.1, 0.2, 0.3, 1.0, 0.1, 0.0, 0.0],
                     boot=1_765_000_000_000_000_000, instance=7)


def test_the_header_read_first_is_the_envelopes_header() -> None:
    assert decode_header(GOOD) == Envelope.model_validate_json(GOOD).header
    assert decode_header(GOOD).boot == 1_765_000_000_000_000_000  # ints stay exact


@pytest.mark.parametrize("payload", [
    b'{"header":{"sysid":1}}',  # fields missing
    b'{"header":{"sysid":-1,"compid":1,"seq":0,"stamp":0,"t":0.0}}',  # out of range
    b'{"header":{"sysid":1,"compid":1,"seq":0,"stamp":0,"t":0.0,"extra":"}"}}',  # a brace in a string: parsed whole, refused
    b'{"header":{"sysid":1,"compid":1,"seq":0,"stamp":0,"t":NaN}}',
    b'not json',
])
def test_bad_headers_are_refused_either_way(payload: bytes) -> None:
    with pytest.raises(ValidationError):
        decode_header(payload)


def test_another_key_order_is_parsed_whole() -> None:
    payload = b'{"x":1,"header":{"sysid":1,"compid":2,"seq":3,"stamp":4,"t":0.5}}'
    assert decode_header(payload).compid == 2


def test_the_instance_read_from_the_bytes_is_the_headers() -> None:
    assert header_instance(GOOD) == 7
    # what send_message (a pydantic dump) writes ends its header the same way
    bus = MemoryBus()
    LinkPublisher(bus, "fleet/r/v1/event", "event", Sender(3, 1, 5, instance=2**62), ManualClock()).send_message(
        {"vehicle": "v1", "leader": "", "what": "x", "detail": "y"}, 1.0)
    payload = bus.published[0][1]
    assert header_instance(payload) == decode_header(payload).instance == 2**62


@pytest.mark.parametrize("payload, instance", [
    (b'{"x":1,"header":{"sysid":1,"compid":2,"seq":3,"stamp":4,"t":0.5,"instance":9}}', 9),  # another layout: validated
    (b'{"header":{"instance":4,"sysid":1,"compid":2,"seq":3,"stamp":4,"t":0.5}}', 4),  # not last: validated
    (b'{"header":{"sysid":1,"compid":2,"seq":3,"stamp":4,"t":0.5}}', 0),  # none: the default
])
def test_other_layouts_fall_back_to_the_validated_header(payload: bytes, instance: int) -> None:
    assert header_instance(payload) == instance


@pytest.mark.parametrize("payload", [
    b'{"header":{"sysid":1,"compid":2,"seq":3,"stamp":4,"t":0.5,"instance":-1}}',
    b'{"header":{"sysid":1,"compid":2,"seq":3,"stamp":4,"t":0.5,"instance":\xd9\xa3}}',  # a non-ASCII digit
    b'not json',
    b'',
])
def test_no_readable_instance_is_refused(payload: bytes) -> None:
    with pytest.raises(ValidationError):
        header_instance(payload)


INSTANCE_CASES = [
    GOOD,
    encode_fields("pose", 3, 1, 1, 0, 0.5, [0.0] * 10, instance=0),
    encode_fields("pose", 3, 1, 1, 0, 0.5, [0.0] * 10, instance=17),  # 7 is its last digit, not its number
    b'{"header":{"sysid":1,"compid":2,"seq":3,"stamp":4,"t":0.5,"instance":07}}',  # not JSON: a leading zero
    b'{"x":1,"header":{"sysid":1,"compid":2,"seq":3,"stamp":4,"t":0.5,"instance":7}}',  # another layout
    b'{"header":{"instance":7,"sysid":1,"compid":2,"seq":3,"stamp":4,"t":0.5}}',  # not last
    b'{"header":{"sysid":1,"compid":2,"seq":3,"stamp":4,"t":0.5}}',  # none: 0
    b'{"header":{"sysid":1,"compid":1,"seq":0,"stamp":0,"t":0.0,"extra":",\\"instance\\":7}"}}',  # in a string
    b'{"header":{"sysid":1,"compid":2,"seq":3,"stamp":4,"t":0.5,"instance":-7}}',
    b'not json',
    b'',
]


def _reference(payload: bytes, instance: int) -> bool:
    try:
        return header_instance(payload) == instance
    except ValidationError:
        return False


@pytest.mark.parametrize("instance", [0, 7, 17])
@pytest.mark.parametrize("payload", INSTANCE_CASES)
def test_the_instance_test_is_header_instance_compared(payload: bytes, instance: int) -> None:
    assert instance_test(instance)(payload) is _reference(payload, instance)


def test_the_instance_test_accepts_its_own_and_no_other() -> None:
    seven, zero = instance_test(7), instance_test(0)
    assert [seven(payload) for payload in INSTANCE_CASES[:7]] == [True, False, False, True, True, True, False]
    assert [zero(payload) for payload in INSTANCE_CASES[:7]] == [False, True, False, False, False, False, True]
    assert not any(seven(payload) or zero(payload) for payload in INSTANCE_CASES[8:])
    with pytest.raises(ValueError, match="instance"):
        instance_test(-1)


@pytest.mark.parametrize("kind", ["pose", "refvel", "cmd"])
def test_encode_rows_makes_the_bytes_encode_fields_makes(kind: str) -> None:
    from bus.codec import encode_rows
    from bus.messages import MESSAGE_TYPES

    width = len(MESSAGE_TYPES[kind].model_fields) - 1
    rng = np.random.default_rng(3)
    rows = rng.normal(scale=10.0, size=(50, width)).tolist()
    # the awkward floats: signed zero, tiny, huge, subnormal, integral
    rows[0] = ([-0.0, 1e-7, 1e300, 5e-324, 1.0, -2.0] * 2)[:width]
    rows[1] = ([123456789.125, -1e-300, 0.1, 2.5e16] * 3)[:width]
    sysids = [int(s) for s in rng.integers(1, 65535, size=50)]
    for seq, stamp, t, boot, instance in ((0, 0, 0.0, 0, 0), (7, 1_765_000_000_123_456_789, 1234.5678, 99, 3)):
        made = encode_rows(kind, sysids, 1, seq, stamp, t, rows, boot, instance)
        assert made == [encode_fields(kind, s, 1, seq, stamp, t, row, boot, instance) for s, row in zip(sysids, rows)]
        assert [decode(kind, payload).header.sysid for payload in made] == sysids
    assert encode_rows(kind, [], 1, 0, 0, 0.0, []) == []


def test_encode_rows_makes_the_bytes_encode_fields_makes_for_world_poses_with_and_without_neighbours() -> None:
    """The world's poses of every vehicle in one call: numbers, then the sensed neighbours' list last."""
    from bus.codec import encode_rows

    rng = np.random.default_rng(5)
    rows: list[list[object]] = [[*rng.normal(scale=10.0, size=3).tolist(), []] for _ in range(20)]
    rows[3][3] = [[*rng.normal(size=5).tolist(), 2.0]]  # (dx, dy, theta, v, omega, sysid)
    rows[7][3] = [(*rng.normal(size=5).tolist(), 4.0), [-0.0, 1e-7, 1e300, 5e-324, 2.0, 1.0]]
    rows[9] = [-0.0, 123456789.125, 5e-324, []]
    sysids = [0] * len(rows)
    made = encode_rows("world_pose", sysids, 2, 41, 1_765_000_000_123_456_789, 12.35, rows, 77, 5)
    assert made == [encode_fields("world_pose", 0, 2, 41, 1_765_000_000_123_456_789, 12.35, row, 77, 5) for row in rows]
    decoded = [decode("world_pose", payload) for payload in made]
    assert [len(message.neighbours) for message in decoded] == [len(row[3]) for row in rows]  # type: ignore[arg-type]
    assert decoded[7].neighbours[1] == (-0.0, 1e-7, 1e300, 5e-324, 2.0, 1.0)


def test_encode_rows_names_what_is_wrong() -> None:
    from bus.codec import encode_rows

    with pytest.raises(ValueError, match="event: not a kind of numbers only"):
        encode_rows("event", [1], 1, 0, 0, 0.0, [["a", "b", "c", "d"]])
    with pytest.raises(ValueError, match="not a number"):  # only a world pose's last value is a list
        encode_rows("world_pose", [0], 2, 0, 0, 0.0, [[1.0, [2.0], 3.0, []]])
    with pytest.raises(ValueError, match="2 senders for 1 rows"):
        encode_rows("cmd", [1, 2], 1, 0, 0, 0.0, [[1.0, 2.0]])
    with pytest.raises(ValueError, match=r"rows of \[1, 2\] values for 2 fields"):
        encode_rows("cmd", [1, 2], 1, 0, 0, 0.0, [[1.0], [1.0, 2.0]])
    with pytest.raises(ValueError, match="not a number"):
        encode_rows("cmd", [1], 1, 0, 0, 0.0, [[1.0, "2"]])
    with pytest.raises(ValueError, match="not a number"):
        encode_rows("cmd", [1], 1, 0, 0, 0.0, [[1.0, [2.0, 3.0]]])
    with pytest.raises(ValueError, match="not a number"):  # a list of one number has as many commas as a number
        encode_rows("cmd", [1, 2], 1, 0, 0, 0.0, [[1.0, 2.0], [1.0, [2.0]]])


def test_seq_and_boot_are_read_where_every_encoder_writes_them() -> None:
    """HEADER_SEQ_BOOT (what fleet.log.completeness reads) against the models' own encoder, encode_fields and
    encode_rows, at the widest numbers a header takes (19-digit stamps and boots, a negative time)."""
    from bus.codec import HEADER_BYTES, HEADER_SEQ_BOOT, encode, encode_rows
    from bus.messages import Event, Header

    for seq, stamp, t, boot in ((0, 0, 0.0, 0), (123_456_789_012, 1_797_595_796_591_230_871, -1234.5678e-9, 8_999_999_999_999_999_999)):
        header = Header(sysid=65535, compid=255, seq=seq, stamp=stamp, t=t, boot=boot, instance=2**62)
        payloads = [encode(Event(header=header, vehicle="v1", leader="r", what="link_lost", detail="x" * 500)),
                    encode_fields("cmd", 65535, 255, seq, stamp, t, [1.0, 2.0], boot, 2**62),
                    *encode_rows("pose", [65535], 255, seq, stamp, t, [[0.5] * 10], boot, 2**62)]
        for payload in payloads:
            found = HEADER_SEQ_BOOT.match(b"\n" + payload[:HEADER_BYTES])
            assert found is not None, payload[:HEADER_BYTES]
            assert (int(found.group(1)), int(found.group(2))) == (seq, boot)
