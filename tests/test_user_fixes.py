"""Issue 14, what a new user tripped over: each fix with a test that checks it against an independent
derivation (closed forms, tables, a second method), never against what the code printed before."""

from __future__ import annotations

import json
import math
import re
import shlex
import signal
import struct
import subprocess
import sys
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from geometric_closed_forms import meas_beta, meas_e_delta, zero_wait_e_delta

from aoi_trace.analysis.compare import compare_logs
from aoi_trace.analysis.figures import error_vs_p_point
from aoi_trace.analysis.metrics import BatchMeans, LogMetrics, t_quantile_975
from aoi_trace.analysis.paper import PAPER_TABLE1
from aoi_trace.analysis.report import analyze_log
from aoi_trace.commands import demo
from aoi_trace.commands.cli import main
from aoi_trace.commands.parser import build_parser
from aoi_trace.commands.record import record
from aoi_trace.config import RunConfig
from aoi_trace.errors import LogError
from aoi_trace.model import System
from aoi_trace.recorders.mcaplog.reader import open_log
from aoi_trace.recorders.mcaplog.writer import Compression
from aoi_trace.simulator import concat_blocks, simulate
from aoi_trace.theory import ef_delta

ROOT = Path(__file__).resolve().parent.parent
CHUNK_OPCODE = 0x06
FOOTER_OPCODE = 0x02


# --------------------------------------------------------------------------- 9. tests that pin what they protect
def chunk_offsets(data: bytes) -> list[int]:
    """File offsets of the Chunk records' opcodes, by a plain walk over the records (MCAP spec)."""
    pos, out = 8, []
    while pos + 9 <= len(data):
        opcode, length = data[pos], struct.unpack_from("<Q", data, pos + 1)[0]
        if opcode == CHUNK_OPCODE:
            out.append(pos)
        if opcode == FOOTER_OPCODE:
            break
        pos += 9 + length
    return out


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
@pytest.mark.parametrize("fast", [True, False])
def test_chunk_that_decompresses_to_fewer_bytes_than_declared_names_the_mismatch(
    tmp_path: Path, compression: Compression, fast: bool
) -> None:
    """A chunk whose header declares 64 bytes more than its records hold: the reader must say so (not
    accept the shorter chunk, nor fail on something else first), whatever the compression and path."""
    log = tmp_path / "run.mcap"
    cfg = RunConfig.build({"A": 0.9, "channel": "geometric:p=0.3", "policy": "zero-wait"})
    record(cfg, out=log, slots=20_000, seed=3, compression=compression)
    data = bytearray(log.read_bytes())
    chunk = chunk_offsets(bytes(data))[0]
    # Chunk body: start_time u64, end_time u64, uncompressed_size u64, crc u32, ...
    size_at = chunk + 9 + 16
    (declared,) = struct.unpack_from("<Q", data, size_at)
    struct.pack_into("<Q", data, size_at, declared + 64)
    bad = tmp_path / "short-chunk.mcap"
    bad.write_bytes(bytes(data))
    for validate_crc in (True, False):
        with pytest.raises(LogError) as info, open_log(bad, fast=fast, validate_crc=validate_crc) as reader:
            for _ in reader.blocks():
                pass
        text = str(info.value)
        assert f"decompresses to {declared} bytes" in text and f"header says {declared + 64}" in text, text


def _scalar_riccati(a: float, b: float, q: float, r: float) -> float:
    """The positive root of b²P² + (r(1-a²) - q b²) P - q r = 0 (the scalar DARE, solved by hand)."""
    c1 = r * (1.0 - a * a) - q * b * b
    return (-c1 + math.sqrt(c1 * c1 + 4.0 * b * b * q * r)) / (2.0 * b * b)


