"""Hardening (issue 8): bad input, crashes and corrupt logs never cost data or show a traceback.

- logs cut at hundreds of positions: ``analyze`` recovers the complete chunks with a warning that
  says how many slots, or fails with one sentence; ``recover`` gives a valid log of the same slots,
  bit-identical to the start of the intact log, which ``info --check`` passes and which the three
  independent readers of the recorder's tests (the mcap package with CRC validation and the
  protobuf decoders, Rerun's importer, the @mcap/core node reader) open;
- random byte flips inside chunks are CRC errors naming the chunk;
- files that are not logs (garbage, empty, zeros, JSON, a Rerun .rrd): one sentence, exit 2;
- a ``record`` killed with SIGKILL leaves a .partial that ``recover`` turns into a prefix of the
  uninterrupted run; a file-size limit, a failed rename and an overflowing simulation keep the
  slots recorded before (SIGINT, SIGTERM and the read-only directory: tests/test_record.py);
- absurd length fields anywhere give a sentence, never a MemoryError;
- no eval or pickle in the package; the viewer's server binds 127.0.0.1 by default;
- hypothesis over random systems, channels and policies: the theory is finite exactly when
  docs/theory.md §Finiteness says, never raises, matches the paper's double sum on small supports, and agrees with
  long simulations where finite.
"""

from __future__ import annotations

import json
import math
import re
import resource
import signal
import struct
import subprocess
import sys
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import ef_delta_brute, wait_for_size
from hypothesis import HealthCheck, assume, event, given, settings
from hypothesis import strategies as st
from logs import (
    SAMPLE_LOGS,
    SLOT_NS,
    assert_blocks_equal,
    prefix,
    read_all,
    run_config,
    sim_blocks,
    small_chunk_log,
)
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader
from mcap_protobuf.decoder import DecoderFactory

from aoi_trace.commands.cli import build_parser, main
from aoi_trace.commands.record import log_config, record
from aoi_trace.config import RunConfig
from aoi_trace.errors import ConfigError, LogError, RecordError
from aoi_trace.model import excited_spectral_radius
from aoi_trace.recorders.mcaplog import schema as sc
from aoi_trace.recorders.mcaplog.doctor import check, recover
from aoi_trace.recorders.mcaplog.reader import open_log
from aoi_trace.recorders.mcaplog.writer import McapRecorder
from aoi_trace.simulator import simulate
from aoi_trace.theory import _correlate_valid, e_delta, ef_delta

ROOT = Path(__file__).resolve().parent.parent
CLI = str(Path(sys.executable).parent / "aoi-trace")
RERUN = Path(sys.executable).parent / "rerun"
PACKAGE_DIRS = ("aoi_trace", "recorders", "analysis")


def one_sentence(err: str) -> None:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("aoi-trace: error: "), err
    assert "Traceback" not in err


