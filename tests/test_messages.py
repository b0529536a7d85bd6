"""Message encoding: the header read alone agrees with the whole message's validation, and so does the instance read alone."""

from __future__ import annotations

import pytest
from pydantic import ValidationError

from bus.link import LinkPublisher, Sender
from bus.clock import ManualClock
from bus.memory import MemoryBus
from bus.messages import Envelope, decode_header, encode_fields, header_instance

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