@pytest.mark.parametrize(("a", "b", "q", "r"), [(1.2, 0.5, 2.0, 3.0), (0.9, 1.0, 1.0, 1.0), (1.0, 2.0, 0.5, 7.0)])
def test_scalar_lqr_gain_is_the_closed_form(a: float, b: float, q: float, r: float) -> None:
    """K = a b P / (r + b² P) with P the positive root of the scalar Riccati equation."""
    system = System.build(A=a, B=b, Q=q, R=r)
    P = _scalar_riccati(a, b, q, r)
    assert system.P is not None and system.P[0, 0] == pytest.approx(P, rel=1e-10)
    assert system.K[0, 0] == pytest.approx(a * b * P / (r + b * b * P), rel=1e-10)
    assert abs(a - b * system.K[0, 0]) < 1.0  # the closed loop is stable


def test_matrix_lqr_gain_solves_the_riccati_equation_and_matches_value_iteration() -> None:
    """d = 2, q = 1 with R ≠ I: P satisfies the DARE to rounding, and K equals the limit of the finite-horizon
    Riccati recursion (a second method: value iteration from P = Q)."""
    A = np.array([[1.1, 0.3], [0.0, 0.95]])
    B = np.array([[0.0], [1.0]])
    Q = np.array([[2.0, 0.5], [0.5, 1.0]])
    R = np.array([[4.0]])
    system = System.build(A=A, B=B, Q=Q, R=R)
    P, K = system.P, system.K
    assert P is not None
    residual = Q + A.T @ P @ A - A.T @ P @ B @ np.linalg.inv(R + B.T @ P @ B) @ B.T @ P @ A - P
    assert np.max(np.abs(residual)) < 1e-9 * np.max(np.abs(P))
    Pk = Q.copy()
    for _ in range(2000):
        Pk = Q + A.T @ Pk @ A - A.T @ Pk @ B @ np.linalg.solve(R + B.T @ Pk @ B, B.T @ Pk @ A)
    Kk = np.linalg.solve(R + B.T @ Pk @ B, B.T @ Pk @ A)
    np.testing.assert_allclose(K, Kk, rtol=1e-9)
    assert max(abs(np.linalg.eigvals(A - B @ K))) < 1.0


# Student's t, 97.5 % quantiles, from a printed table (4 decimals).
T_975_TABLE = {1: 12.7062, 2: 4.3027, 7: 2.3646, 9: 2.2622, 10: 2.2281, 15: 2.1314, 30: 2.0423, 31: 2.0395, 63: 1.9983}


@pytest.mark.parametrize(("dof", "value"), sorted(T_975_TABLE.items()))
def test_t_quantile_is_the_tabulated_97_5_percent_point(dof: int, value: float) -> None:
    assert t_quantile_975(dof) == pytest.approx(value, abs=6e-5)


def test_batch_means_half_width_uses_t_0975_of_k_minus_1() -> None:
    """32 values, 32 batches of one slot: half-width = t₀.₉₇₅(31) · sd / √32 with the tabulated 2.0395
    (0.95 in place of 0.975 would give 1.6955)."""
    values = np.random.default_rng(5).normal(size=32)
    bm = BatchMeans(1)
    bm.add(values[:, None])
    (est,) = bm.estimates()
    assert est.batches == 32
    half = 2.0395 * values.std(ddof=1) / math.sqrt(32)
    assert est.mean == pytest.approx(values.mean(), rel=1e-12)
    assert (est.ci95_high - est.ci95_low) / 2 == pytest.approx(half, rel=1e-4)


# --------------------------------------------------------------------------- 4. MEAS's rounding and the paper's Table 1
def test_meas_floors_and_threshold_ceils_the_same_beta() -> None:
    """`meas` floors β - y (the paper's rounding); `threshold:beta=β` takes the ceiling of the same β."""
    p = 0.1
    beta = meas_beta(p)
    meas = RunConfig.build({"A": 1.0, "channel": f"geometric:p={p}", "policy": "meas"})
    ceil = RunConfig.build({"A": 1.0, "channel": f"geometric:p={p}", "policy": f"threshold:beta={beta!r}"})
    ys = np.arange(0, 12)
    np.testing.assert_array_equal(meas.policy(ys), np.floor(np.maximum(beta - ys, 0)))
    np.testing.assert_array_equal(ceil.policy(ys), np.ceil(np.maximum(beta - ys, 0)))
    assert ef_delta(meas.terms, meas.policy.waits) == pytest.approx(meas_e_delta(p, "floor"), abs=1e-9)
    assert ef_delta(ceil.terms, ceil.policy.waits) == pytest.approx(meas_e_delta(p, "ceil"), abs=1e-9)


