"""Regenerate the logs in sample_logs/ byte for byte: `python scripts/make_sample_logs.py [DIR]`.

Each log is a short `aoi-trace record` run (under 1 MB) of one of the cases the tests read.
"""

from __future__ import annotations

import sys
from pathlib import Path

from aoi_trace.commands.cli import main

ROOT = Path(__file__).resolve().parent.parent

SAMPLES: dict[str, list[str]] = {
    # the paper's case A = 1, p = 0.1, under its two policies and the exact optimum
    "d1_zero_wait.mcap": ["--A", "1", "--channel", "geometric:p=0.1", "--policy", "zero-wait", "--slots", "6000"],
    "d1_meas.mcap": ["--A", "1", "--channel", "geometric:p=0.1", "--policy", "meas", "--slots", "6000"],
    "d1_optimal.mcap": ["--A", "0.9", "--channel", "geometric:p=0.2", "--policy", "optimal", "--slots", "6000"],
    # a 2-D plant with one input and correlated noise
    "d2_optimal.mcap": [
        "--A", "[[1.0, 0.1], [0.0, 0.95]]", "--B", "[[0], [1]]", "--sigma", "[[1, 0.3], [0.3, 0.5]]",
        "--channel", "poisson:mean=4", "--policy", "optimal", "--max-wait", "40", "--slots", "4000",
    ],
}  # fmt: skip


def make(directory: Path) -> list[Path]:
    directory.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, flags in SAMPLES.items():
        path = directory / name
        code = main(["record", *flags, "--seed", "2019", "-o", str(path), "--force", "--quiet"])
        if code != 0:
            raise SystemExit(f"recording {name} failed with exit status {code}")
        paths.append(path)
    return paths


if __name__ == "__main__":
    out = Path(sys.argv[1]) if len(sys.argv) > 1 else ROOT / "sample_logs"
    for p in make(out):
        print(f"{p.relative_to(out.parent) if p.is_relative_to(out.parent) else p}  {p.stat().st_size:,} bytes")
