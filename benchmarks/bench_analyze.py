"""Analyze throughput (read + every metric), against its floor and the ``mcap`` package's decoded-message path.

usage: python benchmarks/bench_analyze.py [--slots N] [--repeat R] [--baseline-slots N] [--memory-slots N]
       [--no-cli] [--cli-lengths N1 N2] [--cli-repeat R]

Records a 4·10⁶-slot log (d = 1, zstd at record's default level, A = 1, geometric:p=0.1, MEAS)
and prints, on this machine:
- the time of ``analyze_log`` (CRC checks on) in slots/s, next to its floor measured in the same
  run on the same file: the decompression of the log's chunks by zstd alone, on one core
  (``floors.py``), and the ratio floor time / analyze time (target >= 0.6). Analyze and floor are
  interleaved ``--repeat`` times; each run's ratio is printed, then the best of each;
- ``iter_decoded_messages`` of mcap-protobuf-support over the same file (on its first
  ``--baseline-slots`` slots, scaled), and the ratio;
- with ``--memory-slots N`` (10⁸ in the notes), the peak memory of ``aoi-trace analyze`` on an
  N-slot log recorded without noise (``/usr/bin/time -v``); the log is deleted afterwards;
- then, unless ``--no-cli``, ``aoi-trace analyze`` as a user runs it, cold (fresh processes,
  bytecode cached, ``timing.cold_command``), on logs of the same case at two lengths
  (``--cli-lengths``, 5·10⁵ and 2·10⁶ slots by default, both above the 64 MiB of records from which
  analyze reads ahead in a forked child; issue 24 measures 4·10⁶ and 8·10⁶),
  ``--cli-repeat`` runs each: per length the median wall time, its spread, the CPU time, the load
  average and the decompression floor measured on the log right after each run; then the marginal
  rate (t(N2) − t(N1)) / (N2 − N1) in slots/s and MB/s of chunk records, the floor's marginal and
  the ratio floor ÷ command (target >= 0.6), the fixed cost (start-up and imports: the line's
  intercept), the host's steal share over the runs, and the marginal rate against the in-process
  rate above.
Targets: >= 0.6x the one-core decompression floor, >= 20x the per-message path, memory flat.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

from bench_reader import bench_baseline
from floors import decompression_floor, describe, measure_floors, scaling
from timing import add_cli_flags, cold_command, environment, peak_memory

from aoi_trace.analysis.report import analyze_log
from aoi_trace.commands.memory import keep_freed_memory
from aoi_trace.commands.record import record
from aoi_trace.config import RunConfig

CASE = {"A": 1.0, "channel": "geometric:p=0.1", "policy": "meas"}


def cli_section(args: argparse.Namespace, tmp: Path, cfg: RunConfig, in_process: float) -> None:
    """``aoi-trace analyze`` cold, at two lengths, against the decompression floor of the same logs."""
    lengths = tuple(args.cli_lengths)

    def log(n: int) -> Path:
        return tmp / f"cli-{n}.mcap"

    for n in lengths:
        record(cfg, out=log(n), slots=n, seed=1, force=True)
    cold = cold_command("aoi-trace analyze, d = 1", lambda n: ["analyze", str(log(n))], lengths,
                        repeat=args.cli_repeat, env=environment(tmp), floor=decompression_floor(log))  # fmt: skip
    if cold.marginal_s > 0:
        rate = 1 / cold.marginal_s
        print(f"  marginal rate {rate / 1e6:.2f} M slots/s: {rate / in_process:.2f}x the in-process rate "
              f"({in_process / 1e6:.2f} M slots/s)")  # fmt: skip
    for n in lengths:
        log(n).unlink()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--slots", type=int, default=4_000_000)
    ap.add_argument("--baseline-slots", type=int, default=200_000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--memory-slots", type=int, default=0, help="also measure peak memory on a log this long")
    add_cli_flags(ap, (500_000, 2_000_000))
    args = ap.parse_args()
    keep_freed_memory()  # as the command line does (aoi_trace/commands/memory.py)
    tmp = Path(tempfile.mkdtemp(prefix="aoi-bench-"))
    try:
        cfg = RunConfig.build(CASE)
        path = tmp / "bench.mcap"
        record(cfg, out=path, slots=args.slots, seed=1)
        size = path.stat().st_size
        print(f"{args.slots:,}-slot log, {size / 1e6:.0f} MB, zstd, d = 1")
        best = best_floor = float("inf")
        floors = None
        for i in range(args.repeat):
            t = time.perf_counter()
            row = analyze_log(path)
            dt = time.perf_counter() - t
            assert row.slots == args.slots
            floors = measure_floors(path, repeat=1, compress=False)
            best, best_floor = min(best, dt), min(best_floor, floors.decompress_s)
            print(
                f"run {i + 1}: analyze {dt:6.2f} s ({args.slots / dt / 1e6:5.2f} M slots/s), decompression floor "
                f"{floors.decompress_s:6.2f} s: ratio {floors.decompress_s / dt:4.2f}x"
            )
        assert floors is not None
        print(describe(floors))
        speedup = scaling(path)[1]
        print(
            f"the machine's ceiling: zstd decompression on 2 threads is {speedup:.2f}x one thread here (2.00 on two "
            "free cores)"
        )
        print(
            f"analyze (read + all metrics, CRCs on): {best:6.2f} s = {args.slots / best / 1e6:5.2f} M slots/s, best of "
            f"{args.repeat}; {best_floor / best:4.2f}x the one-core decompression floor ({best_floor:5.2f} s; "
            f"target >= 0.6)"
        )
        t_base, base_slots = bench_baseline(path, args.baseline_slots)
        t_base_scaled = t_base * args.slots / base_slots
        print(
            f"mcap iter_decoded_messages:            {t_base_scaled:6.2f} s (scaled from {base_slots:,} slots) = "
            f"{args.slots / t_base_scaled / 1e6:5.3f} M slots/s"
        )
        print(f"ratio: analyze is {t_base_scaled / best:5.1f}x faster than decoding the messages")
        if args.memory_slots:
            big = tmp / "big.mcap"
            record(cfg, out=big, slots=args.memory_slots, seed=1, with_noise=False)
            print(
                f"peak memory of analyze on {args.memory_slots:,} slots ({big.stat().st_size / 1e9:.1f} GB): "
                f"{peak_memory(['analyze', str(big), '--json'])}"
            )
            big.unlink()
        if not args.no_cli:
            cli_section(args, tmp, cfg, args.slots / best)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
