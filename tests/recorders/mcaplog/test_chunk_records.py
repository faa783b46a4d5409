"""The writer's Chunk record head and ChunkIndex records (records.chunk_head, chunk_index_record) against the
``mcap`` package's own ``Chunk.write`` and ``ChunkIndex.write``."""

from __future__ import annotations

import numpy as np
import pytest
from mcap.records import Chunk, ChunkIndex

from aoi_trace.recorders.mcaplog.records import chunk_head, chunk_index_record, record_bytes


@pytest.mark.parametrize("compression", ["zstd", "lz4", ""])
@pytest.mark.parametrize("data", [b"", b"\x00", bytes(range(256)) * 41])
def test_the_head_and_the_records_are_the_mcap_packages_chunk_record(compression: str, data: bytes) -> None:
    fields = {
        "message_start_time": 7 * 10**15,
        "message_end_time": (1 << 64) - 1,
        "uncompressed_size": 3 << 33,
        "uncompressed_crc": 0xDEADBEEF,
        "compression": compression,
    }
    head = chunk_head(**fields, data_length=len(data))
    assert head + data == record_bytes(Chunk(data=data, **fields))


@pytest.mark.parametrize("channels", [0, 1, 5, 5001])
@pytest.mark.parametrize("compression", ["zstd", ""])
def test_the_chunk_index_record_is_the_mcap_packages(channels: int, compression: str) -> None:
    rng = np.random.default_rng(channels)
    ids = rng.permutation(np.arange(1, 65536))[:channels].tolist()  # in no order: the map keeps the writer's
    fields = {
        "message_start_time": int(rng.integers(0, 1 << 63)),
        "message_end_time": (1 << 64) - 1,
        "chunk_start_offset": 1 << 40,
        "chunk_length": 123_456,
        "message_index_offsets": {c: int(v) for c, v in zip(ids, rng.integers(0, 1 << 62, channels), strict=True)},
        "message_index_length": 77,
        "compression": compression,
        "compressed_size": 5,
        "uncompressed_size": 1 << 20,
    }
    assert chunk_index_record(**fields) == record_bytes(ChunkIndex(**fields))
