"""The Rerun sink of a network (recorders/viewer/network.py): the channel's holder against a plain loop, the
same recording wherever the blocks are cut, each loop's series under /loop/i with its label and colour, and
a layout that shows every series."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest
import rerun as rr
from logs import read_rrd

from aoi_trace.network.model import read_network
from aoi_trace.network.simulator import simulate_network
from aoi_trace.recorders.viewer import network as nv
from aoi_trace.recorders.viewer import sink as rs

CELL = """
schedule = "cyclic:1,2,1,3"
[[loop]]
name = "slow"
A = 0.9
channel = "geometric:p=0.5"
[[loop]]
A = 1.05
channel = "pmf:1=0.5,3=0.5"
[[loop]]
name = "camera"
A = [[1.0, 0.1], [0.0, 0.8]]
channel = "uniform:low=1,high=2"
"""
SLOTS = 2_000


def plain_holder(slots: int, start: list[int], end: list[int], loop: list[int]) -> list[int]:
    """The loop in flight in each slot 0 .. slots - 1, by filling each packet's slots one by one."""
    out = [0] * slots
    for s, e, i in zip(start, end, loop, strict=True):
        for n in range(s, min(e, slots)):
            assert out[n] == 0, "one packet in flight at a time"
            out[n] = i
    return out


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_holder_per_slot_matches_a_plain_loop_with_idle_gaps(seed: int) -> None:
    rng = np.random.default_rng(seed)
    lengths, gaps = rng.integers(1, 6, 60), rng.integers(0, 3, 60)  # gaps: slots with no packet in flight
    start = np.cumsum(np.concatenate(([3], (lengths + gaps)[:-1])))
    end = start + lengths
    loop = rng.integers(1, 5, 60)
    slots = np.arange(int(end[-1]) + 4)
    got = nv.holder_per_slot(slots, start, end, loop)
    assert got.tolist() == plain_holder(slots.size, start.tolist(), end.tolist(), loop.tolist())
    assert got[:3].tolist() == [0, 0, 0] and got[-4:].tolist() == [0] * 4


def network_blocks(block_slots: int) -> list:
    network = read_network(tomllib.loads(CELL))
    return list(simulate_network(network, slots=SLOTS, seed=9, block_slots=block_slots))


def loop_views(blocks: list) -> list[nv.LoopView]:
    names = ["slow", None, "camera"]
    return [nv.LoopView(loop=i, name=names[i - 1], d=b.x.shape[1]) for i, b in enumerate(blocks[0].loops, start=1)]


def save(path: Path, blocks: list, *, window: tuple[int, int], max_points: int) -> rs.SinkStats:
    rec = rr.RecordingStream(rs.APPLICATION_ID)
    rrd = rs.RrdFile(rec, path, nv.network_blueprint(loop_views(blocks)))
    sink = nv.NetworkSink(
        rec, config={"slot_ns": 2_000_000}, loops=loop_views(blocks), window=window, max_points=max_points, source="t"
    )
    for b in blocks:
        sink.add(b)
    stats = sink.finish()
    rrd.write()
    return stats


@pytest.mark.parametrize("max_points", [0, 300])
def test_network_recording_is_the_same_wherever_the_blocks_are_cut(tmp_path: Path, max_points: int) -> None:
    whole, cut = network_blocks(SLOTS), network_blocks(97)  # a packet in flight across most cuts
    assert len(cut) > 20
    save(tmp_path / "whole.rrd", whole, window=(150, SLOTS), max_points=max_points)
    save(tmp_path / "cut.rrd", cut, window=(150, SLOTS), max_points=max_points)
    a, _ = read_rrd(tmp_path / "whole.rrd")
    b, _ = read_rrd(tmp_path / "cut.rrd")
    assert sorted(a) == sorted(b)
    averages = (rs.ENTITY_SQ_ERROR_AVG, rs.ENTITY_F_AOI_AVG)  # running sums carried across blocks: to the last ulps
    for entity in a:
        for column in ("slot", "time"):
            np.testing.assert_array_equal(a[entity][column], b[entity][column], err_msg=f"{entity} {column}")
        if entity.endswith(averages):
            np.testing.assert_allclose(a[entity]["value"], b[entity]["value"], rtol=1e-12, err_msg=entity)
        else:
            np.testing.assert_array_equal(a[entity]["value"], b[entity]["value"], err_msg=entity)


