"""`info --check` (recorders/mcaplog/check.py): sound logs pass, and each kind of damage is found and named."""

from __future__ import annotations

import json
import re
import struct
from pathlib import Path
from typing import Any

import pytest
from logs import (
    SAMPLE_LOGS,
    SLOT_NS,
    chunk_table,
    json_config,
    sim_blocks,
    small_chunk_log,
    summary_of,
    write_other,
)
from mcap.opcode import Opcode

from aoi_trace.commands.cli import main
from aoi_trace.recorders.mcaplog import schema as sc
from aoi_trace.recorders.mcaplog.doctor import check
from aoi_trace.recorders.mcaplog.walk import LogFile, scan_file
from aoi_trace.simulator import concat_blocks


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
