"""``hsv fsw export``: the start-up tables of the C flight software, from a gains artifact.

The C code reads these tables, not the artifact: every matrix the Python controller computes once at
start-up (the actuator filter's exact discretisation, the prefilter's, the feed-forward matrices,
the levels' certified sets, the telemetry's Lyapunov matrices) is computed here by the Python
controller's own code (:class:`flight_controller.controller.SwitchedLPVController`), so that the two
implementations step from the same numbers, and the flight code needs neither a JSON parser nor a
matrix exponential. The file carries the artifact's ``content_sha256`` and a checksum of its payload.

Layout (little-endian; ``flight_controller/fsw/src/tables.c`` reads it, version :data:`TABLES_VERSION`)::

    magic "HSVFSWT\\0" | u32 version | u32 n_modes, n_levels, rule, q_max, initial_dwell_satisfied,
    anti_windup, feedforward, prefilter_kind | char[64] artifact sha256 | u64 n_doubles |
    u64 FNV-1a 64 of the payload | payload: n_doubles f64

Payload, in order: control period; input limits lo[2], hi[2]; A_d (4 x 4), B_d (4 x 2), C_avg
(2 x 4), D_avg (2 x 2); the trim table's normalisation [v_center, 1/v_scale, h_center, 1/h_scale]
and coefficients (5 x 5); the envelope [V_min, V_max, H_min, H_max]; per mode its polytope box and
its core [V_lo, V_hi, H_lo, H_hi]; per mode the rule's tau; T; the time tolerance; per prefilter
channel (altitude, velocity) [rate_up, rate_down, accel_max, Ad (4), Bd (2)]; the entry value; the
gains (levels, modes, 6, 2, 15); the levels' P (levels, 11, 11); the feed-forward matrices (modes,
6, 6, 6; zero when off); the telemetry's P_i (modes, 15, 15).
"""

from __future__ import annotations

import os
import struct
import tempfile
from pathlib import Path

import numpy as np

from flight_controller.controller import ControllerConfig, SwitchedLPVController
from flight_controller.switching import TIME_TOL_S
from interfaces.artifact import GainsArtifact

TABLES_VERSION = 1
MAGIC = b"HSVFSWT\x00"
RULE_CODES = {"pdt": 0, "mpdt": 1, "arbitrary": 2, "none": 3}
PREFILTER_CODES = {"second_order": 0, "rate": 1}


def fnv1a64(data: bytes) -> int:
    """FNV-1a 64-bit hash (the tables' checksum; the C reader computes the same)."""
    h = 1469598103934665603
    for byte in data:
        h ^= byte
        h = (h * 1099511628211) & 0xFFFFFFFFFFFFFFFF
    return h


def tables_bytes(artifact: GainsArtifact, config: ControllerConfig | None = None) -> bytes:
    """The table file's bytes for an artifact and a controller configuration (module docstring)."""
    cfg = config if config is not None else ControllerConfig()
    ctrl = SwitchedLPVController(artifact, cfg)
    rule = ctrl.rule
    parts = artifact.partitions
    sched = artifact.schedule
    gains = artifact.gains_physical[None] if sched is None else np.array([lv.gains for lv in sched.levels])
    level_p = np.zeros((1, 11, 11)) if sched is None else sched.lyapunov_stack()
    ff = ctrl._ff if ctrl._ff is not None else np.zeros((artifact.n_modes, 6, 6, 6))
    tt = artifact.trim_table
    lim = artifact.input_limits
    env = parts.envelope
    chunks: list[np.ndarray] = [
        np.array([cfg.control_period_s, lim.phi_min, lim.delta_e_min_rad, lim.phi_max, lim.delta_e_max_rad]),
        ctrl._a_d, ctrl._b_d, ctrl._c_avg, ctrl._d_avg,
        np.array([tt.v_center_ftps, 1.0 / tt.v_scale_ftps, tt.h_center_ft, 1.0 / tt.h_scale_ft]),
        np.asarray(tt.coefficients, dtype=float),
        np.array([env.velocity_min_ftps, env.velocity_max_ftps, env.altitude_min_ft, env.altitude_max_ft]),
    ]
    for p in parts.partitions:
        d, c = p.domain, p.core
        chunks.append(np.array([d.velocity_lo_ftps, d.velocity_hi_ftps, d.altitude_lo_ft, d.altitude_hi_ft,
                                c.velocity_lo_ftps, c.velocity_hi_ftps, c.altitude_lo_ft, c.altitude_hi_ft]))
    tau = [rule.dwell_for(i) if rule.kind in ("pdt", "mpdt") else 0.0 for i in range(parts.n_modes)]
    chunks.append(np.array([*tau, cfg.persistence_period_s, TIME_TOL_S]))
    for ch in (ctrl.prefilter.altitude, ctrl.prefilter.velocity):
        chunks.append(np.array([ch.rate_up, ch.rate_down, ch.accel_max, *ch._ad, *ch._bd]))
    chunks.append(np.array([1.0 if sched is None else sched.entry_value]))
    chunks += [gains, level_p, ff, ctrl._lyap]
    payload = np.concatenate([np.ascontiguousarray(c, dtype="<f8").ravel() for c in chunks]).astype("<f8").tobytes()
    sha = artifact_sha(artifact)
    header = MAGIC + struct.pack(
        "<9I", TABLES_VERSION, artifact.n_modes, gains.shape[0], RULE_CODES[rule.kind], artifact.q_max,
        int(cfg.initial_dwell_satisfied), int(cfg.anti_windup), int(ctrl._ff is not None),
        PREFILTER_CODES[cfg.prefilter.kind],
    ) + sha.encode("ascii") + struct.pack("<QQ", len(payload) // 8, fnv1a64(payload))
    return header + payload


def artifact_sha(artifact: GainsArtifact) -> str:
    """The artifact's content hash (its ``content_sha256``, recomputed from its content)."""
    from interfaces.artifact import to_json

    return str(to_json(artifact)["content_sha256"])


def export_tables(artifact: GainsArtifact, out: str | Path, config: ControllerConfig | None = None) -> Path:
    """Write the tables atomically (a temporary file, then rename); return the path."""
    path = Path(out)
    path.parent.mkdir(parents=True, exist_ok=True)
    data = tables_bytes(artifact, config)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path
