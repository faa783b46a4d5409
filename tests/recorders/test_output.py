"""The output rule (recorders/output.py) and every command that writes a file through it.

The helper: its refusals (one sentence each, before any work), the ``.partial`` renamed into place
only when the block ends normally, removed on an error or an interrupt (unless the writer keeps
it), an :class:`OSError` turned into one sentence. The commands: each one that writes (record,
replay, recover, view --save, view beside the log, view --age --save, figure, demo --runs, sweep)
runs once under RLIMIT_FSIZE (Python ignores SIGXFSZ, so the write fails with EFBIG, as on a full
disk) and once into a read-only file system; each must exit 2 with one sentence and leave no file.
"""

from __future__ import annotations

import os
import resource
import shutil
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from logs import CLI, one_sentence

from aoi_trace.commands import view
from aoi_trace.commands.cli import main
from aoi_trace.errors import AoiTraceError, RecordError
from aoi_trace.recorders.output import Output, OutputError, check_output, output_directory, partial_path

ROOT = Path(__file__).resolve().parents[2]
LOG = ROOT / "sample_logs" / "d1_optimal.mcap"
LIMIT = 1000  # bytes: less than any output's first write (an MCAP header, an .rrd, a PNG, a Parquet file)


# --------------------------------------------------------------------------- the helper's refusals
def test_check_output_refuses_each_case_in_one_sentence(tmp_path: Path) -> None:
    taken = tmp_path / "taken.mcap"
    taken.write_bytes(b"keep me")
    folder = tmp_path / "folder"
    folder.mkdir()
    cases = {
        "names no file": Path(""),
        "is a directory": folder,
        "does not exist": tmp_path / "missing" / "x.mcap",
        "already exists; use --force": taken,
    }
    for words, out in cases.items():
        with pytest.raises(OutputError, match=words) as info:
            check_output(out, force=False, example="run.mcap")
        assert "\n" not in str(info.value)
    check_output(taken, force=True, example="run.mcap")  # --force: an existing file may be replaced
    with pytest.raises(OutputError, match="is a directory"):
        check_output(folder, force=True, example="run.mcap")  # never a directory
    assert taken.read_bytes() == b"keep me"
    assert isinstance(OutputError("x"), AoiTraceError) and isinstance(OutputError("x"), RecordError)  # exit 2


def test_an_output_that_is_an_input_is_refused_even_with_force(tmp_path: Path) -> None:
    src = tmp_path / "in.toml"
    src.write_text("slots = 10\n")
    link = tmp_path / "link.toml"
    os.link(src, link)  # another name of the same file
    for out in (src, link, tmp_path / "." / "in.toml"):
        with pytest.raises(OutputError, match="is the input here"):
            check_output(out, force=True, example="x", inputs=[src], same="the output {out} is the input here")
    check_output(tmp_path / "other.toml", force=True, example="x", inputs=[src])


def test_a_left_partial_is_refused_only_for_the_writers_that_keep_one(tmp_path: Path) -> None:
    out = tmp_path / "run.mcap"
    partial_path(out).write_bytes(b"slots recorded before a crash")
    with pytest.raises(OutputError, match=r"run.mcap.partial exists \(left by an interrupted record\?\); recover"):
        check_output(out, force=False, example="run.mcap", partial_of="record")
    check_output(out, force=False, example="run.mcap")  # a writer whose .partial is scrap overwrites it


# --------------------------------------------------------------------------- the helper's lifecycle
def test_a_complete_output_is_renamed_into_place(tmp_path: Path) -> None:
    out = tmp_path / "a.bin"
    out.write_bytes(b"old")
    with Output(out) as o:
        o.write(b"new ")
        o.write(b"bytes")
        assert o.partial == tmp_path / "a.bin.partial" and o.partial.exists()
        assert out.read_bytes() == b"old"  # the old file stays whole until the new one is complete
    assert out.read_bytes() == b"new bytes" and not o.partial.exists()


@pytest.mark.parametrize("error", [ValueError("a bug"), KeyboardInterrupt(), OutputError("refused")])
def test_an_error_or_an_interrupt_removes_the_partial_and_keeps_the_old_file(tmp_path: Path, error: Any) -> None:
    out = tmp_path / "a.bin"
    out.write_bytes(b"old")
    with pytest.raises(type(error)), Output(out) as o:
        o.write(b"half")
        raise error
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.bin"] and out.read_bytes() == b"old"


