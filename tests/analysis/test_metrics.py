"""Streaming metrics: batch means, the per-log accumulators and their coverage of the theory."""

from __future__ import annotations

import dataclasses
import itertools
import math
import statistics

import numpy as np
import pytest

from aoi_trace.analysis.metrics import MIN_BATCHES, Z_975, BatchMeans, LogMetrics, t_quantile_975
from aoi_trace.config import RunConfig
from aoi_trace.model import f_table
from aoi_trace.simulator import concat_blocks, simulate
from aoi_trace.theory import e_delta, ef_delta


def test_batch_means_mean_is_exact_and_batch_count_follows_the_rule():
    rng = np.random.default_rng(0)
    for n in (100, 1000, 12_345, 100_000):
        values = rng.normal(size=(n, 2))
        bm = BatchMeans(2)
        bm.add(values)
        est = bm.estimates()
        assert est[0].mean == pytest.approx(values[:, 0].mean(), rel=1e-12)
        assert MIN_BATCHES <= est[0].batches < 2 * MIN_BATCHES
        assert est[0].batches * est[0].batch_slots <= n < (est[0].batches + 1) * est[0].batch_slots * 2


def test_batch_means_do_not_depend_on_how_the_series_is_split():
    values = np.random.default_rng(1).normal(size=(50_000, 1))
    whole = BatchMeans(1)
    whole.add(values)
    pieces = BatchMeans(1)
    for chunk in np.array_split(values, [7, 100, 101, 4_000, 33_333]):
        pieces.add(chunk)
    a, b = whole.estimates()[0], pieces.estimates()[0]
    assert (a.batches, a.batch_slots) == (b.batches, b.batch_slots)
    assert a.mean == pytest.approx(b.mean, rel=1e-12)
    assert a.ci95_low == pytest.approx(b.ci95_low, rel=1e-9)


def test_batch_means_interval_covers_at_about_95_percent_for_correlated_data():
    # an AR(1) series with correlation 0.9: naive iid intervals would cover far less
    from scipy.signal import lfilter

    rng = np.random.default_rng(2)
    hits = 0
    for _ in range(200):
        x = lfilter([1.0], [1.0, -0.9], rng.normal(size=20_000))
        bm = BatchMeans(1)
        bm.add(x[:, None])
        hits += bm.estimates()[0].covers(0.0)
    assert 0.88 <= hits / 200 <= 0.99


def test_log_metrics_match_direct_computation_on_a_simulated_run():
    cfg = RunConfig.build({"A": "[[0.9, 0.2], [0, 0.8]]", "channel": "geometric:p=0.2", "policy": "optimal"})
    blocks = list(simulate(cfg, slots=50_000, seed=4, block_slots=7_000))
    m = LogMetrics(A=cfg.system.A, Sigma=cfg.system.Sigma)
    for b in blocks:
        m.add(b)
    rep = m.report()
    whole = concat_blocks(blocks)
    e = whole.x - whole.x_hat
    f = f_table(cfg.system.A, cfg.system.Sigma, int(whole.aoi.max()))
    assert rep["slots"] == 50_000 and rep["packets"] == len(whole.departures)
    assert rep["time_avg_sq_error"]["mean"] == pytest.approx(np.mean(np.sum(e**2, axis=1)), rel=1e-12)
    assert rep["ef_delta_empirical"]["mean"] == pytest.approx(np.mean(f[whole.aoi]), rel=1e-12)
    assert rep["e_delta_empirical"]["mean"] == pytest.approx(whole.aoi.mean(), rel=1e-12)
    last_departure = int(whole.departures.slot[-1])
    assert rep["ef_delta_renewal"] == pytest.approx(np.mean(f[whole.aoi[:last_departure]]), rel=1e-10)
    assert rep["aoi_consistent"] is True and rep["aoi_mismatches"] == 0


def test_aoi_check_catches_a_tampered_slot():
    cfg = RunConfig.build({"A": 1, "channel": "geometric:p=0.3"})
    block = concat_blocks(list(simulate(cfg, slots=5_000, seed=1)))
    aoi = block.aoi.copy()
    aoi[1234] += 1
    tampered = dataclasses.replace(block, aoi=aoi)
    m = LogMetrics(A=cfg.system.A, Sigma=cfg.system.Sigma)
    m.add(tampered)
    rep = m.report()
    assert rep["aoi_consistent"] is False and rep["aoi_mismatches"] == 1


