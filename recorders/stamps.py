"""Foreign logs → stamps: the generation and reception times of any MCAP topic, ROS 2 bags included.

:func:`read_stamps` reads one recording (several files are one split recording, a rosbag2
directory its ``.mcap`` files) and gives, for every topic, its schema and message count and, for
each selected topic that has a stamp, two arrays in file order: the generation times g_i (ns, from
the stamp) and the reception times r_i (ns, the MCAP ``log_time``). The age of information is
computed from them by :mod:`aoi_trace.analysis.age` (docs/theory.md §The age of foreign logs).

The stamp
---------
``stamp`` names a field by its path (``header.stamp``, ``stamp``, ``info.stamp``, any nested path)
holding a ``builtin_interfaces/Time`` (``sec``, ``nanosec``; any message of two such integer fields,
and protobuf's ``google.protobuf.Timestamp``), an integer of nanoseconds or a floating number of
seconds; or ``publish_time``, the MCAP record's publish time. Without one: ``header.stamp`` when the
message has a ``std_msgs/Header``, else a top-level Time field named ``stamp`` (or ``timestamp``,
the name Foxglove's schemas use); a topic with neither has no stamp, and says why.

Decoding by the log's own schemas: ``cdr`` messages with ``ros2msg`` or ``ros2idl`` schemas and
``ros1`` messages with ``ros1msg`` schemas through rosbags' type system (the schema text defines
every type; what it leaves out comes from rosbags' latest ROS 2 definitions), ``protobuf`` through
the schema's ``FileDescriptorSet``, ``json`` by the path in each message.

The fast path
-------------
Where every field before the stamp has a fixed size, the stamp sits at a fixed byte offset of the
payload: CDR puts the first field right after the 4-byte encapsulation header, so a leading
``std_msgs/Header``'s stamp is int32 sec + uint32 nanosec at payload bytes 4..12 (any other
offset follows from CDR's alignment rules; ROS 1 has no header and no alignment). Then a whole
chunk is read as arrays, with no Python loop per message: its MessageIndex records give the
message offsets; whatever they do not cover (schema and channel records, a chunk without indexes,
indexes a crash cut short) is walked record by record, so an incomplete index never drops a
message; and one fancy-indexed gather per channel copies the log times and stamps out of the
decompressed chunk. A message that does not fit (another CDR encapsulation, a payload too short)
is decoded. Other stamps are decoded message by message.

Why rosbags (and not Foxglove's mcap-ros2-support)
--------------------------------------------------
Measured on one 2-core machine, 2·10⁵ messages of a custom type (``std_msgs/Header header``,
``float64 value``), decoding each payload and reading its ``header.stamp``: rosbags 0.11.9
(``Typestore.deserialize_cdr``) 284 k messages/s, mcap-ros2-support 0.6.0 (its ``DecoderFactory``)
174 k messages/s, rosbags 1.6× faster; again in ``benchmarks/bench_age.py --libraries``, on a
loaded machine, 104 k against 54 k messages/s, 1.9×. rosbags also parses ``ros2idl`` schemas
(which rosbag2 writes for IDL-defined types; mcap-ros2-support reads only ``ros2msg``) and ROS 1
messages, ships its own typed rosbag2 writer (which the tests use), and type-checks under mypy
--strict.

Bad input is a :class:`~aoi_trace.errors.LogError` (or, for a ``stamp`` that does not exist or is
not a time, a :class:`~aoi_trace.errors.ConfigError`) of one sentence. A truncated file is read to
its last whole chunk, with a warning.
"""

from __future__ import annotations

import json
import math
import mmap
import os
import re
import struct
import zlib
from collections import deque
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, NoReturn, cast

import lz4.frame
import numpy as np
import zstandard
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from google.protobuf.descriptor import Descriptor, FieldDescriptor
from numpy.typing import NDArray

from aoi_trace.errors import ConfigError, LogError

if TYPE_CHECKING:
    from rosbags.interfaces.typing import FieldDesc, Typesdict
    from rosbags.typesys.store import Typestore

IntArray = NDArray[np.int64]
StampKind = Literal["time", "ns", "seconds", "publish_time"]

MAGIC = b"\x89MCAP0\r\n"
PUBLISH_TIME = "publish_time"
TIME_TYPE = "builtin_interfaces/msg/Time"
HEADER_TYPE = "std_msgs/msg/Header"

_OP_HEADER, _OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
_OP_MESSAGE_INDEX, _OP_DATA_END = 0x07, 0x0F
_MESSAGE_HEAD = 31  # opcode 1, length 8, channel id 2, sequence 4, log time 8, publish time 8
_MAX_UNCOMPRESSED_CHUNK = 1 << 32  # a larger claimed size is corruption, not data
_LOOSE_BATCH = 1 << 16  # messages outside chunks handled per batch
_WORKERS = max(1, min(4, os.cpu_count() or 1))  # threads that decompress chunks
_AHEAD = 2 * _WORKERS  # chunks decompressed ahead of the one being read (memory: O(chunk))
_ROS_ENCODINGS = {"cdr": ("ros2msg", "ros2idl"), "ros1": ("ros1msg",)}
_ENCAP_CDR_LE = 0x0100  # the encapsulation header 00 01 of plain little-endian CDR (what ROS 2 writes), read as <u2
_SIZES = {
    "bool": 1, "byte": 1, "char": 1, "int8": 1, "uint8": 1, "int16": 2, "uint16": 2,
    "int32": 4, "uint32": 4, "float32": 4, "int64": 8, "uint64": 8, "float64": 8,
}  # fmt: skip
_INTEGERS = {"int8", "uint8", "int16", "uint16", "int32", "uint32", "int64", "uint64", "byte", "char"}
_FLOATS = {"float32", "float64"}
_DTYPES = {
    "int8": "i1", "uint8": "u1", "byte": "u1", "char": "u1", "int16": "<i2", "uint16": "<u2", "int32": "<i4",
    "uint32": "<u4", "int64": "<i8", "uint64": "<u8", "float32": "<f4", "float64": "<f8",
}  # fmt: skip
_TIME_FIELDS = (("sec", "nanosec"), ("sec", "nsec"), ("secs", "nsecs"), ("seconds", "nanos"))
_NOT_A_TIME = "a builtin_interfaces/Time, an integer of nanoseconds or a float of seconds"


