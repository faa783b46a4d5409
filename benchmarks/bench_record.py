"""Record throughput, end to end, against its floor and the baselines measured in the same run.

usage: python benchmarks/bench_record.py [--slots N] [--repeat R] [--memory-slots N] [--baseline-slots N]
       [--no-cli] [--cli-lengths N1 N2] [--cli-repeat R] [--cli-d D ...]

Prints, on this machine:
- ``aoi-trace record`` throughput (simulate + encode + compress + write, zstd) for d = 1 and
  d = 4, in slots/s, next to its floor measured in the same run on the same bytes: zstd level 3
  alone, on one core, over the records the log's chunks hold (``floors.py``; message indexes and
  the summary are not compressed), and the ratio floor time / record time (the target is >= 1.5:
  record faster than one core could compress its chunks at level 3). Record and floor are
  interleaved ``--repeat`` times; each run's ratio is printed, then the best of each;
- the same messages through the ``mcap`` package's per-message ``Writer.add_message`` (protobuf
  encoding included), measured on a slice of ``--baseline-slots`` and scaled, and the ratio;
- the simulator alone against the per-slot oracle of the tests (on a slice, scaled) and against
  the time to draw the same normal variates with numpy (the floor), as ratios;
- the one-time cost of the first simulated block in a process (a 1,000-slot block) and of loading
  the compiled loop (nothing more for the C loop; numba and its cached loop without it), which
  longer runs pay once; the timed runs come after;
- the peak memory of a ``--memory-slots`` record (10^8 by default) from ``/usr/bin/time -v``;
- then, unless ``--no-cli``, ``aoi-trace record`` as a user runs it, cold (fresh processes,
  bytecode cached, ``timing.cold_command``), for d = 1 (``--cli-d 1 4`` for both cases) at two
  lengths (``--cli-lengths``, 2·10⁵ and 8·10⁵ slots by default; issue 24 measures 4·10⁶ and
  8·10⁶), ``--cli-repeat`` runs each: per length the median wall time, its spread, the CPU time,
  the load average and the zstd-3 floor measured on that run's log right after it; then the
  marginal rate (t(N2) − t(N1)) / (N2 − N1) in slots/s and MB/s of chunk records, the floor's
  marginal on the same logs and the ratio floor ÷ command (target >= 1.5), the fixed cost
  (start-up, imports, the DARE, loading the compiled loop: the line's intercept), the host's steal
  share over the runs, and the marginal rate against the in-process rate above.
Targets: >= 1.5x the one-core zstd-3 floor; >= 10x the per-message path; the simulator within 5x
of the floor; < 500 MB peak for 10^8 slots.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from bench_mcap_writer import bench_baseline, encoded_messages
from floors import compression_floor, describe, measure_floors, scaling
from timing import add_cli_flags, cold_command, environment

from aoi_trace import kernel
from aoi_trace.commands.memory import keep_freed_memory
from aoi_trace.commands.record import record
from aoi_trace.config import RunConfig
from aoi_trace.simulator import concat_blocks, simulate

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
from oracle import oracle  # noqa: E402

CASES: dict[int, dict[str, Any]] = {
    1: {"A": 1.0, "channel": "geometric:p=0.1", "policy": "meas"},
    4: {"A": str(np.diag([1.0, 0.9, 0.8, 1.02]).tolist()), "channel": "geometric:p=0.1", "policy": "meas"},
}


def bench_record(cfg: RunConfig, slots: int, tmp: Path, tag: str, repeat: int) -> tuple[float, int]:
    """Best record time of ``repeat`` runs, each beside a floor pass over its own log's chunks."""
    out = tmp / f"record-{tag}.mcap"
    best_rec = best_floor = float("inf")
    speedup = float("nan")
    size = 0
    floors = None
    for i in range(repeat):
        t = time.perf_counter()
        res = record(cfg, out=out, slots=slots, seed=1, force=True)
        dt = time.perf_counter() - t
        floors = measure_floors(out, level=3, repeat=1)
        if i == repeat - 1:
            speedup = scaling(out, level=3)[0]
        out.unlink()
        size = res.bytes
        best_rec, best_floor = min(best_rec, dt), min(best_floor, floors.compress_s)
        print(
            f"      run {i + 1}: record {dt:6.2f} s ({slots / dt / 1e6:5.2f} M slots/s), zstd 3 floor "
            f"{floors.compress_s:6.2f} s ({slots / floors.compress_s / 1e6:5.2f} M slots/s): "
            f"ratio {floors.compress_s / dt:4.2f}x"
        )
    assert floors is not None
    print("      " + describe(floors).replace("\n", "\n      "))
    print(
        f"      the machine's ceiling: zstd 3 on 2 threads runs {speedup:.2f}x as fast as on one here (2.00 on two "
        "free cores)"
    )
    print(
        f"      best of {repeat}: record {best_rec:6.2f} s, floor {best_floor:6.2f} s: "
        f"record is {best_floor / best_rec:4.2f}x the one-core zstd-3 floor (target >= 1.5); "
        f"log {size / 1e6:,.0f} MB; its chunks {floors.stored_bytes / floors.level_bytes - 1:+.2%} in size "
        f"against zstd 3"
    )
    return best_rec, size


