"""MCAP → read: one log in, blocks of slots out (:func:`open_log`, :class:`LogReader`).

:func:`open_log` walks the file's records once (:func:`.walk.scan_file`: record headers, not chunk
data) and then takes one of two paths:

Fast path, for logs written by this package's recorder (the Header's ``library`` starts with
``aoi-trace/``, every channel is a contract topic with exactly the recorder's protobuf schema).
Every message of a channel then has the same length, so a chunk is decoded with no Python loop
per message (:mod:`.fast`): its MessageIndex records give the message offsets, one fancy-indexed
gather per channel copies the records into a contiguous array, and each field is a strided copy
out of it. Chunks are read, decompressed and CRC-checked by a child process a few chunks ahead
of the decoding (:mod:`.chunk_process`), in file order: memory is O(chunk), not O(file). A
chunk whose message indexes do not describe it exactly (the last chunk of a truncated file) is
decoded message by message instead.

General path, for any other log that follows the topic contract: any chunking, compression,
channel interleaving or message order, protobuf messages decoded by the schema's
``FileDescriptorSet`` (so any integer or floating field types), or ``json`` messages with the
same field names (:mod:`.decoding`). It decodes the whole file at open, sorts each topic by slot,
checks the per-slot topics cover one contiguous slot range with one message per slot, and holds
the decoded columns (not the messages) of the whole log in memory.

Damaged input is a :class:`~aoi_trace.errors.LogError` with one sentence: not MCAP, empty, a bad
chunk CRC (naming the chunk), a malformed record, a missing required topic or field. A truncated
file (a crash leaves no summary or footer) is recovered from its records up to the last complete
chunk, with a warning saying how many slots were recovered. Record lengths are checked against
the file size before anything is allocated, so a corrupt length never becomes a MemoryError.

Topics: ``/plant/state`` and ``/estimator/estimate`` are required. ``/sampler/sample`` and
``/channel/departure`` may be empty; a log without such a channel (loggers often create channels
on their first message) reads with an empty table and a warning. ``/plant/noise`` is optional:
without it, ``Block.w`` is None.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from operator import attrgetter
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, Any, Self

import numpy as np
from mcap.opcode import Opcode
from mcap.records import Channel
from numpy.typing import NDArray

from aoi_trace.block import Block
from aoi_trace.errors import ConfigError, LogError

from . import schema as sc
from .assemble import EVENT_FIELDS, Assembler, empty_events
from .chunk_process import loaded_chunks
from .chunks import Messages, load_chunk, loose_batches, walk_messages
from .decoding import Columns, Decoder, concat_columns, decoder
from .fast import dimensions_from_payloads, fast_columns, indexed_offsets, message_offsets
from .logconfig import checked_config, config_dimensions, decode_values
from .records import (
    MAGIC,
    MESSAGE_HEADER,
    MESSAGE_MIN_BODY,
    RECORD_HEADER_SIZE,
    Malformed,
    MessageLayout,
    message_layout,
)
from .walk import ChunkInfo, LogFile, Scan, scan_file, walk_records

if TYPE_CHECKING:
    import pandas

RECORDER_LIBRARY_PREFIX = "aoi-trace/"
#: Slots per block on the general path when the caller sets no size (the simulator's default).
DEFAULT_BLOCK_SLOTS = 1 << 17

_REQUIRED_TOPICS = (sc.TOPIC_STATE, sc.TOPIC_ESTIMATE)
_INT64_MAX = (1 << 63) - 1


class LogFileReader:
    """What every reader of one log file shares (:class:`LogReader`, the network reader): the file, opened
    once and closed on a failed open; the context manager; and the fast path's test of a chunk's indexes.
    A subclass opens the log in ``_open(fast)`` and sets ``_layouts``, its channels' message layouts."""

    path: Path
    validate_crc: bool
    _layouts: dict[int, MessageLayout]

    def __init__(self, path: str | os.PathLike[str], *, validate_crc: bool = True, fast: bool = True) -> None:
        self.path = Path(path)
        self.validate_crc = validate_crc
        self._file = LogFile(self.path)
        try:
            self._open(fast)
        except BaseException:
            self._file.close()
            raise

    def _open(self, fast: bool) -> None:
        raise NotImplementedError

    def _indexes_fit(self, chunk: ChunkInfo) -> bool:
        """Whether the chunk's message indexes account for exactly its bytes (no walk needed)."""
        total = 0
        for cid, (_, count) in chunk.message_indexes.items():
            lay = self._layouts.get(cid)
            if lay is None:
                return False
            total += count * lay.size
        return total == chunk.uncompressed_size

    def close(self) -> None:
        """Close the file (blocks can no longer be read)."""
        self._file.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