# --------------------------------------------------------------------------- results
@dataclass(frozen=True, kw_only=True)
class TopicStamps:
    """One topic of a recording: what it holds and, when selected and stamped, its times.

    Attributes
    ----------
    topic : str
    schema : str
        The schema name (``demo_msgs/msg/Reading``); several, joined by ``, ``, for a topic whose
        channels differ.
    encoding : str
        The message encoding (``cdr``, ``ros1``, ``protobuf``, ``json``).
    messages : int
        Messages on the topic in the recording.
    stamp : str or None
        The stamp used (``header.stamp``, ``publish_time``, ...); None when the topic has none or
        was not selected.
    reason : str
        Why there is no stamp ("" when there is one).
    generation_ns : (messages,) int64
        g_i, the stamp of each message in file order (empty when there is no stamp).
    reception_ns : (messages,) int64
        r_i, the log time of each message in file order (empty when there is no stamp).
    decoded : int
        Messages whose stamp was decoded one by one (the others took the fast path).
    """

    topic: str
    schema: str
    encoding: str
    messages: int
    stamp: str | None
    reason: str
    generation_ns: IntArray = field(repr=False)
    reception_ns: IntArray = field(repr=False)
    decoded: int = 0


@dataclass(frozen=True, kw_only=True)
class Recording:
    """What :func:`read_stamps` read: every topic, in order of first appearance, and the warnings."""

    paths: tuple[Path, ...]
    topics: tuple[TopicStamps, ...]
    warnings: tuple[str, ...]
    chunks: int

    def topic(self, name: str) -> TopicStamps:
        for t in self.topics:
            if t.topic == name:
                return t
        raise KeyError(name)


# --------------------------------------------------------------------------- stamp fields
@dataclass(frozen=True, kw_only=True)
class StampField:
    """Where a channel's stamp is and how it reads.

    ``offset`` is the stamp's byte offset in the payload (after CDR's encapsulation header) when
    every field before it has a fixed size, else None; ``dtypes`` the numpy types of its parts
    (seconds and nanoseconds of a Time, or the one number).
    """

    path: str
    kind: StampKind
    offset: int | None = None
    dtypes: tuple[str, ...] = ()
    names: tuple[str, ...] = ()  # a Time's two field names


@dataclass(frozen=True)
class _NoStamp:
    reason: str


def _split_path(path: str) -> list[str]:
    parts = path.split(".")
    if not path or any(not p for p in parts):
        raise ConfigError(f"--stamp {path!r} is not a field path such as header.stamp (or publish_time)")
    return parts


def _time_names(fields: Sequence[tuple[str, str]]) -> tuple[str, str] | None:
    """The (seconds, nanoseconds) field names of a Time-like type of two integer fields, else None."""
    if len(fields) != 2:
        return None
    names = (fields[0][0], fields[1][0])
    if names in _TIME_FIELDS and all(kind in _INTEGERS for _, kind in fields):
        return names
    return None


# ROS messages, through rosbags' type definitions
def _align(pos: int, size: int, aligned: bool) -> int:
    return (pos + size - 1) // size * size if aligned else pos


class _RosTypes:
    """The types of one ROS schema: field definitions, offsets and the per-message decoder."""

    def __init__(self, typename: str, types: Typesdict, *, ros1: bool) -> None:
        self.typename, self.types, self.ros1 = typename, types, ros1
        self.aligned = not ros1
        self._store: Typestore | None = None

    def fields(self, typename: str) -> list[tuple[str, FieldDesc]]:
        return list(self.types[typename][1])

    def _base_fields(self, typename: str) -> list[tuple[str, str]] | None:
        out = []
        for name, desc in self.fields(typename):
            if int(desc[0]) != 1:  # Nodetype.BASE
                return None
            out.append((name, str(desc[1][0])))
        return out

    def time_names(self, typename: str) -> tuple[str, str] | None:
        if typename.endswith("/Duration"):
            return None
        base = self._base_fields(typename)
        return None if base is None else _time_names(base)

    def advance(self, desc: FieldDesc, pos: int | None) -> int | None:
        """The position after a field that starts at ``pos`` (None: not a fixed size)."""
        if pos is None:
            return None
        kind = int(desc[0])
        if kind == 1:  # BASE
            name = str(desc[1][0])
            size = _SIZES.get(name)
            if size is None:
                return None  # strings
            return _align(pos, size, self.aligned) + size
        if kind == 2:  # NAME
            fields = self.fields(str(desc[1]))
            if not fields:
                return None
            for _, sub in fields:
                pos = self.advance(sub, pos)
                if pos is None:
                    return None
            return pos
        if kind == 3:  # ARRAY of a fixed length
            sub, count = cast(Any, desc)[1]
            for _ in range(min(int(count), 4096)):
                pos = self.advance(sub, pos)
                if pos is None:
                    return None
            return pos if int(count) <= 4096 else None
        return None  # SEQUENCE

    def describe(self, desc: FieldDesc) -> str:
        kind = int(desc[0])
        if kind == 1:
            return f"a {desc[1][0]}"
        if kind == 2:
            return f"a {desc[1]} message"
        return "an array" if kind == 3 else "a sequence"

    def resolve(self, path: str, where: str) -> StampField:
        parts = _split_path(path)
        typename: str = self.typename
        pos: int | None = 0
        for depth, part in enumerate(parts):
            for name, desc in self.fields(typename):
                if name == part:
                    break
                pos = self.advance(desc, pos)
            else:
                known = ", ".join(n for n, _ in self.fields(typename)) or "none"
                raise ConfigError(
                    f"--stamp {path}: {where}'s type {typename} has no field {part!r} (its fields: {known})"
                )
            last = depth == len(parts) - 1
            if int(desc[0]) == 2:
                sub = str(desc[1])
                if last:
                    names = self.time_names(sub)
                    if names is None:
                        raise ConfigError(f"--stamp {path}: on {where} it is a {sub} message, not {_NOT_A_TIME}")
                    kinds = dict(self._base_fields(sub) or [])
                    return self._field(path, "time", pos, (_DTYPES[kinds[names[0]]], _DTYPES[kinds[names[1]]]), names)
                typename = sub
                continue
            if not last:
                raise ConfigError(f"--stamp {path}: on {where}, {part!r} is {self.describe(desc)}, which has no fields")
            if int(desc[0]) == 1:
                base = str(desc[1][0])
                if base in _INTEGERS:
                    return self._field(path, "ns", pos, (_DTYPES[base],))
                if base in _FLOATS:
                    return self._field(path, "seconds", pos, (_DTYPES[base],))
            raise ConfigError(f"--stamp {path}: on {where} it is {self.describe(desc)}, not {_NOT_A_TIME}")
        raise AssertionError("unreachable")

    def _field(
        self, path: str, kind: StampKind, pos: int | None, dtypes: tuple[str, ...], names: tuple[str, ...] = ()
    ) -> StampField:
        offset = None
        sizes = [np.dtype(d).itemsize for d in dtypes]
        fixed = kind == "ns" or kind == "seconds" or sizes == [4, 4]  # a Time of two 32-bit integers
        if pos is not None and fixed:
            offset = _align(pos, sizes[0], self.aligned)
        return StampField(path=path, kind=kind, offset=offset, dtypes=dtypes, names=names)

    def default(self) -> str | None:
        for name, desc in self.fields(self.typename):
            if int(desc[0]) == 2 and str(desc[1]) == HEADER_TYPE:
                return f"{name}.stamp"
        for name, desc in self.fields(self.typename):
            if name in ("stamp", "timestamp") and int(desc[0]) == 2 and self.time_names(str(desc[1])):
                return name
        return None

    def decoder(self, stamp: StampField) -> Callable[[bytes], int]:
        if self._store is None:
            self._store = _typestore(self.types)
        store, typename = self._store, self.typename
        deserialize = store.deserialize_ros1 if self.ros1 else store.deserialize_cdr
        parts = stamp.path.split(".")
        kind, names = stamp.kind, stamp.names

        def decode(payload: bytes) -> int:
            value: Any = deserialize(payload, typename)
            for part in parts:
                value = getattr(value, part)
            return _stamp_value(value, kind, names)

        return decode


