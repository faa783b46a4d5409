"""`aoi-trace policy`: its help and its bad counts."""

from __future__ import annotations

import pytest

from aoi_trace.commands.cli import main


def test_policy_help_names_both_roundings(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        main(["policy", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "ceil(B-y), 0), the ceiling" in text and "floor(max(β-y, 0)), the floor" in text
    assert "threshold:beta=β is MEAS with the ceiling" in text


# --------------------------------------------------------------------------- 8. small ones
@pytest.mark.parametrize("value", ["0", "-3"])
def test_policy_count_below_one_is_exit_2(capsys: pytest.CaptureFixture[str], value: str) -> None:
    with pytest.raises(SystemExit) as info:
        main(["policy", "--count", value])
    assert info.value.code == 2
    out, err = capsys.readouterr()
    assert out == "" and err == f"aoi-trace: error: argument --count: must be >= 1, got '{value}'\n"
