"""Arguments of every command: counts, matrices and argparse's errors are one sentence, exit 2."""

from __future__ import annotations

import pytest
from logs import one_sentence

from aoi_trace.commands.cli import main
from aoi_trace.commands.parser import build_parser


def test_a_matrix_flag_past_the_integer_digit_limit_is_one_sentence(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["theory", "--A", "9" * 5000]) == 2
    err = capsys.readouterr().err
    one_sentence(err)
    assert "(5,000 characters)" in err and len(err) < 300


@pytest.mark.parametrize(("text", "value"), [("1e6", 1_000_000), ("1_000_000", 1_000_000), ("2E3", 2000), ("7", 7)])
def test_counts_take_underscores_and_powers_of_ten(text: str, value: int) -> None:
    assert build_parser().parse_args(["record", "-o", "x.mcap", "--slots", text]).slots == value
    assert build_parser().parse_args(["policy", "--count", text]).count == value


@pytest.mark.parametrize("text", ["1.5e3", "2.5", "1e-3", "1__0", "_1", "ten", "1e999"])
def test_counts_refuse_what_is_not_a_whole_number_in_one_sentence(
    capsys: pytest.CaptureFixture[str], text: str
) -> None:
    with pytest.raises(SystemExit) as info:
        main(["record", "-o", "x.mcap", "--slots", text])
    assert info.value.code == 2
    err = capsys.readouterr().err
    want = f"must be a whole number such as 1000000, 1_000_000 or 1e6, got {text!r}"
    assert err == f"aoi-trace: error: argument --slots: {want}\n"


@pytest.mark.parametrize(
    "argv",
    [["record"], ["theory", "--bogus"], ["nonsense"], ["figure"], ["record", "-o", "x.mcap", "--compression", "xz"]],
)
def test_argparse_errors_are_one_sentence_without_the_usage_block(
    capsys: pytest.CaptureFixture[str], argv: list[str]
) -> None:
    with pytest.raises(SystemExit) as info:
        main(argv)
    err = capsys.readouterr().err
    assert info.value.code == 2 and err.startswith("aoi-trace: error: ") and err.count("\n") == 1, err
    assert "usage:" not in err
