"""Transmission-time distributions Y ∈ {1, 2, ...} (slots), parsed from their CLI string forms.

Every channel gives its pmf on a (possibly truncated) support and a numpy-Generator sampler.
Pure functions and frozen dataclasses; reading an ``empirical`` or ``trace`` file is the only I/O,
done once when the string is parsed.

Truncation of unbounded supports (geometric, poisson, negbin): the support is cut at the first N
whose *weighted* tail ``Σ_{y>N} p_y r^y`` is at most ``tol · E[r^Y]`` (``tol`` = 1e-15 by default),
where ``r ≥ 1`` is the growth rate of F in the quantity being computed (``r = max(1, ρ²)`` for
E[f(Δ)], docs/theory.md §Finiteness). The neglected part of every expectation the theory takes is then at most that
fraction of its value, so ``E[Δ]`` and ``E[f(Δ)]`` carry a relative truncation error below about
``1e-15 × (M + 2)``, far under what a simulation resolves. The pmf is renormalised on the cut support.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from aoi_trace.errors import ConfigError

TAIL_TOL = 1e-15
MAX_SUPPORT = 200_000  # beyond this a truncated support is too long for exact evaluation

IntArray = NDArray[np.int64]
FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Pmf:
    """A pmf on integers >= 1: ``support`` (increasing), ``prob`` (sums to 1) and its logarithm.

    ``log_prob`` keeps far-tail probabilities that underflow in ``prob``; the theory weights them
    by a growing factor ``r^y`` (see the module docstring).
    """

    support: IntArray
    prob: FloatArray
    log_prob: FloatArray

    def weighted(self, growth: float) -> FloatArray:
        """``p_y · growth^y`` on the support, computed in the log domain."""
        return np.exp(self.log_prob + self.support * math.log(growth))

    @property
    def mean(self) -> float:
        return float(self.prob @ self.support)

    @property
    def second_moment(self) -> float:
        return float(self.prob @ self.support.astype(np.float64) ** 2)

    def dense(self, values: FloatArray | None = None) -> FloatArray:
        """``values`` (default the probabilities) indexed by y = 0 .. max(support), zero off the support."""
        out = np.zeros(int(self.support[-1]) + 1)
        out[self.support] = self.prob if values is None else values
        return out


@dataclass(frozen=True, kw_only=True)
class Channel:
    """Base of the transmission-time distributions. ``spec`` is the canonical CLI string form."""

    spec: str = field(init=False, default="")

    def pmf(self, growth: float = 1.0, tol: float = TAIL_TOL) -> Pmf:
        """The pmf, truncated for growth rate ``growth`` >= 1 (see the module docstring)."""
        raise NotImplementedError

    def sample(self, rng: np.random.Generator, n: int) -> IntArray:
        """Draw n i.i.d. transmission times (int64, all >= 1)."""
        raise NotImplementedError

    def moment_finite(self, growth: float) -> bool:
        """Whether ``E[growth^Y]`` is finite (always, for a bounded support)."""
        return True

    @property
    def mean(self) -> float:
        return self.pmf().mean


def _finite_pmf(support: IntArray, log_prob: FloatArray) -> Pmf:
    """A Pmf from log-probabilities on a (cut) support, renormalised to sum to 1."""
    keep = np.isfinite(log_prob)
    top = float(np.max(log_prob[keep]))
    log_prob = log_prob[keep] - (top + math.log(float(np.sum(np.exp(log_prob[keep] - top)))))
    return Pmf(support=support[keep].astype(np.int64), prob=np.exp(log_prob), log_prob=log_prob)


_lgamma = np.frompyfunc(math.lgamma, 1, 1)


def _log_gamma(x: FloatArray) -> FloatArray:
    return _lgamma(x).astype(np.float64)


def _tail_cut(log_w: Callable[[int], float], ratio_bound: Callable[[int], float], start: int, tol: float) -> int:
    """The first N >= start whose tail ``Σ_{k>=N} w_k <= tol``, for log-weights ``log_w`` (summing to 1).

    ``ratio_bound(N)`` bounds ``w_{k+1} / w_k`` for every k >= N, so the tail is at most
    ``w_N / (1 - ratio_bound(N))``, a geometric bound.
    """
    n = start
    while True:
        ratio = ratio_bound(n)
        if ratio < 1.0 and log_w(n) - math.log1p(-ratio) <= math.log(tol):
            return n
        n += 1
        if n > MAX_SUPPORT:
            return n


def _check_longest(longest: int, what: str, hint: str = "") -> None:
    """A bounded support must fit the tables the theory and the policies build (MAX_SUPPORT slots)."""
    if longest > MAX_SUPPORT:
        raise ConfigError(
            f"{what}: a transmission time of {longest:,} slots is longer than the longest this toolkit "
            f"evaluates exactly ({MAX_SUPPORT:,} slots){hint}"
        )


def _check_cut(n: int, name: str) -> int:
    if n > MAX_SUPPORT:
        raise ConfigError(
            f"{name}: the tail is too heavy to evaluate exactly (the support would need {n} points, "
            f"more than {MAX_SUPPORT}); the system is too close to the finiteness boundary"
        )
    return max(n, 1)


@dataclass(frozen=True, kw_only=True)
class Geometric(Channel):
    """``geometric:p=…``: P(Y = y) = p (1-p)^(y-1), y >= 1; E[Y] = 1/p."""

    p: float

    def __post_init__(self) -> None:
        if not (0.0 < self.p <= 1.0):
            raise ConfigError(f"geometric: p must be in (0, 1], got {self.p}")
        object.__setattr__(self, "spec", f"geometric:p={self.p!r}")

    def moment_finite(self, growth: float) -> bool:
        return (1.0 - self.p) * growth < 1.0

    def pmf(self, growth: float = 1.0, tol: float = TAIL_TOL) -> Pmf:
        qr = (1.0 - self.p) * growth
        if qr >= 1.0:
            raise ConfigError(f"{self.spec}: E[r^Y] is infinite for r = {growth:.6g}")
        # weighted tail / E[r^Y] = (q r)^N exactly
        n = 1 if qr == 0.0 else math.ceil(math.log(tol) / math.log(qr))
        n = _check_cut(n, self.spec)
        y = np.arange(1, n + 1, dtype=np.int64)
        if self.p == 1.0:
            return _finite_pmf(y[:1], np.zeros(1))
        return _finite_pmf(y, math.log(self.p) + (y - 1) * math.log1p(-self.p))

    def sample(self, rng: np.random.Generator, n: int) -> IntArray:
        return rng.geometric(self.p, size=n).astype(np.int64)


@dataclass(frozen=True, kw_only=True)
class Deterministic(Channel):
    """``deterministic:y=…``: Y = y always."""

    y: int

    def __post_init__(self) -> None:
        if self.y < 1:
            raise ConfigError(f"deterministic: y must be an integer >= 1 (slots), got {self.y}")
        _check_longest(self.y, "deterministic")
        object.__setattr__(self, "spec", f"deterministic:y={self.y}")

    def pmf(self, growth: float = 1.0, tol: float = TAIL_TOL) -> Pmf:
        return _finite_pmf(np.array([self.y]), np.zeros(1))

    def sample(self, rng: np.random.Generator, n: int) -> IntArray:
        return np.full(n, self.y, dtype=np.int64)


@dataclass(frozen=True, kw_only=True)
class Uniform(Channel):
    """``uniform:low=…,high=…``: Y uniform on the integers low .. high (both included)."""

    low: int
    high: int

    def __post_init__(self) -> None:
        if self.low < 1:
            raise ConfigError(f"uniform: low must be >= 1 (a transmission takes at least one slot), got {self.low}")
        if self.high < self.low:
            raise ConfigError(f"uniform: high must be >= low, got low={self.low}, high={self.high}")
        _check_longest(self.high, "uniform")
        object.__setattr__(self, "spec", f"uniform:low={self.low},high={self.high}")

    def pmf(self, growth: float = 1.0, tol: float = TAIL_TOL) -> Pmf:
        y = np.arange(self.low, self.high + 1, dtype=np.int64)
        return _finite_pmf(y, np.zeros(y.size))

    def sample(self, rng: np.random.Generator, n: int) -> IntArray:
        return rng.integers(self.low, self.high, size=n, endpoint=True, dtype=np.int64)


@dataclass(frozen=True, kw_only=True)
class Poisson(Channel):
    """``poisson:mean=…``: Y = 1 + Poisson(mean - 1), so E[Y] = mean >= 1."""

    mean_slots: float

    def __post_init__(self) -> None:
        if not (self.mean_slots >= 1.0 and math.isfinite(self.mean_slots)):
            raise ConfigError(f"poisson: mean must be >= 1 (Y = 1 + Poisson(mean - 1)), got {self.mean_slots}")
        object.__setattr__(self, "spec", f"poisson:mean={self.mean_slots!r}")

    def pmf(self, growth: float = 1.0, tol: float = TAIL_TOL) -> Pmf:
        lam = self.mean_slots - 1.0
        if lam == 0.0:
            return _finite_pmf(np.array([1]), np.zeros(1))
        # p_k r^k ∝ Poisson(λ r) pmf: cut where that distribution's tail is below tol
        mu = lam * growth
        n_k = _tail_cut(
            lambda k: -mu + k * math.log(mu) - math.lgamma(k + 1),
            lambda k: mu / (k + 1),
            math.ceil(mu),
            tol,
        )
        n = _check_cut(n_k, self.spec)
        k = np.arange(0, n, dtype=np.float64)
        return _finite_pmf(np.arange(1, n + 1), -lam + k * math.log(lam) - _log_gamma(k + 1))

    def sample(self, rng: np.random.Generator, n: int) -> IntArray:
        return 1 + rng.poisson(self.mean_slots - 1.0, size=n).astype(np.int64)


@dataclass(frozen=True, kw_only=True)
class NegBin(Channel):
    """``negbin:r=…,p=…``: Y = 1 + NB(r, p), NB the number of failures before the r-th success.

    E[Y] = 1 + r (1-p) / p.
    """

    r: float
    p: float

    def __post_init__(self) -> None:
        if not (self.r > 0 and math.isfinite(self.r)):
            raise ConfigError(f"negbin: r must be > 0, got {self.r}")
        if not (0.0 < self.p <= 1.0):
            raise ConfigError(f"negbin: p must be in (0, 1], got {self.p}")
        object.__setattr__(self, "spec", f"negbin:r={self.r!r},p={self.p!r}")

    def moment_finite(self, growth: float) -> bool:
        return (1.0 - self.p) * growth < 1.0

    def pmf(self, growth: float = 1.0, tol: float = TAIL_TOL) -> Pmf:
        qr = (1.0 - self.p) * growth
        if qr >= 1.0:
            raise ConfigError(f"{self.spec}: E[r^Y] is infinite for r = {growth:.6g}")
        if self.p == 1.0:
            return _finite_pmf(np.array([1]), np.zeros(1))
        # p_k s^k ∝ NB(r, 1 - q s) pmf: cut where that distribution's tail is below tol
        r = self.r

        def log_nb(k: float, p: float) -> float:
            return math.lgamma(k + r) - math.lgamma(r) - math.lgamma(k + 1) + r * math.log(p) + k * math.log1p(-p)

        n_k = _tail_cut(
            lambda k: log_nb(k, 1.0 - qr),
            lambda k: qr * max(1.0, (k + r) / (k + 1)),
            0,
            tol,
        )
        n = _check_cut(n_k, self.spec)
        k = np.arange(0, n, dtype=np.float64)
        log_prob = (
            _log_gamma(k + r) - math.lgamma(r) - _log_gamma(k + 1) + r * math.log(self.p) + k * math.log1p(-self.p)
        )
        return _finite_pmf(np.arange(1, n + 1), log_prob)

    def sample(self, rng: np.random.Generator, n: int) -> IntArray:
        return 1 + rng.negative_binomial(self.r, self.p, size=n).astype(np.int64)


@dataclass(frozen=True, kw_only=True)
class Explicit(Channel):
    """``pmf:1=0.2,3=0.8``: an explicit pmf; the weights must sum to 1."""

    values: tuple[int, ...]
    weights: tuple[float, ...]
    label: str = "pmf"

    def __post_init__(self) -> None:
        if not self.values:
            raise ConfigError(f"{self.label}: at least one value is needed")
        for v in self.values:
            if v < 1:
                raise ConfigError(f"{self.label}: transmission times must be integers >= 1 (slots), got {v}")
        for w in self.weights:
            if not (w >= 0.0 and math.isfinite(w)):
                raise ConfigError(f"{self.label}: weights must be non-negative numbers, got {w}")
        if len(set(self.values)) != len(self.values):
            raise ConfigError(f"{self.label}: a transmission time is listed twice")
        _check_longest(max(self.values), self.label)
        total = math.fsum(self.weights)
        if self.label == "pmf" and abs(total - 1.0) > 1e-9:
            raise ConfigError(f"pmf: the weights must sum to 1, they sum to {total:.12g}")
        if self.label == "pmf":
            body = ",".join(f"{v}={w!r}" for v, w in zip(self.values, self.weights, strict=True))
            object.__setattr__(self, "spec", f"pmf:{body}")

    def pmf(self, growth: float = 1.0, tol: float = TAIL_TOL) -> Pmf:
        order = np.argsort(self.values)
        support = np.asarray(self.values, dtype=np.int64)[order]
        with np.errstate(divide="ignore"):
            log_prob = np.log(np.asarray(self.weights, dtype=np.float64)[order])
        return _finite_pmf(support, log_prob)

    def sample(self, rng: np.random.Generator, n: int) -> IntArray:
        pmf = self.pmf()
        return pmf.support[rng.choice(pmf.support.size, size=n, p=pmf.prob)]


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
            _check_longest(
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


def empirical(path: str, slot_ns: int | None = None) -> Explicit:
    """``empirical:path=FILE[,slot_ns=…]``: the empirical distribution of measured delays."""
    delays = read_delays(Path(path), slot_ns)
    values, counts = np.unique(delays, return_counts=True)
    spec = f"empirical:path={path}" + ("" if slot_ns is None else f",slot_ns={slot_ns}")
    ch = Explicit(
        values=tuple(int(v) for v in values),
        weights=tuple(float(c) / delays.size for c in counts),
        label="empirical",
    )
    object.__setattr__(ch, "spec", spec)
    return ch


class ChannelWarning(UserWarning):
    """Something a run should know about its channel: a delay trace that ran out and is cycled."""


MCAP_MAGIC = b"\x89MCAP0\r\n"
_STREAMS_KEPT = 1024  # a trace remembers the positions of this many random streams


def _state_key(rng: np.random.Generator) -> object:
    """A hashable fingerprint of a generator's state."""

    def freeze(value: object) -> object:
        if isinstance(value, dict):
            return tuple(sorted((k, freeze(v)) for k, v in value.items()))
        if isinstance(value, np.ndarray):
            return (value.dtype.str, value.tobytes())
        if isinstance(value, list | tuple):
            return tuple(freeze(v) for v in value)
        return value

    return freeze(rng.bit_generator.state)


