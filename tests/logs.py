"""Helpers that make and read logs and recordings in the tests: simulated blocks, small logs, logs of
other writers, damaged copies, and the readers' results compared field by field."""

from __future__ import annotations

import fcntl
import json
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pytest
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer
from rerun.chunk import RrdReader
from rosbags.typesys import Stores, get_typestore

from aoi_trace.block import Block, Departures, Samples
from aoi_trace.commands.cli import main
from aoi_trace.commands.record import log_config
from aoi_trace.config import RunConfig
from aoi_trace.recorders.mcaplog import schema as sc
from aoi_trace.recorders.mcaplog.reader import open_log
from aoi_trace.recorders.mcaplog.records import MessageLayout
from aoi_trace.recorders.mcaplog.writer import McapRecorder
from aoi_trace.simulator import concat_blocks, simulate

SAMPLE_LOGS = sorted((Path(__file__).resolve().parents[1] / "sample_logs").glob("*.mcap"))


SLOT_NS = 1_000_000


CASES: dict[int, dict[str, Any]] = {
    1: {"A": 1.0, "channel": "geometric:p=0.1", "policy": "meas"},
    2: {
        "A": "[[1.0, 0.1], [0.0, 0.95]]",
        "B": "[[0], [1]]",
        "sigma": "[[1, 0.3], [0.3, 0.5]]",
        "channel": "poisson:mean=4",
        "policy": "optimal",
        "max_wait": 40,
    },
}


# --------------------------------------------------------------------------- reference data
@cache
def run_config(d: int) -> RunConfig:
    return RunConfig.build(CASES[d])


@cache
def sim_blocks(d: int, noise: bool, slots: int, block_slots: int) -> tuple[Block, ...]:
    return tuple(simulate(run_config(d), slots=slots, seed=7, block_slots=block_slots, record_noise=noise))


def assert_blocks_equal(got: Block, want: Block) -> None:
    """Bit-identical columns (so -0.0 and 0.0 differ) and identical events."""
    for name in ("slot", "x", "u", "x_hat", "aoi"):
        a, b = getattr(got, name), getattr(want, name)
        assert a.dtype == b.dtype and a.shape == b.shape, name
        assert np.ascontiguousarray(a).tobytes() == np.ascontiguousarray(b).tobytes(), name
    assert (got.w is None) == (want.w is None)
    if want.w is not None:
        assert got.w is not None and got.w.shape == want.w.shape and got.w.tobytes() == want.w.tobytes()
    for table in ("samples", "departures"):
        a, b = getattr(got, table), getattr(want, table)
        for name in a.__dataclass_fields__:
            x, y = getattr(a, name), getattr(b, name)
            assert x.dtype == np.int64 and np.array_equal(x, y), (table, name)


def read_all(path: Path, **kw: Any) -> Block:
    with open_log(path, **kw) as log:
        return concat_blocks(list(log.blocks()))


def prefix(block: Block, n: int) -> Block:
    """The first n slots of a block, with the events inside them."""
    end = int(block.slot[0]) + n
    s = int(np.searchsorted(block.samples.slot, end))
    d = int(np.searchsorted(block.departures.slot, end))
    return Block(
        slot=block.slot[:n],
        x=block.x[:n],
        u=block.u[:n],
        x_hat=block.x_hat[:n],
        aoi=block.aoi[:n],
        w=None if block.w is None else block.w[:n],
        samples=type(block.samples)(**{k: getattr(block.samples, k)[:s] for k in block.samples.__dataclass_fields__}),
        departures=type(block.departures)(
            **{k: getattr(block.departures, k)[:d] for k in block.departures.__dataclass_fields__}
        ),
    )


def small_chunk_log(path: Path, *, d: int = 1, noise: bool = True, slots: int = 5_000, **kw: Any) -> Path:
    """A recorder log with 8 KiB chunks: many chunks from few slots."""
    cfg = run_config(d)
    config = log_config(cfg, seed=7, slots=slots, slot_ns=SLOT_NS)
    with McapRecorder(
        path, config=config, d=cfg.system.d, q=cfg.system.q, with_noise=noise, chunk_size_bytes=8192, **kw
    ) as rec:
        for b in sim_blocks(d, noise, slots, 1_000):
            rec.write(b)
    return path


