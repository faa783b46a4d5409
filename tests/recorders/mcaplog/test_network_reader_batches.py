"""The network reader decodes every loop's channels of a topic together and hands the chunks to the
loops' assemblers in batches; whatever the batch (one chunk, a few, the whole log), the blocks read
back are the simulator's, and ``blocks(k)`` cuts them at the same slots."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from aoi_trace.network.model import Network, read_network
from aoi_trace.network.simulator import NetworkBlock, simulate_network
from aoi_trace.recorders.mcaplog import network_reader
from aoi_trace.recorders.mcaplog.network_reader import open_network_log
from aoi_trace.recorders.mcaplog.network_writer import NetworkRecorder, network_log_config

SLOTS = 1200
BLOCK = 500


def network() -> Network:
    """Four loops, d = 1, 2, 1, 2: each dimension's channels are apart."""
    two = {"A": [[1.0, 0.1], [0.0, 0.9]], "B": [[0.0], [1.0]], "K": [[0.1, 0.5]], "channel": "pmf:1=0.5,2=0.5"}
    return read_network(
        {
            "loop": [{"A": 0.9, "channel": "geometric:p=0.5"}, two, {"A": 1.05, "K": 0.9, "channel": "pmf:1=1"}, two],
            "schedule": "round-robin",
        }
    )


def assert_same(a: Any, b: Any, where: str = "") -> None:
    """Two blocks (or their parts) hold the same arrays, dtype included."""
    if dataclasses.is_dataclass(a):
        for f in dataclasses.fields(a):
            assert_same(getattr(a, f.name), getattr(b, f.name), f"{where}.{f.name}")
    elif isinstance(a, tuple):
        assert len(a) == len(b), where
        for i, (u, v) in enumerate(zip(a, b, strict=True)):
            assert_same(u, v, f"{where}[{i}]")
    elif a is None:
        assert b is None, where
    else:
        assert a.dtype == b.dtype and np.array_equal(a, b), where


@pytest.fixture(scope="module")
def logged(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[NetworkBlock]]:
    path = tmp_path_factory.mktemp("batches") / "net.mcap"
    net = network()
    blocks = list(simulate_network(net, slots=SLOTS, seed=2, block_slots=BLOCK))
    config = network_log_config(net, seed=2, slots=SLOTS, slot_ns=1_000_000)
    dims = [(lp.system.d, lp.system.q) for lp in net.loops]
    with NetworkRecorder(path, config=config, dims=dims, with_noise=True, chunk_size_bytes=3_000) as rec:
        for b in blocks:
            rec.write(b)
    return path, blocks


@pytest.mark.parametrize("batch", [1, 400, 1 << 30])
def test_blocks_equal_the_simulated_ones_for_any_batch(
    logged: tuple[Path, list[NetworkBlock]], monkeypatch: pytest.MonkeyPatch, batch: int
) -> None:
    monkeypatch.setattr(network_reader, "BATCH_LOOP_SLOTS", batch)
    path, blocks = logged
    with open_network_log(path) as log:
        assert log.fast_path and log.dims == ((1, 1), (2, 1), (1, 1), (2, 1))
        back = list(log.blocks(BLOCK))
        decisions = log.decisions()
    assert len(back) == len(blocks)
    for a, b in zip(back, blocks, strict=True):
        assert_same(a, b)
    assert np.array_equal(decisions.loop, np.concatenate([b.decisions.loop for b in blocks]))
