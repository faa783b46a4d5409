"""`aoi-trace sweep` on a real dask.distributed cluster, resuming, failed points, bad input, `figure sweep`."""

from __future__ import annotations

import json
import math
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from conftest import cli
from logs import scheduler_address, stop_cluster

pytest.importorskip("distributed")
pytest.importorskip("pyarrow")

from aoi_trace.analysis.figures import figure_sweep
from aoi_trace.analysis.report import analyze_log, flat  # noqa: E402
from aoi_trace.commands.cli import main  # noqa: E402
from aoi_trace.commands.sweep import load_sweep  # noqa: E402
from aoi_trace.config import RunConfig  # noqa: E402
from aoi_trace.errors import ConfigError  # noqa: E402
from aoi_trace.theory import e_delta, ef_delta  # noqa: E402

# The intervals are 95 % batch-means intervals (Student t on 32-64 batches); the theory must lie
# within them widened to the 99.9 % level (t quantile ratio 3.55 / 2.02 < 1.8), so that a dozen
# checks on fixed seeds are not a matter of luck.
WIDEN = 1.8


def _env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("DASK_")}
    return {**env, **extra}


def _cli(*args: str, env: dict[str, str] | None = None, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "aoi_trace.commands.cli", *args],
        capture_output=True,
        text=True,
        env=env or _env(),
        timeout=timeout,
    )


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """A dask scheduler and two single-threaded workers, each its own process on 127.0.0.1."""
    from distributed import Client

    tmp = tmp_path_factory.mktemp("cluster")
    sched_file = tmp / "scheduler.json"
    procs = [
        subprocess.Popen(
            [sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1", "--port", "0",
             "--no-dashboard", "--scheduler-file", str(sched_file)],
            env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )
    ]  # fmt: skip
    try:
        scheduler_address(sched_file, procs[0])
        for _ in range(2):
            procs.append(
                subprocess.Popen(
                    [sys.executable, "-m", "distributed.cli.dask_worker", "--scheduler-file", str(sched_file),
                     "--host", "127.0.0.1", "--nthreads", "1", "--no-dashboard", "--no-nanny"],
                    env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                )
            )  # fmt: skip
        with Client(scheduler_file=str(sched_file), timeout=30) as client:
            client.wait_for_workers(2, timeout=60)
            info = client.scheduler_info()
        yield {"address": info["address"], "workers": set(info["workers"])}
    finally:
        stop_cluster(procs[0], procs[1:])


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


THEORY_SWEEP = """
slots = 100000
seeds = [3]
[base]
A = 0.9
sigma = 1
max_wait = 70
[grid]
channel = ["geometric:p=0.2", "geometric:p=0.5"]
policy = ["zero-wait", "optimal"]
"""


