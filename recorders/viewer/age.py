"""Stamps → Rerun: each topic's AoI saw-tooth with its receptions as markers, on the log-time timeline.

For a topic with generation times g_i and reception times r_i (ns, from
:func:`aoi_trace.recorders.bags.stamps.read_stamps`), the age Δ(t) = t − max{g_i : r_i ≤ t} rises with
slope 1 between receptions and drops at each one that brings a fresher g (docs/theory.md §The age
of foreign logs). It is sent as a line through two points per reception time u_j: the age just
before (u_j − G_{j−1}, 1 ns earlier) and just after (u_j − G_j), so the viewer draws the
saw-tooth exactly; each reception is a marker at its own delay r_i − g_i (on the line when it
lowered the age, above it when it came out of order). Values in seconds. One view per topic, the
figures of ``aoi-trace age`` (Markdown, made by the command) beside them.

Entities, per topic T (``/reading`` → ``/age/reading/...``):

================================ ============================================================
``/age<T>/aoi``                   the saw-tooth Δ(t), s
``/age<T>/receptions``            one point per message at r_i, value r_i − g_i, s
``/age<T>/figures``               the topic's figures (static Markdown)
================================ ============================================================

Every series goes out in one ``send_columns`` call on the ``log_time`` timeline (a timestamp).
Longer than ``max_points`` rows, a series keeps the minimum and maximum of each bucket of rows.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from aoi_trace.arrays import FloatArray, IntArray

from . import DEFAULT_MAX_POINTS

if TYPE_CHECKING:
    import rerun as rr
    import rerun.blueprint as rrb


TIMELINE = "log_time"
AOI_COLOR = (230, 25, 75)
RECEPTION_COLOR = (0, 110, 220)


@dataclass(frozen=True, kw_only=True)
class AgeSeries:
    """One topic to show: its times and the Markdown of its figures."""

    topic: str
    generation_ns: IntArray = field(repr=False)
    reception_ns: IntArray = field(repr=False)
    figures: str = ""


def entity(topic: str, leaf: str) -> str:
    """``/age<topic>/<leaf>``."""
    return f"/age/{topic.strip('/')}/{leaf}" if topic.strip("/") else f"/age/{leaf}"


def sawtooth(g: IntArray, r: IntArray) -> tuple[IntArray, FloatArray]:
    """The saw-tooth's vertices: times (ns) and ages (s), two per reception time after the first.

    ``g`` and ``r`` in any order; receptions at one time are one drop, to the freshest g.
    """
    order = np.argsort(r, kind="stable")
    g, r = g[order], r[order]
    if r.size == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0)
    freshest = np.maximum.accumulate(g)
    last = np.flatnonzero(np.append(r[1:] != r[:-1], True))
    u, G = r[last], freshest[last]
    times = np.empty(2 * u.size - 1, dtype=np.int64)
    ages = np.empty(2 * u.size - 1, dtype=np.float64)
    times[0], ages[0] = u[0], float(u[0] - G[0]) / 1e9
    times[1::2], ages[1::2] = u[1:] - 1, (u[1:] - G[:-1]).astype(np.float64) / 1e9  # just before
    times[2::2], ages[2::2] = u[1:], (u[1:] - G[1:]).astype(np.float64) / 1e9  # just after
    return times, ages


def envelope(times: IntArray, values: FloatArray, max_points: int) -> tuple[IntArray, FloatArray]:
    """At most ``max_points`` rows: per bucket of consecutive rows, its minimum and its maximum, in time order."""
    n = values.size
    if max_points <= 0 or n <= max_points:
        return times, values
    size = -(-2 * n // max_points)  # rows per bucket, two kept per bucket
    full = n // size
    idx = np.arange(full * size).reshape(full, size)
    lo = idx[np.arange(full), np.argmin(values[: full * size].reshape(full, size), axis=1)]
    hi = idx[np.arange(full), np.argmax(values[: full * size].reshape(full, size), axis=1)]
    keep = np.unique(np.concatenate([lo, hi, np.arange(full * size, n)]))
    return times[keep], values[keep]


def age_blueprint(topics: Sequence[str]) -> rrb.Blueprint:
    """One time-series view per topic (saw-tooth and receptions), the figures of each beside it."""
    import rerun.blueprint as rrb  # heavy to import (docs/performance.md): imported only when a view is made

    unbounded = rrb.TimeRangeBoundary.infinite
    rows = [
        rrb.Horizontal(
            rrb.TimeSeriesView(
                name=f"AoI of {t}",
                origin="/",
                contents=[entity(t, "aoi"), entity(t, "receptions")],
                plot_legend=rrb.Corner2D.LeftTop,
                axis_x=rrb.TimeAxis(view_range=rrb.TimeRange(start=unbounded(), end=unbounded())),
                time_ranges=[rrb.VisibleTimeRange(TIMELINE, start=unbounded(), end=unbounded())],
            ),
            rrb.TextDocumentView(name=f"{t}: figures", origin=entity(t, "figures")),
            column_shares=[3, 1],
        )
        for t in topics
    ]
    return rrb.Blueprint(rrb.Vertical(*rows), rrb.TimePanel(timeline=TIMELINE), collapse_panels=True)


def _timestamps(ns: IntArray) -> Any:
    return ns.astype("datetime64[ns]")


def _style(rec: rr.RecordingStream, topic: str) -> None:
    """A topic's series' names and colours (static, once)."""
    import rerun as rr  # heavy to import (docs/performance.md): imported only when a view is made

    rec.log(
        entity(topic, "aoi"),
        rr.SeriesLines(colors=[AOI_COLOR], names=[f"AoI of {topic} (s)"], widths=[1.5]),
        static=True,
    )
    rec.log(
        entity(topic, "receptions"),
        rr.SeriesPoints(
            colors=[RECEPTION_COLOR], names=["reception: delay r - g (s)"], markers=["Circle"], marker_sizes=[2.0]
        ),
        static=True,
    )


def _send(rec: rr.RecordingStream, name: str, t: IntArray, v: FloatArray) -> int:
    import rerun as rr  # heavy to import (docs/performance.md): imported only when a view is made

    if t.size:
        rec.send_columns(
            name, indexes=[rr.TimeColumn(TIMELINE, timestamp=_timestamps(t))], columns=rr.Scalars.columns(scalars=v)
        )
    return int(t.size)


def _figures(rec: rr.RecordingStream, s: AgeSeries) -> None:
    import rerun as rr  # heavy to import (docs/performance.md): imported only when a view is made

    rec.log(entity(s.topic, "figures"), rr.TextDocument(s.figures, media_type=rr.MediaType.MARKDOWN), static=True)


def send_age(
    rec: rr.RecordingStream, series: Sequence[AgeSeries], *, max_points: int | None = DEFAULT_MAX_POINTS
) -> dict[str, int]:
    """Send each topic's saw-tooth, receptions and figures; return the rows sent per entity."""
    limit = DEFAULT_MAX_POINTS if max_points is None else max_points
    rows: dict[str, int] = {}
    for s in series:
        aoi, marks = entity(s.topic, "aoi"), entity(s.topic, "receptions")
        _style(rec, s.topic)
        _figures(rec, s)
        times, ages = envelope(*sawtooth(s.generation_ns, s.reception_ns), limit)
        order = np.argsort(s.reception_ns, kind="stable")
        r = s.reception_ns[order]
        delay = (r - s.generation_ns[order]).astype(np.float64) / 1e9
        mt, mv = envelope(r, delay, limit)
        rows[aoi] = _send(rec, aoi, times, ages)
        rows[marks] = _send(rec, marks, mt, mv)
    return rows


