"""Replay, compare and the trace channel (issue 6).

The oracles: the source log itself (a replay under its own policy), a direct simulation with the
same seed (the simulator draws noise and channel from separate streams, so a direct run under
another policy sees the same draws as a replay), the exact theory (``ef_delta``), closed forms
(the memoryless geometric), the jackknife, and the spread of the estimate over seeds.
"""

from __future__ import annotations

import hashlib
import json
import math
import re
import subprocess
import sys
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import cli, f_by_powers
from mcap.writer import Writer

from aoi_trace.analysis.compare import compare_readers, paired_ratio_difference
from aoi_trace.analysis.draws import slot_noise
from aoi_trace.analysis.metrics import BatchMeans, t_quantile_975
from aoi_trace.analysis.replay_draws import LogDraws
from aoi_trace.analysis.report import analyze_log
from aoi_trace.block import Block
from aoi_trace.channels import ChannelWarning, Trace, parse_channel, read_delays
from aoi_trace.commands.cli import main
from aoi_trace.commands.record import log_config, record
from aoi_trace.commands.replay import replay_log
from aoi_trace.config import RunConfig
from aoi_trace.recorders.log_delays import logged_transmissions
from aoi_trace.recorders.mcaplog import schema as sc
from aoi_trace.recorders.mcaplog.reader import open_log
from aoi_trace.recorders.mcaplog.writer import McapRecorder
from aoi_trace.simulator import concat_blocks, simulate
from aoi_trace.theory import ef_delta

ROOT = Path(__file__).resolve().parents[2]
SAMPLES = ROOT / "sample_logs"
WIFI = SAMPLES / "wifi_delays.txt"
PAPER = {"A": 0.9, "channel": "geometric:p=0.2"}  # the paper's A = 0.9, p = 0.2 case
D2 = {
    "A": "[[1.0, 0.1], [0.0, 0.95]]",
    "B": "[[0], [1]]",
    "sigma": "[[1, 0.3], [0.3, 0.5]]",
    "channel": "poisson:mean=4",
    "max_wait": 40,
}
PER_SLOT = ("slot", "x", "u", "x_hat", "aoi", "w")
EVENTS = {
    "samples": ("packet", "slot", "wait", "prev_transmission"),
    "departures": ("packet", "generated_slot", "slot", "transmission"),
}


# --------------------------------------------------------------------------- helpers
def read_all(path: Path) -> tuple[Block, dict[str, Any]]:
    with open_log(path) as log:
        return concat_blocks(list(log.blocks())), log.config or {}


def prefix(block: Block, n: int) -> dict[str, np.ndarray]:
    """The per-slot columns and events of the first n slots, as named arrays."""
    out = {f: getattr(block, f)[:n] for f in PER_SLOT if getattr(block, f) is not None}
    for table, names in EVENTS.items():
        t = getattr(block, table)
        keep = t.slot < n
        out.update({f"{table}.{f}": getattr(t, f)[keep] for f in names})
    return out


def assert_bit_identical(got: Block, want: Block, n: int | None = None) -> None:
    n = len(want) if n is None else n
    a, b = prefix(got, n), prefix(want, n)
    assert a.keys() == b.keys()
    for key in a:
        assert a[key].dtype == b[key].dtype and a[key].tobytes() == b[key].tobytes(), key


def record_log(path: Path, values: dict[str, Any], *, slots: int, seed: int, noise: bool = True) -> Path:
    record(RunConfig.build(values), out=path, slots=slots, seed=seed, with_noise=noise, force=True)
    return path


def write_log(path: Path, values: dict[str, Any], config: dict[str, Any], *, slots: int, seed: int) -> Path:
    """A recorder log of a simulated run whose aoi_trace.config is ``config`` (keys left out on purpose)."""
    cfg = RunConfig.build(values)
    with McapRecorder(path, config=config, d=cfg.system.d, q=cfg.system.q, with_noise=True) as rec:
        for block in simulate(cfg, slots=slots, seed=seed):
            rec.write(block)
    return path


