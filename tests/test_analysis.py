from __future__ import annotations

import numpy as np

from fleet.analysis import _sent


def _parts(heard: list[tuple[int, int, int]]) -> list:
    """The (heard at, boot, seq) triples as LinkTally keeps them: column arrays."""
    return [tuple(np.array(column, dtype=np.int64) for column in zip(*heard))] if heard else []


def test_sent_counts_from_sequence_numbers_across_restarts() -> None:
    # (heard at, boot, seq): the recorder missed 0-2 and 5; a restart (boot 2) at 40
    heard = [(10, 1, 3), (20, 1, 4), (30, 1, 6), (40, 2, 0), (50, 2, 1), (60, 2, 2)]
    assert _sent(_parts(heard), until=35) == 7
    assert _sent(_parts(heard), until=100) == 7 + 3
    assert _sent([], until=100) == 0
    assert _sent(_parts(heard[:3]) + _parts(heard[3:]), until=100) == 7 + 3  # in several parts


def test_sent_is_not_fooled_by_a_late_message_of_the_old_incarnation() -> None:
    heard = [(10, 1, 5), (20, 2, 0), (25, 1, 6), (30, 2, 1)]  # boot 1's last message heard after the restart
    assert _sent(_parts(heard), until=100) == 7 + 2
