"""The MCAP reader (issue 4): recorder logs on the fast path, other writers' logs on the general path,
and every kind of damaged input as one LogError sentence.

The reference data is the simulator's blocks: what the reader gives back must be bit-identical.
Logs from "other writers" are written here with the plain ``mcap`` Writer, one message at a time,
with other chunk sizes, compressions, channel orders, shuffled messages, other protobuf field
types and JSON encoding.
"""

from __future__ import annotations

import json
import re
import struct
import sys
import tracemalloc
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from google.protobuf import descriptor_pb2
from logs import (
    SAMPLE_LOGS,
    SLOT_NS,
    assert_blocks_equal,
    chunk_offsets,
    complete_chunks,
    json_config,
    one_sentence,
    patched,
    plain_log,
    prefix,
    read_all,
    run_config,
    sim_blocks,
    small_chunk_log,
    write_other,
)
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from aoi_trace.block import Block
from aoi_trace.commands.cli import main
from aoi_trace.commands.record import record
from aoi_trace.config import RunConfig
from aoi_trace.errors import ConfigError, LogError
from aoi_trace.recorders.mcaplog import schema as sc
from aoi_trace.recorders.mcaplog.doctor import check, recover
from aoi_trace.recorders.mcaplog.reader import open_log
from aoi_trace.simulator import concat_blocks, simulate


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[tuple[int, bool], Path]:
    """Recorder logs of 40,000 slots (several 1 MiB chunks), d = 1 and 2, with and without noise."""
    out = {}
    tmp = tmp_path_factory.mktemp("recorded")
    for d in (1, 2):
        for noise in (True, False):
            path = tmp / f"d{d}_{'noise' if noise else 'plain'}.mcap"
            record(
                run_config(d),
                out=path,
                slots=40_000,
                seed=7,
                with_noise=noise,
                blocks=iter(sim_blocks(d, noise, 40_000, 6_000)),
            )
            out[(d, noise)] = path
    return out


# --------------------------------------------------------------------------- (a) recorder logs
@pytest.mark.parametrize("d", [1, 2])
@pytest.mark.parametrize("noise", [True, False])
def test_recorder_log_gives_back_the_simulator_blocks(logs: dict[tuple[int, bool], Path], d: int, noise: bool) -> None:
    path = logs[(d, noise)]
    want = sim_blocks(d, noise, 40_000, 6_000)
    with open_log(path) as log:
        assert log.fast_path
        assert (log.d, log.q, log.has_noise, log.slots) == (d, 1, noise, 40_000)
        assert log.warnings == []
        assert log.config is not None and log.config["slots"] == 40_000 and log.config["seed"] == 7
        assert np.array_equal(np.array(log.config["A"]), run_config(d).system.A)
        got = list(log.blocks(6_000))
        assert len(got) == len(want)
        for g, w in zip(got, want, strict=True):
            assert_blocks_equal(g, w)
        # the natural blocks (one per chunk) concatenate to the same
        natural = list(log.blocks())
        assert len(natural) > 3 and all(len(b) > 0 for b in natural)
        assert_blocks_equal(concat_blocks(natural), concat_blocks(list(want)))
    # the general path on the same file agrees
    with open_log(path, fast=False) as log:
        assert not log.fast_path
        assert_blocks_equal(concat_blocks(list(log.blocks(7_777))), concat_blocks(list(want)))


@pytest.mark.parametrize("compression", ["lz4", "none"])
def test_recorder_compressions(tmp_path: Path, compression: str) -> None:
    path = small_chunk_log(tmp_path / "c.mcap", d=2, slots=3_000, compression=compression)
    with open_log(path) as log:
        assert log.fast_path and log.slots == 3_000
        assert_blocks_equal(concat_blocks(list(log.blocks())), concat_blocks(list(sim_blocks(2, True, 3_000, 1_000))))