# --------------------------------------------------------------------------- other writers
def contract_messages(block: Block) -> Iterator[tuple[str, int, int, dict[str, Any]]]:
    """(topic, log_time, publish_time, fields) of every contract message of a block, slot by slot."""
    s, p = block.samples, block.departures
    si = di = 0
    for i, slot in enumerate(block.slot.tolist()):
        t = slot * SLOT_NS
        yield sc.TOPIC_STATE, t, t, {"slot": slot, "x": block.x[i].tolist(), "u": block.u[i].tolist()}
        yield sc.TOPIC_ESTIMATE, t, t, {"slot": slot, "x_hat": block.x_hat[i].tolist(), "aoi": int(block.aoi[i])}
        while si < len(s) and s.slot[si] == slot:
            fields = {k: int(getattr(s, k)[si]) for k in ("packet", "slot", "wait", "prev_transmission")}
            yield sc.TOPIC_SAMPLE, t, t, fields
            si += 1
        while di < len(p) and p.slot[di] == slot:
            fields = {k: int(getattr(p, k)[di]) for k in ("packet", "generated_slot", "slot", "transmission")}
            yield sc.TOPIC_DEPARTURE, t, int(p.generated_slot[di]) * SLOT_NS, fields
            di += 1
        if block.w is not None:
            yield sc.TOPIC_NOISE, t, t, {"slot": slot, "w": block.w[i].tolist()}


def variant_schema() -> bytes:
    """One FileDescriptorSet for all five messages with other field numbers and types.

    Integers as int64 / uint32 (varints), vectors unpacked, an extra string field, package
    ``other``: compatible with the contract by field names only.
    """
    fdt = descriptor_pb2.FieldDescriptorProto
    fdp = descriptor_pb2.FileDescriptorProto(name="other/loop.proto", package="other", syntax="proto3")
    small = {"aoi", "wait", "transmission", "prev_transmission"}
    for spec in sc.TOPIC_SCHEMAS.values():
        msg = fdp.message_type.add(name=spec.message_name)
        msg.field.add(name="note", number=1, type=fdt.TYPE_STRING, label=fdt.LABEL_OPTIONAL)
        for i, f in enumerate(reversed(spec.fields)):
            field = msg.field.add(name=f.name, number=10 + i)
            if f.repeated:
                field.type, field.label = fdt.TYPE_DOUBLE, fdt.LABEL_REPEATED
                field.options.packed = False
            else:
                field.type = fdt.TYPE_UINT32 if f.name in small else fdt.TYPE_INT64
                field.label = fdt.LABEL_OPTIONAL
    return descriptor_pb2.FileDescriptorSet(file=[fdp]).SerializeToString()


@cache
def message_classes(data: bytes) -> dict[str, Any]:
    pool = descriptor_pool.DescriptorPool()
    fds = descriptor_pb2.FileDescriptorSet.FromString(data)
    for fdp in fds.file:
        pool.Add(fdp)
    out = {}
    for fdp in fds.file:
        for m in fdp.message_type:
            out[f"{fdp.package}.{m.name}"] = message_factory.GetMessageClass(
                pool.FindMessageTypeByName(f"{fdp.package}.{m.name}")
            )
    return out


