"""Every command's --help renders: argparse formats help strings with %, so one stray % in a help text crashes
`--help` of that command only (it did: `voltswarm soak --help` raised TypeError)."""

from __future__ import annotations

import argparse

import pytest

from voltswarm.commands.cli import build_parser


def _parsers(parser: argparse.ArgumentParser, path: tuple[str, ...] = ()):
    yield path, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _parsers(sub, (*path, name))


PARSERS = list(_parsers(build_parser()))


def test_the_walk_finds_every_command():
    names = {" ".join(p) for p, _ in PARSERS}
    assert {"run", "soak", "record", "agent", "plant", "topology", "certs", "bench swarm", "bench realtime"} <= names


@pytest.mark.parametrize("path,parser", PARSERS, ids=[" ".join(p) or "voltswarm" for p, _ in PARSERS])
def test_help_renders_with_its_percent_signs(path, parser):
    text = parser.format_help()
    assert text.startswith("usage: voltswarm")
    assert "%%" not in text and "%(" not in text  # an escaped or unexpanded format left in the text
