"""``aoi-trace policy``: its flags and its run (:mod:`aoi_trace.commands.policy`)."""

from __future__ import annotations

import argparse

from aoi_trace.commands.args.common import (
    EXIT_OK,
    Load,
    Subparsers,
    add_force,
    add_model_flags,
    add_network_flags,
    add_output_format,
    count,
    show,
)
from aoi_trace.errors import ConfigError

COUNT = 50  # rows of the wait table


def add(sub: Subparsers) -> None:
    p = sub.add_parser(
        "policy",
        help="the wait table g(y) of a policy (the paper's Fig. 2 as numbers)",
        description="The wait table g(y) of a sampling policy: the wait before the next sample "
        "after a packet whose transmission took y slots; with --loops (or a --config file of [[loop]] tables), "
        "the network's schedule as a spec, the one a best-cyclic or best-random search found; with --schedule "
        "optimal, its decision table (ages -> the loop to send), which --table-out writes for record --table.",
    )
    add_model_flags(p)
    add_network_flags(p)
    p.add_argument(
        "--count",
        type=count(1),
        default=COUNT,
        help=f"number of rows: y = 0 and the first COUNT-1 support points (default {COUNT})",
    )
    p.add_argument(
        "--table-out",
        metavar="FILE.json",
        help="--schedule optimal: write its decision table to FILE.json, which record --table FILE.json follows "
        "without solving again",
    )
    add_force(p, "overwrite an existing --table-out file")
    add_output_format(p, "print one JSON object")


def invoke(args: argparse.Namespace, load: Load) -> int:
    config, run = load("model_config"), load("policy")
    network = config.network_config(args)
    if network is None:
        if args.table_out is not None:
            raise ConfigError(
                "--table-out writes a network's optimal decision table: give --loops FILE.toml and --schedule optimal"
            )
        show(run.run(config.model_config(args), count=args.count), args.json)
    else:
        show(run.run_network(network, table_out=args.table_out, force=args.force), args.json)
    return EXIT_OK
