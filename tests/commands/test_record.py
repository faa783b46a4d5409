"""`aoi-trace record`: files other readers accept, the trace against the oracle, the lifecycle."""

from __future__ import annotations

import json
import os
import re
import resource
import shutil
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import wait_for_size
from logs import (
    CLI,
    JS_DIR,
    RUN_FLAGS,
    SAMPLE_LOGS,
    assert_blocks_equal,
    data_end,
    node_reader_ready,
    one_sentence,
    read_all,
    reference,
    rerun_env,
)
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory
from oracle import oracle

import aoi_trace.commands.record as record_command
from aoi_trace.commands.cli import main
from aoi_trace.commands.record import record
from aoi_trace.config import RunConfig
from aoi_trace.errors import ConfigError, RecordError
from aoi_trace.recorders.mcaplog.doctor import check
from aoi_trace.recorders.mcaplog.reader import open_log
from aoi_trace.simulator import simulate

ROOT = Path(__file__).resolve().parents[2]
SAMPLES = ROOT / "sample_logs"
# the command line, whose record ends with status 1 ("work started") once it simulates or opens a writer
NO_WORK_CLI = """
import sys
import aoi_trace.commands.record as record_command
from aoi_trace.commands.cli import main
def no_work(*args, **kwargs):
    raise SystemExit("work started")
record_command.simulate = record_command.McapRecorder = no_work
sys.exit(main(sys.argv[1:]))
"""


def decode_all(path: Path) -> dict:
    """Every message of a log through the mcap reader and mcap-protobuf-support, CRCs checked."""
    with path.open("rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        config = {
            k: json.loads(v)
            for m in reader.iter_metadata()
            if m.name == "aoi_trace.config"
            for k, v in m.metadata.items()
        }
        out: dict = {
            "config": config,
            "counts": Counter(),
            "state": [],
            "estimate": [],
            "sample": [],
            "departure": [],
            "noise": [],
            "times": [],
        }
        for _schema, channel, message, msg in reader.iter_decoded_messages(log_time_order=False):
            topic = channel.topic
            out["counts"][topic] += 1
            if topic == "/plant/state":
                out["state"].append((msg.slot, list(msg.x), list(msg.u)))
            elif topic == "/estimator/estimate":
                out["estimate"].append((msg.slot, list(msg.x_hat), msg.aoi))
            elif topic == "/sampler/sample":
                out["sample"].append((msg.packet, msg.slot, msg.wait, msg.prev_transmission))
            elif topic == "/channel/departure":
                out["departure"].append((msg.packet, msg.generated_slot, msg.slot, msg.transmission))
                out["times"].append((message.log_time, message.publish_time, msg.slot, msg.generated_slot))
            elif topic == "/plant/noise":
                out["noise"].append((msg.slot, list(msg.w)))
        return out


def record_cli(tmp_path: Path, *flags: str, name: str = "run.mcap") -> Path:
    path = tmp_path / name
    assert main(["record", *flags, "-o", str(path), "--quiet"]) == 0
    return path


