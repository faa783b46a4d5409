"""The max-error-state schedule: the channel goes to the loop of largest actual error weight·||x - x̂||².

The scheduler decides before the loops' kernels run a block, from errors it follows on the block's
noise. Checked against the recorded log, read back independently (``/loop/i/plant/state`` and
``/loop/i/estimator/estimate``): at every decision the error the scheduler used is the logged
``||x_i - x̂_i||²`` at that slot, and the loop served is the one of largest weighted logged error
(ties: never served first by number, then the one served least recently).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from aoi_trace.arrays import FloatArray
from aoi_trace.errors import ConfigError
from aoi_trace.network.model import Network, parse_schedule, read_network
from aoi_trace.network.simulator import NetworkSimulator
from aoi_trace.network.theory import network_theory
from aoi_trace.recorders.mcaplog import schema as sc
from aoi_trace.recorders.mcaplog.network_reader import open_network_log
from aoi_trace.recorders.mcaplog.network_writer import NetworkRecorder, network_log_config

CELL = {
    "loop": [
        {"A": 0.9, "channel": "geometric:p=0.6"},
        {"A": 1.05, "channel": "pmf:1=0.5,3=0.5", "weight": 2.0},
        {"A": [[0.8, 0.3], [0.0, 1.02]], "B": [[0.0], [1.0]], "channel": "uniform:low=1,high=2", "weight": 0.5},
    ],
    "schedule": "max-error-state",
}


def test_the_spec_parses_and_takes_no_parameters() -> None:
    sched = parse_schedule("Max-Error-State")
    assert sched.kind == "max-error-state" and sched.spec == "max-error-state" and sched.state_aware
    assert not parse_schedule("max-error").state_aware
    with pytest.raises(ConfigError, match="max-error-state: takes no parameters, got 'x'"):
        parse_schedule("max-error-state:x")
    with pytest.raises(ConfigError, match="has no fixed period"):
        sched.cyclic_period(3)


def test_its_theory_says_there_is_no_closed_form() -> None:
    th = network_theory(read_network(CELL))
    assert th.loops == () and th.ef_delta is None and "max-error-state has no closed form" in th.reason


def test_the_control_objective_needs_every_loops_q_and_r() -> None:
    network = read_network({**CELL, "loop": [{"A": 1.0, "K": 0.5}, {"A": 0.5}]})
    with pytest.raises(ConfigError, match="loop 1 gives K"):
        NetworkSimulator(network, slots=10, objective="control")


def record(path: Path, network: Network, *, slots: int, seed: int, block_slots: int) -> list[tuple[int, FloatArray]]:
    """Record the network to ``path``; return the (slot, ||e_i||² of every loop) the scheduler saw."""
    seen: list[tuple[int, FloatArray]] = []
    sim = NetworkSimulator(network, slots=slots, seed=seed, block_slots=block_slots, record_noise=False)
    sim.observe = lambda slot, sq: seen.append((slot, sq.copy()))
    config = network_log_config(network, seed=seed, slots=slots, slot_ns=sc.DEFAULT_SLOT_NS)
    dims = [(lp.system.d, lp.system.q) for lp in network.loops]
    with NetworkRecorder(path, config=config, dims=dims, with_noise=False) as w:
        for nb in sim:
            w.write(nb)
    return seen


@pytest.mark.parametrize("block_slots", [64, 4096])
def test_each_decision_uses_the_logged_error_and_serves_its_largest_weighted_value(
    tmp_path: Path, block_slots: int
) -> None:
    network = read_network(CELL)
    path = tmp_path / "mes.mcap"
    seen = record(path, network, slots=5_000, seed=7, block_slots=block_slots)
    with open_network_log(path) as log:
        blocks = list(log.blocks())
    errors = np.column_stack(
        [
            np.concatenate([np.einsum("ij,ij->i", b.loops[i].x - b.loops[i].x_hat, b.loops[i].x - b.loops[i].x_hat)
                            for b in blocks])
            for i in range(network.size)
        ]
    )  # fmt: skip
    slots = np.concatenate([b.decisions.slot for b in blocks])
    loops = np.concatenate([b.decisions.loop for b in blocks])
    assert [s for s, _ in seen] == slots.tolist() and slots.size > 1_000
    weights = np.array([lp.weight for lp in network.loops])
    last = [-1] * network.size  # the decision that last served each loop
    for k, ((slot, used), loop) in enumerate(zip(seen, loops, strict=True)):
        logged = errors[slot]
        assert np.allclose(used, logged, rtol=1e-9, atol=1e-12), (slot, used, logged)
        value = weights * logged
        assert value[loop - 1] >= value.max() - 1e-9 * max(1.0, value.max()), (slot, value, loop)
        exact = weights * used  # the scheduler's own numbers: an exact tie goes by the tie rule
        tied = np.flatnonzero(exact == exact.max()).tolist()
        if len(tied) > 1:
            never = [i for i in tied if last[i] < 0]
            assert loop - 1 == (never[0] if never else min(tied, key=lambda i: last[i])), (slot, tied, loop)
        last[loop - 1] = k
    # each served loop's packet departs before the next decision: one packet in flight
    ys = np.concatenate([b.decisions.transmission for b in blocks])
    assert np.all(slots[1:] == slots[:-1] + ys[:-1])
    # the first decision is a tie at zero error: loop 1, by number
    assert seen[0][0] == 0 and np.all(seen[0][1] == 0.0) and loops[0] == 1


def test_with_every_weight_zero_every_decision_is_a_tie_and_the_tie_rule_is_round_robin() -> None:
    cell = {**CELL, "loop": [{**lp, "weight": 0.0} for lp in CELL["loop"]]}
    blocks = list(NetworkSimulator(read_network(cell), slots=2_000, seed=1, block_slots=128))
    loops = np.concatenate([b.decisions.loop for b in blocks])
    assert loops.size > 300 and np.array_equal(loops, np.arange(loops.size) % 3 + 1)
