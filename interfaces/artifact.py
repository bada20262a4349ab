"""The gains artifact: certified switched-LPV gains as one versioned JSON file.

The design chain (``hsv design synthesize``) writes it; the flight controller loads
and validates it with this package alone (numpy and the standard library, never cvxpy
or ``design``). This module is its public face: the schema (constants, dataclasses, the JSON
layout) is :mod:`interfaces.artifact_schema`, writing :mod:`interfaces.artifact_write`, reading
and checking :mod:`interfaces.artifact_read`. It re-exports the schema's ``__all__`` and the
functions that load, check, serialise and save an artifact.
"""

from __future__ import annotations

from interfaces import artifact_schema
from interfaces.artifact_read import artifact_from_dict, load_artifact
from interfaces.artifact_schema import *  # noqa: F403 - the schema's public names, its __all__
from interfaces.artifact_write import save_artifact, to_json

__all__ = ["artifact_from_dict", "load_artifact", "save_artifact", "to_json"]
__all__ += artifact_schema.__all__