def _typestore(types: Typesdict) -> Typestore:
    # rosbags' type system takes 0.15 s to import; only ROS bags need it
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.EMPTY)
    store.register(types)
    return store


def _referenced(types: Typesdict) -> set[str]:
    out: set[str] = set()
    for _, fields in types.values():
        for _, desc in fields:
            kind = int(desc[0])
            if kind == 2:
                out.add(str(desc[1]))
            elif kind in (3, 4):
                sub = cast(Any, desc)[1][0]
                if int(sub[0]) == 2:
                    out.add(str(sub[1]))
    return out


def _ros_types(name: str, encoding: str, text: str, where: str) -> _RosTypes:
    """Parse a ``ros2msg``, ``ros2idl`` or ``ros1msg`` schema (and what it depends on)."""
    # rosbags' type system takes 0.15 s to import; only ROS bags need it
    from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore

    typename = _normalize(name)
    try:
        if encoding == "ros2idl":
            sep = "=" * 80 + "\n"
            types: Typesdict = {}
            sections = text.split(sep)[1:] if text.startswith(sep + "IDL: ") else [text]
            for section in sections:
                types.update(get_types_from_idl(section.split("\n", 1)[1] if section.startswith("IDL: ") else section))
        else:
            types = get_types_from_msg(text, typename)
    except Exception as exc:  # rosbags raises TypesysError, and its parser others on odd input
        detail = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise LogError(f"the {encoding} schema {name!r} of {where} does not parse ({detail[:160]})") from None
    if typename not in types:
        raise LogError(f"the {encoding} schema {name!r} of {where} does not define the type {name}")
    missing = _referenced(types) - set(types)
    if missing:
        known = get_typestore(Stores.LATEST).fielddefs
        while missing:
            found = {t: known[t] for t in missing if t in known}
            if len(found) < len(missing):
                lost = sorted(missing - set(found))[0]
                raise LogError(
                    f"the {encoding} schema {name!r} of {where} uses the type {lost}, which it does not define"
                )
            types.update(found)
            missing = _referenced(types) - set(types)
    return _RosTypes(typename, types, ros1=encoding == "ros1msg")


def _normalize(name: str) -> str:
    """``pkg/Type`` (ROS 1) → ``pkg/msg/Type``, as rosbags names types."""
    parts = name.split("/")
    return f"{parts[0]}/msg/{parts[1]}" if len(parts) == 2 else name


def _stamp_value(value: Any, kind: StampKind, names: tuple[str, ...]) -> int:
    if kind == "time":
        return int(getattr(value, names[0])) * 1_000_000_000 + int(getattr(value, names[1]))
    if kind == "ns":
        return int(value)
    seconds = float(value)
    if not math.isfinite(seconds):
        raise ValueError(f"the stamp is {seconds}")
    return round(seconds * 1e9)


# protobuf
def _proto_descriptor(name: str, data: bytes, where: str) -> Descriptor:
    try:
        fds = descriptor_pb2.FileDescriptorSet.FromString(data)
        pool = descriptor_pool.DescriptorPool()
        pending = list(fds.file)
        added: set[str] = set()
        names = {fd.name for fd in pending}
        while pending:
            # FileDescriptorSets list files in any order; add each after the files it imports
            ready = [fd for fd in pending if all(dep in added or dep not in names for dep in fd.dependency)]
            if not ready:
                raise ValueError("its files import each other in a circle")
            for fd in ready:
                pool.Add(fd)
                added.add(fd.name)
            pending = [fd for fd in pending if fd.name not in added]
        return pool.FindMessageTypeByName(name.lstrip("."))
    except Exception as exc:  # the protobuf runtime raises DecodeError, TypeError, KeyError or its own
        raise LogError(f"the protobuf schema {name!r} of {where} does not parse ({exc})") from None


def _proto_time_names(desc: Descriptor) -> tuple[str, str] | None:
    if desc.full_name == "google.protobuf.Duration" or desc.name.endswith("Duration"):
        return None
    kinds = []
    for f in desc.fields:
        integer = f.cpp_type in (FieldDescriptor.CPPTYPE_INT32, FieldDescriptor.CPPTYPE_INT64,
                                 FieldDescriptor.CPPTYPE_UINT32, FieldDescriptor.CPPTYPE_UINT64)  # fmt: skip
        kinds.append((f.name, "int64" if integer and not _proto_repeated(f) else "other"))
    return _time_names(kinds)


