"""Sweeps of many points: the cost per point of a 1,000-point sweep beside that of a 100-point one.

usage: python benchmarks/bench_sweep_points.py [--points N N ...] [--slots S] [--workers W] [--repeat R]

Each sweep is the same four model points (A = 0.9; geometric:p=0.2 and 0.4; zero-wait and MEAS)
times N/4 seeds, every point ``--slots`` slots (1,000 by default), so that the tasks cost the same
whatever N and what changes with N is the sweep's own bookkeeping: submitting, gathering, and
rewriting the Parquet file. On a LocalCluster of ``--workers`` processes (started, and each worker
warmed up by a task that imports the package and loads the compiled loop, outside the timing), the
sizes are interleaved ``--repeat`` times and the best of each kept. Prints, per N:

- the wall time of ``run_sweep`` per point, and the mean task time measured inside the workers;
- the bookkeeping per point: (wall × workers − Σ task time) / N, everything that is not a task;
- how often the Parquet file was rewritten and the time that took (``write_results``, timed in
  this process), per point;
- the ratio of the per-point figures at the largest N to the smallest: flat bookkeeping is 1.0.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import aoi_trace.commands.sweep as sweep_mod
from aoi_trace.commands.sweep import Sweep, dask_client, load_sweep, run_sweep

CHANNELS = ("geometric:p=0.2", "geometric:p=0.4")
POLICIES = ("zero-wait", "meas")


def grid(tmp: Path, points: int, slots: int) -> Sweep:
    if points % (len(CHANNELS) * len(POLICIES)):
        raise SystemExit(f"--points must be multiples of {len(CHANNELS) * len(POLICIES)}, got {points}")
    seeds = list(range(points // (len(CHANNELS) * len(POLICIES))))
    spec = tmp / f"points-{points}.toml"
    channels = ", ".join(f'"{c}"' for c in CHANNELS)
    policies = ", ".join(f'"{p}"' for p in POLICIES)
    spec.write_text(
        f"slots = {slots}\nseeds = {seeds}\n[base]\nA = 0.9\n[grid]\nchannel = [{channels}]\npolicy = [{policies}]\n"
    )
    sweep = load_sweep(spec)
    assert len(sweep.points) == points
    return sweep


def _warm() -> None:
    """Import the package and load the simulator's compiled loop, as a worker's first tasks would."""
    import aoi_trace.analysis.report  # noqa: F401
    import aoi_trace.commands.record  # noqa: F401
    from aoi_trace import kernel

    kernel.load()


class WriteTimer:
    """Wraps ``write_results`` in the sweep module: counts the rewrites and sums their time."""

    def __init__(self, write: Callable[..., None]) -> None:
        self.write, self.count, self.seconds = write, 0, 0.0

    def __call__(self, *args: Any, **kwargs: Any) -> None:
        t = time.perf_counter()
        self.write(*args, **kwargs)
        self.seconds += time.perf_counter() - t
        self.count += 1


def one_sweep(client: Any, sweep: Sweep, out: Path) -> tuple[float, float, int, float]:
    """(wall, Σ task seconds, Parquet rewrites, seconds in them) of one ``run_sweep``."""
    import pandas as pd

    timer = WriteTimer(sweep_mod.write_results)
    sweep_mod.write_results = timer
    try:
        res = run_sweep(sweep, out, client=client, force=True)
    finally:
        sweep_mod.write_results = timer.write
    assert res.ran == len(sweep.points) and res.failed == 0, res
    busy = float(pd.read_parquet(out)["seconds"].sum())
    out.unlink()
    return res.seconds, busy, timer.count, timer.seconds


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    ap.add_argument("--points", type=int, nargs="+", default=[100, 1000], help="sweep sizes (default 100 1000)")
    ap.add_argument("--slots", type=int, default=1_000, help="slots per point (default 1000)")
    ap.add_argument("--workers", type=int, default=2, help="LocalCluster worker processes (default 2)")
    ap.add_argument("--repeat", type=int, default=2, help="runs per size, interleaved, best kept (default 2)")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="aoi-bench-sweep-points-"))
    try:
        sweeps = {n: grid(tmp, n, args.slots) for n in args.points}
        t = time.perf_counter()
        with dask_client(None, workers=args.workers, timeout=60) as client:
            start = time.perf_counter() - t
            client.run(_warm)
            best: dict[int, tuple[float, float, int, float]] = {}
            for i in range(args.repeat):
                for n, sweep in sweeps.items():
                    run = one_sweep(client, sweep, tmp / f"points-{n}-{i}.parquet")
                    print(
                        f"  run {i + 1}, {n:5,} points: {run[0]:6.2f} s wall, {run[0] / n * 1e3:6.2f} ms/point, "
                        f"{run[2]} Parquet rewrites ({run[3]:.2f} s)"
                    )
                    if n not in best or run[0] < best[n][0]:
                        best[n] = run
        print(
            f"{args.slots:,} slots per point (A = 0.9, {len(CHANNELS)} channels × {len(POLICIES)} policies × seeds), "
            f"record + analyze each; LocalCluster of {args.workers} workers (start {start:.1f} s); "
            f"best of {args.repeat}"
        )
        per: dict[int, tuple[float, float, float]] = {}
        for n in args.points:
            wall, busy, writes, t_write = best[n]
            overhead = (wall * args.workers - busy) / n
            per[n] = (wall / n, overhead, t_write / n)
            print(
                f"{n:6,} points: {wall:6.2f} s wall = {wall / n * 1e3:6.2f} ms/point; "
                f"mean task {busy / n * 1e3:6.2f} ms; bookkeeping {overhead * 1e3:6.2f} ms/point; "
                f"{writes:3d} Parquet rewrites, {t_write / n * 1e3:5.2f} ms/point"
            )
        lo, hi = min(args.points), max(args.points)
        if lo != hi:
            print(
                f"{hi:,} against {lo:,} points, per point: wall {per[hi][0] / per[lo][0]:4.2f}x, bookkeeping "
                f"{per[hi][1] / per[lo][1]:4.2f}x, Parquet rewrites {per[hi][2] / max(per[lo][2], 1e-12):4.2f}x "
                f"(flat = 1.00)"
            )
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