def test_paper_meas_column_is_floored_meas_up_to_simulation_noise() -> None:
    """What the paper's MEAS column is (docs/theory.md §MEAS, Table 1): floored MEAS, estimated by simulation.

    - p >= 0.2 reproduce the floored waits exactly (to the printed digits), and neither the ceiling nor
      continuous waits do (p = 0.4: 3.931 against the paper's 4; p = 0.2: the ceiling gives 8.728);
    - p = 0.01 and 0.05 are below the infimum over every policy, continuous waits included, which is
      β + E[Y] - 1/2 at the root of o: no exact evaluation of the model gives them;
    - p <= 0.1 lie less than 0.1 % below floored MEAS, within a simulation's noise.
    """
    for p, (paper_zw, paper_meas) in PAPER_TABLE1.items():
        assert zero_wait_e_delta(p) == pytest.approx(paper_zw, abs=1e-12)
        floor, ceil, cont = (meas_e_delta(p, r) for r in ("floor", "ceil", "continuous"))
        assert cont == pytest.approx(meas_beta(p) + 1 / p - 0.5, rel=1e-12)  # o(β) = 0 gives this
        if p >= 0.2:
            assert round(floor, 2) == pytest.approx(paper_meas, abs=1e-9)
        else:
            assert 0 < floor - paper_meas < 1e-3 * floor
    assert round(meas_e_delta(0.4, "continuous"), 2) != 4 and round(meas_e_delta(0.4, "ceil"), 2) != 4
    assert round(meas_e_delta(0.2, "ceil"), 2) != 8.70
    for p in (0.01, 0.05):
        assert PAPER_TABLE1[p][1] < meas_e_delta(p, "continuous")


# --------------------------------------------------------------------------- 2. a run whose error diverges
def _finite_by_closed_form(a: float, p: float) -> bool:
    """Geometric(p) delays, scalar A = a: J < ∞ iff E[a^(2Y)] < ∞ iff (1-p) a² < 1 (docs/theory.md §Finiteness)."""
    return (1.0 - p) * a * a < 1.0


@pytest.mark.parametrize(("a", "p"), [(1.2, 0.2), (1.2, 0.8), (1.05, 0.05), (1.05, 0.1), (0.9, 0.2)])
def test_record_warns_before_the_run_exactly_when_the_theory_is_infinite(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], a: float, p: float
) -> None:
    out = tmp_path / "run.mcap"
    flags = ["--A", str(a), "--channel", f"geometric:p={p}", "--slots", "3000", "-o", str(out), "--quiet"]
    assert main(["record", *flags]) == 0
    err = capsys.readouterr().err
    if _finite_by_closed_form(a, p):
        assert err == ""
    else:
        assert err.count("\n") == 1 and err.startswith("aoi-trace: warning: J = E[f(Δ)] is infinite"), err
        assert "does not converge" in err and "docs/theory.md §Finiteness" in err


# --------------------------------------------------------------------------- 3. figures
def test_error_vs_p_pairs_the_policies_on_common_random_numbers() -> None:
    """The relative panels of `figure error-vs-p`: the three policies run on the same draws, so a policy
    whose table equals zero-wait's in stationarity has a ratio of exactly 1, and MEAS's paired interval is
    far narrower than the unpaired one (A = 0.5, p = 0.2: the optimum is zero-wait there)."""
    pt = error_vs_p_point(0.5, 0.2, slots=60_000, seed=4)
    assert pt.theory["optimal"] == pytest.approx(pt.theory["zero-wait"], rel=1e-12)
    assert pt.ratio["optimal"] == 1.0 and pt.ratio_half["optimal"] == 0.0
    assert pt.ratio["zero-wait"] == 1.0
    unpaired = math.hypot(pt.half["meas"], pt.half["zero-wait"]) / pt.mean["zero-wait"]
    assert 0 < pt.ratio_half["meas"] < unpaired / 3
    # the interval is the batch means' t interval of ||e_meas||² - R ||e_zw||², scaled by the zero-wait mean
    assert abs(pt.ratio["meas"] - pt.theory["meas"] / pt.theory["zero-wait"]) < 3 * pt.ratio_half["meas"]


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


