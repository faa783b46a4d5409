"""``aoi-trace age --follow``: a bag being written by another process, followed until it closes or Ctrl-C.

The end-to-end tests run the console script beside a writer process (``tests/bag_writers.py``,
which writes a batch each time it is told to): the test waits for the follower to print the
figures of each batch before it has the next one written, so every refresh is seen, with no
timing in the assertions. The in-process tests write the next batch where the command sleeps.
"""

from __future__ import annotations

import io
import json
import queue
import signal
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

import numpy as np
import pytest
from bag_writers import GrowingBag, age_json, mixed_rows
from conftest import cli
from logs import CLI

import aoi_trace.commands.age as age_command
from aoi_trace.recorders.bags.stamps import read_stamps
from aoi_trace.recorders.viewer.age import sawtooth

WRITER = str(Path(__file__).resolve().parents[1] / "bag_writers.py")
GUARD_S = 120  # a guard against a hang, not a measurement


def lines_of(stream: IO[str]) -> queue.Queue[str | None]:
    """The lines of a stream, as they come (None at its end), read on a thread."""
    out: queue.Queue[str | None] = queue.Queue()

    def pump() -> None:
        for line in stream:
            out.put(line)
        out.put(None)

    threading.Thread(target=pump, daemon=True).start()
    return out


def next_line(lines: queue.Queue[str | None]) -> str | None:
    return lines.get(timeout=GUARD_S)


def path_of(tmp_path: Path, storage: str) -> Path:
    return tmp_path / ("live.mcap" if storage == "mcap" else "bag")


class Writer:
    """The writer process: a GrowingBag of mixed_rows(n) in ``batches`` batches, a batch per ``step()``."""

    def __init__(self, path: Path, storage: str, n: int, batches: int) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, WRITER, str(path), storage, str(n), str(batches)],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
        )  # fmt: skip
        assert self.proc.stdin is not None and self.proc.stdout is not None
        self.stdin, self.lines = self.proc.stdin, lines_of(self.proc.stdout)

    def step(self) -> int:
        """Write the next batch; the rows written so far."""
        self.stdin.write("next\n")
        self.stdin.flush()
        line = next_line(self.lines)
        assert line is not None and line.startswith("wrote "), line
        return int(line.split()[1])

    def close(self) -> None:
        if self.proc.poll() is None:
            self.stdin.write("close\n")
            self.stdin.flush()
            assert next_line(self.lines) == "closed\n"
        self.proc.wait(timeout=GUARD_S)


def follower(path: Path, *flags: str) -> tuple[subprocess.Popen[str], queue.Queue[str | None]]:
    proc = subprocess.Popen(
        [CLI, "age", "--follow", str(path), "--json", "--interval", "0.2", *flags],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    assert proc.stdout is not None
    return proc, lines_of(proc.stdout)


def refresh_with(lines: queue.Queue[str | None], messages: int) -> dict[str, Any]:
    """The first refresh the follower prints whose topics hold ``messages`` messages in all."""
    while True:
        line = next_line(lines)
        assert line is not None, "the follower ended early"
        obj: dict[str, Any] = json.loads(line)
        if sum(t["messages"] for t in obj["topics"]) == messages:
            return obj


def running(path: Path) -> list[int]:
    """The processes whose command line names ``path``."""
    out = []
    for proc in Path("/proc").iterdir():
        if proc.name.isdigit():
            try:
                if str(path).encode() in (proc / "cmdline").read_bytes():
                    out.append(int(proc.name))
            except OSError:
                pass
    return out


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_follow_a_bag_written_by_another_process_ends_with_the_figures_of_age(
    tmp_path: Path, storage: str, capsys: pytest.CaptureFixture[str]
) -> None:
    path = path_of(tmp_path, storage)
    writer = Writer(path, storage, 1200, 4)
    try:
        written = writer.step()
        proc, lines = follower(path)
        first = refresh_with(lines, written)
        assert not first["closed"]
        for _ in range(3):
            written = writer.step()
            seen = refresh_with(lines, written)  # each batch is seen, by a refresh that reads only it
            assert not seen["closed"] and seen["refresh"] > first["refresh"]
        writer.close()
        last = None
        while (line := next_line(lines)) is not None:
            last = json.loads(line)
        assert proc.wait(timeout=GUARD_S) == 0  # it ended by itself when the recording closed
        assert proc.stderr is not None
        err = proc.stderr.read()
        assert "still being written" in err and "Traceback" not in err
    finally:
        writer.proc.kill()
    assert last is not None and last["closed"]
    assert last["topics"] == age_json(capsys, str(path))  # the batch command's figures, to the bit


def test_ctrl_c_on_a_bag_that_never_closes_exits_at_once_with_its_figures(tmp_path: Path) -> None:
    storage = "mcap"  # the reader with worker threads
    path = path_of(tmp_path, storage)
    writer = Writer(path, storage, 600, 3)
    try:
        written = writer.step()
        proc, lines = follower(path)
        seen = refresh_with(lines, written)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=GUARD_S)
        assert proc.returncode == 130
        assert "stopped following" in err and "Traceback" not in err
        assert seen["topics"][0]["messages"] > 0 and not seen["closed"]
        assert running(path) == [writer.proc.pid]  # the follower left nothing running; the writer goes on
        assert writer.step() > written
    finally:
        writer.close()


