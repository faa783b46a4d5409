"""rosbag2 SQLite3 bags (.db3): the same messages as MCAP give the same stamps and figures, every reader checked
against the bag's own tables and against rosbags' per-message deserialization.

Every bag is written by rosbags' rosbag2 writer; the damaged or rearranged copies are made from
those with sqlite3 (a topics table renumbered and reordered, definitions dropped) or by cutting
bytes.
"""

from __future__ import annotations

import json
import shutil
import sqlite3
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from bag_writers import READING, TAGGED, age_json, mixed_rows, rosbags_stamps, truth, write_ros2
from conftest import cli

from aoi_trace.errors import ConfigError, LogError
from aoi_trace.recorders.bags.stamps import read_stamps
from aoi_trace.recorders.log_delays import logged_transmissions


@pytest.fixture(scope="module")
def rows() -> list[tuple[str, str, int, int, float]]:
    return mixed_rows(2000)


@pytest.fixture
def bags(tmp_path: Path, rows: list[tuple[str, str, int, int, float]]) -> dict[str, Path]:
    return {
        "mcap": write_ros2(tmp_path / "as_mcap", rows, storage="mcap"),
        "db3": write_ros2(tmp_path / "as_db3", rows, storage="sqlite3"),
    }


def tmp_path_of(bags: dict[str, Path]) -> Path:
    return bags["db3"].parent


def db3_of(bag: Path) -> Path:
    (db,) = bag.glob("*.db3")
    return db


def test_db3_gives_the_figures_of_the_same_messages_as_mcap(
    bags: dict[str, Path], rows: list[Any], capsys: pytest.CaptureFixture[str]
) -> None:
    mcap = age_json(capsys, str(bags["mcap"]))
    for target in (bags["db3"], db3_of(bags["db3"])):  # the directory, and its .db3 alone
        assert age_json(capsys, str(target)) == mcap  # to the bit, schema and encoding included
    assert [t["topic"] for t in mcap] == list(dict.fromkeys(row[0] for row in rows))  # by connection
    assert {t["topic"]: t["messages"] for t in mcap} == {"/status": 20, "/reading": 2000, "/tagged": 500}
    for argv in (["--csv"], ["--A", "0.9", "--slot-ns", "1000000", "--json"]):
        a, b = cli(capsys, "age", str(bags["mcap"]), *argv), cli(capsys, "age", str(bags["db3"]), *argv)
        assert a[0] == b[0] == 0 and a[1] == b[1]
    text_m, text_d = cli(capsys, "age", str(bags["mcap"]))[1], cli(capsys, "age", str(bags["db3"]))[1]
    assert text_m.split("\n", 1)[1] == text_d.split("\n", 1)[1]  # all but the path on the first line
    rec = read_stamps(bags["db3"])
    for topic in ("/reading", "/tagged"):
        g, r = truth(rows, topic)
        t = rec.topic(topic)
        np.testing.assert_array_equal(t.generation_ns, g)
        np.testing.assert_array_equal(t.reception_ns, r)
    assert rec.topic("/reading").decoded == 0  # the fixed-offset stamp: no message decoded
    assert rec.topic("/tagged").decoded == 500  # after a string: each message decoded
    assert rec.topic("/status").stamp is None


def test_db3_stamps_agree_with_rosbags_deserialization(bags: dict[str, Path]) -> None:
    rec = read_stamps(bags["db3"])
    for topic in ("/reading", "/tagged"):
        g, r = rosbags_stamps(bags["db3"], topic)
        t = rec.topic(topic)
        ours = np.lexsort((t.generation_ns, t.reception_ns))
        theirs = np.lexsort((g, r))
        np.testing.assert_array_equal(t.reception_ns[ours], r[theirs])
        np.testing.assert_array_equal(t.generation_ns[ours], g[theirs])


