"""Network model: N control loops sharing one channel, and the schedules that pick the next loop (DESIGN §10).

Each loop is the single-loop model of docs/theory.md §Slot conventions (a :class:`aoi_trace.model.System`)
with its own i.i.d. transmission-time law, an optional name and a weight in the total. One packet is
in flight at a time, non-preemptive; when the channel frees, the schedule picks the loop whose fresh
sample goes next. Loops are numbered from 1. Pure functions and frozen dataclasses, no I/O.

Schedule specs follow the channel grammar: ``round-robin``, ``cyclic:2,1,3,1`` (one period of loop
numbers), ``random:1=0.5,2=0.3,3=0.2`` (loop = probability, normalised; loops not named get 0),
``max-age``, ``max-error``, ``max-error-state`` (the largest actual error ``weight · ||x - x̂||²``,
which the sensors know; state-aware, so Theorem 1 does not hold for it), ``optimal``
(``optimal:idle=false`` forbids idling; the table comes from :mod:`aoi_trace.network.optimal`) and
``index`` (the largest Whittle-type index of :mod:`aoi_trace.network.index`; ``index:idle=false``
never idles).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal, get_args

from aoi_trace.channels import Channel, Markov, Trace, parse_channel
from aoi_trace.errors import ConfigError
from aoi_trace.model import System, as_matrix, excited_spectral_radius

ScheduleKind = Literal[
    "round-robin", "cyclic", "random", "max-age", "max-error", "max-error-state", "optimal", "index"
]
SCHEDULE_KINDS: tuple[ScheduleKind, ...] = get_args(ScheduleKind)
#: the single-loop keys a ``[[loop]]`` table takes, besides ``channel``, ``name`` and ``weight``
SYSTEM_KEYS = ("A", "B", "sigma", "K", "Q", "R")
LOOP_KEYS = (*SYSTEM_KEYS, "channel", "name", "weight")
#: keys a network description may give at the top level for every loop (a ``[[loop]]`` key overrides it)
SHARED_KEYS = ("B", "sigma", "K", "Q", "R", "channel", "weight")
NETWORK_KEYS = ("loop", "schedule", *SHARED_KEYS)


@dataclass(frozen=True, kw_only=True)
class Schedule:
    """Which loop the channel serves each time it frees (DESIGN §10).

    Attributes
    ----------
    kind : ScheduleKind
        ``round-robin``, ``cyclic``, ``random``, ``max-age``, ``max-error``, ``max-error-state``,
        ``optimal`` or ``index``.
    period : tuple of int
        ``cyclic``: one period of loop numbers (from 1).
    probabilities : tuple of (int, float)
        ``random``: (loop number, probability) pairs, in the order given, summing to 1.
    idle : bool
        ``optimal``, ``index``: whether the channel may idle one slot (``idle=false`` forbids it).
    """

    kind: ScheduleKind
    period: tuple[int, ...] = ()
    probabilities: tuple[tuple[int, float], ...] = ()
    idle: bool = True

    @property
    def state_aware(self) -> bool:
        """Whether the decisions look at the loops' states (``max-error-state``): then Theorem 1 does not hold."""
        return self.kind == "max-error-state"

    @property
    def spec(self) -> str:
        """The canonical spec, which :func:`parse_schedule` reads back to the same schedule."""
        if self.kind == "cyclic":
            return "cyclic:" + ",".join(str(i) for i in self.period)
        if self.kind == "random":
            return "random:" + ",".join(f"{i}={p!r}" for i, p in self.probabilities)
        if self.kind in ("optimal", "index") and not self.idle:
            return f"{self.kind}:idle=false"
        return self.kind

    def cyclic_period(self, loops: int) -> tuple[int, ...]:
        """The period of loop numbers of a round-robin (1 .. N), cyclic or max-age schedule."""
        if self.kind == "cyclic":
            return self.period
        if self.kind in ("round-robin", "max-age"):
            return tuple(range(1, loops + 1))
        raise ConfigError(f"the schedule {self.spec} has no fixed period")

    def pi(self, loops: int) -> tuple[float, ...]:
        """``random``: the probability π_i of each loop i = 1 .. N (0 for a loop not named)."""
        out = [0.0] * loops
        for i, p in self.probabilities:
            out[i - 1] = p
        return tuple(out)


