"""Network figures (analysis/network_figures.py): the plotted values, read back from the figures' artists, are
the exact theory's (against a brute-force search over the schedules where the figure shows a search's result),
the simulated ones the per-slot means of the same run, and the files are PNGs that open.
"""

from __future__ import annotations

import itertools
import math
from pathlib import Path
from typing import Any

import matplotlib.image
import numpy as np
import pytest

from aoi_trace.analysis import network_figures
from aoi_trace.analysis.network_figures import figure_schedules, figure_schedules_vs_n
from aoi_trace.channels import parse_channel
from aoi_trace.config import RunConfig
from aoi_trace.model import System
from aoi_trace.network.bound import lower_bound
from aoi_trace.network.model import Loop, Network
from aoi_trace.network.simulator import simulate_network
from aoi_trace.network.theory import network_theory
from aoi_trace.theory import ef_delta

CELL = [
    Loop(system=System.build(A=0.9), channel=parse_channel("geometric:p=0.5"), name="a"),
    Loop(system=System.build(A=1.1), channel=parse_channel("uniform:low=1,high=3"), name="b"),
    Loop(system=System.build(A=0.7), channel=parse_channel("pmf:1=0.5,3=0.5"), name="c", weight=2.0),
]


@pytest.fixture
def drawn(monkeypatch: pytest.MonkeyPatch) -> list[Any]:
    """The figures the module saves, kept open so that a test can read their artists."""
    figs: list[Any] = []
    save = network_figures.save_figure

    def keep(fig: Any, out: Path, **options: Any) -> None:
        figs.append(fig)
        save(fig, out, **options)

    monkeypatch.setattr(network_figures, "save_figure", keep)
    return figs


def _bar_heights(ax: Any, label: str) -> list[float]:
    return [p.get_height() for p in ax.patches if p.get_gid() == label]


def _total(net: Network, spec: str) -> float:
    value = network_theory(net.with_schedule(spec)).ef_delta
    assert value is not None
    return value


def _opens_as_png(path: Path) -> None:
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    image = matplotlib.image.imread(path)
    assert image.ndim == 3 and image.shape[0] > 100 and image.shape[1] > 100


def test_figure_schedules_draws_each_loops_exact_j_and_max_errors_simulated_error(
    tmp_path: Path, drawn: list[Any]
) -> None:
    net = Network.build(CELL, "round-robin")
    out = tmp_path / "schedules.png"
    data = figure_schedules(out, net, period=4, slots=20_000, seed=3)
    _opens_as_png(out)
    left, right = drawn[0].axes
    # round-robin: the exact theory, loop by loop, and its weighted total
    rr = network_theory(net)
    assert _bar_heights(left, "round-robin") == pytest.approx([lt.ef_delta for lt in rr.loops], rel=1e-12)
    assert _bar_heights(right, "round-robin") == pytest.approx([rr.ef_delta], rel=1e-12)
    # best cyclic: the least total over every period of length <= 4, by brute force
    periods = [p for k in range(1, 5) for p in itertools.product((1, 2, 3), repeat=k)]
    brute = min(_total(net, "cyclic:" + ",".join(map(str, p))) for p in periods)
    assert _bar_heights(right, "best cyclic") == pytest.approx([brute], rel=1e-12)
    cyclic = network_theory(net.with_schedule(data.specs["best cyclic"]))
    assert _bar_heights(left, "best cyclic") == pytest.approx([lt.ef_delta for lt in cyclic.loops], rel=1e-12)
    # best random: its spec's exact figures, and no point of a grid on the simplex does better
    rand = network_theory(net.with_schedule(data.specs["best random"]))
    assert _bar_heights(left, "best random") == pytest.approx([lt.ef_delta for lt in rand.loops], rel=1e-12)
    grid = [(i, j, 10 - i - j) for i in range(1, 10) for j in range(1, 10 - i)]
    assert rand.ef_delta is not None
    assert rand.ef_delta <= min(_total(net, f"random:1={i},2={j},3={k}") for i, j, k in grid) + 1e-9
    # max-error: each loop's mean squared error over the same run's slots
    blocks = list(simulate_network(net.with_schedule("max-error"), slots=20_000, seed=3, record_noise=False))
    means = [
        float(np.mean(np.concatenate([np.sum((b.loops[i].x - b.loops[i].x_hat) ** 2, axis=1) for b in blocks])))
        for i in range(3)
    ]
    assert _bar_heights(left, "max-error") == pytest.approx(means, rel=1e-9)
    assert data.total["max-error"].value == pytest.approx(means[0] + means[1] + 2 * means[2], rel=1e-9)
    assert all(0 < v.half < v.value for v in data.loops["max-error"])
    assert lower_bound(net).value < data.total["max-error"].value + data.total["max-error"].half


def _line(ax: Any, label: str) -> tuple[list[float], list[float]]:
    # an errorbar gives its gid to its caps too, which are drawn without a line
    lines = [ln for ln in ax.get_lines() if ln.get_gid() == label and ln.get_linestyle() != "None"]
    assert len(lines) == 1
    x, y = lines[0].get_data()
    return list(map(float, x)), list(map(float, y))


def test_figure_schedules_vs_n_draws_the_theory_the_optimum_and_the_bound(tmp_path: Path, drawn: list[Any]) -> None:
    out = tmp_path / "vsn.png"
    data = figure_schedules_vs_n(out, ns=(1, 2), slots=5_000, optimal_loops=2)
    _opens_as_png(out)
    identical, heterogeneous = drawn[0].axes
    one = network_figures.LOOP_KINDS[0]
    single = RunConfig.build({"A": one["A"], "channel": one["channel"], "policy": "zero-wait"})
    zero_wait = ef_delta(single.terms, single.policy.waits)
    optimum = RunConfig.build({"A": one["A"], "channel": one["channel"], "policy": "optimal"})
    best_one = ef_delta(optimum.terms, optimum.policy.waits)
    for ax, kind in ((identical, "identical"), (heterogeneous, "heterogeneous")):
        nets = [Network.build(network_figures.vs_n_loops(n, kind), "round-robin") for n in (1, 2)]
        x, rr = _line(ax, "round-robin")
        assert x == [1.0, 2.0]
        assert rr == pytest.approx([_total(net, "round-robin") for net in nets], rel=1e-12)
        assert rr[0] == pytest.approx(zero_wait, rel=1e-12)  # one loop: the single-loop theory
        _, cyc = _line(ax, "best cyclic")
        periods = [p for k in range(1, 7) for p in itertools.product((1, 2), repeat=k)]
        brute = min(_total(nets[1], "cyclic:" + ",".join(map(str, p))) for p in periods)
        assert cyc == pytest.approx([rr[0], brute], rel=1e-12)
        if kind == "identical":  # max-age-first, i.e. round-robin, is the best (Bedewy et al.)
            assert brute == pytest.approx(rr[1], rel=1e-12)
        _, bound = _line(ax, "lower bound")
        assert bound == pytest.approx([lower_bound(net).value for net in nets], rel=1e-12)
        _, opt = _line(ax, "optimal")
        assert opt[0] == pytest.approx(best_one, rel=2e-3)  # one loop: the single-loop optimum, to the tolerance
        for k in range(2):
            assert bound[k] <= opt[k] * (1 + 1e-3) and opt[k] <= rr[k] * (1 + 1e-3)
        _, simulated = _line(ax, "max-error")
        assert simulated == pytest.approx([v.value for v in data.totals[kind]["max-error"]], rel=1e-12)  # type: ignore[union-attr]
        assert all(math.isfinite(v) for v in simulated)
