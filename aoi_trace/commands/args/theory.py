"""``aoi-trace theory``: its flags and its run (:mod:`aoi_trace.commands.theory`)."""

from __future__ import annotations

import argparse

from aoi_trace.commands.args.common import (
    EXIT_OK,
    Load,
    Subparsers,
    add_model_flags,
    add_network_flags,
    add_output_format,
    show,
)


def add(sub: Subparsers) -> None:
    p = sub.add_parser(
        "theory",
        help="exact E[f(Δ)] (= J) and E[Δ] of a policy, by Theorem 1 (or of each loop of a network)",
        description="Exact E[f(Δ)] — the time-average squared estimation error J — and E[Δ] of a "
        "sampling policy, by the renewal formula of Theorem 1, with the finiteness test of "
        "docs/theory.md §Finiteness; with --loops (or a --config file of [[loop]] tables), each loop's "
        "figures under the schedule and the weighted total (docs/many-loops.md).",
    )
    add_model_flags(p)
    add_network_flags(p)
    add_output_format(p, "print one JSON object")


def invoke(args: argparse.Namespace, load: Load) -> int:
    config, run = load("model_config"), load("theory")
    network = config.network_config(args)
    show(run.run(config.model_config(args)) if network is None else run.run_network(network), args.json)
    return EXIT_OK