class LogReader(LogFileReader):
    """An open MCAP log; use :func:`open_log`.

    Attributes
    ----------
    path : pathlib.Path
        The file.
    config : dict or None
        The ``aoi_trace.config`` Metadata record, every value JSON-decoded; None when absent.
    d, q : int
        State and control dimensions.
    has_noise : bool
        Whether the log has ``/plant/noise`` (then every block carries ``w``).
    slots : int
        Total slot count (of the recovered part, for a truncated file).
    warnings : list of str
        Things a reader of the results should know: truncation, missing event channels, ...
    fast_path : bool
        Whether the log is read by the recorder-format fast path.
    """

    path: Path
    config: dict[str, Any] | None
    d: int
    q: int
    has_noise: bool
    slots: int
    warnings: list[str]
    fast_path: bool

    # ----------------------------------------------------------------- opening
    def _open(self, fast: bool) -> None:
        scan = scan_file(self._file)
        self._scan_result = scan
        self.warnings = list(scan.notes)
        self.config = None if scan.config_raw is None else decode_values(scan.config_raw, self.warnings)
        self._chunks = scan.chunks
        self._part: dict[str, Columns] | None = None
        self._layouts: dict[int, MessageLayout] = {}
        self._decoders: dict[int, Decoder] = {}
        self._tail: tuple[int, dict[str, Columns]] | None = None  # (chunk number, decoded columns)
        if scan.truncated and not scan.chunks and not scan.loose_messages:
            raise LogError(
                f"{self.path} is truncated ({scan.stop_reason}) before its first complete chunk; "
                "no slot can be recovered"
            )
        self.fast_path = fast and self._recorder_format(scan) and self._open_fast(scan)
        if not self.fast_path:
            self._open_general(scan)
        self.config = checked_config(self.config, self.d, self.q, self.warnings)

    def _recorder_format(self, scan: Scan) -> bool:
        """Whether the log is laid out as the recorder writes it (the fast path applies)."""
        if not scan.library.startswith(RECORDER_LIBRARY_PREFIX) or scan.loose_messages:
            return False
        topics = [c.topic for c in scan.channels.values()]
        if len(set(topics)) != len(topics) or not set(_REQUIRED_TOPICS) <= set(topics):
            return False
        for c in scan.channels.values():
            s = scan.schemas.get(c.schema_id)
            if (
                c.topic not in sc.TOPIC_SCHEMAS
                or c.message_encoding != sc.MESSAGE_ENCODING
                or s is None
                or s.encoding != sc.SCHEMA_ENCODING
                or s.name != sc.TOPIC_SCHEMAS[c.topic].schema_name
                or s.data != sc.schema_data(c.topic)
            ):
                return False
        return True

    def _topic_channels(self, channels: dict[int, Channel]) -> dict[str, list[int]]:
        out: dict[str, list[int]] = {}
        for c in channels.values():
            if c.topic in sc.TOPIC_SCHEMAS:
                out.setdefault(c.topic, []).append(c.id)
        return out

    def _check_topics(self, topics: dict[str, list[int]]) -> None:
        for topic in _REQUIRED_TOPICS:
            if topic not in topics:
                raise LogError(f"{self.path} has no {topic} channel, which the topic contract requires")
        for topic in sc.EVENT_TOPICS:
            if topic not in topics:
                self.warnings.append(f"the log has no {topic} channel; its table is empty")
        self.has_noise = sc.TOPIC_NOISE in topics

    def _open_fast(self, scan: Scan) -> bool:
        """Prepare the fast path; False if the chunks are not laid out as the recorder does."""
        topics = self._topic_channels(scan.channels)
        dims = None
        for i, chunk in enumerate(scan.chunks):
            if chunk.uncompressed_size == 0:
                continue
            try:
                dims = self._dimensions_of(chunk)
            except LogError:
                if scan.truncated and i == len(scan.chunks) - 1:
                    break  # a torn last chunk: dropped below
                raise
            if dims is None:
                return False  # not the recorder's message lengths
            break
        if dims is None:
            d, q = config_dimensions(self.config)
            if d is None or q is None:
                return False
            dims = (d, q)
        self.d, self.q = dims
        self._layouts = {ids[0]: message_layout(t, ids[0], self.d, self.q) for t, ids in topics.items()}
        # The recorder's chunks hold whole slots in increasing time order and are indexed
        # exactly; only the last chunk of a truncated file may have lost its indexes. Anything
        # else (another writer claiming the library) is read by the general path.
        body = scan.chunks[:-1] if scan.truncated else scan.chunks
        if not all(self._indexes_fit(c) for c in body) or any(
            a.end_time >= b.start_time for a, b in zip(scan.chunks, scan.chunks[1:], strict=False)
        ):
            self._layouts = {}
            return False
        self._check_topics(topics)
        self._update_decoders(scan)  # for a chunk the indexes do not describe (built once, here)
        state_id = topics[sc.TOPIC_STATE][0]
        slots = 0
        for i, chunk in enumerate(scan.chunks):
            # A crash can tear the last chunk of a truncated file: decode it now, CRC included.
            torn = scan.truncated and i == len(scan.chunks) - 1
            if self._indexes_fit(chunk) and not (torn and self.validate_crc):
                slots += chunk.message_indexes.get(state_id, (0, 0))[1]
                continue
            try:
                part = self._load_part(chunk)
            except LogError as exc:
                if not torn:
                    raise
                self._chunks = scan.chunks[:-1]
                self.warnings.append(f"the last complete chunk is dropped: {exc}")
                break
            if torn:
                self._tail = (chunk.number, part)  # decoded once: blocks() takes it from here
            state = part.get(sc.TOPIC_STATE)
            slots += 0 if state is None else int(state["slot"].size)
        if scan.truncated and slots == 0:
            raise LogError(f"{self.path} is truncated ({scan.stop_reason}); no complete chunk can be recovered")
        self.slots = slots
        if scan.truncated:
            self.warnings.insert(0, self._truncation_warning(scan, slots, len(self._chunks), exact=True))
        return True

    def _truncation_warning(self, scan: Scan, slots: int, chunks: int, *, exact: bool) -> str:
        where = "in its summary, after all its data" if scan.data_end else "no summary"
        text = (
            f"the log is truncated ({scan.stop_reason}; {where}): recovered {slots:,} slots from {chunks:,} "
            f"complete chunk{'s' * (chunks != 1)}"
        )
        if not exact and not scan.data_end:
            text += " (the events near the cut are complete if each topic was written in slot order)"
        return text

    def _dimensions_of(self, chunk: ChunkInfo) -> tuple[int, int] | None:
        buf = load_chunk(self._file, chunk, self.validate_crc)
        ids = self._topic_channels(self._scan_result.channels)
        state_id, est_id = ids[sc.TOPIC_STATE][0], ids[sc.TOPIC_ESTIMATE][0]
        lengths: dict[int, int] = {}
        for opcode, body, length in walk_records(buf, f"{self.path}: {chunk.describe()}"):
            if opcode == Opcode.MESSAGE and length >= MESSAGE_MIN_BODY:
                head = np.frombuffer(buf, dtype=MESSAGE_HEADER, count=1, offset=body - RECORD_HEADER_SIZE)
                lengths.setdefault(int(head["channel_id"][0]), length - MESSAGE_MIN_BODY)
                if state_id in lengths and est_id in lengths:
                    return dimensions_from_payloads(lengths[state_id], lengths[est_id])
        return None

    def _load_part(self, chunk: ChunkInfo) -> dict[str, Columns]:
        """One chunk read and decoded into per-topic columns."""
        cached = self._tail
        if cached is not None and cached[0] == chunk.number:
            # copies: the caller may change a block in place, the next read must not see it
            return {t: {k: v.copy() for k, v in cols.items()} for t, cols in cached[1].items()}
        return self._part_of(chunk, load_chunk(self._file, chunk, self.validate_crc))

    def _part_of(self, chunk: ChunkInfo, buf: bytes | memoryview) -> dict[str, Columns]:
        """A chunk's records decoded into per-topic columns (copies: ``buf`` may be reused after)."""
        if self._indexes_fit(chunk):
            # the offsets of the (log_time, offset) pairs, as views (they are < 2**63)
            cols = fast_columns(buf, indexed_offsets(self._file, chunk.message_indexes), self._layouts)
            if cols is not None:
                return cols
        # No usable index: find the records by walking them (one short Python step per record),
        # then gather as above; if even that does not fit, decode message by message.
        records = bytes(buf)
        msgs = walk_messages(records, f"{self.path}: {chunk.describe()}")
        walked = message_offsets(msgs)
        cols = None if walked is None else fast_columns(records, walked, self._layouts)
        if cols is not None:
            return cols
        return self._decode(records, msgs)

    # ----------------------------------------------------------------- general decoding
    def _update_decoders(self, scan: Scan) -> None:
        """Build the decoder of every contract channel known so far (this checks its schema)."""
        for cid, c in scan.channels.items():
            if cid not in self._decoders and c.topic in sc.TOPIC_SCHEMAS:
                self._decoders[cid] = decoder(c, scan.schemas)

    def _register(self, buf: bytes, msgs: Messages, scan: Scan, where: str) -> None:
        """Register the Schema and Channel records inside a chunk (the general path) and their decoders."""
        try:
            for opcode, body, length in msgs.others:
                scan.register(opcode, buf[body : body + length])
        except Malformed as exc:
            raise LogError(f"{where} holds a malformed record ({exc})") from None
        self._update_decoders(scan)  # the chunk may have defined channels

    def _decode(self, buf: bytes, msgs: Messages) -> dict[str, Columns]:
        """The Message records of a chunk's records decoded by their channels' schemas, per topic."""
        out: dict[str, list[Columns]] = {}
        _, first = np.unique(msgs.channel, return_index=True)
        for cid in msgs.channel[np.sort(first)].tolist():  # in the order the channels first appear
            dec = self._decoders.get(cid)
            if dec is None:
                if cid not in self._scan_result.channels:
                    raise LogError(f"{self.path} has messages on channel {cid}, which no Channel record defines")
                continue  # a topic outside the contract
            out.setdefault(dec.topic, []).append(dec.decode_messages(buf, msgs, msgs.channel == cid))
        return {t: concat_columns(parts) for t, parts in out.items()}

    def _open_general(self, scan: Scan) -> None:
        parts: dict[str, list[Columns]] = {}

        def add(decoded: dict[str, Columns]) -> None:
            for topic, cols in decoded.items():
                parts.setdefault(topic, []).append(cols)

        chunks = list(scan.chunks)
        for i, chunk in enumerate(chunks):
            where = f"{self.path}: {chunk.describe()}"
            try:
                buf = load_chunk(self._file, chunk, self.validate_crc)
            except LogError as exc:
                if scan.truncated and i == len(chunks) - 1:
                    self._chunks = chunks[:-1]
                    self.warnings.append(f"the last complete chunk is dropped: {exc}")
                    break
                raise
            msgs = walk_messages(buf, where)
            self._register(buf, msgs, scan, where)
            add(self._decode(buf, msgs))
        self._update_decoders(scan)
        for buf in loose_batches(self._file, scan):  # messages outside chunks (an unchunked file)
            add(self._decode(buf, walk_messages(buf, "the messages outside chunks")))
        self._update_decoders(scan)  # checks the schema of every contract channel, even an empty one
        topics = self._topic_channels(scan.channels)
        self._check_topics(topics)
        merged = {t: concat_columns(p) for t, p in parts.items()}
        self._part = self._validated(merged, scan)
        state = self._part[sc.TOPIC_STATE]
        self.slots = int(state["slot"].size)
        if scan.truncated and self.slots == 0:
            raise LogError(f"{self.path} is truncated ({scan.stop_reason}); no complete chunk can be recovered")
        if scan.truncated:
            self.warnings.insert(0, self._truncation_warning(scan, self.slots, len(self._chunks), exact=False))

    def _validated(self, merged: dict[str, Columns], scan: Scan) -> dict[str, Columns]:
        """Sort every topic by slot, fix d and q, and trim a truncated log to its common prefix."""
        # In file order, the last event of a topic bounds what a cut can have lost of it.
        last_events = {t: int(merged[t]["slot"][-1]) for t in sc.EVENT_TOPICS if t in merged and merged[t]["slot"].size}
        for topic, cols in merged.items():
            slot = cols["slot"]
            if slot.size > 1 and not bool(np.all(slot[1:] >= slot[:-1])):
                order = np.lexsort((cols["packet"], slot)) if "packet" in cols else np.argsort(slot, kind="stable")
                merged[topic] = {k: v[order] for k, v in cols.items()}
        state = merged.get(sc.TOPIC_STATE)
        if state is None or state["slot"].size == 0:
            cd, cq = config_dimensions(self.config)
            if cd is None or cq is None:
                raise LogError(f"{self.path} has no slots and no configuration: its dimensions are unknown")
            self.d, self.q = cd, cq
        else:
            self.d, self.q = int(state["x"].shape[1]), int(state["u"].shape[1])
        empty = {
            sc.TOPIC_STATE: {"slot": np.zeros(0, np.int64), "x": np.zeros((0, self.d)), "u": np.zeros((0, self.q))},
            sc.TOPIC_ESTIMATE: {"slot": np.zeros(0, np.int64), "x_hat": np.zeros((0, self.d)),
                                "aoi": np.zeros(0, np.int64)},
            sc.TOPIC_NOISE: {"slot": np.zeros(0, np.int64), "w": np.zeros((0, self.d))},
        }  # fmt: skip
        for topic, cols in empty.items():
            if topic not in merged or merged[topic]["slot"].size == 0:
                merged[topic] = cols
        for topic in sc.EVENT_TOPICS:
            if topic not in merged:
                merged[topic] = empty_events(topic)
        for topic, name in ((sc.TOPIC_ESTIMATE, "x_hat"), (sc.TOPIC_NOISE, "w")):
            width = merged[topic][name].shape[1]
            if merged[topic]["slot"].size and width != self.d:
                raise LogError(
                    f"{self.path} does not follow the topic contract: {topic} has {name} of length {width}, "
                    f"but {sc.TOPIC_STATE} has x of length {self.d}"
                )
        per_slot = [sc.TOPIC_STATE, sc.TOPIC_ESTIMATE] + ([sc.TOPIC_NOISE] if self.has_noise else [])
        if scan.truncated and not scan.data_end:
            merged = self._common_prefix(merged, per_slot, last_events)
        return merged

    def _common_prefix(
        self, merged: dict[str, Columns], per_slot: list[str], last_events: dict[str, int]
    ) -> dict[str, Columns]:
        """Trim a truncated log to the slots whose messages all survived the cut.

        A per-slot topic is complete up to its first missing slot. An event topic is complete up
        to (and including) the slot of its last message in file order, if the writer wrote each
        topic in slot order, as the contract asks (docs/log-format.md §Time); for a writer that did not, the
        recovered events near the cut may be incomplete.
        """
        start, end = 0, 0
        if all(merged[t]["slot"].size for t in per_slot):
            start = max(int(merged[t]["slot"][0]) for t in per_slot)
            end = min((last + 1 for last in last_events.values()), default=_INT64_MAX)
            for t in per_slot:
                s = merged[t]["slot"]
                s = s[s >= start]
                gaps = np.flatnonzero(s != start + np.arange(s.size))
                run = int(gaps[0]) if gaps.size else int(s.size)
                end = min(end, start + run)
            end = max(end, start)
        for t, cols in merged.items():
            s = cols["slot"]
            keep = (s >= start) & (s < end)
            if not bool(np.all(keep)):
                merged[t] = {k: v[keep] for k, v in cols.items()}
        return merged

    # ----------------------------------------------------------------- public API
    def blocks(self, max_slots_per_block: int | None = None) -> Iterator[Block]:
        """The log's slots as blocks: contiguous ranges in order, from the first slot.

        Parameters
        ----------
        max_slots_per_block : int, optional
            Slots per block (the last block may be shorter). By default a block per chunk on the
            fast path and :data:`DEFAULT_BLOCK_SLOTS` on the general path.

        Yields
        ------
        Block
            Per-slot columns and the samples and departures whose slot lies inside.

        Raises
        ------
        LogError
            A chunk is damaged or the messages break the topic contract.
        """
        if max_slots_per_block is not None and (
            not isinstance(max_slots_per_block, int | np.integer) or max_slots_per_block < 1
        ):
            raise ConfigError(f"max_slots_per_block must be a positive integer, got {max_slots_per_block!r}")
        if self._file.closed:
            raise LogError(f"{self.path} is closed")
        if self.fast_path:
            return self._fast_blocks(max_slots_per_block)
        return self._general_blocks(max_slots_per_block or DEFAULT_BLOCK_SLOTS)

    def _general_blocks(self, size: int) -> Iterator[Block]:
        assert self._part is not None
        # The reader keeps the decoded log: every block gets copies, so reading it again is safe.
        asm = Assembler(self.path, self.d, self.q, self.has_noise, size, copy=True)
        yield from asm.add(self._part)
        yield from asm.finish()

    def _fast_blocks(self, size: int | None) -> Iterator[Block]:
        asm = Assembler(self.path, self.d, self.q, self.has_noise, size)
        chunks = self._chunks
        tail = self._tail
        if tail is not None and chunks and chunks[-1].number == tail[0]:
            chunks = chunks[:-1]  # the torn last chunk was decoded at open
        # A child process reads and decompresses the chunks ahead of the decoding here.
        loaded = loaded_chunks(self._file, chunks, self.validate_crc)
        try:
            for chunk, buf in loaded:
                part = self._part_of(chunk, buf)
                yield from asm.add(part)
            if chunks is not self._chunks:
                yield from asm.add(self._load_part(self._chunks[-1]))
            yield from asm.finish()
        finally:
            loaded.close()

    def to_pandas(self) -> dict[str, pandas.DataFrame]:
        """The whole log as three DataFrames (it must fit in memory).

        Returns
        -------
        dict
            ``"slots"``: slot, x_0.., u_0.., x_hat_0.., aoi and w_0.. (when recorded);
            ``"samples"``: packet, slot, wait, prev_transmission;
            ``"departures"``: packet, generated_slot, slot, transmission.

        Raises
        ------
        LogError
            pandas is not installed, or the log cannot be read.
        """
        try:
            import pandas as pd  # heavy to import (docs/performance.md), and only to_pandas needs it
        except ImportError:
            raise LogError("to_pandas needs pandas (pip install pandas)") from None
        blocks = list(self.blocks())

        def column(get: Callable[[Block], NDArray[Any]], empty: NDArray[Any]) -> NDArray[Any]:
            return np.concatenate([get(b) for b in blocks]) if blocks else empty

        no_ints = np.zeros(0, dtype=np.int64)
        per_slot: dict[str, NDArray[Any]] = {"slot": column(attrgetter("slot"), no_ints)}
        vectors = [("x", self.d), ("u", self.q), ("x_hat", self.d)] + ([("w", self.d)] if self.has_noise else [])
        for name, width in vectors:
            values = column(attrgetter(name), np.zeros((0, width)))
            per_slot.update({f"{name}_{j}": values[:, j] for j in range(width)})
            if name == "x_hat":
                per_slot["aoi"] = column(attrgetter("aoi"), no_ints)

        def table(attr: str, names: tuple[str, ...]) -> pandas.DataFrame:
            return pd.DataFrame({n: column(attrgetter(f"{attr}.{n}"), no_ints) for n in names})

        return {
            "slots": pd.DataFrame(per_slot),
            "samples": table("samples", EVENT_FIELDS[sc.TOPIC_SAMPLE]),
            "departures": table("departures", EVENT_FIELDS[sc.TOPIC_DEPARTURE]),
        }




def open_log(path: str | os.PathLike[str], *, validate_crc: bool = True, fast: bool = True) -> LogReader:
    """Open an MCAP log that follows the topic contract (docs/log-format.md).

    Parameters
    ----------
    path : str or os.PathLike
        The log.
    validate_crc : bool
        Check every chunk against its stored CRC (a mismatch is a LogError naming the chunk).
    fast : bool
        Use the recorder-format fast path when the log allows it; False forces the general
        path (for tests and benchmarks).

    Returns
    -------
    LogReader
        A context manager; its ``blocks()`` yields the log's slots.

    Raises
    ------
    LogError
        The file is not a readable MCAP log following the topic contract.
    """
    return LogReader(path, validate_crc=validate_crc, fast=fast)


__all__ = ["DEFAULT_BLOCK_SLOTS", "MAGIC", "RECORDER_LIBRARY_PREFIX", "LogFileReader", "LogReader", "open_log"]

