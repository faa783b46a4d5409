"""``aoi-trace analyze``: its flags and its run (:mod:`aoi_trace.commands.analyze`)."""

from __future__ import annotations

import argparse
import sys

from aoi_trace.commands.args.common import Load, Subparsers, add_no_crc, add_output_format, print_json, warn


def add(sub: Subparsers) -> None:
    p = sub.add_parser(
        "analyze",
        help="recompute the error, E[f(Δ)] and E[Δ] from MCAP logs, next to the theory",
        description="Recompute from each log (never from the simulator) the time-average squared estimation "
        "error, the empirical E[f(Δ)] with f from the logged A and Σ, the renewal estimate from the departures "
        "alone and E[Δ], with 95 % batch-means intervals; the exact theory of the logged configuration; and the "
        "checks: the logged AoI against the AoI recomputed from the departures, Theorem 1 (error average = "
        "E[f(Δ)]) and, for orthogonal A, the corollary. A truncated log is analyzed up to its last complete "
        "chunk, with a warning.",
    )
    p.add_argument("files", nargs="+", metavar="FILE.mcap", help="one or more logs; one row each")
    add_output_format(
        p, "one JSON object (a list for several files)", csv_help="CSV, a header and one row per file"
    )
    add_no_crc(p)


def invoke(args: argparse.Namespace, load: Load) -> int:
    res = load("analyze").run(args.files, validate_crc=not args.no_crc)
    for message in res.errors:
        print(f"aoi-trace: error: {message}", file=sys.stderr)
    for row in res.rows:
        for w in row.warnings:
            warn(f"{row.path}: {w}")
    if not res.rows:
        pass
    elif args.json:
        print_json(res.to_json())
    elif args.csv:
        print(res.csv(), end="")
    else:
        print(res.text())
    code: int = res.exit_code
    return code
