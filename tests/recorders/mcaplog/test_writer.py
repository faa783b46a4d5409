"""The MCAP recorder against the topic contract (docs/log-format.md), checked with independent readers.

Blocks are synthetic (random values, a plausible sample/departure sequence); the expected
messages come from a plain per-slot loop over them, the oracle the vectorised writer must match.
"""

from __future__ import annotations

import json
import struct
import subprocess
import sys
import textwrap
import zlib
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import lz4.frame
import numpy as np
import pytest
import zstandard
from logs import JS_DIR, Run, make_run, node_reader_ready, rerun_env
from mcap.reader import NonSeekingReader, make_reader
from mcap.records import (
    Channel,
    Chunk,
    DataEnd,
    Message,
    MessageIndex,
    Metadata,
    Schema,
    Statistics,
)
from mcap.stream_reader import StreamReader
from mcap_protobuf.decoder import DecoderFactory

import aoi_trace
from aoi_trace.block import Block, Samples
from aoi_trace.errors import ConfigError, RecordError
from aoi_trace.recorders.mcaplog import schema as sc
from aoi_trace.recorders.mcaplog.writer import McapRecorder

SLOT_NS = 1_000_000


Expected = tuple[str, int, int, int, dict[str, Any]]  # topic, log, publish, sequence, fields


def expected_messages(run: Run) -> list[Expected]:
    """The contract, slot by slot: the order a writer puts messages in the file."""
    out: list[Expected] = []
    mask = (1 << 32) - 1
    for b in run.blocks:
        smp = {int(s): i for i, s in enumerate(b.samples.slot)}
        dep = {int(s): i for i, s in enumerate(b.departures.slot)}
        for i, n in enumerate(b.slot.tolist()):
            t = n * SLOT_NS
            out.append(
                (
                    sc.TOPIC_STATE,
                    t,
                    t,
                    n & mask,
                    {"slot": n, "x": b.x[i].tolist(), "u": b.u[i].tolist()},
                )
            )
            out.append(
                (
                    sc.TOPIC_ESTIMATE,
                    t,
                    t,
                    n & mask,
                    {"slot": n, "x_hat": b.x_hat[i].tolist(), "aoi": int(b.aoi[i])},
                )
            )
            if n in smp:
                j = smp[n]
                s = b.samples
                k = int(s.packet[j])
                out.append(
                    (
                        sc.TOPIC_SAMPLE,
                        t,
                        t,
                        k & mask,
                        {
                            "packet": k,
                            "slot": n,
                            "wait": int(s.wait[j]),
                            "prev_transmission": int(s.prev_transmission[j]),
                        },
                    )
                )
            if n in dep:
                j = dep[n]
                p = b.departures
                k = int(p.packet[j])
                gen = int(p.generated_slot[j])
                out.append(
                    (
                        sc.TOPIC_DEPARTURE,
                        t,
                        gen * SLOT_NS,
                        k & mask,
                        {
                            "packet": k,
                            "generated_slot": gen,
                            "slot": n,
                            "transmission": int(p.transmission[j]),
                        },
                    )
                )
            if run.with_noise:
                assert b.w is not None
                out.append((sc.TOPIC_NOISE, t, t, n & mask, {"slot": n, "w": b.w[i].tolist()}))
    return out


def record(path: Path, run: Run, **kwargs: Any) -> McapRecorder:
    kwargs.setdefault("config", {"seed": 1})
    with McapRecorder(path, d=run.d, q=run.q, with_noise=run.with_noise, **kwargs) as rec:
        for b in run.blocks:
            rec.write(b)
    return rec


def fields_of(decoded: Any) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for f in decoded.DESCRIPTOR.fields:
        value = getattr(decoded, f.name)
        out[f.name] = list(value) if f.is_repeated else int(value)
    return out


def decoded_messages(path: Path, **iter_kwargs: Any) -> Iterator[tuple[Channel, Message, Any]]:
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
        for _schema, channel, message, decoded in reader.iter_decoded_messages(**iter_kwargs):
            yield channel, message, decoded


