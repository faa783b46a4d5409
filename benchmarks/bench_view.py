"""Streaming a log into a Rerun ``.rrd`` with the columnar API, against a loop of per-slot ``rr.log`` calls.

usage: python benchmarks/bench_view.py [--slots N] [--baseline-slots N] [--repeat R]
       [--no-cli] [--cli-lengths N1 N2] [--cli-repeat R] [--cli-max-points N]

Records a 10⁶-slot log (d = 1, A = 0.9, geometric:p=0.2, the exact optimum) and times
``aoi_trace.commands.view.view_log`` writing every slot of it (``max_points=0``: no decimation, so both
sides send the same rows) into an ``.rrd``, log reading included. The baseline sends the same
entities and values with one ``rr.log`` call per entity per slot (``set_time`` on both timelines
first), on the first ``--baseline-slots`` slots (the values precomputed, reading excluded), scaled
to the whole log. The default decimated view (``--max-points`` 10⁵) is timed too. Target: >= 50x.

Then, unless ``--no-cli``, ``aoi-trace view LOG --save OUT.rrd`` as a user runs it, cold (fresh
processes, bytecode cached, ``timing.cold_command``), on logs of the same case at two lengths
(``--cli-lengths``, 2·10⁵ and 6·10⁵ slots by default: both decimated at the default
``--max-points``; ``--cli-max-points 0`` sends every slot, as the in-process figure above does),
``--cli-repeat`` runs each: per length the median wall time, its spread, the CPU time and the load
average; then the marginal rate (t(N2) − t(N1)) / (N2 − N1) in slots/s, the fixed cost (start-up,
imports, rerun's among them, the recording's set-up: the line's intercept) and the host's steal
share over the runs.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
import rerun as rr
from timing import add_cli_flags, cold_command, environment

from aoi_trace.commands.record import record
from aoi_trace.commands.view import Target, view_log
from aoi_trace.config import RunConfig
from aoi_trace.model import FTable
from aoi_trace.recorders.mcaplog.reader import open_log
from aoi_trace.recorders.viewer import sink as rs

CASE = {"A": 0.9, "channel": "geometric:p=0.2", "policy": "optimal"}


def per_slot_baseline(log_path: Path, slots: int, out: Path) -> tuple[float, int, int]:
    """(seconds, slots, rr.log calls) of logging the first ``slots`` slots one rr.log call at a time."""
    with open_log(log_path) as log:
        config, parts = log.config, []
        got = 0
        for block in log.blocks():
            parts.append(block)
            got += len(block)
            if got >= slots:
                break
    slot = np.concatenate([b.slot for b in parts])[:slots]
    x = np.concatenate([b.x for b in parts])[:slots]
    x_hat = np.concatenate([b.x_hat for b in parts])[:slots]
    aoi = np.concatenate([b.aoi for b in parts])[:slots]
    sample_slot = np.concatenate([b.samples.slot for b in parts])
    sample_wait = np.concatenate([b.samples.wait for b in parts])
    dep_slot = np.concatenate([b.departures.slot for b in parts])
    dep_y = np.concatenate([b.departures.transmission for b in parts])
    sq = np.sum((x - x_hat) ** 2, axis=1)
    fa = FTable(np.array(config["A"]), np.array(config["Sigma"]))(aoi)
    count = np.arange(1, slot.size + 1)
    sq_avg, f_avg = np.cumsum(sq) / count, np.cumsum(fa) / count
    samples = dict(zip(sample_slot.tolist(), sample_wait.tolist(), strict=True))
    departures = dict(zip(dep_slot.tolist(), dep_y.tolist(), strict=True))
    slot_ns = int(config["slot_ns"])

    rec = rr.RecordingStream(rs.APPLICATION_ID)
    rec.save(out)
    calls = 0
    t = time.perf_counter()
    for i, n in enumerate(slot.tolist()):
        rec.set_time(rs.TIMELINE_SLOT, sequence=n)
        rec.set_time(rs.TIMELINE_TIME, duration=np.timedelta64(n * slot_ns, "ns"))
        rec.log("/plant/x/0", rr.Scalars(x[i, 0]))
        rec.log("/estimator/x_hat/0", rr.Scalars(x_hat[i, 0]))
        rec.log(rs.ENTITY_AOI, rr.Scalars(float(aoi[i])))
        rec.log(rs.ENTITY_SQ_ERROR, rr.Scalars(sq[i]))
        rec.log(rs.ENTITY_SQ_ERROR_AVG, rr.Scalars(sq_avg[i]))
        rec.log(rs.ENTITY_F_AOI_AVG, rr.Scalars(f_avg[i]))
        calls += 6
        if n in samples:
            rec.log(rs.ENTITY_SAMPLES, rr.Scalars(float(samples[n])))
            calls += 1
        if n in departures:
            rec.log(rs.ENTITY_DEPARTURES, rr.Scalars(float(departures[n])))
            calls += 1
    rec.flush()
    rec.disconnect()
    return time.perf_counter() - t, int(slot.size), calls


def cli_section(args: argparse.Namespace, tmp: Path) -> None:
    """``aoi-trace view LOG --save OUT.rrd`` cold, at two lengths."""
    lengths = tuple(args.cli_lengths)

    def log(n: int) -> Path:
        return tmp / f"cli-{n}.mcap"

    for n in lengths:
        record(RunConfig.build(CASE), out=log(n), slots=n, seed=1, force=True)
    points = [] if args.cli_max_points is None else ["--max-points", str(args.cli_max_points)]
    name = "aoi-trace view --save OUT.rrd" + (f" --max-points {args.cli_max_points}" if points else "")
    save = ["--save", str(tmp / "cli.rrd"), "--force", *points]
    cold_command(name, lambda n: ["view", str(log(n)), *save], lengths, repeat=args.cli_repeat, env=environment(tmp))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--slots", type=int, default=1_000_000)
    ap.add_argument("--baseline-slots", type=int, default=10_000)
    ap.add_argument("--repeat", type=int, default=3)
    add_cli_flags(ap, (200_000, 600_000))
    ap.add_argument("--cli-max-points", type=int, default=None, help="view's --max-points in the cold runs")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="aoi-bench-view-"))
    try:
        log = tmp / "bench.mcap"
        record(RunConfig.build(CASE), out=log, slots=args.slots, seed=1)
        best_full = best_dec = float("inf")
        for _ in range(args.repeat):
            t = time.perf_counter()
            full, _ = view_log(log, Target(kind="save", path=tmp / "full.rrd", force=True), max_points=0)
            best_full = min(best_full, time.perf_counter() - t)
            t = time.perf_counter()
            dec, _ = view_log(log, Target(kind="save", path=tmp / "dec.rrd", force=True))
            best_dec = min(best_dec, time.perf_counter() - t)
        assert full.slots == args.slots and full.rows[rs.ENTITY_AOI] == args.slots
        t_base, base_slots, calls = per_slot_baseline(log, args.baseline_slots, tmp / "base.rrd")
        t_scaled = t_base * args.slots / base_slots
        rows = sum(full.rows.values())
        print(
            f"{args.slots:,}-slot log ({log.stat().st_size / 1e6:.0f} MB), d = 1: "
            f"{rows:,} rows in {len(full.rows)} entities"
        )
        print(
            f"columnar, every slot:      {best_full:7.2f} s = {args.slots / best_full / 1e6:5.2f} M slots/s, "
            f".rrd {(tmp / 'full.rrd').stat().st_size / 1e6:.0f} MB (log reading included)"
        )
        print(
            f"columnar, default decimation ({sum(dec.rows.values()):,} rows): {best_dec:7.2f} s, "
            f".rrd {(tmp / 'dec.rrd').stat().st_size / 1e6:.0f} MB"
        )
        print(
            f"per-slot rr.log loop:      {t_scaled:7.2f} s (scaled from {base_slots:,} slots, {calls:,} calls: "
            f"{t_base / calls * 1e6:.1f} µs per call)"
        )
        print(f"ratio: columnar streaming is {t_scaled / best_full:5.0f}x faster than per-slot rr.log (target >= 50x)")
        if not args.no_cli:
            cli_section(args, tmp)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
