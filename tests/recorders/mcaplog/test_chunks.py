"""Chunk compression: ``--compression zstd:LEVEL``, and chunks compressed on a pool of threads.

The chunks are checked against zstandard itself (each chunk's data is exactly what one
``ZstdCompressor`` at the asked level makes of its records), and the file against one recorded
with a single compressing thread: the same bytes, whatever the number of threads.
"""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

import lz4.frame
import numpy as np
import pytest
import zstandard
from conftest import cli
from logs import assert_blocks_equal, read_all, sim_blocks, small_chunk_log
from mcap.records import Chunk
from mcap.stream_reader import StreamReader

import aoi_trace.recorders.mcaplog.writer as mcap_writer
from aoi_trace.commands.record import record
from aoi_trace.config import RunConfig
from aoi_trace.errors import ConfigError, LogError
from aoi_trace.recorders.mcaplog.chunks import ZSTD_LEVEL, crc32, parse_compression
from aoi_trace.recorders.mcaplog.reader import open_log
from aoi_trace.recorders.mcaplog.writer import Compression
from aoi_trace.simulator import concat_blocks


def chunks(path: Path) -> list[Chunk]:
    with path.open("rb") as f:
        return [r for r in StreamReader(f, emit_chunks=True).records if isinstance(r, Chunk)]


@pytest.mark.parametrize(
    ("spec", "expected"),
    [("zstd", ("zstd", ZSTD_LEVEL)), ("zstd:3", ("zstd", 3)), ("zstd:-5", ("zstd", -5)), ("zstd:22", ("zstd", 22)),
     ("lz4", ("lz4", ZSTD_LEVEL)), ("none", ("none", ZSTD_LEVEL))],
)  # fmt: skip
def test_compression_specs(spec: str, expected: tuple[str, int]) -> None:
    assert parse_compression(spec) == expected


