"""recorders/log_delays.py: channels over a log or a bag, built in one place, and logged delays found again.

Every entry point that takes a channel (record, theory, policy, replay --channel, a sweep grid
point, the theory of a logged configuration in analyze) is run twice: over an MCAP log or a ROS 2
bag, and over a delay file holding the delays derived independently (the log's departures, the
bag's log times minus stamps); the two must agree. The core refuses a log in one sentence; a
logged ``trace:`` channel carries the digest of its delays, which finds them again beside the log.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from conftest import cli
from logs import read_rrd
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as BagWriter
from rosbags.typesys import Stores, get_typestore

from aoi_trace.analysis.report import analyze_log
from aoi_trace.channels import Trace, parse_channel
from aoi_trace.commands.cli import main
from aoi_trace.commands.sweep_grid import load_sweep, run_point
from aoi_trace.config import RunConfig
from aoi_trace.errors import ConfigError
from aoi_trace.recorders.log_delays import channel_of, run_config
from aoi_trace.recorders.mcaplog.reader import open_log
from aoi_trace.recorders.viewer.sink import ENTITY_THEORY
from aoi_trace.theory import ef_delta

ROOT = Path(__file__).resolve().parents[2]
SLOT_NS = 2_000_000  # the bag's delays in slots of 2 ms
POINT = "geometry_msgs/msg/PointStamped"


def departures_of(path: Path) -> np.ndarray:
    with open_log(path) as log:
        return np.concatenate([b.departures.transmission for b in log.blocks()]).astype(np.int64)


def write_delay_file(path: Path, delays: np.ndarray) -> Path:
    path.write_text("".join(f"{int(y)}\n" for y in delays))
    return path


@pytest.fixture(scope="module")
def sources(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[str, Path]]:
    """{name: (channel spec over the log or bag, a delay file of the same delays)}."""
    tmp = tmp_path_factory.mktemp("sources")
    log = tmp / "log.mcap"
    assert main(["record", "--channel", "geometric:p=0.3", "--slots", "3000", "-o", str(log), "--quiet"]) == 0
    log_file = write_delay_file(tmp / "log_delays.txt", departures_of(log))
    # a ROS 2 bag whose messages arrive 1..40 ms after their stamps, every 10 ms (written in stamp order)
    n, store = 400, get_typestore(Stores.ROS2_JAZZY)
    rng = np.random.default_rng(5)
    g = 1_700_000_000_000_000_000 + 10_000_000 * np.arange(n, dtype=np.int64)
    r = g + rng.integers(1_000_000, 40_000_000, size=n)
    T, H, P, Pt = (
        store.types[k] for k in ("builtin_interfaces/msg/Time", "std_msgs/msg/Header", "geometry_msgs/msg/Point", POINT)
    )
    bag = tmp / "bag"
    with BagWriter(bag, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection("/point", POINT, typestore=store)
        for gi, ri in zip(g.tolist(), r.tolist(), strict=True):
            msg = Pt(
                header=H(stamp=T(sec=gi // 10**9, nanosec=gi % 10**9), frame_id="map"), point=P(x=1.0, y=0.0, z=0.0)
            )
            w.write(conn, ri, bytes(store.serialize_cdr(msg, POINT)))
    order = np.argsort(r, kind="stable")  # the delays in reception order (messages overtake each other)
    bag_delays = np.array([max(1, math.ceil((int(r[i]) - int(g[i])) / SLOT_NS)) for i in order])
    bag_file = write_delay_file(tmp / "bag_delays.txt", bag_delays)
    return {
        "log": (f"trace:path={log}", log_file),
        "bag": (f"trace:path={bag},topic=/point,slot_ns={SLOT_NS}", bag_file),
    }


@pytest.fixture(params=["log", "bag"])
def source(request: pytest.FixtureRequest, sources: dict[str, tuple[str, Path]]) -> tuple[str, Path]:
    return sources[request.param]


def test_theory_and_policy_of_a_log_or_bag_are_those_of_its_delays(
    source: tuple[str, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    spec, file = source
    for kind in ("trace", "empirical"):
        outputs = []
        for channel in (spec.replace("trace:", f"{kind}:", 1), f"{kind}:path={file}"):
            code, out, err = cli(capsys, "theory", "--A", "0.9", "--channel", channel, "--policy", "optimal", "--json")
            assert code == 0, err
            theory = json.loads(out)
            assert theory.pop("channel") == channel
            code, out, err = cli(capsys, "policy", "--A", "0.9", "--channel", channel, "--policy", "optimal", "--json")
            assert code == 0, err
            outputs.append((theory, json.loads(out)))
        assert outputs[0] == outputs[1]
        assert outputs[0][0]["mean_y"] == pytest.approx(float(np.loadtxt(file).mean()), rel=1e-12)


def test_record_and_analyze_of_a_log_or_bag_channel(
    source: tuple[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    spec, file = source
    delays = np.loadtxt(file, dtype=np.int64)
    out = tmp_path / "run.mcap"
    code, _, err = cli(
        capsys, "record", "--channel", spec, "--policy", "meas", "--slots", "2000", "-o", str(out), "--quiet"
    )
    assert code == 0, err
    got = departures_of(out)
    np.testing.assert_array_equal(got, np.resize(delays, got.size))  # the trace in order
    row = analyze_log(out)
    by_file = run_config({"channel": f"trace:path={file}", "policy": "meas"})
    assert row.channel == spec and row.ef_delta_theory is not None
    assert row.ef_delta_theory == pytest.approx(ef_delta(by_file.terms, by_file.policy.waits), rel=1e-12)


def test_a_networks_loop_over_a_log_or_bag(source: tuple[str, Path], tmp_path: Path, capsys) -> None:
    # a [[loop]]'s channel is built here too: theory and a recorded log's analysis equal those over the delay file
    spec, file = source
    results = []
    for channel in (spec.replace("trace:", "empirical:", 1), f"empirical:path={file}"):
        (tmp_path / "net.toml").write_text(
            f'[[loop]]\nA = 0.9\nchannel = "{channel}"\n[[loop]]\nA = 0.5\nchannel = "geometric:p=0.5"\n'
        )
        code, out, err = cli(capsys, "theory", "--loops", str(tmp_path / "net.toml"), "--json")
        assert code == 0, err
        theory = json.loads(out)
        log = tmp_path / "net.mcap"
        argv = ["record", "--loops", str(tmp_path / "net.toml"), "--slots", "2000", "-o", str(log), "--force"]
        assert main([*argv, "--quiet"]) == 0
        code, out, err = cli(capsys, "analyze", str(log), "--json")
        assert code == 0, err
        analyzed = json.loads(out)
        exact = [lp["ef_delta"] for lp in theory["loops"]]
        results.append((exact, [lp["ef_delta_theory"] for lp in analyzed["loops"]]))
    assert results[0] == results[1]
    assert results[0][0][0] == pytest.approx(results[0][1][0], rel=1e-9)


def test_replay_with_a_log_or_bag_channel(
    source: tuple[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    spec, file = source
    logs = []
    for i, channel in enumerate((spec, f"trace:path={file}")):
        out = tmp_path / f"r{i}.mcap"
        code, _, err = cli(
            capsys, "replay", str(ROOT / "sample_logs" / "d1_zero_wait.mcap"), "--policy", "optimal", "--channel",
            channel, "-o", str(out), "--quiet",
        )  # fmt: skip
        assert code == 0, err
        logs.append(out)
    with open_log(logs[0]) as a, open_log(logs[1]) as b:
        assert a.config is not None and b.config is not None
        assert a.config["policy"] == b.config["policy"] and a.config["channel"] == spec
    np.testing.assert_array_equal(departures_of(logs[0]), departures_of(logs[1]))


@pytest.mark.filterwarnings("ignore::aoi_trace.channels.ChannelWarning")  # the simulator draws a block ahead
def test_a_sweep_grid_point_over_a_log_or_bag(source: tuple[str, Path], tmp_path: Path) -> None:
    spec, file = source
    toml = tmp_path / "s.toml"
    toml.write_text(
        "slots = 1000\nseeds = [1]\n[base]\nA = 0.9\npolicy = 'meas'\n"
        f"[grid]\nchannel = ['{spec}', 'trace:path={file}']\n"
    )
    rows = [run_point(p) for p in load_sweep(toml).points]
    assert [r.error for r in rows] == [None, None]
    a, b = (r.to_json() for r in rows)
    assert a["ef_delta_theory"] is not None and a["ef_delta_theory"] == pytest.approx(b["ef_delta_theory"], rel=1e-12)
    assert a["time_avg_sq_error"] == b["time_avg_sq_error"]


def test_the_core_refuses_a_log_and_names_what_to_call(sources: dict[str, tuple[str, Path]]) -> None:
    for spec, _ in sources.values():
        with pytest.raises(ConfigError, match=r"the core does not read; build the channel with .*channel_of") as exc:
            parse_channel(spec)
        assert "\n" not in str(exc.value)
        with pytest.raises(ConfigError, match=r"RunConfig with aoi_trace\.recorders\.log_delays\.run_config"):
            RunConfig.build({"channel": f"iid:{spec}"})
        assert isinstance(channel_of(spec), Trace)


def test_only_log_delays_hands_the_core_the_log_reader() -> None:
    # the one place: no other module outside the core passes log_delays= or names the reader
    found = []
    for folder in ("recorders", "analysis", "aoi_trace/commands"):
        for path in (ROOT / folder).rglob("*.py"):
            text = path.read_text()
            if path.name != "log_delays.py" and ("log_delays=" in text or "logged_transmissions" in text):
                found.append(str(path.relative_to(ROOT)))
    assert found == []


# --------------------------------------------------------------------------- a logged channel found again
@pytest.fixture
def chdir() -> Iterator[None]:
    here = Path.cwd()
    yield
    os.chdir(here)


def _record_trace_log(where: Path, delays: list[int]) -> Path:
    where.mkdir(exist_ok=True)
    write_delay_file(where / "delays.txt", np.array(delays))
    os.chdir(where)
    assert main(["record", "--A", "0.9", "--channel", "trace:path=delays.txt", "--policy", "meas", "--slots", "3000",
                 "-o", "run.mcap", "--quiet"]) == 0  # fmt: skip
    return where / "run.mcap"


DELAYS = [1, 3, 2, 7, 1, 1, 4, 2, 9, 1, 2, 5]


def test_the_logged_config_keeps_the_path_as_typed_and_the_digest(tmp_path: Path, chdir: None) -> None:
    first = _record_trace_log(tmp_path / "a", DELAYS)
    second = _record_trace_log(tmp_path / "b", DELAYS)
    with open_log(first) as log:
        assert log.config is not None
        assert log.config["channel"] == "trace:path=delays.txt"
        assert log.config["delays_sha256"] == hashlib.sha256(np.array(DELAYS, dtype="<i8").tobytes()).hexdigest()
    assert first.read_bytes() == second.read_bytes()  # the same flags, from another directory


def test_analyze_from_another_directory_finds_the_delays_beside_the_log(
    tmp_path: Path, chdir: None, capsys: pytest.CaptureFixture[str]
) -> None:
    log = _record_trace_log(tmp_path / "a", DELAYS)
    here = analyze_log(log)
    assert here.ef_delta_theory is not None
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    os.chdir(elsewhere)
    write_delay_file(elsewhere / "delays.txt", np.array([5, 5, 1]))  # the same name, other delays: not these
    row = analyze_log(log)
    assert row.ef_delta_theory == here.ef_delta_theory and row.e_delta_theory == here.e_delta_theory
    code, out, _ = cli(capsys, "analyze", str(log))
    assert code == 0 and "E[f(Δ)] theory            —" not in out
    # replay and compare rebuild the logged channel the same way
    code, _, err = cli(capsys, "replay", str(log), "--policy", "optimal", "-o", "r.mcap", "--quiet")
    assert code == 0, err
    code, out, err = cli(capsys, "compare", str(log), str(log), "--json")
    assert code == 0 and json.loads(out)["first"]["ef_delta_theory"] == pytest.approx(here.ef_delta_theory), err


def test_view_from_another_directory_draws_the_theory_of_the_delays_beside_the_log(
    tmp_path: Path, chdir: None, capsys: pytest.CaptureFixture[str]
) -> None:
    log = _record_trace_log(tmp_path / "a", DELAYS)
    want = analyze_log(log).ef_delta_theory
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    os.chdir(elsewhere)
    code, _, err = cli(capsys, "view", str(log), "--save", "v.rrd")
    assert code == 0, err
    series, _ = read_rrd(elsewhere / "v.rrd")
    theory = series[ENTITY_THEORY]["value"]
    assert len(theory) > 0 and np.all(theory == pytest.approx(want))


def test_a_changed_delay_file_of_the_same_name_is_refused_by_its_digest(
    tmp_path: Path, chdir: None, capsys: pytest.CaptureFixture[str]
) -> None:
    log = _record_trace_log(tmp_path / "a", DELAYS)
    write_delay_file(tmp_path / "a" / "delays.txt", np.array([*DELAYS[:-1], 6]))
    os.chdir(tmp_path)
    code, out, err = cli(capsys, "analyze", str(log))
    assert code == 0 and "E[f(Δ)] theory            —" in out
    assert "are not those the log was recorded with (their SHA-256 is not the logged delays_sha256" in err


def test_a_topic_of_a_missing_bag_is_not_found(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, out, err = cli(capsys, "theory", "--channel", f"trace:path={tmp_path / 'nonexist_bag'},topic=/x,slot_ns=1000")
    assert code == 2 and out == ""
    missing = tmp_path / "nonexist_bag"
    assert err == f"aoi-trace: error: trace: {missing} is not found (topic= reads an MCAP log or a ROS 2 bag)\n"
