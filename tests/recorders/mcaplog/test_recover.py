"""`recover` (recorders/mcaplog/recover.py): logs cut, damaged or killed become valid logs of their complete chunks,
a prefix of the intact run that independent readers open."""

from __future__ import annotations

import hashlib
import json
import re
import signal
import struct
import subprocess
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from conftest import wait_for_size
from logs import (
    CLI,
    JS_DIR,
    RERUN,
    RUN_FLAGS,
    SLOT_NS,
    assert_blocks_equal,
    chunk_table,
    complete_chunks,
    data_end,
    json_config,
    node_reader_ready,
    one_sentence,
    prefix,
    read_all,
    reference,
    rerun_env,
    sim_blocks,
    summary_of,
    write_other,
)
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType
from mcap_protobuf.decoder import DecoderFactory

from aoi_trace.commands.cli import main
from aoi_trace.errors import LogError
from aoi_trace.recorders.mcaplog import schema as sc
from aoi_trace.recorders.mcaplog.doctor import RECOVERY_METADATA_NAME, check, describe, recover
from aoi_trace.simulator import concat_blocks


def patched(src: Path, dst: Path, at: int, value: bytes) -> Path:
    data = bytearray(src.read_bytes())
    data[at : at + len(value)] = value
    dst.write_bytes(bytes(data))
    return dst


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


# --------------------------------------------------------------------------- --check, damage
def _chunk_crc(small: Path, tmp: Path) -> tuple[Path, str]:
    start = chunk_table(small)[5][0]
    stored = struct.unpack_from("<I", small.read_bytes(), start + 9 + 24)[0]
    return patched(small, tmp, start + 9 + 24, struct.pack("<I", stored ^ 1)), (
        rf"^chunk 5 \(at byte {start}\) fails its CRC check"
    )


# --------------------------------------------------------------------------- recover
def test_recover_keeps_the_chunks_before_a_bad_one(small: Path, tmp_path: Path, capsys) -> None:
    bad, _ = _chunk_crc(small, tmp_path / "bad.mcap")
    before = digest(bad)
    out = tmp_path / "fixed.mcap"
    assert main(["recover", str(bad), "-o", str(out)]) == 0
    text = capsys.readouterr().out
    table = chunk_table(small)
    kept = table[4][2]  # the slots of chunks 0..4
    assert text.startswith(f"recovered {kept:,} slots (0 .. {kept - 1:,}) in 5 of {len(table)} chunks")
    assert re.search(r"dropped: chunk 5 \(at byte \d+\) fails its CRC check", text)
    assert f"dropped: the {len(table) - 6} chunks after it" in text and "still in the input" in text
    assert digest(bad) == before and not (tmp_path / "fixed.mcap.partial").exists()
    assert check(out).problems == []
    assert_blocks_equal(read_all(out), prefix(read_all(small), kept))
    info = describe(out)
    assert info["metadata"] == [sc.CONFIG_METADATA_NAME, RECOVERY_METADATA_NAME]
    assert info["recovery"]["chunks_kept"] == 5 and info["recovery"]["source"] == "bad.mcap"
    assert info["config"] == describe(small)["config"]  # the configuration is kept as it was