# --------------------------------------------------------------------------- 1. a closed pipe
CLI = str(Path(sys.executable).parent / "aoi-trace")


@pytest.mark.parametrize(
    "argv",
    [
        ["policy", "--policy", "optimal", "--channel", "geometric:p=0.01", "--count", "3000"],
        ["theory"],
        ["theory", "--json"],
        ["table", "--slots", "1000", "--json"],
    ],
    ids=["policy", "theory", "theory-json", "table"],
)
def test_a_closed_stdout_ends_quietly_with_the_sigpipe_status(argv: list[str]) -> None:
    """The reader of a real pipe is gone before the command writes (as `| head -1` is, once it has its
    line): no traceback, nothing on stderr, exit status 128 + SIGPIPE."""
    proc = subprocess.Popen([CLI, *argv], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    assert proc.stdout is not None and proc.stderr is not None
    proc.stdout.close()
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=120) == 128 + signal.SIGPIPE
    assert err == ""


def test_head_of_a_long_table_through_the_shell() -> None:
    """`aoi-trace policy ... --count 3000 | head -1`, as the user typed it."""
    script = f"{shlex.quote(CLI)} policy --policy optimal --channel geometric:p=0.01 --count 3000 | head -1"
    proc = subprocess.run(["bash", "-o", "pipefail", "-c", script], capture_output=True, text=True, timeout=120)
    assert proc.stdout == "policy optimal on geometric:p=0.01, max wait 200\n"
    assert proc.stderr == "" and proc.returncode in (0, 128 + signal.SIGPIPE)