def _proto_repeated(f: FieldDescriptor) -> bool:
    return bool(f.is_repeated)


class _ProtoTypes:
    def __init__(self, desc: Descriptor) -> None:
        self.desc = desc

    def resolve(self, path: str, where: str) -> StampField:
        desc = self.desc
        parts = _split_path(path)
        for depth, part in enumerate(parts):
            f = desc.fields_by_name.get(part)
            if f is None:
                known = ", ".join(x.name for x in desc.fields) or "none"
                raise ConfigError(
                    f"--stamp {path}: {where}'s type {desc.full_name} has no field {part!r} (its fields: {known})"
                )
            last = depth == len(parts) - 1
            if f.message_type is not None and not _proto_repeated(f):
                if last:
                    names = _proto_time_names(f.message_type)
                    if names is None:
                        raise ConfigError(
                            f"--stamp {path}: on {where} it is a {f.message_type.full_name} message, not {_NOT_A_TIME}"
                        )
                    return StampField(path=path, kind="time", names=names)
                desc = f.message_type
                continue
            if not last:
                raise ConfigError(f"--stamp {path}: on {where}, {part!r} is not a message, so it has no fields")
            if not _proto_repeated(f) and f.cpp_type in (
                FieldDescriptor.CPPTYPE_INT32, FieldDescriptor.CPPTYPE_INT64,
                FieldDescriptor.CPPTYPE_UINT32, FieldDescriptor.CPPTYPE_UINT64,
            ):  # fmt: skip
                return StampField(path=path, kind="ns")
            if not _proto_repeated(f) and f.cpp_type in (FieldDescriptor.CPPTYPE_DOUBLE, FieldDescriptor.CPPTYPE_FLOAT):
                return StampField(path=path, kind="seconds")
            raise ConfigError(f"--stamp {path}: on {where} the field {part!r} is not {_NOT_A_TIME}")
        raise AssertionError("unreachable")

    def default(self) -> str | None:
        header = self.desc.fields_by_name.get("header")
        if header is not None and header.message_type is not None:
            stamp = header.message_type.fields_by_name.get("stamp")
            if stamp is not None and stamp.message_type is not None and _proto_time_names(stamp.message_type):
                return "header.stamp"
        for name in ("stamp", "timestamp"):
            f = self.desc.fields_by_name.get(name)
            if f is not None and f.message_type is not None and _proto_time_names(f.message_type):
                return name
        return None

    def decoder(self, stamp: StampField) -> Callable[[bytes], int]:
        parse = message_factory.GetMessageClass(self.desc).FromString
        parts, kind, names = stamp.path.split("."), stamp.kind, stamp.names

        def decode(payload: bytes) -> int:
            value: Any = parse(payload)
            for part in parts:
                value = getattr(value, part)
            return _stamp_value(value, kind, names)

        return decode


# json
def _json_time_names(value: Any) -> tuple[str, str] | None:
    if not isinstance(value, dict) or len(value) != 2:
        return None
    for names in _TIME_FIELDS:
        if all(isinstance(value.get(n), int) and not isinstance(value.get(n), bool) for n in names):
            return names
    return None


def _json_get(msg: Any, parts: Sequence[str]) -> Any:
    for part in parts:
        if not isinstance(msg, dict) or part not in msg:
            raise KeyError(part)
        msg = msg[part]
    return msg


def _json_stamp(path: str, first: Any, where: str) -> StampField:
    parts = _split_path(path)
    try:
        value = _json_get(first, parts)
    except KeyError as exc:
        raise ConfigError(f"--stamp {path}: the first message of {where} has no field {exc.args[0]!r}") from None
    names = _json_time_names(value)
    if names is not None:
        return StampField(path=path, kind="time", names=names)
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(f"--stamp {path}: on {where} it is {type(value).__name__}, not {_NOT_A_TIME}")
    return StampField(path=path, kind="ns" if isinstance(value, int) else "seconds")


def _json_default(first: Any) -> str | None:
    if isinstance(first, dict):
        header = first.get("header")
        if isinstance(header, dict) and _json_time_names(header.get("stamp")):
            return "header.stamp"
        for name in ("stamp", "timestamp"):
            if _json_time_names(first.get(name)):
                return name
    return None


def _json_decoder(stamp: StampField) -> Callable[[bytes], int]:
    parts, kind, names = stamp.path.split("."), stamp.kind, stamp.names

    def decode(payload: bytes) -> int:
        value = _json_get(json.loads(payload), parts)
        if kind == "time":
            return int(value[names[0]]) * 1_000_000_000 + int(value[names[1]])
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise TypeError(f"its {stamp.path} is {type(value).__name__}")
        return _stamp_value(value, kind, names)

    return decode


# --------------------------------------------------------------------------- one channel
@dataclass
class _Topic:
    """What is gathered for one topic."""

    name: str
    selected: bool
    schemas: list[str] = field(default_factory=list)
    encodings: list[str] = field(default_factory=list)
    messages: int = 0
    stamps: list[str] = field(default_factory=list)
    reason: str = ""
    g: list[IntArray] = field(default_factory=list)
    r: list[IntArray] = field(default_factory=list)
    decoded: int = 0


