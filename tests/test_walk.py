"""recorders/mcaplog/walk.py's sentence for a file that is not MCAP: a ROS 1 bag is told a tool that is
installed (rosbags-convert, with rosbags) and a command that does convert it."""

from __future__ import annotations

import json
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest
from rosbags.rosbag1 import Writer
from rosbags.typesys import Stores, get_typestore

from aoi_trace.commands.cli import main

BIN = Path(sys.executable).parent


def test_a_ros1_bag_is_told_an_installed_converter_whose_command_works(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    store = get_typestore(Stores.ROS1_NOETIC)
    String = store.types["std_msgs/msg/String"]
    bag = tmp_path / "old.bag"
    with Writer(bag) as w:
        conn = w.add_connection("/chatter", "std_msgs/msg/String", typestore=store)
        for i in range(5):
            w.write(conn, (i + 1) * 10**9, bytes(store.serialize_ros1(String(data=f"x{i}"), "std_msgs/msg/String")))
    assert main(["age", str(bag)]) == 2
    err = capsys.readouterr().err
    assert "ROS 1 bag" in err and err.count("\n") == 1
    (command,) = re.findall(r"rosbags-convert --src \S+ --dst \S+ --dst-storage mcap", err)
    argv = shlex.split(command.replace("IN.bag", str(bag)).replace("OUT_DIR", str(tmp_path / "converted")))
    assert (BIN / argv[0]).exists()  # the tool named is installed beside this python
    subprocess.run([str(BIN / argv[0]), *argv[1:]], check=True, capture_output=True, timeout=120)
    assert main(["age", str(tmp_path / "converted"), "--json"]) == 0
    (row,) = json.loads(capsys.readouterr().out)
    assert row["topic"] == "/chatter" and row["messages"] == 5
