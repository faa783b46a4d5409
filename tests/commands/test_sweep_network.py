"""``aoi-trace sweep`` of a network ([[base.loop]] tables, axes over schedule and loop.N.KEY) on its local
Dask cluster: each point's rows are what ``record --loops`` then ``analyze --json`` give for the same
network, seed and slots; the theory columns are :func:`aoi_trace.network.theory.network_theory`'s; bad
input is one sentence and exit status 2; ``figure sweep`` draws one panel per loop."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytest.importorskip("distributed")
pytest.importorskip("pyarrow")

import pandas as pd  # noqa: E402

from aoi_trace.analysis.figures import figure_sweep  # noqa: E402
from aoi_trace.commands.args import sweep as sweep_args  # noqa: E402
from aoi_trace.commands.cli import main  # noqa: E402
from aoi_trace.commands.model_config import NETWORK_FILE_KEYS  # noqa: E402
from aoi_trace.commands.sweep import load_sweep, plan, write_results  # noqa: E402
from aoi_trace.commands.sweep_grid import PointRow  # noqa: E402
from aoi_trace.errors import ConfigError  # noqa: E402
from aoi_trace.network.model import LOOP_KEYS, Network, build_loop  # noqa: E402
from aoi_trace.network.search import parse_search, run_search  # noqa: E402
from aoi_trace.network.theory import network_theory  # noqa: E402

SLOTS, SEED = 3000, 4
LOOPS = [  # loop 2's A is the swept axis
    {"A": 0.9, "channel": "geometric:p=0.5"},
    {"channel": "geometric:p=0.4", "name": "arm"},
    {"A": 0.8, "channel": "geometric:p=0.6", "weight": 2.0},
]
SCHEDULES = ("round-robin", "cyclic:1,2,1,3")
A2 = (0.9, 1.1)
SWEEP = f"""slots = {SLOTS}
seeds = [{SEED}]
[base]
[[base.loop]]
A = 0.9
channel = "geometric:p=0.5"
[[base.loop]]
channel = "geometric:p=0.4"
name = "arm"
[[base.loop]]
A = 0.8
channel = "geometric:p=0.6"
weight = 2.0
[grid]
schedule = {json.dumps(list(SCHEDULES))}
"loop.2.A" = {list(A2)}
"""


def _loops_toml(a2: float) -> str:
    """The network of one grid point as a ``--loops`` file, written out by hand."""
    out = []
    for number, table in enumerate(LOOPS, start=1):
        values = {**table, "A": a2} if number == 2 else table
        out.append("[[loop]]\n" + "".join(f"{k} = {json.dumps(v)}\n" for k, v in values.items()))
    return "\n".join(out)


@pytest.fixture(scope="module")
def swept(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, pd.DataFrame, Path]:
    tmp = tmp_path_factory.mktemp("netsweep")
    spec = tmp / "net.toml"
    spec.write_text(SWEEP)
    out = tmp / "results.parquet"
    assert main(["sweep", str(spec), "-o", str(out), "--workers", "1", "--json"]) == 0
    return spec, pd.read_parquet(out), out


def _row(df: pd.DataFrame, schedule: str, a2: float, loop: int) -> pd.Series:
    (index,) = df.index[(df["schedule"] == schedule) & (df["loop.2.A"] == a2) & (df["loop"] == loop)]
    return df.loc[index]


def _same(value: Any, expected: Any) -> None:
    if expected is None:
        assert value is None or (isinstance(value, float) and math.isnan(value)) or value is pd.NA
    elif isinstance(expected, bool):
        assert bool(value) is expected
    else:
        assert float(value) == pytest.approx(float(expected), rel=1e-12, abs=0.0)


def test_each_point_has_a_row_per_loop_and_the_total(swept: tuple[Path, pd.DataFrame, Path]) -> None:
    _, df, _ = swept
    assert len(df) == len(SCHEDULES) * len(A2) * (len(LOOPS) + 1)
    assert df["error"].isna().all()
    for _, point in df.groupby("point", sort=False):
        assert point["loop"].tolist() == [1, 2, 3, sweep_args.TOTAL_LOOP]
        assert point["name"].tolist() == ["loop 1", "arm", "loop 3", "total"]
        assert point["packets"].iloc[-1] == point["packets"].iloc[:-1].sum()
    # the loops' parameters are columns of every row; each row's channel and p are its own loop's
    assert set(df["loop.2.A"]) == set(A2) and (df["loop.1.A"] == 0.9).all() and (df["loop.3.weight"] == 2.0).all()
    assert df.loc[df["loop"] == 2, "p"].eq(0.4).all() and df.loc[df["loop"] == 0, "p"].isna().all()


@pytest.mark.parametrize("schedule", SCHEDULES)
@pytest.mark.parametrize("a2", A2)
def test_the_rows_are_what_record_and_analyze_give(
    swept: tuple[Path, pd.DataFrame, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str], schedule: str, a2: float
) -> None:
    _, df, _ = swept
    loops = tmp_path / "loops.toml"
    loops.write_text(_loops_toml(a2))
    log = tmp_path / "net.mcap"
    argv = ["record", "--loops", str(loops), "--schedule", schedule, "--slots", str(SLOTS), "--seed", str(SEED)]
    assert main([*argv, "-o", str(log), "--quiet"]) == 0
    capsys.readouterr()
    assert main(["analyze", "--json", str(log)]) == 0
    analysis = json.loads(capsys.readouterr().out)
    for entry in analysis["loops"]:
        row = _row(df, schedule, a2, entry["loop"])
        assert row["name"] == entry["name"] and row["weight"] == entry["weight"]
        assert row["packets"] == entry["packets"]
        for key in ("time_avg_sq_error", "ef_delta_empirical", "e_delta_empirical"):
            for part in ("mean", "ci95_low", "ci95_high"):
                _same(row[key if part == "mean" else f"{key}_{part}"], entry[key][part])
        for key in ("ef_delta_renewal", "ef_delta_theory", "e_delta_theory", "theorem1_consistent", "aoi_consistent"):
            _same(row[key], entry[key])
    total, expected = _row(df, schedule, a2, 0), analysis["total"]
    for key in ("time_avg_sq_error", "ef_delta_empirical"):
        for part in ("mean", "ci95_low", "ci95_high"):
            _same(total[key if part == "mean" else f"{key}_{part}"], expected[key][part])
    _same(total["ef_delta_theory"], expected["ef_delta_theory"])


@pytest.mark.parametrize("schedule", SCHEDULES)
@pytest.mark.parametrize("a2", A2)
def test_the_theory_columns_are_the_networks_exact_theory(
    swept: tuple[Path, pd.DataFrame, Path], schedule: str, a2: float
) -> None:
    _, df, _ = swept
    loops = [build_loop({**t, "A": a2} if n == 2 else t, n) for n, t in enumerate(LOOPS, start=1)]
    theory = network_theory(Network.build(loops, schedule))
    for lt in theory.loops:
        row = _row(df, schedule, a2, lt.loop)
        assert row["ef_delta_theory"] == pytest.approx(lt.ef_delta, rel=1e-12)
        assert row["e_delta_theory"] == pytest.approx(lt.e_delta, rel=1e-12)
    weighted = math.fsum(lt.weight * lt.ef_delta for lt in theory.loops)
    assert _row(df, schedule, a2, 0)["ef_delta_theory"] == pytest.approx(weighted, rel=1e-12)


def test_a_second_run_resumes_with_nothing_to_run(
    swept: tuple[Path, pd.DataFrame, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    spec, df, out = swept
    capsys.readouterr()
    assert main(["sweep", str(spec), "-o", str(out)]) == 0  # no cluster starts: every point is done
    points = len(SCHEDULES) * len(A2)
    assert capsys.readouterr().out.strip() == f"swept {points} points: all already in {out}, nothing to run"
    pd.testing.assert_frame_equal(pd.read_parquet(out), df)


def test_figure_sweep_draws_a_panel_per_loop_and_the_total(
    swept: tuple[Path, pd.DataFrame, Path], tmp_path: Path
) -> None:
    _, df, _ = swept
    fig = figure_sweep(df, tmp_path / "f.png", x="loop.2.A", y="time_avg_sq_error", hue="schedule")
    panels = [ax for ax in fig.axes if ax.get_visible()]
    assert [ax.get_title() for ax in panels] == ["loop 1", "loop 2 (arm)", "loop 3", "total (weighted)"]
    for ax, loop in zip(panels, (1, 2, 3, 0), strict=True):
        for container, schedule in zip(ax.containers, sorted(SCHEDULES), strict=True):
            rows = df[(df["loop"] == loop) & (df["schedule"] == schedule)].sort_values("loop.2.A")
            line = container.lines[0]
            assert np.allclose(line.get_xdata(), rows["loop.2.A"])
            assert np.allclose(line.get_ydata(), rows["time_avg_sq_error"])


def _refusal_list(tmp_path: Path, text: str, pattern: str) -> set[str]:
    """The keys a refusal of ``load_sweep`` names, by ``pattern`` (one group: a comma-separated list)."""
    spec = tmp_path / "keys.toml"
    spec.write_text(text)
    with pytest.raises(ConfigError) as exc:
        load_sweep(spec)
    found = re.search(pattern, str(exc.value))
    assert found is not None, str(exc.value)
    return set(found.group(1).split(", "))


def test_the_epilog_lists_the_keys_a_network_sweep_accepts(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    loop_keys = _refusal_list(tmp_path, BASE + '[grid]\n"loop.1.X" = [1]\n', r"a \[\[base\.loop\]\] takes ([^)]*)\)")
    base_keys = _refusal_list(tmp_path, "[base]\nX = 1\n" + BASE[len("[base]\n") :], r"tables and ([^)]*)\)")
    grid_keys = _refusal_list(tmp_path, BASE + "[grid]\nX = [1]\n", r"axes are (.*) and loop\.N\.KEY")
    assert loop_keys == set(LOOP_KEYS)  # what the network model takes
    assert base_keys | {"loop"} == set(NETWORK_FILE_KEYS)
    with pytest.raises(SystemExit):
        main(["sweep", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    epilog = re.search(
        r"\[\[base\.loop\]\] tables \(keys ([^)]*)\) and a network file's top-level keys \(([^)]*)\); its \[grid\] "
        r"takes (.*) and loop\.N\.KEY, loop N's KEY \(one of ([^)]*)\)",
        text,
    )
    assert epilog is not None, text
    assert set(epilog.group(1).split(", ")) == loop_keys == set(epilog.group(4).split(", "))
    assert set(epilog.group(2).split(", ")) == base_keys
    assert set(epilog.group(3).split(", ")) == grid_keys
    # and the grid takes each of them: schedule, objective and every loop key (a loop with its own A)
    spec = tmp_path / "all.toml"
    spec.write_text(
        '[base]\n[[base.loop]]\nA = 0.9\n[[base.loop]]\n[grid]\nschedule = ["round-robin"]\nobjective = ["error"]\n'
        '"loop.2.A" = [0.5]\n"loop.2.B" = [1.0]\n"loop.2.sigma" = [2.0]\n"loop.2.K" = [0.1]\n'
        '"loop.2.channel" = ["geometric:p=0.3"]\n"loop.2.name" = ["two"]\n"loop.2.weight" = [3.0]\n'
    )
    (point,) = load_sweep(spec).points
    assert point.params["loop.2.sigma"] == 2.0 and point.params["loop.2.name"] == "two"
    assert point.params["loop.2.weight"] == 3.0 and point.params["loop.2.p"] == 0.3


BASE = '[base]\n[[base.loop]]\nA = 0.9\n[[base.loop]]\nA = 0.5\n[[base.loop]]\nA = 0.7\n'


@pytest.mark.parametrize(
    ("text", "sentence"),
    [
        (
            BASE + '[grid]\n"loop.4.A" = [0.9]\n',
            "'loop.4.A' in [grid] of the sweep file {path!r} names loop 4, but [base] has 3 loops (numbered from 1)",
        ),
        (
            BASE + '[grid]\n"loop.2.X" = [0.9]\n',
            "'loop.2.X' in [grid] of the sweep file {path!r}: a loop has no key 'X' (a [[base.loop]] takes "
            "A, B, sigma, K, Q, R, channel, name, weight)",
        ),
        (
            BASE + '[grid]\npolicy = ["zero-wait"]\n',
            "[grid] in the sweep file {path!r} has an unknown key 'policy' (a network's axes are schedule, "
            'objective and loop.N.KEY, such as "loop.2.A")',
        ),
        (
            BASE.replace("[base]\n", "[base]\nmax_wait = 5\n"),
            "[base] in the sweep file {path!r} has an unknown key 'max_wait' (a network's [base] takes "
            "[[base.loop]] tables and schedule, objective, B, sigma, K, Q, R, channel, weight)",
        ),
        (
            BASE + '[grid]\n"loop.1.A" = [0.5]\n',
            "'loop.1.A' is both in [grid] and in loop 1 of [base] of the sweep file {path!r}; keep it in one "
            "(leave A out of that [[base.loop]])",
        ),
        (
            '[base]\nA = 0.9\n[grid]\n"loop.2.A" = [0.9, 1.1]\n',
            "'loop.2.A' in [grid] of the sweep file {path!r} names a loop's key, but [base] has no [[base.loop]] "
            "tables (a network of loops); a single-loop sweep's keys are A, B, sigma, K, Q, R, channel, policy, "
            "max_wait, objective",
        ),
        (
            BASE + '[grid]\nschedule = ["cyclic:1,5"]\n',
            "grid point schedule='cyclic:1,5' in the sweep file {path!r} is invalid: cyclic: the schedule names "
            "loop 5, but the network has 3 loops",
        ),
    ],
    ids=["loop-number", "loop-key", "grid-key", "base-key", "both", "single-loop", "schedule"],
)
def test_bad_input_is_one_sentence_and_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str, sentence: str
) -> None:
    spec = tmp_path / "bad.toml"
    spec.write_text(text)
    assert main(["sweep", str(spec), "-o", str(tmp_path / "r.parquet"), "--dry-run"]) == 2
    err = capsys.readouterr().err
    assert err == f"aoi-trace: error: {sentence.format(path=str(spec))}\n"
    assert not (tmp_path / "r.parquet").exists()


def test_a_search_schedule_is_run_once_per_point_and_its_result_kept(tmp_path: Path) -> None:
    spec = tmp_path / "search.toml"
    spec.write_text(SWEEP.replace(json.dumps(list(SCHEDULES)), json.dumps(["best-cyclic:period=3", "best-random"])))
    for point in load_sweep(spec).points:
        a2 = point.params["loop.2.A"]
        loops = [build_loop({**t, "A": a2} if n == 2 else t, n) for n, t in enumerate(LOOPS, start=1)]
        search = parse_search(point.params["schedule"])
        assert search is not None
        found = run_search(Network.build(loops, "round-robin"), search).schedule.spec
        assert point.params["schedule_found"] == found
        assert point.values["schedule"] == found  # the worker simulates what was found, and searches no more


def test_a_failed_network_point_keeps_its_parameters_and_is_run_again(tmp_path: Path) -> None:
    spec = tmp_path / "net.toml"
    spec.write_text(SWEEP)
    description = load_sweep(spec)
    rows = [r for p in description.points for r in PointRow.failed(p, RuntimeError("a worker died")).to_rows()]
    out = tmp_path / "r.parquet"
    write_results(out, rows, {p.key: p.index for p in description.points})
    df = pd.read_parquet(out)
    assert len(df) == len(description.points) and df["loop"].isna().all()  # one row per failed point
    assert df["loop.2.A"].tolist() == [p.params["loop.2.A"] for p in description.points]
    assert df["error"].str.startswith("RuntimeError: a worker died").all()
    assert all("to do" in line for line in plan(spec, output=out).text().splitlines()[:-1])