def _advance(rng: np.random.Generator, n: int) -> None:
    """Move a generator n steps on (``advance`` where the bit generator has it, else n raw draws)."""
    bits = rng.bit_generator
    advance = getattr(bits, "advance", None)
    if advance is not None:
        advance(n)
    elif n:
        bits.random_raw(n)


@dataclass(frozen=True, kw_only=True, eq=False)
class Trace(Channel):
    """``trace:path=FILE[,slot_ns=…]``: a measured delay sequence, replayed in order.

    FILE is a delay file (the format of :func:`read_delays`) or an MCAP log, whose
    ``/channel/departure`` transmission times are taken in packet order. The pmf — what the
    theory and the policies that need one (``meas``, ``optimal``) see — is the empirical
    distribution of the sequence. That treats the delays as i.i.d.; a bursty trace is not, and a
    run over it may differ from that theory by more than its confidence interval.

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
        The sequence, every value >= 1.
    """

    path: str
    slot_ns: int | None = None
    delays: IntArray = field(repr=False)
    _pmf: Pmf = field(init=False, repr=False)
    _positions: dict[object, int] = field(init=False, repr=False, default_factory=dict)

    def __post_init__(self) -> None:
        delays = np.array(self.delays, dtype=np.int64).reshape(-1)
        if delays.size == 0:
            raise ConfigError(f"trace: {self.path} holds no delays")
        if np.any(delays < 1):
            i = int(np.argmax(delays < 1))
            raise ConfigError(
                f"trace: delay {i + 1} of {self.path} is {int(delays[i])} slots; transmission times must be >= 1"
            )
        _check_longest(int(delays.max()), f"trace: {self.path}")
        delays.setflags(write=False)
        object.__setattr__(self, "delays", delays)
        values, counts = np.unique(delays, return_counts=True)
        object.__setattr__(self, "_pmf", _finite_pmf(values, np.log(counts / delays.size)))
        suffix = "" if self.slot_ns is None else f",slot_ns={self.slot_ns}"
        object.__setattr__(self, "spec", f"trace:path={self.path}{suffix}")

    def pmf(self, growth: float = 1.0, tol: float = TAIL_TOL) -> Pmf:
        return self._pmf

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
        start = self._positions.get(_state_key(rng), 0)
        out = self.take(start, n)
        _advance(rng, n)
        if len(self._positions) >= _STREAMS_KEPT:
            self._positions.pop(next(iter(self._positions)))
        self._positions[_state_key(rng)] = start + n
        return out


