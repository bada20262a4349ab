"""A command's help page from its handler's docstring: each command's description is written once.

Every ``hsv`` subcommand runs a handler (``args -> exit status``). The handler's numpydoc docstring
documents it: the summary line, then the paragraph ``hsv <command> --help`` shows as the command's
description. :func:`add_command` registers a command from that handler, so that the code and the help
page say the same words from one place. It lives here, at the bottom of the layering, because the
design chain's commands (``design/cli_*.py``) register the same way as ``hsv``'s.
"""

from __future__ import annotations

import argparse
import inspect
import re
from collections.abc import Callable
from typing import Any

__all__ = ["Handler", "add_command", "description_of"]

Handler = Callable[[argparse.Namespace], int]
"""A command's handler: the parsed arguments in, the exit status out."""

_SECTION_RULE = re.compile(r"-{3,}")
"""The underline of a numpydoc section heading (``Parameters``, ``Returns``, ...)."""


def description_of(handler: Callable[..., Any]) -> str | None:
    """The description paragraphs of a handler's docstring: what follows the summary, up to any section.

    Parameters
    ----------
    handler : callable
        The command's handler; its docstring is read with :func:`inspect.getdoc` (indentation removed).

    Returns
    -------
    str or None
        The docstring's extended summary (the paragraphs after the first, before the first numpydoc
        section heading), or None when there is none (the help page then has no description).
        argparse's default ``HelpFormatter`` re-wraps it to the terminal's width, so the docstring's
        line breaks do not show.
    """
    doc = inspect.getdoc(handler)
    if doc is None:
        return None
    paragraphs = re.split(r"\n[ \t]*\n", doc)
    body: list[str] = []
    for paragraph in paragraphs[1:]:
        lines = paragraph.splitlines()
        if len(lines) > 1 and _SECTION_RULE.fullmatch(lines[1].strip()):
            break
        body.append(paragraph)
    return "\n\n".join(body) or None


def add_command(sub: Any, name: str, handler: Handler, *, help: str) -> argparse.ArgumentParser:
    """Add the subcommand ``name``, run by ``handler`` and described by its docstring.

    Parameters
    ----------
    sub : argparse._SubParsersAction
        The subparsers to add the command to (``hsv``'s, or a group's such as ``hsv design``).
    name : str
        The command's name.
    handler : Handler
        What runs the command (stored as the parsed arguments' ``handler``).
    help : str
        The one line listed in the parent's help.

    Returns
    -------
    argparse.ArgumentParser
        The command's parser, for its arguments.
    """
    parser: argparse.ArgumentParser = sub.add_parser(name, help=help, description=description_of(handler))
    parser.set_defaults(handler=handler)
    return parser
