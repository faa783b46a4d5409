"""`aoi-trace view`: the Rerun recording checked with Rerun's own tools, decimation, windows, bad
input, a live run, and the web viewer in a real headless browser."""

from __future__ import annotations

import math
import os
import queue
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import cli, f_by_powers
from logs import CASES, json_config, read_rrd, write_other
from rerun.chunk import RrdReader

from aoi_trace.commands.record import log_config, record
from aoi_trace.commands.view import Target, live_view, save_rrd
from aoi_trace.config import RunConfig
from aoi_trace.recorders.mcaplog.reader import open_log
from aoi_trace.recorders.viewer import sink as rs
from aoi_trace.recorders.viewer.processes import rerun_binary
from aoi_trace.simulator import concat_blocks
from aoi_trace.theory import e_delta, ef_delta

ROOT = Path(__file__).resolve().parents[2]
SAMPLE_D2 = ROOT / "sample_logs" / "d2_optimal.mcap"
SAMPLE_D1 = ROOT / "sample_logs" / "d1_meas.mcap"
# The flags scripts/make_sample_logs.py recorded them with: the theory is recomputed from these, not from the log.
D2_CONFIG = CASES[2]
PER_SLOT = [rs.ENTITY_AOI, rs.ENTITY_SQ_ERROR, rs.ENTITY_SQ_ERROR_AVG, rs.ENTITY_F_AOI_AVG]


def log_tables(path: Path):
    with open_log(path) as log:
        return log.to_pandas(), log.config


@pytest.fixture(scope="module")
def d2_rrd(tmp_path_factory) -> Path:
    """The 2-D sample log saved with every slot (no decimation)."""
    return save_rrd(SAMPLE_D2, tmp_path_factory.mktemp("rrd") / "d2.rrd", max_points=0)


@pytest.fixture(scope="module")
def d2_read(d2_rrd):
    return read_rrd(d2_rrd)


