"""Bags → read: what the rosbag2 SQLite3 and ROS 1 readers share — the types of a topic, its stamp, its arrays.

A ROS 1 bag carries every connection's message definition; a rosbag2 ``.db3`` bag written by
Iron or later carries them in its ``message_definitions`` table, and one written before carries
only the type names. :class:`BagTypes` finds a topic's type: from the definition the bag carries,
else from the type store of the ROS 2 distribution named by ``--ros-distro`` (default humble),
else from the ``.msg`` files of ``--msg-dir DIR`` (``DIR/<package>/msg/<Type>.msg``, at any depth).

:func:`topic_stamp` finds a topic's stamp as the MCAP reader does (:mod:`.stamps`):
``header.stamp`` after a ``std_msgs/Header``, else a top-level Time named ``stamp``, or the path
``--stamp`` names. :func:`prefix_stamps` reads the stamps of many messages at once from the first
bytes of each payload, where the stamp has a fixed offset (:class:`~.fields.StampField`), with no
decoding of each message; :class:`TopicBuilder` gathers one topic's arrays into a
:class:`~.stamps.TopicStamps`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np
from numpy.typing import NDArray

from aoi_trace.arrays import IntArray
from aoi_trace.defaults import DEFAULT_ROS_DISTRO, ROS_DISTROS
from aoi_trace.errors import ConfigError, LogError

from .fields import PUBLISH_TIME, NoStamp, StampDecoder, StampField
from .recording import Recording, TopicStamps
from .ros import RosTypes, ros_types

if TYPE_CHECKING:
    from rosbags.interfaces.typing import Typesdict

#: The encapsulation header of little-endian CDR (00 01), as a <u2.
ENCAP_CDR_LE = 0x0100
CDR_HEADER = 4  # bytes before a CDR payload's first field

_NAME, _ARRAY, _SEQUENCE = 2, 3, 4  # rosbags' Nodetype


def check_distro(name: str) -> str:
    """The name of a ROS 2 distribution rosbags has types for; ConfigError naming the known ones."""
    if name not in ROS_DISTROS:
        known = ", ".join(ROS_DISTROS)
        raise ConfigError(f"--ros-distro {name!r} is not a ROS 2 distribution rosbags has types for ({known})")
    return name


@cache
def _distro_types(name: str) -> Typesdict:
    # rosbags' type system is slow to import (docs/performance.md); only ROS bags need it
    from rosbags.typesys import Stores, get_typestore

    return dict(get_typestore(Stores(f"ros2_{name}")).fielddefs)


def _msg_dir_types(directory: Path) -> Typesdict:
    """The types of the ``.msg`` files under ``directory`` (``<package>/msg/<Type>.msg``)."""
    # rosbags' type system is slow to import (docs/performance.md); only ROS bags need it
    from rosbags.typesys import get_types_from_msg

    if not directory.is_dir():
        raise ConfigError(f"--msg-dir {directory} is not a directory")
    out: Typesdict = {}
    for path in sorted(directory.rglob("*.msg")):
        if path.parent.name != "msg":
            continue  # a .msg file outside a package's msg/ directory has no package name
        name = f"{path.parent.parent.name}/msg/{path.stem}"
        try:
            out.update(get_types_from_msg(path.read_text(encoding="utf-8"), name))
        except Exception as exc:  # rosbags raises TypesysError, and its parser others on odd input
            detail = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise ConfigError(f"--msg-dir: {path} does not parse as a .msg file ({detail[:160]})") from None
    return out


def _referenced(fields: Any) -> list[str]:
    out = []
    for _, desc in fields:
        kind = int(desc[0])
        if kind == _NAME:
            out.append(str(desc[1]))
        elif kind in (_ARRAY, _SEQUENCE):
            sub = cast(Any, desc)[1][0]
            if int(sub[0]) == _NAME:
                out.append(str(sub[1]))
    return out


class BagTypes:
    """The message types a bag's topics may have: its own definitions, a distribution's, ``--msg-dir``'s."""

    def __init__(self, ros_distro: str = DEFAULT_ROS_DISTRO, msg_dir: str | Path | None = None) -> None:
        self.distro = check_distro(ros_distro)
        self.msg_dir = None if msg_dir is None else Path(msg_dir)
        self._extra: Typesdict | None = None
        self._cache: dict[tuple[str, str, str], RosTypes | str] = {}

    def _known(self) -> tuple[Typesdict, Typesdict]:
        if self._extra is None:
            self._extra = {} if self.msg_dir is None else _msg_dir_types(self.msg_dir)
        return self._extra, _distro_types(self.distro)

    def lookup(self, typename: str, encoding: str, text: str, where: str) -> RosTypes | str:
        """The types of ``typename`` (``text``: its definition in ``encoding``, "" if none); else why not."""
        key = (typename, encoding, text)
        found = self._cache.get(key)
        if found is None:
            found = self._cache[key] = self._lookup(typename, encoding, text, where)
        return found

    def _lookup(self, typename: str, encoding: str, text: str, where: str) -> RosTypes | str:
        if text.strip():
            return ros_types(typename, encoding, text, where)
        extra, distro = self._known()
        types: Typesdict = {}
        pending = [typename]
        while pending:
            name = pending.pop()
            if name in types:
                continue
            fields = extra.get(name) or distro.get(name)
            if fields is None:
                hint = (
                    f"nor is it in {self.msg_dir}"
                    if self.msg_dir is not None
                    else "give --msg-dir DIR, a directory of its .msg files (DIR/<package>/msg/<Type>.msg)"
                )
                used = "" if name == typename else f", which uses {name},"
                return (
                    f"the bag does not define its type {typename}{used} and the {self.distro} type store does not "
                    f"have {name}: {hint}"
                )
            types[name] = fields
            pending.extend(_referenced(fields[1]))
        return RosTypes(typename, types, ros1=False)


