"""``aoi-trace compare A.mcap B.mcap`` of two network logs: per loop and the weighted total, paired.

Oracles: a per-slot recomputation from the two logs read back (numpy on each loop's errors and
ages, f by explicit matrix powers, batch means and Student's t from scipy), the per-loop renewal
estimate recomputed from the departures, and the exact network theory (round-robin against
cyclic:1,2,3,2) that the paired intervals must cover on a long run.
"""

from __future__ import annotations

import json
import tomllib
from contextlib import redirect_stdout
from io import StringIO
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import f_by_powers
from intervals import half_width
from logs import CELL, one_sentence

from aoi_trace.commands.cli import main
from aoi_trace.network.model import read_network
from aoi_trace.network.theory import network_theory
from aoi_trace.recorders.mcaplog.network_reader import open_network_log

SLOTS = "20000"
OTHER = "cyclic:1,2,3,2"


@pytest.fixture(scope="module")
def pair(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    tmp = tmp_path_factory.mktemp("comparenet")
    (tmp / "cell.toml").write_text(CELL)
    rr, cyc = tmp / "rr.mcap", tmp / "cyc.mcap"
    assert main(["record", "--loops", str(tmp / "cell.toml"), "--slots", SLOTS, "--seed", "5", "-o", str(rr),
                 "--quiet"]) == 0  # fmt: skip
    assert main(["replay", str(rr), "--schedule", OTHER, "-o", str(cyc), "--quiet"]) == 0
    return rr, cyc


@pytest.fixture(scope="module")
def report(pair: tuple[Path, Path]) -> dict[str, Any]:
    buf = StringIO()
    with redirect_stdout(buf):
        assert main(["compare", str(pair[0]), str(pair[1]), "--json"]) == 0
    return json.loads(buf.getvalue())  # type: ignore[no-any-return]


def _per_slot(path: Path) -> tuple[list[np.ndarray], list[np.ndarray], list[tuple[np.ndarray, np.ndarray]]]:
    """Each loop's ||x - x̂||² and f(Δ) per slot, and its departures (slot, transmission)."""
    loops = tomllib.loads(CELL)["loop"]
    sq: list[list[np.ndarray]] = [[] for _ in loops]
    ages: list[list[np.ndarray]] = [[] for _ in loops]
    dep: list[list[tuple[np.ndarray, np.ndarray]]] = [[] for _ in loops]
    with open_network_log(path) as log:
        for nb in log.blocks():
            for i, b in enumerate(nb.loops):
                sq[i].append(((b.x - b.x_hat) ** 2).sum(axis=1))
                ages[i].append(b.aoi)
                dep[i].append((b.departures.slot, b.departures.transmission))
    f_values = []
    for i, lp in enumerate(loops):
        A = np.atleast_2d(np.asarray(lp["A"], dtype=float))
        Sigma = np.atleast_2d(np.asarray(lp.get("sigma", 1.0), dtype=float))
        age = np.concatenate(ages[i])
        table = np.array([f_by_powers(A, Sigma, j) for j in range(int(age.max()) + 1)])
        f_values.append(table[age])
    departures = [(np.concatenate([s for s, _ in d]), np.concatenate([y for _, y in d])) for d in dep]
    return [np.concatenate(s) for s in sq], f_values, departures


def _batch_half(diff: np.ndarray, batches: int, length: int) -> float:
    return half_width(diff[: batches * length].reshape(batches, length).mean(axis=1))


def _check_series(diff: np.ndarray, got: dict[str, Any]) -> None:
    assert got["paired"] is True
    assert got["mean"] == pytest.approx(float(diff.mean()), rel=1e-10, abs=1e-12)
    half = _batch_half(diff, got["batches"], got["batch_length"])
    assert got["ci95_high"] - got["mean"] == pytest.approx(half, rel=1e-8)
    assert got["mean"] - got["ci95_low"] == pytest.approx(half, rel=1e-8)


def _longest_cycle(dep: tuple[np.ndarray, np.ndarray]) -> int:
    """The largest Y_{k-1} + L_k: the argument of F the renewal estimate needs."""
    slot, y = dep
    return int((np.diff(slot, prepend=0) + np.concatenate(([0], y[:-1]))).max())


def _renewal(dep: tuple[np.ndarray, np.ndarray], F: np.ndarray, cycles: int) -> float:
    slot, y = dep[0][:cycles], dep[1][:cycles]
    prev_d = np.concatenate(([0], slot[:-1]))
    prev_y = np.concatenate(([0], y[:-1]))
    length = slot - prev_d
    zeta = F[prev_y + length] - F[prev_y]
    return float(zeta.sum() / length.sum())


def test_paired_differences_are_the_per_slot_recomputation(pair: tuple[Path, Path], report: dict[str, Any]) -> None:
    sq_a, f_a, dep_a = _per_slot(pair[0])
    sq_b, f_b, dep_b = _per_slot(pair[1])
    assert report["paired"] is True and [lp["loop"] for lp in report["loops"]] == [1, 2, 3]
    loops = tomllib.loads(CELL)["loop"]
    for i, lp in enumerate(report["loops"]):
        assert lp["noise_shared"] and lp["channel_shared"]
        _check_series(sq_b[i] - sq_a[i], lp["sq_error_difference"])
        A = np.atleast_2d(np.asarray(loops[i]["A"], dtype=float))
        Sigma = np.atleast_2d(np.asarray(loops[i].get("sigma", 1.0), dtype=float))
        cycles = min(dep_a[i][0].size, dep_b[i][0].size)
        assert lp["paired_cycles"] == cycles
        top = max(_longest_cycle(dep_a[i]), _longest_cycle(dep_b[i])) + 1
        F = np.concatenate(([0.0], np.cumsum([f_by_powers(A, Sigma, j) for j in range(top)])))
        want = _renewal(dep_b[i], F, cycles) - _renewal(dep_a[i], F, cycles)
        assert lp["ef_delta_difference"]["mean"] == pytest.approx(want, rel=1e-9)
    total = report["total"]
    _check_series(sum(sq_b) - sum(sq_a), total["sq_error_difference"])
    _check_series(sum(f_b) - sum(f_a), total["ef_delta_difference"])
    assert total["first"]["ef_delta_empirical"]["mean"] == pytest.approx(float(np.mean(sum(f_a))), rel=1e-10)


def test_the_paired_intervals_cover_the_exact_difference_of_the_schedules(report: dict[str, Any]) -> None:
    network = read_network(tomllib.loads(CELL))
    rr, cyc = network_theory(network.with_schedule("round-robin")), network_theory(network.with_schedule(OTHER))
    for lp, ta, tb in zip(report["loops"], rr.loops, cyc.loops, strict=True):
        d = lp["ef_delta_difference"]
        assert d["ci95_low"] <= tb.ef_delta - ta.ef_delta <= d["ci95_high"], lp["loop"]
        assert lp["ef_delta_theory_difference"] == pytest.approx(tb.ef_delta - ta.ef_delta, rel=1e-12)
    assert rr.ef_delta is not None and cyc.ef_delta is not None
    total = report["total"]
    exact = cyc.ef_delta - rr.ef_delta
    assert total["ef_delta_difference"]["ci95_low"] <= exact <= total["ef_delta_difference"]["ci95_high"]
    assert total["ef_delta_theory_difference"] == pytest.approx(exact, rel=1e-12)
    assert total["better"] == "second"  # serving the arm twice a period wins, as the theory says (exact < 0)


def test_the_text_names_each_loop_and_the_total(pair: tuple[Path, Path], capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["compare", str(pair[0]), str(pair[1])]) == 0
    out = capsys.readouterr().out
    for words in ("loop 1 (conveyor, weight 1)", "loop 3 (camera, weight 1)", "total (weighted)", OTHER):
        assert words in out


def test_logs_of_different_seeds_are_compared_unpaired(
    pair: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    other = tmp_path / "seed9.mcap"
    args = ["record", "--loops", str(pair[0].parent / "cell.toml"), "--slots", "2000", "--seed", "9"]
    assert main([*args, "-o", str(other), "--quiet"]) == 0
    capsys.readouterr()
    assert main(["compare", str(pair[0]), str(other), "--json"]) == 0
    captured = capsys.readouterr()
    rep = json.loads(captured.out)
    assert rep["paired"] is False and rep["total"]["ef_delta_difference"]["paired"] is False
    assert "the totals are compared unpaired" in captured.err


def test_a_network_log_against_a_single_loop_log_is_refused(
    pair: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    single = tmp_path / "one.mcap"
    assert main(["record", "--A", "0.9", "--slots", "500", "-o", str(single), "--quiet"]) == 0
    capsys.readouterr()
    for a, b in ((pair[0], single), (single, pair[0])):
        assert main(["compare", str(a), str(b)]) == 2
        err = capsys.readouterr().err
        one_sentence(err)
        assert f"{pair[0]} is a network log and {single} a single-loop log" in err


@pytest.mark.parametrize(
    ("toml", "words"),
    [
        (CELL.rsplit("[[loop]]", 1)[0], "has 3 loops and"),
        (CELL.replace("uniform:low=1,high=3", "uniform:low=1,high=4"), "loop 2 of"),
        (CELL.replace('name = "camera"', 'name = "camera"\nweight = 2'), "weight 1 and 2"),
    ],
)
def test_networks_of_different_loops_are_refused(
    pair: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str], toml: str, words: str
) -> None:
    (tmp_path / "other.toml").write_text(toml)
    other = tmp_path / "other.mcap"
    args = ["record", "--loops", str(tmp_path / "other.toml"), "--slots", "500", "-o", str(other), "--quiet"]
    assert main(args) == 0
    capsys.readouterr()
    assert main(["compare", str(pair[0]), str(other)]) == 2
    err = capsys.readouterr().err
    one_sentence(err)
    assert words in err


def test_a_state_aware_schedule_is_ranked_on_the_squared_error(
    pair: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    short = tmp_path / "short.mcap"
    args = ["record", "--loops", str(pair[0].parent / "cell.toml"), "--slots", "3000", "--seed", "2"]
    assert main([*args, "-o", str(short), "--quiet"]) == 0
    state = tmp_path / "state.mcap"
    assert main(["replay", str(short), "--schedule", "max-error-state", "-o", str(state), "--quiet"]) == 0
    capsys.readouterr()
    assert main(["compare", str(short), str(state), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["total"]["ranked_on"] == "sq_error"
    assert rep["total"]["better"] == rep["total"]["better_by_sq_error"]
    for lp in rep["loops"]:
        assert lp["ranked_on"] == "sq_error" and lp["better"] == lp["better_by_sq_error"]
