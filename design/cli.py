"""``hsv design ...``: the offline design chain's subcommands.

The model half (trim, linearize, lpv, polytopes, poles, validate) lives in
:mod:`design.cli_model`, the synthesis half (synthesize, table2) in
:mod:`design.cli_synth`, the certified region (certify, tradeoff) in :mod:`design.cli_certify`.
All import their heavy dependencies inside the handlers.
"""

from __future__ import annotations

import argparse
import importlib
from typing import Any

DESIGN_COMMAND_MODULES: tuple[str, ...] = ("design.cli_model", "design.cli_synth", "design.cli_certify")


def register(sub: Any) -> Any:
    """Add the ``design`` command group to the top-level subparsers; return its subparsers.

    Layers above the design chain add their own steps there (``hsv design roa`` flies the law:
    it lives in :mod:`hsv.roa`, registered by :mod:`hsv.cli`).
    """
    parser: argparse.ArgumentParser = sub.add_parser(
        "design", help="offline design chain: trim, linearize, LPV fit, polytopes, LMI synthesis",
        description="Offline design chain (Zhang et al. 2019, Sections 2-3).",
    )
    dsub = parser.add_subparsers(dest="design_command", metavar="STEP")
    dsub.required = True
    for name in DESIGN_COMMAND_MODULES:
        try:
            mod = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name != name:
                raise
            continue
        mod.register(dsub)
    return dsub
