"""The gains artifact of a design: the record of its certificate and the fields every formulation fills alike.

Both formulations (:mod:`design.synthesis`'s two-step designs and :mod:`design.sector_design`) end
here: :func:`certificate_record` stores the LMI solution of eq. (15)/(17) with the vertex systems it
was checked on (so anyone can re-check it), :func:`design_artifact` the design's identity (method,
vehicle hash, switching parameters, dwell-time bounds of Lemmas 1-2, gamma = beta gamma0), its
partitions, input limits, actuator filter and trim table, around what each formulation computes.
"""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any

import numpy as np

from design.lmi_problem import LMIData
from design.settings import DesignSettings
from interfaces.arrays import FloatArray
from interfaces.artifact import ActuatorFilter, Certificate, GainsArtifact, InputLimits, TrimTable
from interfaces.partitions import PartitionSet
from interfaces.state import N_OUTPUTS
from plant_sim.params import VehicleParams


def certificate_record(full: LMIData, x: FloatArray, w: FloatArray, scale: FloatArray,
                       min_margin: float) -> Certificate:
    """The artifact's :class:`interfaces.artifact.Certificate`: X_i, W_ik and the vertex systems, solver coordinates.

    Parameters
    ----------
    full : LMIData
        The 15-state vertex data the certificate was checked on (B and C are stored per vertex).
    x, w : ndarray
        X_i (n_modes, n, n) and W_ik (n_modes, n_vertices, m, n).
    scale : ndarray (n,)
        The diagonal of T, x_phys = T x_solver.
    min_margin : float
        The largest eigenvalue over the checked blocks.
    """
    n, nv = full.n_modes, full.n_vertices
    return Certificate(
        x=x, w=w, a=full.a, b=np.broadcast_to(full.b, (n, nv, *full.b.shape)).copy(),
        c=np.broadcast_to(full.c[:N_OUTPUTS], (n, nv, N_OUTPUTS, full.c.shape[1])).copy(), b1=full.b1,
        scaling=np.diag(scale), common_x=full.common_x, min_margin=min_margin,
    )


def design_artifact(*, vehicle: VehicleParams, parts: PartitionSet, s: DesignSettings, filt: ActuatorFilter,
                    trim_table: TrimTable, limits: InputLimits, dwell_bounds: tuple[float, ...], gamma0: float,
                    beta: float, gains: FloatArray, **specific: Any) -> GainsArtifact:
    """The :class:`interfaces.artifact.GainsArtifact` of a design, stamped now.

    ``specific``: what the formulation computes (``certificate``, ``solver``, ``diagnostics``, and
    ``certified_region`` / ``schedule`` where it has them).
    """
    return GainsArtifact(
        method=s.method, created_utc=datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        vehicle_name=vehicle.name, vehicle_sha256=vehicle.sha256(), alpha=tuple(s.alpha), mu=tuple(s.mu),
        q_max=s.q_max, dwell_time_s=dwell_bounds, gamma0=gamma0, beta=beta, gamma=beta * gamma0, partitions=parts,
        domains=tuple(p.domain for p in parts.partitions), gains_physical=gains, input_limits=limits,
        actuator_filter=filt,
        trim_table=trim_table, **specific,
    )
