"""The network simulator (aoi_trace.network.simulator): per-loop figures against the exact theory, the
schedules' rules checked on the decisions, the streams keyed by loop, and one loop = the single-loop simulator.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from conftest import f_by_powers

from aoi_trace.block import Block
from aoi_trace.channels import parse_channel
from aoi_trace.config import RunConfig
from aoi_trace.errors import ConfigError, SimulationError
from aoi_trace.model import FTable, System, noise_factor
from aoi_trace.network.model import Loop, Network
from aoi_trace.network.simulator import DELAY_BATCH, NetworkBlock, simulate_network
from aoi_trace.network.theory import loop_theory, network_theory
from aoi_trace.simulator import Simulator, concat_blocks

A2 = [[0.6, 0.3], [-0.2, 0.8]]
CELL = [
    Loop(system=System.build(A=0.9), channel=parse_channel("pmf:1=0.6,3=0.4"), name="a"),
    Loop(system=System.build(A=1.1), channel=parse_channel("uniform:low=1,high=2"), name="b", weight=2.0),
    Loop(
        system=System.build(A=A2, sigma=[[1.0, 0.2], [0.2, 0.5]]), channel=parse_channel("geometric:p=0.5"), name="c"
    ),  # fmt: skip
]


def _run(net: Network, slots: int, seed: int = 7, **kw: object) -> list[NetworkBlock]:
    return list(simulate_network(net, slots=slots, seed=seed, **kw))  # type: ignore[arg-type]


def _per_slot(blocks: list[NetworkBlock], i: int) -> tuple[np.ndarray, np.ndarray]:
    """Loop i's (from 0) AoI and squared estimation error ||x - x̂||², slot by slot."""
    aoi = np.concatenate([b.loops[i].aoi for b in blocks])
    err = np.concatenate([np.sum((b.loops[i].x - b.loops[i].x_hat) ** 2, axis=1) for b in blocks])
    return aoi, err