def test_recorder_log_with_16_dimensions(tmp_path: Path) -> None:
    # 16 doubles take 128 bytes: the packed-field length varint is two bytes long
    cfg = RunConfig.build({"A": json.dumps((0.9 * np.eye(16)).tolist()), "policy": "zero-wait"})
    path = tmp_path / "d16.mcap"
    record(cfg, out=path, slots=2_000, seed=1)
    with open_log(path) as log:
        assert log.fast_path and (log.d, log.q) == (16, 16)
        got = concat_blocks(list(log.blocks()))
    assert_blocks_equal(got, concat_blocks(list(simulate(cfg, slots=2_000, seed=1))))
    assert_blocks_equal(read_all(path, fast=False), got)


def test_block_boundaries_and_sizes(logs: dict[tuple[int, bool], Path]) -> None:
    with open_log(logs[(1, True)]) as log:
        blocks = list(log.blocks(4_096))
    assert [len(b) for b in blocks] == [4_096] * 9 + [40_000 - 9 * 4_096]
    for a, b in zip(blocks, blocks[1:], strict=False):
        assert a.end_slot == b.first_slot
    for b in blocks:
        for col in (b.samples.slot, b.departures.slot):
            assert col.size == 0 or (col.min() >= b.first_slot and col.max() < b.end_slot)
    with open_log(logs[(1, True)]) as log:
        with pytest.raises(ConfigError):
            next(log.blocks(0))
    with pytest.raises(LogError, match="closed"):
        log.blocks()


