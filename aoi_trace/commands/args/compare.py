"""``aoi-trace compare``: its flags and its run (:mod:`aoi_trace.commands.compare`)."""

from __future__ import annotations

import argparse

from aoi_trace.commands.args.common import EXIT_OK, Load, Subparsers, add_no_crc, add_output_format, show, warn


def add(sub: Subparsers) -> None:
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
        "'better' is decided on E[f(Δ)]. Two network logs (docs/many-loops.md) are compared loop by loop so, and "
        "on their weighted totals, paired by slot; a network log and a single-loop log are not compared.",
    )
    p.add_argument("first", metavar="A.mcap", help="the first log")
    p.add_argument("second", metavar="B.mcap", help="the second log (differences are B - A)")
    add_output_format(p, "print one JSON object")
    add_no_crc(p)


def invoke(args: argparse.Namespace, load: Load) -> int:
    res = load("compare").run(args.first, args.second, validate_crc=not args.no_crc)
    for w in res.warnings:
        warn(w)
    show(res, args.json)
    return EXIT_OK