def test_policy_help_names_both_roundings(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        main(["policy", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "ceil(B-y), 0), the ceiling" in text and "floor(max(β-y, 0)), the floor" in text
    assert "threshold:beta=β is MEAS with the ceiling" in text


# --------------------------------------------------------------------------- 5. compare ranks only comparable logs
SAMPLES = Path(__file__).resolve().parent.parent / "sample_logs"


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


# --------------------------------------------------------------------------- 6-7. make demo, installing
def test_demo_says_what_it_replaces_and_how_long_a_table_cell_is(tmp_path: Path) -> None:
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


def test_pyproject_license_is_an_spdx_string_and_setuptools_can_read_it() -> None:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert project["project"]["license"] == "MIT"
    # PEP 639 license expressions need setuptools >= 77
    (requirement,) = [r for r in project["build-system"]["requires"] if r.startswith("setuptools")]
    assert int(requirement.split(">=")[1].split(".")[0]) >= 77


def test_make_demo_installs_the_runtime_only() -> None:
    """`make demo` builds .venv with the runtime dependencies (its own stamp); `make test` adds the extras."""
    make = (ROOT / "Makefile").read_text()
    demo_rule = re.search(r"^demo: (.*)$", make, re.M)
    test_rule = re.search(r"^test: (.*)$", make, re.M)
    assert demo_rule and test_rule
    runtime, full = demo_rule.group(1).split()[0], test_rule.group(1).split()[0]
    assert runtime != full
    recipe = make.split(f"{runtime}:", 1)[1].split("\n\n", 1)[0]
    assert "pip install" in recipe and "-e ." in recipe and "[test]" not in recipe
    assert "[test]" in make.split(f"{full}:", 1)[1].split("\n\n", 1)[0]


# --------------------------------------------------------------------------- 8. small ones
@pytest.mark.parametrize("value", ["0", "-3"])
def test_policy_count_below_one_is_exit_2(capsys: pytest.CaptureFixture[str], value: str) -> None:
    with pytest.raises(SystemExit) as info:
        main(["policy", "--count", value])
    assert info.value.code == 2
    out, err = capsys.readouterr()
    assert out == "" and err == f"aoi-trace: error: argument --count: must be >= 1, got '{value}'\n"


@pytest.mark.parametrize(("text", "value"), [("1e6", 1_000_000), ("1_000_000", 1_000_000), ("2E3", 2000), ("7", 7)])
def test_counts_take_underscores_and_powers_of_ten(text: str, value: int) -> None:
    assert build_parser().parse_args(["record", "-o", "x.mcap", "--slots", text]).slots == value
    assert build_parser().parse_args(["policy", "--count", text]).count == value


@pytest.mark.parametrize("text", ["1.5e3", "2.5", "1e-3", "1__0", "_1", "ten", "1e999"])
def test_counts_refuse_what_is_not_a_whole_number_in_one_sentence(
    capsys: pytest.CaptureFixture[str], text: str
) -> None:
    with pytest.raises(SystemExit) as info:
        main(["record", "-o", "x.mcap", "--slots", text])
    assert info.value.code == 2
    err = capsys.readouterr().err
    want = f"must be a whole number such as 1000000, 1_000_000 or 1e6, got {text!r}"
    assert err == f"aoi-trace: error: argument --slots: {want}\n"


@pytest.mark.parametrize(
    "argv",
    [["record"], ["theory", "--bogus"], ["nonsense"], ["figure"], ["record", "-o", "x.mcap", "--compression", "xz"]],
)
def test_argparse_errors_are_one_sentence_without_the_usage_block(
    capsys: pytest.CaptureFixture[str], argv: list[str]
) -> None:
    with pytest.raises(SystemExit) as info:
        main(argv)
    err = capsys.readouterr().err
    assert info.value.code == 2 and err.startswith("aoi-trace: error: ") and err.count("\n") == 1, err
    assert "usage:" not in err


def test_a_truncated_log_warns_once_with_thousands_separators(tmp_path: Path) -> None:
    log = tmp_path / "run.mcap"
    record(RunConfig.build({"A": 0.9, "channel": "geometric:p=0.3"}), out=log, slots=200_000, seed=2)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(log.read_bytes()[: log.stat().st_size // 2])
    with open_log(cut) as reader:
        recovered = reader.slots
    assert recovered > 1000
    proc = subprocess.run([CLI, "analyze", str(cut)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0
    both = proc.stdout + proc.stderr
    assert both.count("the log is truncated") == 1 and "the log is truncated" in proc.stderr
    assert f"recovered {recovered:,} slots from" in proc.stderr


@pytest.mark.parametrize(
    "values",
    [
        {"A": 0.9, "channel": "geometric:p=0.1", "policy": "zero-wait"},
        {"A": 1.0, "channel": "geometric:p=0.1", "policy": "meas"},
        {"A": "[[1.0, 0.1], [0, 0.95]]", "B": "[[0], [1]]", "channel": "poisson:mean=4", "policy": "optimal"},
    ],
    ids=["zero-wait", "meas", "d2"],
)
def test_estimate_and_control_are_exactly_zero_until_a_sample_after_slot_0_arrives(values: dict[str, Any]) -> None:
    """X̂[n] = A^Δ X[n-Δ] + Σ A^(i-1) B U[n-i] is 0 while the newest sample is X[0] = 0 (docs/theory.md §Slot
    conventions): bit for bit, not 1e-16 (slot 2 of a zero-wait run was); from the first informative arrival on
    the estimate is that sample's."""
    cfg = RunConfig.build(values)
    block = concat_blocks(list(simulate(cfg, slots=3000, seed=7, block_slots=64)))  # the cut falls inside blocks
    dep = block.departures
    informed = int(dep.slot[np.flatnonzero(dep.generated_slot > 0)[0]])
    assert informed > 2
    assert np.all(block.x_hat[:informed] == 0.0) and np.all(block.u[:informed] == 0.0)
    assert np.any(block.x_hat[informed] != 0.0)
    # the state is untouched: x is the plant driven by the noise alone until then, and X̂ = X - e after
    np.testing.assert_allclose(block.x[1], block.w[0], rtol=0, atol=0)