def test_an_os_error_becomes_one_sentence_naming_the_output(tmp_path: Path) -> None:
    out = tmp_path / "a.bin"
    with pytest.raises(OutputError, match=r"^cannot write .*a\.bin: No space left on device$"), Output(out) as o:
        o.write(b"x")
        raise OSError(28, "No space left on device")
    assert list(tmp_path.iterdir()) == []


def test_keep_partial_keeps_what_was_written_and_discard_removes_it(tmp_path: Path) -> None:
    out = tmp_path / "run.mcap"
    with pytest.raises(RecordError), Output(out, keep_partial=True) as o:
        o.write(b"recorded slots")
        raise RecordError("the disk is full")
    assert o.partial.read_bytes() == b"recorded slots" and not out.exists()
    with pytest.raises(RecordError), Output(out, keep_partial=True) as o:
        o.discard()
        raise RecordError("nothing was recorded")
    assert list(tmp_path.iterdir()) == []


def test_a_failed_rename_says_where_a_kept_file_is(tmp_path: Path) -> None:
    out = tmp_path / "taken"
    with pytest.raises(OutputError, match="cannot rename .*; the log is kept as .*taken.partial"):
        with Output(out, keep_partial=True, what="the log") as o:
            o.write(b"log")
            out.mkdir()
            (out / "x").write_text("a directory where the file should go")
    assert o.partial.read_bytes() == b"log"
    with pytest.raises(OutputError, match=r"cannot rename .*: Is a directory$"), Output(out) as o:
        o.write(b"scrap")
    assert not o.partial.exists()


def test_output_directory_is_created_and_removed_again_when_the_block_fails(tmp_path: Path) -> None:
    deep = tmp_path / "a" / "b"
    with pytest.raises(ValueError), output_directory(deep) as d:
        assert d.is_dir()
        raise ValueError("the first output failed")
    assert list(tmp_path.iterdir()) == []
    (tmp_path / "file").write_text("x")
    with pytest.raises(OutputError, match="is a file"), output_directory(tmp_path / "file"):
        pass
    existing = tmp_path / "runs"
    existing.mkdir()
    with pytest.raises(ValueError), output_directory(existing):
        raise ValueError("x")
    assert existing.is_dir()  # not created by the block: kept