def as_rows(items: Iterator[tuple[Channel, Message, Any]]) -> list[Expected]:
    return [(ch.topic, m.log_time, m.publish_time, m.sequence, fields_of(dec)) for ch, m, dec in items]


def counts(expected: list[Expected]) -> Counter[str]:
    return Counter(e[0] for e in expected)


# --------------------------------------------------------------------------- (a) decoding
CASES = [
    pytest.param(1, 1, True, "zstd", id="d1q1-noise-zstd"),
    pytest.param(1, 1, False, "lz4", id="d1q1-lz4"),
    pytest.param(2, 3, True, "none", id="d2q3-noise-none"),
    pytest.param(2, 3, False, "zstd", id="d2q3-zstd"),
]


@pytest.mark.parametrize(("d", "q", "with_noise", "compression"), CASES)
def test_indexed_reader_decodes_every_message_exactly(
    tmp_path: Path, d: int, q: int, with_noise: bool, compression: str
) -> None:
    run = make_run([1, 37, 900, 2, 1500, 60], d, q, with_noise=with_noise, seed=d + 10 * q)
    path = tmp_path / "run.mcap"
    rec = record(path, run, compression=compression, chunk_size_bytes=16 << 10)
    assert rec.slots_written == run.slots
    expected = expected_messages(run)

    # Log-time order: ties keep file order, which is the contract's topic order.
    assert as_rows(decoded_messages(path)) == expected
    # File order is the same order.
    assert as_rows(decoded_messages(path, log_time_order=False)) == expected
    # One topic at a time through the chunk indexes.
    got = as_rows(decoded_messages(path, topics=[sc.TOPIC_DEPARTURE]))
    assert got == [e for e in expected if e[0] == sc.TOPIC_DEPARTURE]
    assert counts(expected)[sc.TOPIC_STATE] == run.slots
    assert counts(expected)[sc.TOPIC_SAMPLE] == sum(len(b.samples) for b in run.blocks)
    assert counts(expected)[sc.TOPIC_DEPARTURE] == sum(len(b.departures) for b in run.blocks)


@pytest.mark.parametrize(("d", "q", "with_noise", "compression"), CASES[:3])
def test_streaming_readers_validate_crcs_and_decode(
    tmp_path: Path, d: int, q: int, with_noise: bool, compression: str
) -> None:
    run = make_run([500, 700], d, q, with_noise=with_noise, seed=3)
    path = tmp_path / "run.mcap"
    record(path, run, compression=compression, chunk_size_bytes=8 << 10)
    expected = expected_messages(run)
    with open(path, "rb") as f:
        # The non-seeking reader checks every chunk CRC and the data-section CRC.
        reader = NonSeekingReader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
        rows = [
            (c.topic, m.log_time, m.publish_time, m.sequence, fields_of(dec))
            for _s, c, m, dec in reader.iter_decoded_messages(log_time_order=False)
        ]
    assert rows == expected

    with open(path, "rb") as f:
        records = list(StreamReader(f, validate_crcs=True).records)
    # Schemas and channels come before the first message, outside chunks.
    first_message = next(i for i, r in enumerate(records) if isinstance(r, Message))
    assert sum(isinstance(r, Schema) for r in records[:first_message]) == len(counts(expected))
    assert sum(isinstance(r, Channel) for r in records[:first_message]) == len(counts(expected))
    data_end = next(r for r in records if isinstance(r, DataEnd))
    assert data_end.data_section_crc != 0
    raw = path.read_bytes()
    data_end_at = raw.rindex(b"\x0f" + struct.pack("<Q", 4))  # DataEnd: opcode, length 4
    assert zlib.crc32(raw[:data_end_at]) == data_end.data_section_crc


def test_payload_is_canonical_protobuf(tmp_path: Path) -> None:
    """With every scalar non-zero, protobuf's own serialization gives the writer's bytes."""
    run = make_run([300], 2, 3, with_noise=True, seed=5, first=1)
    path = tmp_path / "run.mcap"
    record(path, run)
    checked = 0
    for _channel, message, decoded in decoded_messages(path):
        scalars = [getattr(decoded, f.name) for f in decoded.DESCRIPTOR.fields if not f.is_repeated]
        if all(scalars):
            assert decoded.SerializeToString() == message.data
            checked += 1
    assert checked > 900


