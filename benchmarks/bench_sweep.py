"""Sweep scaling on Dask: a 24-point grid on two local worker processes against one, and Dask's overhead.

usage: python benchmarks/bench_sweep.py [--slots N] [--repeat R]
       [--no-cli] [--cli-lengths N1 N2] [--cli-repeat R] [--cli-slots S]

The grid: A = 0.9, geometric(p) for 6 values of p, zero-wait / MEAS / optimal / constant:g=2, one
seed: 24 tasks, each simulating, recording to MCAP (a temporary file) and analyzing the log. It
prints, on this machine:

- the tasks run one after another in this process, no Dask (the baseline of the tasks' own time);
- the sweep (``run_sweep``, Parquet included) on a LocalCluster of 1 and of 2 worker processes,
  wall time from the first submit to the last row (the clusters' start, timed on their own, and a
  warm-up call per worker that imports the package and loads the compiled loop, are outside it);
- the speed-up of 2 workers over 1 (target >= 1.7x on 2 cores), and Dask's overhead per task:
  (wall × workers − Σ task time measured inside the worker) / tasks, relative to the mean task time;
- the tasks' CPU time over their wall time: about 1.0 to 1.2 on an idle machine (a task's reader
  and writer use a helper thread a little); clearly lower means other processes took the cores,
  and the speed-up measured then says more about the machine than about the sweep.

The three are interleaved ``--repeat`` times and the best of each is kept, so that the load of a
shared machine weighs on all alike. With the default 10⁶ slots a task takes about 0.6 s; at 2·10⁵
slots (0.14 s) the ratio is within the noise of a shared 2-core machine (1.5x to 1.8x seen).

Then, unless ``--no-cli``, ``aoi-trace sweep SWEEP.toml -o OUT.parquet --workers 2 --force`` as a
user runs it, cold (fresh processes, bytecode cached, ``timing.cold_command``), on sweeps of two
sizes (``--cli-lengths``, 2 and 26 points by default: MEAS, A = 0.9, geometric:p=0.3, one point
per seed, ``--cli-slots`` slots each, 10⁵ by default), ``--cli-repeat`` runs each (2 by default:
each run starts a local cluster): per size the median wall time, its spread, the CPU time (the
workers' included once the command has reaped them) and the load average; then the marginal cost
per point (t(N2) − t(N1)) / (N2 − N1) on 2 workers, the fixed cost (start-up, imports, the local
cluster's start and its workers' imports: the line's intercept), the host's steal share over the
runs, and the marginal cost per point times the workers against one such task's time in this
process (best of 3; 1.00 means the cluster costs nothing per point).
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from contextlib import ExitStack
from pathlib import Path

from timing import add_cli_flags, best_of, cold_command, environment

from aoi_trace.commands.sweep import Sweep, dask_client, load_sweep, run_point, run_sweep

PS = (0.15, 0.2, 0.3, 0.4, 0.5, 0.6)
POLICIES = ("zero-wait", "meas", "optimal", "constant:g=2")


def grid(tmp: Path, slots: int) -> Sweep:
    spec = tmp / "bench.toml"
    channels = ", ".join(f'"geometric:p={p}"' for p in PS)
    policies = ", ".join(f'"{p}"' for p in POLICIES)
    spec.write_text(
        f"slots = {slots}\nseeds = [1]\n[base]\nA = 0.9\n[grid]\nchannel = [{channels}]\npolicy = [{policies}]\n"
    )
    sweep = load_sweep(spec)
    assert len(sweep.points) == 24
    return sweep


def _warm() -> None:
    """Import the package and load the simulator's compiled loop (numba), as a first task would."""
    import aoi_trace.analysis.report  # noqa: F401
    import aoi_trace.commands.record  # noqa: F401
    from aoi_trace import kernel
    from aoi_trace.config import RunConfig
    from aoi_trace.simulator import simulate

    for _ in simulate(RunConfig.build({}), slots=1_000, seed=0):
        pass
    kernel.load()  # a 1,000-slot block is interpreted: load the compiled loop the timed tasks use


def serial(sweep: Sweep) -> tuple[float, float, float]:
    """Wall time, Σ task time and Σ task CPU time of the tasks in this process, one after another."""
    t = time.perf_counter()
    rows = [run_point(p) for p in sweep.points]
    wall = time.perf_counter() - t
    assert all(r.error is None for r in rows), [r.error for r in rows if r.error]
    return wall, sum(r.seconds or 0.0 for r in rows), sum(r.cpu_seconds or 0.0 for r in rows)


