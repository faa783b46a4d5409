"""``figure waits``: --A belongs to --channel's figure; alone it is refused in one sentence, not ignored."""

from __future__ import annotations

from pathlib import Path

import pytest

from aoi_trace.commands.cli import main


def test_waits_a_without_channel_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "w.png"
    assert main(["figure", "waits", "--A", "0.9", "-o", str(out)]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith("aoi-trace: error: ") and "--channel" in err[0]
    assert not out.exists()


def test_waits_a_with_channel_draws_the_figure(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "w.png"
    assert main(["figure", "waits", "--channel", "geometric:p=0.2", "--A", "0.9", "-o", str(out)]) == 0
    assert out.read_bytes().startswith(b"\x89PNG")
    assert capsys.readouterr().out.strip() == f"wrote {out}"