def test_header_schemas_and_channels(tmp_path: Path) -> None:
    run = make_run([10], 2, 1, with_noise=True)
    path = tmp_path / "run.mcap"
    record(path, run)
    with open(path, "rb") as f:
        reader = make_reader(f)
        header = reader.get_header()
        summary = reader.get_summary()
    assert header.profile == ""
    assert header.library == f"aoi-trace/{aoi_trace.__version__}"
    assert summary is not None
    topics = {c.topic: c for c in summary.channels.values()}
    assert list(topics) == list(sc.TOPICS)
    for topic, channel in topics.items():
        assert channel.message_encoding == "protobuf"
        schema = summary.schemas[channel.schema_id]
        assert schema.encoding == "protobuf"
        assert schema.name == sc.TOPIC_SCHEMAS[topic].schema_name
        assert schema.data == sc.schema_data(topic)


# --------------------------------------------------------------------------- (b) summary
def test_summary_statistics_indexes_and_crc(tmp_path: Path) -> None:
    run = make_run([1000, 1, 999], 1, 1, with_noise=True, seed=7, first=5)
    path = tmp_path / "run.mcap"
    record(path, run, chunk_size_bytes=10_000)
    expected = expected_messages(run)
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    stats: Statistics = summary.statistics
    by_topic = {c.topic: cid for cid, c in summary.channels.items()}
    assert {t: stats.channel_message_counts[by_topic[t]] for t in by_topic} == dict(counts(expected))
    assert stats.message_count == len(expected)
    assert stats.message_start_time == 5 * SLOT_NS
    assert stats.message_end_time == (5 + run.slots - 1) * SLOT_NS
    assert stats.chunk_count == len(summary.chunk_indexes) > 1
    assert stats.metadata_count == 1 == len(summary.metadata_indexes)
    assert stats.schema_count == 5 and stats.channel_count == 5
    assert stats.attachment_count == 0

    raw = path.read_bytes()
    # Footer: opcode, length 20, summary_start, summary_offset_start, summary_crc; then magic.
    footer_at = len(raw) - 8 - (1 + 8 + 20)
    _op, _len, summary_start, summary_offset_start, summary_crc = struct.unpack(
        "<BQQQI", raw[footer_at : footer_at + 29]
    )
    assert summary_start > 0 and summary_offset_start > summary_start
    assert summary_crc == zlib.crc32(raw[summary_start : footer_at + 1 + 8 + 16])

    # Each chunk index points at its chunk and at MessageIndex records that match the chunk.
    for ci in summary.chunk_indexes:
        assert raw[ci.chunk_start_offset] == 0x06
        with open(path, "rb") as f:
            f.seek(ci.chunk_start_offset)
            recs = list(StreamReader(f, skip_magic=True, emit_chunks=True).records)
        chunk = recs[0]
        assert isinstance(chunk, Chunk)
        assert ci.chunk_length == 9 + 8 + 8 + 8 + 4 + 4 + len(chunk.compression) + 8 + len(chunk.data)
        data = decompress(chunk)
        assert zlib.crc32(data) == chunk.uncompressed_crc != 0
        positions = message_positions(data)
        indexes = [r for r in recs[1:] if isinstance(r, MessageIndex)][: len(positions)]
        assert {mi.channel_id: mi.records for mi in indexes} == positions
        assert set(ci.message_index_offsets) == set(positions)
        for cid, offset in ci.message_index_offsets.items():
            assert raw[offset] == 0x07
            assert struct.unpack("<H", raw[offset + 9 : offset + 11])[0] == cid
        assert ci.message_start_time == chunk.message_start_time
        assert ci.message_end_time == chunk.message_end_time
        assert ci.uncompressed_size == len(data) == chunk.uncompressed_size


