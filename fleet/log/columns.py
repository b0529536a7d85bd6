"""Many logged messages of one kind decoded at once into column arrays.

Decoding a log message by message through pydantic costs about 12 us each;
a 1000-vehicle log has 300 000 of them. Here the payloads of one kind are
parsed as one JSON array and checked as columns (the kinds' :data:`FIELDS`
must be all of their models' fields, or every batch takes the slow way; a
test holds them together): every message must have
exactly the model's keys, numbers of the right type and range, finite
floats. What passes is what :func:`bus.codec.decode` would accept; if
any payload fails the checks, the whole batch is decoded message by message
through the models instead (the same result, slower), and invalid messages
are dropped, as :func:`fleet.log.reader.iter_records` drops them.
"""

from __future__ import annotations

import gc
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from operator import itemgetter

import numpy as np
from numpy.typing import NDArray
from pydantic_core import from_json

from bus.codec import decode
from bus.messages import MESSAGE_TYPES, Header

Array = NDArray[np.float64]

# the body fields kept per kind, in column order
FIELDS: dict[str, tuple[str, ...]] = {
    "pose": ("x", "y", "theta", "xe", "ye", "thetae", "v", "omega", "v_rate", "omega_rate"),
    "refvel": ("v_hat", "omega_hat", "v_hat_rate", "omega_hat_rate"),
    "cmd": ("v", "omega"),
}
_HEADER_FIELDS = tuple(Header.model_fields)
_HEADER_INTS = ("sysid", "compid", "seq", "stamp", "boot", "instance")
_HEADER_MAX = np.array([65535, 255] + [np.iinfo(np.int64).max] * 4, dtype=np.int64)
_GET_HEADER, _GET_T, _GET_HEADER_INTS = itemgetter("header"), itemgetter("t"), itemgetter(*_HEADER_INTS)


@dataclass(frozen=True)
class Columns:
    """M decoded messages of one kind.

    Attributes
    ----------
    index : ndarray of int, shape (M,)
        Position of each message in the batch handed in (invalid ones are missing).
    t : ndarray, shape (M,)
        Header ``t``, s.
    seq, boot : ndarray of int64, shape (M,)
        Header ``seq`` and ``boot``.
    values : ndarray, shape (M, F)
        The :data:`FIELDS` of the kind, in that order.
    """

    index: NDArray[np.intp]
    t: Array
    seq: NDArray[np.int64]
    boot: NDArray[np.int64]
    values: Array


def decode_columns(kind: str, payloads: list[bytes]) -> Columns:
    """Decode `payloads` of `kind` (one of :data:`FIELDS`) into :class:`Columns`."""
    if kind not in FIELDS:
        raise ValueError(f"no column decoding for {kind!r}; known: {', '.join(FIELDS)}")
    if not payloads:
        return Columns(np.zeros(0, dtype=np.intp), np.zeros(0), np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64),
                       np.zeros((0, len(FIELDS[kind]))))
    columns = _bulk(kind, payloads)
    return columns if columns is not None else _one_by_one(kind, payloads)


@contextmanager
def _collector_paused() -> Iterator[None]:
    """No cyclic garbage collection meanwhile: parsing makes only acyclic dicts and lists, and the collector's
    passes over them, as they pile up, cost a quarter of the decoding (0.49 against 0.65 s for 101 000 poses)."""
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_enabled:
            gc.enable()


def _bulk(kind: str, payloads: list[bytes]) -> Columns | None:
    """All payloads at once, or None if any of them is not a clean message."""
    fields = FIELDS[kind]
    if set(fields) | {"header"} != set(MESSAGE_TYPES[kind].model_fields):
        return None  # a kind whose optional fields are not all kept: take the models' way
    with _collector_paused():
        try:
            # pydantic's Rust JSON parser (the one the models use): 0.23 s for 101 000 poses against json's 0.59 s
            decoded = from_json(b"[" + b",".join(payloads) + b"]")
        except ValueError:
            return None
        return _checked(kind, payloads, decoded)


def _checked(kind: str, payloads: list[bytes], decoded: object) -> Columns | None:
    """The columns of the parsed batch `decoded`, or None if any message is not a clean one of `kind`."""
    fields = FIELDS[kind]
    if not isinstance(decoded, list):
        return None
    if len(decoded) != len(payloads):
        return None  # a payload held several values
    try:
        # exactly the model's keys: as many keys as fields, and every field there (itemgetter raises otherwise)
        if set(map(type, decoded)) != {dict} or set(map(len, decoded)) != {len(fields) + 1}:
            return None
        headers = list(map(_GET_HEADER, decoded))
        if set(map(type, headers)) != {dict} or set(map(len, headers)) != {len(_HEADER_FIELDS)}:
            return None
        ints = np.array(list(map(_GET_HEADER_INTS, headers)))
        t = np.array(list(map(_GET_T, headers)))
        values = np.array(list(map(itemgetter(*fields), decoded)))
    except (KeyError, TypeError, ValueError, OverflowError):
        return None
    # a float, string, null or nested value makes an array of another kind (the models, in lax mode, take
    # booleans as numbers, and integral floats as ints: those few go the models' way)
    if ints.dtype.kind != "i" or t.dtype.kind not in "if" or values.dtype.kind not in "if" or values.ndim != 2:
        return None
    if (ints < 0).any() or (ints > _HEADER_MAX).any():
        return None
    t, values = t.astype(float), values.astype(float)
    if not (np.isfinite(t).all() and np.isfinite(values).all()):
        return None
    return Columns(np.arange(len(payloads)), t, ints[:, 2].copy(), ints[:, 4].copy(), values)


def _one_by_one(kind: str, payloads: list[bytes]) -> Columns:
    """Through the message models, dropping what they reject."""
    fields = FIELDS[kind]
    index, rows = [], []
    for position, payload in enumerate(payloads):
        try:
            message = decode(kind, payload)
        except ValueError:
            continue
        header = message.header
        index.append(position)
        rows.append((header.t, header.seq, header.boot) + tuple(getattr(message, name) for name in fields))
    table = np.array(rows, dtype=float).reshape(len(rows), 3 + len(fields))
    seq_boot = np.array([row[1:3] for row in rows], dtype=np.int64).reshape(len(rows), 2)
    return Columns(np.array(index, dtype=np.intp), table[:, 0].copy(), seq_boot[:, 0].copy(), seq_boot[:, 1].copy(),
                   table[:, 3:].copy())
