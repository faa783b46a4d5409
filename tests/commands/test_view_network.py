"""`aoi-trace view` of a network log (record --loops): a real .rrd read back by Rerun's chunk reader, against
the log read independently through the network reader: each loop's AoI and error, the loop holding the
channel against /channel/schedule, each loop's exact theory, a one-loop network against the single-loop
view of the same slots, windows, decimation, --json, and record --loops --view."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import numpy as np
import pytest
from conftest import cli
from logs import read_rrd

from aoi_trace.commands import view as view_command
from aoi_trace.commands.cli import main
from aoi_trace.commands.record import log_config, record_network
from aoi_trace.commands.view import Target, live_network_view
from aoi_trace.config import RunConfig
from aoi_trace.network.model import read_network
from aoi_trace.network.theory import network_theory
from aoi_trace.recorders.mcaplog.network_reader import open_network_log
from aoi_trace.recorders.mcaplog.network_writer import network_log_config
from aoi_trace.recorders.mcaplog.writer import McapRecorder
from aoi_trace.recorders.viewer import network as nv
from aoi_trace.recorders.viewer import sink as rs
from aoi_trace.simulator import concat_blocks

# the docs' cell (docs/many-loops.md), with a cyclic schedule that serves the unstable arm twice a period
CELL = """
schedule = "cyclic:1,2,2,3"
[[loop]]
name = "conveyor"
A = 0.95
channel = "geometric:p=0.5"

[[loop]]
name = "arm"
A = 1.15
channel = "uniform:low=1,high=3"
weight = 2.0

[[loop]]
name = "camera"
A = [[1.0, 0.1], [0.0, 0.8]]
sigma = [[0.5, 0.0], [0.0, 0.2]]
channel = "poisson:mean=2"
"""
SLOTS = 3_000


def record_cell(tmp: Path, text: str = CELL, *, slots: int = SLOTS, seed: int = 3) -> Path:
    (tmp / "cell.toml").write_text(text)
    log = tmp / "cell.mcap"
    argv = ["record", "--loops", str(tmp / "cell.toml"), "--slots", str(slots), "--seed", str(seed), "-o", str(log)]
    assert main([*argv, "--quiet"]) == 0
    return log


def loop_slots(log: Path, loop: int):
    """Loop ``loop``'s slots, read through the network reader (not through the view)."""
    with open_network_log(log) as net:
        return concat_blocks(list(net.loop_blocks(loop)))


def plain_holder(slots: int, decisions) -> list[int]:
    """The loop in flight in each slot, by filling each decision's slots [slot, slot + transmission) one by one."""
    out = [0] * slots
    for s, i, y in zip(decisions.slot.tolist(), decisions.loop.tolist(), decisions.transmission.tolist(), strict=True):
        for n in range(s, min(s + y, slots)):
            out[n] = i
    return out


@pytest.fixture(scope="module")
def cell(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict, dict]:
    """The cell's log, and its view saved with every slot (``view -o``): the series and the static rows."""
    tmp = tmp_path_factory.mktemp("cell")
    log = record_cell(tmp)
    assert main(["view", str(log), "-o", str(tmp / "cell.rrd"), "--max-points", "0"]) == 0
    series, static = read_rrd(tmp / "cell.rrd")
    return log, series, static


def test_each_loops_aoi_and_error_are_the_logs_per_slot_values(cell: tuple[Path, dict, dict]) -> None:
    log, series, _ = cell
    for i in (1, 2, 3):
        b = loop_slots(log, i)
        aoi = series[f"/loop/{i}/estimator/aoi"]
        np.testing.assert_array_equal(aoi["slot"], np.arange(SLOTS))
        np.testing.assert_array_equal(aoi["value"], b.aoi)
        sq = np.sum((b.x - b.x_hat) ** 2, axis=1)
        np.testing.assert_allclose(series[f"/loop/{i}/estimator/sq_error"]["value"], sq, rtol=1e-12, atol=1e-300)
        np.testing.assert_allclose(
            series[f"/loop/{i}/estimator/sq_error_avg"]["value"], np.cumsum(sq) / np.arange(1, SLOTS + 1), rtol=1e-9
        )
        for dim in range(b.x.shape[1]):
            np.testing.assert_array_equal(series[f"/loop/{i}/plant/x/{dim}"]["value"], b.x[:, dim])
        np.testing.assert_array_equal(series[f"/loop/{i}/channel/departures"]["slot"], b.departures.slot)
    assert "/plant/x/0" not in series and rs.ENTITY_AOI not in series  # no loop at the single-loop paths