def decompress(chunk: Chunk) -> bytes:
    if chunk.compression == "zstd":
        return zstandard.ZstdDecompressor().decompress(chunk.data)
    if chunk.compression == "lz4":
        return lz4.frame.decompress(chunk.data)
    assert chunk.compression == ""
    return chunk.data


def message_positions(data: bytes) -> dict[int, list[tuple[int, int]]]:
    """(log_time, offset) of every Message record in a chunk's records, by channel."""
    out: dict[int, list[tuple[int, int]]] = {}
    pos = 0
    while pos < len(data):
        opcode, length = struct.unpack_from("<BQ", data, pos)
        if opcode == 0x05:
            cid, _seq, log_time = struct.unpack_from("<HIQ", data, pos + 9)
            out.setdefault(cid, []).append((log_time, pos))
        pos += 9 + length
    assert pos == len(data)
    return out


def chunk_slots(path: Path) -> list[tuple[Chunk, list[tuple[int, int, int]]]]:
    """Every chunk with its (channel_id, log_time slot, record size) in file order."""
    out = []
    with open(path, "rb") as f:
        for r in StreamReader(f, emit_chunks=True).records:
            if isinstance(r, Chunk):
                data = decompress(r)
                msgs = []
                pos = 0
                while pos < len(data):
                    opcode, length = struct.unpack_from("<BQ", data, pos)
                    assert opcode == 0x05
                    cid, _seq, log_time = struct.unpack_from("<HIQ", data, pos + 9)
                    msgs.append((cid, log_time // SLOT_NS, 9 + length))
                    pos += 9 + length
                out.append((r, msgs))
    return out


# --------------------------------------------------------------------------- (c) compression
@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_every_compression_reads_back(tmp_path: Path, compression: str) -> None:
    run = make_run([2000, 3000], 1, 1, with_noise=True, seed=11)
    path = tmp_path / "run.mcap"
    record(path, run, compression=compression)
    assert as_rows(decoded_messages(path)) == expected_messages(run)
    names = {c.compression for c, _ in chunk_slots(path)}
    assert names == {{"zstd": "zstd", "lz4": "lz4", "none": ""}[compression]}


# --------------------------------------------------------------------------- (d) determinism
def test_same_input_gives_identical_bytes(tmp_path: Path) -> None:
    run = make_run([100, 5000, 3], 2, 3, with_noise=True, seed=2)
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    record(a, run, config={"seed": 2, "A": [[1.0, 0.0], [0.0, 1.0]]})
    # Different block boundaries, same slots: still the same file.
    whole = make_run([5103], 2, 3, with_noise=True, seed=2)
    record(b, whole, config={"seed": 2, "A": [[1.0, 0.0], [0.0, 1.0]]})
    assert a.read_bytes() == b.read_bytes()


# --------------------------------------------------------------------------- (e) chunking
def test_chunks_have_the_requested_size_and_whole_slots(tmp_path: Path) -> None:
    run = make_run([3, 400, 1, 1, 1200, 77], 2, 3, with_noise=True, seed=4)
    path = tmp_path / "run.mcap"
    target = 2048
    record(path, run, chunk_size_bytes=target)
    chunks = chunk_slots(path)
    assert len(chunks) > 50
    per_slot = {1, 2, 5}  # state, estimate, noise channel ids
    next_slot = 0
    for i, (chunk, msgs) in enumerate(chunks):
        slots = sorted({s for cid, s, _ in msgs if cid in per_slot})
        # Whole, contiguous slots, continuing from the previous chunk.
        assert slots == list(range(next_slot, next_slot + len(slots)))
        assert Counter(s for cid, s, _ in msgs if cid in per_slot) == {s: 3 for s in slots}
        assert all(slots[0] <= s <= slots[-1] for _, s, _ in msgs)
        next_slot = slots[-1] + 1
        assert chunk.message_start_time == slots[0] * SLOT_NS
        assert chunk.message_end_time == slots[-1] * SLOT_NS
        # Closed at the first slot boundary at or past the target.
        last_slot_bytes = sum(size for _, s, size in msgs if s == slots[-1])
        if i < len(chunks) - 1:
            assert target <= chunk.uncompressed_size < target + last_slot_bytes
        else:
            assert chunk.uncompressed_size < target + last_slot_bytes
    assert next_slot == run.slots
    assert as_rows(decoded_messages(path)) == expected_messages(run)


def test_default_chunks_are_about_one_mebibyte(tmp_path: Path) -> None:
    run = make_run([20_000, 20_000], 1, 1, with_noise=True, seed=9)
    path = tmp_path / "run.mcap"
    record(path, run)
    sizes = [c.uncompressed_size for c, _ in chunk_slots(path)]
    assert len(sizes) >= 5
    assert all((1 << 20) <= s < (1 << 20) + 200 for s in sizes[:-1])


def test_many_small_blocks_share_a_chunk(tmp_path: Path) -> None:
    run = make_run([7] * 300, 1, 2, with_noise=False, seed=8)
    path = tmp_path / "run.mcap"
    record(path, run, chunk_size_bytes=50_000)
    chunks = chunk_slots(path)
    assert 1 < len(chunks) < 10
    assert as_rows(decoded_messages(path)) == expected_messages(run)


# --------------------------------------------------------------------------- (f) overwrite
def test_existing_file_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    path.write_bytes(b"keep me")
    with pytest.raises(RecordError, match="already exists") as info:
        McapRecorder(path, config={}, d=1, q=1, with_noise=False)
    assert str(path) in str(info.value)
    assert path.read_bytes() == b"keep me"

    run = make_run([50], 1, 1, with_noise=False)
    record(path, run, overwrite=True)
    assert as_rows(decoded_messages(path)) == expected_messages(run)


# --------------------------------------------------------------------------- (g) errors
@pytest.mark.parametrize("error", [RuntimeError, KeyboardInterrupt])
def test_exception_inside_with_keeps_a_valid_file(tmp_path: Path, error: type[BaseException]) -> None:
    run = make_run([300, 450, 250], 2, 3, with_noise=True, seed=6)
    path = tmp_path / "run.mcap"
    with pytest.raises(error):
        with McapRecorder(path, config={}, d=2, q=3, with_noise=True, chunk_size_bytes=20_000) as rec:
            rec.write(run.blocks[0])
            rec.write(run.blocks[1])
            raise error("stop")
    assert rec.finished and rec.slots_written == 750
    kept = Run(run.blocks[:2], 2, 3, True)
    assert as_rows(decoded_messages(path)) == expected_messages(kept)
    with open(path, "rb") as f:  # the whole file, CRCs included
        assert sum(1 for _ in NonSeekingReader(f, validate_crcs=True).iter_messages()) > 0


def test_nothing_written_is_still_a_valid_file(tmp_path: Path) -> None:
    path = tmp_path / "empty.mcap"
    with McapRecorder(path, config={"seed": 0}, d=1, q=1, with_noise=False) as rec:
        pass
    assert rec.slots_written == 0
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.message_count == 0
        assert list(reader.iter_messages()) == []
        assert [m.name for m in reader.iter_metadata()] == [sc.CONFIG_METADATA_NAME]


def test_block_validation(tmp_path: Path) -> None:
    run = make_run([20, 20, 20], 2, 1, with_noise=True, seed=1)
    b0, b1, b2 = run.blocks
    path = tmp_path / "run.mcap"
    with McapRecorder(path, config={}, d=2, q=1, with_noise=True) as rec:
        rec.write(b0)
        with pytest.raises(ConfigError, match="block starts at slot 40"):
            rec.write(b2)
        with pytest.raises(ConfigError, match=r"block.x must have shape \(20, 2\)"):
            rec.write(_replace(b1, x=b1.x[:, :1]))
        with pytest.raises(ConfigError, match="block.u"):
            rec.write(_replace(b1, u=np.zeros((20, 2))))
        with pytest.raises(ConfigError, match="with_noise"):
            rec.write(_replace(b1, w=None))
        with pytest.raises(ConfigError, match="not contiguous"):
            rec.write(_replace(b1, slot=b1.slot[[0, *range(2, 20), 19]]))
        with pytest.raises(ConfigError, match="aoi"):
            rec.write(_replace(b1, aoi=-b1.aoi - 1))
        bad = Samples(
            packet=np.array([1]),
            slot=np.array([5]),
            wait=np.array([0]),
            prev_transmission=np.array([0]),
        )
        with pytest.raises(ConfigError, match="outside the block"):
            rec.write(_replace(b1, samples=bad))
        # A refused block changes nothing: the right one still goes in.
        rec.write(b1)
        rec.write(b2)
    assert rec.slots_written == 60
    assert as_rows(decoded_messages(path)) == expected_messages(run)
    with pytest.raises(RecordError, match="finished"):
        rec.write(b2)


def _replace(block: Block, **changes: Any) -> Block:
    fields = {f: getattr(block, f) for f in block.__dataclass_fields__}
    fields.update(changes)
    return Block(**fields)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"d": 0}, "d must be"),
        ({"q": -1}, "q must be"),
        ({"slot_ns": 0}, "slot_ns"),
        ({"compression": "gzip"}, "compression"),
        ({"chunk_size_bytes": 0}, "chunk_size_bytes"),
        ({"config": {"A": object()}}, "'A' cannot be stored as JSON"),
        ({"config": {"x": float("nan")}}, "'x'"),
    ],
)
def test_bad_parameters_create_no_file(tmp_path: Path, kwargs: dict, match: str) -> None:
    path = tmp_path / "run.mcap"
    args: dict[str, Any] = {"config": {}, "d": 1, "q": 1, "with_noise": False} | kwargs
    with pytest.raises(ConfigError, match=match):
        McapRecorder(path, **args)
    assert not path.exists()


