"""Bags → read: the stamps of a rosbag2 SQLite3 bag (``.db3``), split and compressed bags included.

A rosbag2 bag directory holds a ``metadata.yaml`` and its storage files; with the ``sqlite3``
storage each file is an SQLite database of a ``topics`` table (``id``, ``name``, ``type``,
``serialization_format``), a ``messages`` table (``id``, ``topic_id``, ``timestamp`` — the
reception time, ns — and ``data``, the CDR payload) and, from Iron on, a ``message_definitions``
table. A split bag is its files in the order ``metadata.yaml`` lists them, one recording; a
compressed bag (``compression_mode`` ``file``: each file zstd-compressed whole; ``message``: each
payload) is read through ``metadata.yaml``, which is therefore needed for split and compressed
bags; a single uncompressed ``.db3`` reads alone.

Every file is read by its own tables: a message belongs to the topic whose ``id`` its
``topic_id`` names in that file (never to the n-th topic of ``metadata.yaml``), and topics are
merged across files by name. A topic's stamps come from one query: where the stamp has a fixed
offset (:mod:`.ros`), ``substr(data, 1, need)`` of each message, read as arrays
(:func:`.catalog.prefix_stamps`), with no decoding of each message; else each payload decoded by
rosbags. The types: :class:`.catalog.BagTypes` (the bag's definitions, ``--ros-distro``'s type
store, ``--msg-dir``).
"""

from __future__ import annotations

import os
import sqlite3
import tempfile
from collections.abc import Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import zstandard

from aoi_trace.arrays import IntArray
from aoi_trace.errors import ConfigError, LogError

from .catalog import (
    CDR_HEADER,
    DEFAULT_ROS_DISTRO,
    ENCAP_CDR_LE,
    BagTypes,
    TopicBuilder,
    finish,
    prefix_need,
    prefix_stamps,
    topic_stamp,
)
from .fields import NoStamp
from .recording import Recording
from .ros import RosTypes

SQLITE_MAGIC = b"SQLite format 3\x00"
METADATA = "metadata.yaml"
_ZSTD_MAGIC = b"\x28\xb5\x2f\xfd"
_NO_ID = -(1 << 63)  # below every row id
_SPAN = "id > ? AND id <= ?"  # the rows of one read: since < id <= hi
_SPLIT_ROWS = 1 << 17  # from this many row ids on, a topic's query runs in two halves on two threads


@dataclass(frozen=True)
class Db3Bag:
    """The storage files of one rosbag2 SQLite3 recording, in order, and how they are compressed."""

    files: tuple[Path, ...]
    compression: str | None  # None, "file" or "message" (zstd)
    metadata: bool = True  # a metadata.yaml lists the files (False: a directory without one, or a lone .db3)
    directory: Path | None = None  # the bag directory given, if one was


def is_db3(path: Path) -> bool:
    """Whether ``path`` is an SQLite database (by its first bytes)."""
    try:
        with path.open("rb") as fh:
            return fh.read(16) == SQLITE_MAGIC
    except OSError:
        return False


def _metadata(directory: Path) -> dict[str, Any] | None:
    meta = directory / METADATA
    if not meta.is_file():
        return None
    from ruamel.yaml import YAML  # a heavy import, paid only by a bag directory's metadata.yaml

    try:
        doc = YAML(typ="safe").load(meta.read_text(encoding="utf-8"))
        info = doc["rosbag2_bagfile_information"]
        if not isinstance(info, dict):
            raise TypeError("not a mapping")
        return info
    except Exception as exc:  # yaml raises its own errors; a wrong layout KeyError or TypeError
        raise LogError(f"{meta} is not a rosbag2 metadata file ({type(exc).__name__}: {exc})") from None


def _compression(info: dict[str, Any], meta: Path) -> str | None:
    mode = str(info.get("compression_mode") or "").lower()
    if mode in ("", "none"):
        return None
    fmt = str(info.get("compression_format") or "")
    if mode not in ("file", "message") or fmt != "zstd":
        raise LogError(f"{meta} names {mode} compression by {fmt or 'no format'}; rosbag2 writes zstd, file or message")
    return mode


