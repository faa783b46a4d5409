"""`aoi-trace info`, `info --check` and `recover` (issue 8): what they report, each kind of damage
`--check` must find, and what `recover` keeps.

The reference for every count and position is the mcap package's own reader of the intact file
(its summary and its decoded messages), not this package's reader; damaged files are made by
patching single fields at positions found with it.
"""

from __future__ import annotations

import hashlib
import json
import re
import struct
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from logs import (
    SAMPLE_LOGS,
    SLOT_NS,
    assert_blocks_equal,
    json_config,
    prefix,
    read_all,
    sim_blocks,
    small_chunk_log,
    write_other,
)
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.writer import CompressionType

from aoi_trace.commands.cli import main
from aoi_trace.recorders.mcaplog import schema as sc
from aoi_trace.recorders.mcaplog.doctor import RECOVERY_METADATA_NAME, check, describe, recover
from aoi_trace.recorders.mcaplog.walk import LogFile, scan_file
from aoi_trace.simulator import concat_blocks


def summary_of(path: Path) -> Any:
    with path.open("rb") as fh:
        s = make_reader(fh).get_summary()
    assert s is not None
    return s


def chunk_table(path: Path) -> list[tuple[int, int, int]]:
    """(start offset, end of the Chunk record, slots up to and including it) per chunk, by mcap."""
    s = summary_of(path)
    return [
        (ci.chunk_start_offset, ci.chunk_start_offset + ci.chunk_length, ci.message_end_time // SLOT_NS + 1)
        for ci in sorted(s.chunk_indexes, key=lambda c: c.chunk_start_offset)
    ]


def records(path: Path) -> Any:
    """Where the summary records, DataEnd and Footer are (this package's record walk)."""
    f = LogFile(path)
    try:
        return scan_file(f)
    finally:
        f.close()


def patched(src: Path, dst: Path, at: int, value: bytes) -> Path:
    data = bytearray(src.read_bytes())
    data[at : at + len(value)] = value
    dst.write_bytes(bytes(data))
    return dst


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def small(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A recorder log of 3,000 slots in 8 KiB chunks (dozens of chunks)."""
    return small_chunk_log(tmp_path_factory.mktemp("small") / "small.mcap", slots=3_000)


# --------------------------------------------------------------------------- info
@pytest.mark.parametrize("sample", SAMPLE_LOGS, ids=lambda p: p.name)
def test_info_agrees_with_the_mcap_packages_summary(sample: Path) -> None:
    info = describe(sample)
    s = summary_of(sample)
    counts = {s.channels[cid].topic: n for cid, n in s.statistics.channel_message_counts.items()}
    with sample.open("rb") as fh:
        (meta,) = [m for m in make_reader(fh).iter_metadata() if m.name == sc.CONFIG_METADATA_NAME]
    config = {k: json.loads(v) for k, v in meta.metadata.items()}
    assert info["finished"] and info["damage"] is None and info["error"] is None
    assert info["slots"] == counts[sc.TOPIC_STATE] == config["slots"]
    assert info["first_slot"] == s.statistics.message_start_time // SLOT_NS == 0
    assert info["packets"] == counts[sc.TOPIC_DEPARTURE] and info["samples"] == counts[sc.TOPIC_SAMPLE]
    assert info["duration_s"] == pytest.approx(info["slots"] * config["slot_ns"] / 1e9)
    assert {t["topic"]: t["messages"] for t in info["topics"]} == counts
    assert all(t["message_encoding"] == "protobuf" and t["schema"].startswith("aoi_trace.") for t in info["topics"])
    assert info["chunks"]["count"] == len(s.chunk_indexes)
    assert info["chunks"]["compression"] == {"zstd": len(s.chunk_indexes)}
    assert info["chunks"]["compressed_bytes"] == sum(ci.compressed_size for ci in s.chunk_indexes)
    assert info["chunks"]["uncompressed_bytes"] == sum(ci.uncompressed_size for ci in s.chunk_indexes)
    assert info["config"] == config and info["metadata"] == [sc.CONFIG_METADATA_NAME]
    assert info["d"] == len(config["A"]) and info["bytes"] == sample.stat().st_size


def test_info_command_text_and_json(capsys: pytest.CaptureFixture[str]) -> None:
    sample = SAMPLE_LOGS[0]
    assert main(["info", str(sample)]) == 0
    out = capsys.readouterr().out
    assert "finished (summary and footer)" in out
    assert re.search(r"slots\s+6,000 \(0 \.\. 5,999\), 6 s at 1 ms per slot", out)
    assert re.search(r"/plant/state\s+6,000\s+protobuf\s+aoi_trace\.PlantState", out)
    assert not re.search(r"^\s+check\s", out, re.M)  # no check line unless asked (the path may hold "check")
    assert main(["info", "--check", str(sample)]) == 0
    assert re.search(r"^\s+check\s+sound: no problems found$", capsys.readouterr().out, re.M)
    assert main(["info", "--json", "--check", str(sample), str(SAMPLE_LOGS[1])]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["path"] for r in rows] == [str(sample), str(SAMPLE_LOGS[1])]
    assert all(r["problems"] == [] for r in rows)


def test_info_of_a_truncated_log_counts_what_is_there(small: Path, tmp_path: Path) -> None:
    data = small.read_bytes()
    table = chunk_table(small)
    start, end, _ = table[20]
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: end + 5])  # chunk 20 complete, its message indexes torn
    info = describe(cut)
    assert not info["finished"] and "claims" in info["damage"] or "ends" in info["damage"]
    assert info["slots"] == table[20][2]
    state = next(t for t in info["topics"] if t["topic"] == sc.TOPIC_STATE)
    assert state["messages"] == table[20][2]  # the torn chunk's messages are counted by walking it
    assert any("truncated" in w for w in info["warnings"])


# --------------------------------------------------------------------------- --check, sound logs
@pytest.mark.parametrize("sample", SAMPLE_LOGS, ids=lambda p: p.name)
def test_check_passes_the_sample_logs(sample: Path) -> None:
    result = check(sample)
    assert result.problems == [] and result.ok


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_check_passes_recorder_logs_of_every_compression(tmp_path: Path, compression: str) -> None:
    path = small_chunk_log(tmp_path / "c.mcap", d=2, slots=1_500, compression=compression)
    assert check(path).problems == []


def test_check_follows_the_contract_for_another_writer(tmp_path: Path) -> None:
    """A JSON log by the mcap Writer: the container is sound; its sequence numbers are not the slots."""
    full = concat_blocks(list(sim_blocks(1, True, 1_000, 1_000)))
    path = write_other(tmp_path / "json.mcap", full, encoding="json", config=json_config(1, 1_000))
    problems = check(path).problems
    assert problems and all("sequence number" in p for p in problems), problems
    assert any(p.startswith("the topic contract: /plant/state: 999 messages have a sequence number") for p in problems)


# --------------------------------------------------------------------------- --check, damage
def _chunk_crc(small: Path, tmp: Path) -> tuple[Path, str]:
    start = chunk_table(small)[5][0]
    stored = struct.unpack_from("<I", small.read_bytes(), start + 9 + 24)[0]
    return patched(small, tmp, start + 9 + 24, struct.pack("<I", stored ^ 1)), (
        rf"^chunk 5 \(at byte {start}\) fails its CRC check"
    )


def _statistics(small: Path, tmp: Path) -> tuple[Path, str]:
    (_, at, _) = next(r for r in records(small).summary if r[0] == Opcode.STATISTICS)
    count = summary_of(small).statistics.message_count
    return patched(small, tmp, at + 9, struct.pack("<Q", count + 1)), (
        rf"^the statistics give message_count = {count + 1}, but the file has {count}$"
    )


def _chunk_index(small: Path, tmp: Path) -> tuple[Path, str]:
    (_, at, length) = [r for r in records(small).summary if r[0] == Opcode.CHUNK_INDEX][3]
    # compressed_size is the second-to-last field (8 bytes before uncompressed_size)
    ci = sorted(summary_of(small).chunk_indexes, key=lambda c: c.chunk_start_offset)[3]
    return patched(small, tmp, at + 9 + length - 16, struct.pack("<Q", ci.compressed_size + 7)), (
        rf"^the chunk index of chunk 3 \(at byte {ci.chunk_start_offset}\) is wrong about its compressed_size$"
    )


def _summary_crc(small: Path, tmp: Path) -> tuple[Path, str]:
    at = records(small).footer_offset + 9 + 16
    stored = struct.unpack_from("<I", small.read_bytes(), at)[0]
    return patched(small, tmp, at, struct.pack("<I", stored ^ 0xFF)), r"^the summary fails its CRC check"


def _data_crc(small: Path, tmp: Path) -> tuple[Path, str]:
    at = records(small).data_end_offset + 9
    stored = struct.unpack_from("<I", small.read_bytes(), at)[0]
    return patched(small, tmp, at, struct.pack("<I", stored ^ 0xFF)), r"^the data section fails its CRC check"


def _message_index(small: Path, tmp: Path) -> tuple[Path, str]:
    chunk = records(small).chunks[7]
    pos, count = chunk.message_indexes[1]  # /plant/state: (log_time, offset) pairs
    log_time = struct.unpack_from("<Q", small.read_bytes(), pos + 16 * (count - 1))[0]
    return patched(small, tmp, pos + 16 * (count - 1), struct.pack("<Q", log_time + 1)), (
        rf"^the message indexes of chunk 7 \(at byte {chunk.offset}\) do not match its messages: the index of "
        r"channel 1 gives log times"
    )


def _chunk_times(small: Path, tmp: Path) -> tuple[Path, str]:
    start = chunk_table(small)[9][0]
    t = struct.unpack_from("<Q", small.read_bytes(), start + 9)[0]
    return patched(small, tmp, start + 9, struct.pack("<Q", t + SLOT_NS)), (
        rf"^chunk 9 \(at byte {start}\) states the log times {t + SLOT_NS}\.\."
    )


def _summary_offset(small: Path, tmp: Path) -> tuple[Path, str]:
    (_, at, _) = next(r for r in records(small).summary if r[0] == Opcode.SUMMARY_OFFSET)
    length = struct.unpack_from("<Q", small.read_bytes(), at + 9 + 9)[0]
    return patched(small, tmp, at + 9 + 9, struct.pack("<Q", length - 1)), (
        r"^the summary offset of the Schema group .* does not match"
    )


def _metadata_index(small: Path, tmp: Path) -> tuple[Path, str]:
    (_, at, _) = next(r for r in records(small).summary if r[0] == Opcode.METADATA_INDEX)
    offset = struct.unpack_from("<Q", small.read_bytes(), at + 9)[0]
    return patched(small, tmp, at + 9, struct.pack("<Q", offset + 1)), (
        r"^the metadata index of 'aoi_trace.config' does not point at its Metadata record$"
    )


def _truncated(small: Path, tmp: Path) -> tuple[Path, str]:
    data = small.read_bytes()
    tmp.write_bytes(data[: len(data) // 2])
    return tmp, r"^the file is truncated: .*aoi-trace recover rebuilds"


def _log_time(small: Path, tmp: Path) -> tuple[Path, str]:
    full = concat_blocks(list(sim_blocks(1, True, 600, 600)))

    def edit(messages: list[tuple[str, int, int, dict[str, Any]]]) -> None:
        i = next(i for i, m in enumerate(messages) if m[0] == sc.TOPIC_ESTIMATE and m[3]["slot"] == 300)
        topic, t, p, fields = messages[i]
        messages[i] = (topic, t + 1, p, fields)

    write_other(tmp, full, edit=edit, config=json_config(1, 600))
    return tmp, r"^the topic contract: /estimator/estimate: 1 message has a log time that is not slot × 1,000,000 ns"


def _order(small: Path, tmp: Path) -> tuple[Path, str]:
    full = concat_blocks(list(sim_blocks(1, True, 600, 600)))
    write_other(tmp, full, shuffle=17, config=json_config(1, 600))
    return tmp, r"^/plant/state: \d+ messages are older than the message before them on their channel"


def _missing_slot(small: Path, tmp: Path) -> tuple[Path, str]:
    full = concat_blocks(list(sim_blocks(1, True, 600, 600)))

    def edit(messages: list[tuple[str, int, int, dict[str, Any]]]) -> None:
        del messages[next(i for i, m in enumerate(messages) if m[0] == sc.TOPIC_NOISE and m[3]["slot"] == 77)]

    write_other(tmp, full, edit=edit, config=json_config(1, 600))
    return tmp, r"^the topic contract: /plant/noise has no message for slot 77 \(the first bad slot\)$"


DAMAGE = {
    "chunk-crc": _chunk_crc,
    "statistics": _statistics,
    "chunk-index": _chunk_index,
    "summary-crc": _summary_crc,
    "data-crc": _data_crc,
    "message-index": _message_index,
    "chunk-times": _chunk_times,
    "summary-offset": _summary_offset,
    "metadata-index": _metadata_index,
    "truncated": _truncated,
    "log-time": _log_time,
    "order": _order,
    "missing-slot": _missing_slot,
}


@pytest.mark.parametrize("kind", list(DAMAGE))
def test_check_finds_each_kind_of_damage(small: Path, tmp_path: Path, kind: str) -> None:
    path, pattern = DAMAGE[kind](small, tmp_path / f"{kind}.mcap")
    problems = check(path).problems
    assert any(re.search(pattern, p) for p in problems), problems
    assert all("\n" not in p for p in problems)


def test_check_command_exits_1_and_lists_the_problems(small: Path, tmp_path: Path, capsys) -> None:
    path, _ = _chunk_crc(small, tmp_path / "crc.mcap")
    assert main(["info", "--check", str(path)]) == 1
    out = capsys.readouterr().out
    assert re.search(r"check\s+2 problem\(s\):\n    - chunk 5 \(at byte \d+\) fails its CRC check", out), out
    assert "    - the data section fails its CRC check" in out
    assert main(["info", str(path)]) == 0  # without --check, info describes it
    capsys.readouterr()
    assert main(["info", "--check", "--json", str(small)]) == 0
    assert json.loads(capsys.readouterr().out)["problems"] == []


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
