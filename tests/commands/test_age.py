"""aoi-trace age: the stamps of foreign MCAP logs (ROS 2 bags written by rosbags' writer) and their age.

Every figure is checked against an independent derivation: the delays and times the test wrote,
closed forms (a periodic stream), a brute-force integration of the saw-tooth on an integer grid,
a per-slot loop for E[f(Δ)], and rosbags' own per-message decoding for the fast path.
"""

from __future__ import annotations

import csv
import io
import json
import math
import struct
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import cli
from logs import MS, T0
from mcap.writer import CompressionType, IndexType
from mcap.writer import Writer as McapWriter
from numpy.typing import NDArray
from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin
from rosbags.rosbag2 import Writer as BagWriter
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from aoi_trace.analysis.age import age, ef_delta, mean_aoi, peak_aoi
from aoi_trace.channels import parse_channel
from aoi_trace.errors import ConfigError, LogError
from aoi_trace.model import FTable, f_table
from aoi_trace.recorders.bags.stamps import read_stamps
from aoi_trace.recorders.log_delays import logged_transmissions

READING = "demo_msgs/msg/Reading"


def typestore() -> Typestore:
    store = get_typestore(Stores.ROS2_JAZZY)
    store.register(get_types_from_msg("std_msgs/Header header\nfloat64 value\n", READING))
    store.register(get_types_from_msg("string id\nbuiltin_interfaces/Time stamp\n", "demo_msgs/msg/Tagged"))
    store.register(get_types_from_msg("int64 t_ns\nfloat64 t_s\n", "demo_msgs/msg/Clock"))
    store.register(get_types_from_msg("int64 a\nint64 b\n", "example_interfaces/msg/AddTwoInts_Request"))
    store.register(get_types_from_msg("int64 sum\n", "example_interfaces/msg/AddTwoInts_Response"))
    store.register(
        get_types_from_msg(
            "service_msgs/ServiceEventInfo info\n"
            "example_interfaces/AddTwoInts_Request[<=1] request\n"
            "example_interfaces/AddTwoInts_Response[<=1] response\n",
            "example_interfaces/msg/AddTwoInts_Event",
        )
    )
    return store


STORE = typestore()