def test_recorded_trace_matches_the_oracle_fed_with_the_logged_draws(tmp_path):
    flags = [
        "--A",
        "[[1.0, 0.1], [0.0, 0.95]]",
        "--B",
        "[[0], [1]]",
        "--channel",
        "geometric:p=0.25",
        "--policy",
        "optimal",
        "--max-wait",
        "20",
        "--slots",
        "1500",
        "--seed",
        "7",
    ]
    log = decode_all(record_cli(tmp_path, *flags))
    cfg = RunConfig.build(
        {
            "A": "[[1.0, 0.1], [0.0, 0.95]]",
            "B": "[[0], [1]]",
            "channel": "geometric:p=0.25",
            "policy": "optimal",
            "max_wait": 20,
        }
    )
    W = np.array([w for _, w in sorted(log["noise"])])
    Y = [y for *_, y in sorted(log["departure"])] + [10**9]  # the packet in flight departs after the end
    ref = oracle(cfg.system.A, cfg.system.B, cfg.system.K, lambda y: int(cfg.policy(np.array([y]))[0]), W, Y, 1500)
    state = sorted(log["state"])
    est = sorted(log["estimate"])
    assert [s for s, _, _ in state] == list(range(1500))
    np.testing.assert_allclose(np.array([x for _, x, _ in state]), ref.x, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(np.array([u for _, _, u in state]), ref.u, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(np.array([x for _, x, _ in est]), ref.x_hat, rtol=1e-9, atol=1e-9)
    np.testing.assert_array_equal([a for _, _, a in est], ref.aoi)
    assert sorted(log["sample"]) == ref.samples
    assert sorted(log["departure"]) == ref.departures


def test_topic_counts_times_and_configuration(tmp_path):
    path = record_cli(
        tmp_path,
        "--channel",
        "geometric:p=0.3",
        "--policy",
        "meas",
        "--slots",
        "3000",
        "--seed",
        "3",
        "--slot-ns",
        "250000",
    )
    log = decode_all(path)
    c = log["counts"]
    assert c["/plant/state"] == c["/estimator/estimate"] == c["/plant/noise"] == 3000
    assert c["/sampler/sample"] == len(log["sample"]) > 500
    assert c["/channel/departure"] == len(log["departure"])
    assert c["/sampler/sample"] - c["/channel/departure"] in (0, 1)  # at most one packet in flight
    for log_time, publish_time, slot, generated in log["times"]:
        assert log_time == slot * 250_000 and publish_time == generated * 250_000
    cfg = log["config"]
    assert cfg["channel"] == "geometric:p=0.3" and cfg["policy"] == "meas" and cfg["seed"] == 3
    assert cfg["slots"] == 3000 and cfg["slot_ns"] == 250_000 and cfg["max_wait"] == 200
    assert cfg["A"] == [[1.0]] and cfg["Sigma"] == [[1.0]] and len(cfg["K"]) == 1
    assert cfg["tool"]["name"] == "aoi-trace"


def test_no_noise_flag_drops_the_noise_topic(tmp_path):
    log = decode_all(record_cli(tmp_path, "--slots", "500", "--no-noise"))
    assert "/plant/noise" not in log["counts"] and log["counts"]["/plant/state"] == 500


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_same_seed_and_flags_give_byte_identical_files(tmp_path, compression):
    flags = ["--slots", "20000", "--seed", "11", "--policy", "optimal", "--compression", compression]
    a = record_cli(tmp_path, *flags, name="a.mcap")
    b = record_cli(tmp_path, *flags, name="b.mcap")
    c = record_cli(tmp_path, *flags[:3], "12", *flags[4:], name="c.mcap")
    assert a.read_bytes() == b.read_bytes()
    assert a.read_bytes() != c.read_bytes()


def test_existing_output_is_refused_unless_force(tmp_path, capsys):
    path = record_cli(tmp_path, "--slots", "100")
    before = path.read_bytes()
    assert main(["record", "--slots", "200", "-o", str(path), "--quiet"]) == 2
    assert "already exists" in capsys.readouterr().err
    assert path.read_bytes() == before
    assert main(["record", "--slots", "200", "-o", str(path), "--quiet", "--force"]) == 0
    assert path.read_bytes() != before


def test_missing_directory_is_an_error_before_any_work(tmp_path, capsys, monkeypatch):
    """Refused before the simulation starts or a writer opens: neither is called."""
    started: list[str] = []
    monkeypatch.setattr(record_command, "simulate", lambda *a, **k: started.append("simulate"))
    monkeypatch.setattr(record_command, "McapRecorder", lambda *a, **k: started.append("writer"))
    assert main(["record", "--slots", "100000000", "-o", str(tmp_path / "nope" / "x.mcap")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert started == [] and not (tmp_path / "nope").exists()


def test_read_only_directory_is_an_error_before_any_work(tmp_path):
    # a read-only file system (a tmpfs mounted ro in a private mount namespace): root cannot write
    # there either, unlike a chmod 555 directory
    if shutil.which("unshare") is None:
        pytest.skip("unshare (util-linux) is needed for a read-only mount")
    ro = tmp_path / "ro"
    ro.mkdir()
    script = f'mount -t tmpfs -o ro tmpfs "{ro}" || exit 99; exec "$@"'
    argv = ["record", "--slots", "100000000", "-o", str(ro / "x.mcap")]
    cmd = ["unshare", "-m", "sh", "-c", script, "sh", sys.executable, "-c", NO_WORK_CLI, *argv]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    if proc.returncode == 99 or "unshare failed" in proc.stderr:
        pytest.skip(f"a private read-only mount is not permitted here: {proc.stderr.strip()}")
    assert proc.returncode == 2, proc.stderr  # the simulation or a writer started: status 1 and "work started"
    assert "cannot create" in proc.stderr and "Read-only file system" in proc.stderr
    assert "Traceback" not in proc.stderr and proc.stderr.count("\n") == 1
    assert list(ro.iterdir()) == []  # outside the namespace: nothing was written to the directory


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signal_finishes_a_valid_log_of_the_slots_done(tmp_path, sig):
    path = tmp_path / "long.mcap"
    proc = subprocess.Popen(
        [CLI, "record", "--slots", "200000000", "-o", str(path), "--quiet", "--no-noise"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    part = tmp_path / "long.mcap.partial"
    wait_for_size(part, 3_000_000, timeout=30)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130
    assert f"{sig.name}: stopped after" in err and "Traceback" not in err
    assert path.exists() and not part.exists()
    with path.open("rb") as fh:
        reader = make_reader(fh)
        stats = reader.get_summary().statistics
        counts = {reader.get_summary().channels[i].topic: n for i, n in stats.channel_message_counts.items()}
    slots = counts["/plant/state"]
    assert 0 < slots < 200_000_000 and counts["/estimator/estimate"] == slots
    assert f"{slots:,} of 200,000,000" in err


def test_overflow_in_the_first_block_leaves_no_empty_log(tmp_path, capsys):
    # an unstable plant with no control overflows before a block is written: a clear sentence and
    # no file (a later overflow keeps the blocks before it: test_overflowing_simulation_keeps_the_blocks_before)
    out = tmp_path / "boom.mcap"
    assert main(["record", "--A", "1.2", "--K", "0", "--slots", "200000", "-o", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.splitlines()[-1]
    assert "left the floating-point range at slot 38" in err and err.endswith("; no slot was recorded")
    assert list(tmp_path.iterdir()) == []


def test_bad_flags_exit_2(capsys, tmp_path):
    assert main(["record", "--slots", "0", "-o", str(tmp_path / "x.mcap")]) == 2
    assert "--slots must be >= 1" in capsys.readouterr().err
    assert main(["record", "--channel", "geometric:p=2", "-o", str(tmp_path / "x.mcap")]) == 2
    assert "p must be in" in capsys.readouterr().err
    for seed in ("-5", "1.5", "abc"):  # numpy's SeedSequence takes no negative seed: said by the parser
        with pytest.raises(SystemExit) as exc:
            main(["record", "--seed", seed, "-o", str(tmp_path / "x.mcap")])
        assert exc.value.code == 2
        assert "argument --seed: must be an integer >= 0" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


def test_a_run_past_the_largest_mcap_log_time_is_refused_before_any_work(tmp_path, capsys):
    # log_time = slot × slot_ns is u64 nanoseconds: 1.8e13 slots of 1 ms is the end
    out = tmp_path / "long.mcap"
    assert main(["record", "--slots", str(2 * 10**13), "-o", str(out)]) == 2
    assert "past the largest MCAP log time" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []
    # the bound is the end of the last slot: 3 slots of 2^62 ns end at 3·2^62 (fits), 4 at 2^64
    assert main(["record", "--slots", "4", "--slot-ns", str(2**62), "-o", str(out), "--quiet"]) == 2
    assert "past the largest MCAP log time" in capsys.readouterr().err
    assert main(["record", "--slots", "3", "--slot-ns", str(2**62), "-o", str(out), "--quiet"]) == 0
    with open_log(out) as log:
        assert [int(b.slot[-1]) for b in log.blocks()] == [2]


def test_a_negative_seed_is_a_config_error_in_the_library_too():
    with pytest.raises(ConfigError, match="seed must be an integer >= 0, got -1"):
        next(simulate(RunConfig.build({}), slots=10, seed=-1))


def test_sample_logs_regenerate_byte_for_byte(tmp_path):
    sys.path.insert(0, str(ROOT / "scripts"))
    try:
        import make_sample_logs
    finally:
        sys.path.pop(0)
    made = make_sample_logs.make(tmp_path)
    assert {p.name for p in made} == {p.name for p in SAMPLES.glob("*.mcap")}
    for p in made:
        assert p.read_bytes() == (SAMPLES / p.name).read_bytes(), p.name
        assert p.stat().st_size <= 1_000_000


def test_sample_logs_cover_d1_d2_and_the_three_policies():
    seen = set()
    for p in SAMPLES.glob("*.mcap"):
        cfg = decode_all(p)["config"]
        seen.add((len(cfg["A"]), cfg["policy"]))
    assert {(1, "zero-wait"), (1, "meas"), (1, "optimal"), (2, "optimal")} <= seen


def test_progress_bar_only_on_a_terminal(tmp_path):
    # stdout is a pipe here: no progress bar on stderr
    proc = subprocess.run(
        [CLI, "record", "--slots", "300000", "-o", str(tmp_path / "p.mcap")],
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "COLUMNS": "80"},
    )
    assert proc.returncode == 0
    assert "recorded 300,000 slots" in proc.stdout
    assert "slot/s" not in proc.stderr and "it/s" not in proc.stderr


@pytest.mark.parametrize("name", ["d1_meas.mcap", "d2_optimal.mcap"])
def test_sample_logs_open_in_the_node_reader_and_rerun_importer(tmp_path, name):
    path = SAMPLES / name
    counts = dict(decode_all(path)["counts"])
    reason = node_reader_ready()
    if reason:
        pytest.skip(reason)
    proc = subprocess.run(
        ["node", str(JS_DIR / "read_mcap.mjs"), str(path)], capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["topics"] == counts
    rerun = Path(sys.executable).parent / "rerun"
    if not rerun.exists():
        pytest.skip("the rerun console script (rerun-sdk) is not installed beside python")
    rrd = tmp_path / "x.rrd"
    proc = subprocess.run(
        [str(rerun), "mcap", "convert", str(path), "-o", str(rrd)],
        capture_output=True,
        text=True,
        timeout=300,
        env=rerun_env(tmp_path / "home"),
    )
    assert proc.returncode == 0, proc.stderr
    assert rrd.stat().st_size > 10_000


def test_record_view_serves_the_live_run_on_loopback_and_stops_on_ctrl_c(tmp_path):
    rerun = Path(sys.executable).parent / "rerun"
    if not rerun.exists():
        pytest.skip("the rerun console script (rerun-sdk) is not installed beside python")
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    out = tmp_path / "live.mcap"
    proc = subprocess.Popen(
        [CLI, "record", "--slots", "50000", "-o", str(out), "--view", "--quiet"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        start_new_session=True,
    )
    try:
        url = proc.stdout.readline().strip()
        assert url.startswith("open http://127.0.0.1:"), url
        deadline = time.time() + 60
        while time.time() < deadline and not out.exists():
            time.sleep(0.1)
        assert out.exists()  # the run finished and was renamed while the viewer keeps serving
        assert proc.poll() is None
    finally:
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    assert proc.returncode in (0, 130), err
    assert "Traceback" not in err
    assert decode_all(out)["counts"]["/plant/state"] == 50_000


def _limited(limit: int) -> Any:
    def preexec() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails with EFBIG instead
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    return preexec


def test_sigterm_log_passes_the_check_and_is_a_prefix(tmp_path: Path) -> None:
    """The counts after SIGINT and SIGTERM are checked above; this checks the whole log."""
    out = tmp_path / "stopped.mcap"
    part = tmp_path / "stopped.mcap.partial"
    proc = subprocess.Popen(
        [CLI, "record", *RUN_FLAGS, "--slots", "100000000", "-o", str(out), "--quiet"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    wait_for_size(part, 3_000_000, timeout=60)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130 and "Traceback" not in err
    assert out.exists() and not part.exists()
    assert check(out).problems == []
    got = read_all(out)
    assert_blocks_equal(got, reference(tmp_path, int(got.slot.size)))


def test_file_size_limit_keeps_the_slots_recorded_before(tmp_path: Path) -> None:
    """`ulimit -f`: the first run ends with a finished .partial; a limit just past its data leaves no room
    for the summary, and the chunks are kept for `recover`."""
    out = tmp_path / "limited.mcap"
    part = tmp_path / "limited.mcap.partial"
    argv = [CLI, "record", *RUN_FLAGS, "--slots", "1000000", "-o", str(out)]
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=120, preexec_fn=_limited(3_000_000))
    assert proc.returncode == 2
    one_sentence(proc.stderr)
    assert "File too large" in proc.stderr and "a complete log of them" in proc.stderr
    slots = int(re.search(r"the ([\d,]+) slots recorded before", proc.stderr).group(1).replace(",", ""))
    assert not out.exists() and part.stat().st_size <= 3_000_000
    assert check(part).problems == []  # complete, only not renamed
    assert_blocks_equal(read_all(part), reference(tmp_path, slots))

    limit = data_end(part) + 10  # the same chunks fit, their summary does not
    part.unlink()
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=120, preexec_fn=_limited(limit))
    assert proc.returncode == 2
    one_sentence(proc.stderr)
    assert "without its summary (aoi-trace recover" in proc.stderr
    assert f"the {slots:,} slots recorded before" in proc.stderr
    fixed = tmp_path / "fixed.mcap"
    assert main(["recover", str(part), "-o", str(fixed)]) == 0
    assert_blocks_equal(read_all(fixed), reference(tmp_path, slots))


def test_failed_rename_keeps_the_finished_log(tmp_path: Path) -> None:
    """The output path becomes a non-empty directory while the run goes on: the rename fails."""
    out = tmp_path / "taken.mcap"

    def occupy(_block: Any) -> None:
        if not out.exists():
            out.mkdir()
            (out / "something").write_text("a directory where the log should go")

    cfg = RunConfig.build({"A": 0.9, "channel": "geometric:p=0.2", "policy": "optimal"})
    with pytest.raises(RecordError) as exc:
        record(cfg, out=out, slots=3000, seed=11, on_block=occupy)
    assert "cannot rename" in str(exc.value) and "the log is kept as" in str(exc.value)
    part = tmp_path / "taken.mcap.partial"
    assert check(part).problems == [] and read_all(part).slot.size == 3000


@pytest.mark.parametrize("command", ["record", "recover"])
def test_an_output_that_is_a_directory_is_refused_before_any_work(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], command: str
) -> None:
    out = tmp_path / "taken"
    out.mkdir()
    args = ["record", *RUN_FLAGS, "--slots", "3000"] if command == "record" else ["recover", str(SAMPLE_LOGS[0])]
    assert main([*args, "-o", str(out), "--force", "--quiet" if command == "record" else "--json"]) == 2
    err = capsys.readouterr().err
    one_sentence(err)
    assert f"the output {out} is a directory" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["taken"] and list(out.iterdir()) == []


def test_an_empty_output_path_is_refused(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["record", "--slots", "10", "-o", ""]) == 2
    assert "names no file" in capsys.readouterr().err


def test_overflowing_simulation_keeps_the_blocks_before(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A = 1.003 without control: the state leaves double range after about 236,000 slots."""
    out = tmp_path / "boom.mcap"
    code = main(["record", "--A", "1.003", "--K", "0", "--slots", "400000", "-o", str(out), "--quiet"])
    assert code == 2
    warning, err = capsys.readouterr().err.splitlines(keepends=True)
    # warned before the run: where the state overflows, from ρ(A - BK) alone
    predicted = int(re.search(r"after about ([\d,]+) slots", warning).group(1).replace(",", ""))
    overflow = int(re.search(r"range at slot (\d+)", err).group(1))
    assert warning.startswith("aoi-trace: warning: the closed loop A - BK is unstable (spectral radius 1.003)")
    assert abs(predicted - overflow) < 0.01 * overflow
    one_sentence(err)
    assert "left the floating-point range" in err
    kept = int(re.search(r"the ([\d,]+) slots recorded before", err).group(1).replace(",", ""))
    assert f"kept in {out}.partial, a complete log of them" in err
    part = Path(f"{out}.partial")
    assert check(part).problems == []
    got = read_all(part)
    assert got.slot.size == kept and 0 < kept < 236_000 and np.all(np.isfinite(got.x))


@pytest.mark.parametrize(
    "flags",
    [
        ["--A", "1", "--K", "0"],  # a random walk: marginal, not unstable
        ["--A", "[[0.6, -0.8], [0.8, 0.6]]", "--K", "0"],  # a rotation: |λ| = 1 up to rounding
        ["--A", "1.2", "--channel", "geometric:p=0.8"],  # unstable A, A - BK stable, J finite: (1-p)ρ² < 1
    ],
    ids=["walk", "rotation", "lqr"],
)
def test_no_instability_warning_for_a_loop_that_does_not_diverge(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], flags: list[str]
) -> None:
    assert main(["record", *flags, "--slots", "2000", "-o", str(tmp_path / "ok.mcap"), "--quiet"]) == 0
    assert capsys.readouterr().err == ""


# --------------------------------------------------------------------------- 2. a run whose error diverges
def _finite_by_closed_form(a: float, p: float) -> bool:
    """Geometric(p) delays, scalar A = a: J < ∞ iff E[a^(2Y)] < ∞ iff (1-p) a² < 1 (docs/theory.md §Finiteness)."""
    return (1.0 - p) * a * a < 1.0


@pytest.mark.parametrize(("a", "p"), [(1.2, 0.2), (1.2, 0.8), (1.05, 0.05), (1.05, 0.1), (0.9, 0.2)])
def test_record_warns_before_the_run_exactly_when_the_theory_is_infinite(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], a: float, p: float
) -> None:
    out = tmp_path / "run.mcap"
    flags = ["--A", str(a), "--channel", f"geometric:p={p}", "--slots", "3000", "-o", str(out), "--quiet"]
    assert main(["record", *flags]) == 0
    err = capsys.readouterr().err
    if _finite_by_closed_form(a, p):
        assert err == ""
    else:
        assert err.count("\n") == 1 and err.startswith("aoi-trace: warning: J = E[f(Δ)] is infinite"), err
        assert "does not converge" in err and "docs/theory.md §Finiteness" in err
