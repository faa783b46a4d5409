"""``aoi-trace demo``: Ctrl-C stops the demo (exit 130); the run it cut short is neither analyzed nor left
under the name of a finished log."""

from __future__ import annotations

import signal
import subprocess
from pathlib import Path

import pytest
from conftest import cli, wait_for_size
from logs import CLI

from aoi_trace.analysis.metrics import DEPARTURES_PER_BATCH, MIN_FINAL_BATCHES
from aoi_trace.commands import demo
from aoi_trace.commands.table import MIN_CELL_DEPARTURES, short_cells
from aoi_trace.recorders.mcaplog.reader import open_log


def test_ctrl_c_during_a_run_stops_the_demo_and_leaves_the_cut_log_as_partial(tmp_path: Path) -> None:
    runs = tmp_path / "runs"
    proc = subprocess.Popen(
        [CLI, "demo", "--runs", str(runs), "--slots", "20000000", "--table-slots", "1000"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    part = runs / "zero-wait.mcap.partial"
    try:
        wait_for_size(part, 1_000_000, timeout=60)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 130, err
    assert err.strip() == "aoi-trace: interrupted"
    assert "slots per policy" in out  # the demo's opening line, and nothing after it
    assert "zero-wait" not in out.split("slots per policy", 1)[1]  # no analysis of the cut run
    assert sorted(p.name for p in runs.iterdir()) == ["zero-wait.mcap.partial"]
    with open_log(part) as log:  # what was recorded is kept, as a valid log of fewer slots than asked
        assert 0 < log.slots < 20_000_000


def test_table_slots_too_few_for_an_interval_is_one_warning_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], short_demo_figure: int
) -> None:
    code, _, err = cli(capsys, "demo", "--runs", str(tmp_path / "runs"), "--slots", "2000", "--table-slots", "10")
    assert code == 0, err
    (line,) = [w for w in err.splitlines() if "Table 1" in w]
    assert line.startswith("aoi-trace: warning: 12 of Table 1's 12 simulated cells are too short")
    assert "--table-slots" in line and "Traceback" not in err


def test_short_cells_names_the_fewest_and_is_silent_from_the_batch_rule_on() -> None:
    need = MIN_FINAL_BATCHES * DEPARTURES_PER_BATCH
    assert MIN_CELL_DEPARTURES == need
    assert short_cells({"p = 0.5, meas": need, "p = 0.01, meas": need + 7}, 10_000) is None
    text = short_cells({"p = 0.5, meas": 5 * need, "p = 0.01, meas": need // 4}, 10_000)
    assert text is not None and text.startswith("1 of Table 1's 2 simulated cells")
    assert f"the p = 0.01, meas cell has {need // 4:,} departures in 10,000 slots" in text
    assert "about 40,000 slots would do" in text  # 4 times the slots for 4 times the departures


# --------------------------------------------------------------------------- 6-7. make demo, installing
def test_demo_says_what_it_replaces_and_how_long_a_table_cell_is(tmp_path: Path, short_demo_figure: int) -> None:
    runs = tmp_path / "runs"
    runs.mkdir()
    (runs / "zero-wait.mcap").write_bytes(b"an earlier run")
    (runs / "waits.png").write_bytes(b"an earlier figure")
    (runs / "mine.txt").write_text("not the demo's")
    lines: list[str] = []
    demo.run(runs=runs, slots=5_000, table_slots=2_000, say=lines.append)
    assert lines[0] == (
        f"replacing the earlier demo's zero-wait.mcap, waits.png in {runs}/ (--runs DIR writes elsewhere)"
    )
    assert (runs / "mine.txt").read_text() == "not the demo's"
    assert any("of a 2,000-slot run per cell" in line for line in lines)
    assert {p.name for p in demo.demo_files(runs)} <= {p.name for p in runs.iterdir()}