def write_json_log(
    path: Path, block: Block, config: dict[str, Any], *, drop: tuple[str, ...] = (), shift: int = 0
) -> Path:
    """The block as a test bed would log it: JSON messages, no schema, no noise topic, a foreign library."""
    with path.open("wb") as fh:
        w = Writer(fh)
        w.start(profile="", library="testbed-logger/0.3")
        topics = [sc.TOPIC_STATE, sc.TOPIC_ESTIMATE, sc.TOPIC_SAMPLE, sc.TOPIC_DEPARTURE]
        ids = {t: w.register_channel(t, "json", 0) for t in topics if t not in drop}

        def put(topic: str, slot: int, fields: dict[str, Any]) -> None:
            if topic in ids:
                w.add_message(ids[topic], (slot + shift) * 1_000_000, json.dumps(fields).encode(), slot * 1_000_000)

        s, p = block.samples, block.departures
        si = di = 0
        for i, slot in enumerate(block.slot.tolist()):
            put(sc.TOPIC_STATE, slot, {"slot": slot + shift, "x": block.x[i].tolist(), "u": block.u[i].tolist()})
            est = {"slot": slot + shift, "x_hat": block.x_hat[i].tolist(), "aoi": int(block.aoi[i])}
            put(sc.TOPIC_ESTIMATE, slot, est)
            while si < len(s) and s.slot[si] == slot:
                put(
                    sc.TOPIC_SAMPLE,
                    slot,
                    {k: int(getattr(s, k)[si]) + (shift if k == "slot" else 0) for k in EVENTS["samples"]},
                )
                si += 1
            while di < len(p) and p.slot[di] == slot:
                fields = {k: int(getattr(p, k)[di]) for k in EVENTS["departures"]}
                fields["slot"] += shift
                fields["generated_slot"] += shift
                put(sc.TOPIC_DEPARTURE, slot, fields)
                di += 1
        w.add_metadata(sc.CONFIG_METADATA_NAME, {k: json.dumps(v) for k, v in config.items()})
        w.finish()
    return path


def theory(values: dict[str, Any]) -> float:
    cfg = RunConfig.build(values)
    return ef_delta(cfg.terms, cfg.policy.waits)


@pytest.fixture(scope="module")
def paper_logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The paper's case, 300k slots (three simulator blocks), under zero-wait and optimal, one seed."""
    d = tmp_path_factory.mktemp("paper")
    return {
        p: record_log(d / f"{p}.mcap", {**PAPER, "policy": p}, slots=300_000, seed=11) for p in ("zero-wait", "optimal")
    }


# --------------------------------------------------------------------------- replay
@pytest.mark.parametrize("name", ["d1_zero_wait", "d1_meas", "d1_optimal", "d2_optimal"])
def test_replay_under_the_logs_own_policy_is_bit_identical(tmp_path: Path, name: str) -> None:
    src = SAMPLES / f"{name}.mcap"
    res = replay_log(src, out=tmp_path / "r.mcap")
    got, config = read_all(res.path)
    want, src_config = read_all(src)
    assert_bit_identical(got, want)
    assert res.fresh_packets == 0 and res.noise == "recorded"
    assert config["policy"] == src_config["policy"]
    assert config["replay_of"]["sha256"] == hashlib.sha256(src.read_bytes()).hexdigest()
    assert config["replay_of"]["path"] == str(src)


def test_replay_is_bit_identical_across_simulator_blocks(tmp_path: Path, paper_logs: dict[str, Path]) -> None:
    # 300k slots: three simulator blocks, each fed from several of the log's chunks
    res = replay_log(paper_logs["optimal"], out=tmp_path / "r.mcap")
    assert_bit_identical(read_all(res.path)[0], read_all(paper_logs["optimal"])[0])


def test_replay_of_zero_wait_under_optimal_is_the_direct_optimal_run(
    tmp_path: Path, paper_logs: dict[str, Path]
) -> None:
    # optimal samples less often than zero-wait: every transmission time it needs is in the log,
    # including that of the packet in flight at the end, so the replay is the direct run, bit for bit
    res = replay_log(paper_logs["zero-wait"], out=tmp_path / "r.mcap", policy="optimal")
    assert res.fresh_packets == 0 and res.policy == "optimal"
    assert_bit_identical(read_all(res.path)[0], read_all(paper_logs["optimal"])[0])


