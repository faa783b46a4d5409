"""``aoi-trace demo``: its flags and its run (:mod:`aoi_trace.commands.demo`)."""

from __future__ import annotations

import argparse

from aoi_trace.commands.args.common import EXIT_OK, Load, Subparsers, count

RUNS = "runs"
SLOTS = 1_000_000  # per recorded policy
TABLE_SLOTS = 500_000  # per Table 1 run


def add(sub: Subparsers) -> None:
    p = sub.add_parser(
        "demo",
        help="the main job: the paper's case under three policies, Table 1 and the figures",
        description="Record the paper's case (A = 1, p = 0.1) under zero-wait, MEAS and the exact optimum into "
        "RUNS/, analyze the logs, print Table 1 from theory and simulation, and write both figures.",
    )
    p.add_argument("--runs", default=RUNS, help=f"output directory (default {RUNS})")
    p.add_argument("--slots", type=count(0), default=SLOTS, help=f"slots per recorded policy (default {SLOTS})")
    p.add_argument(
        "--table-slots", type=count(0), default=TABLE_SLOTS, help=f"slots per Table 1 run (default {TABLE_SLOTS})"
    )


def invoke(args: argparse.Namespace, load: Load) -> int:
    load("demo").run(runs=args.runs, slots=args.slots, table_slots=args.table_slots, say=print)
    return EXIT_OK
