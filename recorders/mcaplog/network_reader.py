"""MCAP → read: a network log in, each loop's blocks and the channel's decisions out (:func:`open_network_log`).

A network log (docs/log-format.md §Network logs) holds loop i's contract topics under ``/loop/i``
and the decisions on ``/channel/schedule``. The reader yields the simulator's own type,
:class:`aoi_trace.network.simulator.NetworkBlock`: one ordinary :class:`aoi_trace.block.Block`
per loop, assembled by the single-loop reader's :class:`.assemble.Assembler` (which checks one
message per slot per per-slot topic, contiguous slots, events inside the slots), and the
decisions among those slots.

Fast path, for logs the recorder wrote (:class:`.network_writer.NetworkRecorder`: the Header's
``library`` is aoi-trace's, every chunk indexed exactly): each chunk is decoded with no Python
step per message and the channels of one topic and dimensions together (as :func:`.fast.fast_columns`
decodes one channel), read ahead by a child process
(:mod:`.chunk_process`); memory is O(chunk). General path, for any other writer of the same
topics (any chunking or order, protobuf by schema, or JSON): the whole log is decoded at open
(:mod:`.decoding`) and sorted by slot, as the single-loop reader's general path does.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
from mcap.records import Channel
from numpy.typing import NDArray

from aoi_trace.block import Block
from aoi_trace.errors import ConfigError, LogError
from aoi_trace.network.simulator import Decisions, NetworkBlock

from . import schema as sc
from .assemble import Assembler
from .chunk_process import loaded_chunks
from .chunks import load_chunk, loose_batches, walk_messages
from .decoding import Columns, Decoder, concat_columns, decoder
from .fast import indexed_offsets, message_offsets
from .logconfig import checked_config, config_dimensions, decode_values
from .reader import RECORDER_LIBRARY_PREFIX, LogFileReader
from .records import Malformed, MessageLayout, field_view, message_layout, record_view
from .walk import LogFile, Scan, scan_file

#: Slots per network block when the caller sets none.
DEFAULT_BLOCK_SLOTS = 1 << 16
#: Loop-slots of decoded chunks handed to the loops' assemblers at a time (at least one chunk's).
BATCH_LOOP_SLOTS = 1 << 18
_PER_SLOT = (sc.TOPIC_STATE, sc.TOPIC_ESTIMATE, sc.TOPIC_NOISE)
_SCHEDULE_FIELDS = ("slot", "loop", "transmission")


def network_loops(channels: dict[int, Channel]) -> int:
    """How many loops a log's channels name (``/loop/N/...`` topics); 0 for a single-loop log."""
    numbers = [s[0] for s in (sc.split_loop_topic(c.topic) for c in channels.values()) if s is not None]
    return max(numbers, default=0)


def is_network_log(scan: Scan) -> bool:
    """Whether a scanned log is a network log: it has per-loop topics or ``/channel/schedule``."""
    return network_loops(scan.channels) > 0 or any(c.topic == sc.TOPIC_SCHEDULE for c in scan.channels.values())


def is_network_file(path: str | os.PathLike[str]) -> bool:
    """Whether the file at ``path`` is a network log (False for anything unreadable: its reader says why)."""
    try:
        f = LogFile(Path(path))
    except LogError:
        return False
    try:
        return is_network_log(scan_file(f, strict=False))
    except LogError:
        return False
    finally:
        f.close()


def _empty_decisions() -> Columns:
    return {name: np.zeros(0, dtype=np.int64) for name in _SCHEDULE_FIELDS}


class _DecisionQueue:
    """The decisions decoded so far, cut into the blocks' slot ranges."""

    def __init__(self) -> None:
        self.parts: list[Columns] = []
        self.end = 0  # first slot not yet in a block

    def add(self, cols: Columns | None) -> None:
        if cols is None or cols["slot"].size == 0:
            return
        slot = cols["slot"]
        if slot.size > 1 and not bool(np.all(slot[1:] >= slot[:-1])):
            order = np.argsort(slot, kind="stable")
            cols = {k: v[order] for k, v in cols.items()}
        self.parts.append(cols)

    def take(self, end: int) -> Decisions:
        """The decisions before slot ``end``."""
        taken: list[Columns] = []
        while self.parts:
            s = self.parts[0]["slot"]
            k = int(np.searchsorted(s, end, side="left"))
            if k == s.size:
                taken.append(self.parts.pop(0))
                continue
            if k:
                taken.append({f: v[:k] for f, v in self.parts[0].items()})
                self.parts[0] = {f: v[k:] for f, v in self.parts[0].items()}
            break
        cols = concat_columns(taken) if taken else _empty_decisions()
        self.end = end
        return Decisions(slot=cols["slot"].copy(), loop=cols["loop"].copy(), transmission=cols["transmission"].copy())


