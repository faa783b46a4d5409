"""``aoi-trace table``: Ctrl-C stops the command (exit 130) instead of printing a table with a cut-short cell."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path

from conftest import wait_for_size
from logs import CLI


def _first_cell(tmp: Path, timeout: float) -> Path:
    """The first simulated cell's log being written (``table`` records each cell in a temporary directory)."""
    deadline = time.time() + timeout
    while time.time() < deadline:
        found = sorted(tmp.glob("aoi-table1-*/cell.mcap.partial"))
        if found:
            return found[0]
        time.sleep(0.02)
    raise AssertionError("table never started recording its first cell")


def test_ctrl_c_during_a_cell_stops_the_table_with_130_and_prints_no_table(tmp_path: Path) -> None:
    proc = subprocess.Popen(
        [CLI, "table", "--slots", "2000000"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "TMPDIR": str(tmp_path)},
    )
    try:
        wait_for_size(_first_cell(tmp_path, timeout=60), 100_000, timeout=60)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 130, err
    assert out == ""  # no table, not even its theory columns
    assert err.strip() == "aoi-trace: interrupted"
    assert list(tmp_path.iterdir()) == []  # the cell's temporary directory is gone
