from __future__ import annotations

from fleet.analysis import _sent


def test_sent_counts_from_sequence_numbers_across_restarts() -> None:
    heard = [(10, 3), (20, 4), (30, 6), (40, 0), (50, 1), (60, 2)]  # recorder missed 0-2 and 5; restart at 40
    assert _sent(heard, until=35) == 7
    assert _sent(heard, until=100) == 7 + 3
    assert _sent([], until=100) == 0
