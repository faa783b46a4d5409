"""Bags still being written: read to their last complete record with one note; followed a refresh at a time,
each refresh reading only what was appended, until the recording closes with the arrays of a whole read.

The bags are written a batch at a time (:class:`bag_writers.GrowingBag`: the mcap package's
writer flushing each batch; rosbags' rosbag2 writer committing each batch), so what a reader
must find at each step is known: the rows of the batches written so far.
"""

from __future__ import annotations

import sqlite3
from pathlib import Path

import numpy as np
import pytest
from bag_writers import GrowingBag, Row, mixed_rows, truth, write_ros2
from conftest import cli

from aoi_trace.recorders.bags.live import Db3Live, McapLive, follow_stamps
from aoi_trace.recorders.bags.recording import Recording
from aoi_trace.recorders.bags.stamps import read_stamps

TOPICS = ("/reading", "/tagged")


def batches(rows: list[Row], k: int) -> list[list[Row]]:
    bounds = np.linspace(0, len(rows), k + 1).astype(int)
    return [rows[a:b] for a, b in zip(bounds[:-1], bounds[1:], strict=True)]


def assert_holds(rec: Recording, rows: list[Row]) -> None:
    """The recording's stamped topics hold exactly the (g, r) of these rows, in file order."""
    for topic in TOPICS:
        g, r = truth(rows, topic)
        t = rec.topic(topic)
        assert t.messages == g.size
        np.testing.assert_array_equal(t.generation_ns, g)
        np.testing.assert_array_equal(t.reception_ns, r)


def assert_same(a: Recording, b: Recording) -> None:
    """Two reads of a recording give the same topics, arrays, counts and warnings."""
    assert [t.topic for t in a.topics] == [t.topic for t in b.topics]
    for x, y in zip(a.topics, b.topics, strict=True):
        assert (x.schema, x.encoding, x.messages, x.stamp, x.reason, x.decoded) == (
            y.schema, y.encoding, y.messages, y.stamp, y.reason, y.decoded,
        )  # fmt: skip
        np.testing.assert_array_equal(x.generation_ns, y.generation_ns)
        np.testing.assert_array_equal(x.reception_ns, y.reception_ns)
    assert (a.paths, a.warnings, a.chunks) == (b.paths, b.warnings, b.chunks)


def test_mcap_without_summary_cut_mid_record_reads_to_its_last_complete_record(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rows = mixed_rows(1200)
    path = tmp_path / "live.mcap"
    bag = GrowingBag(path, "mcap")
    parts = batches(rows, 4)
    ends = []  # the file's size after each flushed batch: the end of its last complete record
    for part in parts:
        bag.write(part)
        ends.append(path.stat().st_size)
    bag.close()
    data = path.read_bytes()
    for k in (0, 2):
        for into in (0, 5, 40):  # at a record's start, inside the next record's header, inside its body
            cut = tmp_path / f"cut-{k}-{into}.mcap"
            cut.write_bytes(data[: ends[k] + into])
            rec = read_stamps(cut)
            assert_holds(rec, [row for part in parts[: k + 1] for row in part])
            (note,) = rec.warnings
            assert "without its summary" in note and "still being written" in note and "\n" not in note
            code, out, err = cli(capsys, "age", str(cut), "--json")
            assert code == 0 and out and err.count("\n") == 1 and "without its summary" in err


def test_db3_being_written_reads_its_committed_rows_with_a_note(tmp_path: Path) -> None:
    rows = mixed_rows(800)
    path = tmp_path / "bag"
    bag = GrowingBag(path, "sqlite3")
    parts = batches(rows, 3)
    try:
        bag.write(parts[0])
        bag.write(parts[1])
        rec = read_stamps(path)  # no metadata.yaml yet
        assert_holds(rec, parts[0] + parts[1])
        (note,) = rec.warnings
        assert "still being written" in note and "no metadata.yaml yet" in note and "\n" not in note
        rec = read_stamps(path / "bag.db3")  # the file alone: its own metadata table is still empty
        assert_holds(rec, parts[0] + parts[1])
        assert "metadata table is still empty" in rec.warnings[0]
    finally:
        bag.close()
    assert read_stamps(path).warnings == ()


def test_db3_with_its_write_ahead_log_not_checkpointed(tmp_path: Path) -> None:
    rows = mixed_rows(400)
    bag = write_ros2(tmp_path / "bag", rows)
    db3 = bag / "bag.db3"
    db = sqlite3.connect(db3)
    try:
        assert db.execute("PRAGMA journal_mode=WAL").fetchone()[0] == "wal"
        db.execute("PRAGMA wal_autocheckpoint=0")
        (n,) = db.execute("SELECT COUNT(*) FROM messages").fetchone()
        # the first 50 rows again, as new rows: committed to the log, not to the database file
        db.execute("INSERT INTO messages (topic_id, timestamp, data) SELECT topic_id, timestamp, data FROM messages "
                   "WHERE id <= 50 ORDER BY id")  # fmt: skip
        db.commit()
        assert (tmp_path / "bag" / "bag.db3-wal").stat().st_size > 0
        rec = read_stamps(bag)
        assert sum(t.messages for t in rec.topics) == n + 50
        first = rows[:50]
        assert_holds(rec, rows + first)
        (note,) = rec.warnings
        assert "write-ahead log not checkpointed" in note
    finally:
        db.close()


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_each_refresh_reads_only_what_was_appended_and_ends_as_a_whole_read(tmp_path: Path, storage: str) -> None:
    rows = mixed_rows(1500)
    path = tmp_path / ("live.mcap" if storage == "mcap" else "bag")
    bag = GrowingBag(path, storage)
    parts = batches(rows, 5)
    bag.write(parts[0])
    live = follow_stamps(path)
    done: list[Row] = []
    with live:
        for k, part in enumerate(parts):
            if k:
                bag.write(part)
            done += part
            before = len(live.reads) if isinstance(live, McapLive) else live.reader.rows
            rec = live.refresh()
            assert not live.closed
            assert_holds(rec, done)
            assert any("still being written" in w for w in rec.warnings)
            (span,) = live.spans[-1]
            if k:
                assert span.start == live.spans[-2][0].end  # it goes on where the last one stopped
            if isinstance(live, McapLive):
                size = path.stat().st_size
                assert span.end == size
                for offset, length in live.reads[before:]:
                    assert (k == 0 or offset >= live.spans[-2][0].end) and offset + length <= size
            else:
                assert isinstance(live, Db3Live)
                assert live.reader.rows - before == len(part)  # the rows after the last id, no others
                assert span.end - span.start == len(part) or k == 0
        bag.close()
        rec = live.refresh()
        assert live.closed
    assert_same(rec, read_stamps(path))
