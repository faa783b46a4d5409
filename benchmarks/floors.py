"""The floors of record and analyze: zstd alone, on one core, over the bytes a log's chunks hold.

A log's chunks are read with the ``mcap`` package's stream reader (``emit_chunks=True``), one at a
time, so memory stays one chunk whatever the log's length. For each chunk, timed separately with
nothing else running in the process:

- *decompression*: the chunk's stored data, decompressed by zstandard as analyze must do (the
  analyze floor: the log's own compression level);
- *compression*: the chunk's uncompressed records compressed at zstd ``level`` (3 by default, the
  record floor of issue 15) by one ``ZstdCompressor`` in this thread.

Message indexes and the summary are not compressed, so they are not in either floor. A pass over
the file is repeated and the best total of each kept (the machine is shared). The compressed size
at ``level`` is reported too, to set a log's size against it. :func:`compression_floor` and
:func:`decompression_floor` are the two as ``timing.Floor``s, for the cold command-line runs.

usage: python benchmarks/floors.py LOG.mcap [--level N] [--repeat R]
"""

from __future__ import annotations

import argparse
import itertools
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import zstandard
from mcap.records import Chunk
from mcap.stream_reader import StreamReader
from timing import Floor


@dataclass(frozen=True, kw_only=True)
class Floors:
    """zstd alone on one core over a log's chunks (seconds are the best pass of ``repeat``)."""

    chunks: int
    uncompressed_bytes: int
    stored_bytes: int  # the chunks' data as the log holds it (its own compression)
    level: int
    level_bytes: int  # the same records compressed at ``level``
    compress_s: float  # zstd ``level`` compression of every chunk's records
    decompress_s: float  # decompression of every chunk's stored data

    @property
    def compress_rate(self) -> float:
        """Uncompressed bytes per second of the compression floor."""
        return self.uncompressed_bytes / self.compress_s

    @property
    def decompress_rate(self) -> float:
        """Uncompressed bytes per second of the decompression floor."""
        return self.uncompressed_bytes / self.decompress_s


def stored_chunks(path: Path) -> Iterator[Chunk]:
    """The Chunk records of ``path`` in file order, compressed data as stored."""
    with path.open("rb") as f:
        for record in StreamReader(f, emit_chunks=True).records:
            if isinstance(record, Chunk):
                yield record


def _decompress(chunk: Chunk, dctx: zstandard.ZstdDecompressor) -> bytes:
    if chunk.compression == "zstd":
        return dctx.decompress(chunk.data, max_output_size=chunk.uncompressed_size)
    if chunk.compression == "":
        return bytes(chunk.data)
    raise ValueError(f"chunk compression {chunk.compression!r}: the floors are of zstd logs (or uncompressed ones)")


def chunk_contents(path: Path) -> Iterator[bytes]:
    """The uncompressed records of each chunk of ``path``, one chunk at a time."""
    dctx = zstandard.ZstdDecompressor()
    for chunk in stored_chunks(path):
        yield _decompress(chunk, dctx)


def _one_pass(path: Path, level: int, compress: bool) -> tuple[int, int, int, int, float, float]:
    cctx = zstandard.ZstdCompressor(level=level)
    dctx = zstandard.ZstdDecompressor()
    n = raw = stored = packed = 0
    t_c = t_d = 0.0
    clock = time.perf_counter
    for chunk in stored_chunks(path):
        t = clock()
        data = _decompress(chunk, dctx)
        t_d += clock() - t
        if compress:
            t = clock()
            packed += len(cctx.compress(data))
            t_c += clock() - t
        n += 1
        raw += len(data)
        stored += len(chunk.data)
    return n, raw, stored, packed, t_c, t_d


def measure_floors(path: Path, *, level: int = 3, repeat: int = 3, compress: bool = True) -> Floors:
    """Time zstd ``level`` compression and the stored chunks' decompression over ``path``, one core.

    Parameters
    ----------
    path : Path
        An MCAP log with chunks, zstd-compressed or not compressed.
    level : int
        The zstd level of the compression floor.
    repeat : int
        Passes over the file; the best total of each floor is kept.
    compress : bool
        False to time the decompression only (``compress_s`` and ``level_bytes`` are then nan and 0).
    """
    best_c = best_d = float("inf")
    n = raw = stored = packed = 0
    for _ in range(max(repeat, 1)):
        n, raw, stored, packed, t_c, t_d = _one_pass(path, level, compress)
        best_c, best_d = min(best_c, t_c), min(best_d, t_d)
    if n == 0:
        raise ValueError(f"{path} has no chunks")
    return Floors(
        chunks=n,
        uncompressed_bytes=raw,
        stored_bytes=stored,
        level=level,
        level_bytes=packed,
        compress_s=best_c if compress else float("nan"),
        decompress_s=best_d,
    )


