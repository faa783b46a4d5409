"""record and record --view (aoi_trace/commands/record_live.py): a plain record imports none of the viewer.

A plain ``record`` loads :mod:`aoi_trace.commands.record` alone; the viewer, the log reader's
analysis and Rerun are the modules of ``record --view`` (:mod:`aoi_trace.commands.record_live`),
loaded only when it is asked for. Checked in a fresh process, by the modules it ends with; and
the live run, in process, against the log it writes.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from logs import read_all

from aoi_trace.block import Block
from aoi_trace.commands import record_live
from aoi_trace.config import RunConfig
from aoi_trace.errors import AoiTraceError

PROBE = """
import sys
from aoi_trace.commands.cli import main
code = main(sys.argv[1:])
print(code, sorted({m.split(".")[0] if not m.startswith("aoi_trace.") else ".".join(m.split(".")[:3])
                    for m in sys.modules}))
"""
VIEWER = ("aoi_trace.commands.view", "aoi_trace.analysis", "aoi_trace.recorders.viewer.sink", "rerun")


def modules_after(argv: list[str]) -> list[str]:
    proc = subprocess.run([sys.executable, "-c", PROBE, *argv], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    code, names = proc.stdout.strip().splitlines()[-1].split(" ", 1)
    assert code == "0", proc.stdout
    return list(eval(names))  # the printed list of names


@pytest.mark.parametrize(("flags", "scipy"), [(["--K", "0.5"], False), ([], True)])
def test_a_plain_record_imports_no_viewer_and_scipy_only_for_the_lqr_gain(
    tmp_path: Path, flags: list[str], scipy: bool
) -> None:
    out = tmp_path / "run.mcap"
    names = modules_after(["record", "--slots", "2000", "-o", str(out), "--quiet", *flags])
    assert out.stat().st_size > 0 and "aoi_trace.commands.record" in names
    assert [n for n in names if n.startswith(VIEWER)] == []
    assert ("scipy" in names) == scipy  # the DARE of the default Q = R = I; a given K needs none


class FakeSession:
    """A live session that keeps what it was sent (no viewer in a test)."""

    url = "http://127.0.0.1:1/"

    def __init__(self) -> None:
        self.blocks: list[tuple[int, int]] = []
        self.calls: list[str] = []

    def on_block(self, block: Block) -> None:
        self.blocks.append((block.first_slot, len(block.slot)))

    def finish(self) -> None:
        self.calls.append("finish")

    def wait(self) -> None:
        self.calls.append("wait")

    def close(self) -> None:
        self.calls.append("close")


def test_record_view_streams_every_block_it_records_then_serves(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    session = FakeSession()
    monkeypatch.setattr(record_live, "live_view", lambda config, *, d, slots: session)
    urls: list[str] = []
    cfg = RunConfig.build({"A": 0.9, "channel": "geometric:p=0.3"})
    res = record_live.run(cfg, output=tmp_path / "live.mcap", slots=3_000, seed=2, quiet=True, on_url=urls.append)
    assert urls == [session.url] and session.calls == []
    log = read_all(tmp_path / "live.mcap")
    assert len(log.slot) == res.slots == 3_000
    starts = [first for first, _ in session.blocks]
    assert starts[0] == 0 and sum(n for _, n in session.blocks) == 3_000  # every slot once, in order
    assert starts == [sum(n for _, n in session.blocks[:i]) for i in range(len(starts))]
    assert res.session is session and res.to_json()["slots"] == 3_000
    record_live.serve(res)
    assert session.calls == ["finish", "wait"]


def test_record_view_closes_its_viewer_when_the_run_fails(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    session = FakeSession()
    monkeypatch.setattr(record_live, "live_view", lambda config, *, d, slots: session)
    (tmp_path / "taken.mcap").write_bytes(b"x")
    with pytest.raises(AoiTraceError, match="already exists"):
        record_live.run(RunConfig.build({"A": 0.9}), output=tmp_path / "taken.mcap", slots=100)
    assert session.calls == ["close"] and (tmp_path / "taken.mcap").read_bytes() == b"x"


def test_record_view_checks_its_flags_before_it_opens_a_viewer(monkeypatch: pytest.MonkeyPatch) -> None:
    opened: list[object] = []
    monkeypatch.setattr(record_live, "live_view", lambda *a, **k: opened.append(a))
    cfg = RunConfig.build({"A": 0.9})
    with pytest.raises(ValueError, match="--slots must be >= 1"):
        record_live.run(cfg, output="never.mcap", slots=0)
    assert opened == []