def test_channel_holder_is_the_schedules_decisions(cell: tuple[Path, dict, dict]) -> None:
    log, series, _ = cell
    with open_network_log(log) as net:
        decisions = net.decisions()
    assert decisions.slot.size > 500
    holder = series[nv.ENTITY_HOLDER]
    np.testing.assert_array_equal(holder["slot"], np.arange(SLOTS))
    assert holder["value"].astype(int).tolist() == plain_holder(SLOTS, decisions)
    points = series[nv.ENTITY_DECISIONS]
    np.testing.assert_array_equal(points["slot"], decisions.slot)
    np.testing.assert_array_equal(points["value"], decisions.loop)
    # the pattern of the logged schedule, and each loop's departures where its packets end
    assert decisions.loop[:8].tolist() == [1, 2, 2, 3, 1, 2, 2, 3]
    for i in (1, 2, 3):
        mine = decisions.loop == i
        ends = (decisions.slot + decisions.transmission)[mine]
        deps = series[f"/loop/{i}/channel/departures"]["slot"]
        np.testing.assert_array_equal(deps, ends[ends < SLOTS])


def test_theory_lines_are_each_loops_exact_error_under_the_logged_schedule(cell: tuple[Path, dict, dict]) -> None:
    _, series, static = cell
    theory = network_theory(read_network(tomllib.loads(CELL)))
    for lt in theory.loops:
        line = series[f"/loop/{lt.loop}/theory/ef_delta"]
        np.testing.assert_array_equal(line["slot"], [0, SLOTS - 1])
        np.testing.assert_allclose(line["value"], [lt.ef_delta] * 2, rtol=1e-12)
        (doc,) = static[f"/loop/{lt.loop}/config"]
        assert f"{lt.ef_delta:.10g}" in doc["TextDocument:text"][0]
    (doc,) = static[rs.ENTITY_CONFIG]
    text = doc["TextDocument:text"][0]
    assert "cyclic:1,2,2,3" in text and f"{theory.ef_delta:.10g}" in text  # the weighted total (the arm weighs 2)
    (aoi,) = static["/loop/2/estimator/aoi"]
    assert aoi["SeriesLines:names"] == ["loop 2 (arm): AoI Δ (slots)"]


def test_max_error_has_no_theory_line_and_says_why(tmp_path: Path) -> None:
    log = record_cell(tmp_path, CELL.replace('"cyclic:1,2,2,3"', '"max-error"'), slots=400)
    assert main(["view", str(log), "-o", str(tmp_path / "m.rrd")]) == 0
    series, static = read_rrd(tmp_path / "m.rrd")
    assert not any(e.endswith(rs.ENTITY_THEORY) for e in series)
    (doc,) = static[rs.ENTITY_CONFIG]
    assert "max-error has no closed form" in doc["TextDocument:text"][0]
    assert series[nv.ENTITY_HOLDER]["slot"].size == 400


def test_an_optimal_logs_theory_lines_are_those_of_its_logged_objective(tmp_path: Path) -> None:
    # the optimal table depends on the objective: the view must solve under the logged one, as analyze does
    two = '[[loop]]\nA = 1.1\nQ = 1.0\nR = 4.0\nchannel = "uniform:low=1,high=3"\n' + (
        '[[loop]]\nA = 0.6\nQ = 1.0\nR = 0.1\nchannel = "geometric:p=0.6"\n'
    )
    (tmp_path / "two.toml").write_text(two)
    log = tmp_path / "two.mcap"
    argv = ["record", "--loops", str(tmp_path / "two.toml"), "--schedule", "optimal", "--objective", "control"]
    assert main([*argv, "--slots", "400", "-o", str(log), "--quiet"]) == 0
    assert main(["view", str(log), "-o", str(tmp_path / "two.rrd")]) == 0
    series, _ = read_rrd(tmp_path / "two.rrd")
    network = read_network(tomllib.loads(two)).with_schedule("optimal")
    control, error = network_theory(network, objective="control"), network_theory(network, objective="error")
    for lt in control.loops:
        np.testing.assert_allclose(series[f"/loop/{lt.loop}/theory/ef_delta"]["value"], [lt.ef_delta] * 2, rtol=1e-12)
    assert any(abs(a.ef_delta - b.ef_delta) > 1e-6 for a, b in zip(control.loops, error.loops, strict=True))


