"""The Python API: ``aoi_trace``'s names, resolved lazily, and docs/python-api.md run as a doctest.

``import aoi_trace`` must import no numerical library; every name of ``__all__`` is the object its
``API`` entry names; a session through the API gives the closed forms of tests/geometric_closed_forms.py
and what the commands compute; and the docs page's examples print what they show.
"""

from __future__ import annotations

import doctest
import importlib
import importlib.util
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from geometric_closed_forms import zero_wait_e_delta

import aoi_trace
from aoi_trace.analysis.frames import slots_frame
from aoi_trace.config import RunConfig
from aoi_trace.errors import ConfigError
from aoi_trace.recorders.mcaplog.reader import open_log
from aoi_trace.simulator import simulate

ROOT = Path(__file__).resolve().parents[2]
HEAVY = ("numpy", "scipy", "numba", "pandas", "matplotlib", "rerun", "mcap", "zstandard", "lz4", "rosbags")


def _object_at(where: str) -> object:
    module, attribute = where.split(":")
    return getattr(importlib.import_module(module), attribute)


# --------------------------------------------------------------------------- the names
def test_import_loads_no_numerical_library_until_a_name_is_used() -> None:
    probe = (
        "import sys, aoi_trace\n"
        f"heavy = {HEAVY!r}\n"
        "loaded = lambda: sorted({m.split('.')[0] for m in sys.modules} & set(heavy))\n"
        "print(loaded())\n"
        "aoi_trace.RunConfig\n"
        "print(loaded())\n"
    )
    proc = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    before, after = proc.stdout.splitlines()
    assert before == "[]"
    assert "numpy" in after  # the name was resolved: its module, and numpy with it, are imported now


@pytest.mark.parametrize("name", sorted(aoi_trace.API))
def test_every_name_is_the_object_its_entry_names(name: str) -> None:
    assert name in aoi_trace.__all__
    assert getattr(aoi_trace, name) is _object_at(aoi_trace.API[name])


def test_no_name_is_shadowed_by_a_module_of_the_package() -> None:
    # `import aoi_trace.X` sets the attribute X of the package to the module: a name X of the API
    # would then be the module, not the function
    assert [n for n in aoi_trace.API if importlib.util.find_spec(f"aoi_trace.{n}") is not None] == []
    for where in aoi_trace.API.values():  # import every module the API reaches, and everything they import
        _object_at(where)
    assert {n: getattr(aoi_trace, n) for n in aoi_trace.API} == {n: _object_at(w) for n, w in aoi_trace.API.items()}


def test_all_and_dir_list_every_name() -> None:
    assert aoi_trace.__all__ == ["__version__", *aoi_trace.API]
    assert set(aoi_trace.__all__) <= set(dir(aoi_trace))
    assert "_import_module" not in dir(aoi_trace)


def test_an_unknown_name_is_an_attribute_error() -> None:
    with pytest.raises(AttributeError, match=r"^module 'aoi_trace' has no attribute 'simulator_of'$"):
        aoi_trace.simulator_of  # noqa: B018
    with pytest.raises(ImportError, match="cannot import name 'simulator_of'"):
        exec("from aoi_trace import simulator_of", {})
    assert not hasattr(aoi_trace, "exact")


# --------------------------------------------------------------------------- a session through the API
def test_exact_theory_of_zero_wait_on_geometric_is_the_closed_form() -> None:
    th = aoi_trace.exact_theory(aoi_trace.RunConfig.build({"channel": "geometric:p=0.1", "policy": "zero-wait"}))
    # A = 1, Σ = 1: f(Δ) = Δ, so E[f(Δ)] = E[Δ] = (4 - p)/(2p) - 1/2
    assert th.e_delta == pytest.approx(zero_wait_e_delta(0.1), rel=1e-12)
    assert th.ef_delta == pytest.approx(zero_wait_e_delta(0.1), rel=1e-9)
    assert th.to_json()["policy"] == "zero-wait"
    assert aoi_trace.policy(aoi_trace.RunConfig.build({"channel": "geometric:p=0.1"}), count=3).waits == [
        [0, 0],
        [1, 0],
        [2, 0],
    ]


