"""The gains artifact: certified switched-LPV gains as one versioned JSON file.

The design chain (``hsv design synthesize``) writes it; the flight controller loads
and validates it with this package alone (numpy and the standard library, never cvxpy
or ``design``). This module is its public face: the schema (constants, dataclasses, the JSON
layout) is :mod:`interfaces.artifact_schema`, writing :mod:`interfaces.artifact_write`, reading
and checking :mod:`interfaces.artifact_read`.
"""

from __future__ import annotations

from interfaces.artifact_read import artifact_from_dict, load_artifact
from interfaces.artifact_schema import (
    CLOSED_LOOP_STATE_NAMES,
    IDX_XE,
    IDX_XU,
    METHODS,
    N_CL_STATES,
    N_EXOGENOUS,
    SCHEMA_VERSION,
    TRIM_OUTPUTS,
    ActuatorFilter,
    ArtifactError,
    Certificate,
    CertifiedRegion,
    Diagnostics,
    GainsArtifact,
    InputLimits,
    SolverInfo,
    TrimTable,
)
from interfaces.artifact_write import save_artifact, to_json

__all__ = [
    "CLOSED_LOOP_STATE_NAMES", "IDX_XE", "IDX_XU", "METHODS", "N_CL_STATES", "N_EXOGENOUS", "SCHEMA_VERSION",
    "TRIM_OUTPUTS", "ActuatorFilter", "ArtifactError", "Certificate", "CertifiedRegion", "Diagnostics",
    "GainsArtifact", "InputLimits", "SolverInfo", "TrimTable", "artifact_from_dict", "load_artifact",
    "save_artifact", "to_json",
]
