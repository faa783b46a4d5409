"""ROS 1 bags (2.0): the same messages as a rosbag2 bag give the same stamps and figures, in uncompressed, bz2
and lz4 chunks, checked against rosbags' own reader and per-message deserialization.

Every bag is written by rosbags' ROS 1 writer; the damaged copies are made by cutting or flipping
bytes of those.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from bag_writers import age_json, mixed_rows, rosbags_stamps, truth, write_ros1, write_ros2
from conftest import cli

from aoi_trace.recorders.bags.stamps import read_stamps
from aoi_trace.recorders.log_delays import logged_transmissions

NUMERIC = (
    "messages", "mean_delay_s", "min_delay_s", "max_delay_s", "mean_aoi_s", "mean_peak_aoi_s", "delay_quantiles_s",
    "negative_delays", "peaks", "stale", "out_of_order", "span_s", "inter_reception", "decoded", "stamp", "topic",
)  # fmt: skip


def numeric(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [{k: r.get(k) for k in NUMERIC} for r in rows]


@pytest.fixture(scope="module")
def rows() -> list[tuple[str, str, int, int, float]]:
    return mixed_rows(2000, seed=11)


@pytest.fixture(scope="module")
def ros2(rows: list[Any], tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_ros2(tmp_path_factory.mktemp("ros2") / "bag", rows, storage="mcap")


@pytest.mark.parametrize("compression", [None, "bz2", "lz4"])
def test_ros1_bag_gives_the_figures_of_the_same_messages_in_rosbag2(
    compression: str | None, rows: list[Any], ros2: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bag = write_ros1(tmp_path / "r.bag", rows, compression=compression, chunk_bytes=16_000)
    ours = age_json(capsys, str(bag))
    assert numeric(ours) == numeric(age_json(capsys, str(ros2)))  # to the bit
    assert {r["topic"]: (r["schema"], r["encoding"]) for r in ours} == {
        "/reading": ("demo_msgs/Reading", "ros1"),
        "/tagged": ("demo_msgs/Tagged", "ros1"),
        "/status": ("std_msgs/String", "ros1"),
    }
    rec = read_stamps(bag)
    assert rec.chunks > 5  # several chunks, each with its index records
    for topic in ("/reading", "/tagged"):
        g, r = truth(rows, topic)
        np.testing.assert_array_equal(rec.topic(topic).generation_ns, g)
        np.testing.assert_array_equal(rec.topic(topic).reception_ns, r)
        og, orr = rosbags_stamps(bag, topic)  # rosbags' reader and deserialize_ros1, message by message
        ours_order, theirs = np.lexsort((g, r)), np.lexsort((og, orr))
        np.testing.assert_array_equal(r[ours_order], orr[theirs])
        np.testing.assert_array_equal(g[ours_order], og[theirs])
    assert rec.topic("/reading").decoded == 0  # the Header's stamp at bytes 4..12: arrays, no decoding
    assert rec.topic("/tagged").decoded == 500


def test_ros1_channels_are_those_of_rosbag2(rows: list[Any], ros2: Path, tmp_path: Path) -> None:
    bag = write_ros1(tmp_path / "r.bag", rows, compression="lz4")
    for topic, slot in (("/reading", "1000000"), ("/tagged", "250000")):
        params = {"topic": topic, "slot_ns": slot}
        np.testing.assert_array_equal(logged_transmissions(bag, params), logged_transmissions(ros2, params))


def test_truncated_ros1_bag_reads_to_its_last_whole_chunk(
    rows: list[Any], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from rosbags.rosbag1 import Reader

    bag = write_ros1(tmp_path / "r.bag", rows, compression="bz2", chunk_bytes=16_000)
    with Reader(bag) as reader:
        infos = sorted(reader.chunk_infos, key=lambda c: c.pos)
        conn_topic = {c.id: c.topic for c in reader.connections}
    k = len(infos) // 2
    cut = tmp_path / "cut.bag"
    cut.write_bytes(bag.read_bytes()[: infos[k].pos + 100])  # inside chunk k: no index section left
    expected: dict[str, int] = {}
    for info in infos[:k]:
        for cid, n in info.connection_counts.items():
            expected[conn_topic[cid]] = expected.get(conn_topic[cid], 0) + n
    code, out, err = cli(capsys, "age", str(cut), "--json")
    assert code == 0 and "truncated" in err and f"{k} whole chunks" in err
    got = {r["topic"]: r["messages"] for r in json.loads(out)}
    assert got == expected
    rec = read_stamps(cut)
    g, r = truth(rows, "/reading")
    n = expected["/reading"]
    np.testing.assert_array_equal(rec.topic("/reading").generation_ns, g[:n])
    np.testing.assert_array_equal(rec.topic("/reading").reception_ns, r[:n])


def test_damaged_ros1_bags_are_one_sentence(
    rows: list[Any], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from rosbags.rosbag1 import Reader

    for compression in ("bz2", "lz4"):
        bag = write_ros1(tmp_path / f"{compression}.bag", rows, compression=compression, chunk_bytes=16_000)
        with Reader(bag) as reader:
            pos = sorted(c.pos for c in reader.chunk_infos)[1]
        data = bytearray(bag.read_bytes())
        for i in range(pos + 200, pos + 400):  # inside the second chunk's compressed records
            data[i] ^= 0xA5
        bad = tmp_path / f"bad_{compression}.bag"
        bad.write_bytes(bytes(data))
        code, out, err = cli(capsys, "age", str(bad))
        assert code == 2 and out == "" and err.startswith("aoi-trace: error: ") and err.count("\n") == 1, err
        assert "chunk 2" in err
    v12 = tmp_path / "old.bag"
    v12.write_bytes(b"#ROSBAG V1.2\n" + bytes(100))
    code, out, err = cli(capsys, "age", str(v12))
    assert code == 2 and out == "" and "ROS 1 bag" in err and "1.2" in err and err.count("\n") == 1


def test_info_lists_a_ros1_bags_topics(rows: list[Any], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bag = write_ros1(tmp_path / "r.bag", rows, compression="lz4", chunk_bytes=16_000)
    code, out, err = cli(capsys, "info", str(bag), "--json")
    assert code == 0, err
    info = json.loads(out)
    listed = {t["topic"]: (t["messages"], t["stamp"]) for t in info["topics"]}
    counts = {t: sum(1 for row in rows if row[0] == t) for t in ("/reading", "/tagged", "/status")}
    assert listed == {t: (n, {"/reading": "header.stamp", "/tagged": "stamp"}.get(t)) for t, n in counts.items()}
    assert info["bag_format"] == "ros1" and info["chunks"] == read_stamps(bag).chunks


def test_view_age_of_a_ros1_bag(
    rows: list[Any], ros2: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bag = write_ros1(tmp_path / "r.bag", rows)
    sent = []
    for name, path in (("ros1", bag), ("ros2", ros2)):
        code, out, err = cli(capsys, "view", str(path), "--age", "--save", str(tmp_path / f"{name}.rrd"), "--json")
        assert code == 0, err
        doc = json.loads(out)
        sent.append((doc["topics"], doc["rows"]))
    assert sent[0] == sent[1]


def test_a_message_header_in_another_field_order_is_parsed_alone(rows: list[Any], tmp_path: Path) -> None:
    """A copy with one message record's header fields reordered (conn, op, time: same bytes, other places)."""
    bag = write_ros1(tmp_path / "r.bag", rows)  # uncompressed chunks: the records are in the file as they are
    data = bytearray(bag.read_bytes())
    starts = [i for i in range(len(data)) if data[i : i + 4] == b"op=\x02"]
    at = starts[len(starts) // 2] - 4  # the op field's length prefix: the header's first field
    hlen = int.from_bytes(data[at - 4 : at], "little")
    header, fields, pos = bytes(data[at : at + hlen]), [], 0
    while pos < hlen:
        n = int.from_bytes(header[pos : pos + 4], "little")
        fields.append(header[pos : pos + 4 + n])
        pos += 4 + n
    names = [f[4:].split(b"=")[0] for f in fields]
    assert names == [b"op", b"conn", b"time"]
    data[at : at + hlen] = fields[1] + fields[0] + fields[2]
    moved = tmp_path / "moved.bag"
    moved.write_bytes(bytes(data))
    a, b = read_stamps(bag), read_stamps(moved)
    for t in a.topics:
        np.testing.assert_array_equal(b.topic(t.topic).generation_ns, t.generation_ns)
        np.testing.assert_array_equal(b.topic(t.topic).reception_ns, t.reception_ns)
    assert sum(t.decoded for t in b.topics) == sum(t.decoded for t in a.topics) + 1  # that one, alone
