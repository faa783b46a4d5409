"""The same messages as an MCAP bag, a rosbag2 SQLite3 bag and a ROS 1 bag, each by rosbags' own writer;
and ``age --json`` of a bag, as the bag tests run it.

Rows are (topic, ROS 2 type, log time, generation time or None, value); each writer serializes
them with its format's type store (CDR for rosbag2, ROS 1 serialization for ROS 1 bags), so the
bags hold the same stamps and reception times, and the readers must give the same figures.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import cli
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter
from numpy.typing import NDArray
from rosbags.rosbag1 import Writer as Ros1Writer
from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin
from rosbags.rosbag2 import Writer as Ros2Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

READING = "demo_msgs/msg/Reading"  # std_msgs/Header header, float64 value
TAGGED = "demo_msgs/msg/Tagged"  # string id, builtin_interfaces/Time stamp: no fixed offset
STRING = "std_msgs/msg/String"  # no stamp
T0 = 1_700_000_000_000_000_000
MS = 1_000_000
Row = tuple[str, str, int, int, float]  # topic, type, log time, stamp, value


def _store(kind: Stores) -> Typestore:
    store = get_typestore(kind)
    store.register(get_types_from_msg("std_msgs/Header header\nfloat64 value\n", READING))
    store.register(get_types_from_msg("string id\nbuiltin_interfaces/Time stamp\n", TAGGED))
    return store


ROS2 = _store(Stores.ROS2_HUMBLE)
ROS1 = _store(Stores.ROS1_NOETIC)


def message(store: Typestore, msgtype: str, g: int, value: float, *, ros1: bool = False) -> Any:
    T = store.types["builtin_interfaces/msg/Time"]
    stamp = T(sec=g // 10**9, nanosec=g % 10**9)
    if msgtype == READING:
        H = store.types["std_msgs/msg/Header"]
        header = H(seq=7, stamp=stamp, frame_id="base_link") if ros1 else H(stamp=stamp, frame_id="base_link")
        return store.types[READING](header=header, value=value)
    if msgtype == TAGGED:
        return store.types[TAGGED](id=f"tag-{int(value)}" * (1 + int(value) % 3), stamp=stamp)
    return store.types[STRING](data=f"status {value}")


def mixed_rows(n: int, seed: int = 5) -> list[Row]:
    """A /reading topic (fixed-offset stamp, random delays, overtaking), a /tagged one (decoded), a /status one."""
    rng = np.random.default_rng(seed)
    g = T0 + 10 * MS * np.arange(n, dtype=np.int64) + rng.integers(-MS // 10, MS // 10, size=n)
    r = g + rng.integers(MS, 40 * MS, size=n)
    rows: list[Row] = [
        ("/reading", READING, int(ri), int(gi), float(i)) for i, (gi, ri) in enumerate(zip(g, r, strict=True))
    ]
    m = n // 4
    gt = T0 + 40 * MS * np.arange(m, dtype=np.int64)
    rows += [("/tagged", TAGGED, int(gi + 2 * MS + i * 1000), int(gi), float(i)) for i, gi in enumerate(gt)]
    rows += [("/status", STRING, int(T0 + k * 10**9 + 1), 0, float(k)) for k in range(max(1, n // 100))]
    rows.sort(key=lambda row: row[2])  # a recorder writes in reception order
    return rows


def truth(rows: Sequence[Row], topic: str) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """The (g, r) of a topic's rows, in file order."""
    sel = [(g, r) for t, _, r, g, _ in rows if t == topic]
    return np.array([g for g, _ in sel], dtype=np.int64), np.array([r for _, r in sel], dtype=np.int64)


def write_ros2(path: Path, rows: Sequence[Row], *, storage: str = "sqlite3", compression: str | None = None) -> Path:
    """A rosbag2 bag directory by rosbags' writer: ``storage`` sqlite3 or mcap; ``compression`` file or message."""
    plugin = StoragePlugin.SQLITE3 if storage == "sqlite3" else StoragePlugin.MCAP
    w = Ros2Writer(path, version=9, storage_plugin=plugin)
    if compression is not None:
        mode = {"file": CompressionMode.FILE, "message": CompressionMode.MESSAGE, "storage": CompressionMode.STORAGE}
        w.set_compression(mode[compression], CompressionFormat.ZSTD)
    with w:
        conns: dict[str, Any] = {}
        for topic, msgtype, log_time, g, value in rows:
            if topic not in conns:
                conns[topic] = w.add_connection(topic, msgtype, typestore=ROS2)
            w.write(conns[topic], log_time, bytes(ROS2.serialize_cdr(message(ROS2, msgtype, g, value), msgtype)))
    return path