def topic_stamp(types: RosTypes, stamp: str | None, explicit: bool, where: str) -> StampField | NoStamp:
    """A topic's stamp: ``stamp`` (a path) or the default; NoStamp when it has none.

    ``explicit``: the topic was asked for by name, so a ``stamp`` it lacks is an error (as for MCAP).
    """
    if stamp == PUBLISH_TIME:
        raise ConfigError(
            f"--stamp publish_time: {where} is in a bag that records one time per message, its reception "
            "(publish_time is an MCAP record's); name the stamp's field"
        )
    path = stamp or types.default()
    if path is None:
        return NoStamp("no std_msgs/Header and no Time field named stamp")
    try:
        return types.resolve(path, where)
    except ConfigError as exc:
        if stamp is None or explicit or "has no field" not in str(exc):
            raise
        return NoStamp(str(exc).removeprefix(f"--stamp {path}: "))


def prefix_need(stamp: StampField, base: int) -> int | None:
    """The payload bytes up to the end of the stamp when it has a fixed offset (None: decode each message)."""
    if stamp.offset is None:
        return None
    return base + stamp.offset + sum(np.dtype(d).itemsize for d in stamp.dtypes)


def prefix_stamps(
    heads: NDArray[np.uint8], stamp: StampField, base: int, encap: int | None
) -> tuple[IntArray, NDArray[np.bool_]]:
    """The stamps (ns) of messages whose first :func:`prefix_need` bytes are the rows of ``heads``.

    Also which rows fit: an encapsulation header other than ``encap`` (when given) or a float
    stamp that is not finite leaves a row to be decoded by the message's own decoder.
    """
    n, width = heads.shape
    assert stamp.offset is not None
    at = base + stamp.offset
    names = ["sec", "nsec"] if stamp.kind == "time" else ["value"]
    offsets, pos = [], at
    for d in stamp.dtypes:
        offsets.append(pos)
        pos += np.dtype(d).itemsize
    dtype = np.dtype({"names": names, "formats": list(stamp.dtypes), "offsets": offsets, "itemsize": width})
    rows = np.ascontiguousarray(heads).reshape(-1).view(dtype)
    ok = np.ones(n, dtype=bool)
    if encap is not None:
        ok &= np.ascontiguousarray(heads[:, :2]).reshape(-1).view("<u2") == encap
    if stamp.kind == "time":
        g = rows["sec"].astype(np.int64)
        g *= 1_000_000_000
        g += rows["nsec"]
    elif stamp.kind == "ns":
        g = rows["value"].astype(np.int64)
    else:
        seconds = rows["value"].astype(np.float64)
        finite = np.isfinite(seconds)
        ok &= finite
        seconds[~finite] = 0.0
        g = np.rint(seconds * 1e9).astype(np.int64)
    return g, ok


