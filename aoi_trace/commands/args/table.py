"""``aoi-trace table``: its flags and its run (:mod:`aoi_trace.commands.table`)."""

from __future__ import annotations

import argparse

from aoi_trace.commands import progress
from aoi_trace.commands.args.common import EXIT_OK, Load, Subparsers, add_output_format, count, seed, show

SLOTS = 2_000_000  # per simulated run (the paper's Table 1 cells)
SEED = 1


def add(sub: Subparsers) -> None:
    p = sub.add_parser(
        "table",
        help="the paper's Table 1 from theory and from recorded and analyzed runs",
        description="Table 1 of the paper (A = 1, Σ = 1, geometric(p)): zero-wait and MEAS from the exact theory "
        "and from simulated, recorded and analyzed runs (95 % intervals), the exact optimum, and the paper's "
        "printed numbers side by side.",
    )
    p.add_argument("--slots", type=count(0), default=SLOTS, help=f"slots per simulated run (default {SLOTS})")
    p.add_argument("--seed", type=seed, default=SEED, help=f"random seed (default {SEED})")
    add_output_format(p, "a JSON list of rows")


def invoke(args: argparse.Namespace, load: Load) -> int:
    show(load("table").run(slots=args.slots, seed=args.seed, say=progress.say), args.json)
    return EXIT_OK