def db3_bag(paths: Sequence[Path]) -> Db3Bag:
    """The files of a recording given as a bag directory or its ``.db3`` files (``metadata.yaml`` where needed)."""
    if len(paths) == 1 and paths[0].is_dir():
        directory = paths[0]
        info = _metadata(directory)
        if info is None:
            files = sorted(p for p in directory.iterdir() if p.name.endswith((".db3", ".db3.zstd")))
            if len(files) != 1 or files[0].suffix != ".db3":
                what = (
                    "a compressed" if any(f.suffix == ".zstd" for f in files) else f"{len(files)} .db3 files of a split"
                )
                raise LogError(f"{directory} holds {what} bag and no {METADATA}, which is needed to read it")
            return Db3Bag((files[0],), None, False, directory)
        meta = directory / METADATA
        if str(info.get("storage_identifier")) != "sqlite3":
            raise LogError(f"{meta} names the storage {info.get('storage_identifier')!r}, not sqlite3")
        names = [Path(str(p)).name for p in info.get("relative_file_paths") or []]
        if not names:
            raise LogError(f"{meta} lists no storage files")
        missing = [n for n in names if not (directory / n).is_file()]
        if missing:
            raise LogError(f"{meta} lists {missing[0]}, which is not in {directory}")
        return Db3Bag(tuple(directory / n for n in names), _compression(info, meta), True, directory)
    modes = set()
    listed_all = True
    for p in paths:
        if p.is_dir():
            raise LogError(f"{p} is a bag directory: give it alone, not with other files")
        info = _metadata(p.parent)
        listed = info is not None and p.name in [Path(str(x)).name for x in info.get("relative_file_paths") or []]
        listed_all = listed_all and listed
        if info is not None and listed:
            modes.add(_compression(info, p.parent / METADATA))
        elif p.name.endswith(".zstd"):
            raise LogError(f"{p} is compressed; its {METADATA}, which is needed to read it, is not beside it")
        elif len(paths) > 1:
            raise LogError(
                f"{p} is one of {len(paths)} .db3 files without a {METADATA} that lists them: a split bag needs its "
                f"{METADATA} to be read as one recording"
            )
        else:
            modes.add(None)
    if len(modes) > 1:
        raise LogError(f"the files of {paths[0].parent} are compressed in different ways")
    return Db3Bag(tuple(paths), modes.pop(), listed_all)


def closed_in_file(db: sqlite3.Connection) -> bool | None:
    """Whether a storage file says its recording was closed: its ``metadata`` table (rosbag2 schema 4 on,
    filled when the writer closes) has a row; None when it has no such table (an older bag: only the
    ``metadata.yaml`` says)."""
    if "metadata" not in _tables(db):
        return None
    return db.execute("SELECT 1 FROM metadata LIMIT 1").fetchone() is not None


def unfinished_why(path: Path, db: sqlite3.Connection, bag: Db3Bag) -> list[str]:
    """Why one storage file looks like a recording still being written, or cut short (empty: it does not)."""
    why = []
    if bag.directory is not None and not bag.metadata:
        why.append(f"no {METADATA} yet")
    elif closed_in_file(db) is False:
        why.append("its metadata table is still empty")
    wal = path.with_name(path.name + "-wal")
    try:
        if wal.stat().st_size > 0:
            why.append("its write-ahead log not checkpointed yet")
    except OSError:
        pass
    return why


def unfinished_note(path: Path, why: Sequence[str], messages: int) -> str:
    """The note on a .db3 file still being written, read to its last committed message: one sentence."""
    return (
        f"{path} is a bag still being written, or cut short ({'; '.join(why)}): read to its last committed message, "
        f"{messages:,} messages"
    )