def test_one_loop_network_view_is_the_single_loop_view_of_the_same_slots(tmp_path: Path) -> None:
    one = '[[loop]]\nname = "solo"\nA = [[1.0, 0.2], [0.0, 0.9]]\nchannel = "poisson:mean=3"\n'
    net_log = record_cell(tmp_path, one, slots=2_000)
    assert main(["view", str(net_log), "-o", str(tmp_path / "net.rrd"), "--max-points", "0"]) == 0
    # the same slots as a single-loop log: the loop's blocks, under the single-loop configuration of the loop
    with open_network_log(net_log) as net:
        blocks = list(net.loop_blocks(1))
        entry = net.config["loops"][0]
    keys = {"A": "A", "B": "B", "sigma": "Sigma", "Q": "Q", "R": "R", "channel": "channel"}
    cfg = RunConfig.build({**{k: entry[v] for k, v in keys.items()}, "policy": "zero-wait"})
    single_log = tmp_path / "single.mcap"
    config = log_config(cfg, seed=3, slots=2_000, slot_ns=1_000_000)
    with McapRecorder(single_log, config=config, d=cfg.system.d, q=cfg.system.q, with_noise=True) as rec:
        for b in blocks:
            rec.write(b)
    assert main(["view", str(single_log), "-o", str(tmp_path / "single.rrd"), "--max-points", "0"]) == 0
    net_series, net_static = read_rrd(tmp_path / "net.rrd")
    single_series, single_static = read_rrd(tmp_path / "single.rrd")
    assert set(single_series) == set(rs.styles(2, cost=True))  # every series, the LQ cost's too (Q = R = I)
    for entity, want in single_series.items():
        got = net_series["/loop/1" + entity]
        np.testing.assert_array_equal(got["slot"], want["slot"], err_msg=entity)
        np.testing.assert_array_equal(got["time"], want["time"], err_msg=entity)
        if entity in (rs.ENTITY_THEORY, rs.ENTITY_COST_THEORY):  # the network theory of one loop: the single-loop one
            np.testing.assert_allclose(got["value"], want["value"], rtol=1e-12)
        else:
            np.testing.assert_array_equal(got["value"], want["value"], err_msg=entity)
        (style,) = single_static[entity]
        (scoped,) = net_static["/loop/1" + entity]
        key = "SeriesLines:names" if "SeriesLines:names" in style else "SeriesPoints:names"
        assert scoped[key] == [f"loop 1 (solo): {style[key][0]}"]
    np.testing.assert_array_equal(net_series[nv.ENTITY_HOLDER]["value"], np.ones(2_000))  # one loop holds it all


def test_window_starts_with_the_packet_in_flight(cell: tuple[Path, dict, dict], tmp_path: Path, capsys) -> None:
    log, full, _ = cell
    out = tmp_path / "w.rrd"
    code, text, _ = cli(capsys, "view", str(log), "--slots", "1001:2000", "-o", str(out))
    assert code == 0 and f"wrote {out}: slots 1,001 to 1,999 of {log} (3 loops), " in text
    series, _ = read_rrd(out)
    np.testing.assert_array_equal(series[nv.ENTITY_HOLDER]["slot"], np.arange(1001, 2000))
    np.testing.assert_array_equal(series[nv.ENTITY_HOLDER]["value"], full[nv.ENTITY_HOLDER]["value"][1001:2000])
    for i in (1, 2, 3):
        np.testing.assert_array_equal(series[f"/loop/{i}/estimator/aoi"]["value"], full[f"/loop/{i}/estimator/aoi"]
                                      ["value"][1001:2000])  # fmt: skip


