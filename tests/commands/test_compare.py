"""`aoi-trace compare`: it ranks only logs of the same system and channel."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from aoi_trace.analysis.compare import compare_logs
from aoi_trace.commands.cli import main
from aoi_trace.commands.record import record
from aoi_trace.config import RunConfig

# --------------------------------------------------------------------------- 5. compare ranks only comparable logs
SAMPLES = Path(__file__).resolve().parents[2] / "sample_logs"


def test_compare_does_not_rank_logs_of_different_systems(capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["compare", str(SAMPLES / "d1_optimal.mcap"), str(SAMPLES / "d2_optimal.mcap"), "--json"])
    out, err = capsys.readouterr()
    rep = json.loads(out)
    assert code == 0 and rep["better"] is None and rep["better_by_sq_error"] is None
    assert "different systems (d = 1 and d = 2)" in rep["unranked"]
    assert rep["first"]["noise"] == rep["second"]["noise"] == "recorded"
    assert "is unknown" not in err and "their states have 1 and 2 dimensions" in err
    main(["compare", str(SAMPLES / "d1_optimal.mcap"), str(SAMPLES / "d2_optimal.mcap")])
    text = capsys.readouterr().out
    assert "not ranked: they are of different systems" in text and "better at 95 %" not in text


def test_compare_does_not_rank_runs_over_different_channels(tmp_path: Path) -> None:
    logs = []
    for p, policy in ((0.2, "zero-wait"), (0.5, "optimal")):
        logs.append(tmp_path / f"{policy}.mcap")
        record(RunConfig.build({"A": 0.9, "channel": f"geometric:p={p}", "policy": policy}), out=logs[-1],
               slots=20_000, seed=1)  # fmt: skip
    rep = compare_logs(*logs)
    assert rep.better is None and rep.unranked is not None and "different channels" in rep.unranked
    # the same system and channel is ranked (the optimum, on the same seed, against zero-wait)
    same = tmp_path / "same.mcap"
    record(RunConfig.build({"A": 0.9, "channel": "geometric:p=0.2", "policy": "optimal"}), out=same, slots=20_000,
           seed=1)  # fmt: skip
    assert compare_logs(logs[0], same).unranked is None