def test_recover_of_a_sound_log_keeps_everything(small: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "same.mcap"
    assert main(["recover", "--json", str(small), "-o", str(out)]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["dropped"] == [] and res["slots"] == 3_000 and not res["reencoded"]
    assert res["chunks_kept"] == res["chunks_found"] == len(chunk_table(small))
    assert_blocks_equal(read_all(out), read_all(small))
    # the chunks and their indexes are copied byte for byte
    src, dst = small.read_bytes(), out.read_bytes()
    for (a0, _, _), (b0, _, _) in zip(chunk_table(small), chunk_table(out), strict=True):
        ci_a = next(c for c in summary_of(small).chunk_indexes if c.chunk_start_offset == a0)
        n = ci_a.chunk_length + ci_a.message_index_length
        assert src[a0 : a0 + n] == dst[b0 : b0 + n]


def test_recover_refuses_its_input_and_existing_outputs(small: Path, tmp_path: Path, capsys) -> None:
    copy = tmp_path / "run.mcap"
    copy.write_bytes(small.read_bytes())
    assert main(["recover", str(copy), "-o", str(copy)]) == 2
    assert "is the input; recover never modifies its input" in capsys.readouterr().err
    other = tmp_path / "other.mcap"
    other.write_bytes(b"keep me")
    assert main(["recover", str(copy), "-o", str(other)]) == 2
    assert "already exists; use --force" in capsys.readouterr().err
    assert other.read_bytes() == b"keep me"
    assert main(["recover", str(copy), "-o", str(tmp_path / "no" / "x.mcap")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_recover_a_partial_into_its_own_name(small: Path, tmp_path: Path) -> None:
    """`recover run.mcap.partial -o run.mcap`: the output's temporary name must not be the input."""
    data = small.read_bytes()
    part = tmp_path / "run.mcap.partial"
    part.write_bytes(data[: chunk_table(small)[10][1] + 3])
    before = digest(part)
    res = recover(part, tmp_path / "run.mcap")
    assert res.slots == chunk_table(small)[10][2] and digest(part) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.mcap", "run.mcap.partial"]


def test_recover_with_nothing_to_keep(small: Path, tmp_path: Path, capsys) -> None:
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(small.read_bytes()[: chunk_table(small)[0][1] - 10])
    assert main(["recover", str(cut), "-o", str(tmp_path / "x.mcap")]) == 2
    err = capsys.readouterr().err
    assert "holds no complete chunk that can be recovered" in err and err.count("\n") == 1
    assert not (tmp_path / "x.mcap").exists() and not (tmp_path / "x.mcap.partial").exists()


def test_recover_stops_at_a_chunk_missing_in_the_middle(small: Path, tmp_path: Path) -> None:
    """A chunk whose opcode became a private one (0x81) is skipped by every walker: a gap in the slots."""
    table = chunk_table(small)
    gone = patched(small, tmp_path / "gone.mcap", table[12][0], bytes([0x81]))
    res = recover(gone, tmp_path / "fixed.mcap")
    assert res.slots == table[11][2] and res.chunks_kept == 12
    assert re.search(r"starts at slot [\d,]+, not at slot [\d,]+ after the chunk before it", res.dropped[0])
    assert check(res.path).problems == []
    assert any("/plant/state has no message for slot" in p for p in check(gone).problems)


def test_recover_reencodes_when_another_writers_chunks_split_slots(tmp_path: Path) -> None:
    full = concat_blocks(list(sim_blocks(2, True, 1_500, 1_500)))
    src = write_other(
        tmp_path / "other.mcap", full, compression=CompressionType.ZSTD, chunk_size=4096, config=json_config(2, 1_500)
    )
    data = src.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    res = recover(cut, tmp_path / "fixed.mcap")
    assert res.reencoded and 0 < res.slots < 1_500
    assert "re-encoded" in res.dropped[-1]
    assert check(res.path).problems == []
    assert_blocks_equal(read_all(res.path), prefix(full, res.slots))
    # this writer puts the configuration after its messages: the cut took it, and the output says none
    assert describe(cut)["config"] is None and describe(res.path)["config"] == {}


def test_recover_unchunked_log(tmp_path: Path) -> None:
    full = concat_blocks(list(sim_blocks(1, False, 800, 800)))
    src = write_other(tmp_path / "flat.mcap", full, chunked=False, config=json_config(1, 800))
    data = src.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    res = recover(cut, tmp_path / "fixed.mcap")
    assert 0 < res.slots < 800 and not res.reencoded
    # the messages are copied as they are: only this writer's sequence numbers break the contract
    problems = check(res.path).problems
    assert problems and all("sequence number" in p for p in problems), problems
    got = read_all(res.path)
    want = prefix(full, res.slots)
    assert np.array_equal(got.x, want.x) and np.array_equal(got.aoi, want.aoi)


def test_a_broken_record_length_in_a_finished_file(small: Path, tmp_path: Path) -> None:
    """The walk cannot go past a record whose length is absurd: check says where, recover keeps what is before."""
    table = chunk_table(small)
    bad = patched(small, tmp_path / "walk.mcap", table[15][0] + 1, struct.pack("<Q", 10**12))
    problems = check(bad).problems
    assert problems == [
        f"the file is damaged: the record at byte {table[15][0]} claims 1000000000000 bytes, past the end of the "
        f"file at byte {bad.stat().st_size}; the records from byte {table[15][0]} on cannot be walked"
    ]
    res = recover(bad, tmp_path / "fixed.mcap")
    assert res.slots == table[14][2] and "damaged records" in res.dropped[0]
    assert_blocks_equal(read_all(res.path), prefix(read_all(small), res.slots))


def expected_slots(path: Path, cut: int) -> int:
    """Slots a cut at ``cut`` leaves recoverable: those of the chunks whose record is whole."""
    done = [slots for end, slots in complete_chunks(path) if end <= cut]
    return max(done, default=0)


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




# --------------------------------------------------------------------------- cuts
def test_cut_anywhere_analyze_recovers_or_says_why(
    logs: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """95 evenly spaced cuts over two logs, and their first chunk ends: analyze and recover agree with the
    chunks the mcap package sees whole.

    The sample log is two chunks and its summary: a cut's outcome depends only on the record it falls
    in, so 15 cuts (8 in the first chunk, 6 in the second, the last byte in the summary) and the two
    chunk ends cover it; the small log (66 chunks of 8 KiB, their message indexes between) takes 80,
    about 4.5 kB apart, less than a chunk and its indexes (5.3 kB): a cut in every chunk's span, about
    half of them in the message indexes, and every number of whole chunks, 0 to 66, is an outcome."""
    cut = tmp_path / "cut.mcap"
    fixed = tmp_path / "fixed.mcap"
    cases = 0
    for name, count in (("sample", 15), ("small", 80)):
        src = logs[name]
        data = src.read_bytes()
        full = read_all(src)
        data_ends = data_end(src)
        positions = sorted(set(np.linspace(0, len(data) - 1, count).astype(int).tolist()))
        positions += [end for end, _ in complete_chunks(src)[:3]]  # right after whole chunk records
        outcomes = set()
        for i, at in enumerate(positions):
            cut.write_bytes(data[:at])
            want = expected_slots(src, at) if at < data_ends else int(full.slot.size)
            outcomes.add(want)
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
            if i % 2 == 0:  # the full check on half of them (it reads every chunk twice)
                assert check(fixed).problems == [], (name, at)
            cases += 1
        assert outcomes == {0, *(slots for _, slots in complete_chunks(src))}, name  # every prefix of whole chunks
    assert cases > 80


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


def test_recovered_logs_open_in_three_independent_readers(logs: dict[str, Path], tmp_path: Path) -> None:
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
    node = node_reader_ready()
    env = rerun_env(tmp_path / "home")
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


def test_sigkill_leaves_a_partial_that_recovers_to_a_prefix(tmp_path: Path) -> None:
    out = tmp_path / "killed.mcap"
    part = tmp_path / "killed.mcap.partial"
    proc = subprocess.Popen(
        [CLI, "record", *RUN_FLAGS, "--slots", "100000000", "-o", str(out), "--quiet"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    wait_for_size(part, 2_000_000, timeout=60)  # two chunks or so: whole ones to recover, the run still going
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
