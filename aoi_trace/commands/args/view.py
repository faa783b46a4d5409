"""``aoi-trace view``: its flags and its run (:mod:`aoi_trace.commands.view`; with ``--age``,
:func:`aoi_trace.commands.age.view`)."""

from __future__ import annotations

import argparse
import sys

from aoi_trace.commands import progress
from aoi_trace.commands.args.common import (
    EXIT_OK,
    Load,
    Subparsers,
    add_bag_types,
    add_force,
    add_no_crc,
    add_output_format,
    port,
    print_json,
    warn,
)
from aoi_trace.commands.signals import sigterm_as_interrupt
from aoi_trace.errors import ConfigError
from aoi_trace.recorders.viewer import DEFAULT_MAX_POINTS
from aoi_trace.recorders.viewer.processes import LOCALHOST

NO_CRC_WARNING = "--no-crc: the chunks' CRCs are not checked, so what a damaged chunk holds is shown as it is"


def max_points(text: str) -> int:
    """The ``--max-points`` type: 0 (keep every slot) or an integer >= 2."""
    try:
        n = int(text)
    except ValueError:
        n = -1
    if n < 0 or n == 1:
        raise argparse.ArgumentTypeError(f"0 (keep every slot) or an integer >= 2, got {text!r}")
    return n


def add(sub: Subparsers) -> None:
    p = sub.add_parser(
        "view",
        help="inspect a log in Rerun: state vs estimate, the AoI saw-tooth, samples and departures",
        description="Stream a log into Rerun: the state x and the estimate x̂ per dimension, the AoI Δ with the "
        "samples (value G_k) and departures (value Y_k) as markers, ||x - x̂||² with the running averages of "
        "||e||² and f(Δ) and the theory E[f(Δ)] as a constant line, and the configuration, laid out by a default "
        "blueprint, on the timelines `slot` and `time` (slot × slot_ns). A network log (record --loops): each "
        "loop's series under /loop/i, every loop's AoI and error on one time axis, and the loop holding the "
        "channel. Without a target: the native viewer where a display exists, otherwise FILE.rrd next to the log.",
    )
    p.add_argument("file", metavar="FILE.mcap", help="the log to view")
    where = p.add_mutually_exclusive_group()
    where.add_argument(
        "-o", "--save", metavar="OUT.rrd", help="write a Rerun recording file (open it with `rerun OUT.rrd`)"
    )
    where.add_argument("--spawn", action="store_true", help="open the native viewer (needs a display)")
    where.add_argument(
        "--serve",
        action="store_true",
        help="host the web viewer and a gRPC server (on 127.0.0.1 unless --bind), print the URL to open, and serve "
        "until Ctrl-C",
    )
    where.add_argument(
        "--connect", metavar="URL", help="stream to a running viewer, e.g. rerun+http://127.0.0.1:9876/proxy"
    )
    p.add_argument(
        "--slots", metavar="A:B", help="only slots A <= slot < B (A: or :B for one side); the averages start at A"
    )
    p.add_argument(
        "--max-points",
        type=max_points,
        metavar="N",
        help=f"at most N rows per series: longer windows keep the min and max of each bucket of slots, so spikes "
        f"stay visible (default {DEFAULT_MAX_POINTS}; 0 keeps every slot)",
    )
    p.add_argument(
        "--bind",
        default=LOCALHOST,
        metavar="ADDR",
        help=f"with --serve: the address to listen on (default {LOCALHOST}, this machine only; 0.0.0.0 opens it to "
        "the network)",
    )
    p.add_argument("--grpc-port", type=port, default=0, metavar="PORT", help="with --serve: gRPC port (default: free)")
    p.add_argument("--web-port", type=port, default=0, metavar="PORT", help="with --serve: web port (default: free)")
    add_force(p, "overwrite an existing .rrd")
    add_output_format(p, "print what was sent as one JSON object")
    add_no_crc(p, "skip the chunk CRC checks: show what a damaged log holds, with a warning")
    p.add_argument(
        "--age",
        action="store_true",
        help="any MCAP log (a ROS 2 bag): each stamped topic's AoI saw-tooth with its receptions as markers, on the "
        "log_time timeline, one view per topic, the figures of `aoi-trace age` beside it",
    )
    p.add_argument("--topic", action="append", metavar="T", help="with --age: a topic to show (repeat; default all)")
    p.add_argument("--stamp", metavar="FIELD", help="with --age: the stamp field (default header.stamp or stamp)")
    add_bag_types(p, "with --age: ")
    p.add_argument(
        "--follow",
        action="store_true",
        help="with --age: a recording being written, its saw-tooth streamed live as it grows (see age --follow)",
    )
    p.add_argument(
        "--interval", type=float, default=1.0, metavar="SECONDS", help="with --follow: the refresh period (default 1)"
    )