def reading(g: int, value: float = 0.5, frame: str = "base_link") -> bytes:
    T, H, R = (STORE.types[n] for n in ("builtin_interfaces/msg/Time", "std_msgs/msg/Header", READING))
    msg = R(header=H(stamp=T(sec=g // 10**9, nanosec=g % 10**9), frame_id=frame), value=value)
    return bytes(STORE.serialize_cdr(msg, READING))


def string(msg: Any) -> bytes:
    return bytes(STORE.serialize_cdr(msg, "std_msgs/msg/String"))


def write_bag(path: Path, rows: Sequence[tuple[str, str, int, bytes]], *, zstd: bool = False) -> Path:
    """A rosbag2 bag (MCAP storage) by rosbags' writer: rows of (topic, type, log time, payload)."""
    w = BagWriter(path, version=9, storage_plugin=StoragePlugin.MCAP)
    if zstd:
        w.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    with w:
        conns: dict[str, Any] = {}
        for topic, msgtype, log_time, data in rows:
            if topic not in conns:
                conns[topic] = w.add_connection(topic, msgtype, typestore=STORE)
            w.write(conns[topic], log_time, data)
    return path / f"{path.name}.mcap"


def write_mcap(
    path: Path,
    rows: Sequence[tuple[str, str, int, bytes]],
    *,
    compression: str = "zstd",
    chunked: bool = True,
    chunk_size: int = 1 << 20,
    indexes: bool = True,
    publish: Sequence[int] | None = None,
    schema_text: dict[str, str] | None = None,
) -> Path:
    """The same messages through the mcap package's writer: any compression, unchunked, no message indexes."""
    kinds = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
    with path.open("wb") as fh:
        w = McapWriter(
            fh,
            chunk_size=chunk_size,
            compression=kinds[compression],
            use_chunking=chunked,
            index_types=IndexType.ALL if indexes else IndexType.CHUNK,
        )
        w.start(profile="ros2", library="test")
        channels: dict[str, int] = {}
        for i, (topic, msgtype, log_time, data) in enumerate(rows):
            if topic not in channels:
                text = (schema_text or {}).get(msgtype) or STORE.generate_msgdef(msgtype, ros_version=2)[0]
                sid = w.register_schema(msgtype, "ros2msg", text.encode())
                channels[topic] = w.register_channel(topic, "cdr", sid)
            pt = log_time if publish is None else publish[i]
            w.add_message(channels[topic], log_time=log_time, publish_time=pt, data=data, sequence=i)
        w.finish()
    return path


def periodic(n: int, period: int, delay: int | NDArray[np.int64]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    g = T0 + period * np.arange(n, dtype=np.int64)
    return g, g + delay


def rows_of(g: NDArray[np.int64], r: NDArray[np.int64], topic: str = "/reading") -> list[tuple[str, str, int, bytes]]:
    return [(topic, READING, int(ri), reading(int(gi), float(i))) for i, (gi, ri) in enumerate(zip(g, r, strict=True))]


def known_delays(n: int, seed: int = 3) -> NDArray[np.int64]:
    return np.random.default_rng(seed).integers(1 * MS, 40 * MS, size=n)


# --------------------------------------------------------------------------- independent derivations
def brute_mean_aoi(g: NDArray[np.int64], r: NDArray[np.int64]) -> float:
    """∫Δ over [r_first, r_last) on the integer grid: on [t, t+1) Δ = s − max{g_i : r_i ≤ t}, integral t + ½ − G(t)."""
    total = 0.0
    for t in range(int(r.min()), int(r.max())):
        total += t + 0.5 - int(g[r <= t].max())
    return total / float(r.max() - r.min())


def brute_peak(g: NDArray[np.int64], r: NDArray[np.int64]) -> float:
    peaks = []
    for t in np.unique(r)[1:]:
        before, after = int(g[r < t].max()), int(g[r <= t].max())
        if after > before:
            peaks.append(int(t) - before)
    return float(np.mean(peaks))


def brute_ef(g: NDArray[np.int64], r: NDArray[np.int64], A: float, sigma: float, slot_ns: int) -> float:
    t0 = int(g.min())
    sg, sr = (g - t0) // slot_ns, (r - t0) // slot_ns
    f = f_table(np.array([[A]]), np.array([[sigma]]), 10_000)
    values = [f[max(n - int(sg[sr <= n].max()), 0)] for n in range(int(sr.min()), int(sr.max()) + 1)]
    return float(np.mean(values))


# --------------------------------------------------------------------------- the stamps of a bag
def test_custom_type_with_header_and_float64_known_delays_and_cadence(tmp_path: Path) -> None:
    n, period = 3000, 10 * MS
    d = known_delays(n)
    g, r = periodic(n, period, d)
    mcap = write_bag(tmp_path / "bag", rows_of(g, r))
    rec = read_stamps(mcap)
    t = rec.topic("/reading")
    assert (t.schema, t.encoding, t.stamp, t.messages) == (READING, "cdr", "header.stamp", n)
    assert t.decoded == 0  # the fast path read every stamp
    np.testing.assert_array_equal(t.generation_ns, g)
    np.testing.assert_array_equal(t.reception_ns, r)
    a = age(t.generation_ns, t.reception_ns)
    assert a.delays.mean_s == pytest.approx(float(np.mean(d)) / 1e9, rel=1e-12)
    assert (a.delays.min_s, a.delays.max_s) == (int(d.min()) / 1e9, int(d.max()) / 1e9)
    gaps = np.diff(np.sort(r))
    assert a.inter_reception.mean_s == pytest.approx(float(np.mean(gaps)) / 1e9, rel=1e-12)
    assert rec.warnings == ()


@pytest.mark.parametrize(
    ("compression", "chunked", "indexes"),
    [("zstd", True, True), ("lz4", True, True), ("none", True, True), ("none", False, True), ("zstd", True, False)],
    ids=["zstd", "lz4", "none", "unchunked", "no-message-indexes"],
)
def test_every_compression_unchunked_and_chunks_without_indexes(
    tmp_path: Path, compression: str, chunked: bool, indexes: bool
) -> None:
    n = 5000
    g, r = periodic(n, 7 * MS, known_delays(n, seed=5))
    rows = rows_of(g, r)
    String = STORE.types["std_msgs/msg/String"]
    for i in range(0, n, 9):
        rows[i] = ("/chatter", "std_msgs/msg/String", int(r[i]), string(String(data="x" * (i % 7))))
    keep = np.ones(n, dtype=bool)
    keep[::9] = False
    path = write_mcap(
        tmp_path / "x.mcap", rows, compression=compression, chunked=chunked, indexes=indexes, chunk_size=64 << 10
    )
    rec = read_stamps(path)
    t = rec.topic("/reading")
    np.testing.assert_array_equal(t.generation_ns, g[keep])
    np.testing.assert_array_equal(t.reception_ns, r[keep])
    assert t.decoded == 0
    assert rec.topic("/chatter").messages == int((~keep).sum()) and rec.topic("/chatter").stamp is None
    assert rec.warnings == ()


def test_rosbags_zstd_storage_compression(tmp_path: Path) -> None:
    g, r = periodic(2000, 5 * MS, 2 * MS)
    t = read_stamps(write_bag(tmp_path / "bag", rows_of(g, r), zstd=True)).topic("/reading")
    np.testing.assert_array_equal(t.generation_ns, g)


def test_periodic_stream_gives_mean_aoi_d_plus_half_T_and_peak_d_plus_T(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    d, period = 3 * MS + 123, 20 * MS
    g, r = periodic(1000, period, d)
    bag = write_bag(tmp_path / "bag", rows_of(g, r))
    code, out, _ = cli(capsys, "age", str(bag), "--json")
    assert code == 0
    (row,) = json.loads(out)
    assert row["topic"] == "/reading" and row["stamp"] == "header.stamp" and row["messages"] == 1000
    assert row["mean_aoi_s"] == pytest.approx((d + period / 2) / 1e9, rel=1e-12)
    assert row["mean_peak_aoi_s"] == pytest.approx((d + period) / 1e9, rel=1e-12)
    assert row["mean_delay_s"] == row["min_delay_s"] == row["max_delay_s"] == pytest.approx(d / 1e9, rel=1e-12)


def test_out_of_order_receptions_the_freshest_counts(tmp_path: Path) -> None:
    rng = np.random.default_rng(11)
    n = 300
    g = np.sort(rng.choice(np.arange(0, 4000), size=n, replace=False)).astype(np.int64)
    r = g + rng.integers(1, 400, size=n)  # large jitter: many arrive after a fresher one
    order = rng.permutation(n)  # and the file holds them in no particular order
    path = write_mcap(tmp_path / "ooo.mcap", rows_of(T0 + g[order], T0 + r[order]))
    t = read_stamps(path).topic("/reading")
    gg, rr = t.generation_ns - T0, t.reception_ns - T0
    a = age(gg, rr)
    assert a.out_of_order > 0
    assert a.mean_aoi_s is not None and a.mean_peak_aoi_s is not None
    assert a.mean_aoi_s * 1e9 == pytest.approx(brute_mean_aoi(g, r), rel=1e-12)
    assert a.mean_peak_aoi_s * 1e9 == pytest.approx(brute_peak(g, r), rel=1e-12)
    sorted_g = g[np.argsort(r, kind="stable")]
    assert a.out_of_order == int(np.sum(sorted_g[1:] < np.maximum.accumulate(sorted_g)[:-1]))


def test_ties_in_reception_time_are_one_event() -> None:
    g = np.array([0, 5, 3, 9], dtype=np.int64)
    r = np.array([10, 20, 20, 30], dtype=np.int64)
    assert mean_aoi(g, r) == pytest.approx(brute_mean_aoi(g, r) / 1e9, rel=1e-12)
    peak, peaks = peak_aoi(g, r)
    assert peaks == 2 and peak == pytest.approx(brute_peak(g, r) / 1e9)


def test_clock_skew_negative_delays_are_counted_and_warned(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    g, r = periodic(500, 10 * MS, 2 * MS)
    g[::5] += 5 * MS  # the sender's clock runs 3 ms ahead of the recorder's for a fifth of the messages
    bag = write_bag(tmp_path / "bag", rows_of(g, r))
    code, out, err = cli(capsys, "age", str(bag), "--json")
    (row,) = json.loads(out)
    assert code == 0 and row["negative_delays"] == 100 and row["min_delay_s"] == pytest.approx(-0.003)
    assert "stamped after they were received" in err and "skew" in err and "Traceback" not in err


def test_constant_stamps_are_warned_about(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    r = T0 + 10 * MS * np.arange(50, dtype=np.int64)
    bag = write_bag(tmp_path / "bag", rows_of(np.full(50, T0 - MS, dtype=np.int64), r))
    code, _, err = cli(capsys, "age", str(bag))
    assert code == 0 and "carry the same stamp" in err


def test_topic_without_stamp_is_listed_as_such(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    g, r = periodic(20, 10 * MS, MS)
    rows = rows_of(g, r)
    String = STORE.types["std_msgs/msg/String"]
    rows.append(
        ("/chatter", "std_msgs/msg/String", T0, bytes(STORE.serialize_cdr(String(data="hi"), "std_msgs/msg/String")))
    )
    bag = write_bag(tmp_path / "bag", rows)
    code, out, _ = cli(capsys, "age", str(bag), "--json")
    rows_out = {row["topic"]: row for row in json.loads(out)}
    assert code == 0 and rows_out["/chatter"]["stamp"] is None and rows_out["/chatter"]["messages"] == 1
    assert "no std_msgs/Header" in rows_out["/chatter"]["reason"] and rows_out["/chatter"]["mean_aoi_s"] is None
    code, out, _ = cli(capsys, "age", str(bag))
    assert "/chatter" in out and "no stamp" in out


@pytest.mark.parametrize(
    ("stamp", "message"),
    [
        ("header.stmp", "has no field 'stmp'"),
        ("header.frame_id", "it is a string, not"),
        ("header", "std_msgs/msg/Header message, not"),
        ("value.x", "which has no fields"),
    ],
)
def test_stamp_that_does_not_exist_or_is_not_a_time_is_one_sentence(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], stamp: str, message: str
) -> None:
    g, r = periodic(10, 10 * MS, MS)
    bag = write_bag(tmp_path / "bag", rows_of(g, r))
    code, out, err = cli(capsys, "age", str(bag), "--topic", "/reading", "--stamp", stamp)
    assert code == 2 and out == "" and message in err
    assert err.count("\n") == 1 and err.startswith("aoi-trace: error: --stamp") and "Traceback" not in err


def test_stamp_by_path_integer_ns_float_seconds_and_publish_time(tmp_path: Path) -> None:
    n = 200
    g, r = periodic(n, 10 * MS, known_delays(n))
    Clock, Tagged, T = (
        STORE.types[k] for k in ("demo_msgs/msg/Clock", "demo_msgs/msg/Tagged", "builtin_interfaces/msg/Time")
    )
    rows = []
    for i in range(n):
        gi = int(g[i])
        rows.append(
            (
                "/clock",
                "demo_msgs/msg/Clock",
                int(r[i]),
                bytes(STORE.serialize_cdr(Clock(t_ns=gi, t_s=gi / 1e9), "demo_msgs/msg/Clock")),
            )
        )
        tagged = Tagged(id="sensor-" + "x" * (i % 5), stamp=T(sec=gi // 10**9, nanosec=gi % 10**9))
        rows.append(
            ("/tagged", "demo_msgs/msg/Tagged", int(r[i]), bytes(STORE.serialize_cdr(tagged, "demo_msgs/msg/Tagged")))
        )
    publish = [int(g[i // 2]) for i in range(2 * n)]
    path = write_mcap(tmp_path / "x.mcap", rows, publish=publish)
    ns = read_stamps(path, topics=["/clock"], stamp="t_ns").topic("/clock")
    np.testing.assert_array_equal(ns.generation_ns, g)
    assert ns.decoded == 0  # int64 at payload offset 0
    seconds = read_stamps(path, topics=["/clock"], stamp="t_s").topic("/clock")
    assert np.max(np.abs(seconds.generation_ns - g)) <= 256  # a float64 of 1.7e9 s resolves 238 ns
    assert seconds.decoded == 0
    tagged_t = read_stamps(path, topics=["/tagged"]).topic("/tagged")
    assert tagged_t.stamp == "stamp" and tagged_t.decoded == n  # after a string: decoded by rosbags
    np.testing.assert_array_equal(tagged_t.generation_ns, g)
    pub = read_stamps(path, stamp="publish_time")
    np.testing.assert_array_equal(pub.topic("/tagged").generation_ns, g)
    np.testing.assert_array_equal(pub.topic("/clock").reception_ns, r)


def test_service_event_topics(tmp_path: Path) -> None:
    """ROS 2 (Jazzy on) records services as /NAME/_service_event topics; the stamp is info.stamp, at byte 4."""
    Event, Info, Req, T = (
        STORE.types[k] for k in (
            "example_interfaces/msg/AddTwoInts_Event", "service_msgs/msg/ServiceEventInfo",
            "example_interfaces/msg/AddTwoInts_Request", "builtin_interfaces/msg/Time",
        )
    )  # fmt: skip
    n = 100
    g, r = periodic(n, 50 * MS, known_delays(n, seed=9))
    rows = []
    for i in range(n):
        gi = int(g[i])
        info = Info(
            event_type=i % 4,
            stamp=T(sec=gi // 10**9, nanosec=gi % 10**9),
            client_gid=np.arange(16, dtype=np.uint8),
            sequence_number=i,
        )
        ev = Event(info=info, request=[Req(a=i, b=2)], response=[])
        rows.append(
            (
                "/add_two_ints/_service_event",
                "example_interfaces/msg/AddTwoInts_Event",
                int(r[i]),
                bytes(STORE.serialize_cdr(ev, "example_interfaces/msg/AddTwoInts_Event")),
            )
        )
    g2, r2 = periodic(30, 10 * MS, MS)
    bag = write_bag(tmp_path / "bag", rows + rows_of(g2, r2))
    listed = read_stamps(bag)
    assert listed.topic("/add_two_ints/_service_event").stamp is None  # no Header, no top-level stamp
    assert listed.topic("/reading").stamp == "header.stamp"
    t = read_stamps(bag, topics=["/add_two_ints/_service_event"], stamp="info.stamp").topic(
        "/add_two_ints/_service_event"
    )
    np.testing.assert_array_equal(t.generation_ns, g)
    assert t.decoded == 0  # uint8 event_type, then the Time aligned to 4: a fixed offset


def test_split_bag_is_one_recording(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    n, period, d = 400, 10 * MS, 4 * MS
    g, r = periodic(n, period, d)
    half = n // 2
    first = write_bag(tmp_path / "run_0", rows_of(g[:half], r[:half]))
    second = write_bag(tmp_path / "run_1", rows_of(g[half:], r[half:]))
    rec = read_stamps([first, second])
    t = rec.topic("/reading")
    np.testing.assert_array_equal(t.generation_ns, g)
    code, out, _ = cli(capsys, "age", str(first), str(second), "--json")
    (row,) = json.loads(out)
    assert row["messages"] == n and row["mean_aoi_s"] == pytest.approx((d + period / 2) / 1e9, rel=1e-12)
    # a rosbag2 directory of split files, numbered past 9: read in their numbered order
    bagdir = tmp_path / "split"
    bagdir.mkdir()
    for k, part in enumerate(np.array_split(np.arange(n), 12)):
        write_mcap(bagdir / f"split_{k}.mcap", rows_of(g[part], r[part]))
    np.testing.assert_array_equal(read_stamps(bagdir).topic("/reading").generation_ns, g)


# --------------------------------------------------------------------------- bad input
def test_non_mcap_file_is_one_sentence(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "notes.json"
    bad.write_text('{"slot": 1}')
    code, out, err = cli(capsys, "age", str(bad))
    head = repr(b'{"slot":')
    assert code == 2 and out == ""
    assert err == f"aoi-trace: error: {bad} is not an MCAP file (bad magic {head}; it looks like JSON text)\n"
    for head, what in ((b"SQLite format 3\x00", "rosbag2 .db3 bag"), (b"#ROSBAG V2.0\n", "ROS 1 bag")):
        other = tmp_path / "other.bag"
        other.write_bytes(head + bytes(64))
        code, out, err = cli(capsys, "age", str(other))
        assert code == 2 and out == "" and what in err and err.count("\n") == 1
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    assert cli(capsys, "age", str(empty))[0] == 2
    code, _, err = cli(capsys, "age", str(tmp_path / "missing.mcap"))
    assert code == 2 and "cannot open" in err


def test_a_chunk_that_fails_its_crc_is_one_sentence_and_no_crc_reads_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    g, r = periodic(100, 10 * MS, MS)
    rows = rows_of(g, r)
    path = write_mcap(tmp_path / "x.mcap", rows, compression="none")
    data = bytearray(path.read_bytes())
    at = data.index(rows[50][3]) + len(rows[50][3]) - 1  # the last byte of a payload: its float64 value
    data[at] ^= 0xFF
    path.write_bytes(bytes(data))
    code, out, err = cli(capsys, "age", str(path))
    assert code == 2 and out == "" and "fails its CRC check" in err and err.count("\n") == 1
    code, out, _ = cli(capsys, "age", str(path), "--no-crc", "--json")
    assert code == 0 and json.loads(out)[0]["messages"] == 100


def test_truncated_bag_is_read_to_its_last_whole_chunk(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    n = 6000
    g, r = periodic(n, 10 * MS, known_delays(n))
    path = write_mcap(tmp_path / "full.mcap", rows_of(g, r), chunk_size=32 << 10)
    data = path.read_bytes()
    chunks = chunk_spans(data)
    assert len(chunks) > 4
    # cut in the middle of the fourth chunk: three whole chunks remain
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: (chunks[3][0] + chunks[3][1]) // 2])
    rec = read_stamps(cut)
    t = rec.topic("/reading")
    assert 0 < t.messages < n
    np.testing.assert_array_equal(t.generation_ns, g[: t.messages])
    assert t.messages == messages_in(data, chunks[:3])
    (warning,) = rec.warnings
    assert "truncated" in warning and "3 whole chunks" in warning
    code, out, err = cli(capsys, "age", str(cut), "--json")
    assert code == 0 and json.loads(out)[0]["messages"] == t.messages and "truncated" in err
    # cut inside the message indexes after the third chunk: the chunk is whole, its walk finds every message
    cut.write_bytes(data[: chunks[2][1] + 20])
    t = read_stamps(cut).topic("/reading")
    assert t.messages == messages_in(data, chunks[:3])
    np.testing.assert_array_equal(t.generation_ns, g[: t.messages])


def chunk_spans(data: bytes) -> list[tuple[int, int]]:
    """(start, end) of each top-level chunk record."""
    out, pos = [], 8
    while pos + 9 <= len(data):
        op = data[pos]
        (length,) = struct.unpack_from("<Q", data, pos + 1)
        if op == 0x06:
            out.append((pos, pos + 9 + length))
        if op == 0x02:
            break
        pos += 9 + length
    return out


def messages_in(data: bytes, chunks: Sequence[tuple[int, int]]) -> int:
    """Count the message records inside chunks (uncompressed zstd), independently of the reader."""
    import zstandard

    total = 0
    for start, _ in chunks:
        body = start + 9
        usize = struct.unpack_from("<Q", data, body + 16)[0]
        (clen_name,) = struct.unpack_from("<I", data, body + 28)
        p = body + 32 + clen_name
        (clen,) = struct.unpack_from("<Q", data, p)
        raw = zstandard.ZstdDecompressor().decompress(data[p + 8 : p + 8 + clen], max_output_size=usize)
        pos = 0
        while pos < len(raw):
            (length,) = struct.unpack_from("<Q", raw, pos + 1)
            total += raw[pos] == 0x05
            pos += 9 + length
    return total


def test_schema_that_does_not_parse_is_one_sentence(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    g, r = periodic(5, 10 * MS, MS)
    path = write_mcap(
        tmp_path / "bad.mcap", rows_of(g, r), schema_text={READING: "std_msgs/Header header\nfloat64 ~!@ value\n"}
    )
    code, out, err = cli(capsys, "age", str(path))
    assert code == 2 and out == "" and err.count("\n") == 1
    assert err.startswith("aoi-trace: error: the ros2msg schema 'demo_msgs/msg/Reading' of /reading does not parse")
    with pytest.raises(LogError, match="does not parse"):
        read_stamps(path)


def test_unknown_topic_is_one_sentence(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    g, r = periodic(5, 10 * MS, MS)
    bag = write_bag(tmp_path / "bag", rows_of(g, r))
    code, _, err = cli(capsys, "age", str(bag), "--topic", "/nope")
    assert code == 2 and "no topic /nope" in err and "/reading" in err


# --------------------------------------------------------------------------- the fast path against the decoder
def test_fast_path_agrees_with_rosbags_decoding(tmp_path: Path) -> None:
    n = 2000
    g, r = periodic(n, 3 * MS, known_delays(n, seed=21))
    rows = [
        ("/reading", READING, int(ri), reading(int(gi), 0.25 * i, "f" * (i % 13)))
        for i, (gi, ri) in enumerate(zip(g, r, strict=True))
    ]
    path = write_mcap(tmp_path / "x.mcap", rows, compression="lz4")
    t = read_stamps(path).topic("/reading")
    decoded = []
    for _, _, _, payload in rows:
        h = STORE.deserialize_cdr(payload, READING).header.stamp
        decoded.append(h.sec * 10**9 + h.nanosec)
    np.testing.assert_array_equal(t.generation_ns, np.asarray(decoded))
    assert t.decoded == 0


def test_json_topic(tmp_path: Path) -> None:
    g, r = periodic(50, 10 * MS, known_delays(50))
    with (tmp_path / "j.mcap").open("wb") as fh:
        w = McapWriter(fh)
        w.start()
        sid = w.register_schema("Reading", "jsonschema", b"{}")
        cid = w.register_channel("/json", "json", sid)
        for gi, ri in zip(g, r, strict=True):
            msg = {"header": {"stamp": {"sec": int(gi) // 10**9, "nanosec": int(gi) % 10**9}}, "value": 1.0}
            w.add_message(cid, log_time=int(ri), publish_time=int(ri), data=json.dumps(msg).encode())
        w.finish()
    t = read_stamps(tmp_path / "j.mcap").topic("/json")
    assert t.stamp == "header.stamp"
    np.testing.assert_array_equal(t.generation_ns, g)


# --------------------------------------------------------------------------- E[f(Δ)] and the channel
def test_ef_delta_against_a_per_slot_loop() -> None:
    rng = np.random.default_rng(4)
    n = 200
    g = np.sort(rng.integers(0, 50_000, size=n)).astype(np.int64)
    r = g + rng.integers(-300, 3000, size=n)  # skew too: some negative delays
    for A in (0.9, 1.0, 1.05):
        got = ef_delta(g, r, FTable(np.array([[A]]), np.array([[2.0]])), 1000)
        assert got == pytest.approx(brute_ef(g, r, A, 2.0, 1000), rel=1e-12)


def test_ef_delta_in_the_command(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    n = 300
    g, r = periodic(n, 10 * MS, known_delays(n))
    bag = write_bag(tmp_path / "bag", rows_of(g, r))
    code, out, _ = cli(capsys, "age", str(bag), "--A", "0.95", "--sigma", "0.5", "--slot-ns", str(MS), "--json")
    (row,) = json.loads(out)
    assert code == 0 and row["ef_delta"] == pytest.approx(brute_ef(g - T0, r - T0, 0.95, 0.5, MS), rel=1e-12)
    code, _, err = cli(capsys, "age", str(bag), "--A", "0.95")
    assert code == 2 and "--slot-ns" in err


def test_trace_and_empirical_channels_take_the_topic_delays(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    n = 500
    d = known_delays(n)
    g, r = periodic(n, 10 * MS, d)
    order = np.random.default_rng(2).permutation(n)
    path = write_mcap(tmp_path / "x.mcap", rows_of(g[order], r[order]))  # the file order is not the reception order
    slot = 2 * MS
    by_reception = d[np.argsort(r, kind="stable")]
    expected = np.array([max(1, math.ceil(int(x) / slot)) for x in by_reception], dtype=np.int64)
    ch = parse_channel(f"trace:path={path},topic=/reading,slot_ns={slot}", log_delays=logged_transmissions)
    np.testing.assert_array_equal(ch.delays, expected)
    assert ch.spec == f"trace:path={path},topic=/reading,slot_ns={slot}"
    emp = parse_channel(
        f"empirical:path={path},topic=/reading,stamp=header.stamp,slot_ns={slot}", log_delays=logged_transmissions
    )
    values, counts = np.unique(expected, return_counts=True)
    pmf = emp.pmf()
    np.testing.assert_array_equal(pmf.support, values)
    np.testing.assert_allclose(pmf.prob, counts / n, rtol=1e-12)
    code, out, _ = cli(
        capsys, "theory", "--A", "0.9", "--channel", f"trace:path={path},topic=/reading,slot_ns={slot}", "--json"
    )
    assert code == 0 and json.loads(out)["mean_y"] == pytest.approx(float(expected.mean()), rel=1e-9)
    with pytest.raises(ConfigError, match="needs slot_ns"):
        parse_channel(f"trace:path={path},topic=/reading", log_delays=logged_transmissions)


# --------------------------------------------------------------------------- Rerun
def test_view_age_sends_the_exact_sawtooth_and_the_receptions(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import pyarrow as pa
    from rerun.chunk import RrdReader

    n = 400
    g, r = periodic(n, 10 * MS, known_delays(n, seed=8))  # delays of 1..40 ms: out of order receptions
    String = STORE.types["std_msgs/msg/String"]
    rows = rows_of(g, r) + [("/chatter", "std_msgs/msg/String", T0, string(String(data="no stamp")))]
    bag = write_bag(tmp_path / "bag", rows)
    out_rrd = tmp_path / "age.rrd"
    code, out, err = cli(capsys, "view", str(bag), "--age", "--save", str(out_rrd), "--max-points", "0")
    assert code == 0 and out.startswith(f"wrote {out_rrd}: the AoI of 1 topic") and "Traceback" not in err
    series: dict[str, tuple[list[NDArray[np.int64]], list[NDArray[np.float64]]]] = {}
    docs: list[str] = []
    for chunk in RrdReader(out_rrd).stream():
        rb = chunk.to_record_batch()
        if chunk.is_static:
            if "TextDocument:text" in rb.schema.names:
                docs.extend(str(x[0] if isinstance(x, list) else x) for x in rb.column("TextDocument:text").to_pylist())
        elif "Scalars:scalars" in rb.schema.names:
            t, v = series.setdefault(chunk.entity_path, ([], []))
            t.append(np.asarray(rb.column("log_time").cast(pa.int64())))
            v.append(np.asarray(rb.column("Scalars:scalars").flatten()))
    assert set(series) == {"/age/reading/aoi", "/age/reading/receptions"}
    t = np.concatenate(series["/age/reading/aoi"][0])
    v = np.concatenate(series["/age/reading/aoi"][1])
    truth = np.array([int(x) - int(g[r <= x].max()) for x in t]) / 1e9  # Δ(t) = t − max{g : r ≤ t}
    assert np.max(np.abs(v - truth)) <= 1.01e-9  # the vertex just before a drop sits 1 ns early
    mt = np.concatenate(series["/age/reading/receptions"][0])
    mv = np.concatenate(series["/age/reading/receptions"][1])
    np.testing.assert_array_equal(np.sort(mt), np.sort(r))
    np.testing.assert_allclose(np.sort(mv), np.sort((r - g) / 1e9), rtol=1e-12)
    (doc,) = docs
    assert "/reading" in doc and "mean AoI" in doc and "mean peak AoI" in doc
    code, _, err = cli(capsys, "view", str(bag), "--age", "--topic", "/chatter", "--save", str(tmp_path / "x.rrd"))
    assert code == 2 and "no topic of" in err and "has a stamp" in err


def test_protobuf_topic_with_a_timestamp(tmp_path: Path) -> None:
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory, timestamp_pb2

    F = descriptor_pb2.FieldDescriptorProto
    fdp = descriptor_pb2.FileDescriptorProto(
        name="reading.proto", package="demo", dependency=["google/protobuf/timestamp.proto"], syntax="proto3"
    )
    m = fdp.message_type.add(name="Reading")
    m.field.add(name="timestamp", number=1, type=F.TYPE_MESSAGE, type_name=".google.protobuf.Timestamp")
    m.field.add(name="value", number=2, type=F.TYPE_DOUBLE)
    stamp_fdp = descriptor_pb2.FileDescriptorProto()
    timestamp_pb2.DESCRIPTOR.CopyToProto(stamp_fdp)
    pool = descriptor_pool.DescriptorPool()
    pool.Add(stamp_fdp)
    pool.Add(fdp)
    cls = message_factory.GetMessageClass(pool.FindMessageTypeByName("demo.Reading"))
    schema = descriptor_pb2.FileDescriptorSet(file=[fdp, stamp_fdp]).SerializeToString()  # imports listed after
    g, r = periodic(100, 10 * MS, known_delays(100))
    with (tmp_path / "p.mcap").open("wb") as fh:
        w = McapWriter(fh, compression=CompressionType.LZ4)
        w.start()
        cid = w.register_channel("/proto", "protobuf", w.register_schema("demo.Reading", "protobuf", schema))
        for gi, ri in zip(g, r, strict=True):
            msg = cls(value=1.0)
            msg.timestamp.seconds, msg.timestamp.nanos = int(gi) // 10**9, int(gi) % 10**9
            w.add_message(cid, log_time=int(ri), publish_time=int(ri), data=msg.SerializeToString())
        w.finish()
    t = read_stamps(tmp_path / "p.mcap").topic("/proto")
    assert t.stamp == "timestamp" and t.decoded == 100
    np.testing.assert_array_equal(t.generation_ns, g)
    with pytest.raises(ConfigError, match="'seconds' is not a message, so it has no fields"):
        read_stamps(tmp_path / "p.mcap", topics=["/proto"], stamp="timestamp.seconds.x")
    seconds = read_stamps(tmp_path / "p.mcap", topics=["/proto"], stamp="timestamp.seconds").topic("/proto")
    np.testing.assert_array_equal(seconds.generation_ns, g // 10**9)  # an integer field: read as ns


def test_ros1_topic(tmp_path: Path) -> None:
    """ROS 1 messages (``ros1`` encoding, ``ros1msg`` schema): Header is seq, stamp, frame_id, with no alignment."""
    store = get_typestore(Stores.ROS1_NOETIC)
    store.register(get_types_from_msg("Header header\nfloat64 value\n", READING))
    T, H, R = (store.types[k] for k in ("builtin_interfaces/msg/Time", "std_msgs/msg/Header", READING))
    g, r = periodic(300, 10 * MS, known_delays(300))
    text = store.generate_msgdef(READING, ros_version=1)[0]
    with (tmp_path / "ros1.mcap").open("wb") as fh:
        w = McapWriter(fh)
        w.start(profile="ros1")
        cid = w.register_channel("/reading", "ros1", w.register_schema("demo_msgs/Reading", "ros1msg", text.encode()))
        for i, (gi, ri) in enumerate(zip(g, r, strict=True)):
            msg = R(
                header=H(seq=i, stamp=T(sec=int(gi) // 10**9, nanosec=int(gi) % 10**9), frame_id="x" * (i % 4)),
                value=0.5,
            )
            w.add_message(cid, log_time=int(ri), publish_time=int(ri), data=bytes(store.serialize_ros1(msg, READING)))
        w.finish()
    t = read_stamps(tmp_path / "ros1.mcap").topic("/reading")
    assert t.stamp == "header.stamp" and t.decoded == 0  # after uint32 seq: bytes 4..12, no encapsulation header
    np.testing.assert_array_equal(t.generation_ns, g)


def test_age_of_the_departures_of_a_recorded_run_is_its_logged_aoi() -> None:
    """A log of this toolkit: /channel/departure's publish time is the sample's generation, its log time the
    departure; the slotted age over the departures' span is the AoI the simulator logged, slot by slot."""
    from aoi_trace.commands.age import run
    from aoi_trace.recorders.mcaplog.reader import open_log

    sample = Path(__file__).resolve().parents[2] / "sample_logs" / "d1_meas.mcap"
    with open_log(sample) as log:
        blocks = list(log.blocks())
        A, sigma, slot_ns = log.config["A"], log.config["Sigma"], int(log.config["slot_ns"])
    slot = np.concatenate([b.slot for b in blocks])
    aoi = np.concatenate([b.aoi for b in blocks])
    dep = np.concatenate([b.departures.slot for b in blocks])
    inside = (slot >= dep.min()) & (slot <= dep.max())
    f = f_table(np.asarray(A, dtype=np.float64), np.asarray(sigma, dtype=np.float64), int(aoi.max()))
    res = run([sample], topics=["/channel/departure"], stamp="publish_time", A=json.dumps(A),
              sigma=json.dumps(sigma), slot_ns=slot_ns)  # fmt: skip
    (t,) = res.topics
    assert t.ef_delta == pytest.approx(float(np.mean(f[aoi[inside]])), rel=1e-12)
    assert t.slots == int(inside.sum())


# --------------------------------------------------------------------------- the fast path's own checks
def message_indexes(data: bytes | bytearray) -> list[tuple[int, int, int]]:
    """(channel id, file offset of the (log_time, offset) pairs, pairs) of each top-level MessageIndex record."""
    out, pos = [], 8
    while pos + 9 <= len(data):
        op = data[pos]
        (length,) = struct.unpack_from("<Q", data, pos + 1)
        if op == 0x07:
            cid, nbytes = struct.unpack_from("<HI", data, pos + 9)
            out.append((cid, pos + 15, nbytes // 16))
        if op == 0x02:
            break
        pos += 9 + length
    return out


def test_message_indexes_in_another_order_repeated_or_incomplete_lose_no_message(tmp_path: Path) -> None:
    """The indexes are followed only where they tile a chunk's records; any other chunk is walked."""
    n = 3000
    g, r = periodic(n, 7 * MS, known_delays(n, seed=9))
    rows = rows_of(g, r)
    String = STORE.types["std_msgs/msg/String"]
    for i in range(0, n, 7):
        rows[i] = ("/chatter", "std_msgs/msg/String", int(r[i]), string(String(data="y" * (i % 5))))
    keep = np.ones(n, dtype=bool)
    keep[::7] = False
    path = write_mcap(tmp_path / "x.mcap", rows, chunk_size=16 << 10)
    data = bytearray(path.read_bytes())
    indexes = message_indexes(data)
    reading = max({c for c, _, _ in indexes}, key=lambda c: sum(k for cid, _, k in indexes if cid == c))
    long = [e for e in indexes if e[0] == reading and e[2] >= 4]  # the /reading indexes
    assert len(long) >= 6
    _, at, count = long[1]  # the pairs in reverse order
    pairs = [bytes(data[at + 16 * k : at + 16 * k + 16]) for k in range(count)]
    data[at : at + 16 * count] = b"".join(reversed(pairs))
    _, at, _ = long[3]  # one message listed twice, the next one left out
    data[at + 16 : at + 32] = data[at : at + 16]
    _, at, _ = long[5]  # an offset past the chunk
    data[at + 8 : at + 16] = struct.pack("<Q", 1 << 40)
    path.write_bytes(bytes(data))
    rec = read_stamps(path)
    t = rec.topic("/reading")
    np.testing.assert_array_equal(t.generation_ns, g[keep])
    np.testing.assert_array_equal(t.reception_ns, r[keep])
    assert t.decoded == 0 and rec.topic("/chatter").messages == int((~keep).sum()) and rec.warnings == ()


def test_a_stamp_far_into_the_message_and_a_short_message_at_a_chunk_end(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    STORE.register(get_types_from_msg("float64[16] pad\nbuiltin_interfaces/Time stamp\n", "demo_msgs/msg/Padded"))
    Padded, T = STORE.types["demo_msgs/msg/Padded"], STORE.types["builtin_interfaces/msg/Time"]
    n = 400
    g, r = periodic(n, 10 * MS, known_delays(n, seed=13))
    rows = [
        ("/padded", "demo_msgs/msg/Padded", int(ri),
         bytes(STORE.serialize_cdr(Padded(pad=np.full(16, 0.5), stamp=T(sec=int(gi) // 10**9, nanosec=int(gi) % 10**9)),
                                   "demo_msgs/msg/Padded")))
        for gi, ri in zip(g, r, strict=True)
    ]  # fmt: skip
    t = read_stamps(write_mcap(tmp_path / "p.mcap", rows, compression="lz4")).topic("/padded")
    assert t.stamp == "stamp" and t.decoded == 0  # at payload byte 4 + 128: gathered apart from the header
    np.testing.assert_array_equal(t.generation_ns, g)
    # the last message of the file is cut to 6 payload bytes: too short for its stamp, and for rosbags
    cut = rows_of(g[:50], r[:50])
    cut[-1] = (*cut[-1][:3], cut[-1][3][:6])
    path = write_mcap(tmp_path / "cut.mcap", cut, compression="none")
    code, out, err = cli(capsys, "age", str(path))
    assert code == 2 and out == "" and err.count("\n") == 1
    assert f"the /reading message at log time {int(r[49])} ns cannot be decoded" in err


def test_gather_records_against_struct_unpack() -> None:
    from aoi_trace.recorders.bags.fast import HEADER_LAYOUT, gather_records, layout

    rng = np.random.default_rng(8)
    records, offs = bytearray(), []
    for k in range(60):
        payload = rng.integers(0, 256, size=int(rng.integers(0, 40)), dtype=np.uint8).tobytes()
        offs.append(len(records))
        records += struct.pack("<BQHIQQ", 5, 22 + len(payload), k % 3, k, 1000 + k, 2000 + k) + payload
    buf = np.frombuffer(bytes(records), dtype=np.uint8)
    at = np.asarray(offs, dtype=np.int64)
    wide = layout({"record_length": ("<u8", 1), "log_time": ("<u8", 15), "tail": ("<u4", 60)})
    for dtype in (HEADER_LAYOUT, wide):
        got = gather_records(buf, at, dtype)
        for i, off in enumerate(offs):
            _, length, _, _, log_time, _ = struct.unpack_from("<BQHIQQ", records, off)
            assert int(got["record_length"][i]) == length and int(got["log_time"][i]) == log_time
            if dtype is wide:
                tail = records[off + 60 : off + 64]
                expected = struct.unpack("<I", tail)[0] if len(tail) == 4 else 0  # past the end: zeros
                assert len(tail) < 4 or int(got["tail"][i]) == expected


def test_age_of_a_long_topic_against_exact_integer_sums() -> None:
    """Past the size where age() computes the delays on a second thread; ties and receptions out of order."""
    rng = np.random.default_rng(17)
    n = 300_000
    g = 10_000 * np.arange(n, dtype=np.int64) + rng.integers(0, 3000, size=n)
    r = (g + rng.integers(1000, 40_000, size=n)) // 100 * 100  # coarse log times: many ties
    r[rng.integers(0, n, size=50)] -= 100_000  # and a few receptions out of order
    a = age(g, r)
    order = np.argsort(r, kind="stable")
    gs, rs = g[order], r[order]
    freshest = np.maximum.accumulate(gs)
    last = np.flatnonzero(np.append(rs[1:] != rs[:-1], True))
    u, G = rs[last].tolist(), freshest[last].tolist()
    twice_area = sum((u[j + 1] - u[j]) * (u[j] + u[j + 1] - 2 * G[j]) for j in range(len(u) - 1))  # exact
    assert a.mean_aoi_s is not None and a.mean_peak_aoi_s is not None
    assert a.mean_aoi_s == pytest.approx(twice_area / 2 / (u[-1] - u[0]) / 1e9, rel=1e-12)
    peaks = [u[j] - G[j - 1] for j in range(1, len(u)) if G[j] > G[j - 1]]
    assert a.peaks == len(peaks) and a.mean_peak_aoi_s == pytest.approx(sum(peaks) / len(peaks) / 1e9, rel=1e-12)
    d = (r - g) / 1e9
    assert a.delays.quantiles_s == {f"p{round(q * 100)}": float(np.quantile(d, q)) for q in (0.5, 0.9, 0.99)}
    assert (a.delays.min_s, a.delays.max_s, a.delays.count) == (float(d.min()), float(d.max()), n)
    assert a.delays.mean_s == pytest.approx(float(sum((r - g).tolist())) / n / 1e9, rel=1e-12)
    later = gs[1:] < freshest[:-1]
    assert a.out_of_order == int(later.sum()) and a.stale == int((gs[1:] <= freshest[:-1]).sum())
    gaps = np.diff(rs)
    assert a.inter_reception.count == n - 1 and a.inter_reception.max_s == float(gaps.max()) / 1e9


FIGURES = ("mean_delay_s", "min_delay_s", "max_delay_s", "mean_aoi_s", "mean_peak_aoi_s")
JAZZY = get_typestore(Stores.ROS2_JAZZY)


def write_silent_bag(path: Path) -> Path:
    """A rosbag2 bag by rosbags' writer: /imu, 20 stamped messages 10 ms apart, 2 ms late; /lidar, none."""
    Temp, Header, Time = (JAZZY.types[n] for n in ("sensor_msgs/msg/Temperature", "std_msgs/msg/Header",
                                                     "builtin_interfaces/msg/Time"))  # fmt: skip
    with BagWriter(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        imu = w.add_connection("/imu", "sensor_msgs/msg/Temperature", typestore=JAZZY)
        w.add_connection("/lidar", "sensor_msgs/msg/LaserScan", typestore=JAZZY)
        for i in range(20):
            g = T0 + i * 10 * MS
            stamp = Time(sec=g // 10**9, nanosec=g % 10**9)
            msg = Temp(header=Header(stamp=stamp, frame_id="imu"), temperature=30.0, variance=0.0)
            w.write(imu, g + 2 * MS, bytes(JAZZY.serialize_cdr(msg, "sensor_msgs/msg/Temperature")))
    return path


@pytest.fixture
def bag(tmp_path: Path) -> Path:
    return write_silent_bag(tmp_path / "bag")


def test_json_lists_the_silent_topic_with_zero_messages_and_null_figures(
    bag: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code, out, _ = cli(capsys, "age", str(bag), "--json")
    rows = {row["topic"]: row for row in json.loads(out)}
    assert code == 0 and set(rows) == {"/imu", "/lidar"}
    lidar = rows["/lidar"]
    assert lidar["messages"] == 0 and lidar["schema"] == "sensor_msgs/msg/LaserScan" and lidar["stamp"] is None
    assert all(lidar[k] is None for k in FIGURES)
    imu = rows["/imu"]
    assert imu["messages"] == 20 and imu["mean_delay_s"] == pytest.approx(0.002)  # the other topic is unchanged
    code, out, _ = cli(capsys, "info", "--json", str(bag / "bag.mcap"))  # the same count as info gives
    assert {t["topic"]: t["messages"] for t in json.loads(out)["topics"]} == {"/imu": 20, "/lidar": 0}


def test_csv_and_text_list_the_silent_topic(bag: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = cli(capsys, "age", str(bag), "--csv")
    rows = {row["topic"]: row for row in csv.DictReader(io.StringIO(out))}
    assert code == 0 and rows["/lidar"]["messages"] == "0" and all(rows["/lidar"][k] == "" for k in FIGURES)
    code, out, _ = cli(capsys, "age", str(bag))
    (line,) = [line for line in out.splitlines() if line.startswith("/lidar")]
    assert code == 0 and "0 messages" in line and "2 topics, 1 with a stamp" in out


def test_the_silent_topic_asked_for_by_name_is_listed_not_missing(
    bag: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code, out, err = cli(capsys, "age", str(bag), "--topic", "/lidar", "--json")
    assert code == 0 and err == ""
    (row,) = json.loads(out)
    assert row["topic"] == "/lidar" and row["messages"] == 0 and row["mean_aoi_s"] is None