def _is_mcap(path: Path) -> bool:
    if path.suffix.lower() == ".mcap":
        return True
    try:
        with path.open("rb") as fh:
            return fh.read(len(MCAP_MAGIC)) == MCAP_MAGIC
    except OSError:
        return False  # read_delays says why


LogDelays = Callable[[Path], IntArray]
"""Reads the delays Y_k of an MCAP log (the log-reading layer's job, handed in by the commands)."""


def trace(path: str, slot_ns: int | None = None, *, log_delays: LogDelays | None = None) -> Trace:
    """``trace:path=FILE[,slot_ns=…]``: the delays of a delay file or of an MCAP log, replayed in order.

    An MCAP log's delays are read by ``log_delays`` (channels are mathematics and read no logs:
    the commands pass :func:`aoi_trace.recorders.log_delays.logged_transmissions`).
    """
    file = Path(path)
    if _is_mcap(file):
        if slot_ns is not None:
            raise ConfigError("trace: slot_ns applies to a delay file; an MCAP log's transmission times are in slots")
        if log_delays is None:
            raise ConfigError(f"trace: {path} is an MCAP log, and reading its delays needs the log reader")
        delays = log_delays(file)
    else:
        delays = read_delays(file, slot_ns)
    return Trace(path=path, slot_ns=slot_ns, delays=delays)


