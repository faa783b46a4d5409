"""Read throughput of the MCAP reader, against the ``mcap`` package measured in the same run.

usage: python benchmarks/bench_reader.py [--slots N] [--general-slots N] [--baseline-slots N] [--repeat N]

Records one zstd log (d = 1, with noise, ``aoi_trace.commands.record.record``) and prints, on this
machine:
- the fast path (``open_log(...).blocks()``, CRC checks on), best of ``--repeat``, in slots/s;
- the general path on the same file (``open_log(..., fast=False)``: per-message protobuf
  decoding by the schema), over its first ``--general-slots`` slots' worth of file or all of it;
- the baseline: ``mcap.reader.make_reader(f, decoder_factories=[DecoderFactory()])
  .iter_decoded_messages()`` over the same file (stopped after ``--baseline-slots`` slots of
  ``/plant/state`` if given, and scaled), and the ratio fast / baseline;
- the fast path's peak resident memory in a fresh process, next to the file size;
- the record layer's own parsers against the ``mcap`` package's record classes on this log (the
  figures ``recorders/mcaplog/records.py`` cites): the walk at open, a chunk's MessageIndex records by
  ``MessageIndex.read`` and as a numpy view, the Chunk headers by ``Chunk.read`` and header-only.
Targets: >= 4,000,000 slots/s (d = 1, zstd, 2e6 slots); >= 20x the baseline.
"""

from __future__ import annotations

import argparse
import io
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.reader import make_reader
from mcap.records import Chunk, MessageIndex
from mcap_protobuf.decoder import DecoderFactory
from timing import best_of

from aoi_trace.commands.record import record
from aoi_trace.config import RunConfig
from aoi_trace.recorders.mcaplog.reader import open_log
from aoi_trace.recorders.mcaplog.records import RecordBody, read_chunk_header
from aoi_trace.recorders.mcaplog.walk import LogFile, scan_file

CASE = {"A": 1.0, "channel": "geometric:p=0.1", "policy": "meas"}

# VmHWM, not getrusage's ru_maxrss: Linux keeps ru_maxrss across execve, so a child would report
# the benchmark process's own peak (the general path holds the whole decoded log).
PEAK_SCRIPT = """
import sys
from aoi_trace.recorders.mcaplog.reader import open_log
with open_log(sys.argv[1]) as log:
    n = sum(len(b) for b in log.blocks())
with open("/proc/self/status") as fh:
    kb = next(line.split()[1] for line in fh if line.startswith("VmHWM:"))
print(n, kb)
"""


def bench_fast(path: Path, repeat: int) -> tuple[float, int]:
    best, slots = float("inf"), 0
    for _ in range(repeat):
        t = time.perf_counter()
        with open_log(path) as log:
            slots = sum(len(b) for b in log.blocks())
        best = min(best, time.perf_counter() - t)
    return best, slots


def bench_general(path: Path) -> tuple[float, int]:
    t = time.perf_counter()
    with open_log(path, fast=False) as log:
        slots = sum(len(b) for b in log.blocks())
    return time.perf_counter() - t, slots


def bench_baseline(path: Path, max_slots: int | None) -> tuple[float, int]:
    """Seconds and /plant/state messages (slots) decoded by the mcap package's reader."""
    slots = 0
    t = time.perf_counter()
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _schema, channel, _message, _decoded in reader.iter_decoded_messages():
            if channel.topic == "/plant/state":
                slots += 1
                if max_slots is not None and slots >= max_slots:
                    break
    return time.perf_counter() - t, slots


def peak_rss_mb(path: Path) -> str:
    proc = subprocess.run([sys.executable, "-c", PEAK_SCRIPT, str(path)], capture_output=True, text=True)
    if proc.returncode != 0:
        return f"n/a ({proc.stderr.strip().splitlines()[-1] if proc.stderr else proc.returncode})"
    slots, kb = proc.stdout.split()
    return f"{int(kb) / 1024:.0f} MB peak RSS for {int(slots):,} slots"