class NetworkLogReader(LogFileReader):
    """An open network log; use :func:`open_network_log`.

    Attributes
    ----------
    path : pathlib.Path
    config : dict or None
        The ``aoi_trace.config`` Metadata, JSON-decoded; each entry of ``loops`` checked as a
        single-loop configuration of that loop's dimensions.
    loops : int
        The number of loops N (topics ``/loop/1`` .. ``/loop/N``).
    dims : tuple of (d, q)
        Each loop's state and control dimensions.
    has_noise : tuple of bool
        Whether each loop has ``/plant/noise`` (then its blocks carry ``w``).
    slots : int
    warnings : list of str
    fast_path : bool
    """

    path: Path
    config: dict[str, Any] | None
    loops: int
    dims: tuple[tuple[int, int], ...]
    has_noise: tuple[bool, ...]
    slots: int
    warnings: list[str]
    fast_path: bool

    # ----------------------------------------------------------------- opening
    def _open(self, fast: bool) -> None:
        scan = self._scan = scan_file(self._file)
        self.warnings = list(scan.notes)
        config = None if scan.config_raw is None else decode_values(scan.config_raw, self.warnings)
        self._chunks = list(scan.chunks)
        if scan.truncated and not scan.chunks:
            raise LogError(f"{self.path} is truncated ({scan.stop_reason}) before its first complete chunk")
        self.loops = network_loops(scan.channels)
        if self.loops == 0:
            raise LogError(f"{self.path} is not a network log: it has no /loop/1/plant/state channel")
        self._topics: dict[int, tuple[int, str]] = {}  # channel id -> (loop, contract topic); loop 0: the schedule
        for cid, c in scan.channels.items():
            split = sc.split_loop_topic(c.topic)
            if split is not None:
                self._topics[cid] = split
            elif c.topic == sc.TOPIC_SCHEDULE:
                self._topics[cid] = (0, sc.TOPIC_SCHEDULE)
        have = {(i, t) for i, t in self._topics.values()}
        for i in range(1, self.loops + 1):
            for t in (sc.TOPIC_STATE, sc.TOPIC_ESTIMATE):
                if (i, t) not in have:
                    raise LogError(f"{self.path} has no {sc.loop_topic(i, t)} channel, which a network log of "
                                   f"{self.loops} loops requires")  # fmt: skip
            for t in sc.EVENT_TOPICS:
                if (i, t) not in have:
                    self.warnings.append(f"the log has no {sc.loop_topic(i, t)} channel; its table is empty")
        if (0, sc.TOPIC_SCHEDULE) not in have:
            self.warnings.append(f"the log has no {sc.TOPIC_SCHEDULE} channel; its decisions are empty")
        self.has_noise = tuple((i, sc.TOPIC_NOISE) in have for i in range(1, self.loops + 1))
        self._decoders: dict[int, Decoder] = {}
        self._update_decoders()
        entries = config.get("loops") if isinstance(config, dict) else None
        loop_configs = entries if isinstance(entries, list) and len(entries) == self.loops else None
        dims = [config_dimensions(e if isinstance(e, dict) else None) for e in loop_configs or []]
        self._merged: dict[str, Columns] | None = None
        self.fast_path = False
        if len(dims) == self.loops and all(d is not None and q is not None for d, q in dims):
            self.dims = tuple((int(d or 0), int(q or 0)) for d, q in dims)
            self.fast_path = fast and self._open_fast(scan)
        if not self.fast_path:
            self._open_general(scan)
        if loop_configs is not None and config is not None:
            config["loops"] = [
                checked_config(e, d, q, self.warnings) if isinstance(e, dict) else e
                for e, (d, q) in zip(loop_configs, self.dims, strict=True)
            ]
        self.config = config

    def _update_decoders(self) -> None:
        for cid, c in self._scan.channels.items():
            if cid not in self._decoders and cid in self._topics:
                self._decoders[cid] = decoder(c, self._scan.schemas)

    def _open_fast(self, scan: Scan) -> bool:
        """Prepare the fast path; False when the log is not laid out as the recorder writes it."""
        if not scan.library.startswith(RECORDER_LIBRARY_PREFIX) or scan.loose_messages:
            return False
        for cid, c in scan.channels.items():
            s = scan.schemas.get(c.schema_id)
            if cid not in self._topics:
                return False
            _, base = self._topics[cid]
            if c.message_encoding != sc.MESSAGE_ENCODING or s is None or s.data != sc.schema_data(base):
                return False
        self._layouts: dict[int, MessageLayout] = {}
        for cid, (i, _) in self._topics.items():
            d, q = self.dims[i - 1] if i else (1, 0)
            self._layouts[cid] = message_layout(scan.channels[cid].topic, cid, d, q)
        # Channels of one contract topic and dimensions, decoded together (_fast_columns).
        groups: dict[tuple[str, int, int], list[int]] = {}
        for cid, (i, base) in sorted(self._topics.items()):
            groups.setdefault((base, *(self.dims[i - 1] if i else (1, 0))), []).append(cid)
        self._groups = [(self._layouts[cids[0]], cids) for cids in groups.values()]
        if scan.truncated and self._chunks and not self._indexes_fit(self._chunks[-1]):
            self._chunks = self._chunks[:-1]  # a torn last chunk
        if not all(self._indexes_fit(c) for c in self._chunks) or any(
            a.end_time >= b.start_time for a, b in zip(self._chunks, self._chunks[1:], strict=False)
        ):
            return False
        state = next(cid for cid, it in self._topics.items() if it == (1, sc.TOPIC_STATE))
        self.slots = sum(c.message_indexes.get(state, (0, 0))[1] for c in self._chunks)
        if scan.truncated:
            self.warnings.insert(
                0, f"the log is truncated ({scan.stop_reason}): recovered {self.slots:,} slots from "
                f"{len(self._chunks):,} complete chunks",
            )  # fmt: skip
        return True

    def _decode(self, buf: bytes, where: str) -> dict[str, Columns]:
        """A chunk's messages decoded by their schemas, per topic (the general path)."""
        msgs = walk_messages(buf, where)
        try:
            for opcode, body, length in msgs.others:
                self._scan.register(opcode, buf[body : body + length])
        except Malformed as exc:
            raise LogError(f"{where} holds a malformed record ({exc})") from None
        for cid, c in self._scan.channels.items():
            if cid not in self._topics:
                split = sc.split_loop_topic(c.topic)
                if split is not None and split[0] <= self.loops:
                    self._topics[cid] = split
                elif c.topic == sc.TOPIC_SCHEDULE:
                    self._topics[cid] = (0, sc.TOPIC_SCHEDULE)
        self._update_decoders()
        out: dict[str, list[Columns]] = {}
        for cid in msgs.channels():
            dec = self._decoders.get(cid)
            if dec is None:
                if cid not in self._scan.channels:
                    raise LogError(f"{self.path} has messages on channel {cid}, which no Channel record defines")
                continue
            out.setdefault(dec.topic, []).append(dec.decode_messages(buf, msgs, msgs.channel == cid))
        return {t: concat_columns(p) for t, p in out.items()}

    def _open_general(self, scan: Scan) -> None:
        parts: dict[str, list[Columns]] = {}
        chunks = list(scan.chunks)
        for k, chunk in enumerate(chunks):
            where = f"{self.path}: {chunk.describe()}"
            try:
                buf = load_chunk(self._file, chunk, self.validate_crc)
            except LogError as exc:
                if scan.truncated and k == len(chunks) - 1:
                    self.warnings.append(f"the last complete chunk is dropped: {exc}")
                    break
                raise
            for t, cols in self._decode(buf, where).items():
                parts.setdefault(t, []).append(cols)
        for buf in loose_batches(self._file, scan):
            for t, cols in self._decode(buf, "the messages outside chunks").items():
                parts.setdefault(t, []).append(cols)
        merged: dict[str, Columns] = {}
        for topic, p in parts.items():
            cols = concat_columns(p)
            slot = cols["slot"]
            if slot.size > 1 and not bool(np.all(slot[1:] >= slot[:-1])):
                order = np.lexsort((cols["packet"], slot)) if "packet" in cols else np.argsort(slot, kind="stable")
                cols = {k: v[order] for k, v in cols.items()}
            merged[topic] = cols
        dims = []
        for i in range(1, self.loops + 1):
            state = merged.get(sc.loop_topic(i, sc.TOPIC_STATE))
            if state is None or state["slot"].size == 0:
                raise LogError(f"{self.path} has no {sc.loop_topic(i, sc.TOPIC_STATE)} message")
            dims.append((int(state["x"].shape[1]), int(state["u"].shape[1])))
        self.dims = tuple(dims)
        self.slots = int(merged[sc.loop_topic(1, sc.TOPIC_STATE)]["slot"].size)
        self._merged = merged

    # ----------------------------------------------------------------- reading
    def _parts(self) -> Iterator[dict[str, Columns]]:
        """The decoded log, per topic: chunk by chunk on the fast path, all at once on the general one."""
        if self._merged is not None:
            yield {t: {k: v.copy() for k, v in cols.items()} for t, cols in self._merged.items()}
            return
        loaded = loaded_chunks(self._file, self._chunks, self.validate_crc)
        try:
            for chunk, buf in loaded:
                cols = None
                if self._indexes_fit(chunk):
                    pairs = indexed_offsets(self._file, chunk.message_indexes)
                    cols = self._fast_columns(buf, pairs)
                if cols is None:
                    records = bytes(buf)
                    walked = message_offsets(walk_messages(records, f"{self.path}: {chunk.describe()}"))
                    cols = None if walked is None else self._fast_columns(records, walked)
                    if cols is None:
                        cols = self._decode(records, f"{self.path}: {chunk.describe()}")
                yield cols
        finally:
            loaded.close()

    def _fast_columns(
        self, buf: bytes | memoryview, offsets: dict[int, NDArray[np.int64]]
    ) -> dict[str, Columns] | None:
        """:func:`.fast.fast_columns` of a chunk, the channels of one topic and dimensions (every loop's) at once.

        The same columns and the same checks: every channel known, the indexed messages filling the
        chunk exactly, each offset holding a Message record of its channel and length.
        """
        layouts = self._layouts
        if any(cid not in layouts for cid in offsets):
            return None
        if sum(int(off.size) * layouts[cid].size for cid, off in offsets.items()) != len(buf):
            return None  # some messages are not indexed (or other records are there): walk instead
        arr = np.frombuffer(buf, dtype=np.uint8)
        out: dict[str, Columns] = {}
        for lay, cids in self._groups:
            present = [cid for cid in cids if cid in offsets and offsets[cid].size]
            if not present:
                continue
            parts = [offsets[cid] for cid in present]
            counts = np.array([p.size for p in parts], dtype=np.int64)
            off = np.concatenate(parts) if len(parts) > 1 else parts[0]
            if int(off.min()) < 0 or int(off.max()) > arr.size - lay.size:
                return None
            recs = record_view(arr, lay.size)[off]
            channel = np.repeat(np.array(present, dtype=np.uint32) << 16, counts)
            if not (
                bool(np.all(field_view(recs, 0, np.dtype("<u8")) == lay.head8))
                and bool(np.array_equal(field_view(recs, 7, np.dtype("<u4")), channel))
            ):
                return None
            cols = lay.columns(recs)
            if len(present) == 1:
                out[layouts[present[0]].topic] = cols
                continue
            ends = np.cumsum(counts).tolist()
            for cid, begin, end in zip(present, [0, *ends[:-1]], ends, strict=True):
                out[layouts[cid].topic] = {name: col[begin:end] for name, col in cols.items()}
        return out

    def _fail(self, loop: int, exc: LogError) -> LogError:
        """The assembler's sentence about a contract topic, said of loop ``loop``'s topic."""
        words = []
        for word in str(exc).split(" "):
            bare = word.rstrip(",.;:)")
            words.append(sc.loop_topic(loop, bare) + word[len(bare) :] if bare in sc.TOPICS else word)
        return LogError(" ".join(words))

    def blocks(self, max_slots_per_block: int | None = None) -> Iterator[NetworkBlock]:
        """The log's slots as network blocks (every loop's block and the decisions among its slots).

        Parameters
        ----------
        max_slots_per_block : int, optional
            Slots per block (the last may be shorter); :data:`DEFAULT_BLOCK_SLOTS` by default.

        Raises
        ------
        LogError
            A chunk is damaged or a loop's messages break the topic contract.
        """
        size = DEFAULT_BLOCK_SLOTS if max_slots_per_block is None else max_slots_per_block
        if isinstance(size, bool) or not isinstance(size, int | np.integer) or size < 1:
            raise ConfigError(f"max_slots_per_block must be a positive integer, got {max_slots_per_block!r}")
        if self._file.closed:
            raise LogError(f"{self.path} is closed")
        return self._blocks(int(size))

    def _blocks(self, size: int) -> Iterator[NetworkBlock]:
        asms = [
            Assembler(self.path, d, q, noise, size, copy=self._merged is not None)
            for (d, q), noise in zip(self.dims, self.has_noise, strict=True)
        ]
        ready: list[list[Block]] = [[] for _ in asms]
        decisions = _DecisionQueue()

        def emit() -> Iterator[NetworkBlock]:
            while all(ready):
                loops = tuple(r.pop(0) for r in ready)
                head = loops[0]
                for number, b in enumerate(loops[1:], start=2):
                    if b.first_slot != head.first_slot or len(b) != len(head):
                        raise LogError(
                            f"{self.path} does not follow the topic contract: loop {number}'s slots "
                            f"{b.first_slot}..{b.end_slot - 1} differ from loop 1's "
                            f"{head.first_slot}..{head.end_slot - 1}"
                        )
                yield NetworkBlock(slot=head.slot, loops=loops, decisions=decisions.take(head.end_slot))

        topics = [[(base, sc.loop_topic(i, base)) for base in sc.TOPICS] for i in range(1, self.loops + 1)]
        state = sc.loop_topic(1, sc.TOPIC_STATE)

        def add(parts: list[dict[str, Columns]]) -> None:
            for i, asm in enumerate(asms, start=1):
                mine = {}
                for base, topic in topics[i - 1]:
                    mine_parts = [p[topic] for p in parts if topic in p]
                    if mine_parts:
                        mine[base] = concat_columns(mine_parts)
                try:
                    ready[i - 1].extend(asm.add(mine))
                except LogError as exc:
                    raise self._fail(i, exc) from None

        # Chunks are handed to the loops' assemblers a batch of BATCH_LOOP_SLOTS at a time, not one
        # by one: an assembler's step costs about as much for a chunk's few slots as for a batch's.
        batch: list[dict[str, Columns]] = []
        batch_slots = 0
        for part in self._parts():
            decisions.add(part.get(sc.TOPIC_SCHEDULE))
            batch.append(part)
            batch_slots += int(part[state]["slot"].size) if state in part else 0
            if batch_slots * self.loops >= BATCH_LOOP_SLOTS:
                add(batch)
                batch, batch_slots = [], 0
                yield from emit()
        if batch:
            add(batch)
            yield from emit()
        for i, asm in enumerate(asms, start=1):
            try:
                ready[i - 1].extend(asm.finish())
            except LogError as exc:
                raise self._fail(i, exc) from None
        yield from emit()
        if any(ready):
            raise LogError(f"{self.path} does not follow the topic contract: the loops cover different slots")
        late = decisions.take(np.iinfo(np.int64).max)
        if late.slot.size:
            raise LogError(
                f"{self.path} does not follow the topic contract: {sc.TOPIC_SCHEDULE} has a message for slot "
                f"{int(late.slot[0])}, past the last slot of the loops"
            )

    def loop_blocks(self, loop: int, max_slots_per_block: int | None = None) -> Iterator[Block]:
        """Loop ``loop``'s (from 1) blocks alone."""
        if not 1 <= loop <= self.loops:
            raise ConfigError(f"the log has loops 1..{self.loops}, not {loop}")
        return (nb.loops[loop - 1] for nb in self.blocks(max_slots_per_block))

    def served(self) -> tuple[bool, ...]:
        """Per loop: whether the log delivers any of its packets, by the chunks' message indexes (a message
        on its /channel/departure channel); every loop where no chunk has message indexes (not known)."""
        departures = {cid: i for cid, (i, t) in self._topics.items() if t == sc.TOPIC_DEPARTURE}
        if not any(chunk.message_indexes for chunk in self._chunks):
            return (True,) * self.loops
        seen = {departures[cid] for chunk in self._chunks for cid, (_, count) in chunk.message_indexes.items()
                if cid in departures and count > 0}  # fmt: skip
        return tuple(i in seen for i in range(1, self.loops + 1))

    def decisions(self) -> Decisions:
        """Every decision of the log (slot, loop, transmission), in slot order."""
        parts = [nb.decisions for nb in self.blocks()]
        if not parts:
            return Decisions(slot=np.zeros(0, np.int64), loop=np.zeros(0, np.int64), transmission=np.zeros(0, np.int64))
        return Decisions(
            slot=np.concatenate([d.slot for d in parts]),
            loop=np.concatenate([d.loop for d in parts]),
            transmission=np.concatenate([d.transmission for d in parts]),
        )



def open_network_log(path: str | os.PathLike[str], *, validate_crc: bool = True, fast: bool = True) -> NetworkLogReader:
    """Open a network log (docs/log-format.md §Network logs); its ``blocks()`` yields network blocks.

    Raises
    ------
    LogError
        The file is not a readable network log following the per-loop topic contract.
    """
    return NetworkLogReader(path, validate_crc=validate_crc, fast=fast)


__all__ = [
    "DEFAULT_BLOCK_SLOTS",
    "NetworkLogReader",
    "is_network_file",
    "is_network_log",
    "network_loops",
    "open_network_log",
]