def test_unwritable_path_is_a_record_error(tmp_path: Path) -> None:
    path = tmp_path / "no-such-dir" / "run.mcap"
    with pytest.raises(RecordError, match="cannot create") as info:
        McapRecorder(path, config={}, d=1, q=1, with_noise=False)
    assert str(path) in str(info.value)


def test_file_size_limit_keeps_the_chunks_written_before(tmp_path: Path) -> None:
    """A write that hits RLIMIT_FSIZE (EFBIG) is a RecordError; the file stays readable.

    20,000 slots (about 2.4 MB) in 64 KiB chunks under a 300 kB limit: the limit falls inside the
    fifth chunk or so, so several whole chunks are kept before the failed write."""
    pytest.importorskip("resource")
    path = tmp_path / "limited.mcap"
    script = textwrap.dedent(
        f"""
        import resource, sys
        sys.path.insert(0, {str(Path(__file__).resolve().parents[2])!r})
        from logs import make_run
        from aoi_trace.errors import RecordError
        from aoi_trace.recorders.mcaplog.writer import McapRecorder
        run = make_run([4_000] * 5, 1, 1, with_noise=True, seed=3)
        resource.setrlimit(resource.RLIMIT_FSIZE, (300_000, 300_000))
        rec = McapRecorder({str(path)!r}, config={{}}, d=1, q=1, with_noise=True, chunk_size_bytes=1 << 16)
        try:
            with rec:
                for b in run.blocks:
                    rec.write(b)
        except RecordError as exc:
            print("RecordError:", exc)
            print("slots:", rec.slots_written)
        """
    )
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120, check=True)
    lines = dict(line.split(": ", 1) for line in proc.stdout.splitlines())
    assert str(path) in lines["RecordError"]
    slots = int(lines["slots"])
    assert 0 < slots < 20_000
    rows = as_rows(decoded_messages(path))
    assert counts(rows)[sc.TOPIC_STATE] == slots
    full = expected_messages(make_run([4_000] * 5, 1, 1, with_noise=True, seed=3))
    assert rows == full[: len(rows)]


