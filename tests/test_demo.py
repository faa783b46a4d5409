"""``aoi-trace demo``: Ctrl-C stops the demo (exit 130); the run it cut short is neither analyzed nor left
under the name of a finished log."""

from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

from conftest import wait_for_size

from aoi_trace.recorders.mcaplog.reader import open_log

CLI = str(Path(sys.executable).parent / "aoi-trace")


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