def test_record_open_analyze_and_compare_a_run(tmp_path: Path) -> None:
    cfg = aoi_trace.RunConfig.build({"channel": "geometric:p=0.1"})
    out = tmp_path / "run.mcap"
    run = aoi_trace.record(cfg, output=out, slots=20_000, seed=3)
    assert (run.path, run.slots) == (out, 20_000) and out.is_file()
    with aoi_trace.open_log(out) as log:
        assert log.slots == 20_000 and log.config is not None and log.config["seed"] == 3
        departures = sum(len(b.departures) for b in log.blocks())
    assert departures == run.packets
    res = aoi_trace.analyze(out)
    exact = zero_wait_e_delta(0.1)
    assert res.e_delta_theory == pytest.approx(exact, rel=1e-12)
    for interval in (res.e_delta_empirical, res.ef_delta_empirical):  # f(Δ) = Δ here
        assert interval.ci95_low is not None and interval.ci95_high is not None
        assert interval.ci95_low <= exact <= interval.ci95_high
    same = aoi_trace.compare(out, out)  # a log against itself: paired, and no difference
    assert same.paired and same.sq_error_difference.mean == 0.0
    assert same.to_json()["first"]["slots"] == 20_000


# --------------------------------------------------------------------------- slots_frame
def test_slots_frame_is_the_logs_slots_and_the_squared_error(tmp_path: Path) -> None:
    cfg = RunConfig.build({"A": [[0.9, 0.2], [0.0, 0.8]], "channel": "geometric:p=0.3", "policy": "meas"})
    aoi_trace.record(cfg, output=tmp_path / "run.mcap", slots=3_000, seed=5)
    with open_log(tmp_path / "run.mcap") as log:
        from_log = slots_frame(log.blocks())
        frames = log.to_pandas()
    df = slots_frame(simulate(cfg, slots=3_000, seed=5, block_slots=700))  # other block boundaries, same run
    assert df.equals(from_log)
    assert list(df.columns) == [*frames["slots"].columns, "sq_error"]
    assert df.drop(columns="sq_error").equals(frames["slots"])
    e = df[["x_0", "x_1"]].to_numpy() - df[["x_hat_0", "x_hat_1"]].to_numpy()
    np.testing.assert_array_equal(df["sq_error"].to_numpy(), e[:, 0] ** 2 + e[:, 1] ** 2)
    res = aoi_trace.analyze(tmp_path / "run.mcap")
    assert df["sq_error"].mean() == pytest.approx(res.time_avg_sq_error.mean, rel=1e-9)
    assert df["aoi"].mean() == pytest.approx(res.e_delta_empirical.mean, rel=1e-9)


def test_slots_frame_without_noise_and_of_nothing() -> None:
    cfg = RunConfig.build({})
    df = slots_frame(simulate(cfg, slots=100, seed=1, record_noise=False))
    assert list(df.columns) == ["slot", "x_0", "u_0", "x_hat_0", "aoi", "sq_error"]
    assert df["slot"].tolist() == list(range(100))
    with pytest.raises(ConfigError, match="no blocks"):
        slots_frame([])


# --------------------------------------------------------------------------- docs/python-api.md
def pycon_blocks(text: str) -> str:
    """The text with everything outside its ```pycon blocks blanked (the fences too), lines kept in place."""
    out, inside = [], False
    for line in text.splitlines():
        fence = re.match(r"^```(\S*)\s*$", line)
        if fence:
            inside = not inside and fence.group(1) == "pycon"
            out.append("")
        else:
            out.append(line if inside else "")
    return "\n".join(out) + "\n"


def run_page(path: Path) -> doctest.TestResults:
    test = doctest.DocTestParser().get_doctest(pycon_blocks(path.read_text()), {}, path.name, str(path), 0)
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    runner.run(test)
    return runner.summarize(verbose=False)


def test_the_python_api_page_prints_what_it_shows(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    page = ROOT / "docs" / "python-api.md"
    res = run_page(page)
    assert res.attempted >= 25
    assert res.failed == 0  # the failures are printed above
    assert {p.name for p in tmp_path.iterdir()} == {"meas.mcap", "zero.mcap", "bag"}


def test_the_page_runner_fails_on_an_edited_number(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    page = tmp_path / "page.md"
    page.write_text(
        "text\n```pycon\n>>> import aoi_trace as at\n>>> th = at.exact_theory(at.RunConfig.build({}))\n"
        '>>> print(f"{th.e_delta:.4f}")\n19.0001\n```\n>>> 1 + 1\n3\n'  # the second is outside a block
    )
    res = run_page(page)
    assert (res.attempted, res.failed) == (3, 1)
