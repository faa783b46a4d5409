"""The C record fill (aoi_trace/_kernel.c's fill_records) against the numpy layout it replaces: the same bytes.

``encode.write_records`` writes a channel's Message records with the C fill where it was built and
with numpy (the layout's records, field by field, scattered) where it was not; every buffer, and
every log recorded through either, must be the same bytes. The fill refuses, and writes nothing,
when a record or a value would fall outside its buffer.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from logs import record_values

import aoi_trace.recorders.mcaplog.encode as encode
from aoi_trace.config import RunConfig
from aoi_trace.kernel import compiled_c
from aoi_trace.recorders.mcaplog import schema as sc
from aoi_trace.recorders.mcaplog.records import message_layout
from aoi_trace.recorders.mcaplog.writer import McapRecorder
from aoi_trace.simulator import simulate

needs_c = pytest.mark.skipif(compiled_c is None, reason="aoi_trace._kernel was not built (no C compiler)")


def both_ways(monkeypatch: pytest.MonkeyPatch, size: int, layout: Any, offsets: np.ndarray, values: dict) -> tuple:
    """The buffer written by the C fill and by the numpy layout, each over the same random bytes."""
    start = np.random.default_rng(size).integers(0, 256, size, dtype=np.uint8)
    c_buf, np_buf = start.copy(), start.copy()
    encode.write_records(c_buf, layout, offsets, values)
    with monkeypatch.context() as m:
        m.setattr(encode, "compiled_c", None)
        encode.write_records(np_buf, layout, offsets, values)
    return c_buf, np_buf


@needs_c
@pytest.mark.parametrize(("d", "q"), [(1, 1), (2, 1), (3, 0), (4, 4)])
@pytest.mark.parametrize("topic", sc.TOPICS)
def test_the_c_fill_writes_the_numpy_layouts_bytes(monkeypatch: pytest.MonkeyPatch, topic: str, d: int, q: int) -> None:
    layout = message_layout(topic, 3, d, q)
    rng = np.random.default_rng(d * 10 + q)
    for n in (1, 2, 57, 2_000):
        gaps = rng.integers(0, 5, n)  # records apart, abutting, in order
        offsets = np.cumsum(gaps + layout.size) - layout.size + int(rng.integers(0, 9))
        size = int(offsets[-1]) + layout.size + int(rng.integers(0, 9))
        c_buf, np_buf = both_ways(monkeypatch, size, layout, offsets.astype(np.int64), record_values(rng, layout, n))
        assert c_buf.tobytes() == np_buf.tobytes()
        # and out of order: the records are written where their offsets say, not in sequence
        shuffled = rng.permutation(offsets).astype(np.int64)
        c_buf, np_buf = both_ways(monkeypatch, size, layout, shuffled, record_values(rng, layout, n))
        assert c_buf.tobytes() == np_buf.tobytes()


@needs_c
def test_a_log_recorded_either_way_is_the_same_file(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    cfg = RunConfig.build({"A": [[1.0, 0.1], [0.0, 0.95]], "B": [[0], [1]], "channel": "poisson:mean=4"})
    paths = []
    for name, fill in (("c", compiled_c), ("numpy", None)):
        monkeypatch.setattr(encode, "compiled_c", fill)
        path = tmp_path / f"{name}.mcap"
        with McapRecorder(path, config={}, d=2, q=1, with_noise=True, chunk_size_bytes=1 << 14) as rec:
            for block in simulate(cfg, slots=6_000, seed=3, block_slots=1_000):
                rec.write(block)
        paths.append(path)
    assert paths[0].read_bytes() == paths[1].read_bytes()


@needs_c
@pytest.mark.parametrize(
    ("change", "words"),
    [
        ({"offsets": [0, -1]}, "inside the buffer"),
        ({"offsets": [0, 41]}, "inside the buffer"),  # the last record would end one byte past the buffer
        ({"values": 3}, "do not fit"),  # three values for two records
        ({"position": 8}, "do not fit"),  # an 8-byte value at byte 8 of a 10-byte record
        ({"position": -1}, "do not fit"),
    ],
)
def test_the_fill_refuses_what_falls_outside_and_writes_nothing(change: dict[str, Any], words: str) -> None:
    assert compiled_c is not None
    buf = np.arange(50, dtype=np.uint8)
    before = buf.copy()
    offsets = np.array(change.get("offsets", [0, 40]), dtype=np.int64)
    values = np.arange(change.get("values", 2), dtype=np.int64)
    with pytest.raises(ValueError, match=words):
        compiled_c.fill_records(buf, offsets, bytes(10), ((change.get("position", 2), 8, values),))
    assert buf.tobytes() == before.tobytes()


@needs_c
def test_the_fill_refuses_a_buffer_it_may_not_write() -> None:
    assert compiled_c is not None
    frozen = np.zeros(20, dtype=np.uint8)
    frozen.flags.writeable = False
    with pytest.raises((TypeError, BufferError, ValueError)):
        compiled_c.fill_records(frozen, np.zeros(1, dtype=np.int64), bytes(10), ())
    assert not frozen.any()