class _Handler:
    """One channel of one file: resolves its stamp on first use and extracts it from messages."""

    def __init__(self, topic: _Topic, where: str, file: str) -> None:
        self.topic, self.where, self.file = topic, where, file
        self.field: StampField | None = None
        self.decode: Callable[[bytes], int] | None = None
        self.base = 4  # bytes before the first field: CDR's encapsulation header (ROS 1: 0)
        self.encap: int | None = _ENCAP_CDR_LE
        self.pending_json: str | None = None  # a json topic resolves its stamp on its first message
        self.lenient = False  # a --stamp missing from this topic (not asked for by name) means: no stamp
        self.active = False

    def set_stamp(self, stamp: StampField | _NoStamp | None, decode: Callable[[bytes], int] | None) -> None:
        if isinstance(stamp, _NoStamp):
            if not self.topic.reason:
                self.topic.reason = stamp.reason
            return
        if stamp is None:
            return
        self.field, self.decode, self.active = stamp, decode, True
        if stamp.path not in self.topic.stamps:
            self.topic.stamps.append(stamp.path)

    def take(self, buf: NDArray[np.uint8], raw: bytes, offs: IntArray) -> None:
        """Messages whose records start at ``offs`` of ``buf`` (validated: opcode, channel, length in range)."""
        n = int(offs.size)
        self.topic.messages += n
        if self.pending_json is not None and n:
            self._resolve_json(raw, int(offs[0]))
        if not self.active or n == 0:
            return
        stamp = self.field
        assert stamp is not None
        if stamp.kind == "publish_time":
            self.topic.r.append(_read(buf, offs + 15, "<i8"))
            self.topic.g.append(_read(buf, offs + 23, "<i8"))
            return
        r = _read(buf, offs + 15, "<i8")
        g = np.zeros(n, dtype=np.int64)
        slow = np.ones(n, dtype=bool)
        if stamp.offset is not None:
            need = self.base + stamp.offset + sum(np.dtype(d).itemsize for d in stamp.dtypes)  # payload bytes
            fits = _read(buf, offs + 1, "<u8") >= 22 + need
            if self.encap is not None:
                fits &= _read(buf, np.minimum(offs + _MESSAGE_HEAD, buf.size - 2), "<u2") == self.encap
            fast = np.flatnonzero(fits)
            if fast.size:
                at = offs[fast] + (_MESSAGE_HEAD + self.base + stamp.offset)
                if stamp.kind == "time":
                    parts = _read(buf, at, np.dtype([("sec", stamp.dtypes[0]), ("nsec", stamp.dtypes[1])]))
                    g[fast] = parts["sec"].astype(np.int64) * 1_000_000_000 + parts["nsec"].astype(np.int64)
                elif stamp.kind == "ns":
                    g[fast] = _read(buf, at, stamp.dtypes[0]).astype(np.int64)
                else:
                    seconds = _read(buf, at, stamp.dtypes[0]).astype(np.float64)
                    bad = np.flatnonzero(~np.isfinite(seconds))
                    if bad.size:
                        self._fail(int(r[fast[bad[0]]]), f"has the stamp {seconds[bad[0]]}")
                    g[fast] = np.rint(seconds * 1e9).astype(np.int64)
                slow[fast] = False
        for i in np.flatnonzero(slow):
            g[i] = self._decode_one(raw, int(offs[i]), int(r[i]))
        self.topic.decoded += int(np.count_nonzero(slow))
        self.topic.g.append(g)
        self.topic.r.append(r)

    def _payload(self, raw: bytes, off: int) -> bytes:
        (length,) = struct.unpack_from("<Q", raw, off + 1)
        return raw[off + _MESSAGE_HEAD : off + 9 + length]

    def _decode_one(self, raw: bytes, off: int, log_time: int) -> int:
        assert self.decode is not None
        try:
            return self.decode(self._payload(raw, off))
        except Exception as exc:  # a decoder raises whatever its format's runtime raises
            self._fail(log_time, f"cannot be decoded ({str(exc).strip() or type(exc).__name__})")

    def _fail(self, log_time: int, why: str) -> NoReturn:
        stamp = self.field.path if self.field is not None else "stamp"
        raise LogError(f"{self.file}: the {self.where} message at log time {log_time} ns {why} (stamp {stamp})")

    def _resolve_json(self, raw: bytes, off: int) -> None:
        requested, self.pending_json = self.pending_json, None
        try:
            first = json.loads(self._payload(raw, off))
        except ValueError:
            raise LogError(f"{self.file}: the first {self.where} message is not JSON text") from None
        path = requested or _json_default(first)
        if path is None:
            self.set_stamp(_NoStamp("no header.stamp and no stamp field holding a time"), None)
            return
        try:
            stamp = _json_stamp(path, first, self.where)
        except ConfigError as exc:
            if not (self.lenient and "has no field" in str(exc)):
                raise
            self.set_stamp(_NoStamp(str(exc).removeprefix(f"--stamp {path}: ")), None)
            return
        self.set_stamp(stamp, _json_decoder(stamp))


def _read(buf: NDArray[np.uint8], pos: IntArray, dtype: str | np.dtype[Any]) -> NDArray[Any]:
    """The value of type ``dtype`` at each byte position ``pos`` of ``buf`` (unaligned; one gather)."""
    dt = np.dtype(dtype)
    every = np.ndarray(shape=(buf.size - dt.itemsize + 1,), dtype=dt, buffer=buf, strides=(1,))
    return every[pos]


# --------------------------------------------------------------------------- the records of one file
@dataclass(frozen=True)
class _SchemaRec:
    name: str
    encoding: str
    data: bytes


@dataclass(frozen=True)
class _ChannelRec:
    topic: str
    schema_id: int
    encoding: str


def _string(data: bytes, pos: int) -> tuple[str, int]:
    (n,) = struct.unpack_from("<I", data, pos)
    end = pos + 4 + n
    if end > len(data):
        raise ValueError("a string runs past its record")
    return data[pos + 4 : end].decode("utf-8", errors="replace"), end


def _parse_schema(body: bytes) -> tuple[int, _SchemaRec]:
    (sid,) = struct.unpack_from("<H", body, 0)
    name, pos = _string(body, 2)
    encoding, pos = _string(body, pos)
    (n,) = struct.unpack_from("<I", body, pos)
    if pos + 4 + n > len(body):
        raise ValueError("its data runs past the record")
    return sid, _SchemaRec(name, encoding, body[pos + 4 : pos + 4 + n])


def _parse_channel(body: bytes) -> tuple[int, _ChannelRec]:
    cid, sid = struct.unpack_from("<HH", body, 0)
    topic, pos = _string(body, 4)
    encoding, _ = _string(body, pos)
    return cid, _ChannelRec(topic, sid, encoding)


