"""The network writer's bytes, pinned: SHA-256 digests of network logs written at commit 3461b81.

The digests below were computed with the network writer of main at commit 3461b81 (before any
change to its speed), so that a faster encoding cannot alter a single byte of a network log:
the same blocks must give the same file. The cases cover loops of mixed dimensions (several
groups of equal dimensions), with and without /plant/noise, blocks that end mid-chunk, small
chunks and the default ones, and both an uncompressed and a zstd log (the zstd digest also
depends on the zstandard library's output for level 1, which a new zstandard may change).

The writer's library string and the configuration are fixed here, so that a new version number
does not change the file.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import pytest

from aoi_trace.network.model import Network, build_loop, read_network
from aoi_trace.network.simulator import simulate_network
from aoi_trace.recorders.mcaplog import writer
from aoi_trace.recorders.mcaplog.network_writer import NetworkRecorder

MIXED = {
    "loop": [
        {"A": 0.9, "channel": "geometric:p=0.5"},
        {
            "A": [[1.0, 0.1], [0.0, 1.0]],
            "B": [[0.0], [1.0]],
            "Q": [[1.0, 0.0], [0.0, 1.0]],
            "R": [[1.0]],
            "sigma": [[1.0, 0.2], [0.2, 0.5]],
            "channel": "uniform:low=1,high=3",
        },
        {"A": 1.05, "K": 0.9, "channel": "pmf:1=0.7,2=0.3"},
        {"A": 0.5, "channel": "geometric:p=0.3"},
    ],
    "schedule": "random:1=3,2=1,3=1,4=1",  # loops sample and deliver in one slot
}


def identical(n: int) -> Network:
    """``n`` loops as the network benchmark's (A = 0.9, geometric:p=0.5) under max-age."""
    return Network.build([build_loop({"A": 0.9, "channel": "geometric:p=0.5"}, i) for i in range(1, n + 1)], "max-age")


CASES = {
    # name: (network, slots, block_slots, noise, chunk bytes, compression, digest)
    "mixed-noise-none": (
        lambda: read_network(MIXED), 3000, 1100, True, 20_000, "none",
        "8aa9f8bbc75aba20af9a7163d16413db314fb74d4ebe4cb5c8d6aa45ff8555f6",
    ),
    "mixed-quiet-none": (
        lambda: read_network(MIXED), 3000, 1100, False, 20_000, "none",
        "83f06acffd3ec6bfad9f0ef075435eabc6b12755be9a673952c9e25489a1c9df",
    ),
    "mixed-noise-zstd": (
        lambda: read_network(MIXED), 3000, 1100, True, 20_000, "zstd",
        "3d29884a9e3e5a3ffb404637c00b1d04768083ed459b82cd3372eb28cc89905d",
    ),
    "ten-identical-none": (
        lambda: identical(10), 3000, 1 << 16, True, 1 << 20, "none",
        "ac2950063446bab4543070cd03dd74a8f490cccbb6115c67e34a784309f3422c",
    ),
}  # fmt: skip


@pytest.mark.parametrize("name", sorted(CASES))
def test_network_log_bytes_are_those_of_commit_3461b81(
    name: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    make, slots, block_slots, noise, chunk, compression, digest = CASES[name]
    monkeypatch.setattr(writer, "LIBRARY", "aoi-trace/pinned")
    network = make()
    dims = [(lp.system.d, lp.system.q) for lp in network.loops]
    path = tmp_path / "network.mcap"
    with NetworkRecorder(
        path, config={"case": name}, dims=dims, with_noise=noise, chunk_size_bytes=chunk, compression=compression
    ) as w:
        for block in simulate_network(network, slots=slots, seed=7, block_slots=block_slots, record_noise=noise):
            w.write(block)
    assert hashlib.sha256(path.read_bytes()).hexdigest() == digest
