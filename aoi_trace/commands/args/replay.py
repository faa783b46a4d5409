"""``aoi-trace replay``: its flags and its run (:mod:`aoi_trace.commands.replay`)."""

from __future__ import annotations

import argparse
import sys

from aoi_trace.commands import progress
from aoi_trace.commands.args.common import (
    EXIT_INTERRUPTED,
    EXIT_OK,
    Load,
    Subparsers,
    add_force,
    add_no_crc,
    add_output_format,
    add_quiet,
    print_json,
    seed,
    warn,
)
from aoi_trace.defaults import OBJECTIVES

NO_CRC_WARNING = "--no-crc: the chunks' CRCs are not checked, so what a damaged chunk holds is replayed as it is"


def add(sub: Subparsers) -> None:
    p = sub.add_parser(
        "replay",
        help="re-run a recorded log under another policy or gain, on the same noise and transmission times",
        description="Counterfactual replay: re-run the loop of a recorded log under another policy (or gain K) "
        "with the same plant noise slot by slot (/plant/noise, or recovered as w[n-1] = x[n] - A x[n-1] - "
        "B u[n-1] when the log has none) and the same transmission times packet by packet (/channel/departure), "
        "and record the result as a new log whose configuration names the source (replay_of: path and SHA-256). "
        "Under the log's own policy the replay reproduces the log bit for bit. A policy that samples more often "
        "than the log's needs transmission times past the recorded ones: they are drawn (seeded) from the "
        "logged channel, and the command says how many. A network log (docs/many-loops.md) is replayed under "
        "another --schedule instead: each loop keeps its noise slot by slot and its k-th packet the log's k-th delay "
        "of that loop (packets past those take the loop's own delay stream of the log's seed); under the log's own "
        "schedule the replay is the log byte for byte. Compare the two logs with `aoi-trace compare`.",
    )
    p.add_argument("file", metavar="FILE.mcap", help="the recorded log")
    p.add_argument("-o", "--output", required=True, metavar="OUT.mcap", help="the replayed log to write")
    p.add_argument("--policy", metavar="SPEC", help="the policy to replay under (default the log's own)")
    p.add_argument(
        "--schedule",
        metavar="SPEC",
        help="a network log: the schedule to replay it under, any of record's --schedule specs (round-robin, "
        "cyclic:1,2,3,2, random:..., max-age, max-error, best-cyclic:period=P, best-random, ...; default the log's)",
    )
    p.add_argument("--K", metavar="MATRIX", help="control gain, q×d, a number or a JSON matrix (default the log's)")
    p.add_argument("--max-wait", type=int, metavar="M", help="largest wait in slots (default the log's)")
    p.add_argument(
        "--objective", choices=OBJECTIVES, help="what --policy optimal minimizes: error | control (default the log's)"
    )
    p.add_argument(
        "--channel",
        metavar="SPEC",
        help="channel for the policy's pmf and for packets past the log (default the log's; "
        "trace:path=FILE.mcap is the empirical distribution of FILE's own transmission times)",
    )
    p.add_argument("--seed", type=seed, help="seed of the draws past the log (default the log's seed)")
    add_force(p)
    add_quiet(p)
    add_output_format(p, "print the summary as one JSON object")
    add_no_crc(p, "skip the chunk CRC checks: replay what a damaged log holds, with a warning")


def invoke(args: argparse.Namespace, load: Load) -> int:
    if args.no_crc:
        warn(f"{args.file}: {NO_CRC_WARNING}")
    res = load("replay").run(
        args.file,
        output=args.output,
        policy=args.policy,
        K=args.K,
        max_wait=args.max_wait,
        channel=args.channel,
        seed=args.seed,
        force=args.force,
        progress=progress.wanted(args.quiet),
        objective=args.objective,
        validate_crc=not args.no_crc,
        schedule=args.schedule,
    )
    for note in res.warnings:
        warn(note)
    if args.json:
        print_json(res.to_json())
    elif not args.quiet:
        print(res.text())
    if res.interrupted:
        print(
            f"aoi-trace: {res.interrupted}: stopped after {res.slots:,} slots; {res.path} holds those", file=sys.stderr
        )
        return EXIT_INTERRUPTED
    return EXIT_OK
