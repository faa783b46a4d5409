"""``aoi-trace recover``: its flags and its run (:mod:`aoi_trace.commands.recover`)."""

from __future__ import annotations

import argparse

from aoi_trace.commands.args.common import EXIT_OK, Load, Subparsers, add_force, add_output_format, show


def add(sub: Subparsers) -> None:
    p = sub.add_parser(
        "recover",
        help="rewrite a truncated or damaged MCAP log into a valid one of its complete chunks",
        description="Rewrite a log that a crash or a cut left without its summary (a FILE.mcap.partial left by a "
        "killed record, a file cut in transit) or with a damaged chunk into a valid log: every chunk from the "
        "first on that is complete and passes its CRC check, up to the first one that does not, copied as it is "
        "with its message indexes (rebuilt where missing), and a fresh summary. The slots kept are a contiguous "
        "prefix of the run (what analyze needs); what follows the first damaged chunk is dropped and listed. The "
        "input is never modified; the output is written as OUTPUT.partial and renamed when it has been read back "
        "whole.",
    )
    p.add_argument("input", metavar="BROKEN.mcap", help="the damaged or truncated log (only read)")
    p.add_argument("-o", "--output", required=True, metavar="FIXED.mcap", help="the valid log to write")
    add_force(p)
    add_output_format(p, "print the result as one JSON object")


def invoke(args: argparse.Namespace, load: Load) -> int:
    show(load("recover").run(args.input, output=args.output, force=args.force), args.json)
    return EXIT_OK
