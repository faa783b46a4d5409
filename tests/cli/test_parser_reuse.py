"""The test processes parse every in-process run with one parser (tests/conftest.py caches ``build_parser``):
that is the same as a fresh parser per run only while parsing leaves nothing in the parser, which these check."""

from __future__ import annotations

import argparse

from aoi_trace.commands.parser import build_parser


def every_action(parser: argparse.ArgumentParser) -> list[argparse.Action]:
    found = []
    for action in parser._actions:
        found.append(action)
        if isinstance(action, argparse._SubParsersAction):
            for sub in dict(action.choices).values():
                found += every_action(sub)
    return found


def test_no_default_can_be_changed_in_place_and_every_action_is_argparses() -> None:
    actions = every_action(build_parser())
    assert len(actions) > 100
    for action in actions:
        assert not isinstance(action.default, (list, dict, set, bytearray)), (action.dest, action.default)
        assert type(action).__module__ == "argparse", (action.dest, type(action))


def test_a_parse_leaves_the_next_one_as_a_fresh_parser_gives_it() -> None:
    shared = build_parser()
    runs = [
        ["record", "-o", "x.mcap", "--slots", "10", "--policy", "optimal", "--channel", "geometric:p=0.3"],
        ["record", "-o", "y.mcap"],
        ["age", "bag", "--topic", "/a", "--topic", "/b"],
        ["age", "bag"],
        ["theory", "--A", "0.9"],
    ]
    for argv in runs:
        assert vars(shared.parse_args(argv)) == vars(build_parser().parse_args(argv)), argv