def _on_threads(work: Callable[[list[bytes]], None], items: list[bytes], threads: int) -> float:
    """Wall seconds of ``work`` over ``items`` split round-robin across ``threads`` threads."""
    parts = [items[i::threads] for i in range(threads)]
    runners = [threading.Thread(target=work, args=(p,)) for p in parts]
    t = time.perf_counter()
    for r in runners:
        r.start()
    for r in runners:
        r.join()
    return time.perf_counter() - t


def scaling(path: Path, *, threads: int = 2, chunks: int = 128, level: int = 3, repeat: int = 3) -> tuple[float, float]:
    """How much faster ``threads`` threads run zstd than one on this machine: (compression, decompression).

    The first ``chunks`` chunks of ``path`` (held in memory) are compressed at ``level`` and
    decompressed, on one thread and split across ``threads`` (zstandard releases the GIL), best of
    ``repeat``. On a machine of ``threads`` free cores this is close to ``threads``; it is the
    ceiling of any speed-up that record and analyze can get from their threads here.
    """
    stored = [c for c in itertools.islice(stored_chunks(path), chunks)]
    dctx = zstandard.ZstdDecompressor()
    raw = [_decompress(c, dctx) for c in stored]
    packed = [zstandard.ZstdCompressor(level=level).compress(r) for r in raw]

    def compress(items: list[bytes]) -> None:
        cctx = zstandard.ZstdCompressor(level=level)
        for r in items:
            cctx.compress(r)

    def decompress(items: list[bytes]) -> None:
        d = zstandard.ZstdDecompressor()
        for c in items:
            d.decompress(c)

    out = []
    for work, items in ((compress, raw), (decompress, packed)):
        one = min(_on_threads(work, items, 1) for _ in range(repeat))
        many = min(_on_threads(work, items, threads) for _ in range(repeat))
        out.append(one / many)
    return out[0], out[1]


def describe(f: Floors) -> str:
    """Two lines: what the floors were measured on, and the floors."""
    stored = f"{f.stored_bytes / 1e6:,.0f} MB as stored: ratio {f.uncompressed_bytes / f.stored_bytes:.2f}"
    compressed = ""
    if f.level_bytes:
        stored += f"; {f.level_bytes / 1e6:,.0f} MB at zstd {f.level}: ratio {f.uncompressed_bytes / f.level_bytes:.2f}"
        compressed = f"zstd {f.level} compression alone {f.compress_s:6.2f} s = {f.compress_rate / 1e6:6.0f} MB/s; "
    return (
        f"floors over {f.chunks:,} chunks, {f.uncompressed_bytes / 1e6:,.0f} MB of records ({stored}), one core\n"
        f"  {compressed}decompression alone {f.decompress_s:6.2f} s = {f.decompress_rate / 1e6:6.0f} MB/s"
    )


def compression_floor(log_of: Callable[[int], Path], *, level: int = 3, target: float | None = 1.5) -> Floor:
    """record's floor for :func:`timing.cold_command`: zstd ``level`` on one core over the chunk records of
    the log the run of length n wrote (``log_of(n)``), measured right after that run."""

    def measure(n: int) -> tuple[float, int]:
        f = measure_floors(log_of(n), level=level, repeat=1)
        return f.compress_s, f.uncompressed_bytes

    return Floor(name=f"zstd-{level} floor", measure=measure, target=target, bytes_name="chunk records")


def decompression_floor(log_of: Callable[[int], Path], *, target: float | None = 0.6) -> Floor:
    """analyze's floor for :func:`timing.cold_command`: the decompression of the chunks of the log the run
    of length n read (``log_of(n)``), on one core, measured right after that run."""

    def measure(n: int) -> tuple[float, int]:
        f = measure_floors(log_of(n), repeat=1, compress=False)
        return f.decompress_s, f.uncompressed_bytes

    return Floor(name="decompression floor", measure=measure, target=target, bytes_name="chunk records")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    ap.add_argument("log", type=Path)
    ap.add_argument("--level", type=int, default=3)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    print(describe(measure_floors(args.log, level=args.level, repeat=args.repeat)))
    c, d = scaling(args.log, level=args.level)
    print(f"  2 threads against 1 here: zstd {args.level} compression {c:.2f}x, decompression {d:.2f}x")


if __name__ == "__main__":
    main()
