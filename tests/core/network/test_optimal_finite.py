"""The optimal schedule and a table's value refuse, at once and in a sentence, a network where a weighted loop's J is
infinite under every schedule (its own delays too long for its plant: docs/theory.md §Finiteness), instead of doubling
the age cap until the state limit."""

from __future__ import annotations

from pathlib import Path

import pytest

from aoi_trace.channels import parse_channel
from aoi_trace.commands.cli import main
from aoi_trace.errors import ConfigError
from aoi_trace.model import System
from aoi_trace.network.model import Loop, Network
from aoi_trace.network.optimal import DecisionTable, optimal_schedule, table_value


def heavy_network(a: float, p: float, weight: float = 1.0) -> Network:
    calm = Loop(system=System.build(A=0.5), channel=parse_channel("geometric:p=0.5"), name="calm")
    heavy = Loop(system=System.build(A=a), channel=parse_channel(f"geometric:p={p}"), name="heavy", weight=weight)
    return Network.build([calm, heavy], "round-robin")


def past_the_boundary(a: float, p: float) -> bool:
    """E[a^(2Y)] for Y ~ geometric(p) on 1, 2, ... is Σ p (1-p)^(y-1) a^(2y): finite iff (1-p) a² < 1."""
    return (1.0 - p) * a * a >= 1.0


@pytest.mark.parametrize(("a", "p"), [(1.2, 0.2), (1.5, 0.5), (2.0, 0.7)])
def test_a_loop_past_its_boundary_is_refused_in_a_sentence(a: float, p: float) -> None:
    assert past_the_boundary(a, p)
    net = heavy_network(a, p)
    with pytest.raises(ConfigError, match=r"loop 2 \(heavy\).*too long for any schedule"):
        optimal_schedule(net)
    with pytest.raises(ConfigError, match=r"loop 2 \(heavy\).*value is infinite"):
        table_value(net, lambda cap: DecisionTable(cap=cap, action=None))  # type: ignore[arg-type]


def test_inside_the_boundary_or_at_weight_zero_the_optimum_is_computed() -> None:
    """(1-p)a² = 0.55 < 1 at a = 1.05, p = 0.5 is inside; a loop past it at weight 0 adds nothing to the total."""
    assert not past_the_boundary(1.05, 0.5)
    for net in (heavy_network(1.05, 0.5), heavy_network(1.2, 0.2, weight=0.0)):
        result = optimal_schedule(net, rtol=1e-2)
        assert 0.0 < result.lower <= result.upper


def test_the_command_line_says_which_loop(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cell = tmp_path / "cell.toml"
    cell.write_text(
        '[[loop]]\nname = "calm"\nA = 0.5\nchannel = "geometric:p=0.5"\n'
        '[[loop]]\nname = "heavy"\nA = 1.2\nchannel = "geometric:p=0.2"\n'
    )
    for argv in (["theory"], ["record", "--slots", "100", "-o", str(tmp_path / "h.mcap")]):
        code = main([*argv, "--loops", str(cell), "--schedule", "optimal"])
        out, err = capsys.readouterr()
        assert (code, out) == (2, "")
        assert err.startswith("aoi-trace: error: loop 2 (heavy): with ρ(A) = 1.2, the delays of geometric:p=0.2")
        assert err.count("\n") == 1
    assert not (tmp_path / "h.mcap").exists() and not (tmp_path / "h.mcap.partial").exists()
