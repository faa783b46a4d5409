"""``view`` and ``replay`` read a log whose chunk fails its CRC check only with ``--no-crc``, as they suggest.

The damaged log is a fresh uncompressed record with one byte flipped inside a /plant/noise payload
(the low byte of a float64): the records still parse, only the chunk's CRC no longer matches.
"""

from __future__ import annotations

import struct
from pathlib import Path

import pytest

from aoi_trace.commands.cli import main

MAGIC = b"\x89MCAP0\r\n"
OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 0x04, 0x05, 0x06


def records(buf: bytes, pos: int, end: int) -> list[tuple[int, int, int]]:
    """(opcode, body start, body end) of the MCAP records in buf[pos:end]."""
    out = []
    while pos + 9 <= end:
        op, length = buf[pos], struct.unpack_from("<Q", buf, pos + 1)[0]
        if op == 0 or pos + 9 + length > end:
            break
        out.append((op, pos + 9, pos + 9 + length))
        pos += 9 + length
    return out


def topic_of(buf: bytes, start: int) -> tuple[int, str]:
    channel_id = struct.unpack_from("<H", buf, start)[0]
    n = struct.unpack_from("<I", buf, start + 4)[0]
    return channel_id, buf[start + 8 : start + 8 + n].decode()


def flip_a_noise_byte(log: Path, damaged: Path) -> None:
    buf = bytearray(log.read_bytes())
    assert buf.startswith(MAGIC)
    top = records(buf, len(MAGIC), len(buf))
    channels = dict(topic_of(buf, s) for op, s, _ in top if op == OP_CHANNEL)
    noise = {cid for cid, topic in channels.items() if topic == "/plant/noise"}
    start, end = next((s, e) for op, s, e in top if op == OP_CHUNK)
    n = struct.unpack_from("<I", buf, start + 28)[0]  # after start, end, size (u64) and crc (u32): compression
    assert buf[start + 32 : start + 32 + n] == b""  # uncompressed
    inner = start + 32 + n + 8  # past the records' length
    channels.update(topic_of(buf, s) for op, s, _ in records(buf, inner, end) if op == OP_CHANNEL)
    noise |= {cid for cid, topic in channels.items() if topic == "/plant/noise"}
    body_end = next(
        e for op, s, e in records(buf, inner, end) if op == OP_MESSAGE and struct.unpack_from("<H", buf, s)[0] in noise
    )
    buf[body_end - 8] ^= 0x01  # the low byte of the message's last float64
    damaged.write_bytes(bytes(buf))


@pytest.fixture(scope="module")
def damaged(tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp = tmp_path_factory.mktemp("crc")
    log = tmp / "log.mcap"
    assert main(["record", "--slots", "3000", "--compression", "none", "-o", str(log), "--quiet"]) == 0
    flip_a_noise_byte(log, tmp / "damaged.mcap")
    return tmp / "damaged.mcap"


def test_the_damaged_log_fails_only_its_crc(damaged: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["analyze", str(damaged)]) == 2
    assert "fails its CRC check" in capsys.readouterr().err
    assert main(["analyze", str(damaged), "--no-crc"]) == 0


@pytest.mark.parametrize("command", ["view", "replay"])
def test_without_no_crc_it_fails_and_suggests_it(
    damaged: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], command: str
) -> None:
    out = tmp_path / ("x.rrd" if command == "view" else "out.mcap")
    argv = [command, str(damaged), "--save" if command == "view" else "-o", str(out)]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "fails its CRC check" in err and "--no-crc" in err
    assert not out.exists()


def test_view_no_crc_saves_the_recording_with_a_warning(
    damaged: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "x.rrd"
    assert main(["view", str(damaged), "--no-crc", "--save", str(out)]) == 0
    err = capsys.readouterr().err
    assert out.stat().st_size > 0
    assert [line for line in err.splitlines() if "--no-crc" in line][0].startswith("aoi-trace: warning: ")


def test_replay_no_crc_writes_a_valid_log_with_a_warning(
    damaged: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out.mcap"
    assert main(["replay", str(damaged), "--no-crc", "-o", str(out), "--quiet"]) == 0
    err = capsys.readouterr().err
    assert [line for line in err.splitlines() if "--no-crc" in line][0].startswith("aoi-trace: warning: ")
    assert main(["info", "--check", str(out)]) == 0  # the replay is a sound log of its own
    assert main(["analyze", str(out), "--json"]) == 0
    assert '"slots": 3000' in capsys.readouterr().out