def test_topic_ids_not_in_metadata_order_still_read_every_message(bags: dict[str, Path], tmp_path: Path) -> None:
    """A copy whose topics table is renumbered (ids 100, 99, 98 ...) and stored in reverse order."""
    bag = tmp_path / "renumbered"
    shutil.copytree(bags["db3"], bag)
    db = sqlite3.connect(db3_of(bag))
    with db:
        topics = db.execute("SELECT * FROM topics ORDER BY id").fetchall()
        db.execute("CREATE TABLE topics2 AS SELECT * FROM topics WHERE 0")
        for row in topics:  # stored in metadata order, numbered backwards
            db.execute("INSERT INTO topics2 VALUES (?, ?, ?, ?, ?, ?)", (101 - row[0], *row[1:]))
        db.execute("UPDATE messages SET topic_id = 101 - topic_id")
        db.execute("DROP TABLE topics")
        db.execute("ALTER TABLE topics2 RENAME TO topics")
    ids = [r[0] for r in db.execute("SELECT id FROM topics")]
    db.close()
    assert ids == sorted(ids, reverse=True) and min(ids) > len(ids)  # no longer 1.. in metadata order
    a, b = read_stamps(bags["db3"]), read_stamps(bag)
    assert {t.topic: t.messages for t in b.topics} == {t.topic: t.messages for t in a.topics}
    for t in a.topics:
        np.testing.assert_array_equal(b.topic(t.topic).generation_ns, t.generation_ns)
        np.testing.assert_array_equal(b.topic(t.topic).reception_ns, t.reception_ns)


