"""``aoi-trace age``: its flags and its run (:mod:`aoi_trace.commands.age`)."""

from __future__ import annotations

import argparse
import sys

from aoi_trace.commands.args.common import (
    EXIT_INTERRUPTED,
    EXIT_OK,
    Load,
    Subparsers,
    add_bag_types,
    add_no_crc,
    add_output_format,
    print_json,
    warn,
)
from aoi_trace.errors import ConfigError


def add(sub: Subparsers) -> None:
    p = sub.add_parser(
        "age",
        help="the delays, the AoI and E[f(Δ)] of any topic of an MCAP log, a rosbag2 bag (MCAP or .db3), a ROS 1 bag",
        description="For each topic of a recording (several files are one split recording; a rosbag2 directory "
        "its .mcap or .db3 files, by its metadata.yaml; ROS 1 .bag files): the generation time g of each message "
        "from its stamp and the reception time r, its log_time; the delays r - g (count, mean, min, max, "
        "quantiles); the time-average AoI, the exact integral of Δ(t) = t - max{g : r <= t} over [r_first, "
        "r_last); the mean peak AoI (the age just before each reception that lowers it); the inter-reception "
        "times; and with a plant (--A, --sigma, --slot-ns) E[f(Δ)] of the slotted age, the squared estimation "
        "error an estimator of that plant would have if the topic carried its samples. The stamp: --stamp FIELD "
        "(a builtin_interfaces/Time, an integer of ns or a float of seconds, by path) or publish_time; by default "
        "header.stamp when the message has a std_msgs/Header, else a top-level Time field named stamp. Decoded by "
        "the log's own schemas: ROS 2 (cdr), ROS 1, protobuf, json; a .db3 bag that does not define its types by "
        "those of --ros-distro and --msg-dir. Use the delays as a channel with --channel "
        "trace:path=BAG,topic=T,slot_ns=NS.",
    )
    p.add_argument(
        "files",
        nargs="+",
        metavar="LOG.mcap",
        help="the files of one recording (MCAP, .db3, .bag) or a rosbag2 directory",
    )
    p.add_argument("--topic", action="append", metavar="T", help="a topic to analyze (repeat for several; default all)")
    p.add_argument(
        "--stamp", metavar="FIELD", help="the stamp field, e.g. header.stamp, info.stamp, t_ns, or publish_time"
    )
    g = p.add_argument_group("plant, for E[f(Δ)]")
    g.add_argument("--A", metavar="MATRIX", help="system matrix A: a number or a JSON matrix")
    g.add_argument("--sigma", metavar="MATRIX", help="noise covariance Σ: a variance or a JSON matrix (default 1)")
    g.add_argument("--slot-ns", type=int, metavar="NS", help="slot length in ns that the age is counted in")
    add_output_format(p, "a JSON list, one object per topic", csv_help="CSV, a header and one row per topic")
    add_no_crc(p)
    add_bag_types(p)
    live = p.add_argument_group("a recording being written")
    live.add_argument(
        "--follow",
        action="store_true",
        help="read the recording again as it grows (an MCAP file, a rosbag2 directory, a .db3 file), each time only "
        "what was appended, and print each topic's running figures every --interval seconds (one line per topic, "
        "redrawn on a terminal; with --json one JSON object per refresh, a line each) until the recording closes "
        "(an MCAP footer written; for .db3, metadata.yaml) or Ctrl-C; the last figures are those of age on the "
        "finished recording",
    )
    live.add_argument(
        "--interval", type=float, default=1.0, metavar="SECONDS", help="with --follow: the refresh period (default 1)"
    )


def invoke(args: argparse.Namespace, load: Load) -> int:
    if args.follow:
        return _follow(args, load)
    res = load("age").run(
        args.files, topics=args.topic, stamp=args.stamp, A=args.A, sigma=args.sigma, slot_ns=args.slot_ns,
        validate_crc=not args.no_crc, ros_distro=args.ros_distro, msg_dir=args.msg_dir,
    )  # fmt: skip
    for w in res.warnings:
        warn(w)
    if args.json:
        print_json(res.to_json())
    elif args.csv:
        print(res.csv(), end="")
    else:
        print(res.text())
    return EXIT_OK


def _follow(args: argparse.Namespace, load: Load) -> int:
    if args.csv:
        raise ConfigError("--follow prints text or --json lines, not --csv")
    if len(args.files) != 1:
        raise ConfigError("--follow reads one recording: give one file or one bag directory")
    refreshes = load("age").follow(
        args.files[0], interval_s=args.interval, topics=args.topic, stamp=args.stamp, A=args.A, sigma=args.sigma,
        slot_ns=args.slot_ns, validate_crc=not args.no_crc, ros_distro=args.ros_distro, msg_dir=args.msg_dir,
    )  # fmt: skip
    redraw = not args.json and sys.stdout.isatty()
    warned: set[str] = set()
    last = None
    drawn = 0  # lines of the last refresh on the terminal, redrawn in place

    def warn_once(warnings: tuple[str, ...]) -> None:
        for w in warnings:
            if w not in warned:
                warned.add(w)
                warn(w)

    try:
        for live in refreshes:
            if last is None:
                warn_once(live.result.warnings)
            last = live
            if args.json:
                print_json(live.to_json())
                continue
            lines = live.lines()
            if redraw:
                up = f"\x1b[{drawn}F" if drawn else ""  # to the first line drawn last time
                sys.stdout.write(up + "".join(f"\x1b[2K{line}\n" for line in lines) + "\x1b[J")
                drawn = len(lines)
            else:
                sys.stdout.write("\n".join(lines) + "\n")
            sys.stdout.flush()
    except KeyboardInterrupt:
        if last is not None:
            warn_once(last.result.warnings)
            warn(f"stopped following {args.files[0]} (Ctrl-C): the figures above are those of refresh {last.refresh}")
        return EXIT_INTERRUPTED
    if last is not None:
        warn_once(last.result.warnings)
    return EXIT_OK