@pytest.fixture(scope="module")
def theory_results(cluster, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("theory")
    spec = _write(tmp / "sweep.toml", THEORY_SWEEP)
    out, logs = tmp / "results.parquet", tmp / "logs"
    res = _cli("sweep", str(spec), "-o", str(out), "--scheduler", cluster["address"], "--logs", str(logs), "--json")
    return res, out, logs


def test_sweep_on_a_two_worker_cluster_matches_the_theory(cluster, theory_results):
    res, out, _ = theory_results
    assert res.returncode == 0, res.stderr
    summary = json.loads(res.stdout)
    assert (summary["points"], summary["ran"], summary["skipped"], summary["failed"]) == (4, 4, 0, 0)
    df = pd.read_parquet(out)
    assert len(df) == 4 and df["error"].isna().all()
    assert set(df["worker"]) <= cluster["workers"]  # ran on the external cluster, not a local one
    assert sorted(zip(df["p"], df["policy"], strict=True)) == [
        (0.2, "optimal"), (0.2, "zero-wait"), (0.5, "optimal"), (0.5, "zero-wait")
    ]  # fmt: skip
    for row in df.to_dict(orient="records"):
        assert row["channel"] == f"geometric:p={row['p']}"
        assert (row["A"], row["sigma"], row["max_wait"], row["seed"], row["slots"]) == (0.9, 1.0, 70, 3, 100_000)
        cfg = RunConfig.build({"A": 0.9, "channel": row["channel"], "policy": row["policy"], "max_wait": 70})
        ef, ed = ef_delta(cfg.terms, cfg.policy.waits), e_delta(cfg.channel.pmf(), cfg.policy.waits)
        assert row["ef_delta_theory"] == pytest.approx(ef, rel=1e-12)
        assert row["e_delta_theory"] == pytest.approx(ed, rel=1e-12)
        if row["policy"] == "zero-wait":  # the closed form of docs/theory.md §The renewal formula
            assert ed == pytest.approx((4 - row["p"]) / (2 * row["p"]) - 0.5, rel=1e-9)
        for name, theory in (("time_avg_sq_error", ef), ("ef_delta_empirical", ef), ("e_delta_empirical", ed)):
            mean, low, high = row[name], row[f"{name}_ci95_low"], row[f"{name}_ci95_high"]
            assert low < mean < high
            assert abs(mean - theory) <= WIDEN * (high - low) / 2, (name, row["policy"], row["p"], mean, theory)
        assert row["packets"] > 100_000 * row["p"] / 2


def test_each_row_is_the_analysis_of_its_kept_log(theory_results):
    _, out, logs = theory_results
    df = pd.read_parquet(out)
    assert sorted(Path(p).name for p in df["log"]) == sorted(p.name for p in logs.glob("*.mcap"))
    row = df.iloc[0]
    again = flat(analyze_log(row["log"]))
    for col in ("packets", "time_avg_sq_error", "ef_delta_empirical_ci95_high", "ef_delta_renewal", "e_delta_theory"):
        assert row[col] == again[col]
    assert (again["channel"], again["policy"], again["seed"]) == (row["channel"], row["policy"], row["seed"])


INTERRUPT_SWEEP = """
slots = 200000
seeds = [1, 2]
[base]
A = 0.9
[grid]
channel = ["geometric:p=0.2", "geometric:p=0.3", "geometric:p=0.4", "geometric:p=0.5", "geometric:p=0.6",
           "geometric:p=0.7"]
"""


def test_an_interrupted_sweep_reruns_only_the_missing_points(cluster, tmp_path, capsys):
    spec = _write(tmp_path / "sweep.toml", INTERRUPT_SWEEP)
    out = tmp_path / "results.parquet"
    proc = subprocess.Popen(
        [sys.executable, "-m", "aoi_trace.commands.cli", "sweep", str(spec), "-o", str(out)],
        env=_env(DASK_SCHEDULER_ADDRESS=cluster["address"]),  # the cluster from the environment
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),  # as Ctrl-C would, even if inherited ignored
    )
    deadline = time.monotonic() + 60
    while not out.exists():
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline
        time.sleep(0.02)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "run the same command again" in err
    first = pd.read_parquet(out)
    assert 1 <= len(first) < 12 and first["error"].isna().all()

    code = main(["sweep", str(spec), "-o", str(out), "--scheduler", cluster["address"], "--json"])
    summary = json.loads(capsys.readouterr().out)
    assert code == 0
    assert (summary["skipped"], summary["ran"], summary["remaining"]) == (len(first), 12 - len(first), 0)
    final = pd.read_parquet(out)
    keys = [p.key for p in load_sweep(spec).points]
    assert final["point"].tolist() == keys  # every point once, in the sweep's order
    assert final["error"].isna().all()
    # the points of the first run were not run again: their rows (and finish times) are unchanged
    kept = final.set_index("point").loc[first["point"]]
    assert (kept["finished"].to_numpy() == first["finished"].to_numpy()).all()
    assert (kept["time_avg_sq_error"].to_numpy() == first["time_avg_sq_error"].to_numpy()).all()
    new = final[~final["point"].isin(first["point"])]
    assert len(new) == 12 - len(first) and (new["finished"] > first["finished"].max()).all()