def test_split_bag_is_one_recording_and_needs_its_metadata(
    rows: list[Any], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    half = len(rows) // 2
    first = write_ros2(tmp_path / "part0", rows[:half])
    second = write_ros2(tmp_path / "part1", rows[half:])
    split = tmp_path / "split"
    split.mkdir()
    shutil.copy(db3_of(first), split / "split_0.db3")
    shutil.copy(db3_of(second), split / "split_1.db3")
    meta = (first / "metadata.yaml").read_text()
    meta = meta.replace("- part0.db3", "- split_0.db3\n  - split_1.db3")
    (split / "metadata.yaml").write_text(meta)
    whole = write_ros2(tmp_path / "whole", rows)
    assert age_json(capsys, str(split)) == age_json(capsys, str(whole))
    (split / "metadata.yaml").unlink()
    code, out, err = cli(capsys, "age", str(split))
    assert code == 2 and out == "" and "metadata.yaml" in err and err.count("\n") == 1
    code, out, err = cli(capsys, "age", str(split / "split_0.db3"), str(split / "split_1.db3"))
    assert code == 2 and out == "" and "split bag needs its metadata.yaml" in err and err.count("\n") == 1


@pytest.mark.parametrize("mode", ["file", "message"])
def test_compressed_bags_read_as_the_uncompressed_one(
    mode: str, rows: list[Any], bags: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bag = write_ros2(tmp_path / f"zstd_{mode}", rows, compression=mode)
    assert age_json(capsys, str(bag)) == age_json(capsys, str(bags["db3"]))
    (storage,) = [p for p in bag.iterdir() if p.name != "metadata.yaml"]
    assert storage.name.endswith(".zstd" if mode == "file" else ".db3")
    (bag / "metadata.yaml").unlink()
    code, out, err = cli(capsys, "age", str(storage) if mode == "file" else str(bag))
    if mode == "file":
        assert code == 2 and out == "" and "metadata.yaml" in err and err.count("\n") == 1
    else:  # its payloads are zstd frames, not CDR
        assert code == 2 and out == "" and "zstd-compressed" in err and "metadata.yaml" in err and err.count("\n") == 1


def test_a_custom_type_the_bag_does_not_define_needs_msg_dir(
    bags: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bag = tmp_path / "humble_style"
    shutil.copytree(bags["db3"], bag)
    db = sqlite3.connect(db3_of(bag))
    with db:
        db.execute("DELETE FROM message_definitions")  # as a bag written before Iron: only type names
    db.close()
    code, out, err = cli(capsys, "age", str(bag), "--topic", "/reading")
    assert code == 2 and out == "" and err.count("\n") == 1
    assert READING in err and "--msg-dir" in err
    code, out, err = cli(capsys, "age", str(bag), "--json")  # every topic: listed without a stamp, and why
    listed = {t["topic"]: t for t in json.loads(out)}
    assert code == 0 and listed["/reading"]["stamp"] is None and "--msg-dir" in listed["/reading"]["reason"]
    assert "--msg-dir" in err
    msgs = tmp_path / "msgs" / "demo_msgs" / "msg"
    msgs.mkdir(parents=True)
    (msgs / "Reading.msg").write_text("std_msgs/Header header\nfloat64 value\n")
    (msgs / "Tagged.msg").write_text("string id\nbuiltin_interfaces/Time stamp\n")
    with_dir = age_json(capsys, str(bag), "--msg-dir", str(tmp_path / "msgs"))
    assert with_dir == age_json(capsys, str(bags["db3"]))
    # the standard std_msgs/String comes from the distribution's type store, for each distribution
    for distro in ("humble", "jazzy", "foxy"):
        out_rows = age_json(capsys, str(bag), "--msg-dir", str(tmp_path / "msgs"), "--ros-distro", distro)
        assert out_rows == with_dir
    code, out, err = cli(capsys, "age", str(bag), "--ros-distro", "rolling")
    assert code == 2 and out == "" and "--ros-distro" in err and err.count("\n") == 1
    with pytest.raises(ConfigError, match="--ros-distro"):
        read_stamps(bag, ros_distro="rolling")


def test_damaged_db3_is_one_sentence(bags: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    data = db3_of(bags["db3"]).read_bytes()
    cases = {
        "truncated.db3": data[: len(data) // 3],
        "corrupt.db3": data[:100] + bytes(b ^ 0x5A for b in data[100:4096]) + data[4096:],  # its schema page
        "header_only.db3": data[:100],
    }
    for name, content in cases.items():
        bad = tmp_path / name
        bad.write_bytes(content)
        code, out, err = cli(capsys, "age", str(bad))
        assert code == 2 and out == "" and err.startswith("aoi-trace: error: ") and err.count("\n") == 1, (name, err)
        assert "Traceback" not in err
    assert db3_of(bags["db3"]).read_bytes() == data  # the bag itself untouched
    with pytest.raises(LogError):
        read_stamps(tmp_path / "truncated.db3")


def test_a_directory_with_bags_of_two_formats_is_one_sentence(
    bags: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    mixed = tmp_path / "mixed"
    mixed.mkdir()
    shutil.copy(db3_of(bags["db3"]), mixed / "a.db3")
    (mcap,) = bags["mcap"].glob("*.mcap")
    shutil.copy(mcap, mixed / "b.mcap")
    code, out, err = cli(capsys, "age", str(mixed))
    assert code == 2 and out == "" and "two formats" not in err and "2 formats" in err and err.count("\n") == 1
    code, out, err = cli(capsys, "age", str(mixed / "a.db3"), str(mixed / "b.mcap"))
    assert code == 2 and out == "" and "2 formats" in err and err.count("\n") == 1


def test_trace_channel_over_a_db3_topic_is_that_of_the_mcap(bags: dict[str, Path]) -> None:
    params = {"topic": "/reading", "slot_ns": "1000000"}
    a = logged_transmissions(bags["mcap"], params)
    b = logged_transmissions(db3_of(bags["db3"]), params)
    np.testing.assert_array_equal(a, b)
    c = logged_transmissions(bags["db3"], {"topic": "/tagged", "slot_ns": "500000"})
    np.testing.assert_array_equal(c, logged_transmissions(bags["mcap"], {"topic": "/tagged", "slot_ns": "500000"}))
    with pytest.raises(ConfigError, match="topic="):
        logged_transmissions(db3_of(bags["db3"]))


def test_theory_on_a_db3_trace_channel_equals_the_mcap_one(
    bags: dict[str, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    outs = []
    for bag in (bags["mcap"], db3_of(bags["db3"])):
        spec = f"trace:path={bag},topic=/reading,slot_ns=1000000"
        code, out, err = cli(capsys, "theory", "--A", "0.9", "--channel", spec, "--json")
        assert code == 0, err
        doc = json.loads(out)
        doc.pop("channel", None)
        outs.append(doc)
    assert outs[0] == outs[1]


def test_info_lists_a_db3_bags_topics_types_counts_and_stamps(
    bags: dict[str, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    code, out, err = cli(capsys, "info", str(bags["db3"]), "--json")
    assert code == 0, err
    info = json.loads(out)
    assert info["bag_format"] == "db3"
    listed = {t["topic"]: (t["type"], t["messages"], t["stamp"]) for t in info["topics"]}
    assert listed == {
        "/status": ("std_msgs/msg/String", 20, None),
        "/reading": (READING, 2000, "header.stamp"),
        "/tagged": (TAGGED, 500, "stamp"),
    }
    db = sqlite3.connect(db3_of(bags["db3"]))
    counts = dict(db.execute("SELECT t.name, COUNT(*) FROM messages m JOIN topics t ON m.topic_id = t.id GROUP BY 1"))
    db.close()
    assert {t: n for t, (_, n, _) in listed.items()} == counts
    code, out, _ = cli(capsys, "info", str(bags["db3"]))
    assert code == 0 and "rosbag2 SQLite3 bag" in out and "stamp header.stamp" in out
    code, out, _ = cli(capsys, "info", str(bags["db3"]), "--check", "--json")
    assert code == 0 and json.loads(out)["problems"] == []
    code, out, err = cli(capsys, "info", str(tmp_path_of(bags) / "missing.db3"))
    assert code == 2 and out == "" and err.count("\n") == 1


def test_view_age_of_a_db3_bag_sends_what_the_mcap_one_does(
    bags: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    sent = []
    for name, bag in bags.items():
        code, out, err = cli(capsys, "view", str(bag), "--age", "--save", str(tmp_path / f"{name}.rrd"), "--json")
        assert code == 0, err
        doc = json.loads(out)
        sent.append((doc["topics"], doc["rows"]))
    assert sent[0] == sent[1] and sorted(sent[0][0]) == ["/reading", "/tagged"]


def test_a_damaged_message_is_one_sentence_and_publish_time_is_refused(
    bags: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bag = tmp_path / "cut_message"
    shutil.copytree(bags["db3"], bag)
    db = sqlite3.connect(db3_of(bag))
    with db:
        mid, stamp_time = db.execute(
            "SELECT m.id, m.timestamp FROM messages m JOIN topics t ON m.topic_id = t.id "
            "WHERE t.name = '/reading' ORDER BY m.id LIMIT 1 OFFSET 10"
        ).fetchone()
        db.execute("UPDATE messages SET data = substr(data, 1, 8) WHERE id = ?", (mid,))  # cut inside its stamp
    db.close()
    code, out, err = cli(capsys, "age", str(bag), "--topic", "/reading")
    assert code == 2 and out == "" and err.count("\n") == 1
    assert "/reading" in err and f"log time {stamp_time} ns" in err and "cannot be decoded" in err
    explicit = age_json(capsys, str(bags["db3"]), "--stamp", "header.stamp", "--topic", "/reading")
    assert explicit == [t for t in age_json(capsys, str(bags["db3"])) if t["topic"] == "/reading"]
    code, out, err = cli(capsys, "age", str(bags["db3"]), "--stamp", "publish_time")
    assert code == 2 and out == "" and "publish_time" in err and err.count("\n") == 1


def test_messages_on_a_topic_id_the_table_lacks_are_warned_about(
    bags: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bag = tmp_path / "stray"
    shutil.copytree(bags["db3"], bag)
    db = sqlite3.connect(db3_of(bag))
    with db:
        for k in range(3):
            db.execute("INSERT INTO messages (topic_id, timestamp, data) VALUES (999, ?, x'00010000')", (k,))
    db.close()
    code, out, err = cli(capsys, "age", str(bag), "--json")
    assert code == 0 and "3 message(s) are on topic id 999" in err
    assert json.loads(out) == age_json(capsys, str(bags["db3"]))
