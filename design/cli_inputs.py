"""The design commands' input files (vehicle, partitions, gains artifact): loaded, or refused as a usage error.

A file that cannot be used is the user's error: ``hsv`` prints it as one line and exits with status 2
(:class:`interfaces.errors.UsageError`). Imported whenever ``hsv`` builds its parser: only the standard
library (and the stdlib-only :mod:`interfaces.errors`) at module level.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from typing import Any

from interfaces.errors import UsageError


def vehicle_arg(path: str | None) -> Any:
    """:func:`plant_sim.params.load_vehicle` of ``--vehicle`` (None: the default vehicle)."""
    from plant_sim.params import VehicleFileError, load_vehicle

    try:
        return load_vehicle(path)
    except VehicleFileError as exc:
        raise UsageError(str(exc)) from exc


def partitions_arg(path: str | None) -> Any:
    """:func:`interfaces.partitions.load_partitions` of ``--partitions`` (None: the shipped three bands)."""
    from interfaces.partitions import PartitionFileError, load_partitions

    try:
        return load_partitions(path)
    except PartitionFileError as exc:
        raise UsageError(str(exc)) from exc


def artifact_arg(path: str, expected_vehicle_sha256: str | None = None) -> Any:
    """:func:`interfaces.artifact.load_artifact` of ``--artifact`` (a missing, corrupt or tampered file refused)."""
    from interfaces.artifact import ArtifactError, load_artifact

    try:
        return load_artifact(path, expected_vehicle_sha256=expected_vehicle_sha256)
    except ArtifactError as exc:
        raise UsageError(str(exc)) from exc


def comma_floats(text: str) -> tuple[float, ...]:
    """An argparse type: one or more comma-separated numbers."""
    try:
        vals = tuple(float(t) for t in text.split(",") if t.strip())
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from exc
    if not vals:
        raise argparse.ArgumentTypeError("expected at least one number")
    return vals


def fitted_model_args(args: argparse.Namespace, say: Callable[[str], None]) -> tuple[Any, Any, Any]:
    """The vehicle and partitions of ``--vehicle`` / ``--partitions``, and the LPV model fitted over their envelope."""
    from design.lpv import fit_lpv

    vehicle, parts = vehicle_arg(args.vehicle), partitions_arg(args.partitions)
    say("fitting the LPV model")
    return vehicle, parts, fit_lpv(vehicle, envelope=parts.envelope)
