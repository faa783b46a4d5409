"""analyze's "Theorem 1 not applicable" sentence for error-threshold says whether the error has an interval.

error-threshold waits at most --max-wait slots after a delivery, so its J is infinite exactly past
docs/theory.md §Finiteness's boundary, (1 - p) ρ(A)² >= 1 for geometric(p) delays (derived here
from the logged A and p); there the error's average has no interval, and the sentence must not say
that "the error's interval is the measurement". Short of it the error keeps its interval (the
batch-means interval of the logged squared error, recomputed with numpy) and the sentence says so.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from intervals import batch_interval

from aoi_trace.commands.cli import main
from aoi_trace.recorders.mcaplog.reader import open_log
from aoi_trace.simulator import concat_blocks

MEASURED = "the error's interval is the measurement"
CASES = [("1.2", 0.2), ("1.2", 0.5), ("0.9", 0.2), ("[[1.2, 0.3], [0.0, 0.5]]", 0.2)]


@pytest.mark.parametrize(("a", "p"), CASES)
def test_the_sentence_says_the_error_has_an_interval_exactly_where_it_has_one(
    tmp_path: Path, a: str, p: float, capsys: pytest.CaptureFixture[str]
) -> None:
    log = tmp_path / "trig.mcap"
    assert main(["record", "--A", a, "--channel", f"geometric:p={p}", "--policy", "error-threshold:delta=3",
                 "--max-wait", "6", "--slots", "3000", "--seed", "2", "-o", str(log)]) == 0  # fmt: skip
    with open_log(log) as one:
        config, block = one.config or {}, concat_blocks(list(one.blocks()))
    rho = float(np.max(np.abs(np.linalg.eigvals(np.atleast_2d(np.asarray(config["A"], dtype=float))))))
    past = (1.0 - p) * rho**2 >= 1.0
    assert past == (p == 0.2 and rho == pytest.approx(1.2))  # by hand: 1.152, 0.72, 0.648
    capsys.readouterr()
    assert main(["analyze", str(log), "--json"]) == 0
    captured = capsys.readouterr()
    row = json.loads(captured.out)
    sentence = row["theorem1_not_applicable"]
    assert sentence is not None and "Theorem 1 (error = E[f(Δ)]) does not hold" in sentence
    assert (MEASURED in sentence) == (not past)
    assert ("has no interval" in sentence) == past
    sq = row["time_avg_sq_error"]
    e = block.x - block.x_hat
    series = np.einsum("ij,ij->i", e, e)
    assert sq["mean"] == pytest.approx(float(series.mean()), rel=1e-9)
    if past:
        assert sq["ci95_low"] is None and sq["ci95_high"] is None
    else:
        _, low, high = batch_interval(series, row["batches"], row["batch_slots"], cut=True)
        assert [sq["ci95_low"], sq["ci95_high"]] == pytest.approx([low, high])
    # the warnings on stderr: the one sentence, once (the cost's theory gives the same reason)
    warned = [w for w in captured.err.splitlines() if "Theorem 1 (error = E[f(Δ)]) does not hold" in w]
    assert len(warned) == 1 and (MEASURED in warned[0]) == (not past)