def test_replay_that_samples_more_often_draws_past_the_log_and_says_so(
    tmp_path: Path, paper_logs: dict[str, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    src = paper_logs["optimal"]
    code, out, err = cli(
        capsys, "replay", str(src), "--policy", "zero-wait", "-o", str(tmp_path / "r.mcap"), "--json"
    )
    assert code == 0
    rep = json.loads(out)
    got, config = read_all(tmp_path / "r.mcap")
    src_block, _ = read_all(src)
    recorded = len(src_block.departures)
    assert rep["recorded_packets"] == recorded
    assert rep["fresh_packets"] == int(got.samples.packet[-1]) - recorded > 0
    assert f"{rep['fresh_packets']:,} packets past the {recorded:,}" in err
    assert config["replay_of"]["fresh_packets_needed"] is True
    # up to the slot where it samples the first packet the log does not hold, the replay is the
    # direct zero-wait run with the same seed
    first_fresh = int(got.samples.slot[got.samples.packet == recorded + 1][0])
    direct, _ = read_all(paper_logs["zero-wait"])
    assert_bit_identical(got, direct, n=first_fresh + 1)
    assert not np.array_equal(got.aoi, direct.aoi)  # past it, the fresh draws are other draws
    # and the fresh draws are seeded: the same replay writes the same bytes
    assert main(["replay", str(src), "--policy", "zero-wait", "-o", str(tmp_path / "again.mcap"), "--quiet"]) == 0
    assert (tmp_path / "again.mcap").read_bytes() == (tmp_path / "r.mcap").read_bytes()


def test_noise_is_recovered_from_state_and_control(tmp_path: Path) -> None:
    values = {**D2, "policy": "optimal"}
    with_noise = record_log(tmp_path / "n.mcap", values, slots=20_000, seed=3)
    without = record_log(tmp_path / "nn.mcap", values, slots=20_000, seed=3, noise=False)
    cfg = RunConfig.build(values)
    want, _ = read_all(with_noise)
    with open_log(without) as log:
        assert not log.has_noise
        chunks = list(slot_noise(log, cfg.system.A, cfg.system.B, last=math.nan))
    assert len(chunks) > 2  # the recovery crosses the log's block boundaries
    w = np.concatenate([c for _, c in chunks])
    assert np.all(np.isnan(w[-1]))  # the last slot's noise drives x[N], past the log
    err = np.abs(w[:-1] - want.w[:-1]) / (1.0 + np.abs(want.w[:-1]))
    assert err.max() < 1e-12


def test_replay_without_a_noise_topic_gives_the_trace_with_it(tmp_path: Path) -> None:
    values = {**D2, "policy": "meas"}
    with_noise = record_log(tmp_path / "n.mcap", values, slots=20_000, seed=4)
    without = record_log(tmp_path / "nn.mcap", values, slots=20_000, seed=4, noise=False)
    res = replay_log(without, out=tmp_path / "r.mcap", policy="optimal")
    direct = replay_log(with_noise, out=tmp_path / "rd.mcap", policy="optimal")
    assert res.noise == "recovered" and direct.noise == "recorded"
    got, config = read_all(res.path)
    want, _ = read_all(direct.path)
    assert config["replay_of"]["noise"] == "recovered" and got.w is None
    for f in ("x", "u", "x_hat"):
        np.testing.assert_allclose(getattr(got, f), getattr(want, f), rtol=1e-9, atol=1e-9)
    for key, value in prefix(want, len(want)).items():
        if key.startswith(("samples", "departures")) or key == "aoi":
            np.testing.assert_array_equal(prefix(got, len(got))[key], value)


def test_test_bed_json_log_without_noise_replays_under_its_own_policy(tmp_path: Path) -> None:
    values = {**PAPER, "policy": "meas"}
    cfg = RunConfig.build(values)
    block = concat_blocks(list(simulate(cfg, slots=8_000, seed=5)))
    config = log_config(cfg, seed=5, slots=8_000, slot_ns=1_000_000)
    src = write_json_log(tmp_path / "bed.mcap", block, config)
    res = replay_log(src, out=tmp_path / "r.mcap")
    got, _ = read_all(res.path)
    assert res.noise == "recovered"
    np.testing.assert_allclose(got.x, block.x, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(got.x_hat, block.x_hat, rtol=1e-9, atol=1e-9)
    np.testing.assert_array_equal(got.aoi, block.aoi)
    np.testing.assert_array_equal(got.departures.transmission, block.departures.transmission)


def test_the_packet_in_flight_is_drawn_given_what_the_log_knows() -> None:
    # geometric is memoryless: Y given Y >= c is c - 1 + geometric(p), mean c - 1 + 1/p
    p, c, n = 0.2, 7, 400
    channel = parse_channel(f"geometric:p={p}")
    first = []
    for seed in range(n):
        draws = LogDraws(
            noise_rows=iter(()), transmission_rows=iter([(np.array([3, 1]),)]), recorded=2, censor=c,
            fresh=channel, seed=seed, slots=100,
        )  # fmt: skip
        y = draws.transmissions(5)
        assert y[:2].tolist() == [3, 1]
        first.append(y[2])
    first = np.asarray(first)
    assert first.min() >= c and np.any(first == c)
    mean, sd = c - 1 + 1 / p, math.sqrt(1 - p) / p
    assert abs(first.mean() - mean) < 4 * sd / math.sqrt(n)


# --------------------------------------------------------------------------- the trace channel
def test_trace_channel_replays_the_file_in_order_and_cycles_with_a_warning() -> None:
    ch = parse_channel(f"trace:path={WIFI}")
    assert isinstance(ch, Trace) and ch.spec == f"trace:path={WIFI}"
    delays = read_delays(WIFI, None)
    values, counts = np.unique(delays, return_counts=True)
    np.testing.assert_array_equal(ch.pmf().support, values)
    np.testing.assert_allclose(ch.pmf().prob, counts / delays.size)
    rng = np.random.default_rng(123)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        first = ch.sample(rng, 1500)
    with pytest.warns(ChannelWarning, match=f"holds {delays.size:,} delays; packets from 2,001 on .* cycled"):
        second = ch.sample(rng, 1000)
    np.testing.assert_array_equal(np.concatenate((first, second)), np.tile(delays, 2)[:2500])
    np.testing.assert_array_equal(ch.sample(np.random.default_rng(123), 5), delays[:5])  # a new stream starts over


def test_trace_channel_theory_is_its_pair_law_and_meas_its_marginal() -> None:
    # issue 12: a trace's theory is that of its cyclic pairs (tests/core/test_laws.py), empirical: is i.i.d.;
    # MEAS is defined on the marginal, the empirical distribution, for both
    a = RunConfig.build({"A": 0.9, "channel": f"trace:path={WIFI}", "policy": "meas"})
    b = RunConfig.build({"A": 0.9, "channel": f"empirical:path={WIFI}", "policy": "meas"})
    assert a.policy.beta == b.policy.beta
    np.testing.assert_array_equal(a.policy.waits, b.policy.waits)
    pair = theory({"A": 0.9, "channel": f"trace:path={WIFI}", "policy": "zero-wait"})
    iid = theory({"A": 0.9, "channel": f"empirical:path={WIFI}", "policy": "zero-wait"})
    assert pair == pytest.approx(3.14582, abs=5e-6) and iid == pytest.approx(2.95832, abs=5e-6)


def test_a_run_over_a_trace_takes_it_packet_by_packet_and_is_reproducible(tmp_path: Path) -> None:
    values = {"A": 0.9, "channel": f"trace:path={WIFI}", "policy": "zero-wait"}
    with pytest.warns(ChannelWarning, match="cycled"):
        a = record_log(tmp_path / "a.mcap", values, slots=12_000, seed=1)
        b = record_log(tmp_path / "b.mcap", values, slots=12_000, seed=2)
    got, config = read_all(a)
    delays = read_delays(WIFI, None)
    y = got.departures.transmission
    assert y.size > delays.size  # it went round
    np.testing.assert_array_equal(y, np.resize(delays, y.size))
    np.testing.assert_array_equal(read_all(b)[0].departures.transmission, y)  # every run starts at the first delay
    assert config["channel"] == f"trace:path={WIFI}"


def test_replay_round_trip_over_a_trace_continues_the_trace(tmp_path: Path) -> None:
    # zero-wait -> optimal -> zero-wait: the second replay needs packets past the optimal log, and a
    # trace channel gives them exactly (packet k takes delay k), so it is the first log again
    values = {"A": 0.9, "channel": f"trace:path={WIFI}", "policy": "zero-wait"}
    with pytest.warns(ChannelWarning, match="cycled"):
        src = record_log(tmp_path / "zw.mcap", values, slots=12_000, seed=1)
    opt = replay_log(src, out=tmp_path / "opt.mcap", policy="optimal")
    back = replay_log(opt.path, out=tmp_path / "back.mcap", policy="zero-wait")
    assert back.fresh_packets > 0 and "packet k takes its delay k" in back.warnings[-1]
    assert_bit_identical(read_all(back.path)[0], read_all(src)[0])


def test_trace_channel_from_an_mcap_logs_departures() -> None:
    src = SAMPLES / "d1_zero_wait.mcap"
    ch = parse_channel(f"trace:path={src}", log_delays=logged_transmissions)
    want, _ = read_all(src)
    np.testing.assert_array_equal(ch.delays, want.departures.transmission)
    cfg = RunConfig.build(
        {"A": 1.0, "channel": f"trace:path={src}", "policy": "zero-wait"}, log_delays=logged_transmissions
    )
    with pytest.warns(ChannelWarning, match=f"packets from {ch.delays.size + 1} on"):  # the simulator draws ahead
        got = concat_blocks(list(simulate(cfg, slots=len(want), seed=99)))
    # zero-wait on the log's own delays schedules its departures again
    np.testing.assert_array_equal(got.departures.slot, want.departures.slot)


def test_wifi_delays_are_made_by_their_script_byte_for_byte(tmp_path: Path) -> None:
    out = tmp_path / "w.txt"
    subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "make_wifi_delays.py"), str(out)], check=True, capture_output=True
    )
    assert out.read_bytes() == WIFI.read_bytes()
    delays = read_delays(WIFI, None)
    assert delays.size == 2000 and delays.max() > 50 * np.median(delays)  # heavy-tailed
    bad = delays > 5
    assert np.mean(bad[1:] & bad[:-1]) > 2 * np.mean(bad) ** 2  # bursty: long delays come together