FAILING_SWEEP = """
slots = 20000
[base]
K = 0
channel = "geometric:p=0.9"
[grid]
A = [0.9, 2.0]   # J is finite for both, but without control the plant with A = 2 leaves float range
"""


def test_a_failed_point_is_recorded_and_the_sweep_completes(cluster, tmp_path, capsys):
    spec = _write(tmp_path / "sweep.toml", FAILING_SWEEP)
    out = tmp_path / "results.parquet"
    res = _cli("sweep", str(spec), "-o", str(out), "--workers", "1", "--json")  # a LocalCluster of one process
    assert res.returncode == 1, res.stderr
    assert "1 point(s) failed" in res.stderr
    assert json.loads(res.stdout)["failed"] == 1
    df = pd.read_parquet(out).set_index("A")
    assert df.loc[2.0, "error"].startswith("SimulationError: the plant state left the floating-point range")
    assert math.isnan(df.loc[2.0, "time_avg_sq_error"])
    assert pd.isna(df.loc[0.9, "error"])
    cfg = RunConfig.build({"A": 0.9, "K": 0, "channel": "geometric:p=0.9"})
    assert df.loc[0.9, "ef_delta_theory"] == pytest.approx(ef_delta(cfg.terms, cfg.policy.waits), rel=1e-12)
    # a rerun (on the module's cluster, from this process) runs the failed point again, and only it
    code, stdout, _ = cli(capsys, "sweep", str(spec), "-o", str(out), "--scheduler", cluster["address"], "--json")
    summary = json.loads(stdout)
    assert code == 1 and (summary["skipped"], summary["ran"], summary["failed"]) == (1, 1, 1)
    assert len(pd.read_parquet(out)) == 2


def test_the_issue_example_parses_into_grid_times_seeds(tmp_path):
    spec = _write(
        tmp_path / "s.toml",
        "slots = 200000\nseeds = [1, 2]\n[base]\nA = 0.9\nsigma = 1\nmax_wait = 70\n[grid]\n"
        'channel = ["geometric:p=0.1", "geometric:p=0.2"]\npolicy = ["zero-wait", "optimal"]\n',
    )
    sweep = load_sweep(spec)
    got = [(p.params["channel"], p.params["policy"], p.seed) for p in sweep.points]
    want = [(f"geometric:p={p}", pol, s) for p in (0.1, 0.2) for pol in ("zero-wait", "optimal") for s in (1, 2)]
    assert got == want
    assert {p.params["max_wait"] for p in sweep.points} == {70} and len({p.key for p in sweep.points}) == 8


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("slots = 1000\nseed = [1]\n", "unknown key 'seed'"),
        ("[base]\nA = 0.9\nalpha = 1\n", r"\[base\] .* unknown key 'alpha'"),
        ("[grid]\nchanel = ['geometric:p=0.1']\n", r"\[grid\] .* unknown key 'chanel'"),
        ("[grid]\npolicy = []\n", "the axis 'policy' .* is empty"),
        ("[grid]\npolicy = 'meas'\n", "the axis 'policy' .* must be a list"),
        ("slots = 0\n", "slots .* must be an integer >= 1"),
        ("seeds = []\n", "seeds .* non-empty list"),
        ("[base]\nA = 1\n[grid]\nA = [0.5]\n", "'A' is both in \\[base\\] and in \\[grid\\]"),
        ("[grid]\nchannel = ['geometric:p=0.2', 'geometric:p=2']\n", r"grid point channel='geometric:p=2' .* \(0, 1\]"),
        ("[grid]\nchannel = ['geometric:p=0.2', 'geometric:p=0.20']\n", "repeats another point"),
        ("slots = [\n", "not valid TOML"),
    ],
)
def test_bad_input_is_one_sentence_and_exit_2_before_anything_runs(tmp_path, capsys, text, match):
    spec = _write(tmp_path / "s.toml", text)
    out = tmp_path / "results.parquet"
    # an unreachable scheduler: validation must come first, and nothing is written
    code = main(["sweep", str(spec), "-o", str(out), "--scheduler", "tcp://127.0.0.1:1", "--timeout", "1"])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert len(err.splitlines()) == 1 and err.startswith("aoi-trace: error: ")
    assert re.search(match, err), err
    assert not out.exists()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_an_unreachable_scheduler_is_exit_2_within_the_timeout(tmp_path, capsys, monkeypatch):
    """--timeout bounds the connection: the one Client made gets it and gives up by it, in distributed's own
    words ("after 2 s"; its default is 30 s, with retries); no local cluster is started instead."""
    distributed = pytest.importorskip("distributed")
    spec = _write(tmp_path / "s.toml", "slots = 1000\n")
    out = tmp_path / "results.parquet"
    timeouts, raised = [], []
    real_client = distributed.Client

    def client(*args, **kwargs):
        timeouts.append(kwargs.get("timeout"))
        try:
            return real_client(*args, **kwargs)
        except Exception as exc:
            raised.append(exc)
            raise

    def no_cluster(*args, **kwargs):
        raise AssertionError("a local cluster was started")

    monkeypatch.setattr(distributed, "Client", client)
    monkeypatch.setattr(distributed, "LocalCluster", no_cluster)
    address = f"tcp://127.0.0.1:{_free_port()}"
    code = main(["sweep", str(spec), "-o", str(out), "--scheduler", address, "--timeout", "2"])
    err = capsys.readouterr().err
    assert code == 2
    assert timeouts == [2.0] and len(raised) == 1 and isinstance(raised[0], OSError | TimeoutError)
    assert f"cannot reach the Dask scheduler at {address} within 2 s" in err
    assert f"({raised[0]})" in err and f"Timed out trying to connect to {address} after 2 s" in err
    assert not out.exists()


