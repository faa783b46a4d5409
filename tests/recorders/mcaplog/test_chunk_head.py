"""The writer's Chunk record head (records.chunk_head) against the ``mcap`` package's own ``Chunk.write``."""

from __future__ import annotations

import pytest
from mcap.records import Chunk

from aoi_trace.recorders.mcaplog.records import chunk_head, record_bytes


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
