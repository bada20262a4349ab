"""Writing the gains artifact: its JSON document, the content hash and the atomic file write.

The document is the layout of :mod:`interfaces.artifact_schema`; ``content_sha256`` is the SHA-256 of
:func:`canonical_json` of the document without that key (sorted keys, compact separators), which
:mod:`interfaces.artifact_read` recomputes.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from pathlib import Path
from typing import Any

from interfaces.artifact_schema import (
    CLOSED_LOOP_STATE_NAMES,
    SCHEMA_NAME,
    TRIM_FORM,
    TRIM_OUTPUTS,
    WEIGHT_TYPE,
    GainsArtifact,
    as_json_list,
)
from interfaces.schedule import schedule_to_json
from interfaces.weights import N_VERTICES, PolytopeDomain


def _domain_json(d: PolytopeDomain) -> dict[str, float]:
    return {
        "velocity_min_ftps": d.velocity_lo_ftps, "velocity_max_ftps": d.velocity_hi_ftps,
        "altitude_min_ft": d.altitude_lo_ft, "altitude_max_ft": d.altitude_hi_ft,
    }


def canonical_json(doc: dict[str, Any]) -> bytes:
    """The bytes ``content_sha256`` hashes: the document without that key, sorted keys, compact."""
    body = {k: v for k, v in doc.items() if k != "content_sha256"}
    return json.dumps(body, sort_keys=True, separators=(",", ":"), allow_nan=False).encode()


def to_json(art: GainsArtifact) -> dict[str, Any]:
    """The artifact as a JSON-ready dict (with its ``content_sha256``)."""
    cert = art.certificate
    doc: dict[str, Any] = {
        "schema": SCHEMA_NAME,
        "schema_version": art.schema_version,
        "method": art.method,
        "created_utc": art.created_utc,
        "vehicle": {"name": art.vehicle_name, "sha256": art.vehicle_sha256},
        "closed_loop_state_names": list(CLOSED_LOOP_STATE_NAMES),
        "switching": {
            "alpha": list(art.alpha), "mu": list(art.mu), "q_max": art.q_max,
            "dwell_time_s": list(art.dwell_time_s),
        },
        "performance": {"gamma0": art.gamma0, "beta": art.beta, "gamma": art.gamma},
        "partitions": art.partitions.to_json(),
        "weights": {
            "type": WEIGHT_TYPE, "velocity_degree": 2, "altitude_degree": 1, "n_vertices": N_VERTICES,
            "domains": [_domain_json(d) for d in art.domains],
        },
        "gains": as_json_list(art.gains_physical),
        "input_limits": {
            "phi_min": art.input_limits.phi_min, "phi_max": art.input_limits.phi_max,
            "delta_e_min_rad": art.input_limits.delta_e_min_rad,
            "delta_e_max_rad": art.input_limits.delta_e_max_rad,
        },
        "actuator_filter": {
            "omega_n_rad_per_s": art.actuator_filter.omega_n_rad_per_s, "zeta": art.actuator_filter.zeta,
            "a_u": as_json_list(art.actuator_filter.a_u), "b_u": as_json_list(art.actuator_filter.b_u),
            "c_u": as_json_list(art.actuator_filter.c_u),
        },
        "trim_table": {
            "form": TRIM_FORM,
            "v_center_ftps": art.trim_table.v_center_ftps, "v_scale_ftps": art.trim_table.v_scale_ftps,
            "h_center_ft": art.trim_table.h_center_ft, "h_scale_ft": art.trim_table.h_scale_ft,
            "outputs": list(TRIM_OUTPUTS),
            "coefficients": as_json_list(art.trim_table.coefficients),
            "max_abs_fit_error": as_json_list(art.trim_table.max_abs_fit_error),
        },
        "certificate": {
            "X": as_json_list(cert.x), "W": as_json_list(cert.w), "A": as_json_list(cert.a),
            "B": as_json_list(cert.b), "C": as_json_list(cert.c),
            "B1": as_json_list(cert.b1), "alpha": list(art.alpha), "mu": list(art.mu), "gamma0": art.gamma0,
            "scaling": as_json_list(cert.scaling), "common_x": cert.common_x, "min_margin": cert.min_margin,
        },
        "solver": {"name": art.solver.name, "status": art.solver.status, "solve_time_s": art.solver.solve_time_s},
        "diagnostics": {
            "max_gain": art.diagnostics.max_gain,
            "max_pole_modulus_rad_per_s": art.diagnostics.max_pole_modulus_rad_per_s,
            "interior_max_eig": art.diagnostics.interior_max_eig,
            "settings": art.diagnostics.settings,
        },
    }
    if art.certified_region is not None:
        doc["certified_region"] = art.certified_region.to_json()
    if art.schedule is not None:
        doc["schedule"] = schedule_to_json(art.schedule)
    doc["content_sha256"] = hashlib.sha256(canonical_json(doc)).hexdigest()
    return doc


def save_artifact(art: GainsArtifact, path: str | Path) -> Path:
    """Write the artifact atomically (temporary file, then rename); return the path."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    text = json.dumps(to_json(art), indent=1, allow_nan=False)
    fd, tmp = tempfile.mkstemp(prefix=p.name + ".", suffix=".tmp", dir=p.parent)
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
            fh.write("\n")
        os.replace(tmp, p)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return p
