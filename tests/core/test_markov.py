"""Markov (Gilbert–Elliott) channels, ``markov:path=FILE.toml`` (issue 12).

The oracles: the chain's stationary law and moments in closed form; the pair-law double sum over a
support long enough that its tail is below 1e-20 (numpy, with f summed by powers); the transition
frequencies of a long sampled path whose states the delays reveal; recorded and analyzed logs,
whose 95 % intervals must cover the theory; the Wi-Fi generator's own draws.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

from aoi_trace.analysis.report import analyze_log
from aoi_trace.channels import Markov, parse_channel
from aoi_trace.commands.cli import main
from aoi_trace.commands.record import record
from aoi_trace.commands.replay import replay_log
from aoi_trace.commands.sweep_grid import load_sweep, run_point
from aoi_trace.commands.view import save_rrd
from aoi_trace.config import RunConfig
from aoi_trace.errors import ConfigError
from aoi_trace.theory import e_delta, ef_delta

ROOT = Path(__file__).resolve().parents[2]
SAMPLES = ROOT / "sample_logs"
GE = SAMPLES / "gilbert_elliott.toml"
ISSUE_FORM = 'transition = [[0.95, 0.05], [0.30, 0.70]]\nstates = ["geometric:p=0.8", "geometric:p=0.1"]\n'


def channel_file(tmp_path: Path, text: str, name: str = "ch.toml") -> str:
    path = tmp_path / name
    path.write_text(text)
    return str(path)


def test_the_issues_form_and_the_sample_parse_with_their_stationary_law(tmp_path):
    for path in (channel_file(tmp_path, ISSUE_FORM), str(GE)):
        ch = parse_channel(f"markov:path={path}")
        assert isinstance(ch, Markov) and ch.spec == f"markov:path={path}"
        # π = (0.3, 0.05) / 0.35 solves π T = π; E[Y] = π_0 / 0.8 + π_1 / 0.1
        np.testing.assert_allclose(ch.stationary, [6 / 7, 1 / 7], rtol=1e-14)
        assert ch.pmf().mean == pytest.approx(6 / 7 / 0.8 + 1 / 7 / 0.1, rel=1e-13)
        assert ch.pair_law().kind == "pair (Markov, 2 states)"


# --------------------------------------------------------------------------- bad input
BAD = [
    (
        'transition = [[0.9, 0.2], [0.3, 0.7]]\nstates = ["geometric:p=0.8", "geometric:p=0.1"]',
        "row 0 of transition sums to 1.1",
    ),
    ('transition = [[1.2, -0.2], [0.3, 0.7]]\nstates = ["geometric:p=0.8", "geometric:p=0.1"]', "is negative"),
    ('transition = [[1, 0], [0, 1]]\nstates = ["geometric:p=0.8", "geometric:p=0.1"]', "reducible"),
    ('transition = [[0.5, 0.5], [0, 1]]\nstates = ["geometric:p=0.8", "geometric:p=0.1"]', "reducible"),
    (
        'transition = [[0.5, 0.5], [0.5, 0.5]]\nstates = ["geometric:p=2", "geometric:p=0.1"]',
        "state 0 .* is not a delay spec",
    ),
    ('transition = [[0.5, 0.5], [0.5, 0.5]]\nstates = ["geometric:p=0.5", "zipf:a=2"]', "unknown channel 'zipf'"),
    ('transition = [[0.5, 0.5], [0.5, 0.5]]\nstates = ["geometric:p=0.5"]', "is 2×2 but 1 state"),
    ('transition = [[1.0]]\nstates = ["geometric:p=0.5", "geometric:p=0.1"]', "is 1×1 but 2 state"),
    (
        'transition = [[0.5, 0.5], [0.5, 0.5]]\nstates = ["trace:path=x.txt", "geometric:p=0.1"]',
        "state 0 is a trace: channel",
    ),
    (
        'transition = [[0.5, 0.5], [0.5, 0.5]]\nstates = ["geometric:p=0.5", "markov:path=a.toml"]',
        "state 1 is a markov: channel",
    ),
    ('transition = [[0.5, 0.5], [1.0]]\nstates = ["geometric:p=0.5", "geometric:p=0.1"]', "equally long rows"),
    ('transition = [[1.0]]\nstates = ["geometric:p=0.5"]\nextra = 1', "unknown key 'extra'"),
    ('states = ["geometric:p=0.5"]', "missing key 'transition'"),
    ("transition = [[1.0]]\nstates = [1]", "states must be a list of delay specs"),
    ("transition = [[1.0]\nstates = 3", "is not valid TOML"),
]


@pytest.mark.parametrize(("text", "match"), BAD)
def test_a_bad_markov_channel_is_one_sentence_and_exit_2(tmp_path, capsys, text, match):
    path = channel_file(tmp_path, text)
    with pytest.raises(ConfigError, match=match):
        parse_channel(f"markov:path={path}")
    code = main(["theory", "--channel", f"markov:path={path}"])
    err = capsys.readouterr().err
    assert code == 2
    assert err.startswith("aoi-trace: error: ") and err.count("\n") == 1, err


def test_a_missing_markov_file_is_one_sentence(tmp_path, capsys):
    assert main(["theory", "--channel", f"markov:path={tmp_path / 'none.toml'}"]) == 2
    err = capsys.readouterr().err
    assert "cannot read the Markov channel file" in err and err.count("\n") == 1


# --------------------------------------------------------------------------- the sampler
def test_the_sampled_path_is_the_chain_across_calls_and_starts_stationary(tmp_path):
    """With deterministic states (1 and 5 slots) each delay names its state: the transition
    frequencies over many short calls are T, calls included, and fresh streams start in π."""
    T = [[0.7, 0.2, 0.1], [0.3, 0.3, 0.4], [0.5, 0.0, 0.5]]
    text = f'transition = {T}\nstates = ["deterministic:y=1", "deterministic:y=5", "deterministic:y=9"]\n'
    ch = parse_channel(f"markov:path={channel_file(tmp_path, text)}")
    rng = np.random.default_rng(7)
    states = np.concatenate([ch.sample(rng, 7) for _ in range(30_000)]) // 4  # 1, 5, 9 -> 0, 1, 2
    counts = np.zeros((3, 3))
    np.add.at(counts, (states[:-1], states[1:]), 1)
    np.testing.assert_allclose(counts / counts.sum(axis=1, keepdims=True), T, atol=0.012)
    assert counts[2, 1] == 0  # an impossible transition never happens
    first = np.array([ch.sample(np.random.default_rng(s), 1)[0] // 4 for s in range(6000)])
    np.testing.assert_allclose(np.bincount(first, minlength=3) / first.size, ch.stationary, atol=0.02)


def test_the_sampler_is_reproducible_by_seed():
    ch = parse_channel(f"markov:path={GE}")
    a = np.concatenate([ch.sample(np.random.default_rng(5), 100)] + [ch.sample(np.random.default_rng(6), 50)])
    b = np.concatenate([ch.sample(np.random.default_rng(5), 100)] + [ch.sample(np.random.default_rng(6), 50)])
    np.testing.assert_array_equal(a, b)
    rng1, rng2 = np.random.default_rng(9), np.random.default_rng(9)
    np.testing.assert_array_equal(
        np.concatenate([ch.sample(rng1, 10), ch.sample(rng1, 20)]),
        np.concatenate([ch.sample(rng2, 10), ch.sample(rng2, 20)]),
    )


# --------------------------------------------------------------------------- finiteness
def pair_law_zero_wait(a: float, p_good: dict[int, float], p: float, T: np.ndarray, top: int) -> float:
    """E[f(Δ)] of zero-wait: Σ P(y,y') [F(y+y') - F(y)] / E[Y], the geometric state cut at ``top``."""
    support = np.arange(1, top + 1)
    states = np.vstack(
        ([p_good.get(int(y), 0.0) for y in support], p * (1 - p) ** (support - 1.0))
    )  # (2, n), the tail past top dropped
    pi = np.array([T[1, 0], T[0, 1]]) / (T[0, 1] + T[1, 0])
    P = np.einsum("s,sy,st,tz->yz", pi, states, T, states)
    f = np.concatenate(([0.0], np.cumsum(a ** (2.0 * np.arange(2 * top)))))  # f(j) = Σ_{i<j} a^2i
    F = np.concatenate(([0.0], np.cumsum(f)))
    num = np.sum(P * (F[support[:, None] + support[None, :]] - F[support][:, None]))
    return float(num / (P.sum(axis=0) @ support))


def test_finiteness_on_both_sides_of_the_boundary_of_a_markov_channel_with_one_geometric_state(tmp_path, capsys):
    """J is finite iff every state's E_s[ρ^2Y] is: here iff (1 - 0.5) ρ² < 1, the geometric state's
    bound (the other state is bounded). The finite side's value is the pair-law double sum."""
    text = 'transition = [[0.9, 0.1], [0.5, 0.5]]\nstates = ["pmf:1=0.5,3=0.5", "geometric:p=0.5"]\n'
    spec = f"markov:path={channel_file(tmp_path, text)}"
    crit = math.sqrt(2.0)
    values = {}
    for a in (0.7, 1.2, crit * 0.995, crit * 1.005, crit * 1.5):
        cfg = RunConfig.build({"A": a, "channel": spec, "policy": "zero-wait"})
        values[a] = ef_delta(cfg.terms, cfg.policy.waits)
        assert cfg.terms.finite == (a < crit)
    T = np.array([[0.9, 0.1], [0.5, 0.5]])
    for a, top in ((0.7, 80), (1.2, 200)):  # (1-p) a² = 0.245, 0.72: the cut tails are below 1e-20
        assert values[a] == pytest.approx(pair_law_zero_wait(a, {1: 0.5, 3: 0.5}, 0.5, T, top), rel=1e-10)
    assert math.isfinite(values[crit * 0.995]) and values[crit * 0.995] > values[1.2]
    assert values[crit * 1.005] == math.inf and values[crit * 1.5] == math.inf
    assert main(["theory", "--A", str(crit * 1.005), "--channel", spec, "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["finite"] is False and rep["ef_delta"] is None and rep["law"] == "pair (Markov, 2 states)"
    assert main(["theory", "--A", str(crit * 0.995), "--channel", spec, "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["finite"] is True


def test_the_bounded_state_alone_never_makes_j_infinite(tmp_path):
    text = 'transition = [[0.9, 0.1], [0.5, 0.5]]\nstates = ["pmf:1=0.5,3=0.5", "uniform:low=2,high=40"]\n'
    cfg = RunConfig.build({"A": 1.5, "channel": f"markov:path={channel_file(tmp_path, text)}", "policy": "optimal"})
    assert cfg.terms.finite and math.isfinite(ef_delta(cfg.terms, cfg.policy.waits))


# --------------------------------------------------------------------------- logs
@pytest.fixture(scope="module")
def ge_logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """10^6-slot logs of the sample Gilbert–Elliott channel, A = 0.9, zero-wait and optimal."""
    d = tmp_path_factory.mktemp("ge")
    out = {}
    for policy in ("zero-wait", "optimal"):
        cfg = RunConfig.build({"A": 0.9, "channel": f"markov:path={GE}", "policy": policy})
        out[policy] = d / f"{policy}.mcap"
        record(cfg, out=out[policy], slots=1_000_000, seed=12, force=True)
    return out


@pytest.mark.parametrize("policy", ["zero-wait", "optimal"])
def test_a_million_slot_markov_log_covers_the_pair_law_theory_not_the_iid_one(ge_logs, policy):
    row = analyze_log(ge_logs[policy])
    cfg = RunConfig.build({"A": 0.9, "channel": f"markov:path={GE}", "policy": policy})
    theory = ef_delta(cfg.terms, cfg.policy.waits)
    assert row.ef_delta_theory == pytest.approx(theory, rel=1e-12)
    est = row.ef_delta_empirical
    assert est.ci95_low is not None and est.ci95_high is not None
    assert est.ci95_low <= theory <= est.ci95_high
    aoi = row.e_delta_empirical
    assert aoi.ci95_low is not None and aoi.ci95_high is not None
    assert row.e_delta_theory == pytest.approx(e_delta(cfg.channel.pair_law(), cfg.policy.waits), rel=1e-12)
    assert aoi.ci95_low <= row.e_delta_theory <= aoi.ci95_high
    iid = RunConfig.build({"A": 0.9, "channel": f"iid:markov:path={GE}", "policy": cfg.policy.spec})
    wrong = ef_delta(iid.terms, cfg.policy.waits)
    assert not est.ci95_low <= wrong <= est.ci95_high  # the i.i.d. theory of the same marginal misses
    assert row.theorem1_consistent


def test_replay_of_a_markov_log_under_the_optimum_covers_its_theory(ge_logs, tmp_path):
    res = replay_log(ge_logs["zero-wait"], out=tmp_path / "opt.mcap", policy="optimal")
    assert res.channel == f"markov:path={GE}"
    row = analyze_log(res.path)
    cfg = RunConfig.build({"A": 0.9, "channel": f"markov:path={GE}", "policy": "optimal"})
    theory = ef_delta(cfg.terms, cfg.policy.waits)
    assert row.ef_delta_theory == pytest.approx(theory, rel=1e-12)
    est = row.ef_delta_empirical
    assert est.ci95_low is not None and est.ci95_high is not None
    assert est.ci95_low <= theory <= est.ci95_high


def test_sweep_points_and_view_work_over_a_markov_channel(tmp_path):
    sweep = tmp_path / "sweep.toml"
    sweep.write_text(
        f'slots = 20000\nseeds = [1]\n[base]\nA = 0.9\nchannel = "markov:path={GE}"\n'
        '[grid]\npolicy = ["zero-wait", "optimal"]\n'
    )
    points = load_sweep(sweep).points
    assert len(points) == 2
    for point in points:
        row = run_point(point, log_dir=str(tmp_path))
        assert row.error is None, row.error
        cfg = RunConfig.build(point.values)
        assert row.analysis["ef_delta_theory"] == pytest.approx(ef_delta(cfg.terms, cfg.policy.waits), rel=1e-12)
        assert row.log is not None
    rrd = save_rrd(row.log, tmp_path / "ge.rrd")
    assert rrd.stat().st_size > 0


# --------------------------------------------------------------------------- the Wi-Fi generator's channel
def test_the_wifi_markov_file_is_the_generators_channel():
    """sample_logs/wifi_markov.toml against 2·10^5 delays of scripts/make_wifi_delays.py's own
    generator: the marginal, and the pair law's chance that a long delay follows a long one."""
    sys.path.insert(0, str(ROOT / "scripts"))
    try:
        import make_wifi_delays as gen
    finally:
        sys.path.pop(0)
    assert (SAMPLES / "wifi_markov.toml").read_text() == gen.markov_text()  # the file is what the script writes
    ch = parse_channel(f"markov:path={SAMPLES / 'wifi_markov.toml'}")
    d = np.array(gen.delays(200_000, seed=5))
    law = ch.pair_law()
    emp = np.bincount(d, minlength=401)[law.marginal.support] / d.size
    assert 0.5 * np.abs(emp - law.marginal.prob).sum() < 0.01  # total variation
    assert d.mean() == pytest.approx(law.marginal.mean, rel=0.02)
    joint = law.joint()
    long = law.marginal.support > 6
    p_long_long = joint[np.ix_(long, long)].sum() / joint[long].sum()
    emp_long_long = np.mean(d[1:][d[:-1] > 6] > 6)
    assert emp_long_long == pytest.approx(p_long_long, abs=0.02)
    assert p_long_long > 2 * law.marginal.prob[long].sum()  # long delays come in bursts


@pytest.mark.parametrize("spec", [f"markov:path={GE}", f"trace:path={SAMPLES / 'wifi_delays.txt'}"])
def test_figure_waits_draws_a_channel_with_memory(tmp_path, capsys, spec):
    out = tmp_path / "waits.png"
    assert main(["figure", "waits", "--channel", spec, "--A", "0.9", "-o", str(out)]) == 0
    assert out.stat().st_size > 10_000 and capsys.readouterr().out.strip() == f"wrote {out}"
    assert main(["figure", "waits", "--channel", "markov:path=missing.toml", "-o", str(out)]) == 2
    assert capsys.readouterr().err.count("\n") == 1