def _decompress(data: bytes, compression: str, size: int, crc: int, where: str) -> bytes:
    """A chunk's records (on a worker thread: zstandard, lz4 and zlib release the GIL); ``crc`` 0: unchecked."""
    try:
        if compression == "zstd":
            raw: bytes = zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
        elif compression == "lz4":
            raw = lz4.frame.decompress(data)
        else:
            raw = data
    except (zstandard.ZstdError, RuntimeError, ValueError, MemoryError) as exc:
        raise LogError(f"{where} cannot be decompressed ({compression}: {exc})") from None
    if len(raw) != size:
        raise LogError(f"{where} decompresses to {len(raw):,} bytes, but its header says {size:,}")
    if crc != 0 and zlib.crc32(raw) != crc:
        raise LogError(f"{where} fails its CRC check; the file is damaged")
    return raw


def _looks_like(head: bytes) -> str:
    if head.startswith(b"RRF"):
        return "; it is a Rerun recording (.rrd)"
    if head.lstrip()[:1] in (b"{", b"["):
        return "; it looks like JSON text"
    if head.startswith(b"SQLite format"):
        return "; it is an SQLite database (a rosbag2 .db3 bag: convert it with `ros2 bag convert` or rosbags-convert)"
    if head.startswith(b"#ROSBAG"):
        return "; it is a ROS 1 bag (convert it to MCAP with `mcap convert`)"
    return ""


