"""``aoi-trace recover``: a valid log from a truncated or damaged one (the work is in
:func:`aoi_trace.recorders.mcap_doctor.recover`)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from aoi_trace.commands.progress import byte_progress
from aoi_trace.recorders.mcap_doctor import recover


def cmd_recover(args: argparse.Namespace) -> int:
    with byte_progress(f"recover {Path(args.input).name}") as progress:
        res = recover(Path(args.input), Path(args.output), force=args.force, progress=progress)
    if args.json:
        print(
            json.dumps(
                {
                    "path": str(res.path),
                    "slots": res.slots,
                    "first_slot": res.first_slot,
                    "chunks_kept": res.chunks_kept,
                    "chunks_found": res.chunks_found,
                    "dropped": res.dropped,
                    "reencoded": res.reencoded,
                    "bytes": res.bytes,
                }
            )
        )
        return 0
    first = res.first_slot or 0
    span = f" ({first:,} .. {first + res.slots - 1:,})" if res.slots else ""
    how = ", re-encoded" if res.reencoded else ""
    print(
        f"recovered {res.slots:,} slots{span} in {res.chunks_kept:,} of {res.chunks_found:,} chunks{how}: "
        f"{args.input} -> {res.path} ({res.bytes:,} bytes)"
    )
    if res.dropped:
        for d in res.dropped:
            print(f"  dropped: {d}")
    else:
        print("  nothing dropped: every chunk was sound (the summary is rewritten)")
    return 0


def add_parser(sub: argparse._SubParsersAction) -> None:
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
    p.add_argument("--force", action="store_true", help="overwrite an existing output")
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    p.set_defaults(func=cmd_recover)
