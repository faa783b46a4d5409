"""compare of two network logs under schedules without an exact theory, one loop past the finiteness boundary.

A loop whose own geometric(p) delays have ``(1 - p) ρ(A)² >= 1`` (derived here from the logged A
and p) has an infinite J under every schedule (its age at a delivery is at least the delay:
docs/theory.md §Finiteness), so under max-error and its replay under max-error-state, which have
no theory to say it, its squared error and E[f(Δ)] on both sides, their differences and the
totals holding it get no interval, and nothing is ranked on them. The other loops' paired
differences keep the interval recomputed with numpy from the logs read back through the network
reader (batch means by reshaping the per-slot difference, Student's t from scipy.stats).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from intervals import batch_interval

from aoi_trace.commands.cli import main
from aoi_trace.recorders.mcaplog.network_reader import open_network_log
from aoi_trace.simulator import concat_blocks

CELL = """
[[loop]]
name = "heavy"
A = 1.2
channel = "geometric:p=0.2"
[[loop]]
name = "mild"
A = 1.05
channel = "geometric:p=0.5"
"""  # a stable loop would not be served under max-error: its error is bounded


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    folder = tmp_path_factory.mktemp("netcmp")
    toml, first, second = folder / "cell.toml", folder / "me.mcap", folder / "mes.mcap"
    toml.write_text(CELL)
    assert main(["record", "--loops", str(toml), "--schedule", "max-error", "--slots", "4000", "--seed", "2",
                 "--quiet", "-o", str(first)]) == 0  # fmt: skip
    assert main(["replay", str(first), "--schedule", "max-error-state", "-o", str(second)]) == 0
    return first, second


def read_back(path: Path) -> tuple[list[dict[str, Any]], list[np.ndarray]]:
    """Each loop's configuration and per-slot ||x - x̂||², through the network reader."""
    with open_network_log(path) as log:
        entries = (log.config or {})["loops"]
        blocks = [concat_blocks(list(log.loop_blocks(i))) for i in range(1, log.loops + 1)]
    return entries, [np.einsum("ij,ij->i", b.x - b.x_hat, b.x - b.x_hat) for b in blocks]


def past_boundary(entry: dict[str, Any]) -> bool:
    rho = float(np.max(np.abs(np.linalg.eigvals(np.atleast_2d(entry["A"])))))
    return (1.0 - float(str(entry["channel"]).removeprefix("geometric:p="))) * rho**2 >= 1.0


def test_the_loop_past_the_boundary_and_the_totals_have_no_interval_on_either_side(
    logs: tuple[Path, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    first, second = logs
    (entries, sq_a), (_, sq_b) = read_back(first), read_back(second)
    past = [past_boundary(e) for e in entries]
    assert past == [True, False]  # 1.152 and 0.55
    capsys.readouterr()
    assert main(["compare", str(first), str(second), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    for loop, infinite, a, b in zip(rep["loops"], past, sq_a, sq_b, strict=True):
        d = loop["sq_error_difference"]
        for side, sq in ((loop["first"], a), (loop["second"], b)):
            est = side["time_avg_sq_error"]
            assert est["mean"] == pytest.approx(float(sq.mean()), rel=1e-9)
            assert (est["ci95_low"] is None) == (est["ci95_high"] is None) == infinite
            assert (side["sq_error_no_interval"] is not None) == infinite
            assert (side["ef_delta_no_interval"] is not None) == (infinite or side is loop["second"])  # ρ >= 1: may
        if infinite:
            assert d["ci95_low"] is None and d["ci95_high"] is None and loop["better"] is None and loop["unranked"]
            assert loop["ef_delta_difference"]["ci95_low"] is None
        else:
            want = list(batch_interval(b[: len(a)] - a, d["batches"], d["batch_length"]))
            assert [d["mean"], d["ci95_low"], d["ci95_high"]] == pytest.approx(want, rel=1e-9, abs=1e-12)
    total = rep["total"]
    assert "loop 1 (heavy) is infinite" in total["sq_error_no_interval"]
    for side in ("first", "second"):
        assert total[side]["time_avg_sq_error"]["ci95_low"] is None
        assert total[side]["ef_delta_empirical"]["ci95_low"] is None
    assert total["sq_error_difference"]["ci95_low"] is None and total["better"] is None and total["unranked"]