def test_aoi_check_finds_every_tampered_slot_across_blocks_as_the_definition_does():
    # the definition, slot by slot: Δ[n] = n - S of the newest departure at or before n
    cfg = RunConfig.build({"A": 1, "channel": "geometric:p=0.3"})
    whole = concat_blocks(list(simulate(cfg, slots=6_000, seed=2)))
    dep = whole.departures
    # tamper at a departure slot, the slot before one, the first slot of a block and the last slot
    tampered_slots = sorted({int(dep.slot[3]), int(dep.slot[10]) - 1, 2_000, 2_001, 5_999})
    aoi = whole.aoi.copy()
    aoi[tampered_slots] += 7
    tampered = dataclasses.replace(whole, aoi=aoi)
    # blocks that cut through a departure's slot and start right at a departure
    later = int(dep.slot[np.searchsorted(dep.slot, 3_000)])
    cuts = [0, 2_000, later, later + 1, 6_000]
    m = LogMetrics(A=cfg.system.A, Sigma=cfg.system.Sigma)
    for lo, hi in itertools.pairwise(cuts):
        m.add(tampered.window(lo, hi))
    newest = np.searchsorted(dep.slot, whole.slot, side="right") - 1
    generated = np.where(newest >= 0, dep.generated_slot[np.maximum(newest, 0)], 0)
    expected_bad = np.flatnonzero(whole.slot - generated != aoi)
    assert expected_bad.tolist() == tampered_slots
    assert m.aoi_mismatches == len(tampered_slots) and m.first_mismatch == tampered_slots[0]


@pytest.mark.parametrize("policy", ["zero-wait", "meas", "optimal"])
def test_intervals_cover_the_theory_at_the_stated_rate_over_seeds(policy):
    cfg = RunConfig.build({"A": 0.9, "channel": "geometric:p=0.2", "policy": policy})
    ef_theory = ef_delta(cfg.terms, cfg.policy.waits)
    ed_theory = e_delta(cfg.channel.pmf(), cfg.policy.waits)
    covered = {"sq": 0, "f": 0, "aoi": 0, "paired": 0, "theorem1": 0}
    seeds = range(40)
    for seed in seeds:
        m = LogMetrics(A=cfg.system.A, Sigma=cfg.system.Sigma)
        for b in simulate(cfg, slots=100_000, seed=seed):
            m.add(b)
        sq, fa, aoi, diff = m.estimates()
        covered["sq"] += sq.covers(ef_theory)
        covered["f"] += fa.covers(ef_theory)
        covered["aoi"] += aoi.covers(ed_theory)
        covered["paired"] += diff.covers(0.0)  # the paired interval of ||e||² - f(Δ): a 95 % test
        # analyze's check (the two 95 % intervals overlap): about 2 % false alarms over 300 seeds
        covered["theorem1"] += m.report()["theorem1_consistent"] is True
    for key, hits in covered.items():
        assert hits >= 0.85 * len(seeds), (key, hits)


def test_theorem1_check_catches_an_estimate_logged_one_slot_late():
    cfg = RunConfig.build({"A": 0.9, "channel": "geometric:p=0.3", "policy": "zero-wait"})
    block = concat_blocks(list(simulate(cfg, slots=100_000, seed=3)))
    late = np.concatenate((block.x_hat[:1], block.x_hat[:-1]))  # x̂[n-1] logged at slot n
    reports = {}
    for name, x_hat in (("true", block.x_hat), ("late", late)):
        m = LogMetrics(A=cfg.system.A, Sigma=cfg.system.Sigma)
        m.add(dataclasses.replace(block, x_hat=x_hat))
        reports[name] = m.report()
    assert reports["true"]["theorem1_consistent"] is True
    assert reports["late"]["theorem1_consistent"] is False
    assert reports["late"]["aoi_consistent"] is True  # the AoI and the events are untouched
    # the error average moved, E[f(Δ)] (from the AoI alone) did not
    assert reports["late"]["ef_delta_empirical"] == reports["true"]["ef_delta_empirical"]
    assert reports["late"]["time_avg_sq_error"]["ci95_low"] > reports["true"]["ef_delta_empirical"]["ci95_high"]


# Student's t, 97.5 % quantiles, from a printed table (4 decimals).
T_975_TABLE = {1: 12.7062, 2: 4.3027, 7: 2.3646, 9: 2.2622, 10: 2.2281, 15: 2.1314, 30: 2.0423, 31: 2.0395, 63: 1.9983}


@pytest.mark.parametrize(("dof", "value"), sorted(T_975_TABLE.items()))
def test_t_quantile_is_the_tabulated_97_5_percent_point(dof: int, value: float) -> None:
    assert t_quantile_975(dof) == pytest.approx(value, abs=6e-5)


def test_t_quantile_is_scipys_to_rounding() -> None:
    """The series and Newton's method (Cornish–Fisher past 1,000 dof) against scipy's incomplete-beta inverse."""
    from scipy.special import ndtri, stdtrit

    small = list(range(1, 130))  # every batch count of an interval, and Welch's dof of two
    assert max(abs(t_quantile_975(k) / float(stdtrit(k, 0.975)) - 1) for k in small) < 2e-14
    larger = [*range(130, 1_200, 7), 5_000, 10**5, 10**9]  # both sides of the switch to Cornish–Fisher
    assert max(abs(t_quantile_975(k) / float(stdtrit(k, 0.975)) - 1) for k in larger) < 2e-13
    assert Z_975 == pytest.approx(statistics.NormalDist().inv_cdf(0.975), rel=1e-15)
    assert Z_975 == float(ndtri(0.975))
    with pytest.raises(ValueError, match="at least one degree of freedom"):
        t_quantile_975(0)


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
