"""``hsv``: the single command (subcommands: design, sim, campaign, up, view, plant, fc, gs, keygen, bench, fsw).

Each area registers its own subcommands from a light module (heavy imports such as
cvxpy happen inside the handlers), so that ``hsv fc`` never loads the design chain.
Handlers return an exit status; errors a user can fix exit with status 2 and one
clear line on stderr.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from interfaces.errors import UsageError

__all__ = ["UsageError", "build_parser", "main"]

# modules that define ``register(subparsers)``; each adds its own subcommands (``register`` of a group
# returns the group's subparsers, which the modules of GROUP_EXTENSIONS extend)
COMMAND_MODULES: tuple[str, ...] = (
    "design.cli",
    "hsv.sim",
    "hsv.campaign.cli",
    "hsv.keygen",
    "hsv.up_cli",
    "hsv.view_cli",
    "hsv.service",
    "hsv.gs_cli",
    "hsv.serial_cli",
    "hsv.bench",
    "hsv.fsw.cli",
)




GROUP_EXTENSIONS: dict[str, tuple[str, ...]] = {"design.cli": ("hsv.roa.cli",)}
"""Steps of a command group defined above its package (``hsv design roa`` flies the flight controller)."""


def build_parser() -> argparse.ArgumentParser:
    """The full ``hsv`` argument parser."""
    parser = argparse.ArgumentParser(
        prog="hsv",
        description="Switched LPV control of a flexible hypersonic vehicle (Zhang et al. 2019).",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in COMMAND_MODULES:
        group = importlib.import_module(name).register(sub)
        for ext in GROUP_EXTENSIONS.get(name, ()):
            importlib.import_module(ext).register(group)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Parse ``argv`` and run the chosen subcommand; return its exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.handler(args) or 0)
    except UsageError as exc:
        print(f"hsv: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("hsv: interrupted", file=sys.stderr)
        return 130
