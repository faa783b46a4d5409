"""Model → channels: measured delays — delay files, MCAP logs' delays, ``trace:`` (in order) and ``empirical:``.

A delay file holds one delay per line (:func:`read_delays`); an MCAP log's delays are read by a
:data:`LogDelays` function handed in by the one layer that reads logs
(:mod:`aoi_trace.recorders.log_delays`: channels are mathematics and read no logs).
``trace:`` replays the sequence in order, with its cyclic pair law; ``empirical:`` takes the
delays as i.i.d. draws of their distribution (an :class:`aoi_trace.iid.Explicit` pmf). Reading
the file is the only I/O, done once when the channel is built.
"""

from __future__ import annotations

import hashlib
import math
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from aoi_trace.arrays import IntArray
from aoi_trace.errors import ConfigError
from aoi_trace.iid import Explicit, Iid
from aoi_trace.laws import (
    MAX_SUPPORT,
    PAIR_TRACE,
    TAIL_TOL,
    Channel,
    PairLaw,
    Pmf,
    check_longest,
    finite_pmf,
    nearest_rows,
    point_pmf,
    remember,
    stream_key,
)


class ChannelWarning(UserWarning):
    """Something a run should know about its channel: a delay trace that ran out and is cycled."""


MCAP_MAGIC = b"\x89MCAP0\r\n"

LogDelays = Callable[[Path, Mapping[str, str]], IntArray]
"""Reads the delays Y_k of an MCAP log (handed in only by :mod:`aoi_trace.recorders.log_delays`): its
``/channel/departure`` transmission times, or with ``topic`` (and ``slot_ns``, ``stamp``) in the
parameters a foreign topic's delays Y_k = max(1, ceil((r_k − g_k)/slot_ns))."""

LOG_KEYS = ("topic", "stamp")  # the channel keys that only an MCAP log's reader understands
LOG_READER = "aoi_trace.recorders.log_delays"  # the module that builds channels over MCAP logs


def delays_sha256(delays: IntArray) -> str:
    """The digest of a delay sequence: SHA-256 of its values as little-endian int64, in order (hex)."""
    return hashlib.sha256(np.asarray(delays, dtype="<i8").tobytes()).hexdigest()


def read_delays(path: Path, slot_ns: int | None) -> IntArray:
    """Read a delay file: one delay per line, in slots (integers) or in seconds when ``slot_ns`` is set.

    Seconds are converted with the slot length and rounded up, and never to 0. Blank lines and
    lines starting with ``#`` are skipped.
    """
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"cannot read the delay file {str(path)!r}: {exc}") from exc
    delays: list[int] = []
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        try:
            value = float(line) if slot_ns is not None else int(line)
        except ValueError as exc:
            unit = "a number of seconds" if slot_ns is not None else "an integer number of slots"
            raise ConfigError(f"{path}: line {lineno} is not {unit}: {line[:40]!r}") from exc
        if not math.isfinite(value) or value < 0:
            raise ConfigError(f"{path}: line {lineno}: a delay must be a non-negative number, got {line[:40]!r}")
        slots = value * 1e9 / slot_ns if slot_ns is not None else value
        if slots > MAX_SUPPORT:
            unit = f"{value:g} s at {slot_ns:,} ns per slot" if slot_ns is not None else "slots"
            check_longest(
                math.ceil(slots) if math.isfinite(slots) else 10**400,
                f"{path}: line {lineno} ({unit})",
                "; a file in seconds needs its slot length, slot_ns=…" if slot_ns is None else "",
            )
        if slot_ns is not None:
            delays.append(max(1, math.ceil(slots - 1e-9)))
        elif value == 0:
            raise ConfigError(f"{path}: line {lineno}: a delay of 0 slots is impossible (Y >= 1)")
        else:
            delays.append(int(value))
    if not delays:
        raise ConfigError(f"{path}: the delay file holds no delays")
    return np.asarray(delays, dtype=np.int64)


#: The first bytes of the other bags a log reader reads: rosbag2's SQLite3 storage, ROS 1.
BAG_MAGICS = (MCAP_MAGIC, b"SQLite format 3\x00", b"#ROSBAG V")


