"""``aoi-trace age``: a topic without messages (a sensor that never published) is listed, with 0 messages
and its figures null, in the text, ``--json`` and ``--csv`` (``info`` lists it with 0 too)."""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import pytest
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as BagWriter
from rosbags.typesys import Stores, get_typestore

from aoi_trace.commands.cli import main

STORE = get_typestore(Stores.ROS2_JAZZY)
T0 = 1_700_000_000_000_000_000
MS = 1_000_000
FIGURES = ("mean_delay_s", "min_delay_s", "max_delay_s", "mean_aoi_s", "mean_peak_aoi_s")


def write_bag(path: Path) -> Path:
    """A rosbag2 bag by rosbags' writer: /imu, 20 stamped messages 10 ms apart, 2 ms late; /lidar, none."""
    Temp, Header, Time = (STORE.types[n] for n in ("sensor_msgs/msg/Temperature", "std_msgs/msg/Header",
                                                     "builtin_interfaces/msg/Time"))  # fmt: skip
    with BagWriter(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        imu = w.add_connection("/imu", "sensor_msgs/msg/Temperature", typestore=STORE)
        w.add_connection("/lidar", "sensor_msgs/msg/LaserScan", typestore=STORE)
        for i in range(20):
            g = T0 + i * 10 * MS
            stamp = Time(sec=g // 10**9, nanosec=g % 10**9)
            msg = Temp(header=Header(stamp=stamp, frame_id="imu"), temperature=30.0, variance=0.0)
            w.write(imu, g + 2 * MS, bytes(STORE.serialize_cdr(msg, "sensor_msgs/msg/Temperature")))
    return path


def cli(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture
def bag(tmp_path: Path) -> Path:
    return write_bag(tmp_path / "bag")


def test_json_lists_the_silent_topic_with_zero_messages_and_null_figures(
    bag: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code, out, _ = cli(capsys, "age", str(bag), "--json")
    rows = {row["topic"]: row for row in json.loads(out)}
    assert code == 0 and set(rows) == {"/imu", "/lidar"}
    lidar = rows["/lidar"]
    assert lidar["messages"] == 0 and lidar["schema"] == "sensor_msgs/msg/LaserScan" and lidar["stamp"] is None
    assert all(lidar[k] is None for k in FIGURES)
    imu = rows["/imu"]
    assert imu["messages"] == 20 and imu["mean_delay_s"] == pytest.approx(0.002)  # the other topic is unchanged
    code, out, _ = cli(capsys, "info", "--json", str(bag / "bag.mcap"))  # the same count as info gives
    assert {t["topic"]: t["messages"] for t in json.loads(out)["topics"]} == {"/imu": 20, "/lidar": 0}


def test_csv_and_text_list_the_silent_topic(bag: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = cli(capsys, "age", str(bag), "--csv")
    rows = {row["topic"]: row for row in csv.DictReader(io.StringIO(out))}
    assert code == 0 and rows["/lidar"]["messages"] == "0" and all(rows["/lidar"][k] == "" for k in FIGURES)
    code, out, _ = cli(capsys, "age", str(bag))
    (line,) = [line for line in out.splitlines() if line.startswith("/lidar")]
    assert code == 0 and "0 messages" in line and "2 topics, 1 with a stamp" in out


def test_the_silent_topic_asked_for_by_name_is_listed_not_missing(
    bag: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code, out, err = cli(capsys, "age", str(bag), "--topic", "/lidar", "--json")
    assert code == 0 and err == ""
    (row,) = json.loads(out)
    assert row["topic"] == "/lidar" and row["messages"] == 0 and row["mean_aoi_s"] is None
