"""Bulk decoding of logged messages into columns: the fast path, and the same result as the models."""

from __future__ import annotations

import numpy as np
import pytest

from bus.codec import encode_fields
from bus.messages import COMPID_CONTROLLER, MESSAGE_TYPES
from fleet.log import columns as log_columns
from fleet.log.columns import FIELDS, decode_columns


def _payloads(kind: str, count: int) -> list[bytes]:
    rng = np.random.default_rng(3)
    return [encode_fields(kind, 1 + k % 7, COMPID_CONTROLLER, k, 10_000 + k, 0.01 * k, rng.normal(size=len(FIELDS[kind])).tolist(),
                          boot=k % 2) for k in range(count)]


@pytest.mark.parametrize("kind", sorted(FIELDS))
def test_the_columns_of_a_kind_are_all_of_its_models_fields(kind: str) -> None:
    # a field missing here sends every batch of the kind the slow way (as adding v_rate to pose once did)
    assert set(FIELDS[kind]) | {"header"} == set(MESSAGE_TYPES[kind].model_fields)


@pytest.mark.parametrize("kind", sorted(FIELDS))
def test_clean_messages_take_the_bulk_path_and_decode_as_the_models_do(kind: str) -> None:
    payloads = _payloads(kind, 50)
    bulk = log_columns._bulk(kind, payloads)
    assert bulk is not None
    slow = log_columns._one_by_one(kind, payloads)
    for name in ("index", "t", "seq", "boot", "values"):
        np.testing.assert_array_equal(getattr(bulk, name), getattr(slow, name), err_msg=name)
    assert bulk.values.shape == (50, len(FIELDS[kind]))


def test_a_bad_message_in_a_batch_is_dropped_and_the_rest_kept() -> None:
    payloads = _payloads("pose", 10)
    payloads[3] = payloads[3].replace(b'"x":', b'"x":"oops","was":', 1)
    payloads[6] = b"not json"
    columns = decode_columns("pose", payloads)
    assert columns.index.tolist() == [0, 1, 2, 4, 5, 7, 8, 9]
    np.testing.assert_array_equal(columns.seq, [0, 1, 2, 4, 5, 7, 8, 9])
    assert np.isfinite(columns.values).all()
