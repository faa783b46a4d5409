"""Speed of ``aoi-trace age`` on a ROS 2 bag, against per-message reading measured in the same run.

usage: python benchmarks/bench_age.py [--messages N] [--baseline-messages N] [--repeat N] [--libraries]
       [--no-cli] [--cli-lengths N1 N2] [--cli-repeat R]

Writes one zstd MCAP bag of ``--messages`` (default 10⁶) messages of a custom ROS 2 type
(``std_msgs/Header header``, ``float64 value``; serialized by rosbags, every stamp different,
delays of 1..40 ms, 1 MiB chunks, with a 10 % second topic of std_msgs/String) and prints, on this
machine:

- ``age``: :func:`aoi_trace.commands.age.run` on the bag (read, fast path, and every figure),
  best of ``--repeat``, in messages/s;
- baseline 1: the ``mcap`` package's own message iteration (``make_reader(f).iter_messages()``)
  with the stamp unpacked per message (``struct.unpack_from("<iI", data, 4)``), over the first
  ``--baseline-messages`` messages of the file, in messages/s, and the ratio age / baseline;
- baseline 2: rosbags' per-message decoding (``Typestore.deserialize_cdr`` and
  ``msg.header.stamp``, the decoder ``age`` falls back to) over as many payloads already in memory,
  and the ratio;
- with ``--libraries``: mcap-ros2-support's decoder (``mcap_ros2.decoder.DecoderFactory``) on the
  same payloads, next to rosbags' (the library choice in :mod:`aoi_trace.recorders.bags.ros`).

Then, unless ``--no-cli``, ``aoi-trace age BAG --topic /reading`` as a user runs it, cold (fresh
processes, bytecode cached, ``timing.cold_command``), on bags of the same kind at two lengths
(``--cli-lengths``, 2·10⁵ and 10⁶ messages of /reading by default; a length equal to
``--messages`` reads the bag above), ``--cli-repeat`` runs each: per length the median wall time,
its spread, the CPU time and the load average; then the marginal rate (t(N2) − t(N1)) / (N2 − N1)
in messages/s, the fixed cost (start-up, imports, opening the bag: the line's intercept), the
host's steal share over the runs, and the marginal rate against the in-process rate above.

Targets: age >= 1,000,000 messages/s, >= 10x baseline 1 and >= 10x baseline 2.
"""

from __future__ import annotations

import argparse
import os
import struct
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from mcap.reader import make_reader
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from timing import add_cli_flags, cold_command, environment

from aoi_trace.commands.age import run as age

READING = "demo_msgs/msg/Reading"
T0 = 1_700_000_000_000_000_000


