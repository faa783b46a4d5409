"""A network log's draws fed back to the network simulator (analysis/network_replay.py).

Oracles: the log itself (its own schedule again), a direct simulation with the log's seed under
the other schedule (the simulator's per-loop streams do not depend on the schedule), and the
log's recorded noise and per-loop delays read back.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest
from logs import CELL

from aoi_trace.analysis.network import logged_network
from aoi_trace.analysis.network_replay import NetworkLogDraws, network_log_draws
from aoi_trace.commands.record import record_network
from aoi_trace.errors import LogError
from aoi_trace.network.model import Network, read_network
from aoi_trace.network.simulator import NetworkBlock, simulate_network
from aoi_trace.recorders.mcaplog.network_reader import open_network_log

SLOTS = 3000
SEED = 7


def _network(schedule: str = "round-robin") -> Network:
    return read_network(tomllib.loads(CELL)).with_schedule(schedule)


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    tmp = tmp_path_factory.mktemp("netreplay")
    out = {}
    for name, noise in (("noise", True), ("bare", False)):
        path = tmp / f"{name}.mcap"
        record_network(_network(), out=path, slots=SLOTS, seed=SEED, with_noise=noise)
        out[name] = path
    return out


def _replay(path: Path, schedule: str | None, *, seed: int | None = SEED) -> list[NetworkBlock]:
    with open_network_log(path) as log:
        network, why = logged_network(log.config)
        assert network is not None, why
        if schedule is not None:
            network = network.with_schedule(schedule)
        draws = NetworkLogDraws(log, network, seed)
        record_noise = all(log.has_noise)
        return list(
            draws.checked(simulate_network(network, slots=log.slots, seed=SEED, draws=draws, record_noise=record_noise))
        )


def _read(path: Path) -> list[NetworkBlock]:
    with open_network_log(path) as log:
        return list(log.blocks())


def _per_loop_delays(blocks: list[NetworkBlock], loops: int) -> list[np.ndarray]:
    loop = np.concatenate([nb.decisions.loop for nb in blocks])
    y = np.concatenate([nb.decisions.transmission for nb in blocks])
    return [y[loop == i] for i in range(1, loops + 1)]


def _assert_same_loops(got: list[NetworkBlock], want: list[NetworkBlock], *, noise: bool) -> None:
    assert len(got) == len(want)
    for a, b in zip(got, want, strict=True):
        np.testing.assert_array_equal(a.decisions.slot, b.decisions.slot)
        np.testing.assert_array_equal(a.decisions.loop, b.decisions.loop)
        np.testing.assert_array_equal(a.decisions.transmission, b.decisions.transmission)
        for x, y in zip(a.loops, b.loops, strict=True):
            for key in ("x", "x_hat", "u", "aoi") + (("w",) if noise else ()):
                assert getattr(x, key).tobytes() == getattr(y, key).tobytes(), key
            np.testing.assert_array_equal(x.departures.slot, y.departures.slot)
            np.testing.assert_array_equal(x.samples.slot, y.samples.slot)


def test_the_replay_under_the_logs_own_schedule_is_the_log_bit_for_bit(logs: dict[str, Path]) -> None:
    _assert_same_loops(_replay(logs["noise"], None), _read(logs["noise"]), noise=True)


def test_a_log_without_noise_is_replayed_on_the_noise_recovered_from_its_states(logs: dict[str, Path]) -> None:
    got, want = _replay(logs["bare"], None), _read(logs["bare"])
    for a, b in zip(got, want, strict=True):
        np.testing.assert_array_equal(a.decisions.loop, b.decisions.loop)
        for x, y in zip(a.loops, b.loops, strict=True):
            np.testing.assert_array_equal(x.aoi, y.aoi)
            np.testing.assert_allclose(x.x, y.x, rtol=1e-9, atol=1e-9)
            np.testing.assert_allclose(x.x_hat, y.x_hat, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize(
    "schedule", ["cyclic:1,2,3,2", "random:1=0.2,2=0.5,3=0.3", "max-error", "max-error-state", "cyclic:2"]
)
def test_each_loop_keeps_its_noise_and_its_kth_delay_under_another_schedule(
    logs: dict[str, Path], schedule: str
) -> None:
    source = _read(logs["noise"])
    got = _replay(logs["noise"], schedule)
    for a, b in zip(got, source, strict=True):  # the noise, slot by slot, loop by loop
        for x, y in zip(a.loops, b.loops, strict=True):
            assert x.w is not None and y.w is not None
            assert x.w.tobytes() == y.w.tobytes()
    for mine, logged in zip(_per_loop_delays(got, 3), _per_loop_delays(source, 3), strict=True):
        k = min(mine.size, logged.size)
        assert k > 0 or mine.size == 0
        np.testing.assert_array_equal(mine[:k], logged[:k])  # one is a prefix of the other
    # past the log, each loop's own stream of the seed: the replay is the direct run under that schedule
    direct = list(simulate_network(_network(schedule), slots=SLOTS, seed=SEED))
    _assert_same_loops(got, direct, noise=True)


def test_a_schedule_that_sends_a_loop_more_packets_than_the_log_holds_continues_its_stream(
    logs: dict[str, Path],
) -> None:
    source, got = _read(logs["noise"]), _replay(logs["noise"], "cyclic:2")
    held, sent = _per_loop_delays(source, 3)[1].size, _per_loop_delays(got, 3)[1].size
    assert sent > 2 * held  # loop 2 alone on the channel: about three times its round-robin share


def test_delays_past_the_log_are_refused_when_the_seed_does_not_draw_the_logged_ones(logs: dict[str, Path]) -> None:
    _replay(logs["noise"], None, seed=SEED + 1)  # the log's own schedule needs none: no refusal
    refusal = r"loop 2 its packet [\d,]+ at slot [\d,]+, but .* holds [\d,]+ transmission times of loop 2 and its seed"
    with pytest.raises(LogError, match=refusal + " 8 does not draw them"):
        _replay(logs["noise"], "cyclic:2", seed=SEED + 1)
    with pytest.raises(LogError, match="names no seed to continue its delay stream from"):
        _replay(logs["noise"], "cyclic:2", seed=None)


def test_the_draws_read_the_logs_seed_and_check_its_loops(logs: dict[str, Path]) -> None:
    with open_network_log(logs["noise"]) as log:
        network, _ = logged_network(log.config)
        assert network is not None
        assert network_log_draws(log, network).seed == SEED
        two = Network.build(network.loops[:2], "round-robin")
        with pytest.raises(LogError, match="has 3 loops, but its configuration describes 2"):
            NetworkLogDraws(log, two, SEED)