def test_an_output_that_is_not_a_sweep_result_is_refused(tmp_path, capsys):
    spec = _write(tmp_path / "s.toml", "slots = 1000\n")
    out = _write(tmp_path / "results.parquet", "not parquet")
    assert main(["sweep", str(spec), "-o", str(out), "--dry-run"]) == 2
    assert "is not a readable Parquet file" in capsys.readouterr().err
    assert out.read_text() == "not parquet"


def test_figure_sweep_plots_each_row_with_its_interval(theory_results, tmp_path, capsys):
    _, out, _ = theory_results
    png = tmp_path / "fig.png"
    args = ["figure", "sweep", str(out), "--x", "p", "--y", "time_avg_sq_error", "--hue", "policy", "-o", str(png)]
    assert main(args) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    df = pd.read_parquet(out)
    fig = figure_sweep(df, tmp_path / "again.png", x="p", y="time_avg_sq_error", hue="policy")
    ax = fig.axes[0]
    labels = ax.get_legend_handles_labels()[1]
    assert "policy = optimal" in labels and "policy = zero-wait" in labels
    assert ax.get_xlabel().startswith("p") and "squared error" in ax.get_ylabel()
    # the markers and error bars of each series are the rows' values and intervals
    for container, policy in zip(ax.containers, ("optimal", "zero-wait"), strict=True):
        rows = df[df["policy"] == policy].sort_values("p")
        line, _, (bars,) = container.lines
        assert np.allclose(line.get_xdata(), rows["p"]) and np.allclose(line.get_ydata(), rows["time_avg_sq_error"])
        segs = np.array([s[:, 1] for s in bars.get_segments()])
        assert np.allclose(segs, rows[["time_avg_sq_error_ci95_low", "time_avg_sq_error_ci95_high"]].to_numpy())
    assert main(["figure", "sweep", str(out), "--x", "p", "--y", "nope", "-o", str(png)]) == 2
    assert "no column 'nope'" in capsys.readouterr().err


def test_slots_past_the_largest_log_time_are_refused_when_the_file_is_read(tmp_path: Path) -> None:
    spec = tmp_path / "long.toml"
    spec.write_text('slots = 9223372036854775807\n[grid]\npolicy = ["zero-wait"]\n')
    with pytest.raises(ConfigError, match="past the largest MCAP log time"):
        load_sweep(spec)