def bench_records(path: Path, repeat: int) -> None:
    """The record layer's parsers against the mcap package's record classes, on the same records."""
    f = LogFile(path)
    try:
        scan = scan_file(f)
        t_walk = best_of(lambda: scan_file(f), repeat)
        print(f"records: the walk at open {t_walk * 1e3:.1f} ms for {len(scan.chunks)} chunks")
        chunk = scan.chunks[0]
        bodies = [f.read(pos - 6, 6 + 16 * count) for pos, count in chunk.message_indexes.values()]
        pairs = sum(count for _, count in chunk.message_indexes.values())
        t_mcap = best_of(lambda: [MessageIndex.read(ReadDataStream(io.BytesIO(b))) for b in bodies], repeat)
        t_numpy = best_of(lambda: [np.frombuffer(b, dtype="<u8", offset=6).reshape(-1, 2) for b in bodies], repeat)
        print(
            f"records: chunk 0's MessageIndexes ({pairs:,} pairs): MessageIndex.read {t_mcap * 1e3:.2f} ms, "
            f"numpy view {t_numpy * 1e3:.3f} ms"
        )

        def whole_chunks() -> None:
            for c in scan.chunks:
                Chunk.read(ReadDataStream(io.BytesIO(f.read(c.offset + 9, c.record_end - c.offset - 9))))

        def chunk_headers() -> None:
            for c in scan.chunks:
                n = c.record_end - c.offset - 9
                at = c.offset + 9
                read_chunk_header(RecordBody(f.read(at, min(n, 64))), n, lambda k, at=at: f.read(at, k))

        t_chunk, t_head = best_of(whole_chunks, repeat), best_of(chunk_headers, repeat)
        print(
            f"records: {len(scan.chunks)} Chunk headers: Chunk.read {t_chunk * 1e3:.1f} ms, "
            f"header only {t_head * 1e3:.2f} ms"
        )
    finally:
        f.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--slots", type=int, default=2_000_000)
    ap.add_argument("--general-slots", type=int, default=0, help="slots of the general-path log (0: --slots)")
    ap.add_argument("--baseline-slots", type=int, default=0, help="stop the baseline after N slots (0: all)")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="aoi-bench-reader-"))
    try:
        cfg = RunConfig.build(CASE)
        path = tmp / "bench.mcap"
        res = record(cfg, out=path, slots=args.slots, seed=1)
        size = f"{res.bytes / 1e6:.1f} MB ({res.bytes / args.slots:.1f} B/slot)"
        print(f"{args.slots:,} slots, d=1, zstd, with noise: {size}")

        dt_fast, n = bench_fast(path, args.repeat)
        fast_rate = n / dt_fast
        print(
            f"fast path     {dt_fast:8.3f} s = {fast_rate / 1e6:6.2f} M slots/s (best of {args.repeat}, CRCs checked)"
        )

        gpath = path
        if args.general_slots and args.general_slots != args.slots:
            gpath = tmp / "general.mcap"
            record(cfg, out=gpath, slots=args.general_slots, seed=1)
        dt_gen, n_gen = bench_general(gpath)
        print(f"general path  {dt_gen:8.3f} s = {n_gen / dt_gen / 1e6:6.3f} M slots/s ({n_gen:,} slots)")

        dt_base, n_base = bench_baseline(path, args.baseline_slots or None)
        base_rate = n_base / dt_base
        scaled = "" if n_base == n else f", {n_base:,} slots measured"
        print(
            f"baseline      {dt_base:8.3f} s = {base_rate / 1e6:6.3f} M slots/s (mcap make_reader + "
            f"mcap_protobuf DecoderFactory, iter_decoded_messages{scaled})"
        )
        print(f"fast / baseline: {fast_rate / base_rate:6.1f}x;  fast / general: {fast_rate / (n_gen / dt_gen):6.1f}x")
        print(f"fast-path memory: {peak_rss_mb(path)}; the file is {res.bytes / 1e6:.0f} MB")
        bench_records(path, args.repeat)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
