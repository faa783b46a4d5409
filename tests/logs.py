"""Helpers that make and read logs and recordings in the tests: simulated blocks, small logs, logs of
other writers, damaged copies, and the readers' results compared field by field."""

from __future__ import annotations

import json
from collections.abc import Callable, Iterator
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer
from rerun.chunk import RrdReader

from aoi_trace.block import Block
from aoi_trace.commands.record import log_config
from aoi_trace.config import RunConfig
from aoi_trace.recorders.mcaplog import schema as sc
from aoi_trace.recorders.mcaplog.reader import open_log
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
