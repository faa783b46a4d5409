"""MessageIndex records laid out by numpy equal the ``mcap`` package's RecordBuilder's, byte for byte."""

from __future__ import annotations

import numpy as np
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from numpy.typing import NDArray

from aoi_trace.recorders.mcaplog.records import PAIRS_BY_CHANNEL_MAX, message_index_records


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
    for trial in range(300):
        # a few channels (pairs copied channel by channel) and, one trial in three, past the limit (scattered)
        most = PAIRS_BY_CHANNEL_MAX + 1 if trial % 3 else 4 * PAIRS_BY_CHANNEL_MAX
        low = 0 if trial % 3 else PAIRS_BY_CHANNEL_MAX + 1
        channels = rng.choice(np.arange(1, 65535), size=int(rng.integers(low, most)), replace=False)
        index = {
            int(c): rng.integers(0, 2**63, size=(int(rng.integers(0, 6)), 2)).astype(np.uint64) for c in channels
        }
        at = int(rng.integers(0, 2**40))
        assert message_index_records(index, at) == builder_records(index, at)


def test_big_values_and_a_strided_array() -> None:
    pairs = np.array([[2**64 - 1, 0], [1, 2**63]], dtype=np.uint64)
    index = {3: pairs[::-1], 1: pairs[:, ::-1]}  # not contiguous
    assert message_index_records(index, 5) == builder_records(index, 5)
    many = {c: (pairs[::-1] if c % 2 else pairs[:, ::-1]) for c in range(1, PAIRS_BY_CHANNEL_MAX + 10)}
    assert message_index_records(many, 5) == builder_records(many, 5)
