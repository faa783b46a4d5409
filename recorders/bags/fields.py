"""MCAP → read: where a message's stamp is — the path rules, a stamp's value, protobuf's and JSON's stamps.

A stamp is named by its field path (``header.stamp``, ``stamp``, ``info.stamp``, any nested
path) and is a ``builtin_interfaces/Time`` (``sec``, ``nanosec``; any message of two such integer
fields, and protobuf's ``google.protobuf.Timestamp``), an integer of nanoseconds or a floating
number of seconds; or ``publish_time``, the MCAP record's publish time. A :class:`StampField` says
where one channel's stamp is and how it reads; :class:`NoStamp` why a channel has none.

This module holds what every message encoding shares, and the two encodings decoded without a
type system: ``protobuf`` through the schema's ``FileDescriptorSet`` (:class:`ProtoTypes`), ``json``
by the path in each message (:func:`json_stamp`). ROS messages are :mod:`.ros`'s.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Literal

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from google.protobuf.descriptor import Descriptor, FieldDescriptor

from aoi_trace.errors import ConfigError, LogError

StampKind = Literal["time", "ns", "seconds", "publish_time"]
#: Decodes one payload to its stamp in nanoseconds (raises whatever the format's runtime raises).
StampDecoder = Callable[[bytes], int]

PUBLISH_TIME = "publish_time"
TIME_FIELDS = (("sec", "nanosec"), ("sec", "nsec"), ("secs", "nsecs"), ("seconds", "nanos"))
NOT_A_TIME = "a builtin_interfaces/Time, an integer of nanoseconds or a float of seconds"

_PROTO_INTEGERS = (
    FieldDescriptor.CPPTYPE_INT32, FieldDescriptor.CPPTYPE_INT64,
    FieldDescriptor.CPPTYPE_UINT32, FieldDescriptor.CPPTYPE_UINT64,
)  # fmt: skip
_PROTO_FLOATS = (FieldDescriptor.CPPTYPE_DOUBLE, FieldDescriptor.CPPTYPE_FLOAT)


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
class NoStamp:
    """Why a channel has no stamp (listed with its topic)."""

    reason: str


def split_path(path: str) -> list[str]:
    """The parts of a stamp's field path; ConfigError when it is not one."""
    parts = path.split(".")
    if not path or any(not p for p in parts):
        raise ConfigError(f"--stamp {path!r} is not a field path such as header.stamp (or publish_time)")
    return parts


def time_names(fields: Sequence[tuple[str, str]], integers: frozenset[str]) -> tuple[str, str] | None:
    """The (seconds, nanoseconds) names of a Time-like type of two integer fields, else None.

    ``fields`` are (name, type name) pairs, ``integers`` the type names that are integers.
    """
    if len(fields) != 2:
        return None
    names = (fields[0][0], fields[1][0])
    if names in TIME_FIELDS and all(kind in integers for _, kind in fields):
        return names
    return None


def stamp_value(value: Any, kind: StampKind, names: tuple[str, ...]) -> int:
    """A decoded stamp in nanoseconds: a Time's two fields, an integer of ns, a float of seconds."""
    if kind == "time":
        return int(getattr(value, names[0])) * 1_000_000_000 + int(getattr(value, names[1]))
    if kind == "ns":
        return int(value)
    seconds = float(value)
    if not math.isfinite(seconds):
        raise ValueError(f"the stamp is {seconds}")
    return round(seconds * 1e9)


def attribute_decoder(parse: Callable[[bytes], Any], stamp: StampField) -> StampDecoder:
    """A decoder that parses a payload and follows the stamp's path through its attributes."""
    parts, kind, names = stamp.path.split("."), stamp.kind, stamp.names

    def decode(payload: bytes) -> int:
        value: Any = parse(payload)
        for part in parts:
            value = getattr(value, part)
        return stamp_value(value, kind, names)

    return decode


# --------------------------------------------------------------------------- protobuf
def proto_descriptor(name: str, data: bytes, where: str) -> Descriptor:
    """The message descriptor named by a protobuf schema, from its ``FileDescriptorSet``."""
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


def _proto_repeated(f: FieldDescriptor) -> bool:
    return bool(f.is_repeated)