# --------------------------------------------------------------------------- compare
@dataclass
class MemoryLog:
    """An in-memory stand-in for a LogReader (what compare_readers reads)."""

    path: Path
    config: dict[str, Any]
    parts: list[Block]
    d: int = 1
    q: int = 1
    has_noise: bool = True
    warnings: list[str] = field(default_factory=list)

    @property
    def slots(self) -> int:
        return sum(len(b) for b in self.parts)

    def blocks(self) -> Any:
        return iter(self.parts)


def memory_log(values: dict[str, Any], *, slots: int, seed: int) -> MemoryLog:
    cfg = RunConfig.build(values)
    config = json.loads(json.dumps(log_config(cfg, seed=seed, slots=slots, slot_ns=1)))
    return MemoryLog(path=Path(f"memory-{seed}"), config=config, parts=list(simulate(cfg, slots=slots, seed=seed)))


def test_compare_optimal_against_zero_wait_on_the_papers_case(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    zw = record_log(tmp_path / "zw.mcap", {**PAPER, "policy": "zero-wait"}, slots=1_000_000, seed=1)
    assert main(["replay", str(zw), "--policy", "optimal", "-o", str(tmp_path / "opt.mcap"), "--quiet"]) == 0
    code, out, err = cli(capsys, "compare", str(zw), str(tmp_path / "opt.mcap"), "--json")
    assert code == 0
    rep = json.loads(out)
    assert rep["paired"] and rep["noise_shared"] and rep["channel_shared"]
    assert rep["relation"] == "the second is a replay of the first"
    diff, unpaired = rep["ef_delta_difference"], rep["ef_delta_difference_unpaired"]
    ratio = (unpaired["ci95_high"] - unpaired["ci95_low"]) / (diff["ci95_high"] - diff["ci95_low"])
    assert ratio >= 5.0
    exact = theory({**PAPER, "policy": "optimal"}) - theory({**PAPER, "policy": "zero-wait"})
    assert exact < 0 and diff["ci95_high"] < 0 and rep["better"] == "second"
    assert diff["ci95_low"] <= exact <= diff["ci95_high"]
    sq = rep["sq_error_difference"]
    assert sq["paired"] and sq["ci95_high"] - sq["ci95_low"] < (
        rep["sq_error_difference_unpaired"]["ci95_high"] - rep["sq_error_difference_unpaired"]["ci95_low"]
    )
    print(f"E[f(Δ)] width ratio {ratio:.2f}, squared-error width ratio {rep['sq_error_width_ratio']:.2f}")


def test_per_log_ef_delta_is_analyzes_renewal_estimate(paper_logs: dict[str, Path]) -> None:
    with open_log(paper_logs["zero-wait"]) as a, open_log(paper_logs["optimal"]) as b:
        rep = compare_readers(a, b).to_json()
    for key, name in (("first", "zero-wait"), ("second", "optimal")):
        assert math.isclose(
            rep[key]["ef_delta"]["mean"], analyze_log(paper_logs[name]).to_json()["ef_delta_renewal"], rel_tol=1e-12
        )
    # two records with the same seed and channel share their draws: paired without a replay
    assert rep["paired"] and rep["relation"] is None


def test_unrelated_logs_are_compared_unpaired(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    a = record_log(tmp_path / "a.mcap", {**PAPER, "policy": "zero-wait"}, slots=20_000, seed=1)
    b = record_log(tmp_path / "b.mcap", {**PAPER, "policy": "optimal"}, slots=20_000, seed=2)
    code, out, err = cli(capsys, "compare", str(a), str(b), "--json")
    rep = json.loads(out)
    assert code == 0 and not rep["paired"] and not rep["noise_shared"] and not rep["channel_shared"]
    assert rep["ef_delta_difference"] == rep["ef_delta_difference_unpaired"]
    assert rep["sq_error_difference"] == rep["sq_error_difference_unpaired"]
    assert "do not share their noise" in err and "do not share their transmission times" in err
    code, out, _ = cli(capsys, "compare", str(a), str(b))
    assert "unpaired: the logs do not share their noise and transmission times" in out


def test_logs_sharing_only_their_noise_are_paired_only_on_the_squared_error() -> None:
    # the sample logs are all seed 2019: d1_zero_wait (p = 0.1) and d1_optimal (p = 0.2) draw the same
    # noise but other transmission times; d1_zero_wait and d1_meas (both p = 0.1) share both
    with open_log(SAMPLES / "d1_zero_wait.mcap") as a, open_log(SAMPLES / "d1_optimal.mcap") as b:
        rep = compare_readers(a, b).to_json()
    assert rep["noise_shared"] and not rep["channel_shared"] and not rep["paired"]
    assert rep["sq_error_difference"]["paired"] and not rep["ef_delta_difference"]["paired"]
    with open_log(SAMPLES / "d1_zero_wait.mcap") as a, open_log(SAMPLES / "d1_meas.mcap") as b:
        assert compare_readers(a, b).to_json()["paired"]


def test_compare_pairs_logs_without_noise_topics_by_the_recovered_noise(tmp_path: Path) -> None:
    src = record_log(tmp_path / "s.mcap", {**D2, "policy": "zero-wait"}, slots=20_000, seed=6, noise=False)
    res = replay_log(src, out=tmp_path / "r.mcap", policy="optimal")
    with open_log(src) as a, open_log(res.path) as b:
        rep = compare_readers(a, b).to_json()
    assert rep["paired"] and rep["first"]["noise"] == rep["second"]["noise"] == "recovered"


def test_intervals_are_calibrated_over_seeds() -> None:
    exact = theory({**PAPER, "policy": "optimal"}) - theory({**PAPER, "policy": "zero-wait"})
    seen: dict[str, tuple[list[float], list[float]]] = {}
    covered = 0

    def note(key: str, est: dict[str, Any], dof: int) -> None:
        means, ses = seen.setdefault(key, ([], []))
        means.append(est["mean"])
        ses.append((est["ci95_high"] - est["mean"]) / t_quantile_975(dof))

    for seed in range(40):
        a = memory_log({**PAPER, "policy": "zero-wait"}, slots=30_000, seed=seed)
        b = memory_log({**PAPER, "policy": "optimal"}, slots=30_000, seed=seed)
        rep = compare_readers(a, b).to_json()
        ef, sq = rep["ef_delta_difference"], rep["sq_error_difference"]
        assert ef["paired"] and sq["paired"]
        note("paired E[f(Δ)]", ef, ef["batches"] - 1)
        note("paired squared error", sq, sq["batches"] - 1)
        note("first E[f(Δ)]", rep["first"]["ef_delta"], 40)  # about 40 batches: the dof matters little here
        note("second E[f(Δ)]", rep["second"]["ef_delta"], 40)
        covered += ef["ci95_low"] <= exact <= ef["ci95_high"]
    # each reported standard error is the spread of its estimate over independent runs
    for key, (means, ses) in seen.items():
        assert 0.65 < np.std(means, ddof=1) / np.mean(ses) < 1.5, key
    assert covered >= 34  # of 40, at 95 %


def test_paired_ratio_interval_agrees_with_the_jackknife() -> None:
    # cycles built here from the departures alone, ζ from f by matrix powers
    cfg_a = RunConfig.build({**PAPER, "policy": "zero-wait"})
    cfg_b = RunConfig.build({**PAPER, "policy": "optimal"})
    A, Sigma = cfg_a.system.A, cfg_a.system.Sigma
    F = np.concatenate(([0.0], np.cumsum([f_by_powers(A, Sigma, j) for j in range(600)])))

    def cycles(cfg: RunConfig) -> tuple[np.ndarray, np.ndarray]:
        dep = concat_blocks(list(simulate(cfg, slots=40_000, seed=8))).departures
        prev_y = np.concatenate(([0], dep.transmission[:-1]))
        length = np.diff(np.concatenate(([0], dep.slot)))
        return F[prev_y + length] - F[prev_y], length.astype(float)

    (za, la), (zb, lb) = cycles(cfg_a), cycles(cfg_b)
    k = min(za.size, zb.size)
    bm = BatchMeans(4)
    bm.add(np.column_stack((za[:k], la[:k], zb[:k], lb[:k])))
    d = paired_ratio_difference(bm)
    assert math.isclose(d.mean, zb[:k].sum() / lb[:k].sum() - za[:k].sum() / la[:k].sum(), rel_tol=1e-12)
    sums = np.asarray(bm.full)
    b = sums.shape[0]
    assert bm.batch >= 50 and 32 <= b < 64  # no merging: the batches are BatchMeans's own
    tot = sums.sum(axis=0)
    rest = tot - sums
    leave_one_out = rest[:, 2] / rest[:, 3] - rest[:, 0] / rest[:, 1]
    jack = math.sqrt((b - 1) / b * np.sum((leave_one_out - leave_one_out.mean()) ** 2))
    half = t_quantile_975(b - 1) * jack
    assert math.isclose(d.ci95_high - d.mean, half, rel_tol=0.05)


# --------------------------------------------------------------------------- bad input
def _paper_config(**drop_or_set: Any) -> dict[str, Any]:
    cfg = RunConfig.build({**PAPER, "policy": "optimal"})
    config = log_config(cfg, seed=3, slots=6_000, slot_ns=1_000_000)
    for key, value in drop_or_set.items():
        if value is None:
            config.pop(key)
        else:
            config[key] = value
    return config


@pytest.mark.parametrize(
    ("config", "argv", "message"),
    [
        ({}, [], "has no aoi_trace.config metadata"),
        (_paper_config(A=None), [], "has no A: replay cannot rebuild the loop"),
        (_paper_config(K=None), [], r"has no K: .*give the gain with --K"),
        (_paper_config(policy=None), [], "names no policy; give one with --policy"),
        (_paper_config(channel=None), [], "policy 'optimal' needs the channel's pmf, but .*names no channel"),
        (_paper_config(channel="empirical:path=gone.txt"), ["--policy", "meas"], "cannot be rebuilt"),
        (_paper_config(channel=None), ["--policy", "zero-wait"], "no channel to draw more from"),
        (_paper_config(), ["--policy", "sometimes"], "unknown policy"),
        (_paper_config(), ["--channel", "trace:path=missing.txt"], "cannot read the delay file"),
    ],
)
def test_logs_that_cannot_be_replayed_fail_in_one_sentence(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], config: dict[str, Any], argv: list[str], message: str
) -> None:
    src = write_log(tmp_path / "s.mcap", {**PAPER, "policy": "optimal"}, config, slots=6_000, seed=3)
    code, out, err = cli(capsys, "replay", str(src), *argv, "-o", str(tmp_path / "r.mcap"))
    assert code == 2 and out == ""
    assert err.startswith("aoi-trace: error: ") and err.count("\n") == 1
    assert re.search(message, err), err
    assert not (tmp_path / "r.mcap").exists() and not (tmp_path / "r.mcap.partial").exists()


def test_a_log_without_a_channel_replays_on_its_own_transmission_times(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # waiting longer than the log's policy needs no packet past the log, nor a pmf
    src = write_log(
        tmp_path / "s.mcap", {**PAPER, "policy": "zero-wait"}, _paper_config(channel=None), slots=6_000, seed=3
    )
    code, _, err = cli(capsys, "replay", str(src), "--policy", "constant:g=4", "-o", str(tmp_path / "r.mcap"))
    assert code == 0 and "names no channel; the replay runs on the log's own transmission times" in err
    got, config = read_all(tmp_path / "r.mcap")
    assert config["channel"] == f"trace:path={src}"
    want, _ = read_all(src)
    k = len(got.departures)
    np.testing.assert_array_equal(got.departures.transmission, want.departures.transmission[:k])
    assert np.all(got.samples.wait[1:] == 4)


@pytest.mark.parametrize(
    ("drop", "shift", "message"),
    [
        ((sc.TOPIC_DEPARTURE,), 0, "has no departures on /channel/departure"),
        ((sc.TOPIC_SAMPLE,), 0, "samples only up to packet 0 on /sampler/sample"),
        ((), 100, "starts at slot 100, not 0"),
    ],
)
def test_logs_missing_topics_or_their_start_cannot_be_replayed(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], drop: tuple[str, ...], shift: int, message: str
) -> None:
    cfg = RunConfig.build({**PAPER, "policy": "zero-wait"})
    block = concat_blocks(list(simulate(cfg, slots=3_000, seed=1)))
    src = write_json_log(
        tmp_path / "s.mcap", block, log_config(cfg, seed=1, slots=3_000, slot_ns=1), drop=drop, shift=shift
    )
    code, _, err = cli(capsys, "replay", str(src), "-o", str(tmp_path / "r.mcap"))
    assert code == 2 and message in err


def test_replay_refuses_to_overwrite_its_source(capsys: pytest.CaptureFixture[str]) -> None:
    src = SAMPLES / "d1_meas.mcap"
    before = src.read_bytes()
    code, _, err = cli(capsys, "replay", str(src), "-o", str(src), "--force")
    assert code == 2 and "is the log being replayed" in err
    assert src.read_bytes() == before


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("3\n0\n2\n", "line 2: a delay of 0 slots is impossible"),
        ("3\n-2\n", "line 2: a delay must be a non-negative number"),
        ("# ms\n3\nlost\n", "line 3 is not an integer number of slots: 'lost'"),
        ("2.5\n", "line 1 is not an integer number of slots"),
        ("# nothing\n\n", "holds no delays"),
        # a delay past the longest evaluated time: before, a 10^9-point table or an int64 overflow
        ("3\n1000000000\n", "line 2 (slots): a transmission time of 1,000,000,000 slots is longer"),
        ("9223372036854775808\n", "line 1 (slots): a transmission time of 9,223,372,036,854,775,808 slots"),
    ],
)
def test_bad_delay_files_fail_in_one_sentence(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str, message: str
) -> None:
    bad = tmp_path / "bad.txt"
    bad.write_text(text)
    for argv in (
        ["theory", "--channel", f"trace:path={bad}"],
        ["replay", str(SAMPLES / "d1_meas.mcap"), "--channel", f"trace:path={bad}", "-o", str(tmp_path / "r.mcap")],
    ):
        code, out, err = cli(capsys, *argv)
        assert code == 2 and out == "" and message in err and err.count("\n") == 1
