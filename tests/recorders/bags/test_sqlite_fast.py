"""The db3 fast path's ways of reading a topic's first bytes: joined as they are (UTF-8), as hex (another
encoding), in two halves on two threads (a long topic): each gives the stamps the bag was written with."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import numpy as np
import pytest
from bag_writers import mixed_rows, truth, write_ros2

import aoi_trace.recorders.bags.sqlite as db3
from aoi_trace.recorders.bags.stamps import read_stamps


def assert_as_written(path: Path, rows: list[tuple[str, str, int, int, float]]) -> None:
    rec = read_stamps(path)
    for topic in ("/reading", "/tagged"):
        g, r = truth(rows, topic)
        t = rec.topic(topic)
        np.testing.assert_array_equal(t.generation_ns, g)
        np.testing.assert_array_equal(t.reception_ns, r)
    assert rec.topic("/reading").decoded == 0  # the fast path, not message by message


@pytest.mark.parametrize("split", [8, 1 << 40])
def test_a_topic_read_in_two_halves_or_one(tmp_path: Path, split: int, monkeypatch: pytest.MonkeyPatch) -> None:
    rows = mixed_rows(500)
    bag = write_ros2(tmp_path / "bag", rows)
    monkeypatch.setattr(db3, "_SPLIT_ROWS", split)
    assert_as_written(bag, rows)


def test_a_utf16_database_is_read_through_hex(tmp_path: Path) -> None:
    rows = mixed_rows(300)
    bag = write_ros2(tmp_path / "bag", rows)
    src = sqlite3.connect(bag / "bag.db3")
    copy = tmp_path / "u16" / "u16.db3"
    copy.parent.mkdir()
    dst = sqlite3.connect(copy)
    dst.execute("PRAGMA encoding = 'UTF-16le'")
    for (sql,) in src.execute("SELECT sql FROM sqlite_master WHERE type = 'table'"):
        dst.execute(sql)
    for (name,) in src.execute("SELECT name FROM sqlite_master WHERE type = 'table'").fetchall():
        data = src.execute(f"SELECT * FROM {name}").fetchall()
        if data:
            dst.executemany(f"INSERT INTO {name} VALUES ({', '.join('?' * len(data[0]))})", data)
    dst.commit()
    assert dst.execute("PRAGMA encoding").fetchone()[0] == "UTF-16le"
    src.close()
    dst.close()
    assert_as_written(copy, rows)