class _Reader:
    """One pass over the files of a recording."""

    def __init__(
        self, topics: Sequence[str] | None, stamp: str | None, validate_crc: bool, pool: ThreadPoolExecutor
    ) -> None:
        self.wanted = None if topics is None else list(dict.fromkeys(topics))
        self.stamp = stamp
        self.validate_crc = validate_crc
        self.topics: dict[str, _Topic] = {}
        self.types: dict[tuple[str, str, bytes], _RosTypes | _ProtoTypes] = {}
        self.warnings: list[str] = []
        self.chunks = 0
        self._pool = pool
        self._queue: deque[tuple[Future[bytes], list[tuple[int, int]], str]] = deque()

    # one file
    def read_file(self, path: Path) -> None:
        try:
            fh = path.open("rb")
        except OSError as exc:
            raise LogError(f"cannot open {path}: {exc.strerror or exc}") from None
        with fh:
            size = os.fstat(fh.fileno()).st_size
            if size == 0:
                raise LogError(f"{path} is empty, not an MCAP file")
            head = fh.read(len(MAGIC))
            if head != MAGIC:
                raise LogError(f"{path} is not an MCAP file (bad magic {head!r}{_looks_like(head)})")
            with mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as mm:
                self._scan(path, mm, size)

    def _scan(self, path: Path, mm: mmap.mmap, size: int) -> None:
        schemas: dict[int, _SchemaRec] = {}
        channels: dict[int, _ChannelRec] = {}
        handlers: dict[int, _Handler] = {}
        state = (path, schemas, channels, handlers)
        pos = len(MAGIC)
        pending: tuple[int, int, int] | None = None  # a chunk (start, body, end) waiting for its indexes
        indexes: list[tuple[int, int]] = []  # its MessageIndex records (body, end)
        loose: list[int] = []  # messages outside chunks
        in_data = True
        complete = False
        chunks_before = self.chunks
        while True:
            if pos + 9 > size:
                break
            op = mm[pos]
            (length,) = struct.unpack_from("<Q", mm, pos + 1)
            body, end = pos + 9, pos + 9 + length
            if end > size:
                break
            if op == _OP_MESSAGE_INDEX and pending is not None:
                indexes.append((body, end))
                pos = end
                continue
            if pending is not None:
                self._chunk(state, mm, pending, indexes)
                pending, indexes = None, []
            if op == _OP_CHUNK:
                pending = (pos, body, end)
            elif op == _OP_MESSAGE and in_data:
                if not loose:
                    self._drain(state, mm)  # the chunks before it first: file order
                loose.append(pos)
                if len(loose) >= _LOOSE_BATCH:
                    self._loose(state, mm, loose)
                    loose = []
            elif op in (_OP_SCHEMA, _OP_CHANNEL):
                if loose:
                    self._loose(state, mm, loose)  # a message before a new channel keeps its place
                    loose = []
                self._record(state, op, mm[body:end], pos)
            elif op == _OP_DATA_END:
                in_data = False
            elif op == _OP_FOOTER:
                complete = True
                break
            pos = end
        if pending is not None:
            self._chunk(state, mm, pending, indexes)
        self._drain(state, mm)
        if loose:
            self._loose(state, mm, loose)
        if not complete:
            chunks = self.chunks - chunks_before
            what = f"{chunks:,} whole chunk{'s' * (chunks != 1)}" if chunks else "its whole records"
            cut = f"is truncated at byte {pos:,} of {size:,}" if pos < size else "ends without a footer"
            self.warnings.append(f"{path} {cut} (a recording cut short): read to its last whole chunk, {what}")

    def _record(self, state: _State, op: int, body: bytes, pos: int) -> None:
        path, schemas, channels, _ = state
        try:
            if op == _OP_SCHEMA:
                sid, s = _parse_schema(body)
                schemas[sid] = s
            else:
                cid, c = _parse_channel(body)
                channels[cid] = c
        except (struct.error, ValueError) as exc:
            what = "schema" if op == _OP_SCHEMA else "channel"
            raise LogError(f"{path}: the {what} record at byte {pos:,} is malformed ({exc})") from None

    # chunks
    def _chunk(self, state: _State, mm: mmap.mmap, where: tuple[int, int, int], indexes: list[tuple[int, int]]) -> None:
        """Queue a chunk: decompressed and checked on the pool, handed out in file order a few chunks behind."""
        path = state[0]
        start, body, end = where
        self.chunks += 1
        label = f"the chunk at byte {start:,}"
        try:
            _, _, usize, crc = struct.unpack_from("<QQQI", mm, body)
            compression, p = _string(mm[body + 28 : min(end, body + 28 + 4 + 256)], 0)
            p += body + 28
            (clen,) = struct.unpack_from("<Q", mm, p)
        except (struct.error, ValueError):
            raise LogError(f"{path}: {label} is malformed (its header runs past the record)") from None
        if p + 8 + clen > end or usize > _MAX_UNCOMPRESSED_CHUNK:
            raise LogError(f"{path}: {label} is malformed (its sizes do not fit the record)")
        if compression not in ("zstd", "lz4", ""):
            raise LogError(f"{path}: {label} uses the compression {compression!r}; zstd, lz4 and none are read")
        data = mm[p + 8 : p + 8 + clen]
        job = self._pool.submit(
            _decompress, data, compression, usize, crc if self.validate_crc else 0, f"{path}: {label}"
        )
        self._queue.append((job, indexes, label))
        while len(self._queue) > _AHEAD:
            self._drain_one(state, mm)

    def _drain_one(self, state: _State, mm: mmap.mmap) -> None:
        job, indexes, label = self._queue.popleft()
        raw = job.result()
        self._messages(state, raw, self._chunk_offsets(state, raw, mm, indexes, label), label)

    def _drain(self, state: _State, mm: mmap.mmap) -> None:
        while self._queue:
            self._drain_one(state, mm)

    def _chunk_offsets(
        self, state: _State, raw: bytes, mm: mmap.mmap, indexes: list[tuple[int, int]], label: str
    ) -> IntArray:
        """Offsets of every message record in a chunk: its indexes, and a walk of what they leave out."""
        size = len(raw)
        buf = np.frombuffer(raw, dtype=np.uint8)
        parts = []
        for body, end in indexes:
            if end - body < 6:
                continue
            (n,) = struct.unpack_from("<I", mm, body + 2)
            n = min(n, end - body - 6) // 16
            if n:
                pairs = np.frombuffer(mm[body + 6 : body + 6 + 16 * n], dtype="<u8").reshape(n, 2)
                parts.append(pairs[:, 1].astype(np.int64))
        if parts:
            offs = np.sort(np.concatenate(parts))
            ok = bool(offs.size) and int(offs[0]) >= 0 and int(offs[-1]) + _MESSAGE_HEAD <= size
            if ok:
                lengths = _read(buf, offs + 1, "<u8").astype(np.int64)
                ends = offs + 9 + lengths
                ok = bool(np.all(buf[offs] == _OP_MESSAGE) and np.all(lengths >= 22) and int(ends.max()) <= size)
                ok = ok and bool(np.all(offs[1:] >= ends[:-1]))
            if ok:
                gaps = np.flatnonzero(offs[1:] > ends[:-1])
                starts = [0, *(int(ends[i]) for i in gaps), int(ends[-1])]
                stops = [int(offs[0]), *(int(offs[i + 1]) for i in gaps), size]
                extra: list[int] = []
                for a, b in zip(starts, stops, strict=True):
                    if a < b:
                        extra.extend(self._walk(state, raw, a, b, label))
                if extra:
                    offs = np.sort(np.concatenate([offs, np.asarray(extra, dtype=np.int64)]))
                return offs
        return np.asarray(self._walk(state, raw, 0, size, label), dtype=np.int64)

    def _walk(self, state: _State, raw: bytes, a: int, b: int, label: str) -> list[int]:
        """Walk the records in raw[a:b]: register schemas and channels, return the message offsets."""
        out = []
        pos = a
        while pos < b:
            if pos + 9 > b:
                raise LogError(f"{state[0]}: {label} holds a malformed record at its byte {pos:,}")
            op = raw[pos]
            (length,) = struct.unpack_from("<Q", raw, pos + 1)
            end = pos + 9 + length
            if end > b:
                raise LogError(f"{state[0]}: {label} holds a record at its byte {pos:,} that runs past its end")
            if op == _OP_MESSAGE:
                if length < 22:
                    raise LogError(f"{state[0]}: {label} holds a message record of {length} bytes at its byte {pos:,}")
                out.append(pos)
            elif op in (_OP_SCHEMA, _OP_CHANNEL):
                self._record(state, op, raw[pos + 9 : end], pos)
            pos = end
        return out

    def _loose(self, state: _State, mm: mmap.mmap, loose: list[int]) -> None:
        """Messages outside chunks (an unchunked file): copy their span and handle it like a chunk."""
        lo = loose[0]
        (length,) = struct.unpack_from("<Q", mm, loose[-1] + 1)
        raw = mm[lo : loose[-1] + 9 + length]
        offs = np.asarray(loose, dtype=np.int64) - lo
        for off in loose:
            (length,) = struct.unpack_from("<Q", mm, off + 1)
            if length < 22:
                raise LogError(f"{state[0]}: the message record at byte {off:,} is {length} bytes, too short")
        self._messages(state, raw, offs, "the messages outside chunks")

    def _messages(self, state: _State, raw: bytes, offs: IntArray, label: str) -> None:
        """Hand the message records at ``offs`` of ``raw`` to their channels' handlers."""
        if offs.size == 0:
            return
        buf = np.frombuffer(raw, dtype=np.uint8)
        cids = _read(buf, offs + 9, "<u2")
        order = np.argsort(cids, kind="stable")
        ids, first = np.unique(cids[order], return_index=True)
        bounds = [*first.tolist(), int(offs.size)]
        for k, cid in enumerate(ids.tolist()):
            handler = self._handler(state, int(cid))
            sel = offs[order[bounds[k] : bounds[k + 1]]]
            if handler is None:
                self.warnings.append(
                    f"{state[0]}: {sel.size:,} message(s) in {label} are on channel {cid}, which no record defines"
                )
                continue
            handler.take(buf, raw, sel)

    # channels
    def _handler(self, state: _State, cid: int) -> _Handler | None:
        path, schemas, channels, handlers = state
        handler = handlers.get(cid)
        if handler is not None:
            return handler
        channel = channels.get(cid)
        if channel is None:
            return None
        topic = self.topics.get(channel.topic)
        if topic is None:
            selected = self.wanted is None or channel.topic in self.wanted
            topic = self.topics[channel.topic] = _Topic(channel.topic, selected)
        schema = schemas.get(channel.schema_id)
        name = schema.name if schema is not None else ""
        if name not in topic.schemas:
            topic.schemas.append(name)
        if channel.encoding not in topic.encodings:
            topic.encodings.append(channel.encoding)
        handler = handlers[cid] = _Handler(topic, channel.topic, str(path))
        if topic.selected:
            self._resolve(handler, channel, schema)
        return handler

    def _resolve(self, handler: _Handler, channel: _ChannelRec, schema: _SchemaRec | None) -> None:
        explicit = self.wanted is not None  # a topic asked for by name must have the stamp asked for
        where = channel.topic
        if self.stamp == PUBLISH_TIME:
            handler.set_stamp(StampField(path=PUBLISH_TIME, kind="publish_time"), None)
            return
        enc = channel.encoding
        if enc == "json":
            handler.pending_json = self.stamp or ""
            handler.lenient = self.stamp is not None and not explicit
            return
        if channel.schema_id != 0 and schema is None:
            raise LogError(
                f"{handler.file}: the channel of {where} refers to schema {channel.schema_id}, which is not defined"
            )
        if schema is None:
            handler.set_stamp(_NoStamp(f"its {enc or 'unnamed'} messages have no schema"), None)
            return
        types = self._types(enc, schema, where)
        if types is None:
            handler.set_stamp(
                _NoStamp(f"no decoder for {enc} messages with {schema.encoding or 'no'} schemas (publish_time works)"),
                None,
            )
            return
        if isinstance(types, _RosTypes) and types.ros1:
            handler.base, handler.encap = 0, None
        path = self.stamp or types.default()
        if path is None:
            handler.set_stamp(_NoStamp("no std_msgs/Header and no Time field named stamp"), None)
            return
        try:
            stamp = types.resolve(path, where)
        except ConfigError as exc:
            if self.stamp is None or explicit or "has no field" not in str(exc):
                raise
            handler.set_stamp(_NoStamp(str(exc).removeprefix(f"--stamp {path}: ")), None)
            return
        handler.set_stamp(stamp, types.decoder(stamp))

    def _types(self, enc: str, schema: _SchemaRec, where: str) -> _RosTypes | _ProtoTypes | None:
        key = (enc, schema.encoding, schema.data)
        types = self.types.get(key)
        if types is not None:
            return types
        if schema.encoding in _ROS_ENCODINGS.get(enc, ()):
            try:
                text = schema.data.decode("utf-8")
            except UnicodeDecodeError:
                raise LogError(f"the {schema.encoding} schema {schema.name!r} of {where} is not UTF-8 text") from None
            types = _ros_types(schema.name, schema.encoding, text, where)
        elif enc == "protobuf" and schema.encoding == "protobuf":
            types = _ProtoTypes(_proto_descriptor(schema.name, schema.data, where))
        else:
            return None
        self.types[key] = types
        return types

    def result(self, paths: tuple[Path, ...]) -> Recording:
        if self.wanted is not None:
            missing = [t for t in self.wanted if t not in self.topics]
            if missing:
                known = ", ".join(sorted(self.topics)) or "none"
                raise ConfigError(f"no topic {missing[0]} in {_name(paths)} (its topics: {known})")
        if self.stamp is not None and self.stamp != PUBLISH_TIME:
            if not any(t.stamps for t in self.topics.values() if t.selected):
                reasons = [t.reason for t in self.topics.values() if t.selected and t.reason]
                why = f" ({reasons[0]})" if reasons else ""
                raise ConfigError(f"--stamp {self.stamp}: no topic of {_name(paths)} has that field{why}")
        out = []
        for t in self.topics.values():
            has = bool(t.stamps)
            g = np.concatenate(t.g) if t.g else np.zeros(0, dtype=np.int64)
            r = np.concatenate(t.r) if t.r else np.zeros(0, dtype=np.int64)
            reason = "" if has else (t.reason or ("not selected" if not t.selected else "no messages"))
            out.append(
                TopicStamps(
                    topic=t.name,
                    schema=", ".join(s for s in t.schemas if s) or "(no schema)",
                    encoding=", ".join(t.encodings),
                    messages=t.messages,
                    stamp=" / ".join(t.stamps) if has else None,
                    reason=reason,
                    generation_ns=g,
                    reception_ns=r,
                    decoded=t.decoded,
                )
            )
        return Recording(paths=paths, topics=tuple(out), warnings=tuple(self.warnings), chunks=self.chunks)