def _is_mcap(path: Path) -> bool:
    """Whether ``path`` is a log or bag (MCAP, rosbag2 .db3, ROS 1), not a delay file."""
    if path.suffix.lower() in (".mcap", ".db3", ".bag") or path.is_dir():  # a directory: a rosbag2 bag
        return True
    try:
        with path.open("rb") as fh:
            head = fh.read(16)
            return any(head.startswith(magic) for magic in BAG_MAGICS)
    except OSError:
        return False  # read_delays says why


def _topic_suffix(params: Mapping[str, str] | None) -> str:
    return "".join(f",{k}={params[k]}" for k in LOG_KEYS if params and k in params)


def _delays_of(
    name: str,
    path: str,
    slot_ns: int | None,
    log_delays: LogDelays | None,
    params: Mapping[str, str] | None,
    root: Path | None,
) -> IntArray:
    """The delays of a delay file, or of an MCAP log through ``log_delays`` (``params``: topic=, stamp=).

    A relative ``path`` is read from ``root`` when given (the path itself stays as typed).
    """
    file, extra = Path(path) if root is None else root / path, dict(params or {})
    if extra and not file.exists():
        raise ConfigError(f"{name}: {file} is not found ({sorted(extra)[0]}= reads an MCAP log or a ROS 2 bag)")
    if not _is_mcap(file):
        if extra:
            raise ConfigError(f"{name}: {sorted(extra)[0]}= applies to an MCAP log, and {file} is a delay file")
        return read_delays(file, slot_ns)
    if slot_ns is not None and "topic" not in extra:
        raise ConfigError(
            f"{name}: slot_ns applies to a delay file or a topic=; an MCAP log's transmission times are in slots"
        )
    if "stamp" in extra and "topic" not in extra:
        raise ConfigError(f"{name}: stamp= needs topic=, the topic whose stamps it names")
    if log_delays is None:
        raise ConfigError(
            f"{name}: {file} is an MCAP log, which the core does not read; build the channel with "
            f"{LOG_READER}.channel_of(spec), or the RunConfig with {LOG_READER}.run_config(values)"
        )
    if slot_ns is not None:
        extra["slot_ns"] = str(slot_ns)
    return log_delays(file, extra)


def _part(delays: IntArray, start: int, end: int | None, what: str) -> IntArray:
    """Delays ``start .. end - 1`` (0-based, ``end`` None for the last): one part of a sequence."""
    size = delays.size
    stop = size if end is None else end
    if start < 0 or stop < 0:
        raise ConfigError(f"{what}: start and end must be >= 0 (delay indices from 0), got start={start}, end={end}")
    if stop > size:
        raise ConfigError(f"{what}: end={stop:,} is past the end of the sequence, which holds {size:,} delays")
    if start >= stop:
        raise ConfigError(f"{what}: start={start:,} must be below end={stop:,}; the part would hold no delay")
    return delays[start:stop]


def _part_suffix(start: int, end: int | None) -> str:
    return ("" if start == 0 else f",start={start}") + ("" if end is None else f",end={end}")