@pytest.mark.parametrize(
    ("spec", "match"),
    [("zstd:23", "from -131072 .* to 22"), ("zstd:", "integer level"), ("zstd:1.5", "integer level"),
     ("zstd:x", "integer level"), ("lz4:1", "zstd, zstd:LEVEL, lz4 or none"), ("gzip", "zstd, zstd:LEVEL"),
     ("ZSTD", "zstd, zstd:LEVEL")],
)  # fmt: skip
def test_bad_compression_specs_are_one_sentence(spec: str, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        parse_compression(spec)


@pytest.mark.parametrize("level", [ZSTD_LEVEL, 3, 9, -3])
def test_each_chunk_is_zstandards_compression_at_the_level(tmp_path: Path, level: int) -> None:
    spec = "zstd" if level == ZSTD_LEVEL else f"zstd:{level}"
    path = small_chunk_log(tmp_path / "c.mcap", d=2, slots=3_000, compression=spec)
    found = chunks(path)
    assert len(found) > 10
    cctx = zstandard.ZstdCompressor(level=level)
    for c in found:
        assert c.compression == "zstd"
        records = zstandard.ZstdDecompressor().decompress(c.data)
        assert len(records) == c.uncompressed_size
        assert c.data == cctx.compress(records)


def test_lz4_chunks_are_lz4_frames(tmp_path: Path) -> None:
    path = small_chunk_log(tmp_path / "c.mcap", d=1, slots=2_000, compression="lz4")
    for c in chunks(path):
        assert c.compression == "lz4"
        assert c.data == lz4.frame.compress(lz4.frame.decompress(c.data))


@pytest.mark.parametrize("threads", [2, 3, 8])
def test_the_file_does_not_depend_on_the_number_of_compressing_threads(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, threads: int
) -> None:
    monkeypatch.setattr(mcap_writer, "compression_threads", lambda: 1)
    one = small_chunk_log(tmp_path / "one.mcap", d=2, slots=6_000).read_bytes()
    monkeypatch.setattr(mcap_writer, "compression_threads", lambda: threads)
    many = small_chunk_log(tmp_path / "many.mcap", d=2, slots=6_000)
    assert many.read_bytes() == one
    found = chunks(many)
    assert len(found) > 3 * threads
    starts = [c.message_start_time for c in found]
    assert starts == sorted(starts) and len(set(starts)) == len(starts)  # written in order
    assert_blocks_equal(read_all(many), concat_blocks(list(sim_blocks(2, True, 6_000, 1_000))))


def test_record_takes_a_level_and_refuses_a_bad_one(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    flags = ["record", "--slots", "2000", "--seed", "5", "--quiet", "--force"]
    three = tmp_path / "three.mcap"
    code, _, err = cli(capsys, *flags, "--compression", "zstd:3", "-o", str(three))
    assert code == 0, err
    assert all(c.data == zstandard.ZstdCompressor(level=3).compress(
        zstandard.ZstdDecompressor().decompress(c.data)) for c in chunks(three))  # fmt: skip
    code, _, err = cli(capsys, *flags, "--compression", "zstd:40", "-o", str(tmp_path / "x.mcap"))
    assert code == 2
    last = err.strip().splitlines()[-1]  # after argparse's usage lines, one sentence
    assert last.endswith("zstd:LEVEL takes an integer level from -131072 (fastest) to 22 (smallest), got '40'")
    assert "Traceback" not in err
    assert not (tmp_path / "x.mcap").exists()


def test_the_crc_is_zlibs_crc32() -> None:
    rng = np.random.default_rng(0)
    for n in (0, 1, 7, 4096, 1 << 20):
        data = rng.integers(0, 256, n, dtype=np.uint8).tobytes()
        assert crc32(data) == zlib.crc32(data)
        assert crc32(data, 12345) == zlib.crc32(data, 12345)  # running, as the data-section CRC is


CHUNK_OPCODE = 0x06


FOOTER_OPCODE = 0x02


# --------------------------------------------------------------------------- 9. tests that pin what they protect
def chunk_offsets(data: bytes) -> list[int]:
    """File offsets of the Chunk records' opcodes, by a plain walk over the records (MCAP spec)."""
    pos, out = 8, []
    while pos + 9 <= len(data):
        opcode, length = data[pos], struct.unpack_from("<Q", data, pos + 1)[0]
        if opcode == CHUNK_OPCODE:
            out.append(pos)
        if opcode == FOOTER_OPCODE:
            break
        pos += 9 + length
    return out


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
@pytest.mark.parametrize("fast", [True, False])
def test_chunk_that_decompresses_to_fewer_bytes_than_declared_names_the_mismatch(
    tmp_path: Path, compression: Compression, fast: bool
) -> None:
    """A chunk whose header declares 64 bytes more than its records hold: the reader must say so (not
    accept the shorter chunk, nor fail on something else first), whatever the compression and path."""
    log = tmp_path / "run.mcap"
    cfg = RunConfig.build({"A": 0.9, "channel": "geometric:p=0.3", "policy": "zero-wait"})
    record(cfg, out=log, slots=20_000, seed=3, compression=compression)
    data = bytearray(log.read_bytes())
    chunk = chunk_offsets(bytes(data))[0]
    # Chunk body: start_time u64, end_time u64, uncompressed_size u64, crc u32, ...
    size_at = chunk + 9 + 16
    (declared,) = struct.unpack_from("<Q", data, size_at)
    struct.pack_into("<Q", data, size_at, declared + 64)
    bad = tmp_path / "short-chunk.mcap"
    bad.write_bytes(bytes(data))
    for validate_crc in (True, False):
        with pytest.raises(LogError) as info, open_log(bad, fast=fast, validate_crc=validate_crc) as reader:
            for _ in reader.blocks():
                pass
        text = str(info.value)
        assert f"decompresses to {declared} bytes" in text and f"header says {declared + 64}" in text, text
