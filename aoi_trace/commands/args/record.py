"""``aoi-trace record``: its flags and its run (:mod:`aoi_trace.commands.record`; with ``--view``,
:mod:`aoi_trace.commands.record_live`)."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from typing import Any

from aoi_trace.commands.args.common import (
    EXIT_INTERRUPTED,
    EXIT_OK,
    Load,
    Subparsers,
    add_force,
    add_model_flags,
    add_network_flags,
    add_output_format,
    add_quiet,
    count,
    print_json,
    seed,
)
from aoi_trace.defaults import DEFAULT_SLOT_NS
from aoi_trace.errors import ConfigError
from aoi_trace.recorders.mcaplog.compression import ZSTD_LEVEL, parse_compression

SLOTS = 1_000_000
SEED = 0
COMPRESSION = "zstd"


def compression(text: str) -> str:
    """The ``--compression`` type: zstd, zstd:LEVEL, lz4 or none (checked here, parsed by the writer)."""
    try:
        parse_compression(text)
    except ConfigError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def add(sub: Subparsers) -> None:
    p = sub.add_parser(
        "record",
        help="simulate the loop and record every slot to an MCAP log",
        description="Simulate the closed loop (plant, sampler, channel, estimator, controller) and record "
        "every slot to MCAP: /plant/state, /estimator/estimate, /sampler/sample, /channel/departure and "
        "/plant/noise, protobuf-encoded, with the configuration as the aoi_trace.config metadata. The file "
        "is written as FILE.partial and renamed when complete; Ctrl-C or SIGTERM stops early with a valid "
        "log of the slots done. The same seed and flags give a byte-identical file.",
    )
    add_model_flags(p)
    add_network_flags(p)
    p.add_argument("-o", "--output", required=True, metavar="FILE.mcap", help="the log to write")
    p.add_argument("--slots", type=count(0), default=SLOTS, help=f"number of slots to simulate (default {SLOTS})")
    p.add_argument("--seed", type=seed, default=SEED, help=f"random seed (default {SEED})")
    p.add_argument(
        "--slot-ns",
        type=int,
        default=DEFAULT_SLOT_NS,
        help=f"slot length in ns: log_time = slot × NS (default {DEFAULT_SLOT_NS / 1e6:g} ms)",
    )
    p.add_argument(
        "--compression",
        type=compression,
        default=COMPRESSION,
        metavar="{zstd,zstd:LEVEL,lz4,none}",
        help=f"chunk compression (default {COMPRESSION}, at level {ZSTD_LEVEL}; zstd:3 is zstandard's default level)",
    )
    p.add_argument("--no-noise", action="store_true", help="do not record /plant/noise")
    p.add_argument(
        "--table",
        metavar="FILE.json",
        help="--schedule optimal: follow the decision table that policy --table-out wrote, instead of solving again",
    )
    add_force(p)
    add_quiet(p)
    add_output_format(p, "print the summary as one JSON object")
    p.add_argument(
        "--view",
        action="store_true",
        help="stream the run live to Rerun: the native viewer where a display exists, else the web viewer on "
        "127.0.0.1 (the URL is printed; it serves until Ctrl-C after the run)",
    )


def invoke(args: argparse.Namespace, load: Load) -> int:
    record = load("record")
    config = load("model_config")
    net = config.network_config(args)  # --loops, or a --config file with [[loop]] tables
    if net is None and args.table is not None:
        raise ConfigError("--table is the decision table of a network's optimal schedule: give --loops FILE.toml too")
    flags: dict[str, Any] = {
        "output": args.output,
        "slots": args.slots,
        "seed": args.seed,
        "slot_ns": args.slot_ns,
        "compression": args.compression,
        "no_noise": args.no_noise,
        "force": args.force,
        "quiet": args.quiet,
    }
    # --view: the viewer's run module, which a plain record does not import
    live = load("record_live") if args.view else None
    on_url = {"on_url": lambda url: print(f"open {url}", flush=True)} if live is not None else {}
    if net is not None:
        table = None if args.table is None else config.read_table(args.table, net.network)
        res = (live or record).run_network(net.network, **flags, objective=net.objective, table=table, **on_url)
    else:
        res = (live or record).run(config.model_config(args), **flags, **on_url)
    return _report(args, res, serve=None if live is None else live.serve)


def _report(args: argparse.Namespace, res: Any, serve: Callable[[Any], None] | None = None) -> int:
    """Print a record run's summary, then ``serve`` (record --view's viewer), and say when it stopped early."""
    if args.json:
        print_json(res.to_json())
    elif not args.quiet:
        print(res.text())
    if serve is not None:
        serve(res)
    if res.interrupted:
        print(
            f"aoi-trace: {res.interrupted}: stopped after {res.slots:,} of {res.slots_requested:,} slots; "
            f"{res.path} is a complete log of those",
            file=sys.stderr,
        )
        return EXIT_INTERRUPTED
    return EXIT_OK
