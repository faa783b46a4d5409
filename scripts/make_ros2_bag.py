"""Write a realistic ROS 2 bag (rosbag2, MCAP storage, zstd) for the README's "Your own logs".

usage: python scripts/make_ros2_bag.py OUT_DIR [--seconds S] [--seed N] [--force] [--storage mcap|sqlite3|ros1]

OUT_DIR must not exist; --force replaces a bag this script wrote there, and nothing else.

``--storage`` picks the format of the same messages: rosbag2 with MCAP storage (the default,
zstd chunks), rosbag2 with SQLite3 storage (``OUT_DIR/OUT_DIR.db3``, Humble's default), or a ROS 1
bag (``OUT_DIR/OUT_DIR.bag``, lz4 chunks; the messages converted by rosbags, a ``seq`` of 0 in
each Header).

A small robot, recorded over a Wi-Fi link, by rosbags' rosbag2 writer (the same library that
``aoi-trace age`` decodes with):

- ``/wheel/speed``: a custom type ``robot_msgs/msg/WheelSpeed`` (``std_msgs/Header header``,
  ``float64 speed``), 100 Hz, sent over the Wi-Fi link: a packet-level Gilbert–Elliott channel,
  delays of 2 ms plus an exponential 1 ms in the good state, 15–120 ms in bursts of the bad state;
- ``/imu/data``: ``sensor_msgs/msg/Imu``, 200 Hz, on the robot's own computer (delays 0.2–1 ms);
- ``/diagnostics/status``: ``std_msgs/msg/String``, 1 Hz, no stamp.

The sender stamps ``header.stamp`` when it samples; the recorder's log time is the reception. The
same seed gives the same messages and times (the file also names the rosbags version).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from rosbags.rosbag1 import Writer as Ros1Writer
from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer, WriterError
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

T0 = 1_767_225_600_000_000_000  # 2026-01-01 00:00:00 UTC, ns
WHEEL = "robot_msgs/msg/WheelSpeed"


def wifi_delays(rng: np.random.Generator, n: int) -> np.ndarray:
    """Per-packet delays (ns) of a Gilbert–Elliott link: bursts of long delays."""
    bad = np.zeros(n, dtype=bool)
    state = False
    for i in range(n):
        state = rng.random() < (0.9 if state else 0.01)  # bad: stays with 0.9; good: enters with 0.01
        bad[i] = state
    good = 2_000_000 + rng.exponential(1_000_000, size=n)
    burst = rng.uniform(15_000_000, 120_000_000, size=n)
    return np.where(bad, burst, good).astype(np.int64)


#: The storage file each --storage writes in OUT_DIR (beside rosbag2's metadata.yaml).
STORAGE_FILES = (".mcap", ".db3", ".bag")


class Refused(Exception):
    """OUT_DIR cannot be written: the sentence says why."""


def bag_files(out: Path) -> list[Path] | None:
    """The files of a bag this script writes in ``out`` (``metadata.yaml`` and ``OUT.mcap``, either
    missing after an interrupted run), or None when ``out`` holds anything else."""
    ours = {"metadata.yaml", *(f"{out.name}{ext}" for ext in STORAGE_FILES)}
    entries = list(out.iterdir())
    if any(e.name not in ours or e.is_symlink() or not e.is_file() for e in entries):
        return None
    return entries


def remove_bag(out: Path) -> None:
    """Remove a bag this script wrote: its own files, then the directory (never anything else)."""
    for f in bag_files(out) or ():
        f.unlink()
    out.rmdir()


def clear_output(out: Path, *, force: bool) -> None:
    """Refuse an existing ``out`` without ``force``; with it, remove only a bag this script wrote."""
    if not out.exists() and not out.is_symlink():
        return
    if not force:
        raise Refused(f"{out} exists; use --force to replace it (only a bag this script wrote is removed)")
    if out.is_symlink() or not out.is_dir():
        raise Refused(f"{out} is a file, not a bag directory; nothing was removed: give another OUT_DIR")
    files = bag_files(out)
    if files is None:
        ours = ("metadata.yaml", *(f"{out.name}{ext}" for ext in STORAGE_FILES))
        other = sorted(e.name for e in out.iterdir() if e.name not in ours)
        raise Refused(
            f"{out} is not a bag this script writes (it holds {other[0]!r}); nothing was removed: give another OUT_DIR"
        )
    remove_bag(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("out", metavar="OUT_DIR", help="the bag directory to write (it must not exist)")
    ap.add_argument("--seconds", type=int, default=60, help="recording length (default 60)")
    ap.add_argument("--seed", type=int, default=2026, help="random seed (default 2026)")
    ap.add_argument("--force", action="store_true", help="replace OUT_DIR if it holds a bag this script wrote")
    ap.add_argument(
        "--storage",
        choices=("mcap", "sqlite3", "ros1"),
        default="mcap",
        help="rosbag2 with MCAP (default) or SQLite3 storage, or a ROS 1 bag",
    )
    args = ap.parse_args(argv)
    out = Path(args.out)
    try:
        clear_output(out, force=args.force)
        out.parent.mkdir(parents=True, exist_ok=True)
        return write_bag(out, seconds=args.seconds, seed=args.seed, storage=args.storage)
    except Refused as exc:
        print(f"make_ros2_bag.py: error: {exc}", file=sys.stderr)
        return 2
    except (OSError, WriterError) as exc:
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else exc
        print(f"make_ros2_bag.py: error: cannot write {out}: {reason}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"make_ros2_bag.py: interrupted; {out} was not written", file=sys.stderr)
        return 130


def write_bag(out: Path, *, seconds: int, seed: int, storage: str = "mcap") -> int:
    """Write the bag into ``out`` (which must not exist); on any failure or interrupt, remove what was written."""
    try:
        return _write_bag(out, seconds=seconds, seed=seed, storage=storage)
    except BaseException:
        if out.is_dir() and bag_files(out) is not None:  # the writer created it: everything in it is ours
            remove_bag(out)
        raise


def _write_bag(out: Path, *, seconds: int, seed: int, storage: str) -> int:
    store = get_typestore(Stores.ROS2_JAZZY)
    store.register(get_types_from_msg("std_msgs/Header header\nfloat64 speed\n", WHEEL))
    Time, Header = store.types["builtin_interfaces/msg/Time"], store.types["std_msgs/msg/Header"]
    Wheel, Imu, String = store.types[WHEEL], store.types["sensor_msgs/msg/Imu"], store.types["std_msgs/msg/String"]
    Quaternion, Vector3 = store.types["geometry_msgs/msg/Quaternion"], store.types["geometry_msgs/msg/Vector3"]
    rng = np.random.default_rng(seed)

    def header(g: int, frame: str) -> object:
        return Header(stamp=Time(sec=g // 10**9, nanosec=g % 10**9), frame_id=frame)

    rows: list[tuple[int, str, bytes]] = []  # (log time, topic, payload)
    n = 100 * seconds
    g = T0 + 10_000_000 * np.arange(n, dtype=np.int64) + rng.integers(-50_000, 50_000, size=n)  # jittered 100 Hz
    for gi, ri, k in zip(g, g + wifi_delays(rng, n), range(n), strict=True):
        msg = Wheel(header=header(int(gi), "base_link"), speed=1.5 + 0.3 * np.sin(k / 50))
        rows.append((int(ri), "/wheel/speed", bytes(store.serialize_cdr(msg, WHEEL))))
    m = 200 * seconds
    gi_imu = T0 + 5_000_000 * np.arange(m, dtype=np.int64)
    zero = np.zeros(9)
    for gi, ri in zip(gi_imu, gi_imu + rng.integers(200_000, 1_000_000, size=m), strict=True):
        imu = Imu(
            header=header(int(gi), "imu_link"),
            orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0),
            orientation_covariance=zero,
            angular_velocity=Vector3(x=0.0, y=0.0, z=float(rng.normal(0, 0.01))),
            angular_velocity_covariance=zero,
            linear_acceleration=Vector3(x=0.0, y=0.0, z=9.81),
            linear_acceleration_covariance=zero,
        )
        rows.append((int(ri), "/imu/data", bytes(store.serialize_cdr(imu, "sensor_msgs/msg/Imu"))))
    for s in range(seconds):
        status = String(data=f"ok: battery {100 - s / 10:.1f} %")
        rows.append(
            (T0 + s * 10**9 + 300_000, "/diagnostics/status", bytes(store.serialize_cdr(status, "std_msgs/msg/String")))
        )
    rows.sort(key=lambda row: row[0])  # a recorder writes in reception order

    types = {"/wheel/speed": WHEEL, "/imu/data": "sensor_msgs/msg/Imu", "/diagnostics/status": "std_msgs/msg/String"}
    counts = dict.fromkeys(types, 0)
    if storage == "ros1":
        return write_ros1(out, rows, types, store, seconds)
    sqlite = storage == "sqlite3"
    writer = Writer(out, version=9, storage_plugin=StoragePlugin.SQLITE3 if sqlite else StoragePlugin.MCAP)
    if not sqlite:  # rosbags' SQLite3 storage has no storage-side compression
        writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    with writer:
        conns = {t: writer.add_connection(t, msgtype, typestore=store) for t, msgtype in types.items()}
        for log_time, topic, data in rows:
            writer.write(conns[topic], log_time, data)
            counts[topic] += 1
    files = sorted(out.glob("*.db3" if sqlite else "*.mcap"))
    size = sum(f.stat().st_size for f in files)
    listing = ", ".join(f"{t} {c:,}" for t, c in counts.items())
    kind = "SQLite3" if sqlite else "MCAP, zstd"
    print(f"wrote {out} (rosbag2, {kind}; {size / 1e6:.1f} MB): {listing} messages over {seconds} s")
    return 0


def write_ros1(
    out: Path, rows: list[tuple[int, str, bytes]], types: dict[str, str], store: object, seconds: int
) -> int:
    """The same messages as a ROS 1 bag, ``OUT_DIR/OUT_DIR.bag`` (lz4 chunks), converted from CDR by rosbags."""
    ros1 = get_typestore(Stores.ROS1_NOETIC)  # its std_msgs/Header has the seq of ROS 1
    ros1.register(get_types_from_msg("std_msgs/Header header\nfloat64 speed\n", WHEEL))
    out.mkdir(parents=True)
    path = out / f"{out.name}.bag"
    writer = Ros1Writer(path)
    writer.set_compression(Ros1Writer.CompressionFormat.LZ4)
    counts = dict.fromkeys(types, 0)
    with writer:
        conns = {t: writer.add_connection(t, msgtype, typestore=ros1) for t, msgtype in types.items()}
        for log_time, topic, data in rows:
            writer.write(conns[topic], log_time, bytes(store.cdr_to_ros1(data, types[topic])))  # type: ignore[attr-defined]
            counts[topic] += 1
    listing = ", ".join(f"{t} {c:,}" for t, c in counts.items())
    size = path.stat().st_size
    print(f"wrote {path} (ROS 1 bag, lz4; {size / 1e6:.1f} MB): {listing} messages over {seconds} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