_State = tuple[Path, dict[int, _SchemaRec], dict[int, _ChannelRec], dict[int, _Handler]]


def _name(paths: tuple[Path, ...]) -> str:
    return str(paths[0]) if len(paths) == 1 else f"{paths[0]} (and {len(paths) - 1} more)"


def _natural(path: Path) -> list[Any]:
    return [int(s) if s.isdigit() else s for s in re.split(r"(\d+)", path.name)]


def recording_files(paths: Iterable[str | os.PathLike[str]]) -> tuple[Path, ...]:
    """The files of a recording: each path, a rosbag2 directory's ``.mcap`` files in their numbered order."""
    out: list[Path] = []
    for p in paths:
        path = Path(p)
        if path.is_dir():
            files = sorted((f for f in path.iterdir() if f.suffix == ".mcap" and f.is_file()), key=_natural)
            if not files:
                raise LogError(f"{path} is a directory without .mcap files")
            out.extend(files)
        else:
            out.append(path)
    if not out:
        raise ConfigError("no log given")
    return tuple(out)


def read_stamps(
    paths: str | os.PathLike[str] | Sequence[str | os.PathLike[str]],
    *,
    topics: Sequence[str] | None = None,
    stamp: str | None = None,
    validate_crc: bool = True,
) -> Recording:
    """Read a recording's topics and, for each selected topic with a stamp, its (g_i, r_i) in file order.

    Parameters
    ----------
    paths : path or sequence of paths
        MCAP files of one recording (a split bag), or rosbag2 directories.
    topics : sequence of str, optional
        The topics to read (default: every topic; those without a stamp are listed as such). A
        topic named here that the recording lacks, or on which ``stamp`` does not resolve, is a
        :class:`~aoi_trace.errors.ConfigError`.
    stamp : str, optional
        A field path (``header.stamp``) or ``publish_time``; default: see the module docstring.
    validate_crc : bool
        Check each chunk's CRC where the writer stored one.
    """
    if isinstance(paths, str | os.PathLike):
        paths = [paths]
    files = recording_files(paths)
    if stamp is not None and stamp != PUBLISH_TIME:
        _split_path(stamp)
    with ThreadPoolExecutor(max_workers=_WORKERS, thread_name_prefix="aoi-stamps") as pool:
        reader = _Reader(topics, stamp, validate_crc, pool)
        for f in files:
            reader.read_file(f)
    return reader.result(files)


__all__ = ["PUBLISH_TIME", "Recording", "StampField", "TopicStamps", "read_stamps", "recording_files"]