def make_bag(path: Path, n: int) -> None:
    store = get_typestore(Stores.ROS2_JAZZY)
    store.register(get_types_from_msg("std_msgs/Header header\nfloat64 value\n", READING))
    T, H, R = (store.types[k] for k in ("builtin_interfaces/msg/Time", "std_msgs/msg/Header", READING))
    template = bytes(
        store.serialize_cdr(R(header=H(stamp=T(sec=0, nanosec=0), frame_id="base_link"), value=0.0), READING)
    )
    string = bytes(store.serialize_cdr(store.types["std_msgs/msg/String"](data="status ok"), "std_msgs/msg/String"))
    rng = np.random.default_rng(1)
    g = T0 + 10_000_000 * np.arange(n, dtype=np.int64) + rng.integers(0, 1_000_000, size=n)
    r = g + rng.integers(1_000_000, 40_000_000, size=n)
    payloads = np.frombuffer(template * n, dtype=np.uint8).reshape(n, len(template)).copy()
    payloads[:, 4:8] = (g // 10**9).astype("<i4").view(np.uint8).reshape(n, 4)  # the stamp, as rosbags lays it out
    payloads[:, 8:12] = (g % 10**9).astype("<u4").view(np.uint8).reshape(n, 4)
    payloads[:, -8:] = rng.random(n).view(np.uint8).reshape(n, 8)
    check: Any = store.deserialize_cdr(payloads[123].tobytes(), READING)
    assert check.header.stamp.sec * 10**9 + check.header.stamp.nanosec == g[123]
    with path.open("wb") as fh:
        w = McapWriter(fh, compression=CompressionType.ZSTD)
        w.start(profile="ros2", library="bench_age")
        text = store.generate_msgdef(READING, ros_version=2)[0].encode()
        cid = w.register_channel("/reading", "cdr", w.register_schema(READING, "ros2msg", text))
        sid = w.register_schema("std_msgs/msg/String", "ros2msg", b"string data\n")
        other = w.register_channel("/status", "cdr", sid)
        order = np.argsort(r, kind="stable")  # recorded in reception order, as a recorder does
        for k, i in enumerate(order.tolist()):
            w.add_message(cid, log_time=int(r[i]), publish_time=int(r[i]), data=payloads[i].tobytes(), sequence=k)
            if k % 10 == 0:
                w.add_message(other, log_time=int(r[i]), publish_time=int(r[i]), data=string, sequence=k)
        finish: Any = w.finish  # untyped in the mcap package
        finish()


def bench_age(path: Path, repeat: int) -> tuple[list[float], int]:
    """Each run's seconds (read and every figure, as the command computes them) and the messages."""
    times, n = [], 0
    for _ in range(repeat):
        t = time.perf_counter()
        res = age([path], topics=["/reading"])
        times.append(time.perf_counter() - t)
        n = res.topics[0].messages
        assert res.topics[0].decoded == 0
    return times, n


def bench_mcap(path: Path, limit: int) -> tuple[float, int, list[bytes]]:
    """The mcap package's iteration, unpacking the stamp per message; keeps the payloads for the decoders."""
    payloads: list[bytes] = []
    t = time.perf_counter()
    with path.open("rb") as fh:
        for _, _channel, msg in make_reader(fh).iter_messages(topics=["/reading"]):
            sec, nsec = struct.unpack_from("<iI", msg.data, 4)
            _ = sec * 1_000_000_000 + nsec - msg.log_time
            payloads.append(msg.data)
            if len(payloads) >= limit:
                break
    return time.perf_counter() - t, len(payloads), payloads


def bench_rosbags(payloads: list[bytes]) -> float:
    store = get_typestore(Stores.ROS2_JAZZY)
    store.register(get_types_from_msg("std_msgs/Header header\nfloat64 value\n", READING))
    deserialize: Any = store.deserialize_cdr
    t = time.perf_counter()
    for p in payloads:
        s = deserialize(p, READING).header.stamp
        _ = s.sec * 1_000_000_000 + s.nanosec
    return time.perf_counter() - t


def bench_mcap_ros2(path: Path, payloads: list[bytes]) -> float | None:
    try:
        from mcap_ros2.decoder import DecoderFactory
    except ImportError:
        return None
    with path.open("rb") as fh:
        reader = make_reader(fh)
        schema = next(s for s in reader.get_summary().schemas.values() if s.name == READING)  # type: ignore[union-attr]
    decode = DecoderFactory().decoder_for("cdr", schema)
    assert decode is not None
    t = time.perf_counter()
    for p in payloads:
        s = decode(p).header.stamp
        _ = s.sec * 1_000_000_000 + s.nanosec
    return time.perf_counter() - t


def cli_section(args: argparse.Namespace, tmp: Path, bag: Path, in_process: float) -> None:
    """``aoi-trace age`` of an MCAP bag, cold, at two lengths in messages."""
    lengths = tuple(args.cli_lengths)
    bags = {n: bag if n == args.messages else tmp / f"cli-{n}.mcap" for n in lengths}
    for n, path in bags.items():
        if not path.exists():
            make_bag(path, n)
    cold = cold_command("aoi-trace age (a ROS 2 MCAP bag) --topic /reading",
                        lambda n: ["age", str(bags[n]), "--topic", "/reading"], lengths, repeat=args.cli_repeat,
                        env=environment(tmp), unit="messages")  # fmt: skip
    if cold.marginal_s > 0:
        rate = 1 / cold.marginal_s
        print(f"  marginal rate {rate / 1e6:.2f} M messages/s: {rate / in_process:.2f}x the in-process rate "
              f"({in_process / 1e6:.2f} M messages/s)")  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--messages", type=int, default=1_000_000)
    ap.add_argument("--baseline-messages", type=int, default=200_000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--libraries", action="store_true", help="also time mcap-ros2-support's decoder")
    add_cli_flags(ap, (200_000, 1_000_000), unit="messages")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="bench-age-") as tmp:
        path = Path(tmp) / "bag.mcap"
        t = time.perf_counter()
        make_bag(path, args.messages)
        size = path.stat().st_size / 1e6
        print(f"bag: {args.messages:,} messages of {READING} (+10 % std_msgs/String), {size:.1f} MB zstd, "
              f"written in {time.perf_counter() - t:.1f} s")  # fmt: skip
        times, n = bench_age(path, args.repeat)
        seconds = min(times)
        rate = n / seconds
        print(
            f"age             {n:,} messages in {seconds:.3f} s: {rate / 1e6:.2f} M messages/s (best of {args.repeat}: "
            f"{', '.join(f'{t:.3f}' for t in times)} s; load average {os.getloadavg()[0]:.2f})"
        )
        base_s, base_n, payloads = bench_mcap(path, args.baseline_messages)
        base = base_n / base_s
        print(
            f"mcap iteration  {base_n:,} messages in {base_s:.3f} s: {base / 1e3:.1f} k messages/s "
            "(stamp unpacked per message)"
        )
        ros_s = bench_rosbags(payloads)
        ros = len(payloads) / ros_s
        print(
            f"rosbags decode  {len(payloads):,} messages in {ros_s:.3f} s: {ros / 1e3:.1f} k messages/s (per message)"
        )
        if args.libraries:
            m2 = bench_mcap_ros2(path, payloads)
            if m2 is None:
                print("mcap-ros2-support is not installed: pip install mcap-ros2-support")
            else:
                m2_rate = len(payloads) / m2 / 1e3
                print(f"mcap_ros2 decode {len(payloads):,} messages in {m2:.3f} s: {m2_rate:.1f} k messages/s; "
                      f"rosbags is {m2 / ros_s:.2f}x faster")  # fmt: skip
        ok = rate >= 1e6 and rate >= 10 * base and rate >= 10 * ros
        print(f"ratios: age / mcap iteration = {rate / base:.1f}x, age / rosbags decoding = {rate / ros:.1f}x")
        print(f"targets: >= 1 M messages/s, >= 10x both: {'met' if ok else 'NOT met'}")
        if not args.no_cli:
            cli_section(args, Path(tmp), path, rate)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
