"""error-threshold (event-triggered sampling): its spec, and a sample exactly when the error first exceeds δ.

The oracle reads the recorded log only: ``||x - x̂||²`` slot by slot from the plant state and the
estimate, and the departures; after each delivery (slot 0 at the start) the next sample must be at
the first slot where that error exceeds δ, or M slots after the delivery, whichever comes first.
The extremes are checked against the age-based policies they become on the same draws: M = 0 is
zero-wait, and a δ no error reaches is constant:g=M.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from logs import read_all
from oracle import ArrayDraws

from aoi_trace.block import Block
from aoi_trace.commands.record import record
from aoi_trace.config import RunConfig
from aoi_trace.errors import ConfigError
from aoi_trace.model import noise_factor
from aoi_trace.simulator import Simulator, concat_blocks, simulate


def build(policy: str, *, A: object = 1.0, max_wait: int = 10, channel: str = "geometric:p=0.3") -> RunConfig:
    return RunConfig.build({"A": A, "channel": channel, "policy": policy, "max_wait": max_wait})


@pytest.mark.parametrize("delta", ["0", "-1", "nan", "inf", "-inf"])
def test_a_delta_not_above_zero_is_refused_in_a_sentence(delta: str) -> None:
    with pytest.raises(ConfigError, match=r"^error-threshold: delta must be a number > 0 .*, got ") as info:
        build(f"error-threshold:delta={delta}")
    assert "\n" not in str(info.value)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("error-threshold", "expected delta="),
        ("error-threshold:beta=1", "expected delta="),
        ("error-threshold:delta=x", "delta must be a number, got 'x'"),
        ("error-threshold:delta=1,delta=2", "delta is given twice"),
    ],
)
def test_a_malformed_spec_is_refused(text: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        build(text)


def test_the_policy_is_state_aware_with_its_level_and_max_wait() -> None:
    policy = build("Error-Threshold:delta=2.5", max_wait=7).policy
    assert policy.spec == "error-threshold:delta=2.5" and policy.state_aware
    assert policy.delta == 2.5 and policy.max_wait == 7
    again = build(policy.spec, max_wait=7).policy  # the spec reads back
    assert (again.spec, again.delta, again.max_wait) == (policy.spec, policy.delta, policy.max_wait)
    assert not build("optimal").policy.state_aware and not build("zero-wait").policy.state_aware


def oracle_check(path: Path, delta: float, max_wait: int) -> int:
    """Check every sample of the log against the error read back from it; return the number of samples."""
    b = read_all(path)
    e = b.x - b.x_hat
    sq = np.einsum("ij,ij->i", e, e)
    slots = sq.size
    departed = {0: 0, **{int(k): int(s) for k, s in zip(b.departures.packet, b.departures.slot, strict=True)}}
    samples = dict(zip(b.samples.packet.tolist(), b.samples.slot.tolist(), strict=True))
    assert sorted(samples) == list(range(1, len(samples) + 1))
    k = 1
    while k - 1 in departed:  # the channel is free from the delivery of packet k - 1
        free = departed[k - 1]
        over = np.flatnonzero(sq[free : min(free + max_wait, slots - 1) + 1] > delta)
        expected = free + int(over[0]) if over.size else free + max_wait
        if expected >= slots:
            assert k not in samples, (k, free)  # nothing triggers before the log ends
            break
        assert samples.get(k) == expected, (k, free, samples.get(k), expected)
        k += 1
    assert k - 1 == len(samples)
    waits = b.samples.wait
    assert np.all((waits >= 0) & (waits <= max_wait))
    return len(samples)


@pytest.mark.parametrize(
    ("A", "delta", "max_wait", "channel"),
    [
        (1.0, 3.0, 10, "geometric:p=0.3"),  # the scalar path
        (0.8, 1.5, 4, "pmf:1=0.5,4=0.5"),
        ([[1.05, 0.3], [0.0, 0.6]], 2.0, 6, "geometric:p=0.4"),  # d = 2: the matrix path
    ],
)
def test_samples_are_where_the_logged_error_first_exceeds_delta_or_the_max_wait_ends(
    tmp_path: Path, A: object, delta: float, max_wait: int, channel: str
) -> None:
    cfg = build(f"error-threshold:delta={delta}", A=A, max_wait=max_wait, channel=channel)
    path = tmp_path / "et.mcap"
    # small blocks: a wait, a packet in flight, a trigger cross the blocks' edges many times
    record(cfg, out=path, slots=6_000, seed=3, blocks=simulate(cfg, slots=6_000, seed=3, block_slots=97))
    count = oracle_check(path, delta, max_wait)
    assert count > 300
    b = read_all(path)
    triggered = np.count_nonzero(b.samples.wait < max_wait)
    assert 0 < triggered < count  # both reasons to send happen


def test_the_error_that_triggers_a_sample_is_the_logged_one(tmp_path: Path) -> None:
    cfg = build("error-threshold:delta=2", A=[[1.0, 0.5], [0.0, 0.9]], max_wait=8)
    seen: list[tuple[int, float]] = []
    sim = Simulator(cfg, slots=3_000, draws=_seeded(cfg, 5), block_slots=256)
    assert sim._trigger is not None
    sim._trigger.observe = lambda slot, sq: seen.append((slot, sq))
    b = concat_blocks(list(sim))
    e = b.x - b.x_hat
    logged = np.einsum("ij,ij->i", e, e)
    assert [s for s, _ in seen] == b.samples.slot.tolist()
    for slot, sq in seen:
        assert math.isclose(sq, logged[slot], rel_tol=1e-9, abs_tol=1e-12), (slot, sq, logged[slot])


def _seeded(cfg: RunConfig, seed: int) -> ArrayDraws:
    rng = np.random.default_rng(seed)
    W = rng.standard_normal((200_000, cfg.system.d)) @ noise_factor(cfg.system.Sigma).T
    return ArrayDraws(W=W, Y=cfg.channel.sample(rng, 50_000).astype(np.int64))


def _run(cfg: RunConfig, seed: int) -> Block:
    return concat_blocks(list(simulate(cfg, slots=4_000, draws=_seeded(cfg, seed), block_slots=333)))


@pytest.mark.parametrize("d", [1, 2])
def test_the_extremes_are_zero_wait_and_the_constant_max_wait(d: int) -> None:
    A = 0.95 if d == 1 else [[0.95, 0.2], [0.0, 0.5]]
    # M = 0: a sample at every delivery, as zero-wait
    a, b = _run(build("error-threshold:delta=1", A=A, max_wait=0), 1), _run(build("zero-wait", A=A), 1)
    assert np.array_equal(a.samples.slot, b.samples.slot) and np.array_equal(a.x, b.x)
    # a level no error reaches: every wait is M, as constant:g=M
    a, b = _run(build("error-threshold:delta=1e300", A=A, max_wait=5), 2), _run(build("constant:g=5", A=A), 2)
    assert np.array_equal(a.samples.slot, b.samples.slot) and np.array_equal(a.x, b.x)
    assert np.array_equal(a.x_hat, b.x_hat)
