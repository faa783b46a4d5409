"""Speed of reading the stamps of a rosbag2 SQLite3 bag and of a ROS 1 bag, against rosbags in the same run.

usage: python benchmarks/bench_bags.py [--messages N] [--baseline-messages N] [--repeat N]
       [--no-cli] [--cli-lengths N1 N2] [--cli-repeat R]

Writes, with rosbags' own writers, a rosbag2 bag with SQLite3 storage and a ROS 1 bag (lz4
chunks) of ``--messages`` (default 10⁶) messages of a custom type (``std_msgs/Header header``,
``float64 value``; every stamp different, delays of 1..40 ms), and prints for each, on this
machine:

- ``ours``: :func:`aoi_trace.recorders.bags.stamps.read_stamps` on the bag (every stamp, by the
  fast path: for ``.db3`` one query per topic of each payload's first bytes; for ROS 1 the chunks'
  index records), best of ``--repeat``, in messages/s;
- ``rosbags``: rosbags' reader (``rosbags.rosbag2.Reader`` / ``rosbags.rosbag1.Reader``,
  ``messages()``) with each message deserialized (``deserialize_cdr`` / ``deserialize_ros1``) and its
  ``header.stamp`` read, over the first ``--baseline-messages`` messages, in messages/s;
- the ratio ours / rosbags (the target: >= 10x at 10⁶ messages), after checking that both read the
  same stamps.

Then, unless ``--no-cli``, ``aoi-trace age BAG --topic /reading`` of each kind as a user runs it,
cold (fresh processes, bytecode cached, ``timing.cold_command``), on bags of two lengths
(``--cli-lengths``, 2·10⁵ and 10⁶ messages by default; a length equal to ``--messages`` reads the
bag above), ``--cli-repeat`` runs each: per length the median wall time, its spread, the CPU time
and the load average; then the marginal rate (t(N2) − t(N1)) / (N2 − N1) in messages/s, the fixed
cost (start-up, imports, opening the bag: the line's intercept), the host's steal share over the
runs, and the marginal rate against the in-process rate above (which reads the stamps only; the
command computes every figure of them too).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from rosbags.rosbag1 import Reader as Ros1Reader
from rosbags.rosbag1 import Writer as Ros1Writer
from rosbags.rosbag2 import Reader as Ros2Reader
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Ros2Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore
from timing import add_cli_flags, cold_command, environment

from aoi_trace.recorders.bags.stamps import read_stamps

READING = "demo_msgs/msg/Reading"
T0 = 1_700_000_000_000_000_000


def store_of(kind: Stores) -> Typestore:
    store = get_typestore(kind)
    store.register(get_types_from_msg("std_msgs/Header header\nfloat64 value\n", READING))
    return store


def payloads(store: Typestore, g: np.ndarray, ros1: bool) -> list[bytes]:
    """Each message serialized: one template by rosbags, the stamp written in place (at bytes 4..12)."""
    T, H, R = (store.types[k] for k in ("builtin_interfaces/msg/Time", "std_msgs/msg/Header", READING))
    header = H(seq=0, stamp=T(sec=0, nanosec=0), frame_id="base_link") if ros1 else H(
        stamp=T(sec=0, nanosec=0), frame_id="base_link"
    )  # fmt: skip
    msg = R(header=header, value=0.5)
    template = bytes(store.serialize_ros1(msg, READING) if ros1 else store.serialize_cdr(msg, READING))
    n = g.size
    rows = np.frombuffer(template * n, dtype=np.uint8).reshape(n, len(template)).copy()
    rows[:, 4:8] = (g // 10**9).astype("<u4").view(np.uint8).reshape(n, 4)  # after CDR's header / ROS 1's seq
    rows[:, 8:12] = (g % 10**9).astype("<u4").view(np.uint8).reshape(n, 4)
    return [row.tobytes() for row in rows]


def make_db3(path: Path, g: np.ndarray, r: np.ndarray) -> Path:
    store = store_of(Stores.ROS2_HUMBLE)
    w = Ros2Writer(path, version=9, storage_plugin=StoragePlugin.SQLITE3)
    with w:
        conn = w.add_connection("/reading", READING, typestore=store)
        for data, t in zip(payloads(store, g, False), r.tolist(), strict=True):
            w.write(conn, t, data)
    return path


def make_ros1(path: Path, g: np.ndarray, r: np.ndarray) -> Path:
    store = store_of(Stores.ROS1_NOETIC)
    w = Ros1Writer(path)
    w.set_compression(Ros1Writer.CompressionFormat.LZ4)
    with w:
        conn = w.add_connection("/reading", READING, typestore=store)
        for data, t in zip(payloads(store, g, True), r.tolist(), strict=True):
            w.write(conn, t, data)
    return path


def ours(path: Path, repeat: int) -> tuple[float, np.ndarray]:
    best = float("inf")
    g = np.zeros(0, dtype=np.int64)
    for _ in range(repeat):
        t0 = time.perf_counter()
        rec = read_stamps(path)
        best = min(best, time.perf_counter() - t0)
        g = rec.topic("/reading").generation_ns
    return best, g


def rosbags_db3(path: Path, limit: int) -> tuple[float, np.ndarray]:
    store = store_of(Stores.ROS2_HUMBLE)
    out = []
    t0 = time.perf_counter()
    with Ros2Reader(path) as reader:
        for conn, _, raw in reader.messages():
            s = store.deserialize_cdr(raw, conn.msgtype).header.stamp
            out.append(s.sec * 1_000_000_000 + s.nanosec)
            if len(out) == limit:
                break
    return time.perf_counter() - t0, np.array(out, dtype=np.int64)


def rosbags_ros1(path: Path, limit: int) -> tuple[float, np.ndarray]:
    store = store_of(Stores.ROS1_NOETIC)
    out = []
    t0 = time.perf_counter()
    with Ros1Reader(path) as reader:
        for conn, _, raw in reader.messages():
            s = store.deserialize_ros1(raw, conn.msgtype).header.stamp
            out.append(s.sec * 1_000_000_000 + s.nanosec)
            if len(out) == limit:
                break
    return time.perf_counter() - t0, np.array(out, dtype=np.int64)


def stamps(n: int) -> tuple[np.ndarray, np.ndarray]:
    """(generation, reception) times in ns of ``n`` messages: every stamp different, delays of 1..40 ms."""
    rng = np.random.default_rng(1)
    g = T0 + 10_000_000 * np.arange(n, dtype=np.int64) + rng.integers(0, 1_000_000, size=n)
    return g, g + rng.integers(1_000_000, 40_000_000, size=n)


MAKERS = {"db3": (make_db3, "bag"), "ros1": (make_ros1, "bag.bag")}


def cli_section(args: argparse.Namespace, tmp: Path, bags: dict[str, Path], in_process: dict[str, float]) -> None:
    """``aoi-trace age`` of each kind of bag, cold, at two lengths in messages."""
    env, lengths = environment(tmp), tuple(args.cli_lengths)
    for kind, (make, name) in MAKERS.items():
        paths = {n: bags[kind] if n == args.messages else tmp / f"cli-{n}" / name for n in lengths}
        for n, path in paths.items():
            if not path.exists():
                path.parent.mkdir(exist_ok=True)
                make(path, *stamps(n))
        cold = cold_command(f"aoi-trace age (a {'rosbag2 SQLite3' if kind == 'db3' else 'ROS 1'} bag) --topic /reading",
                            lambda n, paths=paths: ["age", str(paths[n]), "--topic", "/reading"], lengths,
                            repeat=args.cli_repeat, env=env, unit="messages")  # fmt: skip
        if cold.marginal_s > 0:
            rate = 1 / cold.marginal_s
            print(f"  marginal rate {rate / 1e6:.2f} M messages/s: {rate / in_process[kind]:.2f}x the in-process "
                  f"rate ({in_process[kind] / 1e6:.2f} M messages/s)")  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--messages", type=int, default=1_000_000, help="messages per bag (default 10^6)")
    ap.add_argument("--baseline-messages", type=int, default=None, help="messages rosbags reads (default all)")
    ap.add_argument("--repeat", type=int, default=2, help="runs of ours, the best kept (default 2)")
    add_cli_flags(ap, (200_000, 1_000_000), unit="messages")
    args = ap.parse_args(argv)
    n = args.messages
    limit = n if args.baseline_messages is None else min(n, args.baseline_messages)
    g, r = stamps(n)
    with tempfile.TemporaryDirectory(prefix="bench-bags-") as tmp:
        bags = {
            "db3": (make_db3(Path(tmp) / "bag", g, r), rosbags_db3),
            "ros1": (make_ros1(Path(tmp) / "bag.bag", g, r), rosbags_ros1),
        }
        print(f"{n:,} messages per bag; rosbags reads {limit:,}")
        rates: dict[str, float] = {}
        for name, (path, baseline) in bags.items():
            t_ours, g_ours = ours(path, args.repeat)
            t_base, g_base = baseline(path, limit)
            by_time = g[np.argsort(r, kind="stable")][:limit]  # rosbags reads in log-time order, ours in file order
            if not (np.array_equal(g_ours, g) and np.array_equal(np.sort(g_base), np.sort(by_time))):
                print(f"{name}: the stamps read differ from those written", file=sys.stderr)
                return 1
            rate_ours, rate_base = n / t_ours, limit / t_base
            rates[name] = rate_ours
            print(
                f"{name:<5} ours {rate_ours:>13,.0f} messages/s   rosbags {rate_base:>11,.0f} messages/s   "
                f"ratio {rate_ours / rate_base:,.1f}x"
            )
        if not args.no_cli:
            cli_section(args, Path(tmp), {name: path for name, (path, _) in bags.items()}, rates)
    return 0


if __name__ == "__main__":
    sys.exit(main())
