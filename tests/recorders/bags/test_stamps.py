"""recorders/bags (stamps, fast, fields): the readers of foreign logs' stamps, pinned where a one-line slip
would change what ``aoi-trace age`` shows and nothing else would notice.

- an explicit ``--stamp`` that one of several ``--topic``s lacks is refused (stamps.py's ``explicit``);
- float seconds become nanoseconds by rounding, on the fast path as in the per-message decoder (fast.py);
- a JSON topic whose Time field is named ``timestamp`` (Foxglove's schemas) has it as its default stamp
  (fields.py).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from logs import MS, STORE, T0
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as BagWriter
from rosbags.typesys import get_types_from_msg

from aoi_trace.commands.cli import main
from aoi_trace.errors import ConfigError
from aoi_trace.recorders.bags.stamps import read_stamps

STORE.register(get_types_from_msg("float64 t_s\n", "demo_msgs/msg/Seconds"))  # at a fixed offset: the fast path
STORE.register(get_types_from_msg("string id\nfloat64 t_s\n", "demo_msgs/msg/TaggedSeconds"))  # decoded one by one


def write_bag(path: Path, rows: list[tuple[str, str, int, object]]) -> Path:
    """A rosbag2 bag (MCAP storage) by rosbags' writer: rows of (topic, type, log time, message)."""
    with BagWriter(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conns: dict[str, object] = {}
        for topic, msgtype, log_time, msg in rows:
            if topic not in conns:
                conns[topic] = w.add_connection(topic, msgtype, typestore=STORE)
            w.write(conns[topic], log_time, bytes(STORE.serialize_cdr(msg, msgtype)))  # type: ignore[arg-type]
    return path


def header(g: int) -> object:
    T, H = STORE.types["builtin_interfaces/msg/Time"], STORE.types["std_msgs/msg/Header"]
    return H(stamp=T(sec=g // 10**9, nanosec=g % 10**9), frame_id="x")


# --------------------------------------------------------------------------- stamps.py: explicit --stamp
@pytest.fixture
def two_topics(tmp_path: Path) -> Path:
    """/temp has header.stamp, /chatter (std_msgs/String) has no field by that name."""
    Temp, String = STORE.types["sensor_msgs/msg/Temperature"], STORE.types["std_msgs/msg/String"]
    rows: list[tuple[str, str, int, object]] = []
    for i in range(10):
        g = T0 + i * 10 * MS
        temp = Temp(header=header(g), temperature=1.0, variance=0.0)
        rows.append(("/temp", "sensor_msgs/msg/Temperature", g + MS, temp))
        rows.append(("/chatter", "std_msgs/msg/String", g + 2 * MS, String(data=f"m{i}")))
    return write_bag(tmp_path / "bag", rows)


def test_an_explicit_stamp_that_a_named_topic_lacks_is_refused(
    two_topics: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["age", str(two_topics), "--topic", "/temp", "--topic", "/chatter", "--stamp", "header.stamp"]
    assert main(argv) == 2
    out, err = capsys.readouterr()
    assert out == "" and err.startswith("aoi-trace: error: --stamp header.stamp") and err.count("\n") == 1
    assert "/chatter" in err
    with pytest.raises(ConfigError, match="/chatter"):
        read_stamps(two_topics, topics=["/temp", "/chatter"], stamp="header.stamp")


def test_without_topics_the_stamp_is_used_where_it_exists(two_topics: Path) -> None:
    """The contrast: with no --topic, a topic without the field is listed with the reason instead."""
    rec = read_stamps(two_topics, stamp="header.stamp")
    assert rec.topic("/temp").stamp == "header.stamp" and rec.topic("/temp").generation_ns.size == 10
    chatter = rec.topic("/chatter")
    assert chatter.stamp is None and "header" in chatter.reason and chatter.messages == 10


def test_an_explicit_stamp_that_a_named_json_topic_lacks_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "j.mcap"
    with path.open("wb") as fh:
        w = McapWriter(fh, compression=CompressionType.NONE)
        w.start(profile="", library="test")
        a, b = w.register_channel("/a", "json", 0), w.register_channel("/b", "json", 0)
        for i in range(5):
            g = T0 + i * MS
            w.add_message(a, log_time=g + 5, publish_time=g, sequence=i, data=json.dumps({"t": g}).encode())
            w.add_message(b, log_time=g + 7, publish_time=g, sequence=i, data=json.dumps({"u": g}).encode())
        w.finish()
    with pytest.raises(ConfigError, match="/b"):
        read_stamps(path, topics=["/a", "/b"], stamp="t")
    rec = read_stamps(path, stamp="t")  # not named: /b simply has no stamp
    assert rec.topic("/a").generation_ns.tolist() == [T0 + i * MS for i in range(5)] and rec.topic("/b").stamp is None


# --------------------------------------------------------------------------- fast.py: float seconds, rounded
def below_an_integer(count: int) -> list[float]:
    """Seconds v = k / 1000 whose v × 10⁹ in floating point falls just below an integer (1.001 → 1000999999.99…)."""
    out = []
    for k in range(1, 100_000):
        v = k / 1000
        x = v * 1e9
        if x != math.floor(x) and x - math.floor(x) > 0.5:
            out.append(v)
            if len(out) == count:
                return out
    raise AssertionError("too few")


def test_float_seconds_are_rounded_on_the_fast_path_as_by_the_decoder(tmp_path: Path) -> None:
    seconds = below_an_integer(50)
    assert 1.001 in seconds
    Fast, Slow = STORE.types["demo_msgs/msg/Seconds"], STORE.types["demo_msgs/msg/TaggedSeconds"]
    rows: list[tuple[str, str, int, object]] = []
    for i, v in enumerate(seconds):
        rows.append(("/fast", "demo_msgs/msg/Seconds", 2 * 10**9 + i * MS, Fast(t_s=v)))
        rows.append(("/slow", "demo_msgs/msg/TaggedSeconds", 2 * 10**9 + i * MS, Slow(id="s" * (i % 3), t_s=v)))
    rec = read_stamps(write_bag(tmp_path / "bag", rows), stamp="t_s")
    fast, slow = rec.topic("/fast"), rec.topic("/slow")
    assert fast.decoded == 0 and slow.decoded == len(seconds)  # one by the fast path, one message by message
    want = [round(v * 1e9) for v in seconds]  # the nearest nanosecond: 1.001 s is 1,001,000,000 ns
    assert want[seconds.index(1.001)] == 1_001_000_000
    assert slow.generation_ns.tolist() == want
    assert fast.generation_ns.tolist() == want


# --------------------------------------------------------------------------- fields.py: Foxglove's timestamp
def test_a_json_topic_with_a_time_named_timestamp_has_it_as_its_default_stamp(tmp_path: Path) -> None:
    path = tmp_path / "fox.mcap"
    g = [T0 + i * 20 * MS + 3 for i in range(8)]
    with path.open("wb") as fh:
        w = McapWriter(fh, compression=CompressionType.NONE)
        w.start(profile="", library="test")
        schema = w.register_schema("foxglove.Log", "jsonschema", b'{"type": "object"}')
        cid = w.register_channel("/log", "json", schema)
        for i, gi in enumerate(g):
            msg = {"timestamp": {"sec": gi // 10**9, "nsec": gi % 10**9}, "level": 2, "message": f"m{i}"}
            r = gi + 4 * MS
            w.add_message(cid, log_time=r, publish_time=r, sequence=i, data=json.dumps(msg).encode())
        w.finish()
    t = read_stamps(path).topic("/log")
    assert t.stamp == "timestamp" and t.reason == ""
    assert t.generation_ns.tolist() == g
    np.testing.assert_array_equal(t.reception_ns - t.generation_ns, np.full(len(g), 4 * MS))