def parse_schedule(text: str) -> Schedule:
    """Parse a schedule spec such as ``round-robin``, ``cyclic:2,1,3,1`` or ``random:1=0.5,2=0.5``.

    Loop numbers are checked against a network by :meth:`Network.build`.
    """
    if not isinstance(text, str):
        raise ConfigError(f"schedule must be a string such as round-robin or cyclic:1,2, not {text!r}")
    name, sep, body = text.strip().partition(":")
    name = name.strip().lower()
    if name not in SCHEDULE_KINDS:
        raise ConfigError(f"unknown schedule {name!r} in {text!r} (known: {', '.join(SCHEDULE_KINDS)})")
    if name in ("round-robin", "max-age", "max-error", "max-error-state"):
        if sep and body.strip():
            raise ConfigError(f"{name}: takes no parameters, got {body.strip()!r}")
        return Schedule(kind=name)
    if name in ("optimal", "index"):
        return Schedule(kind=name, idle=_idle_flag(body, name) if sep else True)
    parts = [part.strip() for part in body.split(",")]
    if not body.strip() or any(not part for part in parts):
        want = (
            "loop numbers such as cyclic:2,1,3" if name == "cyclic" else "loop=probability pairs such as random:1=0.5"
        )
        raise ConfigError(f"{name}: expected {want}, got {body.strip()!r}")
    if name == "cyclic":
        return Schedule(kind="cyclic", period=tuple(_loop_number(part, name) for part in parts))
    pairs: dict[int, float] = {}
    for part in parts:
        key, eq, value = part.partition("=")
        if not eq:
            raise ConfigError(f"random: expected loop=probability, got {part!r}")
        loop = _loop_number(key.strip(), name)
        if loop in pairs:
            raise ConfigError(f"random: loop {loop} is given twice")
        try:
            p = float(value)
        except ValueError as exc:
            raise ConfigError(
                f"random: the probability of loop {loop} must be a number, got {value.strip()!r}"
            ) from exc
        if not (p >= 0.0 and math.isfinite(p)):
            raise ConfigError(f"random: the probability of loop {loop} must be a non-negative number, got {p}")
        pairs[loop] = p
    total = math.fsum(pairs.values())
    if total <= 0.0:
        raise ConfigError("random: the probabilities sum to 0; at least one loop needs a positive probability")
    return Schedule(kind="random", probabilities=tuple((i, p / total) for i, p in pairs.items()))


def _idle_flag(body: str, name: str) -> bool:
    """``idle=true`` or ``idle=false``, the one parameter of ``optimal`` and ``index``."""
    key, eq, value = body.strip().partition("=")
    flag = value.strip().lower()
    if key.strip().lower() != "idle" or not eq or flag not in ("true", "false"):
        raise ConfigError(f"{name}: the one parameter is idle=true or idle=false, got {body.strip()!r}")
    return flag == "true"


def _loop_number(text: str, name: str) -> int:
    try:
        value = int(text)
    except ValueError as exc:
        raise ConfigError(f"{name}: loops are numbered 1, 2, ..., got {text!r}") from exc
    if value < 1:
        raise ConfigError(f"{name}: loops are numbered from 1, got {value}")
    return value


@dataclass(frozen=True, kw_only=True)
class Loop:
    """One control loop of a network: its plant and controller, its channel, its name and weight.

    Attributes
    ----------
    system : System
        (A, B, Σ, K or Q/R), as for one loop.
    channel : Channel
        The i.i.d. law of this loop's transmission times Y (slots).
    name : str
        Defaults to ``loop N``.
    weight : float
        Its weight in the network's total (>= 0, default 1).
    """

    system: System
    channel: Channel
    name: str
    weight: float = 1.0

    def delays_too_long(self, delays: Channel | None = None) -> float | None:
        """ρ_exc(A) when the loop's own delays (or ``delays``, another loop's on the channel) make its J
        infinite, else None: its own under every schedule, another loop's under every schedule that
        serves that loop at a positive rate.

        While the channel carries a packet of delay Y (this loop's or another's) the loop's age grows
        by Y, and f(Y) grows like ``r^Y`` with ``r = max(1, ρ_exc(A)²)``, so J is infinite whenever
        ``E[r^Y]`` is (docs/theory.md §Finiteness: for geometric(p), ``(1-p) ρ² >= 1``).
        """
        rho = excited_spectral_radius(self.system.A, self.system.Sigma)
        law = self.channel if delays is None else delays
        return None if law.moment_finite(max(1.0, rho * rho)) else rho


