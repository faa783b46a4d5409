"""The Rerun viewer's processes (recorders/viewer/processes.py): a served viewer binds 127.0.0.1 unless told."""

from __future__ import annotations

from pathlib import Path

import pytest

from aoi_trace.commands.parser import build_parser

ROOT = Path(__file__).resolve().parents[3]


def test_served_viewer_binds_localhost_unless_told() -> None:
    if not (ROOT / "aoi_trace" / "view.py").exists():
        pytest.skip("no viewer in this tree")
    parser = build_parser()
    assert parser.parse_args(["view", "x.mcap", "--serve"]).bind == "127.0.0.1"
    assert parser.parse_args(["view", "x.mcap", "--serve", "--bind", "0.0.0.0"]).bind == "0.0.0.0"
