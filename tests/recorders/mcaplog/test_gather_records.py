"""The C record gather (aoi_trace/_kernel.c's gather_records) against the numpy gather it replaces.

``MessageLayout.gather`` reads a channel's fields out of a chunk's records at their offsets: in C
where it was built, and where it was not, by gathering the records with numpy, checking their
heads (``holds``) and copying each field out. Both must give the same columns, or both refuse
(None) when a record lies outside the chunk or is not a Message of the channel and length; the
fill (``encode.write_records``) and the gather undo each other.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from logs import record_values

import aoi_trace.recorders.mcaplog.records as records
from aoi_trace.kernel import compiled_c
from aoi_trace.recorders.mcaplog import encode
from aoi_trace.recorders.mcaplog import schema as sc
from aoi_trace.recorders.mcaplog.records import MessageLayout, message_layout

needs_c = pytest.mark.skipif(compiled_c is None, reason="aoi_trace._kernel was not built (no C compiler)")


def chunk_of(rng: np.random.Generator, layout: MessageLayout, n: int) -> tuple[np.ndarray, np.ndarray, dict]:
    """A buffer of random bytes holding n records of the layout apart and abutting, their offsets
    and their values."""
    gaps = rng.integers(0, 5, n)
    offsets = (np.cumsum(gaps + layout.size) - layout.size + int(rng.integers(0, 9))).astype(np.int64)
    buf = rng.integers(0, 256, int(offsets[-1]) + layout.size + int(rng.integers(0, 9)), dtype=np.uint8)
    values = record_values(rng, layout, n)
    encode.write_records(buf, layout, offsets, values)
    return buf, offsets, values


def both_ways(monkeypatch: pytest.MonkeyPatch, layout: MessageLayout, buf: np.ndarray, offsets: np.ndarray) -> tuple:
    got = layout.gather(buf, offsets)
    with monkeypatch.context() as m:
        m.setattr(records, "compiled_c", None)
        expected = layout.gather(buf, offsets)
    return got, expected


def same_columns(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> bool:
    return a.keys() == b.keys() and all(
        a[k].dtype == b[k].dtype and a[k].shape == b[k].shape and a[k].tobytes() == b[k].tobytes() for k in a
    )


@needs_c
@pytest.mark.parametrize(("d", "q"), [(1, 1), (2, 1), (3, 0), (4, 4)])
@pytest.mark.parametrize("topic", sc.TOPICS)
def test_the_c_gather_reads_what_the_numpy_gather_reads(
    monkeypatch: pytest.MonkeyPatch, topic: str, d: int, q: int
) -> None:
    layout = message_layout(topic, 3, d, q)
    rng = np.random.default_rng(d * 10 + q)
    for n in (1, 2, 57, 2_000):
        buf, offsets, values = chunk_of(rng, layout, n)
        got, expected = both_ways(monkeypatch, layout, buf, offsets)
        assert got is not None and expected is not None and same_columns(got, expected)
        for name, _, dtype in layout.fields:  # the values the fill wrote, as the contract's types
            assert got[name].tobytes() == np.ascontiguousarray(values[name], dtype=dtype.base).tobytes()
        # out of order, and as the view of a MessageIndex's (log_time, offset) pairs (stride 16 bytes)
        order = rng.permutation(n)
        pairs = np.zeros((n, 2), dtype=np.int64)
        pairs[:, 1] = offsets[order]
        got, expected = both_ways(monkeypatch, layout, buf, pairs.reshape(-1)[1::2])
        assert got is not None and expected is not None and same_columns(got, expected)
        assert got["slot"].tobytes() == values["slot"][order].tobytes()


@needs_c
@pytest.mark.parametrize(
    "damage",
    ["offset past the end", "negative offset", "opcode", "record length", "channel id", "one record of many"],
)
def test_both_gathers_refuse_a_record_that_is_not_the_channels(monkeypatch: pytest.MonkeyPatch, damage: str) -> None:
    layout = message_layout(sc.TOPIC_STATE, 3, 2, 1)
    rng = np.random.default_rng(5)
    buf, offsets, _ = chunk_of(rng, layout, 300)
    last = int(offsets[-1])
    if damage == "offset past the end":
        offsets[-1] = buf.size - layout.size + 1  # the record would end one byte past the chunk
    elif damage == "negative offset":
        offsets[0] = -1
    else:
        at = {"opcode": 0, "record length": 8, "channel id": 9, "one record of many": 10}[damage]
        record = last if damage != "one record of many" else int(offsets[137])
        buf[record + at] ^= 0x01
    got, expected = both_ways(monkeypatch, layout, buf, offsets)
    assert got is None and expected is None


@needs_c
def test_the_gather_takes_no_offsets_as_no_records() -> None:
    layout = message_layout(sc.TOPIC_ESTIMATE, 1, 3, 1)
    got = layout.gather(np.zeros(10, dtype=np.uint8), np.zeros(0, dtype=np.int64))
    assert got is not None
    assert {k: v.shape for k, v in got.items()} == {"slot": (0,), "x_hat": (0, 3), "aoi": (0,)}


@needs_c
@pytest.mark.parametrize(
    ("change", "words"),
    [
        ({"head": bytes(10)}, "bad head"),  # a head is a Message record's 11 bytes
        ({"size": 10}, "bad head"),  # records shorter than their head
        ({"offsets": np.zeros((2, 1), dtype=np.int64)}, "one-dimensional int64"),
        ({"offsets": np.zeros(2, dtype=np.int32)}, "one-dimensional int64"),
        ({"out": 3}, "do not fit"),  # three values for two records
        ({"position": 16}, "do not fit"),  # an 8-byte value at byte 16 of a 20-byte record
        ({"position": -1}, "do not fit"),
    ],
)
def test_the_gather_refuses_arguments_that_do_not_agree(change: dict[str, Any], words: str) -> None:
    assert compiled_c is not None
    buf = bytes(100)
    offsets = change.get("offsets", np.array([0, 40], dtype=np.int64))
    out = np.zeros(change.get("out", 2), dtype=np.int64)
    with pytest.raises(ValueError, match=words):
        compiled_c.gather_records(
            buf, offsets, change.get("head", bytes(11)), change.get("size", 20), ((change.get("position", 2), 8, out),)
        )


@needs_c
def test_the_gather_refuses_an_output_it_may_not_write() -> None:
    assert compiled_c is not None
    frozen = np.zeros(1, dtype=np.int64)
    frozen.flags.writeable = False
    with pytest.raises((TypeError, BufferError, ValueError)):
        compiled_c.gather_records(bytes(20), np.zeros(1, dtype=np.int64), bytes(11), 20, ((0, 8, frozen),))
    assert not frozen.any()
