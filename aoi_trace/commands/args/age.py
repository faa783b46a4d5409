"""``aoi-trace age``: its flags and its run (:mod:`aoi_trace.commands.age`)."""

from __future__ import annotations

import argparse

from aoi_trace.commands.args.common import (
    EXIT_OK,
    Load,
    Subparsers,
    add_bag_types,
    add_no_crc,
    add_output_format,
    print_json,
    warn,
)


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


def invoke(args: argparse.Namespace, load: Load) -> int:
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
