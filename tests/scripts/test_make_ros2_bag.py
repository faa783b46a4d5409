"""scripts/make_ros2_bag.py: an existing OUT_DIR is refused without --force, and with it only a bag
the script wrote is replaced; what it did not write is never removed, and a failed run leaves nothing."""

from __future__ import annotations

import resource
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("rosbags")

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = str(ROOT / "scripts" / "make_ros2_bag.py")


def make(out: Path, *flags: str, limit: int | None = None) -> subprocess.CompletedProcess[str]:
    def limited() -> None:
        if limit is not None:  # Python ignores SIGXFSZ: a write past the limit fails with EFBIG
            resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    return subprocess.run(
        [sys.executable, SCRIPT, str(out), "--seconds", "2", *flags],
        capture_output=True, text=True, timeout=120, preexec_fn=limited,
    )  # fmt: skip


def refused(proc: subprocess.CompletedProcess[str], words: str) -> None:
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("make_ros2_bag.py: error: ") and words in lines[0], proc.stderr


def tree(path: Path) -> dict[str, bytes]:
    return {str(p.relative_to(path)): p.read_bytes() for p in sorted(path.rglob("*")) if p.is_file()}


def test_a_directory_of_other_files_is_never_removed(tmp_path: Path) -> None:
    out = tmp_path / "paper"
    out.mkdir()
    (out / "paper.tex").write_text("\\section{Results}\n")
    before = tree(out)
    refused(make(out), "exists; use --force")
    refused(make(out, "--force"), "is not a bag this script writes (it holds 'paper.tex'); nothing was removed")
    assert tree(out) == before


def test_a_bag_beside_another_file_is_not_removed_either(tmp_path: Path) -> None:
    out = tmp_path / "robot"
    assert make(out).returncode == 0
    (out / "notes.txt").write_text("run 3: the wheel slipped\n")
    before = tree(out)
    refused(make(out, "--force"), "it holds 'notes.txt'")
    assert tree(out) == before


def test_a_file_in_the_way_is_refused_with_or_without_force(tmp_path: Path) -> None:
    out = tmp_path / "robot"
    out.write_text("not a directory")
    refused(make(out), "exists; use --force")
    refused(make(out, "--force"), "is a file, not a bag directory")
    assert out.read_text() == "not a directory"


def test_force_replaces_a_bag_the_script_wrote(tmp_path: Path) -> None:
    out = tmp_path / "robot"
    assert make(out, "--seed", "1").returncode == 0
    first = tree(out)
    assert sorted(first) == ["metadata.yaml", "robot.mcap"]
    refused(make(out), "exists; use --force")
    assert tree(out) == first
    proc = make(out, "--force")  # another seed: other messages, so the bag was really rewritten
    assert proc.returncode == 0, proc.stderr
    again = tree(out)
    assert sorted(again) == sorted(first) and again["robot.mcap"] != first["robot.mcap"]
    fresh = tmp_path / "fresh" / "robot"
    assert make(fresh).returncode == 0
    assert tree(fresh)["robot.mcap"] == again["robot.mcap"]  # the same as a bag written where nothing was


def test_a_failed_write_leaves_nothing(tmp_path: Path) -> None:
    out = tmp_path / "robot"
    refused(make(out, limit=20_000), "cannot write")
    assert list(tmp_path.iterdir()) == []