def test_blocks_can_be_read_again_after_changing_them(tmp_path: Path, logs: dict[tuple[int, bool], Path]) -> None:
    cut = tmp_path / "cut.mcap"
    data = logs[(1, True)].read_bytes()
    cut.write_bytes(data[: len(data) * 2 // 3])  # its torn last chunk is decoded at open
    for path, fast in ((logs[(1, True)], False), (cut, True)):
        with open_log(path, fast=fast) as log:
            first = concat_blocks(list(log.blocks()))
            for b in log.blocks():
                b.x[:] = 0.0
                b.samples.slot[:] = -1
            assert_blocks_equal(concat_blocks(list(log.blocks())), first)


def test_fast_path_memory_is_bounded_by_chunks(tmp_path: Path) -> None:
    # 200,000 slots: about 20 MB of file and 34 MB of records; reading holds a few chunks only.
    path = tmp_path / "long.mcap"
    record(run_config(1), out=path, slots=200_000, seed=3)
    tracemalloc.start()
    try:
        with open_log(path) as log:
            n = 0
            for b in log.blocks():
                n += len(b)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert n == 200_000
    assert peak < 16e6, f"peak {peak / 1e6:.1f} MB"


# --------------------------------------------------------------------------- (b) other writers
@pytest.mark.parametrize(
    "kw",
    [
        {"encoding": "protobuf", "schema": "ours", "compression": CompressionType.LZ4, "shuffle": 97},
        {"encoding": "protobuf", "schema": "variant", "compression": CompressionType.ZSTD, "shuffle": 31},
        {"encoding": "json", "compression": CompressionType.NONE, "shuffle": 53},
        {"encoding": "json", "compression": CompressionType.LZ4, "chunk_size": 1 << 20},
        {"encoding": "protobuf", "schema": "variant", "chunked": False, "shuffle": 7},
        {"encoding": "protobuf", "schema": "ours", "library": "aoi-trace/0.0.0", "shuffle": 11},
    ],
    ids=["pb-lz4-shuffled", "pb-int64-zstd", "json-none", "json-big-chunks", "pb-unchunked", "claims-our-library"],
)
@pytest.mark.parametrize("d,noise", [(1, True), (2, False)])
def test_other_writers_give_identical_blocks(tmp_path: Path, kw: dict[str, Any], d: int, noise: bool) -> None:
    want = concat_blocks(list(sim_blocks(d, noise, 3_000, 1_000)))
    path = write_other(tmp_path / "other.mcap", want, config=json_config(d, 3_000), **kw)
    with open_log(path) as log:
        assert not log.fast_path
        assert (log.d, log.q, log.has_noise, log.slots) == (d, 1, noise, 3_000)
        assert log.warnings == []
        assert log.config is not None and log.config["policy"] == run_config(d).policy.spec
        blocks = list(log.blocks(1_234))
    assert [len(b) for b in blocks] == [1_234, 1_234, 532]
    assert_blocks_equal(concat_blocks(blocks), want)


def test_general_path_logs_starting_late_and_without_config(tmp_path: Path) -> None:
    want = concat_blocks(list(sim_blocks(1, True, 3_000, 1_000)))
    path = write_other(tmp_path / "late.mcap", _shifted(want, 10_000), config=None, shuffle=5)
    with open_log(path) as log:
        assert log.config is None
        got = concat_blocks(list(log.blocks()))
    assert_blocks_equal(got, _shifted(want, 10_000))


def _shifted(block: Block, by: int) -> Block:
    s, p = block.samples, block.departures
    return Block(
        slot=block.slot + by,
        x=block.x,
        u=block.u,
        x_hat=block.x_hat,
        aoi=block.aoi,
        w=block.w,
        samples=type(s)(packet=s.packet, slot=s.slot + by, wait=s.wait, prev_transmission=s.prev_transmission),
        departures=type(p)(
            packet=p.packet, generated_slot=p.generated_slot + by, slot=p.slot + by, transmission=p.transmission
        ),
    )


def test_missing_event_channel_is_an_empty_table_with_a_warning(tmp_path: Path) -> None:
    want = concat_blocks(list(sim_blocks(1, False, 2_000, 1_000)))
    path = write_other(tmp_path / "nodep.mcap", want, drop_topics=(sc.TOPIC_DEPARTURE,))
    with open_log(path) as log:
        got = concat_blocks(list(log.blocks()))
        assert any("/channel/departure" in w for w in log.warnings)
    assert len(got.departures) == 0 and len(got.samples) == len(want.samples)


def test_config_values_that_are_not_json_are_kept_with_a_warning(tmp_path: Path) -> None:
    want = concat_blocks(list(sim_blocks(1, False, 500, 500)))
    path = write_other(tmp_path / "cfg.mcap", want, config={"channel": "geometric:p=0.1", "max_wait": "200"})
    with open_log(path) as log:
        assert log.config == {"channel": "geometric:p=0.1", "max_wait": 200}
        assert any("'channel' is not JSON" in w for w in log.warnings)


HOSTILE_CONFIG = {  # JSON text, as the Metadata record holds it; every value wrong in its own way
    "A": "[[1, 2]]",
    "B": '"x"',
    "Sigma": "[[-1]]",
    "K": '{"a": 1}',
    "slot_ns": "1e308",
    "seed": "-1",
    "slots": "true",
    "max_wait": "[]",
    "channel": "5",
    "policy": "null",
}


def test_config_values_a_consumer_would_misread_are_dropped_with_a_note(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Before, analyze and view fed a logged Σ of [[-1]] or {"a": 1} to numpy (a traceback), view an
    slot_ns of 1e308 to int(), replay a seed of -1 to numpy's SeedSequence."""
    from aoi_trace.commands.cli import main

    want = concat_blocks(list(sim_blocks(1, False, 500, 500)))
    path = write_other(tmp_path / "hostile.mcap", want, config=HOSTILE_CONFIG)
    with open_log(path) as log:
        assert log.config == {}
        for key in HOSTILE_CONFIG:
            assert sum(f"value {key!r}" in w and "it is ignored" in w for w in log.warnings) == 1, key
        assert_blocks_equal(concat_blocks(list(log.blocks())), want)  # the data are read all the same
    capsys.readouterr()
    for argv in (
        ["analyze", str(path)],
        ["view", str(path), "--save", str(tmp_path / "v.rrd")],
        ["replay", str(path), "--policy", "zero-wait", "-o", str(tmp_path / "r.mcap")],
        ["compare", str(path), str(path)],
        ["info", "--check", str(path)],
    ):
        code = main(argv)
        err = capsys.readouterr().err
        errors = [line for line in err.splitlines() if ": error: " in line]
        assert code in (0, 1, 2) and "Traceback" not in err and len(errors) <= 1, (argv[0], err)
        assert code != 2 or errors, (argv[0], err)


def test_scalar_config_matrices_read_as_1x1(tmp_path: Path) -> None:
    """A writer that logs A = 0.9 (a number, not [[0.9]]): consumers get the matrix, and f(Δ) uses it."""
    from aoi_trace.analysis.report import analyze_log

    want = concat_blocks(list(sim_blocks(1, False, 500, 500)))
    path = write_other(tmp_path / "scalar.mcap", want, config={"A": "0.9", "Sigma": "1"})
    with open_log(path) as log:
        assert log.config == {"A": [[0.9]], "Sigma": [[1.0]]}
    row = analyze_log(path).to_json()
    f = 10 * (1 - 0.81 ** want.aoi) / 1.9  # f(Δ) = Σ_{i<Δ} 0.81^i
    assert row["ef_delta_empirical"]["mean"] == pytest.approx(float(np.mean(f)), rel=1e-12)
    assert not any("taken as Δ" in w for w in row["warnings"])


# --------------------------------------------------------------------------- (c) bad input
def test_not_mcap_empty_and_missing_files(tmp_path: Path) -> None:
    bad = tmp_path / "notes.txt"
    bad.write_bytes(b"slot,x\n0,1.0\n" * 10)
    with pytest.raises(LogError, match=r"not an MCAP file \(bad magic"):
        open_log(bad)
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    with pytest.raises(LogError, match="is empty"):
        open_log(empty)
    with pytest.raises(LogError, match="cannot open"):
        open_log(tmp_path / "nope.mcap")
    with pytest.raises(LogError, match="cannot open|cannot read"):
        open_log(tmp_path)
    short = tmp_path / "short.mcap"
    short.write_bytes(b"\x89MCA")
    with pytest.raises(LogError, match="truncated inside the MCAP magic"):
        open_log(short)
    headless = tmp_path / "headless.mcap"
    headless.write_bytes(b"\x89MCAP0\r\n" + struct.pack("<BQ", 0x0F, 4) + bytes(4) + b"\x89MCAP0\r\n")
    with pytest.raises(LogError, match="first record is not a Header"):
        open_log(headless)


def test_absurd_lengths_are_errors_not_memory_errors(tmp_path: Path) -> None:
    src = small_chunk_log(tmp_path / "src.mcap", slots=1_000)
    start, end = chunk_offsets(src)[0]
    chunk_len = struct.unpack_from("<Q", src.read_bytes(), start + 1)[0]
    huge = struct.pack("<Q", 2**63)
    cases = {
        "record length": (start + 1, huge, r"claims 9223372036854775808 bytes"),
        "uncompressed size": (start + 9 + 16, struct.pack("<Q", 2**62), "absurd uncompressed size"),
        "compression name": (start + 9 + 28, struct.pack("<I", 2**32 - 1), "compression name"),
        "records length": (start + 9 + 32 + 4, huge, "records claim"),
        "message index": (start + 9 + chunk_len + 9 + 2, struct.pack("<I", 2**32 - 16), "MessageIndex"),
    }
    for what, (at, value, message) in cases.items():
        path = patched(src, tmp_path / "bad.mcap", at, value)
        with pytest.raises(LogError, match=message):
            with open_log(path) as log:
                list(log.blocks())
        # the same damage in a file without its footer: the walk stops there, nothing before it
        if what != "message index":
            path = patched(src, tmp_path / "bad.mcap", at, value, cut=end + 100)
            with pytest.raises(LogError, match="truncated"):
                open_log(path)


def test_chunk_crc_mismatch_names_the_chunk(tmp_path: Path, logs: dict[tuple[int, bool], Path]) -> None:
    src = logs[(1, True)]
    start, _ = chunk_offsets(src)[2]
    crc_at = start + 9 + 24
    stored = struct.unpack_from("<I", src.read_bytes(), crc_at)[0]
    path = patched(src, tmp_path / "crc.mcap", crc_at, struct.pack("<I", stored ^ 0x5A5A))
    with pytest.raises(LogError, match=rf"chunk 2 \(at byte {start}\) fails its CRC check"):
        with open_log(path) as log:
            list(log.blocks())
    assert_blocks_equal(read_all(path, validate_crc=False), read_all(src))
    with pytest.raises(LogError, match=rf"chunk 2 \(at byte {start}\) fails its CRC check"):
        open_log(path, fast=False)


def test_corrupt_value_is_caught_by_the_crc_or_read_when_asked(tmp_path: Path) -> None:
    src = small_chunk_log(tmp_path / "plain.mcap", slots=1_000, compression="none")
    start, _ = chunk_offsets(src)[0]
    # chunk 0 holds slot 0's state message first: x[0] is at byte 42 of its record
    x_at = start + 9 + 8 + 8 + 8 + 4 + 4 + 8 + 42
    data = src.read_bytes()
    path = patched(src, tmp_path / "flip.mcap", x_at + 7, bytes([data[x_at + 7] ^ 0x40]))
    with pytest.raises(LogError, match="chunk 0 .* fails its CRC check"):
        with open_log(path) as log:
            list(log.blocks())
    got, want = read_all(path, validate_crc=False), read_all(src)
    assert got.x[0, 0] != want.x[0, 0] and np.array_equal(got.x[1:], want.x[1:])
    assert np.array_equal(got.u, want.u) and np.array_equal(got.w, want.w)


def test_missing_required_topic_and_bad_schema(tmp_path: Path) -> None:
    block = concat_blocks(list(sim_blocks(1, True, 300, 300)))
    path = write_other(tmp_path / "noest.mcap", block, drop_topics=(sc.TOPIC_ESTIMATE,))
    with pytest.raises(LogError, match="has no /estimator/estimate channel"):
        open_log(path)
    path = write_other(tmp_path / "nostate.mcap", block, drop_topics=(sc.TOPIC_STATE,), library="aoi-trace/0.1.0")
    with pytest.raises(LogError, match="has no /plant/state channel"):
        open_log(path)

    # a protobuf schema without the contract's field u
    fdp = sc.file_descriptor_proto(sc.TOPIC_STATE)
    del fdp.message_type[0].field[2]
    data = descriptor_pb2.FileDescriptorSet(file=[fdp]).SerializeToString()
    path = tmp_path / "nou.mcap"
    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start()
        sid = w.register_schema(sc.SCHEMA_STATE, "protobuf", data)
        w.register_channel(sc.TOPIC_STATE, "protobuf", sid)
        w.finish()
    with pytest.raises(LogError, match="has no field 'u'"):
        open_log(path)


def test_json_message_without_a_field(tmp_path: Path) -> None:
    block = concat_blocks(list(sim_blocks(1, True, 300, 300)))

    def drop_aoi(messages: list[tuple[str, int, int, dict[str, Any]]]) -> None:
        for m in messages:
            if m[0] == sc.TOPIC_ESTIMATE and m[3]["slot"] == 40:
                del m[3]["aoi"]

    path = write_other(tmp_path / "noaoi.mcap", block, encoding="json", edit=drop_aoi)
    with pytest.raises(
        LogError, match=r"/estimator/estimate message at log time 40000000 ns \(json\) has no field 'aoi'"
    ):
        open_log(path)


@pytest.mark.parametrize(
    "change,message",
    [
        ("drop-state-5", "/plant/state has no message for slot 5"),
        ("twice-state-5", "/plant/state has more than one message for slot 5"),
        ("drop-estimate-last", "/estimator/estimate has no message for slot 299"),
        ("drop-noise-0", "/plant/noise has no message for slot 0"),
        ("late-departure", "/channel/departure has a message for slot 400, past the last slot"),
    ],
)
def test_contract_violations_name_topic_and_slot(tmp_path: Path, change: str, message: str) -> None:
    block = concat_blocks(list(sim_blocks(1, True, 300, 300)))

    def edit(messages: list[tuple[str, int, int, dict[str, Any]]]) -> None:
        def find(topic: str, slot: int) -> int:
            return next(i for i, m in enumerate(messages) if m[0] == topic and m[3]["slot"] == slot)

        if change == "drop-state-5":
            del messages[find(sc.TOPIC_STATE, 5)]
        elif change == "twice-state-5":
            messages.append(messages[find(sc.TOPIC_STATE, 5)])
        elif change == "drop-estimate-last":
            del messages[find(sc.TOPIC_ESTIMATE, 299)]
        elif change == "drop-noise-0":
            del messages[find(sc.TOPIC_NOISE, 0)]
        else:
            topic, _, p, values = next(m for m in messages if m[0] == sc.TOPIC_DEPARTURE)
            messages.append((topic, 400 * SLOT_NS, p, {**values, "slot": 400}))

    path = write_other(tmp_path / "bad.mcap", block, edit=edit, shuffle=13)
    with pytest.raises(LogError, match=message):
        with open_log(path) as log:
            list(log.blocks())


def test_unsupported_message_encoding(tmp_path: Path) -> None:
    path = tmp_path / "cdr.mcap"
    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start()
        sid = w.register_schema("x/State", "ros2msg", b"int64 slot")
        cid = w.register_channel(sc.TOPIC_STATE, "cdr", sid)
        w.add_message(cid, 0, b"\x00" * 8, 0)
        w.finish()
    with pytest.raises(LogError, match="message encoding 'cdr'"):
        open_log(path)


def _check_cut(path: Path, full: Block) -> int:
    """Open a cut file: a LogError, or a prefix of the full data with a warning saying how much."""
    try:
        with open_log(path) as log:
            blocks = list(log.blocks())
            warnings = list(log.warnings)
            slots = log.slots
    except LogError as exc:
        assert "\n" not in str(exc)
        return 0
    got = concat_blocks(blocks)
    n = len(got)
    assert n == slots and 0 < n <= len(full)
    assert any("truncated" in w and f"recovered {n:,} slots" in w for w in warnings), warnings
    assert_blocks_equal(got, prefix(full, n))
    return n


def test_truncation_anywhere_recovers_whole_chunks(tmp_path: Path) -> None:
    """Cut after each of the 66 chunks, then at 134 bytes across the file: each cut recovers the chunks before it."""
    src = small_chunk_log(tmp_path / "small.mcap", slots=3_000)
    full = read_all(src)
    data = src.read_bytes()
    chunks = chunk_offsets(src)
    assert len(chunks) > 30
    cut_path = tmp_path / "cut.mcap"
    # slots recovered when cut right after each chunk's message indexes
    after: list[int] = []
    for _, end in chunks:
        cut_path.write_bytes(data[:end])
        after.append(_check_cut(cut_path, full))
    assert after[-1] == 3_000 and all(a < b for a, b in zip(after, after[1:], strict=False))
    positions = sorted(
        {p for start, end in chunks[:6] for p in (start, start + 1, start + 40, (start + end) // 2, end - 1)}
        | set(range(0, len(data), len(data) // 97))
        | {len(data) - k for k in (1, 8, 9, 30, 37, 38)}
    )
    last = 0
    for cut in positions:
        cut_path.write_bytes(data[:cut])
        n = _check_cut(cut_path, full)
        assert n >= last or n == 0 and cut < chunks[0][1]  # more bytes never recover fewer slots
        last = max(last, n)
        # a cut inside chunk k (but past its record) still recovers chunk k from its records
        for k, (start, end) in enumerate(chunks):
            if start < cut <= end:
                record_end = start + 9 + struct.unpack_from("<Q", data, start + 1)[0]
                expected = after[k] if cut >= record_end else (after[k - 1] if k else 0)
                assert n == expected, (cut, k)


@pytest.mark.parametrize("sample", SAMPLE_LOGS, ids=lambda p: p.name)
def test_truncated_sample_logs(tmp_path: Path, sample: Path) -> None:
    full = read_all(sample)
    data = sample.read_bytes()
    cut_path = tmp_path / "cut.mcap"
    for cut in sorted(set(range(0, len(data), len(data) // 23)) | {len(data) - 1, len(data) - 40}):
        cut_path.write_bytes(data[:cut])
        _check_cut(cut_path, full)


def test_truncated_general_log_recovers_a_common_prefix(tmp_path: Path) -> None:
    full = concat_blocks(list(sim_blocks(1, True, 2_000, 1_000)))
    cut_path = tmp_path / "cut.mcap"
    # written in slot order (as the contract asks), in 4 KiB JSON chunks: an exact prefix
    src = write_other(tmp_path / "json.mcap", full, encoding="json", compression=CompressionType.ZSTD)
    data = src.read_bytes()
    summary_start = struct.unpack_from("<Q", data, len(data) - 8 - 20)[0]
    recovered = []
    for cut in range(200, summary_start + 50, summary_start // 40):
        cut_path.write_bytes(data[:cut])
        recovered.append(_check_cut(cut_path, full))
    assert max(recovered) > 1_900 and recovered[0] == 0
    cut_path.write_bytes(data[: summary_start + 50])  # inside the summary: nothing is lost
    assert _check_cut(cut_path, full) == 2_000

    # shuffled: the per-slot columns are still an exact prefix; the events a subset
    src = write_other(tmp_path / "shuffled.mcap", full, shuffle=41)
    data = src.read_bytes()
    for cut in range(len(data) // 3, len(data) - 100, len(data) // 10):
        cut_path.write_bytes(data[:cut])
        with open_log(cut_path) as log:
            got = concat_blocks(list(log.blocks()))
            assert "slot order" in log.warnings[0]
        want = prefix(full, len(got))
        assert got.x.tobytes() == want.x.tobytes() and got.aoi.tobytes() == want.aoi.tobytes()
        assert set(got.departures.packet.tolist()) <= set(want.departures.packet.tolist())


def test_random_damage_is_a_log_error_or_a_reading(tmp_path: Path) -> None:
    """Random byte damage (and cuts), with and without CRC checks, on both paths: never a traceback."""
    full = concat_blocks(list(sim_blocks(1, True, 1_000, 500)))
    sources = [
        small_chunk_log(tmp_path / "small.mcap", slots=1_000, compression="none"),
        write_other(tmp_path / "json.mcap", full, encoding="json", compression=CompressionType.NONE, shuffle=7),
    ]
    rng = np.random.default_rng(2019)
    damaged = tmp_path / "damaged.mcap"
    for src in sources:
        data = src.read_bytes()
        for _ in range(40):
            b = bytearray(data)
            for i in rng.integers(0, len(b), size=int(rng.choice([1, 2, 5]))):
                b[i] = int(rng.integers(0, 256))
            if rng.random() < 0.3:
                b = b[: int(rng.integers(0, len(b)))]
            damaged.write_bytes(bytes(b))
            for validate_crc in (True, False):
                for fast in (True, False):
                    try:
                        with open_log(damaged, validate_crc=validate_crc, fast=fast) as log:
                            for _block in log.blocks(int(rng.choice([100, 777]))):
                                pass
                    except LogError as exc:
                        assert "\n" not in str(exc)


# --------------------------------------------------------------------------- (d) pandas
def test_to_pandas(logs: dict[tuple[int, bool], Path]) -> None:
    want = concat_blocks(list(sim_blocks(2, True, 40_000, 6_000)))
    with open_log(logs[(2, True)]) as log:
        frames = log.to_pandas()
    slots, samples, departures = frames["slots"], frames["samples"], frames["departures"]
    assert list(slots.columns) == ["slot", "x_0", "x_1", "u_0", "x_hat_0", "x_hat_1", "aoi", "w_0", "w_1"]
    assert slots.shape == (40_000, 9)
    assert np.array_equal(slots["slot"].to_numpy(), want.slot)
    assert np.array_equal(slots[["x_0", "x_1"]].to_numpy(), want.x)
    assert np.array_equal(slots["x_hat_1"].to_numpy(), want.x_hat[:, 1])
    assert np.array_equal(slots["aoi"].to_numpy(), want.aoi)
    assert np.array_equal(slots[["w_0", "w_1"]].to_numpy(), want.w)
    assert list(samples.columns) == ["packet", "slot", "wait", "prev_transmission"]
    assert list(departures.columns) == ["packet", "generated_slot", "slot", "transmission"]
    assert samples.shape == (len(want.samples), 4) and departures.shape == (len(want.departures), 4)
    assert np.array_equal(departures["transmission"].to_numpy(), want.departures.transmission)
    with open_log(logs[(1, False)]) as log:
        assert list(log.to_pandas()["slots"].columns) == ["slot", "x_0", "u_0", "x_hat_0", "aoi"]


def test_to_pandas_without_pandas(logs: dict[tuple[int, bool], Path], monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "pandas", None)  # makes `import pandas` fail
    with open_log(logs[(1, False)]) as log:
        with pytest.raises(LogError, match=r"to_pandas needs pandas \(pip install pandas\)"):
            log.to_pandas()


# --------------------------------------------------------------------------- (e) sample logs
@pytest.mark.parametrize("sample", SAMPLE_LOGS, ids=lambda p: p.name)
def test_sample_logs_read_on_the_fast_path_and_match_a_resimulation(sample: Path) -> None:
    with open_log(sample) as log:
        assert log.fast_path and log.warnings == []
        config = log.config
        assert config is not None and log.slots == config["slots"]
        got = concat_blocks(list(log.blocks()))
        has_noise = log.has_noise
    assert_blocks_equal(read_all(sample, fast=False), got)
    cfg = RunConfig.build(
        {
            "A": json.dumps(config["A"]),
            "B": json.dumps(config["B"]),
            "sigma": json.dumps(config["Sigma"]),
            "K": json.dumps(config["K"]),
            "channel": config["channel"],
            "policy": config["policy"],
            "max_wait": config["max_wait"],
        }
    )
    want = concat_blocks(list(simulate(cfg, slots=config["slots"], seed=config["seed"], record_noise=has_noise)))
    assert_blocks_equal(got, want)


# --------------------------------------------------------------------------- byte flips
@pytest.fixture(scope="module")
def flip_logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    tmp = tmp_path_factory.mktemp("flip")
    return {"small": small_chunk_log(tmp / "small.mcap", slots=3_000), "plain": plain_log(tmp / "plain.mcap")}


@pytest.mark.parametrize("name", ["plain", "small"])
def test_byte_flips_inside_chunks_name_the_chunk(
    flip_logs: dict[str, Path], tmp_path: Path, name: str, capsys: pytest.CaptureFixture[str]
) -> None:
    src = flip_logs[name]
    data = src.read_bytes()
    with src.open("rb") as fh:
        indexes = sorted(make_reader(fh).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    full = read_all(src)
    rng = np.random.default_rng(8)
    flipped = tmp_path / "flipped.mcap"
    for trial in range(20):
        k = int(rng.integers(0, len(indexes)))
        ci = indexes[k]
        # inside the chunk's compressed records (after the header fields and the compression name)
        first = ci.chunk_start_offset + ci.chunk_length - ci.compressed_size
        at = int(rng.integers(first, first + ci.compressed_size))
        b = bytearray(data)
        b[at] ^= int(rng.integers(1, 256))
        flipped.write_bytes(bytes(b))
        chunk = rf"chunk {k} \(at byte {ci.chunk_start_offset}\)"
        # uncompressed records: always the CRC; zstd may fail to decompress first, naming the chunk too
        what = "fails its CRC check"
        if name == "small":
            what = f"({what}|cannot be decompressed|decompresses to)"
        assert main(["analyze", str(flipped)]) == 2
        err = capsys.readouterr().err
        one_sentence(err)
        assert re.search(f"{chunk} {what}", err), err
        assert any(re.search(f"^{chunk} {what}", p) for p in check(flipped).problems)
        if trial < 6 and k == 0:
            with pytest.raises(LogError, match="holds no complete chunk that can be recovered: chunk 0"):
                recover(flipped, tmp_path / "fixed.mcap", force=True)
        elif trial < 6:
            res = recover(flipped, tmp_path / "fixed.mcap", force=True)
            kept = complete_chunks(src)[k - 1][1]
            assert res.slots == kept and res.chunks_kept == k
            assert_blocks_equal(read_all(res.path), prefix(full, kept))
        try:  # without the CRC check the reader reads on or says why, and never raises anything else
            with open_log(flipped, validate_crc=False) as log:
                for _block in log.blocks():
                    pass
        except LogError as exc:
            assert "\n" not in str(exc)
