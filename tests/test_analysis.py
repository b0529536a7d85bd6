from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import config_dict
from mcap_writer import LogWriter

from bus import keys
from bus.codec import encode_fields
from fleet.analysis import RunLog, Series, load_run
from fleet.analysis.links import _sent
from fleet.config import parse_config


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


def test_the_link_table_is_the_same_whether_or_not_the_velocities_are_read(tmp_path: Path) -> None:
    """fleet report reads without velocities; the link table's refvel sent counts must not vanish with them."""
    config = parse_config(config_dict("triangle"))
    path = tmp_path / "run.mcap"
    with LogWriter(path) as writer:
        writer.add_config(config)
        for seq in range(20):  # r publishes pose and refvel; v1 reports on both links at the end
            t, stamp = 0.05 * seq, 10**9 + seq
            writer.write_raw(keys.pose("triangle", "r"), encode_fields("pose", 4, 1, seq, stamp, t, [t, 0.0, 0.0, 0, 0, 0, 2.4, 0.4, 0.0, 0.0]), stamp, stamp)
            writer.write_raw(keys.refvel("triangle", "r"), encode_fields("refvel", 4, 1, seq, stamp, t, [2.4, 0.4, 0.0, 0.0]), stamp, stamp)
        entries = [{"leader": "r", "topic": topic, "received": 20, "accepted": 18, "lost": 2, "reordered": 0, "duplicated": 0}
                   for topic in ("pose", "refvel")]
        report = encode_fields("link", 1, 1, 0, 2 * 10**9, 1.0, [entries])
        writer.write_raw(keys.link("triangle", "v1"), report, 2 * 10**9, 2 * 10**9)
    full, lean = load_run(path).links, load_run(path, velocities=False).links
    assert {(row.topic, row.sent) for row in full} == {("pose", 20), ("refvel", 20)}
    assert [row.as_dict() for row in lean] == [row.as_dict() for row in full]


@pytest.mark.parametrize("config_name", ["triangle", "wedge_body"])
def test_formation_error_is_the_formations_own_place_whatever_times_each_vehicle_has(config_name: str) -> None:
    """||place_i(t) - p_i(t)|| with the place from the graph at the reference's exact state, for vehicles that
    share their sample times (a simulator's log) and for vehicles with times of their own (fleet up's), asked
    in any order: the reference's state made once for shared times is never reused for other times."""
    config = parse_config(config_dict(config_name))
    graph, names = config.graph, config.graph.vehicles
    rng = np.random.default_rng(1)
    shared = np.linspace(0.0, 10.0, 41)
    times = {name: (shared if k % 2 == 0 else np.sort(rng.uniform(0.0, 10.0, 30 + k))) for k, name in enumerate(names)}
    series = {name: Series(t, rng.normal(size=(t.size, 3)), np.zeros((t.size, 3)), np.zeros((t.size, 2)), np.zeros((t.size, 2)))
              for name, t in times.items()}
    run = RunLog(config, series)
    for name in list(names) + list(reversed(names)):
        t, error = run.formation_error(name)
        state = config.reference_model.state(t)
        place = graph.formation_positions(state.pose, state.refvel)[:, graph.index(name)]
        expected = np.hypot(place[:, 0] - series[name].pose[:, 0], place[:, 1] - series[name].pose[:, 1])
        assert t is times[name] and np.allclose(error, expected, rtol=0, atol=1e-12), name
        assert error.shape == (times[name].size,) and error.min() > 0
