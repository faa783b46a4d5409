"""MCAP → read: messages of any writer decoded by their schema into the topic contract's columns.

The general path's decoding, one :class:`Decoder` per channel: protobuf messages by the class
that ``mcap_protobuf``'s ``DecoderFactory`` builds from the schema's ``FileDescriptorSet`` (so any
integer or floating field types), ``json`` messages by field name. The schema is checked against
the contract before any message is decoded: every field there, numeric, a vector only where the
contract has one.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from typing import Any

import numpy as np
from google.protobuf import descriptor_pb2
from google.protobuf.descriptor import FieldDescriptor
from google.protobuf.message import DecodeError
from mcap.records import Channel, Schema
from mcap_protobuf.decoder import DecoderFactory
from numpy.typing import NDArray

from aoi_trace.errors import LogError

from . import schema as sc
from .chunks import Messages

Columns = dict[str, NDArray[Any]]

_INT64_MAX = (1 << 63) - 1
_INTEGER_TYPES = frozenset(
    {
        FieldDescriptor.TYPE_INT64,
        FieldDescriptor.TYPE_UINT64,
        FieldDescriptor.TYPE_INT32,
        FieldDescriptor.TYPE_UINT32,
        FieldDescriptor.TYPE_SINT32,
        FieldDescriptor.TYPE_SINT64,
        FieldDescriptor.TYPE_FIXED32,
        FieldDescriptor.TYPE_FIXED64,
        FieldDescriptor.TYPE_SFIXED32,
        FieldDescriptor.TYPE_SFIXED64,
    }
)
_FLOAT_TYPES = frozenset({FieldDescriptor.TYPE_DOUBLE, FieldDescriptor.TYPE_FLOAT})


def _is_repeated(fd: FieldDescriptor) -> bool:
    # ``is_repeated`` is new in protobuf 6; ``label`` is deprecated there.
    flag = getattr(fd, "is_repeated", None)
    return bool(flag) if flag is not None else fd.label == FieldDescriptor.LABEL_REPEATED


def int_column(values: list[Any] | NDArray[Any], what: str) -> NDArray[np.int64]:
    """Integers from any numeric encoding (int64, uint32, integral floats): int64, or LogError."""
    try:
        arr = np.asarray(values)
    except (ValueError, TypeError):
        raise LogError(f"{what} holds values that are not numbers") from None
    if arr.size == 0:
        return np.zeros(0, dtype=np.int64)
    if arr.dtype.kind == "u":
        if int(arr.max()) > _INT64_MAX:
            raise LogError(f"{what} holds a value above 2**63 - 1")
        return arr.astype(np.int64)
    if arr.dtype.kind == "i":
        return arr.astype(np.int64, copy=False)
    if arr.dtype.kind == "f":
        if not np.all(np.isfinite(arr)) or not np.all(arr == np.round(arr)) or np.abs(arr).max() >= 2.0**63:
            raise LogError(f"{what} holds a value that is not an integer")
        return arr.astype(np.int64)
    if arr.dtype == object and all(isinstance(v, int) and not isinstance(v, bool) for v in arr.flat):
        raise LogError(f"{what} holds integers outside the int64 range")
    raise LogError(f"{what} holds values that are not integers")


def _vector_column(flat: list[float], lengths: list[int], what: str) -> NDArray[np.float64]:
    n = len(lengths)
    if n == 0:
        return np.zeros((0, 0), dtype=np.float64)
    width = lengths[0]
    if any(length != width for length in lengths):
        other = next(length for length in lengths if length != width)
        raise LogError(f"{what} has vectors of different lengths ({width} and {other})")
    try:
        arr = np.asarray(flat, dtype=np.float64)
    except (ValueError, TypeError):
        raise LogError(f"{what} holds values that are not numbers") from None
    return arr.reshape(n, width)


class Decoder:
    """Decodes one channel's payloads into the contract's columns, by the channel's schema."""

    def __init__(
        self, topic: str, encoding: str, parse: Callable[[bytes], Any], get: Callable[[Any, str], Any]
    ) -> None:
        spec = sc.topic_schema(topic)
        self.topic = topic
        self.encoding = encoding
        self.parse = parse
        self.get = get
        self.scalars = [f.name for f in spec.fields if not f.repeated]
        self.vectors = [f.name for f in spec.fields if f.repeated]

    def decode(self, payloads: list[bytes], log_times: list[int]) -> Columns:
        scalar_values: list[list[Any]] = [[] for _ in self.scalars]
        flats: list[list[float]] = [[] for _ in self.vectors]
        lengths: list[list[int]] = [[] for _ in self.vectors]
        get, parse = self.get, self.parse
        for i, payload in enumerate(payloads):
            try:
                msg = parse(payload)
                for values, name in zip(scalar_values, self.scalars, strict=True):
                    values.append(get(msg, name))
                for flat, lens, name in zip(flats, lengths, self.vectors, strict=True):
                    v = get(msg, name)
                    if isinstance(v, int | float) and not isinstance(v, bool):
                        v = (v,)  # a scalar where a vector is expected: a vector of length 1
                    flat.extend(v)
                    lens.append(len(v))
            except (DecodeError, ValueError, TypeError, KeyError, AttributeError) as exc:
                reason = f"has no field {exc.args[0]!r}" if isinstance(exc, KeyError) else f"cannot be decoded ({exc})"
                raise LogError(
                    f"the {self.topic} message at log time {log_times[i]} ns ({self.encoding}) {reason}"
                ) from None
        out: Columns = {}
        for values, name in zip(scalar_values, self.scalars, strict=True):
            out[name] = int_column(values, f"the {self.topic} field {name!r}")
        for flat, lens, name in zip(flats, lengths, self.vectors, strict=True):
            out[name] = _vector_column(flat, lens, f"the {self.topic} field {name!r}")
        return out

    def decode_messages(self, buf: bytes, msgs: Messages, select: NDArray[np.bool_]) -> Columns:
        """The selected messages of a chunk's records (all on this decoder's channel)."""
        return self.decode(msgs.payloads(buf, select), msgs.log_time[select].tolist())