@dataclass(frozen=True, kw_only=True)
class Network:
    """N >= 1 loops on one channel and the schedule that serves them (DESIGN §10)."""

    loops: tuple[Loop, ...]
    schedule: Schedule

    @property
    def size(self) -> int:
        return len(self.loops)

    @classmethod
    def build(cls, loops: tuple[Loop, ...] | list[Loop], schedule: Schedule | str) -> Network:
        """Check that every loop has an i.i.d. channel and a valid weight and that the schedule names only its loops."""
        loops = tuple(loops)
        if not loops:
            raise ConfigError("a network needs at least one loop")
        for number, loop in enumerate(loops, start=1):
            if isinstance(loop.channel, Trace | Markov):
                raise ConfigError(
                    f"loop {number}: the channel {loop.channel.spec} has memory; a network's loops need i.i.d. "
                    "channels (iid:SPEC gives one with the same distribution)"
                )
            if not (loop.weight >= 0.0 and math.isfinite(loop.weight)):
                raise ConfigError(f"loop {number}: weight must be a non-negative number, got {loop.weight}")
        sched = parse_schedule(schedule) if isinstance(schedule, str) else schedule
        named = sched.period if sched.kind == "cyclic" else tuple(i for i, _ in sched.probabilities)
        for i in named:
            if i > len(loops):
                have = "1 loop" if len(loops) == 1 else f"{len(loops)} loops"
                raise ConfigError(f"{sched.kind}: the schedule names loop {i}, but the network has {have}")
        return cls(loops=loops, schedule=sched)

    def with_schedule(self, schedule: Schedule | str) -> Network:
        """The same loops under another schedule."""
        return Network.build(self.loops, schedule)


def build_loop(values: Mapping[str, Any], number: int) -> Loop:
    """A :class:`Loop` from a ``[[loop]]`` table's values (matrices as numbers or nested lists)."""
    unknown = sorted(set(values) - set(LOOP_KEYS))
    if unknown:
        raise ConfigError(f"loop {number}: unknown key {unknown[0]!r} (expected {', '.join(LOOP_KEYS)})")
    if "A" not in values:
        raise ConfigError(f"loop {number}: A is missing (every [[loop]] needs its own A)")
    kw = {key: values[key] for key in SYSTEM_KEYS if key in values}
    if "sigma" not in kw:
        kw["sigma"] = 1.0
    try:
        system = System.build(**kw)
    except ConfigError as exc:
        raise ConfigError(f"loop {number}: {exc}") from exc
    channel_text = values.get("channel", "geometric:p=0.1")
    if isinstance(channel_text, Channel):
        channel = channel_text  # built already (a trace over a log: recorders.log_delays.read_network)
    elif not isinstance(channel_text, str):
        raise ConfigError(f"loop {number}: channel must be a string such as geometric:p=0.5, not {channel_text!r}")
    else:
        try:
            channel = parse_channel(channel_text)
        except ConfigError as exc:
            raise ConfigError(f"loop {number}: {exc}") from exc
    name = values.get("name", f"loop {number}")
    if not isinstance(name, str) or not name.strip():
        raise ConfigError(f"loop {number}: name must be a non-empty string, not {name!r}")
    weight = values.get("weight", 1.0)
    if isinstance(weight, bool) or not isinstance(weight, int | float):
        raise ConfigError(f"loop {number}: weight must be a number, not {weight!r}")
    return Loop(system=system, channel=channel, name=name, weight=float(weight))


def read_network(data: Mapping[str, Any]) -> Network:
    """A :class:`Network` from a parsed TOML description: ``[[loop]]`` tables and a top-level ``schedule``.

    A top-level ``B``, ``sigma``, ``K``, ``Q``, ``R``, ``channel`` or ``weight`` applies to every loop
    that does not give its own; a matrix one must fit every loop's dimension. ``schedule`` defaults
    to ``round-robin``.
    """
    unknown = sorted(set(data) - set(NETWORK_KEYS))
    if unknown:
        raise ConfigError(f"unknown network key {unknown[0]!r} (expected {', '.join(NETWORK_KEYS)})")
    tables = data.get("loop")
    if not isinstance(tables, list) or not tables or not all(isinstance(t, Mapping) for t in tables):
        raise ConfigError("a network needs [[loop]] tables, one per loop")
    shared = {key: data[key] for key in SHARED_KEYS if key in data}
    dims = [_dimension(t, number) for number, t in enumerate(tables, start=1)]
    for key, value in shared.items():
        if key in ("channel", "weight") or (key == "sigma" and as_matrix(value, key).size == 1):
            continue  # a scalar σ² means σ²·I in every dimension
        takers = sorted({d for d, t in zip(dims, tables, strict=True) if key not in t})
        if len(takers) > 1:
            raise ConfigError(
                f"{key} at the top level applies to every loop that does not give its own, but those loops have "
                f"mixed dimensions ({', '.join(str(d) for d in takers)}); give {key} in each [[loop]] instead"
            )
    loops = tuple(build_loop({**shared, **t}, number) for number, t in enumerate(tables, start=1))
    return Network.build(loops, data.get("schedule", "round-robin"))


def _dimension(table: Mapping[str, Any], number: int) -> int:
    if "A" not in table:
        raise ConfigError(f"loop {number}: A is missing (every [[loop]] needs its own A)")
    return int(as_matrix(table["A"], f"loop {number}: A", square=True).shape[0])