# --------------------------------------------------------------------------- the commands, through it
def test_view_save_refuses_a_directory_even_with_force(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "taken.rrd"
    out.mkdir()
    assert main(["view", str(LOG), "--save", str(out), "--force"]) == 2
    err = capsys.readouterr().err
    one_sentence(err)
    assert f"the output {out} is a directory" in err and list(out.iterdir()) == []


def test_figure_keeps_the_earlier_image_when_the_new_one_cannot_be_written(tmp_path: Path) -> None:
    out = tmp_path / "w.png"
    assert main(["figure", "waits", "-o", str(out)]) == 0
    before = out.read_bytes()
    assert before[:8] == b"\x89PNG\r\n\x1a\n"
    proc = subprocess.run(
        [CLI, "figure", "waits", "-o", str(out)], capture_output=True, text=True, timeout=120, preexec_fn=limited
    )
    assert proc.returncode == 2
    one_sentence(proc.stderr)
    assert out.read_bytes() == before and sorted(p.name for p in tmp_path.iterdir()) == ["w.png"]


# --------------------------------------------------------------------------- every writer, full disk and read-only
@pytest.fixture(scope="module")
def bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small ROS 2 bag with stamped topics (scripts/make_ros2_bag.py), for view --age."""
    pytest.importorskip("rosbags")
    out = tmp_path_factory.mktemp("bag") / "robot"
    proc = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "make_ros2_bag.py"), str(out), "--seconds", "2"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    subprocess.run([sys.executable, "-c", "import matplotlib.pyplot"], check=True, timeout=120)  # its font cache
    return out / "robot.mcap"


def limited() -> None:
    resource.setrlimit(resource.RLIMIT_FSIZE, (LIMIT, LIMIT))  # Python ignores SIGXFSZ: a write fails with EFBIG


# Each writer: (its arguments, given the input files' directory and the output directory; the inputs it needs).
Argv = Callable[[Path, Path], list[str]]
WRITERS: dict[str, tuple[Argv, tuple[str, ...]]] = {
    "record": (lambda i, o: ["record", "--slots", "3000", "-o", str(o / "r.mcap"), "--quiet"], ()),
    "replay": (lambda i, o: ["replay", str(i / "log.mcap"), "-o", str(o / "r.mcap")], ("log",)),
    "recover": (lambda i, o: ["recover", str(i / "log.mcap"), "-o", str(o / "fixed.mcap")], ("log",)),
    "view --save": (lambda i, o: ["view", str(i / "log.mcap"), "--save", str(o / "v.rrd")], ("log",)),
    "view beside the log": (lambda i, o: ["view", str(o / "log.mcap")], ("log beside",)),
    "view --age --save": (lambda i, o: ["view", str(i / "robot.mcap"), "--age", "--save", str(o / "a.rrd")], ("bag",)),
    "figure": (lambda i, o: ["figure", "waits", "-o", str(o / "w.png")], ()),
    "demo --runs": (lambda i, o: ["demo", "--runs", str(o / "runs"), "--slots", "2000", "--table-slots", "100"], ()),
    "sweep": (lambda i, o: ["sweep", str(i / "s.toml"), "-o", str(o / "r.parquet"), "--workers", "1"], ("sweep",)),
}


def inputs(where: Path, needs: tuple[str, ...], bag: Path) -> list[Path]:
    """Copy the inputs a writer needs into ``where``; the files copied."""
    where.mkdir(exist_ok=True)
    made = []
    for need in needs:
        if need.startswith("log"):
            made.append(where / "log.mcap")
            shutil.copyfile(LOG, made[-1])
        elif need == "bag":
            made.append(where / "robot.mcap")
            shutil.copyfile(bag, made[-1])
        else:
            pytest.importorskip("distributed")
            made.append(where / "s.toml")
            made[-1].write_text("slots = 1000\nseeds = [0]\n")
    return made


def env() -> dict[str, str]:
    return {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}  # view: save, not spawn


@pytest.mark.parametrize("writer", list(WRITERS))
def test_every_writer_on_a_full_disk_is_one_sentence_and_leaves_no_file(tmp_path: Path, bag: Path, writer: str) -> None:
    argv, needs = WRITERS[writer]
    out = tmp_path / "out"
    out.mkdir()
    given = inputs(out if "log beside" in needs else tmp_path / "in", needs, bag)
    before = {p: p.read_bytes() for p in given}
    proc = subprocess.run(
        [CLI, *argv(tmp_path / "in", out)], capture_output=True, text=True, timeout=300, preexec_fn=limited, env=env()
    )
    assert proc.returncode == 2, proc.stderr
    one_sentence(proc.stderr)
    assert "File too large" in proc.stderr
    assert sorted(out.rglob("*")) == sorted(p for p in given if p.parent == out)  # the inputs only
    assert {p: p.read_bytes() for p in given} == before


@pytest.mark.parametrize("writer", list(WRITERS))
def test_every_writer_into_a_read_only_directory_is_one_sentence(tmp_path: Path, bag: Path, writer: str) -> None:
    """A read-only file system (a tmpfs remounted ro in a private mount namespace): root cannot write
    there either, unlike a chmod 555 directory."""
    if shutil.which("unshare") is None:
        pytest.skip("unshare (util-linux) is needed for a read-only mount")
    argv, needs = WRITERS[writer]
    ro = tmp_path / "ro"
    ro.mkdir()
    staged = tmp_path / "staged"  # what goes into the read-only directory before it is made read-only
    given = inputs(staged if "log beside" in needs else tmp_path / "in", needs, bag)
    copies = "".join(f'cp "{p}" "{ro}/" && ' for p in given if p.parent == staged)
    script = f'mount -t tmpfs tmpfs "{ro}" && {copies}mount -o remount,ro "{ro}" || exit 99; exec "$@"'
    cmd = ["unshare", "-m", "sh", "-c", script, "sh", CLI, *argv(tmp_path / "in", ro)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env())
    if proc.returncode == 99 or "unshare failed" in proc.stderr:
        pytest.skip(f"a private read-only mount is not permitted here: {proc.stderr.strip()}")
    assert proc.returncode == 2, proc.stderr
    one_sentence(proc.stderr)
    assert "Read-only file system" in proc.stderr
    assert list(ro.iterdir()) == []  # outside the namespace: nothing was written to the directory


def test_an_interrupted_view_save_leaves_nothing(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Ctrl-C (or SIGTERM, which the command turns into it) in the middle of a log: no .rrd, no .partial."""
    seen = []
    real_add = view.ViewSession.add

    def add_then_interrupt(self: view.ViewSession, block: Any) -> None:
        seen.append(block.first_slot)
        if len(seen) == 2:
            raise KeyboardInterrupt
        real_add(self, block)

    monkeypatch.setattr(view.ViewSession, "add", add_then_interrupt)
    with pytest.raises(KeyboardInterrupt):
        view.view_log(LOG, view.Target(kind="save", path=tmp_path / "v.rrd"))
    assert len(seen) == 2 and list(tmp_path.iterdir()) == []
