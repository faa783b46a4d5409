"""The record layer (recorders/mcaplog/records.py): absurd length fields anywhere are sentences, never a MemoryError."""

from __future__ import annotations

import struct
from pathlib import Path

import pytest
from logs import (
    one_sentence,
)
from mcap.reader import make_reader

from aoi_trace.commands.cli import main
from aoi_trace.recorders.mcaplog.doctor import check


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