@contextmanager
def _connect(path: Path, compression: str | None, stack: ExitStack) -> Iterator[sqlite3.Connection]:
    """A read-only connection to one storage file (a file-compressed one decompressed to a temporary file)."""
    source = path
    if compression == "file":
        tmp = stack.enter_context(tempfile.TemporaryDirectory(prefix="aoi-db3-"))
        source = Path(tmp) / path.name.removesuffix(".zstd")
        try:
            with path.open("rb") as fin, source.open("wb") as fout:
                zstandard.ZstdDecompressor().copy_stream(fin, fout)
        except zstandard.ZstdError as exc:
            raise LogError(f"{path} does not decompress as zstd ({exc})") from None
    elif not is_db3(path):
        raise LogError(f"{path} is not a rosbag2 .db3 bag (not an SQLite database)")
    try:
        db = sqlite3.connect(f"{source.resolve().as_uri()}?mode=ro", uri=True)
    except sqlite3.Error as exc:
        raise LogError(f"{path} cannot be opened as a rosbag2 .db3 bag ({exc})") from None
    try:
        yield db
    finally:
        db.close()


def _tables(db: sqlite3.Connection) -> set[str]:
    return {row[0] for row in db.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}


class _Db3Reader:
    def __init__(self, topics: Sequence[str] | None, stamp: str | None, types: BagTypes) -> None:
        self.wanted = None if topics is None else list(dict.fromkeys(topics))
        self.stamp = stamp
        self.types = types
        self.topics: dict[str, TopicBuilder] = {}
        self.warnings: list[str] = []
        self.span = (_NO_ID, _NO_ID)  # the ids of the rows the last read took: since < id <= hi
        self.rows = 0  # the message rows read so far

    def read(self, path: Path, db: sqlite3.Connection, compression: str | None, since: int = _NO_ID) -> int:
        """The messages of one file with an id above ``since`` (all by default); gives the last id read.

        Every query is bounded by the last id at the start (``hi``), so that a bag still being
        written, whose writer commits more rows meanwhile, is read as of one moment: the rows of
        ``since < id <= hi``. Its next read (:mod:`.live`) takes the rows after ``hi``.
        """
        tables = _tables(db)
        if not {"topics", "messages"} <= tables:
            raise LogError(f"{path} is an SQLite database but not a rosbag2 .db3 bag (no topics and messages tables)")
        definitions: dict[str, tuple[str, str]] = {}
        if "message_definitions" in tables:
            for typename, encoding, text in db.execute(
                "SELECT topic_type, encoding, encoded_message_definition FROM message_definitions"
            ):
                if str(text).strip():
                    definitions[str(typename)] = (str(encoding), str(text))
        (top,) = db.execute("SELECT max(id) FROM messages").fetchone()
        hi = since if top is None else max(since, int(top))
        self.span = (since, hi)
        by_id = {
            int(tid): (str(name), str(typename), str(fmt))
            for tid, name, typename, fmt in db.execute("SELECT id, name, type, serialization_format FROM topics")
        }
        topics = {tid: self._topic(*by_id[tid], definitions, str(path)) for tid in sorted(by_id)}  # as registered
        fast: dict[int, int] = {}  # the topics whose stamps one query of their first bytes reads, and the bytes
        for tid, topic in topics.items():
            need = None if topic.stamp is None or compression == "message" else prefix_need(topic.stamp, CDR_HEADER)
            if need is not None:
                fast[tid] = need
        others = [tid for tid in topics if tid not in fast]
        count: dict[int, int] = {}
        if len(others) > 2:  # one grouped count rather than a scan of the table per topic
            count = {
                int(t): int(n)
                for t, n in db.execute(
                    f"SELECT topic_id, COUNT(*) FROM messages WHERE {_SPAN} GROUP BY topic_id", (since, hi)
                )
            }
        else:
            for tid in others:
                (count[tid],) = db.execute(
                    f"SELECT COUNT(*) FROM messages WHERE topic_id = ? AND {_SPAN}", (tid, since, hi)
                ).fetchone()
        for tid, topic in topics.items():
            if tid in fast:
                n = self._heads(db, tid, fast[tid], topic, str(path), (since, hi))
            else:
                n = count.get(tid, 0)
                if topic.stamp is not None and n:
                    self._stamps(db, tid, topic, compression, str(path), (since, hi))
            topic.messages += n
            count[tid] = n
        self.rows += sum(count.get(tid, 0) for tid in topics)
        if since == _NO_ID:  # the whole table: SQLite counts its rows without reading them
            (total,) = db.execute("SELECT COUNT(*) FROM messages").fetchone()
        else:
            (total,) = db.execute(f"SELECT COUNT(*) FROM messages WHERE {_SPAN}", (since, hi)).fetchone()
        if sum(count.get(tid, 0) for tid in topics) != total:
            for tid, n in db.execute(
                f"SELECT topic_id, COUNT(*) FROM messages WHERE {_SPAN} GROUP BY topic_id", (since, hi)
            ):
                if int(tid) not in by_id:
                    self.warnings.append(
                        f"{path}: {n:,} message(s) are on topic id {tid}, which its topics table lacks"
                    )
        return hi

    def _topic(
        self, name: str, typename: str, fmt: str, definitions: dict[str, tuple[str, str]], file: str
    ) -> TopicBuilder:
        topic = self.topics.get(name)
        if topic is not None:
            return topic
        selected = self.wanted is None or name in self.wanted
        topic = self.topics[name] = TopicBuilder(name=name, schema=typename, encoding=fmt, selected=selected)
        if not selected:
            return topic
        if fmt != "cdr":
            topic.reason = f"its messages are {fmt}, not cdr"
            return topic
        encoding, text = definitions.get(typename, ("ros2msg", ""))
        types = self.types.lookup(typename, encoding, text, name)
        if not isinstance(types, RosTypes):
            if self.wanted is not None:
                raise ConfigError(f"{name} in {file}: {types}")
            topic.reason = types
            self.warnings.append(f"{name}: {types}")
            return topic
        found = topic_stamp(types, self.stamp, self.wanted is not None, name)
        if isinstance(found, NoStamp):
            topic.reason = found.reason
            return topic
        topic.stamp = found
        topic.decoder = lambda: types.decoder(found)
        return topic

    def _stamps(
        self, db: sqlite3.Connection, tid: int, topic: TopicBuilder, compression: str | None, file: str,
        span: tuple[int, int],
    ) -> None:  # fmt: skip
        """One topic's (g, r) of one file (its rows in ``span``), in one query."""
        stamp = topic.stamp
        assert stamp is not None
        need = prefix_need(stamp, CDR_HEADER)
        whole = need is None or compression == "message"
        column = "data" if whole else "substr(data, 1, ?)"
        args: tuple[int, ...] = (tid, *span) if whole else (need, tid, *span)  # type: ignore[assignment]
        try:
            rows = db.execute(
                f"SELECT id, timestamp, {column} FROM messages WHERE topic_id = ? AND {_SPAN} ORDER BY id", args
            )
            ids, times, blobs = _columns(rows.fetchall())
        except sqlite3.Error as exc:
            raise LogError(f"{file}: the messages of {topic.name} do not read ({exc})") from None
        r = np.array(times, dtype=np.int64)
        if compression == "message":
            blobs = [_unzstd(b, topic.name, file) for b in blobs]
        elif blobs and blobs[0].startswith(_ZSTD_MAGIC):
            raise LogError(_compressed(file, topic.name))
        n = len(blobs)
        if need is None:
            g = np.fromiter((topic.decode_one(b, int(t), file) for b, t in zip(blobs, times, strict=True)), np.int64, n)
            topic.add(g, r)
            return
        heads = blobs if compression != "message" else [b[:need] for b in blobs]
        joined = b"".join(heads)
        short = np.zeros(n, dtype=bool)
        if len(joined) != n * need:
            short = np.fromiter(map(len, heads), np.int64, n) < need
            joined = b"".join(h.ljust(need, b"\0") for h in heads)
        g, ok = prefix_stamps(np.frombuffer(joined, dtype=np.uint8).reshape(n, need), stamp, CDR_HEADER, ENCAP_CDR_LE)
        ok &= ~short
        for i in np.flatnonzero(~ok).tolist():
            payload = blobs[i] if whole else self._payload(db, int(ids[i]), file)
            g[i] = topic.decode_one(payload, int(r[i]), file)
        topic.add(g, r)

    def _heads(
        self, db: sqlite3.Connection, tid: int, need: int, topic: TopicBuilder, file: str, span: tuple[int, int]
    ) -> int:
        """One topic's (g, r) of one file from one query of each message's first ``need`` bytes, as arrays.

        SQLite joins the messages' first bytes (when some message is shorter, a second query
        pads each with zeros, so that one fails the encapsulation check and is decoded alone) and
        their log times (as decimal text) in the id order of its scan, so they reach Python as two
        strings that numpy reads whole, with no Python step per message.
        """
        assert topic.stamp is not None
        raw, r = self._query(db, tid, f"substr(data, 1, {need})", topic, file, span)
        n = int(r.size)
        if n == 0:
            return 0
        if len(raw) != n * need:  # some message is shorter: pad each to its row
            padded = f"CASE WHEN length(data) >= {need} THEN substr(data, 1, {need}) ELSE zeroblob({need}) END"
            raw, r = self._query(db, tid, padded, topic, file, span)
        if len(raw) != n * need or r.size != n:
            raise LogError(f"{file}: the {n:,} messages of {topic.name} read as {r.size:,} (its table changed?)")
        g, ok = prefix_stamps(
            np.frombuffer(raw, dtype=np.uint8).reshape(n, need), topic.stamp, CDR_HEADER, ENCAP_CDR_LE
        )
        slow = np.flatnonzero(~ok)
        if slow.size == n and raw.startswith(_ZSTD_MAGIC):
            raise LogError(_compressed(file, topic.name))
        if slow.size:
            ids = [
                int(i)
                for (i,) in db.execute(
                    f"SELECT id FROM messages WHERE topic_id = ? AND {_SPAN} ORDER BY id", (tid, *span)
                )
            ]
            for i in slow.tolist():
                g[i] = topic.decode_one(self._payload(db, ids[i], file), int(r[i]), file)
        topic.add(g, r)
        return n

    def _query(
        self, db: sqlite3.Connection, tid: int, head: str, topic: TopicBuilder, file: str, span: tuple[int, int]
    ) -> tuple[bytes, IntArray]:
        """:meth:`_query_span` of the rows in ``span``; a long span in two halves, the second on a thread of its own.

        SQLite's scan is most of the time a db3 bag takes; it runs without the GIL, so the two halves
        (each its own connection) take two cores. The halves are joined in id order: the same
        bytes and times as one query.
        """
        since, hi = span
        (first,) = db.execute("SELECT min(id) FROM messages WHERE id > ?", (since,)).fetchone()
        if first is None or hi - int(first) < _SPLIT_ROWS:
            return self._query_span(db, tid, head, topic, file, span)
        mid = int(first) + (hi - int(first)) // 2
        other = _second_connection(db)
        if other is None:
            return self._query_span(db, tid, head, topic, file, span)
        try:
            with ThreadPoolExecutor(max_workers=1, thread_name_prefix="aoi-db3") as pool:
                job = pool.submit(self._query_span, other, tid, head, topic, file, (mid, hi))
                raw, r = self._query_span(db, tid, head, topic, file, (since, mid))
                raw2, r2 = job.result()
        finally:
            other.close()
        return raw + raw2, np.concatenate([r, r2])

    def _query_span(
        self, db: sqlite3.Connection, tid: int, head: str, topic: TopicBuilder, file: str, span: tuple[int, int]
    ) -> tuple[bytes, IntArray]:
        """The joined first bytes (``head``, an SQL expression) and the log times of a topic's messages in ``span``.

        In a UTF-8 database (as rosbag2 writes) ``group_concat`` joins the blobs' bytes as they
        are, read back as bytes; in another encoding SQLite would transcode them, so they are
        joined as hex.
        """
        (encoding,) = db.execute("PRAGMA encoding").fetchone()
        raw = str(encoding).upper() == "UTF-8"
        joined = head if raw else f"hex({head})"
        query = (
            f"SELECT group_concat({joined}, ''), group_concat(timestamp, ',') FROM messages "
            f"WHERE topic_id = ? AND {_SPAN}"
        )
        factory = db.text_factory
        db.text_factory = bytes
        try:
            heads, times = db.execute(query, (tid, *span)).fetchone()
        except sqlite3.Error as exc:
            raise LogError(f"{file}: the messages of {topic.name} do not read ({exc})") from None
        finally:
            db.text_factory = factory
        heads = heads or b""
        r = np.fromstring(times or b"", dtype=np.int64, sep=",")
        return (heads if raw else bytes.fromhex(heads.decode("ascii"))), r

    def _payload(self, db: sqlite3.Connection, mid: int, file: str) -> bytes:
        row = db.execute("SELECT data FROM messages WHERE id = ?", (mid,)).fetchone()
        if row is None:
            raise LogError(f"{file}: message {mid} went missing while it was read")
        return bytes(row[0])