@dataclass
class TopicBuilder:
    """One topic of a bag being read: what it holds and its stamps, a batch at a time."""

    name: str
    schema: str
    encoding: str
    selected: bool
    stamp: StampField | None = None
    reason: str = ""
    decoder: Callable[[], StampDecoder] | None = None
    messages: int = 0
    decoded: int = 0
    g: list[IntArray] = field(default_factory=list)
    r: list[IntArray] = field(default_factory=list)
    _decode: StampDecoder | None = None

    def decode_one(self, payload: bytes, log_time: int, file: str) -> int:
        """One message's stamp by its type's decoder (LogError of one sentence when it does not decode)."""
        try:
            if self._decode is None:
                assert self.decoder is not None
                self._decode = self.decoder()
            self.decoded += 1
            return self._decode(payload)
        except Exception as exc:  # a decoder raises whatever its format's runtime raises
            path = self.stamp.path if self.stamp is not None else "stamp"
            why = str(exc).strip() or type(exc).__name__
            raise LogError(
                f"{file}: the {self.name} message at log time {log_time} ns cannot be decoded ({why}) (stamp {path})"
            ) from None

    def add(self, g: IntArray, r: IntArray) -> None:
        self.g.append(g)
        self.r.append(r)

    def result(self) -> TopicStamps:
        has = self.stamp is not None
        empty = np.zeros(0, dtype=np.int64)
        g = np.concatenate(self.g) if len(self.g) > 1 else (self.g[0] if self.g else empty)
        r = np.concatenate(self.r) if len(self.r) > 1 else (self.r[0] if self.r else empty)
        if len(self.g) > 1:  # a bag followed as it grows is read again and again: join its batches once
            self.g, self.r = [g], [r]
        reason = "" if has else (self.reason or ("not selected" if not self.selected else "no messages"))
        return TopicStamps(
            topic=self.name, schema=self.schema, encoding=self.encoding, messages=self.messages,
            stamp=self.stamp.path if self.stamp is not None else None, reason=reason,
            generation_ns=g.astype(np.int64, copy=False), reception_ns=r.astype(np.int64, copy=False),
            decoded=self.decoded,
        )  # fmt: skip


__all__ = [
    "CDR_HEADER",
    "DEFAULT_ROS_DISTRO",
    "ENCAP_CDR_LE",
    "ROS_DISTROS",
    "BagTypes",
    "TopicBuilder",
    "check_distro",
    "finish",
    "prefix_need",
    "prefix_stamps",
    "topic_stamp",
]


def finish(
    paths: tuple[Path, ...], topics: list[TopicBuilder], wanted: list[str] | None, stamp: str | None,
    warnings: list[str], chunks: int = 0,
) -> Recording:  # fmt: skip
    """The recording of a bag's topics, with the checks the MCAP reader makes (a topic or stamp asked for)."""
    name = str(paths[0]) if len(paths) == 1 else f"{paths[0]} (and {len(paths) - 1} more)"
    names = {t.name for t in topics}
    if wanted is not None:
        missing = [t for t in wanted if t not in names]
        if missing:
            known = ", ".join(sorted(names)) or "none"
            raise ConfigError(f"no topic {missing[0]} in {name} (its topics: {known})")
    if stamp is not None and not any(t.stamp is not None for t in topics if t.selected):
        reasons = [t.reason for t in topics if t.selected and t.reason]
        why = f" ({reasons[0]})" if reasons else ""
        raise ConfigError(f"--stamp {stamp}: no topic of {name} has that field{why}")
    return Recording(paths=paths, topics=tuple(t.result() for t in topics), warnings=tuple(warnings), chunks=chunks)