def write_ros1(
    path: Path, rows: Sequence[Row], *, compression: str | None = None, chunk_bytes: int | None = None
) -> Path:
    """A ROS 1 bag by rosbags' writer: chunks uncompressed, ``bz2`` or ``lz4``, of about ``chunk_bytes``."""
    w = Ros1Writer(path)
    if compression is not None:
        w.set_compression(Ros1Writer.CompressionFormat[compression.upper()])
    if chunk_bytes is not None:
        w.chunk_threshold = chunk_bytes
    with w:
        conns: dict[str, Any] = {}
        for topic, msgtype, log_time, g, value in rows:
            if topic not in conns:
                conns[topic] = w.add_connection(topic, msgtype, typestore=ROS1)
            msg = message(ROS1, msgtype, g, value, ros1=True)
            w.write(conns[topic], log_time, bytes(ROS1.serialize_ros1(msg, msgtype)))
    return path


def rosbags_stamps(path: Path, topic: str) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """The oracle: rosbags' own reader and per-message deserialization, the stamp of each message of ``topic``."""
    from rosbags.highlevel import AnyReader

    gs, rs = [], []
    with AnyReader([path], default_typestore=ROS2) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        for conn, log_time, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            stamp = msg.header.stamp if hasattr(msg, "header") else msg.stamp
            gs.append(int(stamp.sec) * 10**9 + int(stamp.nanosec))
            rs.append(int(log_time))
    return np.array(gs, dtype=np.int64), np.array(rs, dtype=np.int64)


def age_json(capsys: pytest.CaptureFixture[str], *argv: str) -> list[dict[str, Any]]:
    code, out, err = cli(capsys, "age", *argv, "--json")
    assert code == 0, err
    rows: list[dict[str, Any]] = json.loads(out)
    return rows


class GrowingBag:
    """A bag written a batch of rows at a time, each batch made visible to readers, then closed.

    ``mcap``: an MCAP file by the mcap package's writer, each batch flushed (its chunk finished
    and written); ``sqlite3``: a rosbag2 directory by rosbags' writer, each batch committed (as
    rosbag2's recorder commits its write cache). Until :meth:`close`, the MCAP file has no summary
    and no footer, and the bag directory no ``metadata.yaml``.
    """

    def __init__(self, path: Path, storage: str) -> None:
        self.storage = storage
        self.conns: dict[str, Any] = {}
        if storage == "mcap":
            self.fh = path.open("wb")
            self.mcap = McapWriter(self.fh, chunk_size=2048, compression=CompressionType.ZSTD)
            self.mcap.start(profile="ros2", library="test")
        else:
            self.ros2 = Ros2Writer(path, version=9, storage_plugin=StoragePlugin.SQLITE3)
            self.ros2.open()

    def write(self, rows: Sequence[Row]) -> None:
        for i, (topic, msgtype, log_time, g, value) in enumerate(rows):
            data = bytes(ROS2.serialize_cdr(message(ROS2, msgtype, g, value), msgtype))
            if self.storage == "mcap":
                if topic not in self.conns:
                    text = ROS2.generate_msgdef(msgtype, ros_version=2)[0]
                    sid = self.mcap.register_schema(msgtype, "ros2msg", text.encode())
                    self.conns[topic] = self.mcap.register_channel(topic, "cdr", sid)
                self.mcap.add_message(
                    self.conns[topic], log_time=log_time, publish_time=log_time, data=data, sequence=i
                )
            else:
                if topic not in self.conns:
                    self.conns[topic] = self.ros2.add_connection(topic, msgtype, typestore=ROS2)
                self.ros2.write(self.conns[topic], log_time, data)
        if self.storage == "mcap":
            self.mcap.flush()
        else:
            storage: Any = self.ros2.storage
            storage.conn.commit()

    def close(self) -> None:
        if self.storage == "mcap":
            self.mcap.finish()
            self.fh.close()
        else:
            self.ros2.close()


def grow_bag_main(argv: Sequence[str]) -> None:
    """``python tests/bag_writers.py PATH STORAGE N BATCHES``: a :class:`GrowingBag` of ``mixed_rows(N)``.

    Writes a batch each time a line comes on stdin and answers ``wrote K`` (the rows written so
    far); at ``close`` (or the end of stdin) closes the bag and answers ``closed``.
    """
    path, storage, n, batches = Path(argv[0]), argv[1], int(argv[2]), int(argv[3])
    rows = mixed_rows(n)
    bounds = np.linspace(0, len(rows), batches + 1).astype(int)
    bag = GrowingBag(path, storage)
    k = 0
    for line in sys.stdin:
        if line.strip() == "close" or k == batches:
            break
        bag.write(rows[bounds[k] : bounds[k + 1]])
        k += 1
        print(f"wrote {bounds[k]}", flush=True)
    bag.close()
    print("closed", flush=True)


if __name__ == "__main__":
    grow_bag_main(sys.argv[1:])