def _second_connection(db: sqlite3.Connection) -> sqlite3.Connection | None:
    """Another read-only connection to the file of ``db`` (for a thread of its own), or None if it has none."""
    for _, name, file in db.execute("PRAGMA database_list"):
        if name == "main" and file:
            try:
                return sqlite3.connect(f"{Path(file).as_uri()}?mode=ro", uri=True, check_same_thread=False)
            except sqlite3.Error:
                return None
    return None


def _columns(rows: list[tuple[Any, ...]]) -> tuple[Sequence[int], Sequence[int], list[bytes]]:
    if not rows:
        return (), (), []
    ids, times, blobs = zip(*rows, strict=True)
    return ids, times, list(blobs)


def _compressed(file: str, topic: str) -> str:
    return f"{file}: the messages of {topic} are zstd-compressed; read the bag through its {METADATA}, which says so"


def _unzstd(blob: bytes, topic: str, file: str) -> bytes:
    if not blob.startswith(_ZSTD_MAGIC):
        raise LogError(f"{file}: a {topic} message is not zstd-compressed, as its metadata.yaml says they are")
    try:
        return zstandard.ZstdDecompressor().decompressobj().decompress(blob)
    except zstandard.ZstdError as exc:
        raise LogError(f"{file}: a {topic} message does not decompress ({exc})") from None


