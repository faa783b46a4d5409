"""Replay and compare, against record and analyze measured in the same run.

usage: python benchmarks/bench_replay.py [--slots N] [--repeat R] [--memory-slots N]
       [--no-cli] [--cli-lengths N1 N2] [--cli-repeat R]

Records the paper's A = 0.9, p = 0.2 case under zero-wait (with and without /plant/noise) and
prints, on this machine: the time of ``record`` (the baseline: simulate and write), of
``replay`` under optimal (read the log three times — survey, noise, transmission times — hash
it, simulate and write), of the replay of the noise-less twin (noise recovered from the state and
control), and of ``compare`` of the log and its replay (two passes over each log) next to
``analyze_log`` of both (one pass each), as ratios. With ``--memory-slots N`` it also records an
N-slot log and reports the peak memory of ``aoi-trace replay`` on it (``/usr/bin/time -v``):
memory is O(block), so it must not grow with N.

Then, unless ``--no-cli``, the two commands as a user runs them, cold (fresh processes, bytecode
cached, ``timing.cold_command``) at two lengths (``--cli-lengths``, 2·10⁵ and 8·10⁵ slots by
default), ``--cli-repeat`` runs each: ``aoi-trace record`` of the zero-wait case (the baseline;
its logs are the ones replayed), then ``aoi-trace replay --policy optimal`` of them; for each, per
length the median wall time, its spread, the CPU time and the load average, then the marginal rate
(t(N2) − t(N1)) / (N2 − N1) in slots/s, the fixed cost (start-up, imports, the optimum's theory for
replay, loading the compiled loop: the line's intercept) and the host's steal share over the runs;
last, replay's marginal time per slot against record's and its fixed cost beyond record's.

Targets: replay within 3x record, compare within 3x analyzing both, the paired E[f(Δ)] interval
>= 5x narrower than the unpaired one.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
from pathlib import Path

from timing import add_cli_flags, best_of, cold_command, environment, peak_memory

from aoi_trace.analysis.compare import compare_logs
from aoi_trace.analysis.report import analyze_log
from aoi_trace.commands.record import record
from aoi_trace.commands.replay import replay_log
from aoi_trace.config import RunConfig

CASE = {"A": 0.9, "channel": "geometric:p=0.2", "policy": "zero-wait"}


def cli_section(args: argparse.Namespace, tmp: Path) -> None:
    """``aoi-trace record`` and ``aoi-trace replay --policy optimal`` of its logs, cold, at two lengths."""
    env, lengths = environment(tmp), tuple(args.cli_lengths)

    def log(n: int) -> Path:
        return tmp / f"cli-{n}.mcap"

    flags = ["--A", str(CASE["A"]), "--channel", str(CASE["channel"]), "--policy", str(CASE["policy"]), "--seed", "1"]
    record_cold = cold_command("aoi-trace record (zero-wait; the baseline, and the logs replayed)",
                               lambda n: ["record", *flags, "--slots", str(n), "-o", str(log(n)), "--force", "--quiet"],
                               lengths, repeat=args.cli_repeat, env=env)  # fmt: skip
    replayed = ["--policy", "optimal", "-o", str(tmp / "cli-replayed.mcap"), "--force", "--quiet"]
    replay_cold = cold_command("aoi-trace replay --policy optimal (those logs)",
                               lambda n: ["replay", str(log(n)), *replayed],
                               lengths, repeat=args.cli_repeat, env=env)  # fmt: skip
    if record_cold.marginal_s > 0 and replay_cold.marginal_s > 0:
        print(f"  replay's marginal time per slot {replay_cold.marginal_s / record_cold.marginal_s:.2f}x record's "
              f"(target within 3x); its fixed cost {replay_cold.fixed_s - record_cold.fixed_s:+.2f} s beyond "
              "record's")  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--slots", type=int, default=1_000_000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--memory-slots", type=int, default=0, help="also measure peak memory of replay on a log this long")
    add_cli_flags(ap, (200_000, 800_000))
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="aoi-bench-"))
    try:
        cfg = RunConfig.build(CASE)
        src, bare = tmp / "zw.mcap", tmp / "zw-bare.mcap"
        t_record = best_of(lambda: record(cfg, out=src, slots=args.slots, seed=1, force=True), args.repeat)
        record(cfg, out=bare, slots=args.slots, seed=1, with_noise=False)
        out = tmp / "opt.mcap"
        t_replay = best_of(lambda: replay_log(src, out=out, policy="optimal", force=True), args.repeat)
        t_bare = best_of(lambda: replay_log(bare, out=tmp / "b.mcap", policy="optimal", force=True), args.repeat)
        t_analyze = best_of(lambda: (analyze_log(src), analyze_log(out)), args.repeat)
        rep: dict = {}
        t_compare = best_of(lambda: rep.update(compare_logs(src, out).to_json()), args.repeat)
        n = args.slots / 1e6
        print(f"{args.slots:,} slots of A = 0.9, geometric:p=0.2, zero-wait replayed under optimal, d = 1")
        print(f"record (baseline)            {t_record:6.2f} s  {n / t_record:5.2f} M slots/s")
        print(
            f"replay, noise recorded       {t_replay:6.2f} s  {n / t_replay:5.2f} M slots/s  "
            f"{t_replay / t_record:4.2f}x record"
        )
        print(
            f"replay, noise recovered      {t_bare:6.2f} s  {n / t_bare:5.2f} M slots/s  "
            f"{t_bare / t_record:4.2f}x record"
        )
        print(f"analyze both logs (baseline) {t_analyze:6.2f} s")
        print(f"compare                      {t_compare:6.2f} s  {t_compare / t_analyze:4.2f}x analyzing both")
        print(
            f"interval widths, unpaired / paired: E[f(Δ)] {rep['ef_delta_width_ratio']:.1f}x, "
            f"squared error {rep['sq_error_width_ratio']:.2f}x"
        )
        if args.memory_slots:
            big = tmp / "big.mcap"
            record(cfg, out=big, slots=args.memory_slots, seed=1)
            argv = ["replay", str(big), "--policy", "optimal", "-o", str(tmp / "big-opt.mcap"), "--quiet"]
            print(
                f"peak memory of replay on {args.memory_slots:,} slots ({big.stat().st_size / 1e9:.1f} GB): "
                f"{peak_memory(argv)}"
            )
            small = ["replay", str(src), "--policy", "optimal", "-o", str(tmp / "small-opt.mcap"), "--quiet"]
            print(f"peak memory of replay on {args.slots:,} slots: {peak_memory(small)}")
        if not args.no_cli:
            cli_section(args, tmp)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
