"""MCAP → read: ROS 2 (``cdr``) and ROS 1 messages by their schemas, through rosbags' type system.

:func:`ros_types` parses a ``ros2msg``, ``ros2idl`` or ``ros1msg`` schema (the schema text defines
every type; what it leaves out comes from rosbags' latest ROS 2 definitions) into
:class:`RosTypes`, which finds a stamp's field by its path, its byte offset when every field
before it has a fixed size (CDR's alignment rules; ROS 1 has no encapsulation header and no
alignment), the default stamp, and the per-message decoder the fast path falls back to.

Why rosbags (and not Foxglove's mcap-ros2-support)
--------------------------------------------------
Decoding each payload of a custom type and reading its ``header.stamp``, rosbags
(``Typestore.deserialize_cdr``) was faster than mcap-ros2-support (its ``DecoderFactory``): the
figures are in docs/performance.md, and ``benchmarks/bench_age.py --libraries`` measures them
again. rosbags also parses ``ros2idl`` schemas
(which rosbag2 writes for IDL-defined types; mcap-ros2-support reads only ``ros2msg``) and ROS 1
messages, ships its own typed rosbag2 writer (which the tests use), and type-checks under mypy
--strict.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, cast

import numpy as np

from aoi_trace.errors import ConfigError, LogError

from .fields import NOT_A_TIME, StampDecoder, StampField, StampKind, attribute_decoder, split_path, time_names

if TYPE_CHECKING:
    from rosbags.interfaces.typing import FieldDesc, Typesdict
    from rosbags.typesys.store import Typestore

#: The schema encodings of each ROS message encoding.
ROS_ENCODINGS = {"cdr": ("ros2msg", "ros2idl"), "ros1": ("ros1msg",)}
HEADER_TYPE = "std_msgs/msg/Header"

_SIZES = {
    "bool": 1, "byte": 1, "char": 1, "int8": 1, "uint8": 1, "int16": 2, "uint16": 2,
    "int32": 4, "uint32": 4, "float32": 4, "int64": 8, "uint64": 8, "float64": 8,
}  # fmt: skip
_INTEGERS = frozenset({"int8", "uint8", "int16", "uint16", "int32", "uint32", "int64", "uint64", "byte", "char"})
_FLOATS = frozenset({"float32", "float64"})
_DTYPES = {
    "int8": "i1", "uint8": "u1", "byte": "u1", "char": "u1", "int16": "<i2", "uint16": "<u2", "int32": "<i4",
    "uint32": "<u4", "int64": "<i8", "uint64": "<u8", "float32": "<f4", "float64": "<f8",
}  # fmt: skip
# rosbags' Nodetype: the first item of a field description
_BASE, _NAME, _ARRAY = 1, 2, 3
_MAX_ARRAY = 4096  # fixed-length arrays walked for the offset of what follows them


def _align(pos: int, size: int, aligned: bool) -> int:
    return (pos + size - 1) // size * size if aligned else pos


class RosTypes:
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
            if int(desc[0]) != _BASE:
                return None
            out.append((name, str(desc[1][0])))
        return out

    def time_names(self, typename: str) -> tuple[str, str] | None:
        if typename.endswith("/Duration"):
            return None
        base = self._base_fields(typename)
        return None if base is None else time_names(base, _INTEGERS)

    def advance(self, desc: FieldDesc, pos: int | None) -> int | None:
        """The position after a field that starts at ``pos`` (None: not a fixed size)."""
        if pos is None:
            return None
        kind = int(desc[0])
        if kind == _BASE:
            size = _SIZES.get(str(desc[1][0]))
            if size is None:
                return None  # strings
            return _align(pos, size, self.aligned) + size
        if kind == _NAME:
            fields = self.fields(str(desc[1]))
            if not fields:
                return None
            for _, sub in fields:
                pos = self.advance(sub, pos)
                if pos is None:
                    return None
            return pos
        if kind == _ARRAY:  # of a fixed length
            sub, count = cast(Any, desc)[1]
            for _ in range(min(int(count), _MAX_ARRAY)):
                pos = self.advance(sub, pos)
                if pos is None:
                    return None
            return pos if int(count) <= _MAX_ARRAY else None
        return None  # SEQUENCE

    def describe(self, desc: FieldDesc) -> str:
        kind = int(desc[0])
        if kind == _BASE:
            return f"a {desc[1][0]}"
        if kind == _NAME:
            return f"a {desc[1]} message"
        return "an array" if kind == _ARRAY else "a sequence"

    def resolve(self, path: str, where: str) -> StampField:
        """The stamp at ``path``; ConfigError when it does not exist or is not a time."""
        parts = split_path(path)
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
            if int(desc[0]) == _NAME:
                sub = str(desc[1])
                if last:
                    names = self.time_names(sub)
                    if names is None:
                        raise ConfigError(f"--stamp {path}: on {where} it is a {sub} message, not {NOT_A_TIME}")
                    kinds = dict(self._base_fields(sub) or [])
                    return self._field(path, "time", pos, (_DTYPES[kinds[names[0]]], _DTYPES[kinds[names[1]]]), names)
                typename = sub
                continue
            if not last:
                raise ConfigError(f"--stamp {path}: on {where}, {part!r} is {self.describe(desc)}, which has no fields")
            if int(desc[0]) == _BASE:
                base = str(desc[1][0])
                if base in _INTEGERS:
                    return self._field(path, "ns", pos, (_DTYPES[base],))
                if base in _FLOATS:
                    return self._field(path, "seconds", pos, (_DTYPES[base],))
            raise ConfigError(f"--stamp {path}: on {where} it is {self.describe(desc)}, not {NOT_A_TIME}")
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
        """``header.stamp`` after a std_msgs/Header, else a top-level Time named stamp (or timestamp)."""
        for name, desc in self.fields(self.typename):
            if int(desc[0]) == _NAME and str(desc[1]) == HEADER_TYPE:
                return f"{name}.stamp"
        for name, desc in self.fields(self.typename):
            if name in ("stamp", "timestamp") and int(desc[0]) == _NAME and self.time_names(str(desc[1])):
                return name
        return None

    def decoder(self, stamp: StampField) -> StampDecoder:
        """Decodes a whole message by rosbags and reads its stamp (the fast path's fallback)."""
        if self._store is None:
            self._store = _typestore(self.types)
        store, typename = self._store, self.typename
        deserialize = store.deserialize_ros1 if self.ros1 else store.deserialize_cdr
        return attribute_decoder(lambda payload: deserialize(payload, typename), stamp)


def _typestore(types: Typesdict) -> Typestore:
    # rosbags' type system is slow to import (docs/performance.md); only ROS bags need it
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.EMPTY)
    store.register(types)
    return store


def _referenced(types: Typesdict) -> set[str]:
    out: set[str] = set()
    for _, fields in types.values():
        for _, desc in fields:
            kind = int(desc[0])
            if kind == _NAME:
                out.add(str(desc[1]))
            elif kind in (_ARRAY, 4):  # arrays and sequences
                sub = cast(Any, desc)[1][0]
                if int(sub[0]) == _NAME:
                    out.add(str(sub[1]))
    return out


def _normalize(name: str) -> str:
    """``pkg/Type`` (ROS 1) → ``pkg/msg/Type``, as rosbags names types."""
    parts = name.split("/")
    return f"{parts[0]}/msg/{parts[1]}" if len(parts) == 2 else name


def ros_types(name: str, encoding: str, text: str, where: str) -> RosTypes:
    """Parse a ``ros2msg``, ``ros2idl`` or ``ros1msg`` schema (and what it depends on); LogError if it does not."""
    # rosbags' type system is slow to import (docs/performance.md); only ROS bags need it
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
    return RosTypes(typename, types, ros1=encoding == "ros1msg")


__all__ = ["HEADER_TYPE", "ROS_ENCODINGS", "RosTypes", "ros_types"]
