"""Message encoding: the header read alone agrees with the whole message's validation."""

from __future__ import annotations

import pytest
from pydantic import ValidationError

from bus.messages import Envelope, decode_header, encode_fields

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
