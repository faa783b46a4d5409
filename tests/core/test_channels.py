"""Channel and policy specs: a key given twice is refused in one sentence (exit 2), not settled by the last one."""

from __future__ import annotations

import pytest

from aoi_trace.channels import parse_channel
from aoi_trace.commands.cli import main
from aoi_trace.config import RunConfig
from aoi_trace.errors import ConfigError
from aoi_trace.policies import parse_policy

TWICE_CHANNELS = [
    ("geometric:p=0.2,p=0.3", "p is given twice"),
    ("negbin:r=2,p=0.5,r=3", "r is given twice"),
    ("uniform:low=1,high=4,high=6", "high is given twice"),
    ("pmf:1=0.2,1=0.8", "1 is given twice"),
    ("pmf:1=0.5,01=0.5", "the value 1 is given twice"),
    ("iid:geometric:p=0.1,p=0.2", "p is given twice"),
]


@pytest.mark.parametrize(("spec", "why"), TWICE_CHANNELS)
def test_a_channel_key_given_twice_is_refused(spec: str, why: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(ConfigError, match=why):
        parse_channel(spec)
    assert main(["theory", "--channel", spec]) == 2
    out, err = capsys.readouterr()
    assert out == "" and err.startswith("aoi-trace: error: ") and err.count("\n") == 1 and why in err


@pytest.mark.parametrize(
    ("spec", "key"), [("constant:g=1,g=2", "g"), ("threshold:beta=1,beta=2", "beta"), ("table:0=1,0=2", None)]
)
def test_a_policy_key_given_twice_is_refused(spec: str, key: str | None, capsys: pytest.CaptureFixture[str]) -> None:
    cfg = RunConfig.build({"A": 1.0, "channel": "geometric:p=0.3"})
    with pytest.raises(ConfigError, match=f"{key} is given twice" if key else "listed once"):
        parse_policy(spec, cfg.terms, cfg.channel.pmf())
    assert main(["theory", "--policy", spec]) == 2
    out, err = capsys.readouterr()
    assert out == "" and err.count("\n") == 1


def test_the_same_keys_once_each_still_parse() -> None:
    assert parse_channel("negbin:p=0.5,r=2") == parse_channel("negbin:r=2,p=0.5")
    assert parse_channel("pmf:3=0.5,1=0.5").pmf().mean == pytest.approx(2.0)
