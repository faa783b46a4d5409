"""MessageIndex records laid out by numpy equal the ``mcap`` package's RecordBuilder's, byte for byte."""

from __future__ import annotations

import numpy as np
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from numpy.typing import NDArray

from aoi_trace.recorders.mcaplog.records import message_index_records


def builder_records(index: dict[int, NDArray[np.uint64]], at: int) -> tuple[bytes, dict[int, int]]:
    """The oracle: one record at a time through mcap's RecordBuilder."""
    builder = RecordBuilder()
    offsets: dict[int, int] = {}
    for cid in sorted(index):
        pairs = index[cid]
        offsets[cid] = at + builder.count
        builder.start_record(Opcode.MESSAGE_INDEX)
        builder.write2(cid)
        builder.write4(pairs.nbytes)
        builder.write(np.ascontiguousarray(pairs, dtype="<u8").tobytes())
        builder.finish_record()  # type: ignore[no-untyped-call]
    return bytes(builder.end()), offsets  # type: ignore[no-untyped-call]


def test_equals_record_builder() -> None:
    rng = np.random.default_rng(11)
    for _ in range(300):
        channels = rng.choice(np.arange(1, 65535), size=int(rng.integers(0, 40)), replace=False)
        index = {
            int(c): rng.integers(0, 2**63, size=(int(rng.integers(0, 6)), 2)).astype(np.uint64) for c in channels
        }
        at = int(rng.integers(0, 2**40))
        assert message_index_records(index, at) == builder_records(index, at)


def test_big_values_and_a_strided_array() -> None:
    pairs = np.array([[2**64 - 1, 0], [1, 2**63]], dtype=np.uint64)
    index = {3: pairs[::-1], 1: pairs[:, ::-1]}  # not contiguous
    assert message_index_records(index, 5) == builder_records(index, 5)