def _parse_kv(body: str, name: str) -> dict[str, str]:
    out: dict[str, str] = {}
    for part in body.split(","):
        if not part.strip():
            continue
        key, sep, value = part.partition("=")
        if not sep:
            raise ConfigError(f"{name}: expected key=value, got {part!r}")
        out[key.strip()] = value.strip()
    return out


def _num(kv: dict[str, str], key: str, name: str, kind: type = float) -> float:
    if key not in kv:
        raise ConfigError(f"{name}: missing {key}=…")
    try:
        if kind is int:
            value = float(kv[key])
            if not value.is_integer():
                raise ValueError
            return int(value)
        return float(kv[key])
    except ValueError as exc:
        raise ConfigError(
            f"{name}: {key} must be {'an integer' if kind is int else 'a number'}, got {kv[key]!r}"
        ) from exc


_KEYS = {
    "geometric": {"p"},
    "deterministic": {"y"},
    "uniform": {"low", "high"},
    "poisson": {"mean"},
    "negbin": {"r", "p"},
    "empirical": {"path", "slot_ns"},
    "trace": {"path", "slot_ns"},
}


def parse_channel(text: str, *, log_delays: LogDelays | None = None) -> Channel:
    """Parse a CLI channel string such as ``geometric:p=0.1`` or ``pmf:1=0.2,3=0.8``.

    ``log_delays`` reads the delays of a ``trace:`` over an MCAP log (see :func:`trace`).
    """
    name, _, body = text.strip().partition(":")
    name = name.strip().lower()
    if name == "pmf":
        kv = _parse_kv(body, "pmf")
        try:
            values = tuple(int(k) for k in kv)
            weights = tuple(float(v) for v in kv.values())
        except ValueError as exc:
            raise ConfigError(f"pmf: expected integer=probability pairs, got {body!r}") from exc
        return Explicit(values=values, weights=weights)
    if name not in _KEYS:
        known = ", ".join(sorted([*_KEYS, "pmf"]))
        raise ConfigError(f"unknown channel {name!r} in {text!r} (known: {known})")
    kv = _parse_kv(body, name)
    unknown = set(kv) - _KEYS[name]
    if unknown:
        raise ConfigError(
            f"{name}: unknown parameter {sorted(unknown)[0]!r} (expected {', '.join(sorted(_KEYS[name]))})"
        )
    if name == "geometric":
        return Geometric(p=_num(kv, "p", name))
    if name == "deterministic":
        return Deterministic(y=int(_num(kv, "y", name, int)))
    if name == "uniform":
        return Uniform(low=int(_num(kv, "low", name, int)), high=int(_num(kv, "high", name, int)))
    if name == "poisson":
        return Poisson(mean_slots=_num(kv, "mean", name))
    if name == "negbin":
        return NegBin(r=_num(kv, "r", name), p=_num(kv, "p", name))
    if "path" not in kv:
        raise ConfigError(f"{name}: missing path=FILE")
    slot_ns = int(_num(kv, "slot_ns", name, int)) if "slot_ns" in kv else None
    if slot_ns is not None and slot_ns <= 0:
        raise ConfigError(f"{name}: slot_ns must be > 0, got {slot_ns}")
    if name == "trace":
        return trace(kv["path"], slot_ns, log_delays=log_delays)
    return empirical(kv["path"], slot_ns)
