"""``aoi-trace policy``: its flags and its run (:mod:`aoi_trace.commands.policy`)."""

from __future__ import annotations

import argparse

from aoi_trace.commands.args.common import (
    EXIT_OK,
    Load,
    Subparsers,
    add_model_flags,
    add_network_flags,
    add_output_format,
    count,
    show,
)

COUNT = 50  # rows of the wait table


def add(sub: Subparsers) -> None:
    p = sub.add_parser(
        "policy",
        help="the wait table g(y) of a policy (the paper's Fig. 2 as numbers)",
        description="The wait table g(y) of a sampling policy: the wait before the next sample "
        "after a packet whose transmission took y slots; with --loops (or a --config file of [[loop]] tables), "
        "the network's schedule as a spec, the one a best-cyclic or best-random search found.",
    )
    add_model_flags(p)
    add_network_flags(p)
    p.add_argument(
        "--count",
        type=count(1),
        default=COUNT,
        help=f"number of rows: y = 0 and the first COUNT-1 support points (default {COUNT})",
    )
    add_output_format(p, "print one JSON object")


def invoke(args: argparse.Namespace, load: Load) -> int:
    config, run = load("model_config"), load("policy")
    network = config.network_config(args)
    if network is None:
        show(run.run(config.model_config(args), count=args.count), args.json)
    else:
        show(run.run_network(network), args.json)
    return EXIT_OK
