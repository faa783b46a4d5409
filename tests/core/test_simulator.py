"""The fast simulator against the per-slot oracle, and its statistics against the theory."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from oracle import ArrayDraws, oracle

from aoi_trace.config import RunConfig
from aoi_trace.model import noise_factor
from aoi_trace.simulator import concat_blocks, simulate
from aoi_trace.theory import ef_delta


def concat(blocks):
    out = {}
    for name in ("slot", "x", "u", "x_hat", "aoi", "w"):
        out[name] = np.concatenate([getattr(b, name) for b in blocks])
    out["samples"] = [
        t
        for b in blocks
        for t in zip(
            b.samples.packet.tolist(),
            b.samples.slot.tolist(),
            b.samples.wait.tolist(),
            b.samples.prev_transmission.tolist(),
            strict=True,
        )
    ]
    out["departures"] = [
        t
        for b in blocks
        for t in zip(
            b.departures.packet.tolist(),
            b.departures.generated_slot.tolist(),
            b.departures.slot.tolist(),
            b.departures.transmission.tolist(),
            strict=True,
        )
    ]
    return out


SYSTEMS = {
    "d1-lqr": dict(A=0.95, B=0.5),
    "d1-unstable-lqr": dict(A=1.05),
    "d1-nocontrol": dict(A=0.9, K=0),
    "d2-lqr": dict(A="[[1.0, 0.2], [-0.1, 0.9]]", B="[[0], [1]]", sigma="[[1, 0.2], [0.2, 0.5]]"),
    "d2-nocontrol": dict(A="[[0.8, 0.5], [-0.5, 0.8]]", K=0, sigma="[[1, 0], [0, 0]]"),
    "d3-q2-lqr": dict(A="[[1.0, 0.1, 0.0], [0.0, 0.9, 0.2], [0.3, 0.0, 1.02]]", B="[[0, 0], [1, 0], [0, 1]]"),
}


@pytest.mark.parametrize("policy", ["zero-wait", "meas", "optimal"])
@pytest.mark.parametrize("name", sorted(SYSTEMS))
def test_fast_simulator_matches_the_per_slot_oracle(name, policy):
    cfg = RunConfig.build({**SYSTEMS[name], "channel": "geometric:p=0.3", "policy": policy, "max_wait": 20})
    slots = 2500
    rng = np.random.default_rng(11)
    W = rng.standard_normal((slots, cfg.system.d)) @ noise_factor(cfg.system.Sigma).T
    Y = cfg.channel.sample(rng, slots)
    fast = concat(list(simulate(cfg, slots=slots, block_slots=317, draws=ArrayDraws(W=W, Y=Y))))
    ref = oracle(cfg.system.A, cfg.system.B, cfg.system.K, lambda y: int(cfg.policy(np.array([y]))[0]), W, Y, slots)
    np.testing.assert_array_equal(fast["slot"], np.arange(slots))
    np.testing.assert_array_equal(fast["aoi"], ref.aoi)
    scale = max(1.0, float(np.abs(ref.x).max()))
    for key in ("x", "u", "x_hat"):
        np.testing.assert_allclose(fast[key], getattr(ref, key), rtol=1e-9, atol=1e-9 * scale, err_msg=key)
    np.testing.assert_array_equal(fast["w"], W)
    assert fast["samples"] == ref.samples
    assert fast["departures"] == ref.departures
    assert len(ref.departures) > 100


def test_block_size_does_not_change_the_trace():
    cfg = RunConfig.build({"A": 0.9, "channel": "geometric:p=0.2", "policy": "meas"})
    a = concat(list(simulate(cfg, slots=20_000, seed=5, block_slots=20_000)))
    b = concat(list(simulate(cfg, slots=20_000, seed=5, block_slots=1_013)))
    np.testing.assert_array_equal(a["aoi"], b["aoi"])
    np.testing.assert_allclose(a["x"], b["x"], rtol=1e-10, atol=1e-10)
    assert a["departures"] == b["departures"]


def test_aoi_sawtooth_follows_the_slot_conventions():
    cfg = RunConfig.build({"A": 1, "channel": "pmf:1=0.5,4=0.5", "policy": "constant:g=2"})
    out = concat(list(simulate(cfg, slots=5000, seed=1)))
    aoi = out["aoi"]
    assert aoi[0] == 0
    for _, s, d, y in out["departures"]:
        assert aoi[d] == y  # at a departure Δ = Y_k
        assert d - s == y
    waits = [g for _, _, g, _ in out["samples"]]
    assert waits[0] == 2 and set(waits) == {2}
    # between departures Δ grows by one per slot
    dep = {d for _, _, d, _ in out["departures"]}
    steps = np.diff(aoi)
    for n in range(1, 5000):
        if n not in dep:
            assert steps[n - 1] == 1


@pytest.mark.parametrize("policy", ["zero-wait", "meas", "optimal"])
def test_long_run_time_average_of_f_matches_theory(policy):
    # A = 0.9, Σ = 1: E[f(Δ)] by theory against the time average over 1e6 slots, with a
    # batch-means interval (50 batches) widened to 4 standard errors
    cfg = RunConfig.build({"A": 0.9, "channel": "geometric:p=0.2", "policy": policy})
    theory = ef_delta(cfg.terms, cfg.policy.waits)
    f = np.array([1 - 0.81**j for j in range(2000)]) / (1 - 0.81)
    err, fa = [], []
    for b in simulate(cfg, slots=1_000_000, seed=3):
        err.append(np.sum((b.x - b.x_hat) ** 2, axis=1))
        fa.append(f[b.aoi])
    for series in (np.concatenate(err), np.concatenate(fa)):
        batches = series.reshape(50, -1).mean(axis=1)
        half = 4 * batches.std(ddof=1) / np.sqrt(50)
        assert abs(batches.mean() - theory) < half, (batches.mean(), theory, half)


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
