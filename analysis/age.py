"""The age of foreign logs: delays, the AoI saw-tooth and E[f(Δ)] of a topic's (g_i, r_i).

Pure functions on arrays of generation times g_i and reception times r_i (integers, ns), as
:func:`aoi_trace.recorders.bags.stamps.read_stamps` reads them (docs/theory.md §The age of foreign logs):

- the delays r_i − g_i;
- the AoI Δ(t) = t − max{g_i : r_i ≤ t}, integrated exactly over [r_first, r_last): between two
  receptions it rises with slope 1, so the integral is a sum of trapezoids; a reception whose g is
  not fresher than one received before (out of order, or a repeated stamp) does not lower it — the
  freshest g counts;
- the mean peak AoI: the mean of Δ just before each reception that lowers it;
- the inter-reception times;
- with a plant's f (:class:`aoi_trace.model.FTable`): E[f(Δ)] of the slotted age, with
  t0 = the first generation time, slot(t) = floor((t − t0)/slot_ns) and
  Δ_n = n − max{slot(g_i) : slot(r_i) ≤ n} for every slot n from the first reception's to the
  last's — the time-average squared estimation error an estimator of that plant would have if this
  topic carried its samples (docs/theory.md §The renewal formula).

Receptions at the same log time are one event (the age drops once, to the freshest of them).
Negative delays (a stamp after its reception: the clocks disagree) are counted and warned about;
so are constant stamps, with which the age only grows and means nothing.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from aoi_trace.arrays import IntArray
from aoi_trace.errors import ConfigError
from aoi_trace.model import FTable

QUANTILES = (0.5, 0.9, 0.99)
MAX_AGE_SLOTS = 2_000_000  # the slotted age's f table is built up to the largest age: bound it
_PARALLEL = 1 << 18  # from this many messages on, age() computes the delays on a second thread


@dataclass(frozen=True, kw_only=True)
class Delays:
    """The delays r_i − g_i in seconds: count, mean, min, max, quantiles (``p50``, ``p90``, ``p99``)."""

    count: int
    mean_s: float
    min_s: float
    max_s: float
    quantiles_s: dict[str, float]
    negative: int

    def to_json(self) -> dict[str, Any]:
        return {
            "count": self.count,
            "mean_s": self.mean_s,
            "min_s": self.min_s,
            "max_s": self.max_s,
            "quantiles_s": dict(self.quantiles_s),
            "negative": self.negative,
        }


@dataclass(frozen=True, kw_only=True)
class Gaps:
    """The inter-reception times r_{i+1} − r_i (in reception order), in seconds."""

    count: int
    mean_s: float | None
    min_s: float | None
    max_s: float | None

    def to_json(self) -> dict[str, Any]:
        return {"count": self.count, "mean_s": self.mean_s, "min_s": self.min_s, "max_s": self.max_s}


@dataclass(frozen=True, kw_only=True)
class Age:
    """The age of one topic.

    Attributes
    ----------
    messages : int
    delays : Delays
    span_s : float
        r_last − r_first, the interval the time average is over.
    mean_aoi_s : float or None
        The time-average AoI over [r_first, r_last) (None for fewer than two reception times).
    mean_peak_aoi_s : float or None
        The mean of the age just before each reception that lowers it (None when none does).
    peaks : int
        The receptions that lower the age (after the first).
    stale : int
        Receptions that do not: out of order (an older g than one already received) or a repeated stamp.
    out_of_order : int
        Of those, the receptions of a strictly older g.
    inter_reception : Gaps
    constant_stamps : bool
        Every stamp is the same (the age is then meaningless).
    warnings : tuple of str
    """

    messages: int
    delays: Delays
    span_s: float
    mean_aoi_s: float | None
    mean_peak_aoi_s: float | None
    peaks: int
    stale: int
    out_of_order: int
    inter_reception: Gaps
    constant_stamps: bool
    warnings: tuple[str, ...]


def _check(g: IntArray, r: IntArray) -> tuple[IntArray, IntArray]:
    g = np.asarray(g, dtype=np.int64).reshape(-1)
    r = np.asarray(r, dtype=np.int64).reshape(-1)
    if g.shape != r.shape:
        raise ConfigError(f"generation and reception times must have the same length, got {g.size} and {r.size}")
    return g, r


def reception_order(g: IntArray, r: IntArray) -> tuple[IntArray, IntArray]:
    """(g, r) sorted by reception time; receptions at the same time keep their file order."""
    g, r = _check(g, r)
    if r.size < 2 or bool(np.all(r[1:] >= r[:-1])):
        return g, r  # already in reception order (as a recorder writes): no sort
    order = np.argsort(r, kind="stable")
    return g[order], r[order]


def _events(g: IntArray, r: IntArray) -> tuple[IntArray, IntArray]:
    """Per distinct reception time u_j (in order), the freshest generation time received by then, G_j."""
    freshest = np.maximum.accumulate(g)
    last = np.flatnonzero(np.append(r[1:] != r[:-1], True))
    return r[last], freshest[last]


def delays(g: IntArray, r: IntArray, quantiles: tuple[float, ...] = QUANTILES) -> Delays:
    """The delays r_i − g_i, in seconds (empty input: count 0 and NaNs)."""
    g, r = _check(g, r)
    return _delays(g, r, quantiles)


def _delays(g: IntArray, r: IntArray, quantiles: tuple[float, ...] = QUANTILES) -> Delays:
    d = np.empty(r.size, dtype=np.float64)
    np.subtract(r, g, out=d, casting="unsafe")  # (r - g).astype(float), with no temporary
    d /= 1e9
    if d.size == 0:
        nan = float("nan")
        return Delays(count=0, mean_s=nan, min_s=nan, max_s=nan, quantiles_s={}, negative=0)
    mean = float(np.mean(d))  # before the sort: the pairwise sum in file order
    # np.quantile partitions its input around each order statistic it needs, which takes twice as
    # long as numpy's (SIMD) sort; on a sorted array it finds them at once. The quantiles of the
    # same values in any order are the same numbers, to the bit.
    d.sort()
    low, high = float(d[0]), float(d[-1])
    qs = np.quantile(d, quantiles, overwrite_input=True)  # d is ours: no copy of it
    return Delays(
        count=int(d.size),
        mean_s=mean,
        min_s=low,
        max_s=high,
        quantiles_s={f"p{round(q * 100):d}": float(v) for q, v in zip(quantiles, qs, strict=True)},
        negative=int(np.count_nonzero(r < g)),
    )


def mean_aoi(g: IntArray, r: IntArray) -> float | None:
    """The time-average AoI over [r_first, r_last), in seconds: the exact integral of the saw-tooth.

    On [u_j, u_{j+1}) between two reception times the age runs from u_j − G_j to u_{j+1} − G_j, so
    the integral is Σ_j (u_{j+1} − u_j)(u_j + u_{j+1} − 2 G_j)/2. None for fewer than two distinct
    reception times.
    """
    g, r = reception_order(g, r)
    if r.size == 0:
        return None
    u, G = _events(g, r)
    return _sawtooth(u, G, np.diff(u), G[1:] > G[:-1])[0]


def peak_aoi(g: IntArray, r: IntArray) -> tuple[float | None, int]:
    """The mean of the age just before each reception that lowers it (seconds), and how many do."""
    g, r = reception_order(g, r)
    if r.size == 0:
        return None, 0
    u, G = _events(g, r)
    _, peak, peaks = _sawtooth(u, G, np.diff(u), G[1:] > G[:-1])
    return peak, peaks


def inter_reception(r: IntArray) -> Gaps:
    """The times between consecutive receptions (sorted), in seconds."""
    r = np.asarray(r, dtype=np.int64).reshape(-1)
    if r.size >= 2 and not bool(np.all(r[1:] >= r[:-1])):
        r = np.sort(r)
    return _gaps(np.diff(r))


def _gaps(diff: IntArray) -> Gaps:
    """:func:`inter_reception` of the differences of the sorted reception times."""
    if diff.size == 0:
        return Gaps(count=0, mean_s=None, min_s=None, max_s=None)
    gaps = np.divide(diff, 1e9)  # diff.astype(float) / 1e9, in one pass
    return Gaps(count=int(gaps.size), mean_s=float(np.mean(gaps)), min_s=float(gaps.min()), max_s=float(gaps.max()))


def slotted_events(g: IntArray, r: IntArray, slot_ns: int) -> tuple[IntArray, IntArray]:
    """The slotted age's events: each distinct reception slot u_j and the freshest generation slot T_j by then.

    t0 is the first generation time, slot(t) = floor((t − t0)/slot_ns); Δ_n = n − T_j for
    u_j ≤ n < u_{j+1}.
    """
    if slot_ns < 1:
        raise ConfigError(f"--slot-ns must be >= 1 (nanoseconds per slot), got {slot_ns}")
    g, r = reception_order(g, r)
    if g.size == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    t0 = int(g.min())
    sg = (g - t0) // slot_ns
    sr = (r - t0) // slot_ns  # floor division: a reception before t0 (skew) is a negative slot
    return _events(sg, sr)


def ef_delta(g: IntArray, r: IntArray, f: FTable, slot_ns: int) -> float:
    """E[f(Δ)] over the slots n = u_first .. u_last of the slotted age (inf where f overflows).

    Σ_{n=u_j}^{u_{j+1}−1} f(n − T_j) = F(u_{j+1} − T_j) − F(u_j − T_j) with F(m) = Σ_{i<m} f(i),
    and the last slot adds f(u_last − T_last). A negative age (a stamp later than its reception,
    clock skew) counts as 0.
    """
    u, T = slotted_events(g, r, slot_ns)
    if u.size == 0:
        return float("nan")
    start = np.maximum(u[:-1] - T[:-1], 0)
    end = np.maximum(u[1:] - T[:-1], 0)
    last = np.maximum(u[-1:] - T[-1:], 0)
    top = int(max(end.max() if end.size else 0, last[0]))
    if top > MAX_AGE_SLOTS:
        raise ConfigError(
            f"the age reaches {top:,} slots of {slot_ns:,} ns; E[f(Δ)] is computed up to {MAX_AGE_SLOTS:,} "
            "slots of age: use longer slots (--slot-ns)"
        )
    with np.errstate(invalid="ignore", over="ignore"):
        total = float(np.sum(f.F(end) - f.F(start))) + float(f(last)[0])
    slots = int(u[-1] - u[0]) + 1
    return total / slots if not np.isnan(total) else float("inf")


def age(g: IntArray, r: IntArray) -> Age:
    """Everything :mod:`aoi_trace.analysis.age` says about one topic, with its warnings.

    The same figures as :func:`delays`, :func:`mean_aoi`, :func:`peak_aoi` and
    :func:`inter_reception` (to the bit), with each array pass done once: the reception times'
    differences serve the order check, the inter-reception times and the saw-tooth's widths; the
    freshest-g prefix maximum serves the stale counts and the events; and when no two receptions
    share a log time (the usual case) the events are the receptions themselves, with no gather.
    On a long topic the delays (their sort above all) are computed on a second thread beside the
    saw-tooth: numpy releases the GIL in both.
    """
    g, r = _check(g, r)
    n = int(g.size)
    gaps = np.diff(r)
    if n >= 2 and int(gaps.min()) < 0:
        g, r = reception_order(g, r)
        gaps = np.diff(r)
    if n >= _PARALLEL:
        with ThreadPoolExecutor(max_workers=1, thread_name_prefix="aoi-age") as pool:
            job = pool.submit(_delays, g, r)
            rest = _ages(g, r, gaps)
            dl = job.result()
    else:
        dl, rest = _delays(g, r), _ages(g, r, gaps)
    mean, peak, peaks, stale, out_of_order, constant = rest
    warnings: list[str] = []
    if dl.negative:
        warnings.append(
            f"{dl.negative:,} of {n:,} messages are stamped after they were received (delays down to "
            f"{dl.min_s * 1e3:.6g} ms): the sender's and the recorder's clocks disagree (skew); the ages "
            "below are computed as they are"
        )
    if constant:
        warnings.append(
            f"all {n:,} messages carry the same stamp ({int(g[0])} ns): the age only grows, and means nothing "
            "(is the stamp filled in by the sender?)"
        )
    return Age(
        messages=n,
        delays=dl,
        span_s=float(r[-1] - r[0]) / 1e9 if n else 0.0,
        mean_aoi_s=mean,
        mean_peak_aoi_s=peak,
        peaks=peaks,
        stale=stale,
        out_of_order=out_of_order,
        inter_reception=_gaps(gaps),
        constant_stamps=constant,
        warnings=tuple(warnings),
    )


def _ages(g: IntArray, r: IntArray, gaps: IntArray) -> tuple[float | None, float | None, int, int, int, bool]:
    """Of (g, r) in reception order: mean AoI, mean peak AoI, peaks, stale, out of order, constant stamps."""
    n = int(g.size)
    if n == 0:
        return None, None, 0, 0, 0, False
    freshest = np.maximum.accumulate(g)
    constant = n >= 2 and int(freshest[-1]) == int(g[0]) == int(g.min())  # max = min: all the same
    fresher = g[1:] > freshest[:-1]  # the receptions that bring a fresher g than any before
    stale = n - 1 - int(np.count_nonzero(fresher))
    out_of_order = int(np.count_nonzero(g[1:] < freshest[:-1]))
    if n < 2 or int(gaps.min()) > 0:
        # Every reception time distinct: each reception is an event, and the ones that lower the
        # age are the fresher ones (G_j > G_{j-1} exactly when g_j beats the prefix maximum).
        mean, peak, peaks = _sawtooth(r, freshest, gaps, fresher)
    else:
        last = np.flatnonzero(np.append(gaps != 0, True))
        u, G = r[last], freshest[last]
        mean, peak, peaks = _sawtooth(u, G, np.diff(u), G[1:] > G[:-1])
    return mean, peak, peaks, stale, out_of_order, constant


def _sawtooth(
    u: IntArray, G: IntArray, width: IntArray, lowers: NDArray[np.bool_]
) -> tuple[float | None, float | None, int]:
    """The time-average AoI and the mean peak AoI (seconds, and the peaks' count) of the events (u, G).

    ``width`` is diff(u), ``lowers`` G[1:] > G[:-1] (the events that lower the age). The integral is
    :func:`mean_aoi`'s sum of trapezoids; the age just before each event, u_{j+1} − G_j, serves both
    it and the peaks. The integer differences are cast into float buffers as they are computed (the
    values of ``(a - b).astype(float)``, with no temporaries).
    """
    if u.size < 2:
        return None, None, 0
    m = u.size - 1
    end = np.empty(m, dtype=np.float64)  # the age just before each event after the first
    np.subtract(u[1:], G[:-1], out=end, casting="unsafe")
    area = np.empty(m, dtype=np.float64)
    np.subtract(u[:-1], G[:-1], out=area, casting="unsafe")  # the age just after each event but the last
    np.add(area, end, out=area)
    np.multiply(width, area, out=area)  # width as a float, element by element
    mean = float(np.sum(area)) / 2.0 / float(u[-1] - u[0]) / 1e9
    before = end[lowers]
    if before.size == 0:
        return mean, None, 0
    return mean, float(np.mean(before)) / 1e9, int(before.size)


__all__ = [
    "Age",
    "Delays",
    "Gaps",
    "age",
    "delays",
    "ef_delta",
    "inter_reception",
    "mean_aoi",
    "peak_aoi",
    "reception_order",
    "slotted_events",
]