# --------------------------------------------------------------------------- Rerun's own tools
def test_saved_rrd_passes_rerun_rrd_verify(d2_rrd):
    proc = subprocess.run([rerun_binary(), "rrd", "verify", str(d2_rrd)], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert "verified without error" in proc.stdout + proc.stderr


def test_rerun_rrd_print_lists_every_entity(d2_rrd):
    proc = subprocess.run([rerun_binary(), "rrd", "print", str(d2_rrd)], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    others = ["/plant/x/0", "/plant/x/1", "/estimator/x_hat/1", rs.ENTITY_SAMPLES, rs.ENTITY_DEPARTURES]
    for entity in [*PER_SLOT, *others, rs.ENTITY_THEORY, rs.ENTITY_CONFIG]:
        assert f" - {entity} - " in proc.stdout, entity


def test_every_entity_has_one_row_per_slot_or_event(d2_read):
    series, _ = d2_read
    tables, _ = log_tables(SAMPLE_D2)
    slots = tables["slots"]
    assert len(slots) == 4000
    for entity in [*PER_SLOT, "/plant/x/0", "/plant/x/1", "/estimator/x_hat/0", "/estimator/x_hat/1"]:
        np.testing.assert_array_equal(series[entity]["slot"], slots["slot"].to_numpy(), err_msg=entity)
    np.testing.assert_array_equal(series[rs.ENTITY_SAMPLES]["slot"], tables["samples"]["slot"].to_numpy())
    np.testing.assert_array_equal(series[rs.ENTITY_DEPARTURES]["slot"], tables["departures"]["slot"].to_numpy())
    assert len(series[rs.ENTITY_DEPARTURES]["slot"]) > 500  # a real saw-tooth, not a handful of cycles


def test_values_match_the_log_at_a_few_slots(d2_read):
    series, _ = d2_read
    tables, config = log_tables(SAMPLE_D2)
    s = tables["slots"]
    A, Sigma = np.array(config["A"]), np.array(config["Sigma"])
    x, xh = s[["x_0", "x_1"]].to_numpy(), s[["x_hat_0", "x_hat_1"]].to_numpy()
    aoi = s["aoi"].to_numpy()
    f_of = {j: f_by_powers(A, Sigma, j) for j in np.unique(aoi[:3001])}  # f by explicit powers, not the recursion
    for n in (0, 1, 777, 3000):
        row = int(np.searchsorted(series[rs.ENTITY_AOI]["slot"], n))
        for i in range(2):
            assert series[f"/plant/x/{i}"]["value"][row] == x[n, i]
            assert series[f"/estimator/x_hat/{i}"]["value"][row] == xh[n, i]
        assert series[rs.ENTITY_AOI]["value"][row] == aoi[n]
        sq = [float(np.sum((x[k] - xh[k]) ** 2)) for k in range(n + 1)]
        assert series[rs.ENTITY_SQ_ERROR]["value"][row] == pytest.approx(sq[-1], rel=1e-12, abs=1e-12)
        assert series[rs.ENTITY_SQ_ERROR_AVG]["value"][row] == pytest.approx(sum(sq) / (n + 1), rel=1e-9)
        f_avg = sum(f_of[j] for j in aoi[: n + 1]) / (n + 1)
        assert series[rs.ENTITY_F_AOI_AVG]["value"][row] == pytest.approx(f_avg, rel=1e-9)
    samples, deps = tables["samples"], tables["departures"]
    for k in (0, 5, len(deps) - 1):
        assert series[rs.ENTITY_DEPARTURES]["value"][k] == deps["transmission"][k]
        assert series[rs.ENTITY_SAMPLES]["value"][k] == samples["wait"][k]
    # the departures sit on the saw-tooth's troughs: Δ[D_k] = Y_k (docs/theory.md §Slot conventions)
    d_slots = series[rs.ENTITY_DEPARTURES]["slot"]
    np.testing.assert_array_equal(series[rs.ENTITY_DEPARTURES]["value"], aoi[d_slots])


def test_time_timeline_is_slot_times_slot_ns(d2_read):
    series, _ = d2_read
    for entity in (rs.ENTITY_AOI, rs.ENTITY_DEPARTURES, rs.ENTITY_THEORY):
        np.testing.assert_array_equal(series[entity]["time"], series[entity]["slot"] * 1_000_000)


def test_theory_line_is_the_exact_value_over_the_window(d2_read):
    series, static = d2_read
    cfg = RunConfig.build(D2_CONFIG)
    want = ef_delta(cfg.terms, cfg.policy.waits)
    line = series[rs.ENTITY_THEORY]
    np.testing.assert_array_equal(line["slot"], [0, 3999])
    np.testing.assert_allclose(line["value"], [want, want], rtol=1e-12)
    (doc,) = static[rs.ENTITY_CONFIG]
    text = doc["TextDocument:text"][0]
    assert "poisson:mean=4" in text and "optimal" in text
    assert f"{want:.10g}" in text and f"{e_delta(cfg.channel.pmf(), cfg.policy.waits):.10g}" in text


def test_styling_is_static_logged_once_with_the_blueprint(d2_rrd, d2_read):
    _, static = d2_read
    (aoi,) = static[rs.ENTITY_AOI]
    r, g, b = rs.AOI_COLOR
    assert aoi["SeriesLines:colors"] == [(r << 24) | (g << 16) | (b << 8) | 0xFF]
    assert aoi["SeriesLines:names"] == ["AoI Δ (slots)"]
    for entity in (rs.ENTITY_SAMPLES, rs.ENTITY_DEPARTURES):
        (style,) = static[entity]
        assert "SeriesPoints:markers" in style  # point markers, not a line
    for entity in ("/plant/x/0", "/estimator/x_hat/1", rs.ENTITY_THEORY):
        assert len(static[entity]) == 1
    assert RrdReader(d2_rrd).blueprints(), "the default blueprint is in the file"


def test_blueprint_views_cover_every_series_entity():
    covered = {c.rstrip("*").rstrip("/") for v in rs.VIEWS for c in v.contents}
    for entity in rs.styles(3):
        assert entity in covered or entity.rsplit("/", 1)[0] in covered, entity
    assert len(rs.VIEWS) == 3


# --------------------------------------------------------------------------- decimation
def brute_envelope(slots: np.ndarray, values: np.ndarray, origin: int, bucket: int) -> set[int]:
    """Per bucket, the first row of the minimum and the last row of the maximum, by a plain loop."""
    keep: set[int] = set()
    for g in np.unique((slots - origin) // bucket):
        rows = [i for i in range(len(slots)) if (slots[i] - origin) // bucket == g]
        vals = [values[i] for i in rows]
        lo, hi = min(vals), max(vals)
        keep.add(next(i for i in rows if values[i] == lo))
        keep.add(next(i for i in reversed(rows) if values[i] == hi))
    return keep


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_envelope_keeps_min_and_max_of_each_bucket_wherever_blocks_are_cut(seed):
    rng = np.random.default_rng(seed)
    slots = np.sort(rng.choice(np.arange(100, 3000), size=900, replace=False))  # event-like: gaps
    values = rng.integers(0, 6, size=slots.size).astype(float)  # many ties
    values[rng.integers(0, slots.size, 5)] = 1e6  # spikes
    want = brute_envelope(slots, values, 100, 37)
    cuts = np.sort(rng.choice(np.arange(1, slots.size), size=12, replace=False))
    env = rs.Envelope(origin=100, bucket=37)
    got_s, got_v = [], []
    for part in np.split(np.arange(slots.size), cuts):
        s, v = env.add(slots[part], values[part])
        got_s.append(s)
        got_v.append(v)
    s, v = env.finish()
    got_slots, got_values = np.concatenate([*got_s, s]), np.concatenate([*got_v, v])
    idx = sorted(want)
    np.testing.assert_array_equal(got_slots, slots[idx])
    np.testing.assert_array_equal(got_values, values[idx])
    assert np.sum(got_values == 1e6) == np.sum(values == 1e6)  # every spike kept


def test_bucket_size_keeps_series_under_max_points():
    assert rs.bucket_slots(6000, 0) == 1 and rs.bucket_slots(6000, None) == 1 and rs.bucket_slots(6000, 6000) == 1
    for n, m in ((6000, 500), (10**6, 100_000), (10**6 + 7, 333)):
        b = rs.bucket_slots(n, m)
        assert 2 * math.ceil(n / b) <= m and 2 * math.ceil(n / (b - 1)) > m - 1


def test_decimated_view_keeps_every_bucket_extreme_and_says_so(tmp_path, capsys):
    out = tmp_path / "dec.rrd"
    code, stdout, err = cli(capsys, "view", str(SAMPLE_D1), "--save", str(out), "--max-points", "500")
    assert code == 0 and "every 24-slot bucket" in err and "--max-points 0 keeps every slot" in err
    series, static = read_rrd(out)
    tables, _ = log_tables(SAMPLE_D1)
    aoi = tables["slots"]["aoi"].to_numpy().astype(float)
    for entity, values in ((rs.ENTITY_AOI, aoi),):
        got = series[entity]
        assert len(got["slot"]) <= 500
        for g in range(6000 // 24):
            inside = got["slot"][(got["slot"] // 24) == g]
            part = values[g * 24 : (g + 1) * 24]
            assert values[inside].max() == part.max() and values[inside].min() == part.min(), g
    assert max(len(s["slot"]) for s in series.values()) <= 500
    assert "decimated" in static[rs.ENTITY_CONFIG][0]["TextDocument:text"][0]


# --------------------------------------------------------------------------- windows
def test_slots_window_restarts_the_averages(tmp_path, capsys):
    out = tmp_path / "win.rrd"
    code, stdout, _ = cli(capsys, "view", str(SAMPLE_D1), "--save", str(out), "--slots", "1000:2500")
    assert code == 0 and "slots 1,000 to 2,499" in stdout
    series, _ = read_rrd(out)
    tables, _ = log_tables(SAMPLE_D1)
    s, deps = tables["slots"], tables["departures"]
    np.testing.assert_array_equal(series[rs.ENTITY_AOI]["slot"], np.arange(1000, 2500))
    sq = (s["x_0"] - s["x_hat_0"]).to_numpy() ** 2
    avg = series[rs.ENTITY_SQ_ERROR_AVG]["value"]
    assert avg[0] == pytest.approx(sq[1000], rel=1e-12)
    assert avg[-1] == pytest.approx(sq[1000:2500].mean(), rel=1e-9)
    inside = deps["slot"][(deps["slot"] >= 1000) & (deps["slot"] < 2500)].to_numpy()
    np.testing.assert_array_equal(series[rs.ENTITY_DEPARTURES]["slot"], inside)
    np.testing.assert_array_equal(series[rs.ENTITY_THEORY]["slot"], [1000, 2499])


def test_open_ended_window_and_json(tmp_path, capsys):
    import json

    out = tmp_path / "tail.rrd"
    code, stdout, _ = cli(capsys, "view", str(SAMPLE_D1), "--save", str(out), "--slots", "5000:", "--json")
    row = json.loads(stdout)
    assert code == 0 and row["first_slot"] == 5000 and row["last_slot"] == 5999 and row["slots"] == 1000
    assert row["rows"][rs.ENTITY_AOI] == 1000 and row["decimated"] is False and row["rrd"] == str(out)


@pytest.mark.parametrize(
    ("flag", "match"),
    [("7000:8000", "selects no slot"), ("abc", "A:B"), ("30:10", "greater than the start"), ("5", "A:B")],
)
def test_bad_windows_exit_2_with_one_sentence(tmp_path, capsys, flag, match):
    out = tmp_path / "w.rrd"
    code, stdout, err = cli(capsys, "view", str(SAMPLE_D1), "--save", str(out), "--slots", flag)
    assert code == 2 and match in err and err.count("\n") == 1 and stdout == ""
    assert list(tmp_path.iterdir()) == []  # no .rrd, no .partial


# --------------------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    ("content", "match"),
    [(b"hello, this is not a log\n" * 10, "not an MCAP"), (b"", "empty"), (b"\x89MCAP0\r\n" + b"\x00" * 50, "")],
    ids=["text", "empty", "magic-only"],
)
def test_files_that_are_not_logs_exit_2_and_leave_nothing(tmp_path, capsys, content, match):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(content)
    code, out, err = cli(capsys, "view", str(bad), "--save", str(tmp_path / "bad.rrd"))
    assert code == 2 and out == "" and match in err and err.count("\n") == 1 and "Traceback" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.mcap"]


def test_truncated_log_views_the_recovered_slots_with_a_warning(tmp_path, capsys):
    cfg = RunConfig.build({"A": 1, "channel": "geometric:p=0.3"})
    full = tmp_path / "full.mcap"
    record(cfg, out=full, slots=200_000, seed=3)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(full.read_bytes()[: full.stat().st_size // 2])
    out = tmp_path / "cut.rrd"
    code, stdout, err = cli(capsys, "view", str(cut), "--save", str(out), "--max-points", "0")
    with open_log(cut) as log:
        recovered = log.slots
    assert code == 0 and 0 < recovered < 200_000 and "truncated" in err
    series, _ = read_rrd(out)
    assert len(series[rs.ENTITY_AOI]["slot"]) == recovered
    tiny = tmp_path / "tiny.mcap"
    tiny.write_bytes(full.read_bytes()[:300])
    code, _, err = cli(capsys, "view", str(tiny), "--save", str(tmp_path / "tiny.rrd"))
    assert code == 2 and "truncated" in err and err.count("\n") == 1
    assert not (tmp_path / "tiny.rrd").exists() and not (tmp_path / "tiny.rrd.partial").exists()


def test_wrong_topics_exit_2_naming_the_topic(tmp_path, capsys):
    with open_log(SAMPLE_D1) as log:
        block = concat_blocks(list(log.blocks()))
    missing = write_other(
        tmp_path / "missing.mcap", block, drop_topics=("/estimator/estimate",), config=json_config(1, len(block))
    )
    code, out, err = cli(capsys, "view", str(missing), "--save", str(tmp_path / "m.rrd"))
    assert code == 2 and "/estimator/estimate" in err and err.count("\n") == 1


def test_log_from_another_writer_views_with_its_slot_length(tmp_path, capsys):
    with open_log(SAMPLE_D1) as log:
        block = concat_blocks(list(log.blocks()))
    config = json_config(1, len(block))
    config["slot_ns"] = "2500000"
    other = write_other(tmp_path / "other.mcap", block, encoding="json", shuffle=50, config=config)
    out = tmp_path / "other.rrd"
    code, _, _ = cli(capsys, "view", str(other), "--save", str(out))
    series, _ = read_rrd(out)
    assert code == 0
    np.testing.assert_array_equal(series[rs.ENTITY_AOI]["value"], block.aoi)
    np.testing.assert_array_equal(series[rs.ENTITY_AOI]["time"], block.slot * 2_500_000)


def test_save_refuses_to_overwrite_without_force(tmp_path, capsys):
    out = tmp_path / "x.rrd"
    out.write_text("keep me")
    code, _, err = cli(capsys, "view", str(SAMPLE_D1), "--save", str(out))
    assert code == 2 and "--force" in err and out.read_text() == "keep me"
    code, _, _ = cli(capsys, "view", str(SAMPLE_D1), "--save", str(out), "--force")
    assert code == 0 and out.stat().st_size > 10_000


def test_without_a_display_it_saves_next_to_the_log(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    if sys.platform in ("darwin", "win32"):
        pytest.skip("a display is always assumed on macOS and Windows")
    log = tmp_path / "run.mcap"
    shutil.copy(SAMPLE_D1, log)
    code, out, _ = cli(capsys, "view", str(log))
    assert code == 0 and f"wrote {tmp_path / 'run.rrd'} (no display here)" in out
    assert (tmp_path / "run.rrd").stat().st_size > 10_000
    code, _, err = cli(capsys, "view", str(log), "--spawn")
    assert code == 2 and "display" in err


@pytest.mark.parametrize(
    ("argv", "match"),
    [
        (["--connect", "http://127.0.0.1:1/proxy"], "rerun+http://"),
        (["--connect", "rerun+http://127.0.0.1:1/proxy"], "no Rerun viewer is listening"),
        (["--save", "x.png"], "ending in .rrd"),
        (["--bind", "0.0.0.0", "--save", "y.rrd"], "only apply with --serve"),
    ],
)
def test_bad_targets_exit_2(tmp_path, capsys, monkeypatch, argv, match):
    monkeypatch.chdir(tmp_path)
    code, out, err = cli(capsys, "view", str(SAMPLE_D1), *argv)
    assert code == 2 and match in err and err.count("\n") == 1


# --------------------------------------------------------------------------- live
def test_live_view_of_a_recording_matches_the_log_it_writes(tmp_path):
    cfg = RunConfig.build({"A": 0.9, "channel": "geometric:p=0.2", "policy": "optimal"})
    slots = 30_000
    out = tmp_path / "live.mcap"
    session = live_view(
        log_config(cfg, seed=5, slots=slots, slot_ns=1_000_000),
        d=1,
        slots=slots,
        target=Target(kind="save", path=tmp_path / "live.rrd"),
        max_points=0,
    )
    record(cfg, out=out, slots=slots, seed=5, on_block=session.on_block)
    result = session.finish()
    session.wait()  # returns at once: nothing is served
    assert result.path == tmp_path / "live.rrd" and result.slots == slots
    series, _ = read_rrd(result.path)
    tables, _ = log_tables(out)
    np.testing.assert_array_equal(series[rs.ENTITY_AOI]["value"], tables["slots"]["aoi"].to_numpy())
    np.testing.assert_array_equal(series["/plant/x/0"]["value"], tables["slots"]["x_0"].to_numpy())
    np.testing.assert_array_equal(series[rs.ENTITY_DEPARTURES]["slot"], tables["departures"]["slot"].to_numpy())


# --------------------------------------------------------------------------- the web viewer in a browser
def _chromium() -> str | None:
    return os.environ.get("CHROMIUM") or shutil.which("chromium")


def _children(pid: int) -> list[int]:
    out: list[int] = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        text = (task / "children").read_text() if (task / "children").exists() else ""
        out += [int(c) for c in text.split()]
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, IndexError):
        return False
    return state != "Z"


def _listen_addresses(port: int) -> set[str]:
    """Local addresses (hex, as in /proc/net/tcp*) of the sockets listening on ``port``."""
    found = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        if not Path(table).exists():
            continue
        for line in Path(table).read_text().splitlines()[1:]:
            local, state = line.split()[1], line.split()[3]
            addr, hexport = local.rsplit(":", 1)
            if state == "0A" and int(hexport, 16) == port:
                found.add(addr)
    return found


def _read_url(proc: subprocess.Popen, timeout: float, stderr: Path) -> str:
    """The URL ``aoi-trace view --serve`` prints (its stdout is read by a thread: it never closes)."""
    lines: queue.Queue[str] = queue.Queue()
    threading.Thread(target=lambda: [lines.put(ln) for ln in proc.stdout], daemon=True).start()
    seen, deadline = [], time.monotonic() + timeout
    while time.monotonic() < deadline and proc.poll() is None:
        try:
            line = lines.get(timeout=0.5)
        except queue.Empty:
            continue
        seen.append(line)
        if line.startswith("open http"):
            return line.split()[1]
    raise AssertionError(f"`aoi-trace view --serve` printed no URL (exit {proc.poll()}): {seen!r} {stderr.read_text()}")


def _aoi_coverage(png: bytes) -> tuple[int, list[bool], float]:
    """AoI-coloured pixels: their count, which of 20 column bins across the plots hold some, the lowest row (0..1)."""
    import io

    from PIL import Image

    im = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)
    h, w, _ = im.shape
    mask = np.abs(im - np.array(rs.AOI_COLOR)).max(axis=2) <= 20
    cols = np.flatnonzero(mask.any(axis=0))
    rows = np.flatnonzero(mask.any(axis=1))
    # the time-series views fill the left 3/4 of the window (the blueprint's column shares 3:1)
    edges = np.linspace(0.03 * w, 0.72 * w, 21)
    bins = [bool(((cols >= a) & (cols < b)).any()) for a, b in zip(edges[:-1], edges[1:], strict=True)]
    return int(mask.sum()), bins, (rows.max() / h if rows.size else 0.0)


def test_web_viewer_draws_the_aoi_in_a_headless_browser(tmp_path):
    chromium = _chromium()
    if chromium is None:
        pytest.skip(
            "no chromium found (apt-get install chromium): the headless-browser check of the web viewer did not run"
        )
    sync_api = pytest.importorskip("playwright.sync_api", reason="the Python playwright package is not installed")
    proc = subprocess.Popen(
        [sys.executable, "-m", "aoi_trace.commands.cli", "view", str(SAMPLE_D1), "--serve", "--slots", "0:3000"],
        stdout=subprocess.PIPE,
        stderr=(tmp_path / "serve.err").open("w"),
        text=True,
    )
    viewer_pids: list[int] = []
    try:
        url = _read_url(proc, 60, tmp_path / "serve.err")
        viewer_pids = _children(proc.pid)
        assert viewer_pids, "the Rerun binary runs as a child of aoi-trace"
        ports = [int(p) for p in re.findall(r"127\.0\.0\.1:(\d+)", url)]
        assert len(ports) == 2 and url.startswith("http://127.0.0.1:")
        for port in ports:
            if Path("/proc/net/tcp").exists():
                assert _listen_addresses(port) == {"0100007F"}, f"port {port} must listen on 127.0.0.1 only"
        errors: list[str] = []
        with sync_api.sync_playwright() as pw:
            args = ["--enable-unsafe-swiftshader", "--use-angle=swiftshader", "--ignore-gpu-blocklist"]
            if hasattr(os, "geteuid") and os.geteuid() == 0:
                args.append("--no-sandbox")  # chromium refuses to run as root otherwise
            browser = pw.chromium.launch(executable_path=chromium, args=args)
            try:
                # SwiftShader draws every pixel on the CPU, from the first frames while the data streams
                # in: a laptop-sized window holds the same three views at 0.4 of the pixels
                context = browser.new_context(viewport={"width": 1000, "height": 640})
                # This machine has no internet: the viewer's requests for web fonts, the examples page,
                # the latest release and telemetry get empty local answers, so that the console shows
                # what the viewer makes of our data, not DNS failures.
                context.route(
                    lambda u: u.startswith(("http://", "https://")) and not u.startswith("http://127.0.0.1"),
                    lambda route: route.fulfill(status=200, body="", content_type="text/css"),
                )
                page = context.new_page()
                page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
                page.on("pageerror", lambda e: errors.append(f"page error: {e}"))
                page.goto(url)
                deadline = time.monotonic() + 150  # the wasm bundle compiles on SwiftShader in ~15-40 s
                count, bins, lowest = 0, [False] * 20, 0.0
                while time.monotonic() < deadline:
                    page.wait_for_timeout(2000)
                    count, bins, lowest = _aoi_coverage(page.screenshot())
                    if all(bins):
                        page.wait_for_timeout(2000)  # a last frame, and time for late console errors
                        count, bins, lowest = _aoi_coverage(page.screenshot())
                        break
                (tmp_path / "viewer.png").write_bytes(page.screenshot())
            finally:
                browser.close()
        assert all(bins), f"AoI colour in {sum(bins)} of 20 column bins ({count} pixels); see {tmp_path / 'viewer.png'}"
        assert count > 2000 and lowest < 0.35, "the saw-tooth fills the top view, and only it"
        assert errors == [], errors
    finally:
        proc.send_signal(signal.SIGTERM)  # aoi-trace stops the Rerun binary it started
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        left = [p for p in viewer_pids if _alive(p)]
        for pid in left:
            os.kill(pid, signal.SIGKILL)
    assert left == [], "the Rerun binary outlived aoi-trace view --serve"
    assert proc.returncode == 0, (tmp_path / "serve.err").read_text()


def test_connect_streams_to_a_running_viewer(capsys):
    from aoi_trace.recorders.viewer.processes import ServedViewer

    viewer = ServedViewer()  # the Rerun binary's gRPC server, on 127.0.0.1
    try:
        code, out, err = cli(capsys, "view", str(SAMPLE_D1), "--connect", viewer.grpc_url, "--slots", ":100")
        assert code == 0 and out.startswith(f"sent slots 0 to 99 of {SAMPLE_D1}") and viewer.grpc_url in out
        assert "ERROR" not in err
    finally:
        viewer.stop()
    assert viewer.process.poll() is not None
