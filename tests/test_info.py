"""``aoi-trace info``: any MCAP file it can read is described and checked as MCAP; the topic contract only
where the file claims to be an aoi-trace log (a ROS 2 bag by rosbags' writer is not one)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as BagWriter
from rosbags.typesys import Stores, get_typestore

from aoi_trace.commands.cli import main

STORE = get_typestore(Stores.ROS2_JAZZY)
T0 = 1_700_000_000_000_000_000
COUNTS = {"/chatter": 30, "/temperature": 12, "/quiet": 0}  # /quiet: a connection that never published


def write_bag(path: Path) -> Path:
    """A rosbag2 bag (MCAP storage, uncompressed) by rosbags' writer, with the messages of ``COUNTS``."""
    String, Temp = STORE.types["std_msgs/msg/String"], STORE.types["sensor_msgs/msg/Temperature"]
    Header, Time = STORE.types["std_msgs/msg/Header"], STORE.types["builtin_interfaces/msg/Time"]
    with BagWriter(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        chatter = w.add_connection("/chatter", "std_msgs/msg/String", typestore=STORE)
        temp = w.add_connection("/temperature", "sensor_msgs/msg/Temperature", typestore=STORE)
        w.add_connection("/quiet", "std_msgs/msg/String", typestore=STORE)
        for i in range(COUNTS["/chatter"]):
            w.write(chatter, T0 + i * 10**8, bytes(STORE.serialize_cdr(String(data=f"hello {i}"), String.__msgtype__)))
        for i in range(COUNTS["/temperature"]):
            t = T0 + i * 2 * 10**8 + 5
            msg = Temp(header=Header(stamp=Time(sec=t // 10**9, nanosec=t % 10**9), frame_id="x"),
                       temperature=20.0 + i, variance=0.0)  # fmt: skip
            w.write(temp, t + 3_000_000, bytes(STORE.serialize_cdr(msg, Temp.__msgtype__)))
    return path / f"{path.name}.mcap"


def cli(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_a_valid_ros2_bag_is_described_and_sound(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bag = write_bag(tmp_path / "bag")
    code, out, err = cli(capsys, "info", "--check", "--json", str(bag))
    assert code == 0 and err == ""
    info = json.loads(out)
    assert info["problems"] == [] and info["error"] is None and info["aoi_trace_log"] is False
    assert {t["topic"]: t["messages"] for t in info["topics"]} == COUNTS
    assert {t["topic"]: t["schema"] for t in info["topics"]} == {
        "/chatter": "std_msgs/msg/String",
        "/temperature": "sensor_msgs/msg/Temperature",
        "/quiet": "std_msgs/msg/String",
    }
    assert info["messages"] == sum(COUNTS.values()) and info["profile"] == "ros2"
    assert info["slots"] is None and info["packets"] is None  # no slots: it is not an aoi-trace log
    assert info["log_time_ns"] == [T0, T0 + 29 * 10**8]  # the last /chatter message
    code, out, _ = cli(capsys, "info", "--check", str(bag))
    assert code == 0 and "no problems found" in out and "/plant/state" not in out
    assert "unreadable" not in out and f"{sum(COUNTS.values())} over " in out


def test_a_cut_ros2_bag_is_still_checked_as_mcap(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bag = write_bag(tmp_path / "bag")
    bag.write_bytes(bag.read_bytes()[:-40])  # the footer and closing magic are gone
    code, out, _ = cli(capsys, "info", "--check", "--json", str(bag))
    (problem,) = json.loads(out)["problems"]
    assert code == 1 and "truncated" in problem


def test_a_file_that_claims_to_be_an_aoi_trace_log_gets_the_topic_contract(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "claims.mcap"
    with path.open("wb") as fh:
        w = McapWriter(fh, compression=CompressionType.NONE)
        w.start(profile="", library="somebody else")
        w.add_metadata("aoi_trace.config", {"slot_ns": "1000000"})
        cid = w.register_channel("/chatter", "json", 0)
        w.add_message(cid, log_time=0, publish_time=0, data=b"{}", sequence=0)
        w.finish()
    code, out, _ = cli(capsys, "info", "--check", "--json", str(path))
    info = json.loads(out)
    assert code == 1 and info["aoi_trace_log"] is True
    assert any("/plant/state" in p for p in info["problems"]) and "/plant/state" in info["error"]