def complete_chunks(path: Path) -> list[tuple[int, int]]:
    """(end of the Chunk record, slots up to and including that chunk), by the mcap package."""
    with path.open("rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None
    return [
        (ci.chunk_start_offset + ci.chunk_length, ci.message_end_time // SLOT_NS + 1)
        for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    ]


def data_end(path: Path) -> int:
    with path.open("rb") as fh:
        summary = make_reader(fh).get_summary()
    ci = max(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    return ci.chunk_start_offset + ci.chunk_length + ci.message_index_length


def expected_slots(path: Path, cut: int) -> int:
    """Slots a cut at ``cut`` leaves recoverable: those of the chunks whose record is whole."""
    done = [slots for end, slots in complete_chunks(path) if end <= cut]
    return max(done, default=0)


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    tmp = tmp_path_factory.mktemp("logs")
    return {
        "sample": SAMPLE_LOGS[0],  # 2 chunks of 1 MiB, the recorder's default
        "small": small_chunk_log(tmp / "small.mcap", slots=3_000),  # 8 KiB chunks: dozens
        "plain": plain_log(tmp / "plain.mcap"),
    }


def plain_log(path: Path) -> Path:
    """Uncompressed 32 KiB chunks (a flipped byte is then always the CRC's to find), each with departures."""
    cfg = run_config(2)  # Poisson(4) delays: a departure every few slots
    with McapRecorder(
        path,
        config=log_config(cfg, seed=7, slots=4_000, slot_ns=SLOT_NS),
        d=2,
        q=1,
        with_noise=True,
        compression="none",
        chunk_size_bytes=32 << 10,
    ) as rec:
        for b in sim_blocks(2, True, 4_000, 1_000):
            rec.write(b)
    with open_log(path) as log:
        blocks = list(log.blocks())
    # (a block without departures trips analyze: see test_analyze_a_log_with_a_chunk_without_departures)
    assert len(blocks) > 15 and all(len(b.departures) for b in blocks)
    return path


# --------------------------------------------------------------------------- cuts
def test_cut_anywhere_analyze_recovers_or_says_why(
    logs: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """220 cuts over two logs: analyze and recover agree with the chunks the mcap package sees whole."""
    cut = tmp_path / "cut.mcap"
    fixed = tmp_path / "fixed.mcap"
    cases = 0
    for name, count in (("sample", 60), ("small", 160)):
        src = logs[name]
        data = src.read_bytes()
        full = read_all(src)
        data_ends = data_end(src)
        positions = sorted(set(np.linspace(0, len(data) - 1, count).astype(int).tolist()))
        positions += [end for end, _ in complete_chunks(src)[:3]]  # right after whole chunk records
        for i, at in enumerate(positions):
            cut.write_bytes(data[:at])
            want = expected_slots(src, at) if at < data_ends else int(full.slot.size)
            code = main(["analyze", "--json", str(cut)])
            out, err = capsys.readouterr()
            if want == 0:
                assert code == 2, (name, at)
                one_sentence(err)
                with pytest.raises(LogError, match="nothing|no complete chunk|no slot|empty|magic"):
                    recover(cut, fixed, force=True)
                continue
            assert code == 0, (name, at, err)
            assert json.loads(out)["slots"] == want, (name, at)
            assert f"recovered {want:,} slots" in err and "Traceback" not in err
            res = recover(cut, fixed, force=True)
            assert (res.slots, res.first_slot, res.reencoded) == (want, 0, False), (name, at)
            assert_blocks_equal(read_all(fixed), prefix(full, want))
            if i % 4 == 0:  # the full check on a quarter of them (it reads every chunk twice)
                assert check(fixed).problems == [], (name, at)
            cases += 1
    assert cases > 100


def test_cut_logs_through_the_console_script(logs: dict[str, Path], tmp_path: Path) -> None:
    """The installed command, not main(): a warning and the numbers, or one error line; no traceback."""
    src = logs["small"]
    data = src.read_bytes()
    for at, recovered in ((len(data) // 2, True), (200, False)):
        cut = tmp_path / "cut.mcap"
        cut.write_bytes(data[:at])
        proc = subprocess.run([CLI, "analyze", str(cut)], capture_output=True, text=True, timeout=120)
        assert "Traceback" not in proc.stderr
        if recovered:
            assert proc.returncode == 0 and f"recovered {expected_slots(src, at):,} slots" in proc.stderr
            assert "E[f(Δ)] theory" in proc.stdout
        else:
            assert proc.returncode == 2
            one_sentence(proc.stderr)
        proc = subprocess.run([CLI, "info", "--check", str(cut)], capture_output=True, text=True, timeout=120)
        assert proc.returncode == 1 and "the file is truncated" in proc.stdout and "Traceback" not in proc.stderr


# --------------------------------------------------------------------------- three readers
def mcap_python_counts(path: Path) -> Counter[str]:
    """Every message through the mcap package with CRC checks, decoded by mcap-protobuf-support."""
    counts: Counter[str] = Counter()
    with path.open("rb") as fh:
        reader = make_reader(fh, validate_crcs=True, decoder_factories=[DecoderFactory()])
        for _schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=False):
            counts[channel.topic] += 1
            assert message.log_time == decoded.slot * SLOT_NS
    with path.open("rb") as fh:  # front to back: chunk CRCs, the data section CRC, the record structure
        records = list(StreamReader(fh, validate_crcs=True).records)
    assert type(records[-1]).__name__ == "Footer"
    return counts


def test_recovered_logs_open_in_three_independent_readers(logs: dict[str, Path], tmp_path: Path) -> None:
    from test_mcap_writer import JS_DIR, _node_reader_ready, _rerun_env

    src = logs["small"]
    data = src.read_bytes()
    ends = complete_chunks(src)
    cuts = {
        "inside-a-chunk": (ends[10][0] + ends[11][0]) // 2,
        "torn-indexes": ends[20][0] + 20,
        "inside-the-summary": data_end(src) + 60,
    }
    fixed: dict[str, tuple[Path, int]] = {}
    for name, at in cuts.items():
        cut = tmp_path / f"{name}.cut.mcap"
        cut.write_bytes(data[:at])
        res = recover(cut, tmp_path / f"{name}.mcap")
        fixed[name] = (res.path, res.slots)
    node = _node_reader_ready()
    env = _rerun_env(tmp_path / "home")
    for name, (path, slots) in fixed.items():
        block = read_all(path)
        want = {
            sc.TOPIC_STATE: slots,
            sc.TOPIC_ESTIMATE: slots,
            sc.TOPIC_NOISE: slots,
            sc.TOPIC_SAMPLE: len(block.samples),
            sc.TOPIC_DEPARTURE: len(block.departures),
        }
        assert dict(mcap_python_counts(path)) == want, name
        if node is None:
            proc = subprocess.run(
                ["node", str(JS_DIR / "read_mcap.mjs"), str(path)], capture_output=True, text=True, timeout=300
            )
            assert proc.returncode == 0, proc.stderr
            out = json.loads(proc.stdout)
            assert out["topics"] == out["stream_topics"] == want, name
            assert out["chunk_count"] == out["statistics"]["chunk_count"]
        if RERUN.exists():
            rrd = tmp_path / f"{name}.rrd"
            proc = subprocess.run(
                [str(RERUN), "mcap", "convert", str(path), "-o", str(rrd)],
                capture_output=True,
                text=True,
                timeout=300,
                env=env,
            )
            assert proc.returncode == 0, proc.stderr
            assert rrd.stat().st_size > 10_000
    if node is not None:
        pytest.skip(f"checked with the mcap package and Rerun only: {node}")
    if not RERUN.exists():
        pytest.skip("the rerun console script is not installed beside python")


# --------------------------------------------------------------------------- byte flips
@pytest.mark.parametrize("name", ["plain", "small"])
def test_byte_flips_inside_chunks_name_the_chunk(
    logs: dict[str, Path], tmp_path: Path, name: str, capsys: pytest.CaptureFixture[str]
) -> None:
    src = logs[name]
    data = src.read_bytes()
    with src.open("rb") as fh:
        indexes = sorted(make_reader(fh).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    full = read_all(src)
    rng = np.random.default_rng(8)
    flipped = tmp_path / "flipped.mcap"
    for trial in range(20):
        k = int(rng.integers(0, len(indexes)))
        ci = indexes[k]
        # inside the chunk's compressed records (after the header fields and the compression name)
        first = ci.chunk_start_offset + ci.chunk_length - ci.compressed_size
        at = int(rng.integers(first, first + ci.compressed_size))
        b = bytearray(data)
        b[at] ^= int(rng.integers(1, 256))
        flipped.write_bytes(bytes(b))
        chunk = rf"chunk {k} \(at byte {ci.chunk_start_offset}\)"
        # uncompressed records: always the CRC; zstd may fail to decompress first, naming the chunk too
        what = "fails its CRC check"
        if name == "small":
            what = f"({what}|cannot be decompressed|decompresses to)"
        assert main(["analyze", str(flipped)]) == 2
        err = capsys.readouterr().err
        one_sentence(err)
        assert re.search(f"{chunk} {what}", err), err
        assert any(re.search(f"^{chunk} {what}", p) for p in check(flipped).problems)
        if trial < 6 and k == 0:
            with pytest.raises(LogError, match="holds no complete chunk that can be recovered: chunk 0"):
                recover(flipped, tmp_path / "fixed.mcap", force=True)
        elif trial < 6:
            res = recover(flipped, tmp_path / "fixed.mcap", force=True)
            kept = complete_chunks(src)[k - 1][1]
            assert res.slots == kept and res.chunks_kept == k
            assert_blocks_equal(read_all(res.path), prefix(full, kept))
        try:  # without the CRC check the reader reads on or says why, and never raises anything else
            with open_log(flipped, validate_crc=False) as log:
                for _block in log.blocks():
                    pass
        except LogError as exc:
            assert "\n" not in str(exc)


def test_analyze_a_log_with_a_chunk_without_departures(tmp_path: Path) -> None:
    """A sparse channel (a departure every 2,000 slots on average) leaves chunks without departures."""
    path = tmp_path / "sparse.mcap"
    flags = ["--A", "0.5", "--channel", "geometric:p=0.0005", "--slots", "20000", "--seed", "0", "--no-noise"]
    assert main(["record", *flags, "-o", str(path), "--quiet"]) == 0
    with open_log(path) as log:
        assert any(len(b.departures) == 0 for b in log.blocks())
    assert main(["analyze", str(path)]) == 0
    from aoi_trace.analysis.report import analyze_log

    row = analyze_log(path).to_json()
    assert row["aoi_consistent"] is True and row["slots"] == 20_000


# --------------------------------------------------------------------------- not a log
@pytest.fixture(scope="module")
def rrd(tmp_path_factory: pytest.TempPathFactory) -> Path | None:
    """A Rerun recording of a sample log, by `rerun mcap convert`."""
    if not RERUN.exists():
        return None
    from test_mcap_writer import _rerun_env

    tmp = tmp_path_factory.mktemp("rrd")
    out = tmp / "d2.rrd"
    proc = subprocess.run(
        [str(RERUN), "mcap", "convert", str(SAMPLE_LOGS[-1]), "-o", str(out)],
        capture_output=True,
        text=True,
        timeout=300,
        env=_rerun_env(tmp / "home"),
    )
    assert proc.returncode == 0, proc.stderr
    return out


NOT_LOGS: dict[str, Any] = {
    "garbage": lambda: np.random.default_rng(1).integers(0, 256, 5_000, dtype=np.uint8).tobytes(),
    "empty": lambda: b"",
    "zeros": lambda: bytes(4096),
    "json": lambda: json.dumps({"slot": [0, 1, 2], "x": [0.1, 0.2, 0.3]}).encode(),
    "magic-only": lambda: b"\x89MCAP0\r\n",
    "header-then-garbage": lambda: b"\x89MCAP0\r\n" + bytes([1]) + struct.pack("<Q", 2**63) + b"junk",
}


@pytest.mark.parametrize("kind", [*NOT_LOGS, "rrd", "missing", "directory"])
def test_not_a_log_is_one_sentence(
    kind: str, tmp_path: Path, rrd: Path | None, capsys: pytest.CaptureFixture[str]
) -> None:
    if kind == "rrd":
        if rrd is None:
            pytest.skip("the rerun console script is not installed beside python")
        path = rrd
    elif kind == "missing":
        path = tmp_path / "nope.mcap"
    elif kind == "directory":
        path = tmp_path / "dir.mcap"
        path.mkdir()
    else:
        path = tmp_path / f"{kind}.mcap"
        path.write_bytes(NOT_LOGS[kind]())
    # A file that starts with the MCAP magic is an MCAP file cut short: info describes it (exit 0) and
    # --check finds it truncated (exit 1); everything else is one sentence and exit 2.
    mcap = kind in ("magic-only", "header-then-garbage")
    commands = [
        (["analyze", str(path)], 2),
        (["analyze", "--json", str(path)], 2),
        (["info", str(path)], 0 if mcap else 2),
        (["info", "--check", str(path)], 1 if mcap else 2),
        (["recover", str(path), "-o", str(tmp_path / "out.mcap")], 2),
        (["theory", "--channel", f"trace:path={path}"], 2),
    ]
    for argv, code in commands:
        assert main(argv) == code, argv
        out, err = capsys.readouterr()
        if code == 2:
            one_sentence(err)
            assert out.strip() == "", (argv, out)
            if kind == "rrd" and argv[0] in ("analyze", "info"):
                assert "it is a Rerun recording (.rrd)" in err
        else:
            assert "Traceback" not in err and "truncated" in out
    assert not (tmp_path / "out.mcap").exists() and not (tmp_path / "out.mcap.partial").exists()
    if kind in ("garbage", "rrd", "json"):  # and through the installed command
        proc = subprocess.run([CLI, "analyze", str(path)], capture_output=True, text=True, timeout=120)
        assert proc.returncode == 2
        one_sentence(proc.stderr)


# --------------------------------------------------------------------------- length fields
def _field_positions(path: Path) -> dict[str, int]:
    """Byte positions of length fields in a recorder log (its layout: docs/log-format.md §Chunks, mcap spec)."""
    data = path.read_bytes()
    pos, out = 8, {}
    while pos < len(data) - 8:
        opcode, length = struct.unpack_from("<BQ", data, pos)
        body = pos + 9
        if opcode == 0x03 and "schema-name" not in out:  # Schema: id u16, name (u32 length)
            out["schema-name"] = body + 2
            name_len = struct.unpack_from("<I", data, body + 2)[0]
            enc_len = struct.unpack_from("<I", data, body + 6 + name_len)[0]
            out["schema-data"] = body + 10 + name_len + enc_len
        elif opcode == 0x04 and "channel-topic" not in out:  # Channel: id, schema id, topic
            out["channel-topic"] = body + 4
        elif opcode == 0x0C and "metadata-map" not in out:  # Metadata: name, then the map's length
            out["metadata-map"] = body + 4 + struct.unpack_from("<I", data, body)[0]
        elif opcode == 0x0B and "statistics-map" not in out:  # Statistics: 42 bytes, then the map
            out["statistics-map"] = body + 42
        elif opcode == 0x08 and "chunk-index-map" not in out:  # ChunkIndex: 32 bytes, then the map
            out["chunk-index-map"] = body + 32
        elif opcode == 0x02:  # Footer
            out["footer-summary-start"] = body
            break
        pos = body + length
    return out


@pytest.mark.parametrize(
    "field_name",
    ["schema-name", "schema-data", "channel-topic", "metadata-map", "statistics-map", "chunk-index-map",
     "footer-summary-start", "message-in-chunk"],
)  # fmt: skip
@pytest.mark.parametrize("value", [2**32 - 1, 2**31 + 7])
def test_absurd_lengths_anywhere_are_sentences(
    logs: dict[str, Path], tmp_path: Path, field_name: str, value: int, capsys: pytest.CaptureFixture[str]
) -> None:
    """The reader's own test covers the record, chunk and index lengths; these are the others."""
    src = logs["plain"]
    data = bytearray(src.read_bytes())
    if field_name == "message-in-chunk":  # the first message of an uncompressed chunk: its record length
        with src.open("rb") as fh:
            ci = min(make_reader(fh).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
        records_at = ci.chunk_start_offset + ci.chunk_length - ci.compressed_size
        struct.pack_into("<Q", data, records_at + 1, value)
    elif field_name == "footer-summary-start":
        struct.pack_into("<Q", data, _field_positions(src)[field_name], value * 3)
    else:
        struct.pack_into("<I", data, _field_positions(src)[field_name], value)
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    commands = (
        ["analyze", str(bad)],
        ["analyze", "--no-crc", str(bad)],
        ["info", str(bad)],
        ["recover", str(bad), "-o", str(tmp_path / "o.mcap")],
    )
    for argv in commands:
        code = main(argv)
        out, err = capsys.readouterr()
        assert "Traceback" not in err and "MemoryError" not in err
        assert code in (0, 2), (argv, err)
        if code == 2:
            one_sentence(err)
        (tmp_path / "o.mcap").unlink(missing_ok=True)
    result = check(bad)  # raises nothing but a LogError, and finds the damage
    assert result.problems and all("\n" not in p for p in result.problems)


# --------------------------------------------------------------------------- crashes
RUN_FLAGS = ["--A", "0.9", "--channel", "geometric:p=0.2", "--policy", "optimal", "--seed", "11"]


def reference(tmp_path: Path, slots: int) -> Any:
    """The same run, uninterrupted, for ``slots`` slots (a longer run starts with the same slots)."""
    path = tmp_path / f"reference-{slots}.mcap"
    if not path.exists():
        assert main(["record", *RUN_FLAGS, "--slots", str(slots), "-o", str(path), "--quiet"]) == 0
    return read_all(path)


def test_sigkill_leaves_a_partial_that_recovers_to_a_prefix(tmp_path: Path) -> None:
    out = tmp_path / "killed.mcap"
    part = tmp_path / "killed.mcap.partial"
    proc = subprocess.Popen(
        [CLI, "record", *RUN_FLAGS, "--slots", "100000000", "-o", str(out), "--quiet"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    wait_for_size(part, 4_000_000, timeout=60)
    proc.kill()
    proc.wait(timeout=60)
    assert proc.returncode == -signal.SIGKILL
    assert not out.exists() and part.exists()
    assert check(part).problems[0].startswith("the file is truncated")
    fixed = tmp_path / "fixed.mcap"
    res = recover(part, fixed)
    assert res.slots > 0 and res.first_slot == 0 and not res.reencoded
    assert check(fixed).problems == []
    assert dict(mcap_python_counts(fixed))[sc.TOPIC_STATE] == res.slots
    assert_blocks_equal(read_all(fixed), reference(tmp_path, res.slots))
    # `record` refuses to overwrite the .partial until it is recovered or removed
    code = main(["record", *RUN_FLAGS, "--slots", "10", "-o", str(out), "--quiet"])
    assert code == 2 and part.exists()


def test_sigterm_log_passes_the_check_and_is_a_prefix(tmp_path: Path) -> None:
    """tests/test_record.py checks the counts after SIGINT and SIGTERM; this checks the whole log."""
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


def _limited(limit: int) -> Any:
    def preexec() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails with EFBIG instead
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    return preexec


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


def test_a_matrix_flag_past_the_integer_digit_limit_is_one_sentence(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["theory", "--A", "9" * 5000]) == 2
    err = capsys.readouterr().err
    one_sentence(err)
    assert "(5,000 characters)" in err and len(err) < 300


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


# --------------------------------------------------------------------------- the package
def test_no_eval_exec_or_pickle_on_any_input() -> None:
    pattern = re.compile(
        r"\b(eval|exec|compile)\s*\(|\bpickle\b|\bmarshal\b|\bshelve\b|\bdill\b|yaml\.load\s*\(|"
        r"allow_pickle\s*=\s*True|\b__import__\s*\(|shell\s*=\s*True"
    )
    hits = []
    for directory in PACKAGE_DIRS:
        for path in sorted((ROOT / directory).rglob("*.py")):
            for lineno, line in enumerate(path.read_text().splitlines(), start=1):
                code = line.split("#", 1)[0]
                if pattern.search(code):
                    hits.append(f"{path.relative_to(ROOT)}:{lineno}: {line.strip()}")
    assert hits == []
    assert len(list((ROOT / "aoi_trace").glob("*.py"))) > 10  # the scan saw the package


def test_served_viewer_binds_localhost_unless_told() -> None:
    if not (ROOT / "aoi_trace" / "view.py").exists():
        pytest.skip("no viewer in this tree")
    parser = build_parser()
    assert parser.parse_args(["view", "x.mcap", "--serve"]).bind == "127.0.0.1"
    assert parser.parse_args(["view", "x.mcap", "--serve", "--bind", "0.0.0.0"]).bind == "0.0.0.0"


# --------------------------------------------------------------------------- theory
@st.composite
def systems(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray, str]:
    """(A, Σ, kind): upper-triangular A, so its eigenvalues are its diagonal; Σ of any rank."""
    d = draw(st.integers(1, 3))
    kind = draw(st.sampled_from(["stable", "marginal", "unstable"]))
    top = {"stable": draw(st.floats(0.0, 0.97)), "marginal": 1.0, "unstable": draw(st.floats(1.02, 1.7))}[kind]
    eig = [top * draw(st.sampled_from([1.0, -1.0]))] + [top * draw(st.floats(-1.0, 1.0)) for _ in range(d - 1)]
    order = draw(st.permutations(range(d)))
    A = np.diag([eig[i] for i in order])
    if draw(st.booleans()):
        for i in range(d):
            for j in range(i + 1, d):
                A[i, j] = draw(st.floats(-0.5, 0.5))
    rank = draw(st.integers(0, d))
    if draw(st.booleans()):  # noise on some coordinates only
        axes = draw(st.permutations(range(d)))[:rank]
        Sigma = np.diag([1.0 if i in axes else 0.0 for i in range(d)])
    else:
        L = np.array([[draw(st.floats(-1.0, 1.0)) for _ in range(rank)] for _ in range(d)]).reshape(d, rank)
        Sigma = L @ L.T
    return A, Sigma, kind


@st.composite
def channels(draw: st.DrawFn) -> tuple[str, float | None]:
    """(spec, p) with p the parameter of the finiteness condition (geometric, negbin), else None."""
    kind = draw(st.sampled_from(["geometric", "poisson", "negbin", "uniform", "pmf"]))
    if kind == "geometric":
        p = draw(st.floats(0.05, 1.0))
        return f"geometric:p={p!r}", p
    if kind == "negbin":
        p = draw(st.floats(0.15, 1.0))
        return f"negbin:r={draw(st.floats(0.3, 4.0))!r},p={p!r}", p
    if kind == "poisson":
        return f"poisson:mean={draw(st.floats(1.0, 12.0))!r}", None
    if kind == "uniform":
        low = draw(st.integers(1, 4))
        return f"uniform:low={low},high={low + draw(st.integers(0, 15))}", None
    values = draw(st.lists(st.integers(1, 20), min_size=1, max_size=5, unique=True))
    counts = [draw(st.integers(1, 9)) for _ in values]
    weights = [c / sum(counts) for c in counts]
    weights[-1] = 1.0 - math.fsum(weights[:-1])
    return "pmf:" + ",".join(f"{v}={w!r}" for v, w in zip(values, weights, strict=True)), None


@st.composite
def policies(draw: st.DrawFn, max_wait: int) -> str:
    kind = draw(st.sampled_from(["zero-wait", "meas", "optimal", "constant", "threshold"]))
    if kind == "constant":
        return f"constant:g={draw(st.integers(0, max_wait))}"
    if kind == "threshold":
        return f"threshold:beta={draw(st.floats(0.0, 30.0))!r}"
    return kind


@settings(max_examples=200, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(system=systems(), channel=channels(), data=st.data())
def test_theory_is_finite_exactly_when_design_says(
    system: tuple[np.ndarray, np.ndarray, str], channel: tuple[str, float | None], data: st.DataObject
) -> None:
    A, Sigma, kind = system
    spec, p = channel
    rho = excited_spectral_radius(A, Sigma)
    finite = p is None or (1.0 - p) * max(1.0, rho * rho) < 1.0  # docs/theory.md §Finiteness: bounded, Poisson always
    if p is not None:
        assume(abs((1.0 - p) * rho * rho - 1.0) > 1e-3)  # the near-boundary cases: their own tests below
    max_wait = data.draw(st.integers(0, 40))
    policy = data.draw(policies(max_wait))
    event(f"{kind} A, {spec.split(':')[0]}, {'finite' if finite else 'infinite'}")
    values = {"A": json.dumps(A.tolist()), "sigma": json.dumps(Sigma.tolist()), "channel": spec}
    cfg = RunConfig.build({**values, "policy": policy, "max_wait": max_wait})
    ef = ef_delta(cfg.terms, cfg.policy.waits)
    assert cfg.terms.finite == finite and math.isfinite(ef) == finite
    ed = e_delta(cfg.channel.pmf(), cfg.policy.waits)
    assert math.isfinite(ed) and ed >= 1.0  # Δ >= Y >= 1 at departures, and grows between
    if finite:
        assert ef >= -1e-12 * max(1.0, abs(ef))
        zero = ef_delta(cfg.terms, np.zeros_like(cfg.policy.waits))
        if policy == "optimal":  # the exact optimum never loses to zero-wait (docs/theory.md §The exact optimum)
            assert ef <= zero * (1 + 1e-9) + 1e-12
        pmf = cfg.channel.pmf()
        if spec.startswith(("uniform", "pmf")):  # small supports: the paper's double sum, by matrix powers
            waits = {int(y): int(cfg.policy(np.array([y]))[0]) for y in pmf.support}
            brute = ef_delta_brute(A, Sigma, pmf.support.tolist(), pmf.prob.tolist(), waits)
            assert ef == pytest.approx(brute, rel=1e-9, abs=1e-12)
    # the command prints the same, and never a traceback
    argv = ["theory", "--A", values["A"], "--sigma", values["sigma"], "--channel", spec]
    report = _theory_json([*argv, "--policy", policy, "--max-wait", str(max_wait)])
    assert report["finite"] == finite
    assert (report["ef_delta"] is None) == (not finite)
    if finite:
        assert report["ef_delta"] == pytest.approx(ef, rel=1e-12)


def _theory_json(argv: list[str]) -> dict[str, Any]:
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main([*argv, "--json"]) == 0
    return json.loads(buf.getvalue())


def geometric_zero_wait(a: float, p: float) -> float:
    """E[f(Δ)], scalar A = a, Σ = 1, geometric(p), zero-wait, in closed form.

    f(j) = (r^j - 1)/(r - 1) with r = a²; F(m) = ((r^m - 1)/(r - 1) - m)/(r - 1); with
    φ = E[r^Y] = p r / (1 - (1-p) r): E[f(Δ)] = p (E[F(Y + Y')] - E[F(Y)]) (Theorem 1, G = 0).
    """
    r = a * a
    phi = p * r / (1.0 - (1.0 - p) * r)
    EF2 = ((phi * phi - 1.0) / (r - 1.0) - 2.0 / p) / (r - 1.0)
    EF1 = ((phi - 1.0) / (r - 1.0) - 1.0 / p) / (r - 1.0)
    return p * (EF2 - EF1)


@pytest.mark.parametrize("gap", [1e-1, 1e-2, 1e-3, 3e-4])
def test_near_the_boundary_the_theory_matches_the_closed_form(gap: float) -> None:
    """(1-p)ρ² = 1 - gap: the support grows like 1/gap; at 3e-4 it is 115,000 points (the FFT path)."""
    p = 0.2
    a = math.sqrt((1.0 - gap) / (1.0 - p))
    cfg = RunConfig.build({"A": a, "K": 0, "channel": f"geometric:p={p}", "policy": "zero-wait"})
    assert cfg.terms.finite
    assert ef_delta(cfg.terms, cfg.policy.waits) == pytest.approx(geometric_zero_wait(a, p), rel=1e-9)


def test_past_the_supported_length_a_clear_config_error() -> None:
    """(1-p)ρ² = 1 - 1e-4: 345,000 support points, past MAX_SUPPORT (channels.py): one sentence."""
    a = math.sqrt((1.0 - 1e-4) / 0.8)
    with pytest.raises(ConfigError, match="too close to the finiteness boundary"):
        RunConfig.build({"A": a, "channel": "geometric:p=0.2"})
    # on the other side of the boundary, infinite, at once
    cfg = RunConfig.build({"A": math.sqrt(1.0001 / 0.8), "channel": "geometric:p=0.2"})
    assert not cfg.terms.finite and ef_delta(cfg.terms, cfg.policy.waits) == math.inf


def test_fft_correlation_matches_the_direct_one() -> None:
    rng = np.random.default_rng(3)
    F = np.cumsum(rng.random(60_000)) ** 2  # grows like the F tables
    w = rng.random(20_000) * np.exp(-np.arange(20_000) / 3_000.0)
    direct = np.correlate(F, w, mode="valid")
    from scipy.signal import fftconvolve

    assert np.allclose(fftconvolve(F, w[::-1], mode="valid"), direct, rtol=1e-11, atol=0)
    assert np.array_equal(_correlate_valid(F[:500], w[:50]), np.correlate(F[:500], w[:50], mode="valid"))


def test_strongly_unstable_plants_over_bounded_channels_have_a_value(capsys: pytest.CaptureFixture[str]) -> None:
    """ρ = 10: r^M leaves double range for M = 200, yet zero-wait and the optimum wait little."""
    for policy in ("zero-wait", "optimal"):
        report = _theory_json(["theory", "--A", "10", "--channel", "deterministic:y=1", "--policy", policy])
        assert report["ef_delta"] == pytest.approx(1.0)  # Δ = 1 at every slot: f(1) = tr Σ
    assert main(["theory", "--A", "10", "--channel", "deterministic:y=1", "--policy", "constant:g=200"]) == 2
    one_sentence(capsys.readouterr().err)


SIM_CASES = {
    "stable-2d-singular-optimal": {
        "A": "[[0.9, 0.2], [0.0, 0.5]]", "sigma": "[[1, 0], [0, 0]]", "channel": "geometric:p=0.3",
        "policy": "optimal", "max_wait": 20,
    },
    "marginal-uniform-meas": {"A": 1.0, "channel": "uniform:low=1,high=6", "policy": "meas"},
    "unstable-geometric-zero-wait": {"A": 1.05, "channel": "geometric:p=0.8", "policy": "zero-wait"},
    "unexcited-unstable-mode-negbin": {
        "A": "[[1.5, 0, 0], [0, 0.8, 0.3], [0, 0, 0.6]]", "sigma": "[[0, 0, 0], [0, 1, 0], [0, 0, 1]]",
        "channel": "negbin:r=2,p=0.4", "policy": "threshold:beta=5",
    },
    "unstable-poisson-constant": {"A": 1.2, "channel": "poisson:mean=3", "policy": "constant:g=2"},
}  # fmt: skip


@pytest.mark.parametrize("case", list(SIM_CASES))
def test_theory_agrees_with_long_simulations(case: str) -> None:
    """400,000 slots: the time average of ||x - x̂||² within 5 batch-means standard errors of E[f(Δ)]."""
    cfg = RunConfig.build(SIM_CASES[case])
    theory = ef_delta(cfg.terms, cfg.policy.waits)
    assert math.isfinite(theory)
    sq = np.concatenate(
        [np.sum((b.x - b.x_hat) ** 2, axis=1) for b in simulate(cfg, slots=400_000, seed=2019, record_noise=False)]
    )
    batches = sq[: sq.size // 50 * 50].reshape(50, -1).mean(axis=1)
    se = batches.std(ddof=1) / math.sqrt(batches.size)
    assert abs(sq.mean() - theory) < 5 * se, (sq.mean(), theory, se)
    assert se < 0.05 * theory  # the comparison has teeth


def test_singular_sigma_decides_finiteness_by_the_excited_modes() -> None:
    """(1-p) ρ(A)² = 1.52 > 1 for A = diag(1.3, 0.2), p = 0.1; what the noise excites decides."""
    A2 = "[[1.3, 0], [0, 0.2]]"
    none = _theory_json(["theory", "--A", "1.3", "--sigma", "0", "--channel", "geometric:p=0.1"])
    assert none["finite"] and none["ef_delta"] == 0.0  # no noise, no error
    stable = _theory_json(["theory", "--A", A2, "--sigma", "[[0, 0], [0, 1]]", "--channel", "geometric:p=0.1"])
    scalar = _theory_json(["theory", "--A", "0.2", "--channel", "geometric:p=0.1"])
    assert stable["finite"] and stable["rho_excited"] == pytest.approx(0.2)
    assert stable["ef_delta"] == pytest.approx(scalar["ef_delta"], rel=1e-12)  # only the 0.2 mode is excited
    both = _theory_json(["theory", "--A", A2, "--sigma", "[[1, 1], [1, 1]]", "--channel", "geometric:p=0.1"])
    assert not both["finite"] and both["ef_delta"] is None
