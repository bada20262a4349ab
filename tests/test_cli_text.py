"""A command's description is its handler's docstring (interfaces/cli_text.py), read the same way everywhere."""

from __future__ import annotations

import argparse
from collections.abc import Iterator

from hsv.cli import build_parser
from interfaces.cli_text import add_command, description_of

NOT_YET_FROM_DOCSTRINGS = ("hsv.service", "hsv.bench")
"""Modules whose commands still register with their own ``add_parser`` (hsv.service's handler docstrings
describe more than the help pages show)."""


def _documented(args: argparse.Namespace) -> int:
    """Summary line, which the help page leaves out.

    The description,
    over two lines.

    Parameters
    ----------
    args : argparse.Namespace
        Not on the help page.
    """
    return 0


def _summary_only(args: argparse.Namespace) -> int:
    """Only a summary,
    on two lines."""
    return 0


def _commands(parser: argparse.ArgumentParser) -> Iterator[argparse.ArgumentParser]:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                yield sub
                yield from _commands(sub)


def test_description_is_the_extended_summary_up_to_the_first_section() -> None:
    assert description_of(_documented) == "The description,\nover two lines."
    assert description_of(_summary_only) is None


def test_add_command_describes_and_runs_the_handler() -> None:
    parser = argparse.ArgumentParser(prog="x")
    cmd = add_command(parser.add_subparsers(dest="command"), "doc", _documented, help="one line")
    assert cmd.description == description_of(_documented)
    assert parser.parse_args(["doc"]).handler is _documented
    assert "The description, over two lines." in cmd.format_help()


def test_every_command_shows_its_handlers_description() -> None:
    """Each command that runs a handler has the handler's docstring as its description, no other text."""
    checked = 0
    for cmd in _commands(build_parser()):
        handler = cmd.get_default("handler")
        if handler is not None and handler.__module__ not in NOT_YET_FROM_DOCSTRINGS:
            assert cmd.description == description_of(handler), cmd.prog
            checked += 1
    assert checked >= 25