@dataclass(frozen=True, kw_only=True, eq=False)
class Trace(Channel):
    """``trace:path=FILE[,slot_ns=…][,start=…][,end=…]``: a measured delay sequence, replayed in order.

    FILE is a delay file (the format of :func:`read_delays`) or an MCAP log, whose
    ``/channel/departure`` transmission times are taken in packet order. ``start`` and ``end``
    keep one part of it, delays ``start .. end - 1`` counted from 0 (Python's slice
    ``start:end``), so that a policy can be fitted on one part and run on another.

    The theory sees the sequence as it is replayed: its pair law is the empirical law of the n
    cyclic pairs (y_{k-1 mod n}, y_k), the last delay followed by the first, so that the theory
    of a trace is the exact time average of replaying it (docs/theory.md §Delays with memory: the
    pair law). ``pmf`` is the marginal, the empirical distribution of the delays, which MEAS uses.

    The sampler is deterministic: every random stream gets the sequence from its start, in order,
    and when the sequence runs out it starts again, with a :class:`ChannelWarning` (once per
    stream). The position of a stream is carried by the generator itself, so that the channel
    stays an immutable value and a seeded run stays reproducible: drawing n delays advances the
    generator n steps, and the position is looked up by the generator's state. A new generator
    (a new run, whatever its seed) starts at the first delay; a copy of one continues with it.

    Attributes
    ----------
    path : str
        The file, as given.
    slot_ns : int or None
        Slot length for a delay file in seconds (None: the file is in slots).
    delays : (L,) int64
        The sequence (the part kept), every value >= 1.
    start, end : int, int or None
        Where that part lies in the file (0 and None: all of it); :func:`trace` cuts it.
    sha256 : str
        The digest of ``delays`` (:func:`delays_sha256`), logged as ``delays_sha256``.
    """

    path: str
    slot_ns: int | None = None
    delays: IntArray = field(repr=False)
    start: int = 0
    end: int | None = None
    sha256: str = field(init=False, default="")
    _pmf: Pmf = field(init=False, repr=False)
    _law: list[PairLaw] = field(init=False, repr=False, default_factory=list)
    _positions: dict[object, int] = field(init=False, repr=False, default_factory=dict)

    def __post_init__(self) -> None:
        delays = np.array(self.delays, dtype=np.int64).reshape(-1)
        if delays.size == 0:
            raise ConfigError(f"trace: {self.path} holds no delays")
        if np.any(delays < 1):
            i = int(np.argmax(delays < 1))
            raise ConfigError(
                f"trace: delay {self.start + i + 1} of {self.path} is {int(delays[i])} slots; transmission times "
                f"must be >= 1"
            )
        check_longest(int(delays.max()), f"trace: {self.path}")
        delays.setflags(write=False)
        object.__setattr__(self, "delays", delays)
        object.__setattr__(self, "sha256", delays_sha256(delays))
        values, counts = np.unique(delays, return_counts=True)
        object.__setattr__(self, "_pmf", finite_pmf(values, np.log(counts / delays.size)))
        suffix = ("" if self.slot_ns is None else f",slot_ns={self.slot_ns}") + _part_suffix(self.start, self.end)
        object.__setattr__(self, "spec", f"trace:path={self.path}{suffix}")

    def pmf(self, growth: float = 1.0, tol: float = TAIL_TOL) -> Pmf:
        return self._pmf

    def pair_law(self, growth: float = 1.0, tol: float = TAIL_TOL) -> PairLaw:
        """The empirical law of the cyclic pairs (y_{k-1 mod n}, y_k); exact, whatever the growth."""
        if not self._law:
            self._law.append(cyclic_pair_law(self.delays))
        return self._law[0]

    def take(self, start: int, n: int) -> IntArray:
        """Delays ``start .. start + n - 1`` of the sequence (0-based; cycled past its end, with a warning)."""
        size = self.delays.size
        if start < size < start + n:
            warnings.warn(
                f"{self.spec}: the trace holds {size:,} delays; packets from {size + 1:,} on take them again "
                f"from its start (the sequence is cycled)",
                ChannelWarning,
                stacklevel=3,
            )
        return self.delays[(start + np.arange(n, dtype=np.int64)) % size]

    def sample(self, rng: np.random.Generator, n: int) -> IntArray:
        """The next n delays of the stream ``rng`` (the first n for a new stream)."""
        start = self._positions.get(stream_key(rng), 0)
        out = self.take(start, n)
        _advance(rng, n)
        remember(self._positions, rng, start + n)
        return out


def _advance(rng: np.random.Generator, n: int) -> None:
    """Move a generator n steps on (``advance`` where the bit generator has it, else n raw draws)."""
    bits = rng.bit_generator
    advance = getattr(bits, "advance", None)
    if advance is not None:
        advance(n)
    elif n:
        bits.random_raw(n)