def growing(monkeypatch: pytest.MonkeyPatch, path: Path, storage: str, n: int, k: int) -> Iterator[int]:
    """A bag of mixed_rows(n) that gets its next batch each time the command sleeps, then closes."""
    rows = mixed_rows(n)
    size = len(rows) // k
    bag = GrowingBag(path, storage)
    bag.write(rows[:size])
    steps = iter(range(1, k + 1))

    def sleep(_seconds: float) -> None:
        i = next(steps, None)
        if i == k:
            bag.close()
        elif i is not None:
            bag.write(rows[i * size : (i + 1) * size if i < k - 1 else len(rows)])

    monkeypatch.setattr(age_command.time, "sleep", sleep)
    yield len(rows)


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_json_lines_one_per_refresh_the_last_one_the_batch_figures(
    tmp_path: Path, storage: str, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    path = path_of(tmp_path, storage)
    total = next(growing(monkeypatch, path, storage, 800, 4))
    code, out, err = cli(capsys, "age", "--follow", str(path), "--json", "--interval", "0.01", "--A", "0.9",
                         "--slot-ns", "1000000")  # fmt: skip
    assert code == 0, err
    objs = [json.loads(line) for line in out.splitlines()]
    assert [o["refresh"] for o in objs] == list(range(len(objs))) and len(objs) == 5
    counts = [sum(t["messages"] for t in o["topics"]) for o in objs]
    assert counts == sorted(counts) and counts[-1] == total and [o["closed"] for o in objs] == [False] * 4 + [True]
    code, batch, _ = cli(capsys, "age", str(path), "--json", "--A", "0.9", "--slot-ns", "1000000")
    assert objs[-1]["topics"] == json.loads(batch)
    o = objs[-1]
    reading = next(t for t in o["topics"] if t["topic"] == "/reading")
    assert o["age_now_s"]["/reading"] >= 0 and reading["ef_delta"] > 0
    assert err.count("still being written") == 1  # the note once, not once per refresh


class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


@pytest.mark.parametrize("tty", [True, False])
def test_text_is_redrawn_in_place_only_on_a_terminal(
    tmp_path: Path, tty: bool, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "live.mcap"
    total = next(growing(monkeypatch, path, "mcap", 400, 3))
    screen = Terminal() if tty else io.StringIO()
    monkeypatch.setattr(sys, "stdout", screen)
    code, _, _ = cli(capsys, "age", "--follow", str(path), "--interval", "0.01")
    text = screen.getvalue()
    assert code == 0
    per_refresh = 4  # three topics and the state line
    if tty:
        assert text.count("\x1b[2K") == 4 * per_refresh and text.count(f"\x1b[{per_refresh}F") == 3
    else:
        assert "\x1b" not in text and text.count("\n") == 4 * per_refresh
    assert text.removesuffix("\x1b[J").rstrip().endswith(f"(closed; refresh 3, {total:,} messages)")


def test_follow_refuses_csv_several_files_a_bad_interval_and_ros1(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "live.mcap"
    bag = GrowingBag(path, "mcap")
    bag.write(mixed_rows(40))
    bag.close()
    for argv, says in [
        (["--csv"], "not --csv"),
        ([str(path)], "one recording"),
        (["--interval", "0"], "--interval must be a positive"),
        (["--interval", "nan"], "--interval must be a positive"),
    ]:
        code, out, err = cli(capsys, "age", "--follow", str(path), *argv)
        assert code == 2 and out == "" and says in err and err.count("\n") == 1, err
    ros1 = tmp_path / "r.bag"
    ros1.write_bytes(b"#ROSBAG V2.0\n" + bytes(64))
    code, _, err = cli(capsys, "age", "--follow", str(ros1))
    assert code == 2 and "ROS 1 bag" in err and err.count("\n") == 1
    code, _, err = cli(capsys, "age", "--follow", str(tmp_path / "none.mcap"))
    assert code == 2 and "does not exist" in err


def test_view_age_follow_streams_each_piece_of_the_sawtooth_once(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import pyarrow as pa
    from rerun.chunk import RrdReader

    path = tmp_path / "live.mcap"
    next(growing(monkeypatch, path, "mcap", 600, 4))
    out_rrd = tmp_path / "live.rrd"
    code, out, err = cli(capsys, "view", str(path), "--age", "--follow", "--interval", "0.01", "--save", str(out_rrd),
                         "--max-points", "0")  # fmt: skip
    assert code == 0 and out.startswith(f"wrote {out_rrd}: the AoI of 2 topics") and "Traceback" not in err
    series: dict[str, tuple[list[Any], list[Any]]] = {}
    for chunk in RrdReader(out_rrd).stream():
        rb = chunk.to_record_batch()
        if not chunk.is_static and "Scalars:scalars" in rb.schema.names:
            t, v = series.setdefault(chunk.entity_path, ([], []))
            t.append(np.asarray(rb.column("log_time").cast(pa.int64())))
            v.append(np.asarray(rb.column("Scalars:scalars").flatten()))
    rec = read_stamps(path)
    for topic in ("/reading", "/tagged"):
        g, r = rec.topic(topic).generation_ns, rec.topic(topic).reception_ns
        times, ages = sawtooth(g, r)  # of the finished bag, at once
        name = topic.strip("/")
        t = np.concatenate(series[f"/age/{name}/aoi"][0])
        v = np.concatenate(series[f"/age/{name}/aoi"][1])
        order = np.argsort(t, kind="stable")
        assert len(series[f"/age/{name}/aoi"][0]) > 1  # in pieces, as the bag grew
        np.testing.assert_array_equal(t[order], times)  # every vertex, each sent once
        np.testing.assert_array_equal(v[order], ages)
        mt = np.concatenate(series[f"/age/{name}/receptions"][0])
        np.testing.assert_array_equal(np.sort(mt), np.sort(r))
    code, _, err = cli(capsys, "view", str(path), "--follow")
    assert code == 2 and "--follow goes with --age" in err
