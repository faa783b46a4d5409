"""The walk takes a chunk's MessageIndex records from windows of the file; what it finds is what the
``mcap`` package's stream reader finds (each chunk's channels and pair counts, and the pairs at the
offsets the walk gives), whatever the window (smaller than a record, or the whole run)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from logs import small_chunk_log
from mcap.records import Chunk, MessageIndex
from mcap.stream_reader import StreamReader

from aoi_trace.network.model import read_network
from aoi_trace.network.simulator import simulate_network
from aoi_trace.recorders.mcaplog import walk
from aoi_trace.recorders.mcaplog.network_writer import NetworkRecorder, network_log_config


@pytest.fixture(scope="module")
def log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("runs") / "net.mcap"
    net = read_network({"loop": [{"A": 0.9, "channel": "geometric:p=0.5"}] * 6, "schedule": "round-robin"})
    config = network_log_config(net, seed=4, slots=600, slot_ns=1_000_000)
    with NetworkRecorder(path, config=config, dims=[(1, 1)] * 6, with_noise=True, chunk_size_bytes=4_000) as rec:
        for block in simulate_network(net, slots=600, seed=4):
            rec.write(block)
    return path


def stream_indexes(path: Path) -> list[dict[int, list[tuple[int, int]]]]:
    """Each chunk's MessageIndex records by channel, as the mcap package reads the file front to back."""
    chunks: list[dict[int, list[tuple[int, int]]]] = []
    with open(path, "rb") as fh:
        for record in StreamReader(fh, skip_magic=False, emit_chunks=True).records:
            if isinstance(record, Chunk):
                chunks.append({})
            elif isinstance(record, MessageIndex):
                chunks[-1][record.channel_id] = list(record.records)
    return chunks


@pytest.mark.parametrize(("window", "largest"), [(1, 1), (16, 64), (1 << 16, 1 << 22)])
def test_the_walk_finds_the_stream_readers_message_indexes(
    log: Path, monkeypatch: pytest.MonkeyPatch, window: int, largest: int
) -> None:
    monkeypatch.setattr(walk, "_RUN_WINDOW", window)
    monkeypatch.setattr(walk, "_RUN_WINDOW_MAX", largest)
    expected = stream_indexes(log)
    f = walk.LogFile(log)
    try:
        scan = walk.scan_file(f)
        assert len(scan.chunks) == len(expected) > 10
        for chunk, want in zip(scan.chunks, expected, strict=True):
            assert {cid: count for cid, (_, count) in chunk.message_indexes.items()} == {
                cid: len(pairs) for cid, pairs in want.items()
            }
            for cid, (offset, count) in chunk.message_indexes.items():
                pairs = np.frombuffer(f.read(offset, 16 * count), dtype="<u8").reshape(-1, 2)
                assert [tuple(p) for p in pairs.tolist()] == want[cid]
    finally:
        f.close()


def test_past_long_message_indexes_the_walk_reads_their_heads_only(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A single loop's chunk has one long MessageIndex per topic: the walk reads its head, not its
    pairs (which the reader reads when it decodes the chunk), and still finds what the stream reader finds."""
    path = small_chunk_log(tmp_path / "loop.mcap", slots=3_000)
    expected = stream_indexes(path)
    pair_bytes = sum(16 * len(pairs) for chunk in expected for pairs in chunk.values())
    monkeypatch.setattr(walk, "_RUN_WINDOW", 256)  # the test log's records of a few hundred pairs are long
    read = [0]
    plain_read = walk.LogFile.read

    def counted(self: walk.LogFile, offset: int, length: int) -> bytes:
        read[0] += length
        return plain_read(self, offset, length)

    monkeypatch.setattr(walk.LogFile, "read", counted)
    f = walk.LogFile(path)
    try:
        scan = walk.scan_file(f)
    finally:
        f.close()
    assert [{cid: n for cid, (_, n) in c.message_indexes.items()} for c in scan.chunks] == [
        {cid: len(pairs) for cid, pairs in want.items()} for want in expected
    ]
    long_records = sum(1 for chunk in expected for pairs in chunk.values() if 6 + 16 * len(pairs) > 256)
    assert long_records > 100
    assert read[0] < pair_bytes / 4, (read[0], pair_bytes)
