"""A simulator log's stored series: the messages' numbers to the bit, used only where they are the file's."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest
from conftest import config_dict
from mcap.reader import make_reader
from mcap.writer import Writer

from fleet.analysis import RunLog, load_run, report
from fleet.config import parse_config
from fleet.log.format import LogWarning
from fleet.log.reader import LogReader
from fleet.log.series import (
    ATTACHMENT,
    MEDIA_TYPE,
    SeriesFormatError,
    StoredSeries,
    decode,
)
from fleet.log.summary import read_attachment
from fleet.sim.to_log import simulate_to_log


def _simulated(tmp_path: Path, name: str = "triangle", faults: bool = False, duration: float = 12.0) -> Path:
    data = config_dict(name)
    data["run"]["duration"] = duration
    if faults:
        data["faults"] = [{"link": "v1->v3", "blackout": [[3.0, 6.0]]}]
        data["links"] = {"link_timeout": 1.0, "max_age": 0.5, "hold_s": 1.0}
    path = tmp_path / f"{name}.mcap"
    simulate_to_log(parse_config(data), path)
    return path


def _same(a: RunLog, b: RunLog) -> None:
    assert list(a.series) == list(b.series)
    for name, series in a.series.items():
        for column in ("t", "pose", "error", "command", "refvel"):
            np.testing.assert_array_equal(getattr(series, column), getattr(b.series[name], column), err_msg=f"{name} {column}")
    assert (a.events, a.links, a.secured, a.config) == (b.events, b.links, b.secured, b.config)


def _no_message_read(monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse(*_args: object, **_kwargs: object) -> None:
        raise AssertionError("the messages were read")

    monkeypatch.setattr(LogReader, "scan", refuse)


@pytest.mark.parametrize(("name", "faults"), [("triangle", False), ("triangle", True), ("wedge_body", False)])
@pytest.mark.parametrize("velocities", [True, False])
def test_the_stored_series_are_the_messages_numbers(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, name: str,
                                                    faults: bool, velocities: bool) -> None:
    path = _simulated(tmp_path, name, faults)
    from_messages = load_run(path, velocities, stored=False)
    with monkeypatch.context() as patch:
        _no_message_read(patch)
        from_columns = load_run(path, velocities)
    _same(from_columns, from_messages)
    if faults:
        assert {e.what for e in from_columns.events} >= {"link_lost", "link_restored"}
    if not velocities:
        assert np.isnan(from_columns.series["v1"].command).all() and np.isnan(from_columns.series["v1"].refvel).all()
    assert [r.as_dict() for r in report(from_columns)] == [r.as_dict() for r in report(from_messages)]


def _copy(source: Path, target: Path, keep_message: int = -1, attachment: bytes | None = None) -> None:
    """`source` rewritten by mcap's writer, as a tool would: metadata, every message but number `keep_message`,
    and the attachments (their data replaced by `attachment` if given)."""
    with open(source, "rb") as stream, open(target, "wb") as out:
        reader = make_reader(stream)
        writer = Writer(out)
        writer.start(profile="fleet", library="test")
        schemas: dict[int, int] = {}
        channels: dict[int, int] = {}
        for record in reader.iter_metadata():
            writer.add_metadata(record.name, record.metadata)
        for number, (schema, channel, message) in enumerate(reader.iter_messages(log_time_order=False)):
            if number == keep_message:
                continue  # the one message dropped
            if schema.id not in schemas:
                schemas[schema.id] = writer.register_schema(schema.name, schema.encoding, schema.data)
            if channel.id not in channels:
                channels[channel.id] = writer.register_channel(channel.topic, channel.message_encoding, schemas[schema.id])
            writer.add_message(channels[channel.id], message.log_time, message.data, message.publish_time, message.sequence)
        for stored in reader.iter_attachments():
            writer.add_attachment(stored.create_time, stored.log_time, stored.name, stored.media_type,
                                  attachment if attachment is not None else stored.data)
        writer.finish()


def test_a_file_with_other_messages_than_when_stored_is_read_from_its_messages(tmp_path: Path) -> None:
    path = _simulated(tmp_path, duration=4.0)
    copied, filtered = tmp_path / "copied.mcap", tmp_path / "filtered.mcap"
    _copy(path, copied)
    assert LogReader(copied).stored_series() is not None  # a faithful copy keeps them usable
    _copy(path, filtered, keep_message=40)  # one message of v-something dropped, the attachment kept
    assert read_attachment(open(filtered, "rb"), ATTACHMENT) is not None
    assert LogReader(filtered).stored_series() is None
    _same(load_run(filtered), load_run(filtered, stored=False))


def test_a_cut_or_damaged_log_is_read_from_its_messages(tmp_path: Path) -> None:
    path = _simulated(tmp_path, duration=4.0)
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[:-100])  # no footer, no summary
    assert LogReader(cut).stored_series() is None
    found = read_attachment(open(path, "rb"), ATTACHMENT)
    assert found is not None and found.media_type == MEDIA_TYPE
    at = data.index(found.data)
    damaged = tmp_path / "damaged.mcap"
    damaged.write_bytes(data[:at + 10] + bytes([data[at + 10] ^ 0xFF]) + data[at + 11:])
    with pytest.warns(LogWarning, match="CRC does not match"):
        assert LogReader(damaged).stored_series() is None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", LogWarning)
        _same(load_run(damaged), load_run(path, stored=False))
    unreadable = tmp_path / "unreadable.mcap"
    _copy(path, unreadable, attachment=b"not zstd at all")
    with pytest.warns(LogWarning, match="damaged stored series"):
        assert LogReader(unreadable).stored_series() is None


def _series(k: int = 4, names: tuple[str, ...] = ("v1", "r")) -> StoredSeries:
    rng = np.random.default_rng(1)
    v = len(names)
    return StoredSeries(names, np.arange(k) * 0.5, rng.normal(size=(v, k, 3)), rng.normal(size=(v, k, 3)),
                        rng.normal(size=(v, k, 2)), rng.normal(size=(v, k, 2)), (b'{"a":1}', b'{"b":2}'), 17)


def test_stored_series_round_trip_bit_for_bit_and_the_same_bytes_every_time() -> None:
    series = _series()
    data = series.encode()
    assert data == _series().encode()
    back = decode(data)
    assert (back.names, back.events, back.message_count) == (series.names, series.events, 17)
    for column in ("t", "pose", "error", "command", "refvel"):
        np.testing.assert_array_equal(getattr(back, column), getattr(series, column))
        assert getattr(back, column).flags.writeable
    empty = StoredSeries(("r",), np.zeros(0), np.zeros((1, 0, 3)), np.zeros((1, 0, 3)), np.zeros((1, 0, 2)), np.zeros((1, 0, 2)), (), 0)
    assert decode(empty.encode()).events == ()


def test_stored_series_name_what_is_wrong() -> None:
    with pytest.raises(ValueError, match=r"pose must have shape \(2, 4, 3\)"):
        StoredSeries(("v1", "r"), np.zeros(4), np.zeros((2, 3, 3)), np.zeros((2, 4, 3)), np.zeros((2, 4, 2)), np.zeros((2, 4, 2)), (), 0)
    with pytest.raises(ValueError, match="newline"):
        StoredSeries(("r",), np.zeros(1), np.zeros((1, 1, 3)), np.zeros((1, 1, 3)), np.zeros((1, 1, 2)), np.zeros((1, 1, 2)), (b"a\nb",), 0)
    with pytest.raises(SeriesFormatError, match="damaged"):
        decode(b"junk")
    import zstandard

    raw = zstandard.ZstdDecompressor().decompress(_series().encode())
    with pytest.raises(SeriesFormatError, match="version 2"):
        decode(zstandard.ZstdCompressor().compress(raw.replace(b'"version":1', b'"version":2')))
    with pytest.raises(SeriesFormatError, match="damaged"):
        decode(zstandard.ZstdCompressor().compress(raw[:-40]))  # columns cut short


def test_a_simulator_logs_the_bytes_encode_fields_makes(tmp_path: Path) -> None:
    """The log's pose, refvel and cmd payloads (encoded a tick at a time) are encode_fields' of their values."""
    from bus import keys
    from bus.codec import decode as decode_message
    from bus.codec import encode_fields
    from bus.messages import MESSAGE_TYPES
    from fleet.log.reader import LogReader

    path = _simulated(tmp_path, duration=3.0)
    checked = 0
    for topic, payload, _log_time, _publish_time in LogReader(path).raw():
        if topic.startswith("foxglove/"):
            continue  # Foxglove's own schemas
        kind = keys.parse(topic).kind
        if kind not in ("pose", "refvel", "cmd"):
            continue
        message = decode_message(kind, payload)
        h = message.header
        values = [getattr(message, name) for name in MESSAGE_TYPES[kind].model_fields if name != "header"]
        assert payload == encode_fields(kind, h.sysid, h.compid, h.seq, h.stamp, h.t, values, h.boot, h.instance), topic
        checked += 1
    run = load_run(path)
    ticks = run.series["v1"].t.size
    assert ticks == 31  # 3 s logged at 10 Hz, both ends
    assert checked == ticks * (3 * len(run.vehicles) + 2)  # each vehicle's three kinds and the reference's pose and refvel