def test_json_counts_every_loops_rows_and_decimation_notes(cell: tuple[Path, dict, dict], tmp_path: Path, capsys):
    log, _, _ = cell
    out = tmp_path / "j.rrd"
    code, text, err = cli(capsys, "view", str(log), "-o", str(out), "--max-points", "500", "--json")
    assert code == 0
    row = json.loads(text)
    assert row["loops"] == 3 and row["rrd"] == str(out) and row["slots"] == SLOTS and row["decimated"] is True
    assert "more than --max-points 500" in err
    assert all(0 < n <= 500 for e, n in row["rows"].items() if not e.endswith(rs.ENTITY_THEORY))
    for e in (nv.ENTITY_HOLDER, nv.ENTITY_DECISIONS, "/loop/3/plant/x/1", "/loop/1/estimator/aoi"):
        assert e in row["rows"]
    series, _ = read_rrd(out)
    assert {e: s["slot"].size for e, s in series.items()} == row["rows"]


def test_save_refuses_to_overwrite_a_network_view_without_force(cell: tuple[Path, dict, dict], tmp_path: Path, capsys):
    log, _, _ = cell
    out = tmp_path / "keep.rrd"
    out.write_text("keep me")
    code, _, err = cli(capsys, "view", str(log), "-o", str(out))
    assert code == 2 and "--force" in err and err.count("\n") == 1 and out.read_text() == "keep me"


# --------------------------------------------------------------------------- record --loops --view
def test_live_network_view_is_the_view_of_the_log_it_writes(tmp_path: Path) -> None:
    network = read_network(tomllib.loads(CELL))
    config = network_log_config(network, seed=5, slots=SLOTS, slot_ns=1_000_000)
    dims = [(lp.system.d, lp.system.q) for lp in network.loops]
    session = live_network_view(
        config, dims=dims, slots=SLOTS, target=Target(kind="save", path=tmp_path / "live.rrd"), max_points=0
    )
    record_network(network, out=tmp_path / "live.mcap", slots=SLOTS, seed=5, on_block=session.on_block)
    result = session.finish()
    session.wait()  # returns at once: nothing is served
    assert main(["view", str(tmp_path / "live.mcap"), "-o", str(tmp_path / "log.rrd"), "--max-points", "0"]) == 0
    live, _ = read_rrd(tmp_path / "live.rrd")
    logged, _ = read_rrd(tmp_path / "log.rrd")
    assert result.slots == SLOTS and sorted(live) == sorted(logged)
    for entity in logged:
        np.testing.assert_array_equal(live[entity]["slot"], logged[entity]["slot"], err_msg=entity)
        np.testing.assert_allclose(live[entity]["value"], logged[entity]["value"], rtol=1e-12, err_msg=entity)


def test_record_loops_view_streams_the_network(tmp_path: Path, monkeypatch, capsys) -> None:
    rrd = tmp_path / "rec.rrd"
    monkeypatch.setattr(view_command, "default_target", lambda _: Target(kind="save", path=rrd))  # no display here
    (tmp_path / "cell.toml").write_text(CELL)
    log = tmp_path / "rec.mcap"
    code, text, err = cli(
        capsys, "record", "--loops", str(tmp_path / "cell.toml"), "--slots", "500", "-o", str(log), "--view"
    )
    assert code == 0 and err == "" and text.startswith("recorded 500 slots, ")
    series, _ = read_rrd(rrd)
    with open_network_log(log) as net:
        decisions = net.decisions()
    assert series[nv.ENTITY_HOLDER]["value"].astype(int).tolist() == plain_holder(500, decisions)
    np.testing.assert_array_equal(series["/loop/3/estimator/aoi"]["value"], loop_slots(log, 3).aoi)


def test_a_window_past_the_network_log_is_refused_in_a_sentence(cell: tuple[Path, dict, dict], tmp_path: Path, capsys):
    log, _, _ = cell
    out = tmp_path / "none.rrd"
    code, _, err = cli(capsys, "view", str(log), "--slots", "5000:6000", "-o", str(out))
    assert code == 2 and err.count("\n") == 1
    assert err.startswith("aoi-trace: error: --slots 5000:6000 selects no slot of ")
    assert f"which has slots 0 to {SLOTS - 1}" in err and not out.exists() and not Path(f"{out}.partial").exists()
