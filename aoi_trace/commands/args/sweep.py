"""``aoi-trace sweep``: its flags and its run (:mod:`aoi_trace.commands.sweep`)."""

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
    add_output_format,
    count,
    show,
)
from aoi_trace.defaults import DEFAULTS

DEFAULT_TIMEOUT = 10.0  # seconds to reach a scheduler (and to see its first worker)
EXIT_FAILED = 1  # some point failed (its row gives the error)

# A network sweep (docs/sweeps.md §Sweeping a network): the keys its [base] and [grid] take, as plain
# Python for the epilog (tests/commands/test_sweep_network.py checks them against aoi_trace.network.model).
#: a [[base.loop]] table's keys, and the KEY of a ``loop.N.KEY`` axis
LOOP_KEYS = ("A", "B", "sigma", "K", "Q", "R", "channel", "name", "weight")
#: the keys of a network's [base]: the [[base.loop]] tables and a network file's top-level keys
NETWORK_BASE_KEYS = ("loop", "schedule", "objective", "B", "sigma", "K", "Q", "R", "channel", "weight")
#: a network's [grid] axes besides ``loop.N.KEY``
NETWORK_GRID_KEYS = ("schedule", "objective")
TOTAL_LOOP = 0  # the ``loop`` column of a network point's weighted total (its loops are 1 .. N)


def add(sub: Subparsers) -> None:
    p = sub.add_parser(
        "sweep",
        help="run a parameter grid on Dask: record and analyze every point, one Parquet row each",
        description="Run every (grid point, seed) of a TOML sweep description as one Dask task: simulate, "
        "record to MCAP, analyze the log (as aoi-trace analyze), and write one row per point to a Parquet "
        "file (for a network of loops, one per loop and one for the weighted total): the parameters, the analysis "
        "with 95 % intervals, the theory, and error (the message of a "
        "point that failed; a failure never stops the sweep). Rows are written as they complete; running "
        "the same command again runs only the points missing from the output (and those that failed). "
        "Without --scheduler (or DASK_SCHEDULER_ADDRESS) a local cluster of worker processes, one per core. "
        "On a cluster every worker needs aoi-trace installed, and --logs a directory every worker can write. "
        "A log not kept is written uncompressed to the worker's temporary directory (about 190 bytes per "
        "slot) and deleted after its analysis. "
        "Exit status 0, 1 if some point failed, 2 for bad input or an unreachable cluster, 130 if interrupted.",
        epilog='The description: slots = N; seeds = [..]; keep_logs = true|false|"DIR"; [base] fixed model '
        "keys; [grid] model keys with a list of values each (the keys of --config files: "
        f"{', '.join(DEFAULTS)}). A network: [base] holds [[base.loop]] tables (keys {', '.join(LOOP_KEYS)}) and "
        f"a network file's top-level keys ({', '.join(k for k in NETWORK_BASE_KEYS if k != 'loop')}); its [grid] "
        f"takes {', '.join(NETWORK_GRID_KEYS)} and loop.N.KEY, loop N's KEY (one of {', '.join(LOOP_KEYS)}), "
        f'e.g. "loop.2.A" = [0.9, 1.1]; one row per point and loop (loop = 1 .. N) and one for the weighted total '
        f"(loop = {TOTAL_LOOP}).",
    )
    p.add_argument("sweep", metavar="SWEEP.toml", help="the sweep description")
    p.add_argument(
        "-o", "--output", required=True, metavar="RESULTS.parquet", help="the results (resumed if it exists)"
    )
    p.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="a running Dask scheduler, e.g. tcp://HOST:8786 or tls://HOST:8786 (default $DASK_SCHEDULER_ADDRESS, "
        "else a local cluster). Whoever reaches a scheduler can run code on its workers: plain tcp:// only on a "
        "private network you trust, else tls:// with the --tls-* files",
    )
    tls = p.add_argument_group("TLS, for a tls:// scheduler (else Dask's configuration, distributed.comm.tls.*)")
    tls.add_argument("--tls-ca", metavar="CA.pem", help="the certificate authority of the cluster's certificates")
    tls.add_argument("--tls-cert", metavar="CERT.pem", help="this client's certificate, signed by that authority")
    tls.add_argument("--tls-key", metavar="KEY.pem", help="its private key (unless it is in --tls-cert's file)")
    p.add_argument(
        "--workers",
        type=count(0),
        metavar="N",
        help="local cluster: N worker processes (default one per core); with --scheduler: wait for N workers",
    )
    p.add_argument(
        "--logs", metavar="DIR", help="keep every run's MCAP log in DIR (overrides keep_logs; default: not kept)"
    )
    p.add_argument(
        "--timeout",
        type=float,
        default=DEFAULT_TIMEOUT,
        metavar="SECONDS",
        help=f"how long to try to reach the scheduler and its workers (default {DEFAULT_TIMEOUT:g})",
    )
    p.add_argument("--limit", type=count(0), metavar="N", help="run at most N of the missing points this time")
    add_force(p, "discard the rows already in the output and run every point")
    p.add_argument("--dry-run", action="store_true", help="validate and list the points (done or to do); run nothing")
    add_output_format(p, "print the summary as one JSON object")


def invoke(args: argparse.Namespace, load: Load) -> int:
    sweep = load("sweep")
    options = {"output": args.output, "workers": args.workers, "limit": args.limit, "timeout": args.timeout}
    tls = sweep.TlsFiles.of(args.tls_ca, args.tls_cert, args.tls_key)
    if args.dry_run:
        print(sweep.plan(args.sweep, **options, force=args.force).text())
        return EXIT_OK
    try:
        res = sweep.run(
            args.sweep,
            **options,
            scheduler=args.scheduler,
            tls=tls,
            logs=args.logs,
            force=args.force,
            progress=progress.wanted() and not args.json,
        )
    except KeyboardInterrupt:  # while the cluster was starting or shutting down
        print(f"aoi-trace: interrupted; the rows finished are in {args.output}", file=sys.stderr)
        return EXIT_INTERRUPTED
    show(res, args.json)
    if res.interrupted:
        print(
            f"aoi-trace: interrupted: {res.ran} point(s) written to {res.output}, {res.remaining} left; "
            "run the same command again to finish them",
            file=sys.stderr,
        )
        return EXIT_INTERRUPTED
    if res.failed:
        print(f"aoi-trace: {res.failed} point(s) failed; their rows in {res.output} give the error", file=sys.stderr)
        return EXIT_FAILED
    return EXIT_OK