def read_db3(
    paths: Sequence[Path],
    *,
    topics: Sequence[str] | None = None,
    stamp: str | None = None,
    ros_distro: str = DEFAULT_ROS_DISTRO,
    msg_dir: str | os.PathLike[str] | None = None,
) -> Recording:
    """The topics and stamps of a rosbag2 SQLite3 recording (a bag directory or its ``.db3`` files)."""
    bag = db3_bag(paths)
    reader = _Db3Reader(topics, stamp, BagTypes(ros_distro, None if msg_dir is None else Path(msg_dir)))
    for path in bag.files:
        with ExitStack() as stack:
            db = stack.enter_context(_connect(path, bag.compression, stack))
            try:
                before = reader.rows
                reader.read(path, db, bag.compression)
                why = unfinished_why(path, db, bag)
                if why:
                    reader.warnings.append(unfinished_note(path, why, reader.rows - before))
            except sqlite3.DatabaseError as exc:
                raise LogError(f"{path} is not a readable rosbag2 .db3 bag (SQLite: {exc})") from None
    return finish(bag.files, list(reader.topics.values()), reader.wanted, stamp, reader.warnings)


__all__ = [
    "METADATA",
    "SQLITE_MAGIC",
    "Db3Bag",
    "closed_in_file",
    "db3_bag",
    "is_db3",
    "read_db3",
    "unfinished_note",
    "unfinished_why",
]
