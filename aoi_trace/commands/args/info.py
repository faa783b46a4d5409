"""``aoi-trace info``: its flags and its run (:mod:`aoi_trace.commands.info`)."""

from __future__ import annotations

import argparse

from aoi_trace.commands.args.common import Load, Subparsers, add_bag_types, add_output_format, show


def add(sub: Subparsers) -> None:
    p = sub.add_parser(
        "info",
        help="what an MCAP log holds (slots, topics, chunks, configuration); --check validates it",
        description="Describe MCAP logs, in the spirit of `mcap info`: slots and duration, packets, topics with "
        "their message counts and encodings, compression and chunks, and the configuration the log was recorded "
        "with. With --check, validate each one like `mcap doctor`: the record structure, the CRCs of the chunks, "
        "of the data section and of the summary, the indexes and statistics against the data, the order of the "
        "messages on each channel, and the topic contract (one message per slot per per-slot topic, contiguous "
        "slots, log_time = slot x slot_ns, publish times, sequence numbers). Exit status 1 when a problem is "
        "found, 0 when every log is sound, 2 when a file is not an MCAP log at all.",
    )
    p.add_argument("files", nargs="+", metavar="FILE.mcap", help="one or more logs")
    add_output_format(p, "one JSON object (a list for several files)")
    p.add_argument("--check", action="store_true", help="validate the log; list every problem, exit 1 if any")
    add_bag_types(p, "a .db3 bag (which info also reads, as ROS 1 bags: topics, types, counts, stamps): ")


def invoke(args: argparse.Namespace, load: Load) -> int:
    res = load("info").run(args.files, check=args.check, ros_distro=args.ros_distro, msg_dir=args.msg_dir)
    show(res, args.json)
    code: int = res.exit_code
    return code