def bench_simulator(cfg: RunConfig, slots: int) -> float:
    t = time.perf_counter()
    for _ in simulate(cfg, slots=slots, seed=1):
        pass
    return time.perf_counter() - t


def bench_floor(d: int, slots: int) -> float:
    rng = np.random.default_rng(1)
    t = time.perf_counter()
    for _ in range(0, slots, 1 << 17):
        rng.standard_normal((1 << 17, d))
    return time.perf_counter() - t


def bench_oracle(cfg: RunConfig, slots: int) -> float:
    rng = np.random.default_rng(1)
    W = rng.standard_normal((slots, cfg.system.d))
    Y = cfg.channel.sample(rng, slots)
    t = time.perf_counter()
    oracle(cfg.system.A, cfg.system.B, cfg.system.K, lambda y: int(cfg.policy(np.array([y]))[0]), W, Y, slots)
    return time.perf_counter() - t


def peak_memory(slots: int, tmp: Path) -> str:
    if not Path("/usr/bin/time").exists():
        return "n/a (/usr/bin/time is not installed)"
    cli = str(Path(sys.executable).parent / "aoi-trace")
    out = tmp / "memory.mcap"
    cmd = ["/usr/bin/time", "-v", cli, "record", "--slots", str(slots), "-o", str(out), "--quiet", "--json"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    out.unlink(missing_ok=True)
    lines = [ln.strip() for ln in proc.stderr.splitlines()]
    keep = [ln for ln in lines if ln.startswith(("Maximum resident", "Elapsed (wall"))]
    return "; ".join(keep) + f"; record said {proc.stdout.strip()}"


def cli_section(args: argparse.Namespace, tmp: Path, in_process: dict[int, float]) -> None:
    """``aoi-trace record`` of each case, cold, at two lengths, against the zstd-3 floor of the same logs."""
    env = environment(tmp)
    lengths = tuple(args.cli_lengths)
    for d in args.cli_d:
        case = CASES[d]

        def log(n: int, d: int = d) -> Path:
            return tmp / f"cli-d{d}-{n}.mcap"

        def argv(n: int, d: int = d, case: dict[str, Any] = case) -> list[str]:
            flags = ["--A", str(case["A"]), "--channel", case["channel"], "--policy", case["policy"], "--seed", "1"]
            return ["record", *flags, "--slots", str(n), "-o", str(log(n)), "--force", "--quiet"]

        cold = cold_command(f"aoi-trace record, d = {d}", argv, lengths, repeat=args.cli_repeat, env=env,
                            floor=compression_floor(log))  # fmt: skip
        if cold.marginal_s > 0:
            rate = 1 / cold.marginal_s
            if d in in_process:
                print(f"  marginal rate {rate / 1e6:.2f} M slots/s: {rate / in_process[d]:.2f}x the in-process rate "
                      f"({in_process[d] / 1e6:.2f} M slots/s)")  # fmt: skip
        for n in lengths:
            log(n).unlink(missing_ok=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--slots", type=int, default=4_000_000)
    ap.add_argument("--repeat", type=int, default=3, help="record runs per case, each beside a floor pass")
    ap.add_argument("--d", type=int, nargs="+", choices=sorted(CASES), default=sorted(CASES), help="cases (1 4)")
    ap.add_argument("--baseline-slots", type=int, default=200_000)
    ap.add_argument("--oracle-slots", type=int, default=20_000)
    ap.add_argument("--memory-slots", type=int, default=100_000_000, help="0 to skip the memory run")
    add_cli_flags(ap, (200_000, 800_000))
    ap.add_argument("--cli-d", type=int, nargs="+", choices=sorted(CASES), default=[1], help="cases of the cold runs")
    args = ap.parse_args()
    keep_freed_memory()  # as the command line does (aoi_trace/commands/memory.py)
    tmp = Path(tempfile.mkdtemp(prefix="aoi-bench-"))
    try:
        print(f"{args.slots:,} slots per run, zstd (record's default level), channel geometric:p=0.1, policy meas")
        t = time.perf_counter()
        for _ in simulate(RunConfig.build(CASES[1]), slots=1_000, seed=1):
            pass
        t_first = time.perf_counter() - t
        t = time.perf_counter()
        kernel.load()
        print(
            f"first simulated block in this process (1,000 slots): {t_first:.3f} s; loading the compiled loop "
            f"({'the C loop, loaded with the module' if kernel.compiled_c else 'numba and its cached loop'}), "
            f"which longer runs pay: {time.perf_counter() - t:.2f} s"
        )
        in_process: dict[int, float] = {}
        for d in args.d:
            cfg = RunConfig.build(CASES[d])
            print(f"d={d}:")
            dt, size = bench_record(cfg, args.slots, tmp, f"d{d}", args.repeat)
            rate = in_process[d] = args.slots / dt
            print(f"      record {dt:6.2f} s = {rate / 1e6:5.2f} M slots/s, {size / args.slots:5.1f} bytes/slot")
            if d == 1:
                # the per-message path on a slice of the same run, scaled to the full slot count
                block = concat_blocks(list(simulate(cfg, slots=args.baseline_slots, seed=1)))
                t = time.perf_counter()
                messages = encoded_messages(block)
                t_encode = time.perf_counter() - t
                t_write = bench_baseline(messages, tmp / "baseline.mcap")
                scale = args.slots / args.baseline_slots
                per_msg = (t_encode + t_write) * scale
                print(
                    f"      per-message path (protobuf encode + Writer.add_message): {per_msg:6.2f} s scaled "
                    f"from {args.baseline_slots:,} slots = {args.slots / per_msg / 1e6:5.3f} M slots/s; "
                    f"record is {per_msg / dt:5.1f}x faster"
                )
            t_sim = bench_simulator(cfg, args.slots)
            t_floor = bench_floor(d, args.slots)
            t_oracle = bench_oracle(cfg, args.oracle_slots) * args.slots / args.oracle_slots
            print(
                f"      simulator alone {t_sim:6.3f} s ({args.slots / t_sim / 1e6:5.2f} M slots/s): "
                f"{t_sim / t_floor:4.1f}x the normal-drawing floor ({t_floor:5.3f} s), "
                f"{t_oracle / t_sim:7.0f}x faster than the per-slot oracle ({t_oracle:7.1f} s scaled "
                f"from {args.oracle_slots:,} slots)"
            )
        if args.memory_slots:
            print(
                f"peak memory of a {args.memory_slots:,}-slot record (d=1, zstd): {peak_memory(args.memory_slots, tmp)}"
            )
        if not args.no_cli:
            cli_section(args, tmp, in_process)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
