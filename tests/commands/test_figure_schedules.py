"""``figure schedules``: a network file's loops drawn under the schedules compared (its own schedule unused);
a file without loops, or with the control objective, is refused in one sentence before anything is drawn."""

from __future__ import annotations

from pathlib import Path

import matplotlib.image
import pytest

from aoi_trace.commands.cli import main

CELL = """schedule = "cyclic:1,2"
[[loop]]
name = "conveyor"
A = 0.95
channel = "geometric:p=0.5"

[[loop]]
name = "arm"
A = 1.1
channel = "uniform:low=1,high=3"
"""


def test_schedules_draws_a_png(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cell, out = tmp_path / "cell.toml", tmp_path / "s.png"
    cell.write_text(CELL)
    argv = ["figure", "schedules", "--loops", str(cell), "--period", "3", "--slots", "5000", "-o", str(out)]
    assert main(argv) == 0
    assert capsys.readouterr().out.strip() == f"wrote {out}"
    assert matplotlib.image.imread(out).ndim == 3


@pytest.mark.parametrize(
    ("text", "words"),
    [('A = 0.9\nchannel = "geometric:p=0.5"\n', "has no [[loop]] tables"),
     ('objective = "control"\n' + CELL, "objective 'control' is not drawn")],
)  # fmt: skip
def test_schedules_refuses_a_file_it_cannot_draw(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str, words: str
) -> None:
    cell, out = tmp_path / "cell.toml", tmp_path / "s.png"
    cell.write_text(text)
    assert main(["figure", "schedules", "--loops", str(cell), "-o", str(out)]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith("aoi-trace: error: ") and words in err[0]
    assert not out.exists()
