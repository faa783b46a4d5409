"""recorders/mcaplog/walk.py's sentence for a file that is not MCAP: a ROS 1 bag is told a tool that is
installed (rosbags-convert, with rosbags) and a command that does convert it."""

from __future__ import annotations

import json
import struct
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from logs import CLI, RERUN, SAMPLE_LOGS, one_sentence, rerun_env
from rosbags.rosbag1 import Writer
from rosbags.typesys import Stores, get_typestore

from aoi_trace.commands.cli import main

BIN = Path(sys.executable).parent


def test_a_ros1_bag_is_read_by_age_and_named_by_the_commands_that_take_only_logs(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    store = get_typestore(Stores.ROS1_NOETIC)
    String = store.types["std_msgs/msg/String"]
    bag = tmp_path / "old.bag"
    with Writer(bag) as w:
        conn = w.add_connection("/chatter", "std_msgs/msg/String", typestore=store)
        for i in range(5):
            w.write(conn, (i + 1) * 10**9, bytes(store.serialize_ros1(String(data=f"x{i}"), "std_msgs/msg/String")))
    assert main(["analyze", str(bag)]) == 2  # analyze wants an aoi-trace log: one sentence naming who reads it
    err = capsys.readouterr().err
    assert "ROS 1 bag" in err and "aoi-trace age" in err and err.count("\n") == 1
    assert main(["age", str(bag), "--json"]) == 0
    (direct,) = json.loads(capsys.readouterr().out)
    # the same bag converted to MCAP by rosbags' own converter (installed beside this python) reads the same
    convert = [str(BIN / "rosbags-convert"), "--src", str(bag), "--dst", str(tmp_path / "converted"),
               "--dst-storage", "mcap"]  # fmt: skip
    subprocess.run(convert, check=True, capture_output=True, timeout=120)
    assert main(["age", str(tmp_path / "converted"), "--json"]) == 0
    (converted,) = json.loads(capsys.readouterr().out)
    assert direct["topic"] == converted["topic"] == "/chatter" and direct["messages"] == converted["messages"] == 5
    same = ("stamp", "span_s", "mean_aoi_s", "mean_delay_s")
    assert {k: direct.get(k) for k in same} == {k: converted.get(k) for k in same}


# --------------------------------------------------------------------------- not a log
@pytest.fixture(scope="module")
def rrd(tmp_path_factory: pytest.TempPathFactory) -> Path | None:
    """A Rerun recording of a sample log, by `rerun mcap convert`."""
    if not RERUN.exists():
        return None
    tmp = tmp_path_factory.mktemp("rrd")
    out = tmp / "d2.rrd"
    proc = subprocess.run(
        [str(RERUN), "mcap", "convert", str(SAMPLE_LOGS[-1]), "-o", str(out)],
        capture_output=True,
        text=True,
        timeout=300,
        env=rerun_env(tmp / "home"),
    )
    assert proc.returncode == 0, proc.stderr
    return out


NOT_LOGS: dict[str, Any] = {
    "garbage": lambda: np.random.default_rng(1).integers(0, 256, 5_000, dtype=np.uint8).tobytes(),
    "empty": lambda: b"",
    "zeros": lambda: bytes(4096),
    "json": lambda: json.dumps({"slot": [0, 1, 2], "x": [0.1, 0.2, 0.3]}).encode(),
    "magic-only": lambda: b"\x89MCAP0\r\n",
    "header-then-garbage": lambda: b"\x89MCAP0\r\n" + bytes([1]) + struct.pack("<Q", 2**63) + b"junk",
}


@pytest.mark.parametrize("kind", [*NOT_LOGS, "rrd", "missing", "directory"])
def test_not_a_log_is_one_sentence(
    kind: str, tmp_path: Path, rrd: Path | None, capsys: pytest.CaptureFixture[str]
) -> None:
    if kind == "rrd":
        if rrd is None:
            pytest.skip("the rerun console script is not installed beside python")
        path = rrd
    elif kind == "missing":
        path = tmp_path / "nope.mcap"
    elif kind == "directory":
        path = tmp_path / "dir.mcap"
        path.mkdir()
    else:
        path = tmp_path / f"{kind}.mcap"
        path.write_bytes(NOT_LOGS[kind]())
    # A file that starts with the MCAP magic is an MCAP file cut short: info describes it (exit 0) and
    # --check finds it truncated (exit 1); everything else is one sentence and exit 2.
    mcap = kind in ("magic-only", "header-then-garbage")
    commands = [
        (["analyze", str(path)], 2),
        (["analyze", "--json", str(path)], 2),
        (["info", str(path)], 0 if mcap else 2),
        (["info", "--check", str(path)], 1 if mcap else 2),
        (["recover", str(path), "-o", str(tmp_path / "out.mcap")], 2),
        (["theory", "--channel", f"trace:path={path}"], 2),
    ]
    for argv, code in commands:
        assert main(argv) == code, argv
        out, err = capsys.readouterr()
        if code == 2:
            one_sentence(err)
            assert out.strip() == "", (argv, out)
            if kind == "rrd" and argv[0] in ("analyze", "info"):
                assert "it is a Rerun recording (.rrd)" in err
        else:
            assert "Traceback" not in err and "truncated" in out
    assert not (tmp_path / "out.mcap").exists() and not (tmp_path / "out.mcap.partial").exists()
    if kind in ("garbage", "rrd", "json"):  # and through the installed command
        proc = subprocess.run([CLI, "analyze", str(path)], capture_output=True, text=True, timeout=120)
        assert proc.returncode == 2
        one_sentence(proc.stderr)