def cyclic_pair_law(delays: IntArray) -> PairLaw:
    """The empirical pair law of a sequence replayed cyclically: its n pairs (y_{k-1 mod n}, y_k), each 1/n.

    The components are the distinct delays (one-point pmfs); row 1 + i holds the frequencies of
    the delays that follow the i-th distinct delay, and row 0 the marginal (the first packet).
    """
    values, inverse, counts = np.unique(delays, return_inverse=True, return_counts=True)
    d = values.size
    codes, pair_counts = np.unique(np.roll(inverse, 1) * d + inverse, return_counts=True)
    first, second = codes // d, codes % d  # sorted by the first delay, as the rows need
    # each delay is followed as often as it occurs (the sequence is cyclic): the row totals are its counts
    row_start = np.concatenate(([0, d], d + np.cumsum(np.bincount(first, minlength=d)))).astype(np.int64)
    return PairLaw(
        kind=PAIR_TRACE,
        marginal=finite_pmf(values, np.log(counts / delays.size)),
        components=tuple(point_pmf(int(v)) for v in values),
        row_start=row_start,
        comp=np.concatenate((np.arange(d), second)).astype(np.int64),
        weight=np.concatenate((counts / delays.size, pair_counts / counts[first])),
        row_of=nearest_rows(values.astype(np.int64)),
    )


def trace(
    path: str,
    slot_ns: int | None = None,
    *,
    start: int = 0,
    end: int | None = None,
    log_delays: LogDelays | None = None,
    params: Mapping[str, str] | None = None,
    root: Path | None = None,
) -> Trace:
    """``trace:path=FILE[,slot_ns=…][,start=…][,end=…]``: the delays of a delay file or of an MCAP log, in order.

    ``start`` and ``end`` keep delays ``start .. end - 1`` (counted from 0). An MCAP log's delays
    are read by ``log_delays`` (channels are mathematics and read no logs: build a channel over a
    log with :func:`aoi_trace.recorders.log_delays.channel_of`); ``params`` (``topic=``,
    ``stamp=``) name a foreign topic of the log, whose delays are taken in reception order. A
    relative ``path`` is read from the directory ``root`` when given; the spec keeps it as typed.
    """
    delays = _delays_of("trace", path, slot_ns, log_delays, params, root)
    if delays.size == 0:
        raise ConfigError(f"trace: {path} holds no delays")
    part = _part(np.asarray(delays, dtype=np.int64), start, end, f"trace: {path}")
    ch = Trace(path=path, slot_ns=slot_ns, delays=part, start=start, end=end)
    if params:
        object.__setattr__(
            ch, "spec", ch.spec.replace(f"trace:path={path}", f"trace:path={path}{_topic_suffix(params)}", 1)
        )
    return ch


@dataclass(frozen=True, kw_only=True)
class Empirical(Explicit):
    """``empirical:``: the empirical pmf of measured delays, with ``sha256`` the digest of the delays it counts."""

    sha256: str = ""


def empirical(
    path: str,
    slot_ns: int | None = None,
    start: int = 0,
    end: int | None = None,
    *,
    log_delays: LogDelays | None = None,
    params: Mapping[str, str] | None = None,
    root: Path | None = None,
) -> Empirical:
    """``empirical:path=FILE[,slot_ns=…][,start=…][,end=…]``: the empirical distribution of measured delays.

    The delays are taken as i.i.d. draws of their distribution (``trace:`` keeps their order);
    ``start`` and ``end`` keep delays ``start .. end - 1`` of the file, as for ``trace:``. FILE
    may be an MCAP log, read as for ``trace:`` (``topic=``, ``stamp=``: a foreign topic's delays).
    """
    delays = _part(_delays_of("empirical", path, slot_ns, log_delays, params, root), start, end, f"empirical: {path}")
    values, counts = np.unique(delays, return_counts=True)
    spec = f"empirical:path={path}{_topic_suffix(params)}" + ("" if slot_ns is None else f",slot_ns={slot_ns}")
    spec += _part_suffix(start, end)
    ch = Empirical(
        values=tuple(int(v) for v in values),
        weights=tuple(float(c) / delays.size for c in counts),
        label="empirical",
        sha256=delays_sha256(delays),
    )
    object.__setattr__(ch, "spec", spec)
    return ch


def channel_sha256(channel: Channel) -> str | None:
    """The digest of the measured delays a channel was built from (``trace:``, ``empirical:``, ``iid:`` of one).

    None for a channel that reads no delays. It is logged as ``delays_sha256`` beside the channel's
    spec, so that the delays can be found again (and checked) when the log is read elsewhere.
    """
    if isinstance(channel, Trace | Empirical):
        return channel.sha256
    if isinstance(channel, Iid):
        return channel_sha256(channel.base)
    return None