def on_dask(client: object, sweep: Sweep, tmp: Path, tag: str) -> tuple[float, float, float]:
    """(wall of run_sweep, Σ task time, Σ task CPU time measured inside the workers) of one run on ``client``."""
    import pandas as pd

    out = tmp / f"{tag}.parquet"
    res = run_sweep(sweep, out, client=client)
    assert res.ran == 24 and res.failed == 0
    df = pd.read_parquet(out)
    return res.seconds, float(df["seconds"].sum()), float(df["cpu_seconds"].sum())


CLI_WORKERS = 2


def cli_section(args: argparse.Namespace, tmp: Path) -> None:
    """``aoi-trace sweep`` on a local cluster, cold, at two numbers of points."""
    lengths = tuple(args.cli_lengths)
    for n in lengths:
        seeds = ", ".join(str(s) for s in range(1, n + 1))
        (tmp / f"cli-{n}.toml").write_text(
            f'slots = {args.cli_slots}\nseeds = [{seeds}]\n[base]\nA = 0.9\nchannel = "geometric:p=0.3"\n'
            '[grid]\npolicy = ["meas"]\n'
        )
    point = load_sweep(tmp / f"cli-{lengths[0]}.toml").points[0]
    task_s = best_of(lambda: run_point(point), 3)  # one task in this process, warm: what a point costs a worker
    out = ["-o", str(tmp / "cli.parquet"), "--workers", str(CLI_WORKERS), "--force"]
    cold = cold_command(f"aoi-trace sweep --workers {CLI_WORKERS} ({args.cli_slots:,} slots per point)",
                        lambda n: ["sweep", str(tmp / f"cli-{n}.toml"), *out], lengths, repeat=args.cli_repeat,
                        env=environment(tmp), unit="points")  # fmt: skip
    if cold.marginal_s > 0:
        print(f"  marginal {cold.marginal_s:.3f} s per point on {CLI_WORKERS} workers: x {CLI_WORKERS} workers = "
              f"{cold.marginal_s * CLI_WORKERS / task_s:.2f}x one task's time in this process ({task_s:.3f} s, "
              "best of 3; 1.00 = the cluster costs nothing per point)")  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--slots", type=int, default=1_000_000, help="slots per point (default 1000000)")
    ap.add_argument("--repeat", type=int, default=2, help="runs per measurement, best kept (default 2)")
    add_cli_flags(ap, (2, 26), unit="points", repeat=2)
    ap.add_argument("--cli-slots", type=int, default=100_000, help="slots per point of the cold sweeps")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="aoi-bench-sweep-"))
    try:
        sweep = grid(tmp, args.slots)
        run_point(sweep.points[0])  # imports and caches, outside the timing
        with ExitStack() as stack:
            clients, starts = {}, {}
            for workers in (1, 2):
                t = time.perf_counter()
                clients[workers] = stack.enter_context(dask_client(None, workers=workers, timeout=30))
                starts[workers] = time.perf_counter() - t
                clients[workers].run(_warm)
            # interleaved, so that a change in the machine's load hits every measurement alike
            best: dict[object, tuple[float, float, float]] = {}
            for i in range(args.repeat):
                runs = {"serial": serial(sweep)}
                for workers, client in clients.items():
                    runs[workers] = on_dask(client, sweep, tmp, f"w{workers}-{i}")
                for k, v in runs.items():
                    best[k] = min(best.get(k, v), v)
        s_wall, s_busy, s_cpu = best["serial"]
        print(
            f"24 points × {args.slots:,} slots (A = 0.9, 6 p × {len(POLICIES)} policies), record + analyze each; "
            f"best of {args.repeat}"
        )
        print(
            f"serial, no Dask:        {s_wall:6.2f} s wall   mean task {s_busy / 24 * 1e3:6.1f} ms   "
            f"CPU/wall of the tasks {s_cpu / s_busy:4.2f}"
        )
        for workers in (1, 2):
            wall, busy, cpu = best[workers]
            overhead = (wall * workers - busy) / 24
            print(
                f"LocalCluster {workers} worker{'s' if workers > 1 else ' '}: {wall:6.2f} s wall   "
                f"mean task {busy / 24 * 1e3:6.1f} ms   Dask overhead/task {overhead * 1e3:6.1f} ms = "
                f"{overhead / (busy / 24):5.1%} of the task   CPU/wall of the tasks {cpu / busy:4.2f}   "
                f"(cluster start {starts[workers]:.2f} s)"
            )
        print(f"speed-up, 2 workers over 1: {best[1][0] / best[2][0]:.2f}x (target >= 1.7x)")
        print(f"1 worker against serial:    {best[1][0] / s_wall:.2f} (wall ratio; 1.00 = Dask costs nothing)")
        if not args.no_cli:
            cli_section(args, tmp)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
