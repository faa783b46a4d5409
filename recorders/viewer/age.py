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


def send_age(
    rec: rr.RecordingStream, series: Sequence[AgeSeries], *, max_points: int | None = DEFAULT_MAX_POINTS
) -> dict[str, int]:
    """Send each topic's saw-tooth, receptions and figures; return the rows sent per entity."""
    import rerun as rr  # heavy to import (docs/performance.md): imported only when a view is made

    limit = DEFAULT_MAX_POINTS if max_points is None else max_points
    rows: dict[str, int] = {}
    for s in series:
        aoi, marks, doc = entity(s.topic, "aoi"), entity(s.topic, "receptions"), entity(s.topic, "figures")
        rec.log(aoi, rr.SeriesLines(colors=[AOI_COLOR], names=[f"AoI of {s.topic} (s)"], widths=[1.5]), static=True)
        rec.log(
            marks,
            rr.SeriesPoints(
                colors=[RECEPTION_COLOR], names=["reception: delay r - g (s)"], markers=["Circle"], marker_sizes=[2.0]
            ),
            static=True,
        )
        rec.log(doc, rr.TextDocument(s.figures, media_type=rr.MediaType.MARKDOWN), static=True)
        times, ages = envelope(*sawtooth(s.generation_ns, s.reception_ns), limit)
        order = np.argsort(s.reception_ns, kind="stable")
        r = s.reception_ns[order]
        delay = (r - s.generation_ns[order]).astype(np.float64) / 1e9
        mt, mv = envelope(r, delay, limit)
        for name, t, v in ((aoi, times, ages), (marks, mt, mv)):
            if t.size:
                rec.send_columns(
                    name,
                    indexes=[rr.TimeColumn(TIMELINE, timestamp=_timestamps(t))],
                    columns=rr.Scalars.columns(scalars=v),
                )
            rows[name] = int(t.size)
    return rows


__all__ = ["TIMELINE", "AgeSeries", "age_blueprint", "entity", "envelope", "sawtooth", "send_age"]
