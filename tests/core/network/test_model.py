"""Networks and schedule specs (aoi_trace.network.model): parsing, round trips and one sentence per bad input."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

from aoi_trace.channels import parse_channel
from aoi_trace.errors import ConfigError
from aoi_trace.model import System
from aoi_trace.network.model import Loop, Network, parse_schedule, read_network


def _loops(n: int) -> list[Loop]:
    return [Loop(system=System.build(A=0.5), channel=parse_channel("geometric:p=0.5"), name=f"l{i}") for i in range(n)]


@pytest.mark.parametrize(
    ("text", "spec"),
    [
        ("round-robin", "round-robin"),
        (" Round-Robin ", "round-robin"),
        ("cyclic:2,1,3,1", "cyclic:2,1,3,1"),
        ("cyclic: 2, 1", "cyclic:2,1"),
        ("random:1=0.5,2=0.3,3=0.2", "random:1=0.5,2=0.3,3=0.2"),
        ("random:1=1,3=3", "random:1=0.25,3=0.75"),
        ("max-age", "max-age"),
        ("max-error", "max-error"),
    ],
)
def test_schedule_specs_parse_and_print_back(text: str, spec: str) -> None:
    sched = parse_schedule(text)
    assert sched.spec == spec
    assert parse_schedule(sched.spec) == sched


def test_the_periods_and_probabilities_of_a_schedule() -> None:
    assert parse_schedule("round-robin").cyclic_period(3) == (1, 2, 3)
    assert parse_schedule("max-age").cyclic_period(2) == (1, 2)
    assert parse_schedule("random:3=0.5,1=0.5").pi(4) == (0.5, 0.0, 0.5, 0.0)
    with pytest.raises(ConfigError, match="no fixed period"):
        parse_schedule("max-error").cyclic_period(2)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (
            "fifo",
            r"unknown schedule 'fifo' in 'fifo' \(known: round-robin, cyclic, random, max-age, max-error, "
            r"max-error-state, optimal, index\)",
        ),
        ("round-robin:1", "round-robin: takes no parameters, got '1'"),
        ("cyclic:", "cyclic: expected loop numbers"),
        ("cyclic:1,,2", "cyclic: expected loop numbers"),
        ("cyclic:1,a", "cyclic: loops are numbered 1, 2, ..., got 'a'"),
        ("cyclic:0,1", "cyclic: loops are numbered from 1, got 0"),
        ("random:1", "random: expected loop=probability, got '1'"),
        ("random:x=0.5", "random: loops are numbered 1, 2, ..., got 'x'"),
        ("random:1=0.5,1=0.5", "random: loop 1 is given twice"),
        ("random:1=0.5,2=-0.1", "random: the probability of loop 2 must be a non-negative number, got -0.1"),
        ("random:1=nan", "random: the probability of loop 1 must be a non-negative number"),
        ("random:1=half", "random: the probability of loop 1 must be a number, got 'half'"),
        ("random:1=0,2=0", "random: the probabilities sum to 0"),
    ],
)
def test_a_bad_schedule_spec_is_one_sentence(text: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message) as info:
        parse_schedule(text)
    assert "\n" not in str(info.value)


@pytest.mark.parametrize(
    ("schedule", "message"),
    [
        ("cyclic:1,4", "cyclic: the schedule names loop 4, but the network has 3 loops"),
        ("random:1=0.5,5=0.5", "random: the schedule names loop 5, but the network has 3 loops"),
    ],
)
def test_a_schedule_naming_a_loop_that_does_not_exist_is_refused(schedule: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        Network.build(_loops(3), schedule)


def test_a_network_refuses_no_loops_channels_with_memory_and_bad_weights(tmp_path: object) -> None:
    with pytest.raises(ConfigError, match="at least one loop"):
        Network.build([], "round-robin")
    markov = tmp_path / "m.toml"  # type: ignore[operator]
    markov.write_text('states = ["deterministic:y=1", "deterministic:y=3"]\ntransition = [[0.9, 0.1], [0.2, 0.8]]\n')
    loop = Loop(system=System.build(A=0.5), channel=parse_channel(f"markov:path={markov}"), name="m")
    with pytest.raises(ConfigError, match="loop 2: the channel markov:.* has memory; a network's loops need i.i.d."):
        Network.build([*_loops(1), loop], "round-robin")
    bad = Loop(system=System.build(A=0.5), channel=parse_channel("geometric:p=0.5"), name="w", weight=-1.0)
    with pytest.raises(ConfigError, match="loop 1: weight must be a non-negative number, got -1.0"):
        Network.build([bad], "round-robin")


CELL = """
schedule = "cyclic:1,2,1,3"
sigma = 0.5
[[loop]]
name = "conveyor"
A = 0.9
channel = "geometric:p=0.5"
weight = 2
[[loop]]
A = 1.1
K = 0.6
channel = "uniform:low=1,high=3"
[[loop]]
A = [[1.0, 0.1], [0.0, 0.8]]
sigma = [[1.0, 0.0], [0.0, 0.2]]
Q = [[2.0, 0.0], [0.0, 1.0]]
"""


def test_a_network_is_read_from_loop_tables_with_shared_keys() -> None:
    net = read_network(tomllib.loads(CELL))
    assert net.size == 3 and net.schedule.spec == "cyclic:1,2,1,3"
    a, b, c = net.loops
    assert (a.name, a.weight, a.channel.spec) == ("conveyor", 2.0, "geometric:p=0.5")
    assert (b.name, b.weight, b.channel.spec) == ("loop 2", 1.0, "uniform:low=1,high=3")
    assert c.channel.spec == "geometric:p=0.1"  # the single-loop default channel
    assert a.system.Sigma[0, 0] == 0.5 and b.system.Sigma[0, 0] == 0.5  # the shared sigma
    np.testing.assert_array_equal(c.system.Sigma, np.diag([1.0, 0.2]))  # a loop's own key wins
    assert not b.system.is_lqr and b.system.K[0, 0] == 0.6
    assert c.system.is_lqr and c.system.Q is not None and c.system.Q[0, 0] == 2.0
    assert read_network({"loop": [{"A": 0.5}]}).schedule.spec == "round-robin"


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"loop": [{"A": 0.5}], "scheduler": "x"}, "unknown network key 'scheduler'"),
        ({"loop": [{"A": 0.5, "policy": "zero-wait"}]}, "loop 1: unknown key 'policy'"),
        ({"loop": [{"A": 0.5}, {"channel": "geometric:p=0.5"}]}, r"loop 2: A is missing \(every \[\[loop\]\] needs"),
        ({"schedule": "round-robin"}, r"a network needs \[\[loop\]\] tables"),
        ({"loop": []}, r"a network needs \[\[loop\]\] tables"),
        (
            {"loop": [{"A": 0.5}, {"A": [[1, 0], [0, 1]]}], "Q": [[1, 0], [0, 1]]},
            r"Q at the top level applies to every loop that does not give its own, but those loops have mixed "
            r"dimensions \(1, 2\); give Q in each \[\[loop\]\] instead",
        ),
        ({"loop": [{"A": 0.5}, {"A": [[1, 0], [0, 1]]}], "B": 1.0}, "B at the top level .* mixed dimensions"),
        ({"loop": [{"A": 0.5, "channel": "geometric:p=2"}]}, r"loop 1: geometric: p must be in \(0, 1\]"),
        ({"loop": [{"A": 0.5, "channel": 3}]}, "loop 1: channel must be a string"),
        ({"loop": [{"A": [[1, 2]]}]}, "loop 1: A must be a square matrix"),
        ({"loop": [{"A": 0.5, "weight": "heavy"}]}, "loop 1: weight must be a number"),
        ({"loop": [{"A": 0.5, "name": ""}]}, "loop 1: name must be a non-empty string"),
        (
            {"loop": [{"A": 0.5}], "schedule": "cyclic:1,2"},
            "cyclic: the schedule names loop 2, but the network has 1 loop$",
        ),
    ],
)
def test_a_bad_network_description_is_one_sentence(data: dict[str, object], message: str) -> None:
    with pytest.raises(ConfigError, match=message) as info:
        read_network(data)
    assert "\n" not in str(info.value)


def test_mixed_dimensions_accept_a_shared_scalar_sigma_and_keys_each_loop_gives() -> None:
    net = read_network({"loop": [{"A": 0.5}, {"A": [[1, 0], [0, 1]], "Q": [[1, 0], [0, 1]]}], "sigma": 2.0,
                        "Q": 1.0})  # fmt: skip
    assert net.loops[1].system.Sigma[1, 1] == 2.0 and net.loops[0].system.Q is not None