def invoke(args: argparse.Namespace, load: Load) -> int:
    if args.no_crc:
        warn(f"{args.file}: {NO_CRC_WARNING}")
    with sigterm_as_interrupt():  # SIGTERM cleans up as Ctrl-C does: no .partial, no viewer left running
        return _view_age(args, load) if args.age else _view(args, load)


def _view_age(args: argparse.Namespace, load: Load) -> int:
    if args.follow:
        return _view_age_follow(args, load)
    res = load("age").view(
        args.file, topics=args.topic, stamp=args.stamp, save=args.save, spawn=args.spawn, serve=args.serve,
        connect=args.connect, max_points=args.max_points, bind=args.bind, grpc_port=args.grpc_port,
        web_port=args.web_port, force=args.force, validate_crc=not args.no_crc, ros_distro=args.ros_distro,
        msg_dir=args.msg_dir,
    )  # fmt: skip
    for w in res.warnings:
        warn(w)
    if args.json:
        print_json(res.to_json())
    else:
        print(res.text(), flush=True)  # a script waits for a served viewer's URL
    res.wait()
    return EXIT_OK


def _view_age_follow(args: argparse.Namespace, load: Load) -> int:
    def opened(url: str | None) -> None:
        if url is not None and not args.json:
            print(f"following {args.file}: open {url} (Ctrl-C stops)", flush=True)  # a script waits for the URL

    res = load("age").view_follow(
        args.file, interval_s=args.interval, topics=args.topic, stamp=args.stamp, save=args.save, spawn=args.spawn,
        serve=args.serve, connect=args.connect, max_points=args.max_points, bind=args.bind, grpc_port=args.grpc_port,
        web_port=args.web_port, force=args.force, validate_crc=not args.no_crc, ros_distro=args.ros_distro,
        msg_dir=args.msg_dir, opened=opened,
    )  # fmt: skip
    for w in res.warnings:
        warn(w)
    if args.json:
        print_json(res.to_json())
    else:
        print(res.text(), flush=True)
    res.wait()
    return EXIT_OK


def _view(args: argparse.Namespace, load: Load) -> int:
    if args.follow:
        raise ConfigError("--follow goes with --age (the saw-tooth of a recording being written)")
    view = load("view")
    res = view.run(
        args.file,
        save=args.save,
        spawn=args.spawn,
        serve=args.serve,
        connect=args.connect,
        slots=args.slots,
        max_points=args.max_points,
        bind=args.bind,
        grpc_port=args.grpc_port,
        web_port=args.web_port,
        force=args.force,
        progress=progress.wanted(),
        validate_crc=not args.no_crc,
    )
    for w in res.warnings:
        warn(f"{args.file}: {w}")
    if res.note:
        print(f"aoi-trace: note: {res.note}", file=sys.stderr)
    if args.json:
        print_json(res.to_json())
    else:
        print(res.text(), flush=True)  # a script waits for a served viewer's URL
    view.serve_until_stopped(res)
    return EXIT_OK