def test_holder_and_decisions_follow_the_simulators_decisions(tmp_path: Path) -> None:
    blocks = network_blocks(97)
    stats = save(tmp_path / "n.rrd", blocks, window=(150, SLOTS), max_points=0)
    series, _ = read_rrd(tmp_path / "n.rrd")
    start = np.concatenate([b.decisions.slot for b in blocks])
    tx = np.concatenate([b.decisions.transmission for b in blocks])
    loop = np.concatenate([b.decisions.loop for b in blocks])
    want = plain_holder(SLOTS, start.tolist(), (start + tx).tolist(), loop.tolist())
    holder = series[nv.ENTITY_HOLDER]
    np.testing.assert_array_equal(holder["slot"], np.arange(150, SLOTS))
    assert holder["value"].tolist() == want[150:]
    np.testing.assert_array_equal(holder["time"], holder["slot"] * 2_000_000)
    inside = start >= 150
    np.testing.assert_array_equal(series[nv.ENTITY_DECISIONS]["slot"], start[inside])
    np.testing.assert_array_equal(series[nv.ENTITY_DECISIONS]["value"], loop[inside])
    assert stats.rows[nv.ENTITY_HOLDER] == SLOTS - 150 and stats.slots == SLOTS - 150
    assert stats.first_slot == 150 and stats.last_slot == SLOTS - 1
    for i in (1, 2, 3):  # each loop's AoI, unchanged, under its own path
        aoi = np.concatenate([b.loops[i - 1].aoi for b in blocks])[150:]
        np.testing.assert_array_equal(series[f"/loop/{i}/estimator/aoi"]["value"], aoi)
        assert stats.rows[f"/loop/{i}/estimator/aoi"] == SLOTS - 150


def test_decimated_holder_keeps_each_buckets_lowest_and_highest_loop(tmp_path: Path) -> None:
    blocks = network_blocks(97)
    stats = save(tmp_path / "d.rrd", blocks, window=(0, SLOTS), max_points=100)
    series, _ = read_rrd(tmp_path / "d.rrd")
    start = np.concatenate([b.decisions.slot for b in blocks])
    tx = np.concatenate([b.decisions.transmission for b in blocks])
    loop = np.concatenate([b.decisions.loop for b in blocks])
    full = np.array(plain_holder(SLOTS, start.tolist(), (start + tx).tolist(), loop.tolist()))
    holder = series[nv.ENTITY_HOLDER]
    assert stats.bucket > 1 and 0 < holder["slot"].size <= 100
    np.testing.assert_array_equal(holder["value"], full[holder["slot"]])  # each kept row is a real slot's
    for g in range(0, SLOTS, stats.bucket):
        kept = holder["value"][(holder["slot"] >= g) & (holder["slot"] < g + stats.bucket)]
        assert set(kept.tolist()) == {int(full[g : g + stats.bucket].min()), int(full[g : g + stats.bucket].max())}
    for entity, rows in stats.rows.items():
        assert rows <= 100, entity


def test_each_loops_series_are_labelled_and_coloured_as_the_loop(tmp_path: Path) -> None:
    blocks = network_blocks(SLOTS)
    save(tmp_path / "s.rrd", blocks, window=(0, SLOTS), max_points=0)
    _, static = read_rrd(tmp_path / "s.rrd")
    single = rs.styles(2)
    for i, label in ((1, "loop 1 (slow)"), (2, "loop 2"), (3, "loop 3 (camera)")):
        r, g, b = nv.LOOP_COLORS[i - 1]
        (aoi,) = static[f"/loop/{i}/estimator/aoi"]
        assert aoi["SeriesLines:names"] == [f"{label}: AoI Δ (slots)"]
        assert aoi["SeriesLines:colors"] == [(r << 24) | (g << 16) | (b << 8) | 0xFF]
        (dep,) = static[f"/loop/{i}/channel/departures"]  # not a compared series: the single-loop colour
        r, g, b = single[rs.ENTITY_DEPARTURES].color
        assert dep["SeriesPoints:colors"] == [(r << 24) | (g << 16) | (b << 8) | 0xFF]
        assert f"/loop/{i}/config" in static
    assert "SeriesPoints:markers" in static[nv.ENTITY_DECISIONS][0]
    assert nv.ENTITY_HOLDER in static and rs.ENTITY_CONFIG in static


def test_blueprint_views_cover_every_series_of_every_loop_and_the_channel() -> None:
    loops = [nv.LoopView(loop=i, name=None, d=d) for i, d in ((1, 1), (2, 3))]
    views = [*nv.overview_views([1, 2]), *(v for lv in loops for v in nv.loop_views(lv.loop, lv.label))]
    covered = {c.rstrip("*").rstrip("/") for v in views for c in v.contents}
    entities = [nv.loop_prefix(lv.loop) + e for lv in loops for e in rs.styles(lv.d, cost=True)]
    for entity in [*entities, *nv.CHANNEL_STYLES]:
        assert entity in covered or entity.rsplit("/", 1)[0] in covered, entity
    overview = nv.overview_views([1, 2])
    assert overview[0].contents == ("/loop/1/estimator/aoi", "/loop/2/estimator/aoi")  # every loop on one axis
    assert overview[1].contents == ("/loop/1/estimator/sq_error", "/loop/2/estimator/sq_error")
    nv.network_blueprint(loops)  # builds


def test_sink_refuses_loops_out_of_order_and_an_empty_window() -> None:
    rec = rr.RecordingStream(rs.APPLICATION_ID)
    with pytest.raises(ValueError, match="loops 1..2 in order"):
        nv.NetworkSink(rec, config=None, loops=[nv.LoopView(loop=2, d=1), nv.LoopView(loop=1, d=1)], window=(0, 5))
    with pytest.raises(ValueError, match="empty"):
        nv.NetworkSink(rec, config=None, loops=[nv.LoopView(loop=1, d=1)], window=(5, 5))