# --------------------------------------------------------------------------- (h) metadata
def test_config_metadata_round_trips_as_json(tmp_path: Path) -> None:
    config = {
        "A": [[1.05, 0.1], [0.0, 0.9]],
        "B": np.array([[0.0], [1.0]]),
        "Sigma": [[1.0, 0.0], [0.0, 1.0]],
        "K": np.array([[0.5, 0.25]]),
        "channel": "geometric:p=0.1",
        "policy": "meas",
        "max_wait": np.int64(10),
        "seed": 12345,
        "slots": 40,
        "slot_ns": SLOT_NS,
        "tool": {"name": "aoi-trace", "version": aoi_trace.__version__},
    }
    run = make_run([40], 2, 1, with_noise=False)
    path = tmp_path / "run.mcap"
    record(path, run, config=config)
    with open(path, "rb") as f:
        reader = make_reader(f)
        metadata = list(reader.iter_metadata())
    assert [m.name for m in metadata] == ["aoi_trace.config"]
    values = {k: json.loads(v) for k, v in metadata[0].metadata.items()}
    assert values == {k: (v.tolist() if isinstance(v, np.ndarray | np.generic) else v) for k, v in config.items()}
    assert list(values) == list(config)  # insertion order kept
    with open(path, "rb") as f:  # exactly one Metadata record in the file
        assert sum(isinstance(r, Metadata) for r in StreamReader(f).records) == 1


