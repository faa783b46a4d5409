"""sweep's results file: never the sweep description itself, and never rows of two designs.

A sweep resumes from the rows its output already holds; rows that are no point of the description
(another ``slots``, other seeds, another grid) would be mixed with the new ones silently, so the
command refuses, in a sentence that names the difference, before anything runs.
"""

from __future__ import annotations

from pathlib import Path

import pytest

pytest.importorskip("pyarrow")
pytest.importorskip("distributed")

from aoi_trace.commands import sweep  # noqa: E402
from aoi_trace.commands.cli import main  # noqa: E402
from aoi_trace.commands.sweep_grid import PointRow  # noqa: E402


def results_of(spec: Path, out: Path) -> bytes:
    """``out`` holding a finished row for every point of the description ``spec``; its bytes."""
    description = sweep.load_sweep(spec)
    rows = [
        PointRow(point=p.key, params=p.params, seed=p.seed, slots=p.slots, packets=1).to_row()
        for p in description.points
    ]
    sweep.write_results(out, rows, {p.key: p.index for p in description.points})
    return out.read_bytes()


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_the_output_cannot_be_the_description(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    spec = tmp_path / "same.toml"
    spec.write_text("slots = 1000\nseeds = [0]\n")
    before = spec.read_bytes()
    for flags in ((), ("--force",), ("--dry-run",)):
        code, _, err = run(capsys, "sweep", str(spec), "-o", str(spec), *flags)
        assert code == 2 and err.count("\n") == 1, err
        assert f"the output {spec} is the sweep description; write the results to another file" in err
    assert spec.read_bytes() == before


@pytest.mark.parametrize(
    ("other", "difference"),
    [
        ("slots = 2000\nseeds = [0, 1]\n", "slots 1,000 there, 2,000 in"),
        ("slots = 1000\nseeds = [5, 6]\n", "seed 0 there, seeds [5, 6] in"),
        ("slots = 1000\nseeds = [0, 1]\n[grid]\nA = [0.5]\n", 'A = 1.0 there, which no point of'),
    ],
)
def test_resuming_into_rows_of_another_design_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], other: str, difference: str
) -> None:
    first = tmp_path / "first.toml"
    first.write_text("slots = 1000\nseeds = [0, 1]\n")
    out = tmp_path / "r.parquet"
    before = results_of(first, out)
    second = tmp_path / "second.toml"
    second.write_text(other)
    for flags in (("--dry-run",), ()):
        code, _, err = run(capsys, "sweep", str(second), "-o", str(out), *flags)
        assert code == 2 and err.count("\n") == 1, err
        assert f"{out} holds 2 rows of another sweep design ({difference}" in err, err
        assert "use --force to replace it" in err
    assert out.read_bytes() == before
    code, text, _ = run(capsys, "sweep", str(second), "-o", str(out), "--force", "--dry-run")
    assert code == 0 and "0 done" in text  # --force discards the rows: every point to do


def test_the_same_design_and_a_grown_grid_resume(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    first = tmp_path / "first.toml"
    first.write_text("slots = 1000\nseeds = [0, 1]\n")
    out = tmp_path / "r.parquet"
    results_of(first, out)
    code, text, _ = run(capsys, "sweep", str(first), "-o", str(out), "--dry-run")
    assert code == 0 and text.strip().endswith("2 points, 2 done, 0 to do")
    grown = tmp_path / "grown.toml"  # the old points are still points of the grown description
    grown.write_text("slots = 1000\nseeds = [0, 1, 2]\n")
    code, text, _ = run(capsys, "sweep", str(grown), "-o", str(out), "--dry-run")
    assert code == 0 and text.strip().endswith("3 points, 2 done, 1 to do")
