"""Speed of ``info``, ``info --check`` and ``recover``, against baselines measured in the same run.

usage: python benchmarks/bench_doctor.py [--slots N] [--repeat N] [--no-cli] [--cli-lengths N1 N2] [--cli-repeat R]

Records one zstd log (d = 1, with noise) and prints, best of ``--repeat``:
- ``describe`` (``aoi-trace info``), against one pass of the reader (``open_log(...).blocks()``);
- ``check`` (``info --check``: every chunk decompressed and CRC-checked twice, the data and summary
  CRCs, every message header and the contract), against the same reader pass;
- ``recover`` of the log cut in the middle of a chunk, against copying the file (``shutil.copyfile``)
  and against the reader pass (recover reads the kept chunks back whole before renaming).

Then, unless ``--no-cli``, the three as a user runs them, cold (fresh processes, bytecode cached,
``timing.cold_command``): ``aoi-trace info LOG``, ``aoi-trace info --check LOG`` and ``aoi-trace
recover CUT -o FIXED --force`` (the log cut as above), on logs of the same case at two lengths
(``--cli-lengths``, 2·10⁵ and 8·10⁵ slots by default), ``--cli-repeat`` runs each: per length the
median wall time, its spread, the CPU time and the load average; then the marginal rate
(t(N2) − t(N1)) / (N2 − N1) in slots/s, the fixed cost (start-up and imports: the line's
intercept) and the host's steal share over the runs.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
from pathlib import Path

from timing import add_cli_flags, best_of, cold_command, environment

from aoi_trace.commands.record import record
from aoi_trace.config import RunConfig
from aoi_trace.recorders.mcaplog.doctor import check, describe, recover
from aoi_trace.recorders.mcaplog.reader import open_log

CASE = {"A": 1.0, "channel": "geometric:p=0.1", "policy": "meas"}


def read_all(path: Path) -> int:
    with open_log(path) as log:
        return sum(len(b) for b in log.blocks())


def cut_copy(path: Path, cut: Path) -> None:
    """``path`` cut in the middle of a chunk (half its bytes and some), written to ``cut``."""
    data = path.read_bytes()
    cut.write_bytes(data[: len(data) // 2 + 12345])


def cli_section(args: argparse.Namespace, tmp: Path) -> None:
    """``aoi-trace info``, ``info --check`` and ``recover``, cold, at two lengths."""
    env, lengths = environment(tmp), tuple(args.cli_lengths)

    def log(n: int) -> Path:
        return tmp / f"cli-{n}.mcap"

    def cut(n: int) -> Path:
        return tmp / f"cli-{n}-cut.mcap"

    for n in lengths:
        record(RunConfig.build(CASE), out=log(n), slots=n, seed=1, force=True)
        cut_copy(log(n), cut(n))
    fixed = str(tmp / "cli-fixed.mcap")
    for name, argv in (
        ("aoi-trace info", lambda n: ["info", str(log(n))]),
        ("aoi-trace info --check", lambda n: ["info", "--check", str(log(n))]),
        ("aoi-trace recover (the log cut at half)", lambda n: ["recover", str(cut(n)), "-o", fixed, "--force"]),
    ):
        cold_command(name, argv, lengths, repeat=args.cli_repeat, env=env)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--slots", type=int, default=1_000_000)
    ap.add_argument("--repeat", type=int, default=3)
    add_cli_flags(ap, (200_000, 800_000))
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "run.mcap"
        record(RunConfig.build(CASE), out=path, slots=args.slots, seed=1)
        size = path.stat().st_size
        cut = Path(tmp) / "cut.mcap"
        cut_copy(path, cut)
        out = Path(tmp) / "fixed.mcap"
        copy = Path(tmp) / "copy.mcap"

        t_read = best_of(lambda: read_all(path), args.repeat)
        t_copy = best_of(lambda: shutil.copyfile(cut, copy), args.repeat)
        t_info = best_of(lambda: describe(path), args.repeat)
        t_check = best_of(lambda: check(path), args.repeat)
        t_recover = best_of(lambda: recover(cut, out, force=True), args.repeat)
        kept = recover(cut, out, force=True).slots

    print(f"log: {args.slots:,} slots, {size / 1e6:.1f} MB (zstd, d = 1, with noise)")
    print(f"baseline read (open_log().blocks())   {t_read:8.3f} s  {args.slots / t_read / 1e6:6.2f} M slots/s")
    print(f"info (describe)                       {t_info:8.3f} s  {t_info / t_read:6.2f} x the read")
    print(f"info --check (check)                  {t_check:8.3f} s  {t_check / t_read:6.2f} x the read")
    print(
        f"recover of the log cut at half        {t_recover:8.3f} s  {t_recover / t_copy:6.2f} x copying the cut "
        f"file ({t_copy:.3f} s), {t_recover / (t_read / 2):.2f} x reading its half; kept {kept:,} slots"
    )
    if not args.no_cli:
        with tempfile.TemporaryDirectory() as tmp:
            cli_section(args, Path(tmp))


if __name__ == "__main__":
    main()
