"""analysis/network.py: each loop's analyze row of a network log, and the weighted total.

Checked against the exact per-loop theory (aoi_trace.network.theory, derived independently of the
log), against the single-loop analyze of the same draws, and for the shape of ``--json``.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

from aoi_trace.analysis.network import analyze_network_log, logged_network
from aoi_trace.analysis.report import AnalyzeResult, analyze_log
from aoi_trace.network.model import Network, read_network
from aoi_trace.network.simulator import simulate_network
from aoi_trace.network.theory import network_theory
from aoi_trace.recorders.mcaplog import schema as sc
from aoi_trace.recorders.mcaplog.network_writer import NetworkRecorder, network_log_config
from aoi_trace.recorders.mcaplog.writer import McapRecorder

CELL = {
    "loop": [
        {"A": 0.9, "channel": "geometric:p=0.6"},
        {"A": 1.02, "B": 1.0, "Q": 1.0, "R": 1.0, "channel": "pmf:1=0.5,2=0.5", "weight": 2.0},
        {
            "A": [[0.8, 0.2], [0.0, 0.7]],
            "B": [[0.0], [1.0]],
            "K": [[0.0, 0.5]],
            "channel": "uniform:low=1,high=2",
            "weight": 0.5,
        },
    ],
}


def record(path: Path, network: Network, *, slots: int, seed: int) -> None:
    config = network_log_config(network, seed=seed, slots=slots, slot_ns=sc.DEFAULT_SLOT_NS)
    dims = [(lp.system.d, lp.system.q) for lp in network.loops]
    with NetworkRecorder(path, config=config, dims=dims, with_noise=False) as w:
        for b in simulate_network(network, slots=slots, seed=seed, record_noise=False):
            w.write(b)


def covers(interval: dict[str, float | None] | object, value: float) -> bool:
    j = interval.to_json() if hasattr(interval, "to_json") else interval
    assert isinstance(j, dict)
    low, high = j["ci95_low"], j["ci95_high"]
    return low is not None and high is not None and low <= value <= high


@pytest.fixture(scope="module")
def round_robin(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Network]:
    path = tmp_path_factory.mktemp("netan") / "rr.mcap"
    network = read_network({**CELL, "schedule": "round-robin"})
    record(path, network, slots=200_000, seed=15)
    return path, network


def test_each_loops_intervals_cover_its_exact_theory_under_round_robin(round_robin: tuple[Path, Network]) -> None:
    path, network = round_robin
    result = analyze_network_log(path)
    theory = network_theory(network)
    assert result.slots == 200_000 and len(result.loops) == 3
    for lr, lt in zip(result.loops, theory.loops, strict=True):
        row = lr.result
        assert row.aoi_consistent and row.theorem1_consistent
        assert row.ef_delta_theory == pytest.approx(lt.ef_delta, rel=1e-12)
        assert row.e_delta_theory == pytest.approx(lt.e_delta, rel=1e-12)
        assert covers(row.ef_delta_empirical, lt.ef_delta), (lr.loop, row.ef_delta_empirical, lt.ef_delta)
        assert covers(row.time_avg_sq_error, lt.ef_delta), (lr.loop, row.time_avg_sq_error, lt.ef_delta)
        assert covers(row.e_delta_empirical, lt.e_delta), (lr.loop, row.e_delta_empirical, lt.e_delta)
        assert row.ef_delta_renewal is not None and row.ef_delta_renewal == pytest.approx(lt.ef_delta, rel=0.05)
    # loops 1 and 2 have Q and R (loop 1 the defaults): their cost has a theory; loop 3 gives K
    cost = result.loops[1].result
    assert cost.lq_cost is not None and cost.lq_cost_theory is not None
    assert cost.lq_cost_theory == pytest.approx(theory.loops[1].lq_cost, rel=1e-12)
    assert covers(cost.lq_cost_from_aoi, cost.lq_cost_theory)
    assert result.loops[0].result.lq_cost_theory == pytest.approx(theory.loops[0].lq_cost, rel=1e-12)
    assert result.loops[2].result.lq_cost is None and result.loops[2].result.lq_cost_theory is None
    # the total: Σ w J_i, covered by the interval of Σ w f_i(Δ_i)
    assert theory.ef_delta is not None
    assert result.total.ef_delta_theory == pytest.approx(theory.ef_delta, rel=1e-12)
    assert result.total.ef_delta_theory == pytest.approx(sum(lt.weight * lt.ef_delta for lt in theory.loops))
    assert covers(result.total.ef_delta_empirical, theory.ef_delta)
    assert covers(result.total.time_avg_sq_error, theory.ef_delta)
    assert result.total.lq_cost is None  # not every loop has Q and R


def test_the_total_mean_is_the_weighted_sum_of_the_loops_means(round_robin: tuple[Path, Network]) -> None:
    result = analyze_network_log(round_robin[0])
    weights = [lr.weight for lr in result.loops]
    assert weights == [1.0, 2.0, 0.5]
    for key in ("time_avg_sq_error", "ef_delta_empirical"):
        means = [getattr(lr.result, key).mean for lr in result.loops]
        assert getattr(result.total, key).mean == pytest.approx(sum(w * m for w, m in zip(weights, means, strict=True)))


def test_json_has_the_single_loop_keys_per_loop_and_a_total(round_robin: tuple[Path, Network]) -> None:
    out = json.loads(json.dumps(analyze_network_log(round_robin[0]).to_json(), allow_nan=False))
    single = {f.name for f in dataclasses.fields(AnalyzeResult)}
    assert [lp["loop"] for lp in out["loops"]] == [1, 2, 3]
    for lp in out["loops"]:
        assert single <= set(lp)
    assert out["schedule"] == "round-robin" and out["seed"] == 15
    assert set(out["total"]) == {
        "time_avg_sq_error",
        "ef_delta_empirical",
        "ef_delta_theory",
        "lq_cost",
        "lq_cost_theory",
        "ef_delta_no_interval",
        "sq_error_no_interval",
        "lq_cost_no_interval",
    }
    assert out["total"]["ef_delta_no_interval"] is None  # round-robin reads no state
    assert out["total"]["sq_error_no_interval"] is None and out["total"]["lq_cost_no_interval"] is None


def test_a_one_loop_networks_analysis_equals_the_single_loop_analyze_of_the_same_draws(tmp_path: Path) -> None:
    network = read_network({"loop": [{"A": [[1.01, 0.1], [0.0, 0.9]], "B": [[0.0], [1.0]], "Q": [[1.0, 0.0],
                            [0.0, 2.0]], "R": 0.5, "channel": "pmf:1=0.3,2=0.5,4=0.2"}]})  # fmt: skip
    slots, seed = 30_000, 5
    net_path, one_path = tmp_path / "net.mcap", tmp_path / "one.mcap"
    record(net_path, network, slots=slots, seed=seed)
    sysm = network.loops[0].system
    config = {
        "A": sysm.A, "B": sysm.B, "Sigma": sysm.Sigma, "K": sysm.K, "Q": sysm.Q, "R": sysm.R,
        "channel": network.loops[0].channel.spec, "policy": "zero-wait", "seed": seed, "slots": slots,
        "slot_ns": sc.DEFAULT_SLOT_NS,
    }  # fmt: skip
    with McapRecorder(one_path, config=config, d=2, q=1, with_noise=False) as w:
        for nb in simulate_network(network, slots=slots, seed=seed, record_noise=False):
            w.write(nb.loops[0])
    mine = analyze_network_log(net_path).loops[0].result
    single = analyze_log(one_path)
    for key in (
        "slots", "packets", "time_avg_sq_error", "ef_delta_empirical", "e_delta_empirical", "ef_delta_renewal",
        "aoi_consistent", "aoi_mismatches", "theorem1_consistent", "sq_error_minus_ef_delta", "batches",
        "batch_slots", "lq_cost", "lq_cost_from_aoi", "lq_cost_consistent", "corollary_consistent", "seed", "channel",
    ):  # fmt: skip
        # the same sums, over blocks cut at other slots: equal up to the rounding of their order
        a, b = mine.to_json()[key], single.to_json()[key]
        assert a == (pytest.approx(b, rel=1e-12) if isinstance(b, dict | float) else b), key
    for key in ("ef_delta_theory", "e_delta_theory", "lq_cost_theory"):
        a, b = getattr(mine, key), getattr(single, key)
        assert a is not None and b is not None and math.isclose(a, b, rel_tol=1e-12), (key, a, b)


def test_max_error_has_no_theory_but_theorem_1_is_checked_per_loop(tmp_path: Path) -> None:
    path = tmp_path / "me.mcap"
    network = read_network({**CELL, "schedule": "max-error"})
    record(path, network, slots=40_000, seed=2)
    result = analyze_network_log(path)
    for lr in result.loops:
        row = lr.result
        assert row.ef_delta_theory is None and row.e_delta_theory is None
        assert any("max-error has no closed form" in w for w in row.warnings)
        assert row.theorem1_consistent is not None and row.aoi_consistent
    assert result.total.ef_delta_theory is None and result.total.ef_delta_empirical.mean is not None


def test_a_loop_left_out_of_a_cyclic_schedule_keeps_its_open_loop_error(tmp_path: Path) -> None:
    path = tmp_path / "absent.mcap"
    network = read_network({**CELL, "schedule": "cyclic:1,2"})
    record(path, network, slots=20_000, seed=4)
    row = analyze_network_log(path).loops[2].result
    A = np.array([[0.8, 0.2], [0.0, 0.7]])
    P = np.zeros((2, 2))
    for _ in range(2000):  # the open-loop covariance P = APAᵀ + Σ, by iteration
        P = A @ P @ A.T + np.eye(2)
    assert row.ef_delta_theory == pytest.approx(float(np.trace(P)), rel=1e-9)
    assert row.e_delta_theory is None and row.packets == 0
    assert any("never served" in w for w in row.warnings)


def test_logged_network_rebuilds_the_recorded_network(tmp_path: Path) -> None:
    network = read_network({**CELL, "schedule": "random:1=0.5,2=0.3,3=0.2"})
    config = json.loads(json.dumps(network_log_config(network, seed=0, slots=1, slot_ns=1)))
    rebuilt, why = logged_network(config)
    assert why is None and rebuilt is not None
    assert rebuilt.schedule == network.schedule
    for a, b in zip(rebuilt.loops, network.loops, strict=True):
        assert np.allclose(a.system.K, b.system.K) and a.channel == b.channel and a.weight == b.weight
    assert logged_network({"loops": []})[1] is not None
