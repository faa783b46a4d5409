"""``aoi-trace info``: any MCAP file it can read is described and checked as MCAP; the topic contract only
where the file claims to be an aoi-trace log (a ROS 2 bag by rosbags' writer is not one)."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
from conftest import cli
from logs import (
    SAMPLE_LOGS,
    SLOT_NS,
    STORE,
    T0,
    chunk_table,
    summary_of,
)
from mcap.reader import make_reader
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as BagWriter

from aoi_trace.commands.cli import main
from aoi_trace.recorders.mcaplog import schema as sc
from aoi_trace.recorders.mcaplog.doctor import describe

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


def test_a_ros2_bag_directory_is_its_mcap_files(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bag = write_bag(tmp_path / "bag")  # bag/bag.mcap and bag/metadata.yaml
    code, out, err = cli(capsys, "info", "--check", "--json", str(bag.parent))
    assert code == 0, err
    info = json.loads(out)
    assert info["path"] == str(bag) and info["problems"] == []
    assert {t["topic"]: t["messages"] for t in info["topics"]} == COUNTS
    empty = tmp_path / "empty"
    empty.mkdir()
    code, _, err = cli(capsys, "info", str(empty))
    assert code == 2 and err.count("\n") == 1 and "without .mcap files" in err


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


# --------------------------------------------------------------------------- info
@pytest.mark.parametrize("sample", SAMPLE_LOGS, ids=lambda p: p.name)
def test_info_agrees_with_the_mcap_packages_summary(sample: Path) -> None:
    info = describe(sample)
    s = summary_of(sample)
    counts = {s.channels[cid].topic: n for cid, n in s.statistics.channel_message_counts.items()}
    with sample.open("rb") as fh:
        (meta,) = [m for m in make_reader(fh).iter_metadata() if m.name == sc.CONFIG_METADATA_NAME]
    config = {k: json.loads(v) for k, v in meta.metadata.items()}
    assert info["finished"] and info["damage"] is None and info["error"] is None
    assert info["slots"] == counts[sc.TOPIC_STATE] == config["slots"]
    assert info["first_slot"] == s.statistics.message_start_time // SLOT_NS == 0
    assert info["packets"] == counts[sc.TOPIC_DEPARTURE] and info["samples"] == counts[sc.TOPIC_SAMPLE]
    assert info["duration_s"] == pytest.approx(info["slots"] * config["slot_ns"] / 1e9)
    assert {t["topic"]: t["messages"] for t in info["topics"]} == counts
    assert all(t["message_encoding"] == "protobuf" and t["schema"].startswith("aoi_trace.") for t in info["topics"])
    assert info["chunks"]["count"] == len(s.chunk_indexes)
    assert info["chunks"]["compression"] == {"zstd": len(s.chunk_indexes)}
    assert info["chunks"]["compressed_bytes"] == sum(ci.compressed_size for ci in s.chunk_indexes)
    assert info["chunks"]["uncompressed_bytes"] == sum(ci.uncompressed_size for ci in s.chunk_indexes)
    assert info["config"] == config and info["metadata"] == [sc.CONFIG_METADATA_NAME]
    assert info["d"] == len(config["A"]) and info["bytes"] == sample.stat().st_size


def test_info_command_text_and_json(capsys: pytest.CaptureFixture[str]) -> None:
    sample = SAMPLE_LOGS[0]
    assert main(["info", str(sample)]) == 0
    out = capsys.readouterr().out
    assert "finished (summary and footer)" in out
    assert re.search(r"slots\s+6,000 \(0 \.\. 5,999\), 6 s at 1 ms per slot", out)
    assert re.search(r"/plant/state\s+6,000\s+protobuf\s+aoi_trace\.PlantState", out)
    assert not re.search(r"^\s+check\s", out, re.M)  # no check line unless asked (the path may hold "check")
    assert main(["info", "--check", str(sample)]) == 0
    assert re.search(r"^\s+check\s+sound: no problems found$", capsys.readouterr().out, re.M)
    assert main(["info", "--json", "--check", str(sample), str(SAMPLE_LOGS[1])]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["path"] for r in rows] == [str(sample), str(SAMPLE_LOGS[1])]
    assert all(r["problems"] == [] for r in rows)


def test_info_of_a_truncated_log_counts_what_is_there(small: Path, tmp_path: Path) -> None:
    data = small.read_bytes()
    table = chunk_table(small)
    start, end, _ = table[20]
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: end + 5])  # chunk 20 complete, its message indexes torn
    info = describe(cut)
    assert not info["finished"] and "claims" in info["damage"] or "ends" in info["damage"]
    assert info["slots"] == table[20][2]
    state = next(t for t in info["topics"] if t["topic"] == sc.TOPIC_STATE)
    assert state["messages"] == table[20][2]  # the torn chunk's messages are counted by walking it
    assert any("truncated" in w for w in info["warnings"])