def test_rerun_mcap_importer_keeps_the_values(tmp_path: Path) -> None:
    rerun = Path(sys.executable).parent / "rerun"
    if not rerun.exists():
        pytest.skip("the rerun console script (rerun-sdk) is not installed beside python")
    chunk_mod = pytest.importorskip("rerun.chunk")
    run = make_run([400, 600], 2, 3, with_noise=True, seed=13)
    path = tmp_path / "run.mcap"
    record(path, run, chunk_size_bytes=8 << 10)
    rrd = tmp_path / "run.rrd"
    env = rerun_env(tmp_path / "home")
    subprocess.run([str(rerun), "analytics", "disable"], env=env, capture_output=True, timeout=60, check=False)
    proc = subprocess.run(
        [
            str(rerun),
            "mcap",
            "convert",
            str(path),
            "-o",
            str(rrd),
            "--application-id",
            "aoi-trace-test",
        ],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    assert rrd.stat().st_size > 0

    got: dict[str, list[tuple[int, int, dict[str, Any]]]] = {}
    for chunk in chunk_mod.RrdReader(rrd).stream():
        batch = chunk.to_record_batch()
        column = next((n for n in batch.schema.names if n.endswith(":message")), None)
        if column is None:
            continue
        log = batch.column("message_log_time").cast("int64").to_pylist()
        pub = batch.column("message_publish_time").cast("int64").to_pylist()
        for t, p, cell in zip(log, pub, batch.column(column).to_pylist(), strict=True):
            (value,) = cell
            got.setdefault(chunk.entity_path, []).append((t, p, value))
    expected: dict[str, list[tuple[int, int, dict[str, Any]]]] = {}
    for topic, t, p, _seq, fields in expected_messages(run):
        expected.setdefault(topic, []).append((t, p, fields))
    assert set(got) == set(expected)
    for topic in expected:
        assert sorted(got[topic], key=lambda r: r[0]) == expected[topic], topic


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_node_mcap_core_reader(tmp_path: Path, compression: str) -> None:
    reason = node_reader_ready()
    if reason:
        pytest.skip(reason)
    run = make_run([250, 500, 250], 2, 3, with_noise=True, seed=21)
    config = {"seed": 21, "A": [[1.0, 0.0], [0.0, 1.0]], "policy": "meas"}
    path = tmp_path / "run.mcap"
    record(path, run, config=config, compression=compression, chunk_size_bytes=8 << 10)
    proc = subprocess.run(
        ["node", str(JS_DIR / "read_mcap.mjs"), str(path), "--all"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    expected = expected_messages(run)
    want = dict(counts(expected))
    assert out["topics"] == want
    assert out["stream_topics"] == want
    assert out["header"] == {"profile": "", "library": f"aoi-trace/{aoi_trace.__version__}"}
    assert out["data_section_crc"] != 0
    stats = out["statistics"]
    assert {k: int(v) for k, v in stats["channel_message_counts"].items()} == want
    assert int(stats["message_count"]) == len(expected)
    assert stats["chunk_count"] == out["chunk_count"] > 1
    assert out["metadata"] == {"aoi_trace.config": {k: json.dumps(v, sort_keys=True) for k, v in config.items()}}
    for topic in want:
        rows = [
            (
                int(m.pop("log_time")),
                int(m.pop("publish_time")),
                m.pop("sequence"),
                {k: (v if isinstance(v, list) else int(v)) for k, v in m.items()},
            )
            for m in out["messages"][topic]
        ]
        assert rows == [(t, p, s, f) for tp, t, p, s, f in expected if tp == topic], topic


def test_interrupt_in_the_middle_of_a_block_loses_nothing_accepted(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Ctrl-C while a chunk is being compressed: finish still writes every accepted slot."""
    run = make_run([100, 5000], 1, 1, with_noise=False, seed=17)
    path = tmp_path / "run.mcap"
    real = McapRecorder._reap_oldest
    calls = []

    def reap_oldest(self: McapRecorder) -> None:
        calls.append(1)
        if len(calls) == 4:
            raise KeyboardInterrupt
        real(self)

    monkeypatch.setattr(McapRecorder, "_reap_oldest", reap_oldest)
    with pytest.raises(KeyboardInterrupt):
        with McapRecorder(path, config={}, d=1, q=1, with_noise=False, chunk_size_bytes=20_000) as rec:
            for b in run.blocks:
                rec.write(b)
    assert 100 < rec.slots_written < run.slots
    rows = as_rows(decoded_messages(path))
    assert counts(rows)[sc.TOPIC_STATE] == rec.slots_written
    assert rows == expected_messages(run)[: len(rows)]


@pytest.mark.parametrize(
    ("step", "fails_on", "error"),
    [
        # a chunk that cannot be compressed (on the compressing threads)
        ("compress_chunk", 5, MemoryError("no room to compress")),
        # an error while the writer thread writes a chunk: the chunks queued behind it never reach the file
        ("message_index_records", 3, ValueError("no index for this one")),
    ],
)
def test_a_chunk_that_fails_ends_the_file_after_the_chunks_before_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, step: str, fails_on: int, error: Exception
) -> None:
    from aoi_trace.recorders.mcaplog import writer as mcap_writer

    run = make_run([100, 5000], 1, 1, with_noise=False, seed=18)
    path = tmp_path / "run.mcap"
    real = getattr(mcap_writer, step)
    calls = []

    def failing(*args: Any) -> Any:
        calls.append(1)
        if len(calls) == fails_on:
            raise error
        return real(*args)

    monkeypatch.setattr(mcap_writer, step, failing)
    with pytest.raises(type(error), match=str(error)):
        with McapRecorder(path, config={}, d=1, q=1, with_noise=False, chunk_size_bytes=20_000) as rec:
            for b in run.blocks:
                rec.write(b)
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and len(summary.chunk_indexes) == fails_on - 1
    rows = as_rows(decoded_messages(path))
    assert counts(rows)[sc.TOPIC_STATE] == rec.slots_written > 0
    assert rows == expected_messages(run)[: len(rows)]


def test_sequence_wraps_modulo_2_to_the_32(tmp_path: Path) -> None:
    first = (1 << 32) - 20
    run = make_run([15, 25], 1, 1, with_noise=True, seed=19, first=first)
    path = tmp_path / "run.mcap"
    record(path, run, chunk_size_bytes=1000)
    rows = as_rows(decoded_messages(path))
    assert rows == expected_messages(run)
    states = [r for r in rows if r[0] == sc.TOPIC_STATE]
    assert [r[3] for r in states] == [n & 0xFFFFFFFF for n in range(first, first + 40)]
    assert states[-1][4]["slot"] == first + 39 and states[-1][1] == (first + 39) * SLOT_NS