def write_other(
    path: Path,
    block: Block,
    *,
    encoding: str = "protobuf",
    schema: str = "ours",
    compression: CompressionType = CompressionType.LZ4,
    chunk_size: int = 4096,
    shuffle: int = 0,
    chunked: bool = True,
    config: dict[str, str] | None = None,
    drop_topics: tuple[str, ...] = (),
    edit: Callable[[list[tuple[str, int, int, dict[str, Any]]]], None] | None = None,
    library: str = "other-logger/1.0",
) -> Path:
    """The block's messages written by the mcap package's Writer, one add_message per message.

    ``shuffle`` > 0 permutes messages inside windows of that many (so out of order within a
    channel and across chunks); channels are registered in reverse contract order, with a
    non-contract topic in between.
    """
    messages = [m for m in contract_messages(block) if m[0] not in drop_topics]
    if edit is not None:
        edit(messages)
    if shuffle:
        rng = np.random.default_rng(shuffle)
        for start in range(0, len(messages), shuffle):
            window = messages[start : start + shuffle]
            messages[start : start + shuffle] = [window[i] for i in rng.permutation(len(window))]
    with open(path, "wb") as fh:
        w = Writer(fh, chunk_size=chunk_size, compression=compression, use_chunking=chunked)
        w.start(profile="", library=library)
        channels: dict[str, int] = {}
        encoders: dict[str, Callable[[dict[str, Any]], bytes]] = {}
        topics = [
            t for t in reversed(sc.TOPICS) if t not in drop_topics and (block.w is not None or t != sc.TOPIC_NOISE)
        ]
        diag = w.register_channel("/diagnostics", "json", 0)
        for topic in topics:
            spec = sc.TOPIC_SCHEMAS[topic]
            if encoding == "json":
                props = {f.name: {"type": "array" if f.repeated else "integer"} for f in spec.fields}
                sid = w.register_schema(
                    spec.schema_name, "jsonschema", json.dumps({"type": "object", "properties": props}).encode()
                )
                encoders[topic] = lambda v: json.dumps(v).encode()
            else:
                if schema == "ours":
                    name, data = spec.schema_name, sc.schema_data(topic)
                else:
                    name, data = f"other.{spec.message_name}", variant_schema()
                sid = w.register_schema(name, "protobuf", data)
                cls = message_classes(data)[name]
                encoders[topic] = lambda v, cls=cls: cls(**v).SerializeToString()
            channels[topic] = w.register_channel(topic, encoding, sid)
        for i, (topic, log_time, publish_time, values) in enumerate(messages):
            w.add_message(channels[topic], log_time, encoders[topic](values), publish_time, sequence=i)
            if i % 1000 == 0:
                w.add_message(diag, log_time, b'{"text": "hello"}', log_time)
        if config is not None:
            w.add_metadata(sc.CONFIG_METADATA_NAME, config)
        w.finish()
    return path


def json_config(d: int, slots: int) -> dict[str, str]:
    cfg = log_config(run_config(d), seed=7, slots=slots, slot_ns=SLOT_NS)
    return {k: json.dumps(v) for k, v in cfg.items()}


