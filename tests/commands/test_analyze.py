"""`aoi-trace analyze`: consistency on real logs, both reader paths, and bad input."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import cli
from geometric_closed_forms import zero_wait_e_delta
from logs import (
    json_config,
    write_other,
)
from mcap.writer import CompressionType

from aoi_trace.analysis.metrics import LogMetrics
from aoi_trace.analysis.report import analyze_log
from aoi_trace.commands.cli import main
from aoi_trace.commands.record import log_config, record
from aoi_trace.config import RunConfig
from aoi_trace.recorders.mcaplog.reader import open_log
from aoi_trace.simulator import concat_blocks, simulate

SAMPLES = sorted((Path(__file__).resolve().parents[2] / "sample_logs").glob("*.mcap"))


@pytest.mark.parametrize("path", SAMPLES, ids=lambda p: p.name)
def test_sample_logs_are_consistent(path):
    row = analyze_log(path).to_json()
    assert row["aoi_consistent"] is True
    assert row["theorem1_consistent"] is True
    assert row["ef_delta_theory"] is not None and row["e_delta_theory"] is not None
    assert row["slots"] > 0 and row["packets"] > 0


def test_fresh_long_run_is_consistent_and_covers_the_theory(tmp_path):
    cfg = RunConfig.build({"A": 0.9, "channel": "geometric:p=0.2", "policy": "optimal"})
    out = tmp_path / "long.mcap"
    record(cfg, out=out, slots=400_000, seed=21)
    row = analyze_log(out).to_json()
    assert row["aoi_consistent"] and row["theorem1_consistent"] and row["corollary_consistent"] is None
    for key in ("time_avg_sq_error", "ef_delta_empirical"):
        assert row[key]["ci95_low"] <= row["ef_delta_theory"] <= row[key]["ci95_high"], key
    assert row["e_delta_empirical"]["ci95_low"] <= row["e_delta_theory"] <= row["e_delta_empirical"]["ci95_high"]
    # the renewal estimate covers the same slots up to the last departure: it agrees closely
    assert row["ef_delta_renewal"] == pytest.approx(row["ef_delta_empirical"]["mean"], rel=1e-3)
    assert row["warnings"] == []


def test_orthogonal_A_passes_the_corollary_check(tmp_path):
    out = tmp_path / "rot.mcap"
    cfg = RunConfig.build({"A": "[[0, -1], [1, 0]]", "sigma": "[[1, 0], [0, 2]]", "channel": "geometric:p=0.3"})
    record(cfg, out=out, slots=100_000, seed=2)
    row = analyze_log(out).to_json()
    assert row["corollary_consistent"] is True
    assert row["ef_delta_empirical"]["mean"] == pytest.approx(3.0 * row["e_delta_empirical"]["mean"], rel=1e-12)


@pytest.mark.parametrize(
    "kw",
    [
        {"compression": CompressionType.LZ4, "chunk_size": 4096, "shuffle": 50},
        {"compression": CompressionType.NONE, "chunk_size": 1 << 16, "shuffle": 7},
        {"encoding": "json", "compression": CompressionType.ZSTD, "chunk_size": 8192},
    ],
    ids=["lz4-small-chunks-shuffled", "uncompressed-interleaved", "json"],
)
def test_general_path_gives_the_fast_path_numbers(tmp_path, kw):
    src = SAMPLES[0]
    with open_log(src) as log:
        block = concat_blocks(list(log.blocks()))
        config = {k: json.dumps(v) for k, v in log.config.items()}
    other = write_other(tmp_path / "other.mcap", block, config=config, **kw)
    fast, general = analyze_log(src).to_json(), analyze_log(other).to_json()
    for key in ("time_avg_sq_error", "ef_delta_empirical", "e_delta_empirical"):
        for part in ("mean", "ci95_low", "ci95_high"):
            assert general[key][part] == pytest.approx(fast[key][part], rel=1e-12), (key, part)
    for key in ("slots", "packets", "aoi_consistent", "theorem1_consistent"):
        assert general[key] == fast[key], key
    for key in ("ef_delta_renewal", "ef_delta_theory", "e_delta_theory"):
        assert general[key] == pytest.approx(fast[key], rel=1e-12), key


def test_json_and_csv_for_several_files(capsys):
    code, out, _ = cli(capsys, "analyze", *map(str, SAMPLES[:2]), "--json")
    rows = json.loads(out)
    assert code == 0 and isinstance(rows, list) and len(rows) == 2
    keys = {
        "slots",
        "packets",
        "time_avg_sq_error",
        "ef_delta_empirical",
        "e_delta_empirical",
        "ef_delta_renewal",
        "ef_delta_theory",
        "e_delta_theory",
        "aoi_consistent",
        "theorem1_consistent",
    }
    assert keys <= rows[0].keys()
    assert set(rows[0]["ef_delta_empirical"]) == {"mean", "ci95_low", "ci95_high"}
    code, out, _ = cli(capsys, "analyze", *map(str, SAMPLES), "--csv")
    lines = out.strip().splitlines()
    assert code == 0 and len(lines) == len(SAMPLES) + 1
    assert lines[0].startswith("path,slots,packets,time_avg_sq_error,time_avg_sq_error_ci95_low")
    code, out, _ = cli(capsys, "analyze", str(SAMPLES[0]))
    assert code == 0 and "Theorem 1" in out and "E[f(Δ)] theory" in out


def test_log_without_configuration_still_analyzes_with_null_theory(tmp_path, capsys):
    with open_log(SAMPLES[0]) as log:
        block = concat_blocks(list(log.blocks()))
    other = write_other(tmp_path / "noconfig.mcap", block, config=None)
    code, out, err = cli(capsys, "analyze", str(other), "--json")
    row = json.loads(out)
    assert code == 0
    assert row["ef_delta_theory"] is None and row["e_delta_theory"] is None
    want = analyze_log(SAMPLES[0]).e_delta_empirical.mean
    assert row["e_delta_empirical"]["mean"] == pytest.approx(want)
    assert "no aoi_trace.config" in err


def test_log_without_channel_and_policy_has_null_theory(tmp_path):
    cfg = RunConfig.build({"A": 0.9})
    with open_log(SAMPLES[0]) as log:
        block = concat_blocks(list(log.blocks()))
    values = log_config(cfg, seed=1, slots=len(block), slot_ns=1_000_000)
    config = {k: json.dumps(v) for k, v in values.items() if k not in ("channel", "policy", "seed")}
    row = analyze_log(write_other(tmp_path / "partial.mcap", block, config=config)).to_json()
    assert row["ef_delta_theory"] is None and row["ef_delta_empirical"]["mean"] is not None
    assert any("no channel and policy" in w for w in row["warnings"])


def test_truncated_log_is_analyzed_up_to_its_last_chunk_with_a_warning(tmp_path, capsys):
    cfg = RunConfig.build({"A": 1, "channel": "geometric:p=0.3"})
    full = tmp_path / "full.mcap"
    record(cfg, out=full, slots=200_000, seed=3)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(full.read_bytes()[: full.stat().st_size * 2 // 3])
    code, out, err = cli(capsys, "analyze", str(cut), "--json")
    row = json.loads(out)
    assert code == 0 and 0 < row["slots"] < 200_000
    assert "truncated" in err and f"recovered {row['slots']:,} slots" in err


@pytest.mark.parametrize(
    ("content", "match"),
    [
        (b"", "empty"),
        (b"hello, this is not a log\n" * 10, "not an MCAP"),
        (b"\x00" * 4096, "not an MCAP"),
        (json.dumps({"slots": 3}).encode(), "not an MCAP"),
    ],
    ids=["empty", "text", "zeros", "json"],
)
def test_files_that_are_not_logs_exit_2_with_one_sentence(tmp_path, capsys, content, match):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(content)
    code, out, err = cli(capsys, "analyze", str(bad))
    assert code == 2 and out.strip() == ""
    assert match in err and err.count("\n") == 1 and "Traceback" not in err


def test_missing_topic_and_wrong_schema_exit_2(tmp_path, capsys):
    with open_log(SAMPLES[0]) as log:
        block = concat_blocks(list(log.blocks()))
    config = json_config(1, len(block))
    missing = write_other(tmp_path / "missing.mcap", block, drop_topics=("/estimator/estimate",), config=config)
    code, _, err = cli(capsys, "analyze", str(missing))
    assert code == 2 and "/estimator/estimate" in err
    wrong = tmp_path / "wrong.mcap"
    write_other(wrong, block, config=config, edit=lambda msgs: [m[3].pop("aoi", None) for m in msgs], encoding="json")
    code, _, err = cli(capsys, "analyze", str(wrong))
    assert code == 2 and "aoi" in err


def test_one_bad_file_among_several_still_reports_the_others(tmp_path, capsys):
    bad = tmp_path / "bad.mcap"
    bad.write_text("nope")
    code, out, err = cli(capsys, "analyze", str(SAMPLES[0]), str(bad), "--json")
    assert code == 2 and len(json.loads(out)) == 1 and "bad.mcap" in err


def test_theory_of_an_infinite_configuration_is_null(tmp_path):
    # A = 1.2 on geometric:p=0.1: (1-p) ρ² = 1.3 > 1, J infinite; the run itself is finite
    cfg = RunConfig.build({"A": 1.2, "channel": "geometric:p=0.1"})
    out = tmp_path / "inf.mcap"
    record(cfg, out=out, slots=20_000, seed=1)
    row = analyze_log(out).to_json()
    assert row["ef_delta_theory"] is None and row["e_delta_theory"] is not None
    assert math.isfinite(row["ef_delta_empirical"]["mean"])


def test_analyze_a_log_with_a_chunk_without_departures(tmp_path: Path) -> None:
    """A sparse channel (a departure every 2,000 slots on average) leaves chunks without departures."""
    path = tmp_path / "sparse.mcap"
    flags = ["--A", "0.5", "--channel", "geometric:p=0.0005", "--slots", "20000", "--seed", "0", "--no-noise"]
    assert main(["record", *flags, "-o", str(path), "--quiet"]) == 0
    with open_log(path) as log:
        assert any(len(b.departures) == 0 for b in log.blocks())
    assert main(["analyze", str(path)]) == 0
    from aoi_trace.analysis.report import analyze_log

    row = analyze_log(path).to_json()
    assert row["aoi_consistent"] is True and row["slots"] == 20_000


# --------------------------------------------------------------------------- 2. a run whose error diverges
def _finite_by_closed_form(a: float, p: float) -> bool:
    """Geometric(p) delays, scalar A = a: J < ∞ iff E[a^(2Y)] < ∞ iff (1-p) a² < 1 (docs/theory.md §Finiteness)."""
    return (1.0 - p) * a * a < 1.0


def test_analyze_of_a_diverging_run_gives_no_interval_and_no_theorem_1_verdict(tmp_path: Path) -> None:
    """A = 1.2 on geometric:p=0.2: (1-p)ρ² = 1.152 > 1, J infinite although A - BK is stable."""
    assert not _finite_by_closed_form(1.2, 0.2)
    log = tmp_path / "diverges.mcap"
    with pytest.warns(UserWarning, match="does not converge"):
        record(RunConfig.build({"A": 1.2, "channel": "geometric:p=0.2"}), out=log, slots=50_000, seed=1)
    row = analyze_log(log)
    for est in (row.time_avg_sq_error, row.ef_delta_empirical, row.sq_error_minus_ef_delta):
        assert est.mean is not None and est.ci95_low is None and est.ci95_high is None
    assert row.theorem1_consistent is None and row.ef_delta_theory is None
    assert row.e_delta_empirical.ci95_low is not None  # E[Δ] does converge: (4-p)/(2p) - 1/2
    assert row.e_delta_theory == pytest.approx(zero_wait_e_delta(0.2), abs=1e-9)
    assert any("do not converge" in w and "Theorem 1 is not checked" in w for w in row.warnings)
    text = row.text()
    assert "[" not in text.split("time-average ||x - x̂||²")[1].splitlines()[0]
    assert "Theorem 1 (error = E[f(Δ)]): —" in text


def test_no_interval_of_a_non_negative_quantity_has_a_negative_end(tmp_path: Path) -> None:
    """A = 1.1 on geometric:p=0.2 is finite ((1-p)ρ² = 0.968) but heavy-tailed: a 20,000-slot run's t interval
    reaches below 0 (seed 3); the error, f(Δ) and Δ intervals are cut at 0, the signed difference is not."""
    assert _finite_by_closed_form(1.1, 0.2)
    cfg = RunConfig.build({"A": 1.1, "channel": "geometric:p=0.2"})
    m = LogMetrics(A=cfg.system.A, Sigma=cfg.system.Sigma)
    for block in simulate(cfg, slots=20_000, seed=3, record_noise=False):
        m.add(block)
    raw = m.estimates()
    assert min(raw[0].ci95_low, raw[1].ci95_low) < 0  # what the plain t interval gives here
    log = tmp_path / "heavy.mcap"
    record(cfg, out=log, slots=20_000, seed=3)
    row = analyze_log(log)
    for got, want in zip((row.time_avg_sq_error, row.ef_delta_empirical, row.e_delta_empirical), raw, strict=False):
        assert got.ci95_low == pytest.approx(max(0.0, want.ci95_low), rel=1e-9, abs=0.0)
        assert got.ci95_high == pytest.approx(want.ci95_high, rel=1e-9)
    assert row.sq_error_minus_ef_delta.ci95_low == pytest.approx(raw[3].ci95_low, rel=1e-9)
    for cost in (row.lq_cost, row.lq_cost_from_aoi):
        assert cost is not None and cost.ci95_low is not None and cost.ci95_low >= 0.0


def test_a_truncated_log_warns_once_with_thousands_separators(tmp_path: Path, capsys) -> None:
    log = tmp_path / "run.mcap"
    record(RunConfig.build({"A": 0.9, "channel": "geometric:p=0.3"}), out=log, slots=200_000, seed=2)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(log.read_bytes()[: log.stat().st_size // 2])
    with open_log(cut) as reader:
        recovered = reader.slots
    assert recovered > 1000
    code, out, err = cli(capsys, "analyze", str(cut))
    assert code == 0
    assert (out + err).count("the log is truncated") == 1 and "the log is truncated" in err
    assert f"recovered {recovered:,} slots from" in err


def test_analyze_imports_no_scipy_special_nor_stats(tmp_path: Path) -> None:
    """In a fresh process (what a user runs), with the controller's Riccati solution kept: analyze's t
    quantiles are its own, so neither scipy.special nor scipy.stats (a fifth of a second) is imported."""
    probe = (
        "import contextlib, io, sys; from aoi_trace.commands.cli import main\n"
        "with contextlib.redirect_stdout(io.StringIO()) as out: code = main(['analyze', sys.argv[1]])\n"
        "assert '[' in out.getvalue()  # an interval was printed\n"
        "print(code, sorted(m for m in sys.modules if m.startswith(('scipy.special', 'scipy.stats', 'scipy.linalg'))))"
    )
    env = {**os.environ, "AOI_TRACE_CACHE": str(tmp_path / "cache")}
    runs = [
        subprocess.run([sys.executable, "-c", probe, str(SAMPLES[0])], env=env, capture_output=True, text=True)
        for _ in range(2)
    ]
    assert runs[0].returncode == 0, runs[0].stderr
    assert runs[1].stdout.split(maxsplit=1) == ["0", "[]\n"]  # the second run reads the kept solution
