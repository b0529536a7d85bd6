"""The wire codec of :mod:`bus.messages`: JSON, with fast paths for fleet's own layout.

Apart from the schemas, as pymavlink keeps its generated codec apart from the
connection: a second wire format (CDR, for ROS 2) is a module beside this one.
Fleet's encoders write the header first and its fields in the model's order;
the decoders read any valid JSON, and take the fast paths where the layout is
fleet's.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Sequence

from pydantic import ValidationError
from pydantic_core import to_json

from bus.messages import MESSAGE_TYPES, Envelope, Header, Message


def encode(message: Message) -> bytes:
    """JSON bytes of a message."""
    return message.model_dump_json().encode()


# each kind's validator itself: BaseModel.model_validate_json only passes its defaults on to it, and took a
# fourth of a command's decode (benchmarks/RESULTS.md)
_VALIDATE_JSON: dict[str, Callable[[bytes], Message]] = {
    kind: cls.__pydantic_validator__.validate_json for kind, cls in MESSAGE_TYPES.items()
}


def decode(kind: str, payload: bytes) -> Message:
    """Parse and validate a payload of `kind`; raises pydantic's ValidationError."""
    return _VALIDATE_JSON[kind](payload)


# the kinds whose bodies are numbers only (what encode_rows takes), and those of numbers, then one list last
NUMERIC_KINDS = frozenset({"pose", "refvel", "cmd"})
LIST_LAST_KINDS = frozenset({"world_pose"})  # its last field: the rows its range sensor sees
ROW_KINDS = NUMERIC_KINDS | LIST_LAST_KINDS  # every kind encode_rows takes
_BODY_FIELDS: dict[str, tuple[str, ...]] = {
    kind: tuple(name for name in cls.model_fields if name != "header") for kind, cls in MESSAGE_TYPES.items()
}


def encode_fields(
    kind: str, sysid: int, compid: int, seq: int, stamp: int, t: float, values: tuple | list, boot: int = 0, instance: int = 0
) -> bytes:
    """JSON bytes of a `kind` message from plain values, without building a model.

    The fast path for bulk writers (the simulator's log): the field order and
    names come from the model, and tests decode every such payload with
    :func:`decode`, so the two cannot drift apart. `values` must hold every
    body field, in order: a short or long list raises ValueError.
    """
    fields = _BODY_FIELDS[kind]
    if len(values) != len(fields):
        raise ValueError(f"{kind}: {len(values)} values for {len(fields)} fields ({', '.join(fields)})")
    body: dict[str, object] = {
        "header": {"sysid": sysid, "compid": compid, "seq": seq, "stamp": stamp, "t": t, "boot": boot, "instance": instance}
    }
    body.update(zip(fields, values, strict=True))
    return to_json(body)


def encode_rows(
    kind: str, sysids: Sequence[int], compid: int, seq: int, stamp: int, t: float, rows: Sequence[Sequence[object]],
    boot: int = 0, instance: int = 0,
) -> list[bytes]:
    """:func:`encode_fields` of many senders' `kind` messages of one instant, the same bytes, at about half the cost.

    For the simulator's log: a tick writes a pose, a refvel and a command of
    every vehicle; for the world: a measured pose of every vehicle. Row ``i``
    holds sender ``sysids[i]``'s body values, in the model's order; every value
    must be a number (the kinds of :data:`NUMERIC_KINDS`), but for the last of a
    kind of :data:`LIST_LAST_KINDS` (a world pose's sensed neighbours), which is
    serialised on its own (an empty list costs nothing). The numbers of all rows
    are serialised by one call of the JSON serialiser that
    :func:`encode_fields` uses, and each message is filled into a template of
    its kind from their text.
    """
    if kind not in ROW_KINDS:
        raise ValueError(f"{kind}: not a kind of numbers only ({', '.join(sorted(NUMERIC_KINDS))}), nor of numbers and "
                         f"a list last ({', '.join(sorted(LIST_LAST_KINDS))})")
    fields = _BODY_FIELDS[kind]
    if len(sysids) != len(rows):
        raise ValueError(f"{kind}: {len(sysids)} senders for {len(rows)} rows")
    if not rows:
        return []
    if set(map(len, rows)) != {len(fields)}:
        raise ValueError(f"{kind}: rows of {sorted(set(map(len, rows)))} values for {len(fields)} fields ({', '.join(fields)})")
    header = b'"compid":%d,"seq":%d,"stamp":%d,"t":%b,"boot":%d,"instance":%d}' % (compid, seq, stamp, to_json(t), boot, instance)
    template = (b'{"header":{"sysid":%b,' + header.replace(b"%", b"%%")
                + b"".join(b',"%b":%%b' % name.encode() for name in fields) + b"}")
    list_last = kind in LIST_LAST_KINDS
    width = len(fields) - 1 if list_last else len(fields)
    # [[sysid,v,...],[...]]: numbers and commas only
    text = to_json([[sysid, *row[:width]] for sysid, row in zip(sysids, rows)])
    numbers = [row.split(b",") for row in text[2:-2].split(b"],[")]
    # a list or a string among the numbers: its quotes, or brackets beyond the rows' own
    if b'"' in text or text.count(b"[") != len(rows) + 1 or len(numbers) != len(rows) or set(map(len, numbers)) != {width + 1}:
        raise ValueError(f"{kind}: a value that is not a number")
    if list_last:
        for row, values in zip(numbers, rows):
            last = values[width]
            row.append(b"[]" if type(last) is list and not last else to_json(last))
    return [template % tuple(row) for row in numbers]