def chunk_offsets(path: Path) -> list[tuple[int, int]]:
    """(start, end including its message indexes) of every chunk, from the mcap package's summary."""
    with open(path, "rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None
    return [
        (ci.chunk_start_offset, ci.chunk_start_offset + ci.chunk_length + ci.message_index_length)
        for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    ]


def patched(src: Path, dst: Path, at: int, value: bytes, *, cut: int | None = None) -> Path:
    data = bytearray(src.read_bytes())
    data[at : at + len(value)] = value
    dst.write_bytes(bytes(data[:cut]))
    return dst


def read_rrd(path: Path) -> tuple[dict[str, dict[str, np.ndarray]], dict[str, list[dict[str, list]]]]:
    """The recording read back by Rerun's chunk reader: series rows per entity (sorted by slot), static rows."""
    parts: dict[str, list[tuple[np.ndarray, np.ndarray, np.ndarray]]] = {}
    static: dict[str, list[dict[str, list]]] = {}
    for chunk in RrdReader(path).stream():
        rb = chunk.to_record_batch()
        names = [n for n in rb.schema.names if not n.startswith("rerun.")]
        if chunk.is_static:
            static.setdefault(chunk.entity_path, []).extend(
                {n: rb.column(n)[i].as_py() for n in names} for i in range(rb.num_rows)
            )
        elif "Scalars:scalars" in names:
            scalars = rb.column("Scalars:scalars")
            assert all(len(v) == 1 for v in scalars.to_pylist()), "one scalar per row"
            parts.setdefault(chunk.entity_path, []).append(
                (
                    np.asarray(rb.column("slot")),
                    np.asarray(rb.column("time").cast(pa.int64())),
                    np.asarray(scalars.flatten()),
                )
            )
    series = {}
    for entity, chunks in parts.items():
        slot, t, v = (np.concatenate(c) for c in zip(*chunks, strict=True))
        order = np.argsort(slot, kind="stable")
        series[entity] = {"slot": slot[order], "time": t[order], "value": v[order]}
    return series, static


# --------------------------------------------------------------------------- 1. a closed pipe
CLI = str(Path(sys.executable).parent / "aoi-trace")


MS = 1_000_000


RERUN = Path(sys.executable).parent / "rerun"


# --------------------------------------------------------------------------- crashes
RUN_FLAGS = ["--A", "0.9", "--channel", "geometric:p=0.2", "--policy", "optimal", "--seed", "11"]


STORE = get_typestore(Stores.ROS2_JAZZY)


T0 = 1_700_000_000_000_000_000  # ns since the epoch: stamps as a real robot's clock gives them


def chunk_table(path: Path) -> list[tuple[int, int, int]]:
    """(start offset, end of the Chunk record, slots up to and including it) per chunk, by mcap."""
    s = summary_of(path)
    return [
        (ci.chunk_start_offset, ci.chunk_start_offset + ci.chunk_length, ci.message_end_time // SLOT_NS + 1)
        for ci in sorted(s.chunk_indexes, key=lambda c: c.chunk_start_offset)
    ]


def complete_chunks(path: Path) -> list[tuple[int, int]]:
    """(end of the Chunk record, slots up to and including that chunk), by the mcap package."""
    with path.open("rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None
    return [
        (ci.chunk_start_offset + ci.chunk_length, ci.message_end_time // SLOT_NS + 1)
        for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    ]


def data_end(path: Path) -> int:
    with path.open("rb") as fh:
        summary = make_reader(fh).get_summary()
    ci = max(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    return ci.chunk_start_offset + ci.chunk_length + ci.message_index_length


def one_sentence(err: str) -> None:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("aoi-trace: error: "), err
    assert "Traceback" not in err


def plain_log(path: Path) -> Path:
    """Uncompressed 32 KiB chunks (a flipped byte is then always the CRC's to find), each with departures."""
    cfg = run_config(2)  # Poisson(4) delays: a departure every few slots
    with McapRecorder(
        path,
        config=log_config(cfg, seed=7, slots=4_000, slot_ns=SLOT_NS),
        d=2,
        q=1,
        with_noise=True,
        compression="none",
        chunk_size_bytes=32 << 10,
    ) as rec:
        for b in sim_blocks(2, True, 4_000, 1_000):
            rec.write(b)
    with open_log(path) as log:
        blocks = list(log.blocks())
    # (a block without departures trips analyze: see test_analyze_a_log_with_a_chunk_without_departures)
    assert len(blocks) > 15 and all(len(b.departures) for b in blocks)
    return path


def reference(tmp_path: Path, slots: int) -> Any:
    """The same run, uninterrupted, for ``slots`` slots (a longer run starts with the same slots)."""
    path = tmp_path / f"reference-{slots}.mcap"
    if not path.exists():
        assert main(["record", *RUN_FLAGS, "--slots", str(slots), "-o", str(path), "--quiet"]) == 0
    return read_all(path)


def summary_of(path: Path) -> Any:
    with path.open("rb") as fh:
        s = make_reader(fh).get_summary()
    assert s is not None
    return s


JS_DIR = Path(__file__).resolve().parent / "js"


# --------------------------------------------------------------------------- synthetic data
@dataclass
class Run:
    """A synthetic recording: its blocks and its dimensions."""

    blocks: list[Block]
    d: int
    q: int
    with_noise: bool

    @property
    def slots(self) -> int:
        return sum(len(b) for b in self.blocks)


def make_run(sizes: Sequence[int], d: int, q: int, *, with_noise: bool, seed: int = 0, first: int = 0) -> Run:
    """Blocks of the given sizes with random columns and a sample/departure sequence.

    Events follow docs/theory.md §Slot conventions (waits 0..3, transmissions 1..4), so a
    departure and the next sample often share a slot.
    """
    rng = np.random.default_rng(seed)
    n = int(sum(sizes))
    end = first + n
    samples: list[tuple[int, int, int, int]] = []
    departures: list[tuple[int, int, int, int]] = []
    prev_departure, prev_y, k = first, 0, 1
    while True:
        g = int(rng.integers(0, 4))
        s = prev_departure + g
        if s >= end:
            break
        y = int(rng.integers(1, 5))
        samples.append((k, s, g, prev_y))
        if s + y < end:
            departures.append((k, s, s + y, y))
        prev_departure, prev_y, k = s + y, y, k + 1
    smp = np.array(samples, dtype=np.int64).reshape(-1, 4)
    dep = np.array(departures, dtype=np.int64).reshape(-1, 4)

    slot = np.arange(first, end, dtype=np.int64)
    x = rng.normal(size=(n, d))
    u = rng.normal(size=(n, q))
    x_hat = rng.normal(size=(n, d))
    aoi = rng.integers(0, 50, size=n).astype(np.int64)
    w = rng.normal(size=(n, d)) if with_noise else None

    blocks = []
    lo = 0
    for size in sizes:
        hi = lo + size
        a, b = first + lo, first + hi
        si = (smp[:, 1] >= a) & (smp[:, 1] < b)
        di = (dep[:, 2] >= a) & (dep[:, 2] < b)
        blocks.append(
            Block(
                slot=slot[lo:hi],
                x=x[lo:hi],
                u=u[lo:hi],
                x_hat=x_hat[lo:hi],
                aoi=aoi[lo:hi],
                w=None if w is None else w[lo:hi],
                samples=Samples(
                    packet=smp[si, 0],
                    slot=smp[si, 1],
                    wait=smp[si, 2],
                    prev_transmission=smp[si, 3],
                ),
                departures=Departures(
                    packet=dep[di, 0],
                    generated_slot=dep[di, 1],
                    slot=dep[di, 2],
                    transmission=dep[di, 3],
                ),
            )
        )
        lo = hi
    return Run(blocks, d, q, with_noise)


# --------------------------------------------------------------------------- Rerun
def rerun_env(home: Path) -> dict[str, str]:
    # A private config/data home: no banner state or analytics files in the user's home.
    env = dict(os.environ)
    env.update(
        HOME=str(home),
        XDG_CONFIG_HOME=str(home / "config"),
        XDG_DATA_HOME=str(home / "data"),
        XDG_CACHE_HOME=str(home / "cache"),
    )
    return env


# --------------------------------------------------------------------------- node reader
def node_reader_ready() -> str | None:
    """Install tests/js's node modules once if needed; a reason to skip, or None.

    The suite's workers may ask at once: one installs while the others wait on a lock, and an install
    counts as done only once npm has written its lock file of what it installed (its last step), so no
    worker runs the reader on a half-installed tree or starts ``npm ci`` over another's.
    """
    node, npm = shutil.which("node"), shutil.which("npm")
    if node is None or npm is None:
        return "node and npm are needed for the @mcap/core reader check, and are not on PATH"
    with open(JS_DIR / ".install.lock", "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if (JS_DIR / "node_modules" / ".package-lock.json").is_file():
            return None
        try:
            subprocess.run(
                [npm, "ci", "--prefix", str(JS_DIR), "--no-audit", "--no-fund"],
                capture_output=True,
                text=True,
                timeout=300,
                check=True,
            )
        except subprocess.TimeoutExpired:
            return "npm ci --prefix tests/js timed out"
        except subprocess.CalledProcessError as exc:
            pytest.fail(f"npm ci --prefix tests/js failed:\n{exc.stderr}")
    return None


# the three-loop cell of docs/many-loops.md: a stable conveyor, an unstable arm, a two-state camera mount
CELL = """
[[loop]]
name = "conveyor"
A = 0.95
channel = "geometric:p=0.5"
[[loop]]
name = "arm"
A = 1.15
channel = "uniform:low=1,high=3"
[[loop]]
name = "camera"
A = [[1.0, 0.1], [0.0, 0.8]]
sigma = [[0.5, 0.0], [0.0, 0.2]]
channel = "poisson:mean=2"
"""


# --------------------------------------------------------------------------- Dask clusters of processes
def geometric_cell(loops: Sequence[tuple[str, float, float]], weights: dict[str, float] | None = None) -> str:
    """The TOML of scalar loops, each (name, A, p) on geometric:p delays with σ² = 1, the named loops weighted."""
    weights = weights or {}
    return "".join(
        f'[[loop]]\nname = "{name}"\nA = {a}\nsigma = 1\nchannel = "geometric:p={p}"\n'
        + (f"weight = {weights[name]}\n" if name in weights else "")
        for name, a, p in loops
    )


def record_cell(folder: Path, cell: str, schedule: str, *, slots: int, seed: int, name: str) -> Path:
    """``aoi-trace record --loops`` of a cell's TOML under ``schedule``, in this process: ``folder/name.mcap``."""
    toml = folder / f"{name}.toml"
    toml.write_text(cell)
    path = folder / f"{name}.mcap"
    args = ["record", "--loops", str(toml), "--schedule", schedule, "--slots", str(slots), "--seed", str(seed)]
    assert main([*args, "--quiet", "-o", str(path)]) == 0
    return path


def scheduler_address(sched_file: Path, scheduler: subprocess.Popen[bytes], timeout_s: float = 60) -> str:
    """The address a ``dask scheduler --scheduler-file`` process writes, once the file is whole (it exists
    before its JSON is written)."""
    deadline = time.monotonic() + timeout_s
    while True:
        assert scheduler.poll() is None, "the scheduler exited"
        try:
            return str(json.loads(sched_file.read_text())["address"])
        except (FileNotFoundError, json.JSONDecodeError, KeyError):
            assert time.monotonic() < deadline, f"no scheduler file after {timeout_s:g} s"
            time.sleep(0.05)


def stop_cluster(scheduler: subprocess.Popen[bytes], workers: Sequence[subprocess.Popen[bytes]]) -> None:
    """Stop the workers, then the scheduler (a worker told to stop while its scheduler goes away retries
    the connection for many seconds before it exits); a process that outlives SIGTERM by 20 s is killed."""
    for group in (workers, [scheduler]):
        for p in group:
            p.terminate()
        for p in group:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def record_values(rng: np.random.Generator, layout: MessageLayout, n: int) -> dict[str, np.ndarray]:
    """Values for every field of a layout but the record's constant bytes, of the types the encoder passes."""
    out: dict[str, np.ndarray] = {
        "sequence": rng.integers(0, 1 << 32, n, dtype=np.uint64).astype(np.uint32),
        "log_time": rng.integers(0, 1 << 63, n, dtype=np.uint64) * np.uint64(2),  # past 2**63 too
        "publish_time": rng.integers(0, 1 << 62, n, dtype=np.uint64),
    }
    for name, _, dtype in layout.fields:
        if dtype.shape:  # repeated doubles, NaNs and signed zeros among them
            out[name] = rng.standard_normal((n, *dtype.shape)) * 10.0 ** rng.integers(-300, 300, (n, *dtype.shape))
            specials = np.array([np.nan, -0.0, -np.inf])[: out[name].size]
            out[name].reshape(-1)[: specials.size] = specials
        else:
            out[name] = rng.integers(0, 1 << 62, n, dtype=np.int64)
    return out
