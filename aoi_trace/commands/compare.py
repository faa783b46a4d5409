"""``aoi-trace compare`` (analyze → compare): the command over :mod:`aoi_trace.analysis.compare`."""

from __future__ import annotations

import argparse
import json
import sys

from aoi_trace.analysis.compare import compare_logs, format_comparison


def cmd_compare(args: argparse.Namespace) -> int:
    rep = compare_logs(args.first, args.second, validate_crc=not args.no_crc)
    for w in rep["warnings"]:
        print(f"aoi-trace: warning: {w}", file=sys.stderr)
    if args.json:
        print(json.dumps(rep))
    else:
        print(format_comparison(rep))
    return 0


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "compare",
        help="the difference of two logs' squared error and E[f(Δ)], paired when they share their draws",
        description="Compare two logs (second minus first): the time-average squared estimation error and "
        "E[f(Δ)], each with a 95 % interval, and which is better. When the logs share their noise (slot by slot) "
        "and transmission times (packet by packet) — a log and its `aoi-trace replay`, or two records with the "
        "same seed and channel — the differences are paired: the squared error slot by slot, E[f(Δ)] cycle by "
        "cycle (both runs' cycle k see the same Y_{k-1} and Y_k), with intervals from paired batch means (a "
        "delta-method interval for the ratio estimate of E[f(Δ)]); these are far narrower than the unpaired "
        "intervals, which are shown beside them. Otherwise the command says so and compares unpaired (Welch). "
        "'better' is decided on E[f(Δ)].",
    )
    p.add_argument("first", metavar="A.mcap", help="the first log")
    p.add_argument("second", metavar="B.mcap", help="the second log (differences are B - A)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--no-crc", action="store_true", help="skip the chunk CRC checks")
    p.set_defaults(func=cmd_compare)