def _proto_time_names(desc: Descriptor) -> tuple[str, str] | None:
    if desc.full_name == "google.protobuf.Duration" or desc.name.endswith("Duration"):
        return None
    kinds = []
    for f in desc.fields:
        integer = f.cpp_type in _PROTO_INTEGERS
        kinds.append((f.name, "int64" if integer and not _proto_repeated(f) else "other"))
    return time_names(kinds, frozenset({"int64"}))


class ProtoTypes:
    """The message type of one protobuf schema: its stamp fields and per-message decoder."""

    def __init__(self, desc: Descriptor) -> None:
        self.desc = desc

    def resolve(self, path: str, where: str) -> StampField:
        desc = self.desc
        parts = split_path(path)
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
                            f"--stamp {path}: on {where} it is a {f.message_type.full_name} message, not {NOT_A_TIME}"
                        )
                    return StampField(path=path, kind="time", names=names)
                desc = f.message_type
                continue
            if not last:
                raise ConfigError(f"--stamp {path}: on {where}, {part!r} is not a message, so it has no fields")
            if not _proto_repeated(f) and f.cpp_type in _PROTO_INTEGERS:
                return StampField(path=path, kind="ns")
            if not _proto_repeated(f) and f.cpp_type in _PROTO_FLOATS:
                return StampField(path=path, kind="seconds")
            raise ConfigError(f"--stamp {path}: on {where} the field {part!r} is not {NOT_A_TIME}")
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

    def decoder(self, stamp: StampField) -> StampDecoder:
        return attribute_decoder(message_factory.GetMessageClass(self.desc).FromString, stamp)


# --------------------------------------------------------------------------- json
def _json_time_names(value: Any) -> tuple[str, str] | None:
    if not isinstance(value, dict) or len(value) != 2:
        return None
    for names in TIME_FIELDS:
        if all(isinstance(value.get(n), int) and not isinstance(value.get(n), bool) for n in names):
            return names
    return None


def _json_get(msg: Any, parts: Sequence[str]) -> Any:
    for part in parts:
        if not isinstance(msg, dict) or part not in msg:
            raise KeyError(part)
        msg = msg[part]
    return msg


def json_stamp(path: str, first: Any, where: str) -> StampField:
    """The stamp at ``path`` of a JSON topic, judged by its first message (``first``, parsed)."""
    parts = split_path(path)
    try:
        value = _json_get(first, parts)
    except KeyError as exc:
        raise ConfigError(f"--stamp {path}: the first message of {where} has no field {exc.args[0]!r}") from None
    names = _json_time_names(value)
    if names is not None:
        return StampField(path=path, kind="time", names=names)
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(f"--stamp {path}: on {where} it is {type(value).__name__}, not {NOT_A_TIME}")
    return StampField(path=path, kind="ns" if isinstance(value, int) else "seconds")


def json_default(first: Any) -> str | None:
    """The default stamp of a JSON topic, judged by its first message: header.stamp, stamp, timestamp."""
    if isinstance(first, dict):
        header = first.get("header")
        if isinstance(header, dict) and _json_time_names(header.get("stamp")):
            return "header.stamp"
        for name in ("stamp", "timestamp"):
            if _json_time_names(first.get(name)):
                return name
    return None


def json_decoder(stamp: StampField) -> StampDecoder:
    """The per-message decoder of a JSON topic's stamp."""
    parts, kind, names = stamp.path.split("."), stamp.kind, stamp.names

    def decode(payload: bytes) -> int:
        value = _json_get(json.loads(payload), parts)
        if kind == "time":
            return int(value[names[0]]) * 1_000_000_000 + int(value[names[1]])
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise TypeError(f"its {stamp.path} is {type(value).__name__}")
        return stamp_value(value, kind, names)

    return decode


__all__ = [
    "NOT_A_TIME",
    "PUBLISH_TIME",
    "TIME_FIELDS",
    "NoStamp",
    "ProtoTypes",
    "StampDecoder",
    "StampField",
    "StampKind",
    "attribute_decoder",
    "json_decoder",
    "json_default",
    "json_stamp",
    "proto_descriptor",
    "split_path",
    "stamp_value",
    "time_names",
]
