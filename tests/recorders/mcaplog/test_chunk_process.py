"""Chunks read by a child process (recorders/mcaplog/chunk_process.py): the records of reading them here."""

from __future__ import annotations

import os
import struct
import threading
from pathlib import Path

import pytest
from logs import assert_blocks_equal, chunk_offsets, patched, read_all, small_chunk_log

from aoi_trace.errors import LogError
from aoi_trace.recorders.mcaplog import chunk_process
from aoi_trace.recorders.mcaplog.chunks import load_chunk, load_chunk_into
from aoi_trace.recorders.mcaplog.walk import LogFile, scan_file

pytestmark = pytest.mark.skipif(not chunk_process._fork_is_safe(), reason="no fork here: chunks are read in-process")


@pytest.fixture(scope="module")
def log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = small_chunk_log(tmp_path_factory.mktemp("chunks") / "many.mcap", slots=5_000)
    assert len(chunk_offsets(path)) >= 8 * chunk_process.RING_SLOTS
    return path


REAL_FORK_IS_SAFE = chunk_process._fork_is_safe


@pytest.fixture(autouse=True)
def child_for_small_logs(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(chunk_process, "MIN_RECORDS_BYTES", 1)  # the test logs are small
    # another test of the session may leave a thread behind (Dask's IO loop): these tests are about the
    # child's reading; whether a fork is safe is test_with_another_thread_alive_the_chunks_are_read_here's
    monkeypatch.setattr(chunk_process, "_fork_is_safe", lambda: True)


def in_process(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(chunk_process, "MIN_RECORDS_BYTES", 1 << 62)


def test_small_logs_are_read_here(log: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.undo()  # the default threshold
    f = LogFile(log)
    chunks = scan_file(f).chunks
    assert sum(c.uncompressed_size for c in chunks) < chunk_process.MIN_RECORDS_BYTES
    assert {type(buf) for _, buf in chunk_process.loaded_chunks(f, chunks, True)} == {bytes}
    f.close()


def test_the_child_yields_every_chunks_records_as_loading_it_here_does(log: Path) -> None:
    f = LogFile(log)
    chunks = scan_file(f).chunks
    got = [(c.number, type(buf), bytes(buf)) for c, buf in chunk_process.loaded_chunks(f, chunks, True)]
    assert [n for n, _, _ in got] == [c.number for c in chunks]
    assert {t for _, t, _ in got} == {memoryview}  # from the child's ring, not loaded here
    assert [records for _, _, records in got] == [load_chunk(f, c, True) for c in chunks]
    f.close()


def test_blocks_read_through_the_child_are_the_blocks_read_here(log: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    through_child = read_all(log)
    in_process(monkeypatch)
    assert_blocks_equal(through_child, read_all(log))


def test_a_damaged_chunk_is_the_same_error_as_read_here(
    log: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    start, _ = chunk_offsets(log)[17]
    crc_at = start + 9 + 24
    stored = struct.unpack_from("<I", log.read_bytes(), crc_at)[0]
    path = patched(log, tmp_path / "crc.mcap", crc_at, struct.pack("<I", stored ^ 0x5A5A))
    with pytest.raises(LogError) as child:
        read_all(path)
    in_process(monkeypatch)
    with pytest.raises(LogError) as here:
        read_all(path)
    assert str(child.value) == str(here.value) and f"chunk 17 (at byte {start}) fails its CRC check" in str(here.value)


def test_a_child_that_dies_midway_leaves_the_rest_to_this_process(log: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    real = chunk_process._child

    def dies_after_five(f, chunks, *args):  # type: ignore[no-untyped-def]
        real(f, chunks[:5], *args)
        os._exit(9)

    monkeypatch.setattr(chunk_process, "_child", dies_after_five)
    f = LogFile(log)
    chunks = scan_file(f).chunks
    got = [(type(buf), bytes(buf)) for _, buf in chunk_process.loaded_chunks(f, chunks, True)]
    assert [t for t, _ in got[:5]] == [memoryview] * 5 and {t for t, _ in got[5:]} == {bytes}
    assert [records for _, records in got] == [load_chunk(f, c, True) for c in chunks]
    f.close()


def test_stopping_early_kills_and_reaps_the_child(log: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    pids: list[int] = []
    real_fork = os.fork

    def fork() -> int:
        pid = real_fork()
        if pid:
            pids.append(pid)
        return pid

    monkeypatch.setattr(chunk_process.os, "fork", fork)
    f = LogFile(log)
    loaded = chunk_process.loaded_chunks(f, scan_file(f).chunks, True)
    next(loaded)
    loaded.close()
    f.close()
    assert len(pids) == 1
    with pytest.raises(ChildProcessError):  # reaped: no such child of this process any more
        os.waitpid(pids[0], os.WNOHANG)


def test_with_another_thread_alive_the_chunks_are_read_here(log: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(chunk_process, "_fork_is_safe", REAL_FORK_IS_SAFE)
    stop = threading.Event()
    other = threading.Thread(target=stop.wait)
    other.start()
    try:
        f = LogFile(log)
        assert {type(buf) for _, buf in chunk_process.loaded_chunks(f, scan_file(f).chunks, True)} == {bytes}
        f.close()
    finally:
        stop.set()
        other.join()


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
@pytest.mark.parametrize("damage", [None, "crc", "states 64 bytes more", "states 64 bytes fewer", "data"])
def test_loading_into_the_ring_passes_and_fails_as_loading_here(
    tmp_path: Path, compression: str, damage: str | None
) -> None:
    """The child's load_chunk_into (zstd straight into the ring slot) accepts a chunk exactly when
    load_chunk does, with its records, CRC checked or not."""
    path = small_chunk_log(tmp_path / "log.mcap", slots=500, compression=compression)
    start, _ = chunk_offsets(path)[1]
    body = start + 9  # start and end time, uncompressed size (u64 at 16), CRC (u32 at 24), compression, records
    name_length = struct.unpack_from("<I", path.read_bytes(), body + 28)[0]
    size = struct.unpack_from("<Q", path.read_bytes(), body + 16)[0]
    if damage == "crc":
        path = patched(path, tmp_path / "bad.mcap", body + 24, struct.pack("<I", 0x12345678))
    elif damage is not None and damage.startswith("states"):
        stated = size + 64 if "more" in damage else size - 64
        path = patched(path, tmp_path / "bad.mcap", body + 16, struct.pack("<Q", stated))
    elif damage == "data":
        records_at = body + 32 + name_length + 8
        path = patched(path, tmp_path / "bad.mcap", records_at + 40, b"\xff\x00\xff")
    f = LogFile(path)
    chunk = scan_file(f).chunks[1]
    for validate_crc in (True, False):
        out = memoryview(bytearray(chunk.uncompressed_size + 100))
        try:
            expected: bytes | None = load_chunk(f, chunk, validate_crc)
        except LogError:
            expected = None
        ok = load_chunk_into(f, chunk, validate_crc, out)
        assert ok == (expected is not None), (damage, validate_crc)
        if expected is not None:
            assert bytes(out[: len(expected)]) == expected
    if damage is None or damage == "crc":  # an intact chunk's records: only its CRC can fail
        assert expected is not None
    f.close()