_HEADER_FIRST = b'{"header":{'


def decode_header(payload: bytes) -> Header:
    """The header of any fleet message (for the recorder and fault injection); raises
    pydantic's ValidationError. The body is neither parsed nor validated.

    Fleet's encoders write the header first: then only its own bytes are
    validated (up to its closing brace: a header holds numbers only), a
    third of the cost of the whole message; any other layout is parsed whole.
    """
    if payload.startswith(_HEADER_FIRST):
        end = payload.find(b"}", len(_HEADER_FIRST))
        if end > 0:
            try:
                return Header.model_validate_json(payload[len(_HEADER_FIRST) - 1:end + 1])
            except ValidationError:
                pass  # the whole message's parse decides (and names the error)
    return Envelope.model_validate_json(payload).header


_HEADER_FIRST_LEN = len(_HEADER_FIRST)
_INSTANCE_KEY = b'"instance":'
# seq and boot where fleet's encoders write them (the header first, its fields in the model's order), at a
# payload's start after a newline: JSON holds no raw newline, so in payloads joined by newlines each match
# starts a payload and none spans two. Numbers beyond 63 bits (the model allows them) do not match
HEADER_SEQ_BOOT = re.compile(
    rb'\n\{"header":\{"sysid":\d+,"compid":\d+,"seq":(\d{1,18}),"stamp":\d+,"t":[^,]*,"boot":(\d{1,18}|[1-8]\d{18})[,}]')
HEADER_BYTES = 200  # a header's longest, every number at its widest, is about 150 bytes
_INSTANCE_KEY_LEN = len(_INSTANCE_KEY)


def header_instance(payload: bytes) -> int:
    """The run instance in a payload's header (what the recorder files by); raises
    pydantic's ValidationError when there is no readable header.

    Fleet's encoders end the header with ``"instance":N}``: then the number is
    read from those bytes, about a seventh of the cost of
    :func:`decode_header`, and the header's other fields are not checked (the
    readers of a log check every message). Any other layout is validated.
    """
    if payload.startswith(_HEADER_FIRST):
        end = payload.find(b"}", _HEADER_FIRST_LEN)
        start = payload.rfind(_INSTANCE_KEY, _HEADER_FIRST_LEN, end)
        if start > 0 and payload[start - 1] == 0x2C:  # a comma before it: the key itself, not inside a string
            digits = payload[start + _INSTANCE_KEY_LEN:end]
            if digits.isdigit():  # ASCII digits only, for bytes
                return int(digits)
    return decode_header(payload).instance


def instance_test(instance: int) -> Callable[[bytes], bool]:
    """A function telling whether a payload's header holds run instance `instance`.

    ``instance_test(n)(payload)`` is ``header_instance(payload) == n``, and
    False where that raises (no readable header). For fleet's own layout (the
    header ending ``,"instance":n}``) it is one search and one comparison of
    bytes, a third of the cost of :func:`header_instance`: the recorder files
    every message of a run by it.
    """
    if instance < 0:
        raise ValueError(f"a run instance is >= 0, got {instance}")
    ending = b',"instance":%d}' % instance

    def holds(payload: bytes) -> bool:
        end = payload.find(b"}", _HEADER_FIRST_LEN)
        if end > 0 and payload.endswith(ending, 0, end + 1) and payload.startswith(_HEADER_FIRST):
            return True
        try:
            return header_instance(payload) == instance
        except ValidationError:
            return False

    return holds