def _circular(data: bytes) -> bool:
    """Whether the files of a FileDescriptorSet import each other in a circle."""
    deps = {fd.name: list(fd.dependency) for fd in descriptor_pb2.FileDescriptorSet.FromString(data).file}
    added: set[str] = set()
    while len(added) < len(deps):
        ready = {n for n, ds in deps.items() if n not in added and all(d in added or d not in deps for d in ds)}
        if not ready:
            return True
        added |= ready
    return False


def _protobuf_decoder(schema: Schema, topic: str) -> Decoder:
    # mcap_protobuf builds the message class; a name with a leading dot is a full name too.
    named = Schema(id=schema.id, name=schema.name.lstrip("."), encoding=schema.encoding, data=schema.data)
    try:
        decode = DecoderFactory().decoder_for(sc.MESSAGE_ENCODING, named)
        assert decode is not None  # a protobuf channel with a protobuf schema, checked by the caller
        # The factory's class, parsed by its FromString: faster than the factory's decoder (which makes
        # an empty message and then parses into it; docs/performance.md §The MCAP log).
        cls = type(decode(b""))
        desc = cls.DESCRIPTOR
    except DecodeError:
        raise LogError(f"the schema {schema.name!r} of {topic} is not a serialized FileDescriptorSet") from None
    except Exception as exc:  # the protobuf runtime raises TypeError, KeyError or its own errors; mcap McapError
        if _circular(schema.data):
            raise LogError(f"the schema {schema.name!r} of {topic} has circular imports") from None
        raise LogError(f"the protobuf schema {schema.name!r} of {topic} cannot be loaded ({exc})") from None
    for f in sc.topic_schema(topic).fields:
        fd = desc.fields_by_name.get(f.name)
        if fd is None:
            raise LogError(
                f"the schema {schema.name!r} of {topic} has no field {f.name!r}, which the topic contract needs"
            )
        numeric = fd.type in _INTEGER_TYPES or fd.type in _FLOAT_TYPES
        repeated = _is_repeated(fd)
        if not numeric or (repeated and not f.repeated):
            kind = "repeated " if repeated else ""
            type_name = descriptor_pb2.FieldDescriptorProto.Type.Name(fd.type).removeprefix("TYPE_").lower()
            raise LogError(
                f"the field {f.name!r} of the schema {schema.name!r} of {topic} is {kind}{type_name}, "
                f"not {'numbers' if f.repeated else 'one integer'}"
            )
    return Decoder(topic, "protobuf", cls.FromString, getattr)


def _json_get(msg: Any, name: str) -> Any:
    if not isinstance(msg, dict):
        raise TypeError("it is not a JSON object")
    return msg[name]


def _json_decoder(schema: Schema | None, topic: str) -> Decoder:
    if schema is not None and schema.encoding == "jsonschema" and schema.data:
        try:
            props = json.loads(schema.data).get("properties")
        except (ValueError, AttributeError):
            raise LogError(f"the JSON schema {schema.name!r} of {topic} is not a JSON object") from None
        if isinstance(props, dict):
            for f in sc.topic_schema(topic).fields:
                if f.name not in props:
                    raise LogError(f"the JSON schema {schema.name!r} of {topic} has no property {f.name!r}")
    return Decoder(topic, "json", json.loads, _json_get)


def decoder(channel: Channel, schemas: dict[int, Schema]) -> Decoder:
    """The decoder of a contract channel; LogError when its schema does not fit the contract."""
    topic = channel.topic
    schema = schemas.get(channel.schema_id)
    if channel.schema_id != 0 and schema is None:
        raise LogError(f"the channel of {topic} refers to schema {channel.schema_id}, which the log does not define")
    if channel.message_encoding == "protobuf":
        if schema is None or schema.encoding != "protobuf":
            raise LogError(f"{topic} is protobuf-encoded but has no protobuf schema")
        return _protobuf_decoder(schema, topic)
    if channel.message_encoding == "json":
        return _json_decoder(schema, topic)
    raise LogError(
        f"{topic} uses the message encoding {channel.message_encoding!r}; the reader accepts protobuf and json"
    )


def concat_columns(parts: list[Columns]) -> Columns:
    if len(parts) == 1:
        return parts[0]
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


__all__ = ["Columns", "Decoder", "concat_columns", "decoder", "int_column"]
