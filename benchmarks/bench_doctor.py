"""Speed of ``info``, ``info --check`` and ``recover``, against baselines measured in the same run.

usage: python benchmarks/bench_doctor.py [--slots N] [--repeat N]

Records one zstd log (d = 1, with noise) and prints, best of ``--repeat``:
- ``describe`` (``aoi-trace info``), against one pass of the reader (``open_log(...).blocks()``);
- ``check`` (``info --check``: every chunk decompressed and CRC-checked twice, the data and summary
  CRCs, every message header and the contract), against the same reader pass;
- ``recover`` of the log cut in the middle of a chunk, against copying the file (``shutil.copyfile``)
  and against the reader pass (recover reads the kept chunks back whole before renaming).
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
from pathlib import Path

from timing import best_of

from aoi_trace.commands.record import record
from aoi_trace.config import RunConfig
from aoi_trace.recorders.mcaplog.doctor import check, describe, recover
from aoi_trace.recorders.mcaplog.reader import open_log

CASE = {"A": 1.0, "channel": "geometric:p=0.1", "policy": "meas"}


def read_all(path: Path) -> int:
    with open_log(path) as log:
        return sum(len(b) for b in log.blocks())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--slots", type=int, default=1_000_000)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "run.mcap"
        record(RunConfig.build(CASE), out=path, slots=args.slots, seed=1)
        size = path.stat().st_size
        data = path.read_bytes()
        cut = Path(tmp) / "cut.mcap"
        cut.write_bytes(data[: len(data) // 2 + 12345])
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


if __name__ == "__main__":
    main()
