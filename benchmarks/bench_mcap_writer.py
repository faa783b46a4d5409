"""Throughput of the MCAP recorder against the mcap package's per-message Writer.

usage: python benchmarks/bench_mcap_writer.py [--slots N] [--skip-baseline] [--levels]

Synthetic blocks (d = q = 1, with noise, a sample and a departure every 10 slots) are written
with McapRecorder (zstd), once as one block and once in 65,536-slot blocks; then the same
messages go through ``mcap.writer.Writer.add_message`` after protobuf encoding. ``--levels``
also times zstd levels on the recorder's own chunk bodies.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import zstandard
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from mcap.records import Chunk
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from aoi_trace.block import Block, Departures, Samples
from aoi_trace.recorders.mcaplog import schema as sc
from aoi_trace.recorders.mcaplog.writer import McapRecorder

SLOT_NS = 1_000_000


def synthetic_block(first: int, n: int, seed: int = 0) -> Block:
    rng = np.random.default_rng(seed)
    slot = np.arange(first, first + n, dtype=np.int64)
    ss = slot[::10]
    ds = ss[ss + 3 < first + n] + 3
    m1, m2 = ss.size, ds.size
    return Block(
        slot=slot,
        x=rng.normal(size=(n, 1)),
        u=rng.normal(size=(n, 1)),
        x_hat=rng.normal(size=(n, 1)),
        aoi=rng.integers(0, 20, size=n),
        w=rng.normal(size=(n, 1)),
        samples=Samples(
            packet=np.arange(1, m1 + 1),
            slot=ss,
            wait=np.zeros(m1, np.int64),
            prev_transmission=np.full(m1, 3),
        ),
        departures=Departures(
            packet=np.arange(1, m2 + 1),
            generated_slot=ds - 3,
            slot=ds,
            transmission=np.full(m2, 3),
        ),
    )


def split(block: Block, size: int) -> list[Block]:
    first = block.first_slot
    return [block.window(first + lo, first + lo + size) for lo in range(0, len(block), size)]


_RUNS = iter(range(1_000_000))


def bench_recorder(blocks: list[Block], tmp: Path, compression: str = "zstd") -> tuple[float, int]:
    """Seconds and bytes of one recording. Each run writes a new file: rewriting a just-deleted
    one is much cheaper for the kernel and would flatter the number."""
    path = tmp / f"recorder-{next(_RUNS)}.mcap"
    t = time.perf_counter()
    with McapRecorder(path, config={}, d=1, q=1, with_noise=True, compression=compression) as r:
        for b in blocks:
            r.write(b)
    dt = time.perf_counter() - t
    size = path.stat().st_size
    path.unlink()
    return dt, size


def message_classes() -> dict[str, type]:
    pool = descriptor_pool.DescriptorPool()
    classes = {}
    for topic in sc.TOPICS:
        fds = descriptor_pb2.FileDescriptorSet.FromString(sc.schema_data(topic))
        for fdp in fds.file:
            pool.Add(fdp)
        desc = pool.FindMessageTypeByName(sc.TOPIC_SCHEMAS[topic].schema_name)
        classes[topic] = message_factory.GetMessageClass(desc)
    return classes


def encoded_messages(block: Block) -> list[tuple[str, int, int, int, bytes]]:
    """Every message of the block in file order, protobuf-encoded one by one."""
    cls = message_classes()
    smp = {int(s): i for i, s in enumerate(block.samples.slot)}
    dep = {int(s): i for i, s in enumerate(block.departures.slot)}
    out = []
    s, p = block.samples, block.departures
    for i, n in enumerate(block.slot.tolist()):
        t = n * SLOT_NS
        out.append(
            (
                sc.TOPIC_STATE,
                t,
                t,
                n,
                cls[sc.TOPIC_STATE](slot=n, x=block.x[i].tolist(), u=block.u[i].tolist()).SerializeToString(),
            )
        )
        out.append(
            (
                sc.TOPIC_ESTIMATE,
                t,
                t,
                n,
                cls[sc.TOPIC_ESTIMATE](
                    slot=n, x_hat=block.x_hat[i].tolist(), aoi=int(block.aoi[i])
                ).SerializeToString(),
            )
        )
        if n in smp:
            j = smp[n]
            k = int(s.packet[j])
            msg = cls[sc.TOPIC_SAMPLE](
                packet=k, slot=n, wait=int(s.wait[j]), prev_transmission=int(s.prev_transmission[j])
            )
            out.append((sc.TOPIC_SAMPLE, t, t, k, msg.SerializeToString()))
        if n in dep:
            j = dep[n]
            k = int(p.packet[j])
            gen = int(p.generated_slot[j])
            msg = cls[sc.TOPIC_DEPARTURE](packet=k, generated_slot=gen, slot=n, transmission=int(p.transmission[j]))
            out.append((sc.TOPIC_DEPARTURE, t, gen * SLOT_NS, k, msg.SerializeToString()))
        assert block.w is not None
        out.append(
            (
                sc.TOPIC_NOISE,
                t,
                t,
                n,
                cls[sc.TOPIC_NOISE](slot=n, w=block.w[i].tolist()).SerializeToString(),
            )
        )
    return out


def bench_baseline(messages: list[tuple[str, int, int, int, bytes]], path: Path) -> float:
    path.unlink(missing_ok=True)
    t = time.perf_counter()
    with open(path, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start(profile="", library="baseline")
        ids = {}
        for topic in sc.TOPICS:
            sid = w.register_schema(sc.TOPIC_SCHEMAS[topic].schema_name, "protobuf", sc.schema_data(topic))
            ids[topic] = w.register_channel(topic, "protobuf", sid)
        for topic, log_time, publish_time, seq, data in messages:
            w.add_message(ids[topic], log_time, data, publish_time, seq & 0xFFFFFFFF)
        w.finish()
    return time.perf_counter() - t


def bench_levels(path: Path) -> None:
    bodies = []
    with open(path, "rb") as f:
        for r in StreamReader(f, emit_chunks=True).records:
            if isinstance(r, Chunk):
                bodies.append(zstandard.ZstdDecompressor().decompress(r.data))
    total = sum(len(b) for b in bodies)
    print(f"zstd levels on {len(bodies)} chunk bodies ({total / 1e6:.0f} MB uncompressed):")
    for level in (-5, -1, 1, 2, 3, 4, 6):
        c = zstandard.ZstdCompressor(level=level)
        t = time.perf_counter()
        size = sum(len(c.compress(b)) for b in bodies)
        dt = time.perf_counter() - t
        rate = total / dt / 1e6
        print(f"  level {level:>2}: {dt:6.3f} s  {rate:5.0f} MB/s  ratio {total / size:.2f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--slots", type=int, default=2_000_000)
    ap.add_argument("--skip-baseline", action="store_true")
    ap.add_argument("--levels", action="store_true")
    args = ap.parse_args()
    n = args.slots
    block = synthetic_block(0, n)
    with tempfile.TemporaryDirectory() as name:
        tmp = Path(name)
        bench_recorder(split(block, 65_536)[:4], tmp)  # warm-up
        for label, blocks in (("one block", [block]), ("65,536-slot blocks", split(block, 65_536))):
            for compression in ("zstd", "lz4", "none"):
                dt, size = min(bench_recorder(blocks, tmp, compression) for _ in range(3))
                print(
                    f"McapRecorder, {label}, {compression}: {n / dt / 1e6:.2f} M slots/s "
                    f"({dt:.3f} s, {size / 1e6:.0f} MB)"
                )
        recorder_time, recorder_size = min(bench_recorder([block], tmp) for _ in range(3))
        if args.levels:
            levels_path = tmp / "levels.mcap"
            with McapRecorder(levels_path, config={}, d=1, q=1, with_noise=True) as r:
                r.write(block)
            bench_levels(levels_path)
        if not args.skip_baseline:
            t = time.perf_counter()
            messages = encoded_messages(block)
            encode = time.perf_counter() - t
            base = tmp / "baseline.mcap"
            write = bench_baseline(messages, base)
            print(
                f"mcap Writer.add_message, zstd: {len(messages):,} messages; protobuf encoding "
                f"{encode:.1f} s + add_message/finish {write:.1f} s = "
                f"{n / (encode + write) / 1e6:.3f} M slots/s "
                f"({n / write / 1e6:.3f} M slots/s without the encoding), "
                f"{base.stat().st_size / 1e6:.0f} MB vs {recorder_size / 1e6:.0f} MB"
            )
            print(
                f"speed-up of McapRecorder: {(encode + write) / recorder_time:.0f}x "
                f"({write / recorder_time:.0f}x against add_message alone)"
            )


if __name__ == "__main__":
    main()