def _covers(series: np.ndarray, value: float, batches: int = 40, z: float = 4.0) -> bool:
    """Whether ``value`` lies in the batch-means interval mean ± z·s/√batches of ``series``."""
    means = series[: series.size // batches * batches].reshape(batches, -1).mean(axis=1)
    half = z * float(means.std(ddof=1)) / math.sqrt(batches)
    return abs(float(means.mean()) - value) <= half


@pytest.mark.parametrize("schedule", ["round-robin", "cyclic:2,1,3,1", "random:1=0.3,2=0.4,3=0.3", "max-age"])
def test_each_schedules_exact_figures_lie_in_the_simulations_intervals(schedule: str) -> None:
    net = Network.build(CELL, schedule)
    theory = network_theory(net)
    blocks = _run(net, 240_000)
    for i, (lp, lt) in enumerate(zip(net.loops, theory.loops, strict=True)):
        assert lt.finite
        aoi, err = _per_slot(blocks, i)
        f = FTable(lp.system.A, lp.system.Sigma)(aoi)
        assert _covers(f, lt.ef_delta), (i, f.mean(), lt.ef_delta)
        assert _covers(err, lt.ef_delta), (i, err.mean(), lt.ef_delta)
        assert _covers(aoi.astype(float), lt.e_delta), (i, aoi.mean(), lt.e_delta)


def test_max_error_keeps_theorem_1_loop_by_loop() -> None:
    # no closed form, but the noise is independent of the ages: E||e||² = E[f(Δ)] per loop
    net = Network.build(CELL, "max-error")
    blocks = _run(net, 200_000)
    for i, lp in enumerate(net.loops):
        aoi, err = _per_slot(blocks, i)
        f = FTable(lp.system.A, lp.system.Sigma)(aoi)
        assert _covers(err - f, 0.0)


def _decisions(blocks: list[NetworkBlock]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return tuple(np.concatenate([getattr(b.decisions, f) for b in blocks]) for f in ("slot", "loop", "transmission"))  # type: ignore[return-value]


def test_the_channel_carries_one_packet_at_a_time_and_each_loop_sees_its_own_packets() -> None:
    net = Network.build(CELL, "random:1=0.3,2=0.4,3=0.3")
    blocks = _run(net, 5_000, block_slots=700)
    slot, loop, y = _decisions(blocks)
    assert slot[0] == 0 and np.array_equal(slot[1:], slot[:-1] + y[:-1])  # non-preemptive, no idle slot
    for i in range(3):
        mine = loop == i + 1
        dep = np.concatenate([b.loops[i].departures.slot for b in blocks])
        gen = np.concatenate([b.loops[i].samples.slot for b in blocks])
        np.testing.assert_array_equal(gen, slot[mine])
        done = slot[mine] + y[mine] < 5_000
        np.testing.assert_array_equal(dep, (slot[mine] + y[mine])[done])
        # a loop's wait is the airtime of the others since its previous departure
        wait = np.concatenate([b.loops[i].samples.wait for b in blocks])
        previous = np.concatenate(([0], (slot[mine] + y[mine])[:-1]))
        np.testing.assert_array_equal(wait, slot[mine] - previous)
        aoi = np.concatenate([b.loops[i].aoi for b in blocks])
        np.testing.assert_array_equal(aoi[dep], y[mine][done])  # Δ = Y at a departure


def _fields(block: Block) -> list[np.ndarray]:
    s, d = block.samples, block.departures
    return [block.x, block.x_hat, block.u, block.aoi, block.w, s.packet, s.slot, s.wait, s.prev_transmission,  # type: ignore[list-item]
            d.packet, d.generated_slot, d.slot, d.transmission]  # fmt: skip


def _same_records(a: list[NetworkBlock], b: list[NetworkBlock]) -> None:
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        for lx, ly in zip(x.loops, y.loops, strict=True):
            for fx, fy in zip(_fields(lx), _fields(ly), strict=True):
                np.testing.assert_array_equal(fx, fy)
        for f in ("slot", "loop", "transmission"):
            np.testing.assert_array_equal(getattr(x.decisions, f), getattr(y.decisions, f))


def test_max_age_and_round_robin_give_the_same_per_slot_records() -> None:
    _same_records(_run(Network.build(CELL, "max-age"), 30_000), _run(Network.build(CELL, "round-robin"), 30_000))


def test_the_records_do_not_depend_on_the_block_size() -> None:
    for schedule in ("cyclic:2,1,3,1", "random:1=0.3,2=0.4,3=0.3", "max-error"):
        net = Network.build(CELL, schedule)
        big = _run(net, 9_000, block_slots=9_000)
        small = _run(net, 9_000, block_slots=977)
        merged = [
            NetworkBlock(
                slot=np.concatenate([b.slot for b in small]),
                loops=tuple(concat_blocks([b.loops[i] for b in small]) for i in range(3)),
                decisions=type(small[0].decisions)(
                    **{
                        f: np.concatenate([getattr(b.decisions, f) for b in small])
                        for f in ("slot", "loop", "transmission")
                    }
                ),
            )
        ]
        _same_records(big, merged)


def test_adding_a_loop_changes_no_other_loops_draws() -> None:
    two = _run(Network.build(CELL[:2], "round-robin"), 8_000)
    three = _run(Network.build(CELL, "round-robin"), 8_000)
    for i in range(2):
        w2 = np.concatenate([b.loops[i].w for b in two])  # type: ignore[misc]
        w3 = np.concatenate([b.loops[i].w for b in three])  # type: ignore[misc]
        np.testing.assert_array_equal(w2, w3)
        y2 = np.concatenate([b.loops[i].departures.transmission for b in two])
        y3 = np.concatenate([b.loops[i].departures.transmission for b in three])
        k = min(y2.size, y3.size)
        assert k > 1000 and np.array_equal(y2[:k], y3[:k])  # loop i's k-th packet keeps its k-th delay
    # and the other seed gives other draws
    other = _run(Network.build(CELL[:2], "round-robin"), 8_000, seed=8)
    assert not np.array_equal(other[0].loops[0].w, two[0].loops[0].w)


class _LoopDraws:
    """A single-loop Draws source giving loop 1's streams of a network (SeedSequence([seed, 1]))."""

    def __init__(self, loop: Loop, seed: int) -> None:
        noise_seq, delay_seq = np.random.SeedSequence([seed, 1]).spawn(2)
        self.noise_rng, self.delay_rng = np.random.default_rng(noise_seq), np.random.default_rng(delay_seq)
        self.loop, self.L = loop, noise_factor(loop.system.Sigma)
        self.buffer = np.zeros(0, dtype=np.int64)

    def noise(self, n: int) -> np.ndarray:
        z = self.noise_rng.standard_normal((n, self.L.shape[0]))
        return z * np.diag(self.L) if np.count_nonzero(self.L - np.diag(np.diag(self.L))) == 0 else z @ self.L.T

    def transmissions(self, n: int) -> np.ndarray:
        while self.buffer.size < n:
            self.buffer = np.concatenate((self.buffer, self.loop.channel.sample(self.delay_rng, DELAY_BATCH)))
        out, self.buffer = self.buffer[:n], self.buffer[n:]
        return out


@pytest.mark.parametrize(("A", "channel"), [(0.9, "geometric:p=0.3"), (A2, "pmf:1=0.5,4=0.5")])
def test_a_one_loop_network_is_the_single_loop_simulator_on_the_same_draws(A: object, channel: str) -> None:
    cfg = RunConfig.build({"A": A, "channel": channel, "policy": "zero-wait"})
    loop = Loop(system=cfg.system, channel=cfg.channel, name="one")
    net_blocks = _run(Network.build([loop], "round-robin"), 20_000, seed=5, block_slots=4_096)
    single = list(Simulator(cfg, slots=20_000, draws=_LoopDraws(loop, 5), block_slots=4_096))
    assert len(single) == len(net_blocks)
    for a, b in zip(single, net_blocks, strict=True):
        for fa, fb in zip(_fields(a), _fields(b.loops[0]), strict=True):
            np.testing.assert_array_equal(fa, fb)


def _check_rule(blocks: list[NetworkBlock], value: object) -> None:
    """Every decision serves the loop of largest value(i, Δ_i), ties to never served (by number), then least recent."""
    slot, loop, _ = _decisions(blocks)
    n = len(blocks[0].loops)
    last_gen, last_dec = [0] * n, [-1] * n
    for k, (s, chosen) in enumerate(zip(slot.tolist(), loop.tolist(), strict=True)):
        keys = [(value(i, s - last_gen[i]), last_dec[i] < 0, -last_dec[i], -i) for i in range(n)]  # type: ignore[operator]
        assert chosen - 1 == max(range(n), key=lambda i: keys[i])
        last_gen[chosen - 1], last_dec[chosen - 1] = s, k


def _f_w(A: np.ndarray, Sigma: np.ndarray, W: np.ndarray, top: int) -> list[float]:
    """f_W(j) = Σ_{m<j} tr(A^mᵀ W A^m Σ) for j = 0 .. top, by explicit matrix powers."""
    out, total, Am = [0.0], 0.0, np.eye(A.shape[0])
    for _ in range(top):
        total += float(np.trace(Am.T @ W @ Am @ Sigma))
        Am = A @ Am
        out.append(total)
    return out


def test_max_age_and_max_error_decisions_follow_their_rules() -> None:
    _check_rule(_run(Network.build(CELL, "max-age"), 3_000), lambda i, age: age)
    f = [[f_by_powers(lp.system.A, lp.system.Sigma, j) for j in range(80)] for lp in CELL]
    blocks = _run(Network.build(CELL, "max-error"), 3_000)
    _check_rule(blocks, lambda i, age: CELL[i].weight * f[i][age])
    assert set(_decisions(blocks)[1].tolist()) == {1, 2, 3}
    # with the control objective, f_W decides
    W = [lp.system.lq_cost().W for lp in CELL]
    fw = [_f_w(lp.system.A, lp.system.Sigma, W[i], 2_000) for i, lp in enumerate(CELL)]
    _check_rule(_run(Network.build(CELL, "max-error"), 2_000, objective="control"),
                lambda i, age: CELL[i].weight * fw[i][age])  # fmt: skip


def test_max_error_with_the_control_objective_needs_every_loops_lqr_weights() -> None:
    given = Loop(system=System.build(A=0.5, K=0.2), channel=parse_channel("geometric:p=0.5"), name="k")
    with pytest.raises(ConfigError, match="but loop 2 gives K, so no Q and R say which cost it minimizes"):
        simulate_network(Network.build([CELL[0], given], "max-error"), slots=10, objective="control")
    simulate_network(Network.build([CELL[0], given], "max-error"), slots=10)  # the error objective needs no Q, R


def test_a_loop_absent_from_a_cyclic_schedule_is_never_updated() -> None:
    net = Network.build(CELL, "cyclic:1,2")
    blocks = _run(net, 50_000)
    aoi, err = _per_slot(blocks, 2)
    np.testing.assert_array_equal(aoi, np.arange(50_000))
    assert _covers(err[1000:], loop_theory(net, 3).ef_delta)  # the open-loop error, once the transient is gone


def test_max_error_breaks_ties_by_least_recent_service_so_equal_values_give_round_robin() -> None:
    # weight 0 everywhere: every value ties at 0, and the tie rule alone decides
    silent = [dataclasses.replace(lp, weight=0.0) for lp in CELL]
    blocks = _run(Network.build(silent, "max-error"), 4_000)
    _, loop, _ = _decisions(blocks)
    np.testing.assert_array_equal(loop, np.resize([1, 2, 3], loop.size))


def test_an_unstable_closed_loop_is_warned_about_and_stops_the_run_in_a_sentence() -> None:
    wild = Loop(system=System.build(A=3.0, K=0.0), channel=parse_channel("geometric:p=0.5"), name="wild")
    with pytest.warns(UserWarning, match="loop 2: the closed loop A - BK is unstable"):
        sim = simulate_network(Network.build([CELL[0], wild], "round-robin"), slots=2_000)
    with pytest.raises(SimulationError, match="left the floating-point range at slot"):
        list(sim)