class AgeStream:
    """The saw-tooth of topics still being recorded, sent a refresh at a time: only what is new since the last.

    Each :meth:`send` takes every topic's stamps so far (the arrays grow by appending, as
    :mod:`aoi_trace.recorders.bags.live` reads them) and sends the saw-tooth's vertices after the
    last one sent and the receptions after the last one sent; the figures are replaced. A
    recorder writes in reception order, so the pieces sent make up the saw-tooth of the whole
    recording; a reception older than one already shown is drawn as a marker, and the line is
    not redrawn behind it. ``max_points`` bounds each piece (:func:`envelope`).
    """

    def __init__(self, rec: rr.RecordingStream, *, max_points: int | None = DEFAULT_MAX_POINTS) -> None:
        self.rec = rec
        self.limit = DEFAULT_MAX_POINTS if max_points is None else max_points
        self.until: dict[str, int] = {}  # the time (ns) of each topic's last vertex sent
        self.received: dict[str, int] = {}  # each topic's receptions sent
        self.rows: dict[str, int] = {}  # the rows sent per entity, so far

    def send(self, series: Sequence[AgeSeries]) -> dict[str, int]:
        """Send what is new of each topic; the rows sent per entity in this call."""
        sent: dict[str, int] = {}
        for s in series:
            aoi, marks = entity(s.topic, "aoi"), entity(s.topic, "receptions")
            if s.topic not in self.received:
                _style(self.rec, s.topic)
                self.received[s.topic] = 0
            _figures(self.rec, s)
            times, ages = sawtooth(s.generation_ns, s.reception_ns)
            last = self.until.get(s.topic)
            if last is not None:
                keep = times > last
                times, ages = times[keep], ages[keep]
            if times.size:
                self.until[s.topic] = int(times[-1])
            done = self.received[s.topic]
            g, r = s.generation_ns[done:], s.reception_ns[done:]
            self.received[s.topic] = int(s.reception_ns.size)
            delay = (r - g).astype(np.float64) / 1e9
            sent[aoi] = _send(self.rec, aoi, *envelope(times, ages, self.limit))
            sent[marks] = _send(self.rec, marks, *envelope(r, delay, self.limit))
        for name, n in sent.items():
            self.rows[name] = self.rows.get(name, 0) + n
        return sent


def send_blueprint(rec: rr.RecordingStream, topics: Sequence[str]) -> None:
    """The layout of these topics (a topic that appeared while following gets its view)."""
    import rerun as rr  # heavy to import (docs/performance.md): imported only when a view is made

    rr.send_blueprint(age_blueprint(topics), recording=rec)


__all__ = [
    "TIMELINE",
    "AgeSeries",
    "AgeStream",
    "age_blueprint",
    "entity",
    "envelope",
    "sawtooth",
    "send_age",
    "send_blueprint",
]
