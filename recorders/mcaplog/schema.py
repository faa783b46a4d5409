"""Record ⇄ read: the MCAP topic contract (docs/log-format.md): topic names, protobuf schemas, wire layout.

Each schema is built in code with :mod:`google.protobuf.descriptor_pb2` and serialized as one
``FileDescriptorSet`` per message (proto3, package ``aoi_trace``), the schema form that
Foxglove, Rerun's MCAP importer and ``mcap-protobuf-support`` decode. Only fixed-width field
types are used (``fixed64``, packed ``double``), so for given ``d`` and ``q`` every message of a
topic has the same length; the writer and the reader rely on that to work on whole arrays.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import numpy as np
from google.protobuf import descriptor_pb2
from numpy.typing import NDArray

from aoi_trace.defaults import DEFAULT_SLOT_NS

PACKAGE = "aoi_trace"
SCHEMA_ENCODING = "protobuf"
MESSAGE_ENCODING = "protobuf"

TOPIC_STATE = "/plant/state"
TOPIC_ESTIMATE = "/estimator/estimate"
TOPIC_SAMPLE = "/sampler/sample"
TOPIC_DEPARTURE = "/channel/departure"
TOPIC_NOISE = "/plant/noise"

SCHEMA_STATE = "aoi_trace.PlantState"
SCHEMA_ESTIMATE = "aoi_trace.Estimate"
SCHEMA_SAMPLE = "aoi_trace.Sample"
SCHEMA_DEPARTURE = "aoi_trace.Departure"
SCHEMA_NOISE = "aoi_trace.PlantNoise"

#: Topics in contract order: also the writer's channel-id order and its order among messages
#: of one slot. ``/plant/noise`` is optional.
TOPICS: tuple[str, ...] = (TOPIC_STATE, TOPIC_ESTIMATE, TOPIC_SAMPLE, TOPIC_DEPARTURE, TOPIC_NOISE)
PER_SLOT_TOPICS: tuple[str, ...] = (TOPIC_STATE, TOPIC_ESTIMATE, TOPIC_NOISE)
EVENT_TOPICS: tuple[str, ...] = (TOPIC_SAMPLE, TOPIC_DEPARTURE)

#: A network log (DESIGN §10): loop i's topics are the contract topics under ``/loop/i`` (same
#: schemas), and the channel's decisions are one topic of their own.
LOOP_PREFIX = "/loop/"
TOPIC_SCHEDULE = "/channel/schedule"
SCHEMA_SCHEDULE = "aoi_trace.ScheduleDecision"

#: The name of the one MCAP Metadata record holding the configuration (values are JSON texts).
CONFIG_METADATA_NAME = "aoi_trace.config"
#: The name of the Metadata record ``aoi-trace recover`` adds: what it kept and dropped, from which file.
RECOVERY_METADATA_NAME = "aoi_trace.recovery"


@dataclass(frozen=True)
class Field:
    """One protobuf field of a topic's message.

    Attributes
    ----------
    name : str
        Field name (the contract's exact name).
    number : int
        Field number.
    repeated : bool
        True for a packed ``repeated double``; False for a ``fixed64``.
    """

    name: str
    number: int
    repeated: bool


@dataclass(frozen=True)
class TopicSchema:
    """A topic and its protobuf message.

    Attributes
    ----------
    topic : str
        MCAP topic name.
    schema_name : str
        Fully qualified message name, the MCAP Schema name.
    fields : tuple of Field
        Fields in field-number order (also the order the writer encodes them in).
    """

    topic: str
    schema_name: str
    fields: tuple[Field, ...]

    @property
    def message_name(self) -> str:
        return self.schema_name.rpartition(".")[2]


def _scalar(name: str, number: int) -> Field:
    return Field(name, number, repeated=False)


def _vector(name: str, number: int) -> Field:
    return Field(name, number, repeated=True)


TOPIC_SCHEMAS: dict[str, TopicSchema] = {
    TOPIC_STATE: TopicSchema(TOPIC_STATE, SCHEMA_STATE, (_scalar("slot", 1), _vector("x", 2), _vector("u", 3))),
    TOPIC_ESTIMATE: TopicSchema(
        TOPIC_ESTIMATE,
        SCHEMA_ESTIMATE,
        (_scalar("slot", 1), _vector("x_hat", 2), _scalar("aoi", 3)),
    ),
    TOPIC_SAMPLE: TopicSchema(
        TOPIC_SAMPLE,
        SCHEMA_SAMPLE,
        (
            _scalar("packet", 1),
            _scalar("slot", 2),
            _scalar("wait", 3),
            _scalar("prev_transmission", 4),
        ),
    ),
    TOPIC_DEPARTURE: TopicSchema(
        TOPIC_DEPARTURE,
        SCHEMA_DEPARTURE,
        (
            _scalar("packet", 1),
            _scalar("generated_slot", 2),
            _scalar("slot", 3),
            _scalar("transmission", 4),
        ),
    ),
    TOPIC_NOISE: TopicSchema(TOPIC_NOISE, SCHEMA_NOISE, (_scalar("slot", 1), _vector("w", 2))),
}


#: The network log's own topic: one message per packet put on the channel (``slot`` it freed and
#: the sample was generated, the ``loop`` served, from 1, and the packet's ``transmission`` Y).
NETWORK_SCHEMAS: dict[str, TopicSchema] = {
    TOPIC_SCHEDULE: TopicSchema(
        TOPIC_SCHEDULE, SCHEMA_SCHEDULE, (_scalar("slot", 1), _scalar("loop", 2), _scalar("transmission", 3))
    ),
}


def loop_topic(loop: int, topic: str) -> str:
    """Loop ``loop``'s (from 1) name of a contract topic: ``/loop/2/plant/state``."""
    return f"{LOOP_PREFIX}{loop}{topic}"


def split_loop_topic(topic: str) -> tuple[int, str] | None:
    """(loop, contract topic) of a per-loop topic such as ``/loop/2/plant/state``; None for any other."""
    if not topic.startswith(LOOP_PREFIX):
        return None
    number, sep, rest = topic[len(LOOP_PREFIX) :].partition("/")
    base = "/" + rest
    if not sep or not number.isdigit() or number != str(int(number)) or int(number) < 1 or base not in TOPIC_SCHEMAS:
        return None
    return int(number), base


def topic_schema(topic: str) -> TopicSchema:
    """The schema of a contract topic, a per-loop topic (its contract topic's) or ``/channel/schedule``."""
    if topic in TOPIC_SCHEMAS:
        return TOPIC_SCHEMAS[topic]
    if topic in NETWORK_SCHEMAS:
        return NETWORK_SCHEMAS[topic]
    split = split_loop_topic(topic)
    if split is None:
        raise KeyError(topic)
    return TOPIC_SCHEMAS[split[1]]


def is_contract_topic(topic: str) -> bool:
    """Whether a topic is one of the contract's, a loop's (``/loop/N/...``) or ``/channel/schedule``."""
    return topic in TOPIC_SCHEMAS or topic in NETWORK_SCHEMAS or split_loop_topic(topic) is not None


def _json_name(name: str) -> str:
    # protoc fills json_name (lowerCamelCase) in every descriptor it emits; do the same so the
    # schema looks like one compiled from a .proto file to every consumer.
    head, *rest = name.split("_")
    return head + "".join(part[:1].upper() + part[1:] for part in rest)


def file_descriptor_proto(topic: str) -> descriptor_pb2.FileDescriptorProto:
    """The ``FileDescriptorProto`` of one topic's message.

    Parameters
    ----------
    topic : str
        One of :data:`TOPICS`, a per-loop topic or :data:`TOPIC_SCHEDULE`.

    Returns
    -------
    descriptor_pb2.FileDescriptorProto
        A proto3 file ``aoi_trace/<Message>.proto`` in package ``aoi_trace``.
    """
    spec = topic_schema(topic)
    fdp = descriptor_pb2.FileDescriptorProto(
        name=f"{PACKAGE}/{spec.message_name}.proto", package=PACKAGE, syntax="proto3"
    )
    msg = fdp.message_type.add(name=spec.message_name)
    fdt = descriptor_pb2.FieldDescriptorProto
    for f in spec.fields:
        msg.field.add(
            name=f.name,
            number=f.number,
            label=fdt.LABEL_REPEATED if f.repeated else fdt.LABEL_OPTIONAL,
            type=fdt.TYPE_DOUBLE if f.repeated else fdt.TYPE_FIXED64,
            json_name=_json_name(f.name),
        )
    return fdp


@cache
def schema_data(topic: str) -> bytes:
    """The MCAP Schema data of a topic: its serialized ``FileDescriptorSet``.

    Parameters
    ----------
    topic : str
        One of :data:`TOPICS`.

    Returns
    -------
    bytes
        Deterministically serialized ``FileDescriptorSet`` holding the one file.
    """
    fds = descriptor_pb2.FileDescriptorSet(file=[file_descriptor_proto(topic)])
    data: bytes = fds.SerializeToString(deterministic=True)
    return data


def varint(value: int) -> bytes:
    """Protobuf base-128 varint of a non-negative integer."""
    out = bytearray()
    while True:
        byte, value = value & 0x7F, value >> 7
        if value:
            out.append(byte | 0x80)
        else:
            out.append(byte)
            return bytes(out)


def _vector_length(spec: TopicSchema, name: str, d: int, q: int) -> int:
    # Only the control has length q; every other vector has the state dimension.
    return q if (spec.topic, name) == (TOPIC_STATE, "u") else d


@cache
def payload_layout(topic: str, d: int, q: int) -> tuple[np.dtype, NDArray[np.uint8]]:
    """The fixed wire layout of one topic's protobuf message for state dimension d, control q.

    Every field is written, in field-number order: a ``fixed64`` as its tag byte and 8
    little-endian bytes, a packed ``repeated double`` as tag byte, length varint and the
    doubles (also when empty). Decoders accept explicit zero scalars, so the length never
    depends on the values.

    Parameters
    ----------
    topic : str
        One of :data:`TOPICS`.
    d, q : int
        State and control dimensions (q matters for ``/plant/state`` only).

    Returns
    -------
    dtype : numpy.dtype
        Packed structured dtype: value fields carry the contract's names (``<u8`` scalars,
        ``(<f8, (n,))`` vectors); ``_tagN`` / ``_lenN`` hold field N's tag and length bytes.
    template : (itemsize,) uint8
        One encoded message with every value zero: the constant bytes to start from.
    """
    spec = topic_schema(topic)
    names: list[str] = []
    formats: list[object] = []
    template = bytearray()
    for f in spec.fields:
        names.append(f"_tag{f.number}")
        formats.append("u1")
        if f.repeated:
            n = _vector_length(spec, f.name, d, q)
            template.append((f.number << 3) | 2)  # wire type 2: length-delimited
            length = varint(8 * n)
            names.append(f"_len{f.number}")
            formats.append(("u1", (len(length),)))
            template += length
            names.append(f.name)
            formats.append(("<f8", (n,)))
            template += bytes(8 * n)
        else:
            template.append((f.number << 3) | 1)  # wire type 1: 64-bit
            names.append(f.name)
            formats.append("<u8")
            template += bytes(8)
    dtype = np.dtype({"names": names, "formats": formats})  # packed: no alignment padding
    assert dtype.itemsize == len(template)
    return dtype, np.frombuffer(bytes(template), dtype=np.uint8)


__all__ = [
    "CONFIG_METADATA_NAME",
    "DEFAULT_SLOT_NS",
    "EVENT_TOPICS",
    "LOOP_PREFIX",
    "NETWORK_SCHEMAS",
    "MESSAGE_ENCODING",
    "PACKAGE",
    "PER_SLOT_TOPICS",
    "RECOVERY_METADATA_NAME",
    "SCHEMA_DEPARTURE",
    "SCHEMA_ENCODING",
    "SCHEMA_ESTIMATE",
    "SCHEMA_NOISE",
    "SCHEMA_SAMPLE",
    "SCHEMA_SCHEDULE",
    "SCHEMA_STATE",
    "TOPICS",
    "TOPIC_DEPARTURE",
    "TOPIC_ESTIMATE",
    "TOPIC_NOISE",
    "TOPIC_SAMPLE",
    "TOPIC_SCHEDULE",
    "TOPIC_SCHEMAS",
    "TOPIC_STATE",
    "Field",
    "TopicSchema",
    "file_descriptor_proto",
    "is_contract_topic",
    "loop_topic",
    "payload_layout",
    "schema_data",
    "split_loop_topic",
    "topic_schema",
    "varint",
]
