"""The gains artifact: certified switched-LPV gains as one versioned JSON file.

The design chain (``hsv design synthesize``) writes it; the flight controller loads
and validates it with this module alone (numpy and the standard library, never cvxpy
or ``design``). Matrices are nested lists of floats, row major.

Closed-loop state (15 states, Zhang et al. 2019, eqs. 3 and 14; MODEL.md section 3)
------------------------------------------------------------------------------------
``x_cl = [x_delta (9), x_e (2), x_u (4)]`` in physical units, where

* ``x_delta = x - x_eq(V, H)`` in the order of :mod:`interfaces.state`;
* ``x_e = integral of (y - y_r)``, ``y = [H, V]`` (ft s, ft);
* ``x_u = [f_phi, f_phi_dot, f_de, f_de_dot]``: the states of the second-order
  actuator filter of each input channel, ``f'' = -omega_n^2 f - 2 zeta omega_n f' +
  omega_n^2 v`` (unity DC gain). The filter output is the plant input deviation
  ``u_delta = [f_phi, f_de]``; the filter input ``v`` is the controller output.

Control law (eq. 14): in mode ``i`` at scheduling point ``(V, H)``,
``v = sum_k lambda_k(V, H) K_ik x_cl`` with the Bernstein tensor-product weights
``lambda_k = interfaces.weights.polytope_weights(domain(i), V, H)`` (6 vertices,
``k = 2 i_V + j_H``), and the plant input ``u = u_eq(V, H) + [f_phi, f_de]``.

JSON layout (``schema_version`` 1)
----------------------------------
``schema``
    The string ``"hsv-slpv-gains"``.
``schema_version``
    Integer, :data:`SCHEMA_VERSION` (2); version 1 files (without ``schedule``) are read too, any
    other version is refused.
``method``
    ``"pdt"`` (Corollary 1, eq. 17), ``"mpdt"`` (Theorem 1, eq. 15), ``"arbitrary"``
    (one common Lyapunov matrix for all modes) or ``"lpv"`` (a single polytope over the
    whole envelope: one mode).
``created_utc``
    ISO 8601 UTC creation time.
``vehicle``
    ``{"name": str, "sha256": str}``: :meth:`plant_sim.params.VehicleParams.sha256` of
    the parameter set the gains were designed for.
``closed_loop_state_names``
    The 15 names of :data:`CLOSED_LOOP_STATE_NAMES` (checked).
``switching``
    ``{"alpha": [per mode], "mu": [per mode], "q_max": int, "dwell_time_s": [per mode]}``:
    the decay rates alpha_i (1/s), the Lyapunov jump bounds mu_i >= 1, the most
    switches Q_max inside one persistence period, and the (M)PDT dwell-time bounds
    tau_i* = (Q_max + 1) ln(mu_max) / alpha_i (s; Lemmas 1-2, Remarks 3 and 6). For
    ``"lpv"`` (one mode) and ``"arbitrary"`` (mu = 1) the bound is 0.
``performance``
    ``{"gamma0": float, "beta": float, "gamma": float}``: the weighted L2 gain gamma0 the
    LMIs certify, the factor beta of Lemma 1/2, and the non-weighted gain gamma = beta gamma0.
``partitions``
    :meth:`interfaces.partitions.PartitionSet.to_json` form (envelope, hysteresis,
    partition cores). For ``"lpv"``: one partition equal to the envelope.
``weights``
    ``{"type": "bernstein-tp", "velocity_degree": 2, "altitude_degree": 1,
    "n_vertices": 6, "domains": [{"velocity_min_ftps", "velocity_max_ftps",
    "altitude_min_ft", "altitude_max_ft"} per mode]}``: each mode's polytope box (the
    core widened by the hysteresis overlap); (V, H) is clipped to it before weighting.
``gains``
    ``K_ik`` in physical coordinates, shape (n_modes, 6, 2, 15).
``input_limits``
    ``{"phi_min", "phi_max", "delta_e_min_rad", "delta_e_max_rad"}``.
``actuator_filter``
    ``{"omega_n_rad_per_s", "zeta", "a_u" (4x4), "b_u" (4x2), "c_u" (2x4)}``.
``trim_table``
    The trim over the envelope as the paper-form polynomial
    ``p(v, h) = c0 + c1 v + c2 v^2 + c3 h + c4 v h`` in normalised coordinates
    ``v = (V - v_center_ftps)/v_scale_ftps``, ``h = (H - h_center_ft)/h_scale_ft``:
    ``{"form": str, "v_center_ftps", "v_scale_ftps", "h_center_ft", "h_scale_ft",
    "outputs": ["alpha_rad", "phi", "delta_e_rad", "eta1", "eta2"],
    "coefficients": (5 outputs x 5 terms), "max_abs_fit_error": [5]}`` (the largest
    difference to the exact trims on the fit grid, in the output's unit).
``certificate``
    The LMI solution in the solver's (scaled) coordinates ``x_phys = T x_solver``:
    ``{"X": (n_modes, 15, 15), "W": (n_modes, 6, 2, 15), "A": (n_modes, 6, 15, 15),
    "B": (n_modes, 6, 15, 2), "C": (n_modes, 6, 2, 15), "B1": (15, 4), "alpha": [n],
    "mu": [n], "gamma0": float, "scaling": T (15, 15), "common_x": bool,
    "min_margin": float}``, so that anyone can re-check eq. (15)/(17) with
    ``K_solver = W X^-1`` and ``K_phys = K_solver T^-1``. ``min_margin`` is the largest
    eigenvalue over all checked blocks (negative: certified).
``solver``
    ``{"name": str, "status": str, "solve_time_s": float}``.
``diagnostics``
    ``{"max_gain": float, "max_pole_modulus_rad_per_s": float,
    "interior_max_eig": float | null, "settings": {...}}``: the largest |K| entry, the
    largest closed-loop pole modulus over all vertices, the worst LMI eigenvalue found
    at random interior points of each polytope (null when not checked) and the design
    settings (pole region, gain bound; informational).
``certified_region`` (optional)
    The region formulation's saturation-free box (``{"box", "level", "box_level", "growth",
    "input_bound"}``: :class:`CertifiedRegion`), or, with ``"certificate": "sector"``, the sector
    formulation's certified region of its outer gains (:class:`interfaces.schedule.SectorRegion`:
    ``box`` (the required box), ``box_scale``, ``axes``, ``per_trim`` [{``label``,
    ``velocity_ftps``, ``altitude_ft``, ``box_scale``}], ``lyapunov_structure``, and the set that
    certifies it: ``lyapunov`` P (1 or n_modes, 11, 11), ``sector_g`` (n_modes, 6, 2, 11),
    ``sector_t`` (n_modes, 2), ``input_bound`` u0 (n_modes, 2), ``scale`` (11,), ``decay``,
    ``growth``; physical units on the states of :data:`interfaces.schedule.SCHEDULE_STATES`).
``schedule`` (optional, version 2)
    The gain levels of a sector design (:class:`interfaces.schedule.GainSchedule`):
    ``{"entry_value", "states", "levels": [{"gains" (n_modes, 6, 2, 15), "pole_max_real",
    "fraction", "gamma0" | null, "certificate_x" | null, "certificate_scaling" | null, and the level's
    sector set as above}]}``, outer to inner; ``gains`` above are the innermost level's. The loader
    re-checks every stored sector set against the vertex systems and refuses the file when one fails.
``content_sha256``
    SHA-256 of the canonical JSON (sorted keys, compact separators) of the document
    without this key: detects a corrupted file whose numbers still parse.

Errors: :func:`load_artifact` raises :class:`ArtifactError` naming the file and the
field for a missing, truncated or corrupt file, another schema version, a wrong shape,
a non-finite number or a vehicle-hash mismatch.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

import numpy as np
from numpy.typing import NDArray

from interfaces.partitions import PartitionFileError, PartitionSet, partitions_from_dict
from interfaces.schedule import REGION_BOX_AXES as REGION_BOX_AXES  # re-exported: the box's axes
from interfaces.schedule import REGION_BOX_KEYS as REGION_BOX_KEYS
from interfaces.schedule import (
    GainSchedule,
    SectorRegion,
    region_from_json,
    schedule_from_json,
    schedule_to_json,
    verify_schedule,
)
from interfaces.state import N_INPUTS, N_OUTPUTS, N_STATES, STATE_NAMES
from interfaces.weights import N_VERTICES, PolytopeDomain, polytope_weights

SCHEMA_NAME: Final[str] = "hsv-slpv-gains"
SCHEMA_VERSION: Final[int] = 2
"""Written by this version; version 1 (no ``schedule``) is still read."""
READABLE_VERSIONS: Final[tuple[int, ...]] = (1, 2)
METHODS: Final[tuple[str, ...]] = ("pdt", "mpdt", "arbitrary", "lpv")
WEIGHT_TYPE: Final[str] = "bernstein-tp"

N_INTEGRATOR_STATES: Final[int] = N_OUTPUTS
N_FILTER_STATES: Final[int] = 2 * N_INPUTS
N_CL_STATES: Final[int] = N_STATES + N_INTEGRATOR_STATES + N_FILTER_STATES
"""15 closed-loop states."""
N_EXOGENOUS: Final[int] = 4
"""d = [w1, w2, H_r, V_r]."""

CLOSED_LOOP_STATE_NAMES: Final[tuple[str, ...]] = (
    *(f"delta_{n}" for n in STATE_NAMES),
    "int_err_altitude_ft_s",
    "int_err_velocity_ft",
    "filter_phi",
    "filter_phi_dot_per_s",
    "filter_delta_e_rad",
    "filter_delta_e_dot_radps",
)
"""x_cl = [x_delta (9), x_e (2), x_u (4)] (MODEL.md section 3)."""

IDX_XE: Final[int] = N_STATES
"""First integrator state in x_cl."""
IDX_XU: Final[int] = N_STATES + N_INTEGRATOR_STATES
"""First filter state in x_cl."""

TRIM_OUTPUTS: Final[tuple[str, ...]] = ("alpha_rad", "phi", "delta_e_rad", "eta1", "eta2")
TRIM_FORM: Final[str] = "c0 + c1 v + c2 v^2 + c3 h + c4 v h"


class ArtifactError(ValueError):
    """A gains artifact that cannot be used (the message names the file and the field)."""


@dataclass(frozen=True)
class InputLimits:
    """Plant input limits the gains were designed for."""

    phi_min: float
    phi_max: float
    delta_e_min_rad: float
    delta_e_max_rad: float


@dataclass(frozen=True)
class ActuatorFilter:
    """Second-order actuator filter of both channels (MODEL.md section 3).

    Attributes
    ----------
    omega_n_rad_per_s, zeta : float
        Natural frequency and damping (12 rad/s, 0.8 by default).
    a_u : ndarray (4, 4)
    b_u : ndarray (4, 2)
    c_u : ndarray (2, 4)
        x_u' = a_u x_u + b_u v, u_delta = c_u x_u.
    """

    omega_n_rad_per_s: float
    zeta: float
    a_u: NDArray[np.float64]
    b_u: NDArray[np.float64]
    c_u: NDArray[np.float64]


@dataclass(frozen=True)
class TrimTable:
    """Paper-form polynomial fit of the trim over the envelope.

    Attributes
    ----------
    v_center_ftps, v_scale_ftps, h_center_ft, h_scale_ft : float
        Normalisation v = (V - v_center)/v_scale, h = (H - h_center)/h_scale.
    coefficients : ndarray (5, 5)
        Row r: output :data:`TRIM_OUTPUTS` [r]; columns the terms [1, v, v^2, h, v h].
    max_abs_fit_error : ndarray (5,)
        Largest |fit - trim| on the fit grid per output.
    """

    v_center_ftps: float
    v_scale_ftps: float
    h_center_ft: float
    h_scale_ft: float
    coefficients: NDArray[np.float64]
    max_abs_fit_error: NDArray[np.float64]

    def evaluate(self, velocity_ftps: float, altitude_ft: float) -> NDArray[np.float64]:
        """[alpha_rad, phi, delta_e_rad, eta1, eta2] at (V, H) (no clipping)."""
        v = (velocity_ftps - self.v_center_ftps) / self.v_scale_ftps
        h = (altitude_ft - self.h_center_ft) / self.h_scale_ft
        basis = np.array([1.0, v, v * v, h, v * h])
        out: NDArray[np.float64] = self.coefficients @ basis
        return out


@dataclass(frozen=True)
class Certificate:
    """The LMI solution in solver coordinates (x_phys = scaling @ x_solver).

    Attributes
    ----------
    x : ndarray (n_modes, 15, 15)
    w : ndarray (n_modes, 6, 2, 15)
    a : ndarray (n_modes, 6, 15, 15)
    b : ndarray (n_modes, 6, 15, 2)
    c : ndarray (n_modes, 6, 2, 15)
    b1 : ndarray (15, 4)
    alpha, mu : tuple of float
    gamma0 : float
    scaling : ndarray (15, 15)
    common_x : bool
        True when one X serves every mode (arbitrary switching).
    min_margin : float
        Largest eigenvalue over all checked LMI blocks (negative: certified).
    """

    x: NDArray[np.float64]
    w: NDArray[np.float64]
    a: NDArray[np.float64]
    b: NDArray[np.float64]
    c: NDArray[np.float64]
    b1: NDArray[np.float64]
    alpha: tuple[float, ...]
    mu: tuple[float, ...]
    gamma0: float
    scaling: NDArray[np.float64]
    common_x: bool
    min_margin: float


@dataclass(frozen=True)
class SolverInfo:
    """Which solver produced the certificate, how it ended and how long it took."""

    name: str
    status: str
    solve_time_s: float


@dataclass(frozen=True)
class Diagnostics:
    """Figures of merit of the design (informational; not used by the law)."""

    max_gain: float
    max_pole_modulus_rad_per_s: float
    interior_max_eig: float | None
    settings: dict[str, Any] = field(default_factory=dict)




@dataclass(frozen=True)
class CertifiedRegion:
    """The certified saturation-free region of a design (design.synthesis, the region budget).

    From any initial deviation in the box (the other closed-loop states at zero) the linear
    closed loop stays in {x_cl : x_cl^T P_i x_cl <= level} of the active mode, P_i = X_i^-1 in
    physical coordinates, and no input leaves its headroom there.

    Attributes
    ----------
    box : dict of str to float
        Half-widths by :data:`REGION_BOX_KEYS`.
    level : float
        rho: the level of the invariant set {x_cl^T P_i x_cl <= rho}.
    box_level : tuple of float
        Per mode: the box lies in {x_cl^T P_i x_cl <= rho box_level_i}; box_level_i = 1 / growth.
    growth : float
        Largest growth of V across switches (mu_max^Qbar under (M)PDT, 1 for one X).
    input_bound : ndarray (n_modes, 2)
        The certified bound on |u_delta| per mode and channel [phi, delta_e_rad].
    """

    box: dict[str, float]
    level: float
    box_level: tuple[float, ...]
    growth: float
    input_bound: NDArray[np.float64]

    def to_json(self) -> dict[str, Any]:
        """JSON-ready form (the ``certified_region`` of the artifact and of ``--json`` outputs)."""
        return {"box": {k: float(self.box[k]) for k in REGION_BOX_KEYS}, "level": self.level,
                "box_level": list(self.box_level), "growth": self.growth,
                "input_bound": _lst(self.input_bound)}


@dataclass(frozen=True)
class GainsArtifact:
    """Certified switched-LPV gains (see the module docstring for the JSON layout)."""

    method: str
    created_utc: str
    vehicle_name: str
    vehicle_sha256: str
    alpha: tuple[float, ...]
    mu: tuple[float, ...]
    q_max: int
    dwell_time_s: tuple[float, ...]
    gamma0: float
    beta: float
    gamma: float
    partitions: PartitionSet
    domains: tuple[PolytopeDomain, ...]
    gains_physical: NDArray[np.float64]
    input_limits: InputLimits
    actuator_filter: ActuatorFilter
    trim_table: TrimTable
    certificate: Certificate
    solver: SolverInfo
    diagnostics: Diagnostics
    schema_version: int = SCHEMA_VERSION
    certified_region: CertifiedRegion | SectorRegion | None = None
    schedule: GainSchedule | None = None

    @property
    def n_modes(self) -> int:
        """Number of modes (1 for ``"lpv"``)."""
        return int(self.gains_physical.shape[0])

    def gains(self, mode: int) -> NDArray[np.float64]:
        """Vertex gains K_ik of one mode, physical coordinates, shape (6, 2, 15)."""
        self._check_mode(mode)
        out: NDArray[np.float64] = self.gains_physical[mode]
        return out

    def domain(self, mode: int) -> PolytopeDomain:
        """The polytope box of one mode (where its weights and gains are valid)."""
        self._check_mode(mode)
        return self.domains[mode]

    def weights(self, mode: int, velocity_ftps: float, altitude_ft: float) -> NDArray[np.float64]:
        """lambda_k(V, H) of one mode (eq. 4), shape (6,)."""
        return polytope_weights(self.domain(mode), velocity_ftps, altitude_ft)

    def gain_at(self, mode: int, velocity_ftps: float, altitude_ft: float) -> NDArray[np.float64]:
        """K_i(rho) = sum_k lambda_k K_ik (eq. 14), shape (2, 15), physical coordinates."""
        lam = self.weights(mode, velocity_ftps, altitude_ft)
        out: NDArray[np.float64] = np.tensordot(lam, self.gains(mode), axes=1)
        return out

    def trim_at(self, velocity_ftps: float, altitude_ft: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Equilibrium (x_eq (9,), u_eq (2,)) at (V, H) from the trim table.

        Level flight: theta = alpha, Q = 0, eta_i' = 0; H and V of x_eq are the given
        scheduling point. The polynomial is evaluated as is (no clipping).
        """
        alpha, phi, de, eta1, eta2 = (float(c) for c in self.trim_table.evaluate(velocity_ftps, altitude_ft))
        x = np.zeros(N_STATES)
        x[0], x[1], x[2], x[3], x[5], x[7] = altitude_ft, velocity_ftps, alpha, alpha, eta1, eta2
        return x, np.array([phi, de])

    def _check_mode(self, mode: int) -> None:
        if not 0 <= mode < self.n_modes:
            raise IndexError(f"mode {mode} outside 0..{self.n_modes - 1}")


# ---------------------------------------------------------------- serialisation


def _domain_json(d: PolytopeDomain) -> dict[str, float]:
    return {
        "velocity_min_ftps": d.velocity_lo_ftps, "velocity_max_ftps": d.velocity_hi_ftps,
        "altitude_min_ft": d.altitude_lo_ft, "altitude_max_ft": d.altitude_hi_ft,
    }


def _lst(a: NDArray[np.float64]) -> Any:
    return np.asarray(a, dtype=float).tolist()


def _canonical(doc: dict[str, Any]) -> bytes:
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
        "gains": _lst(art.gains_physical),
        "input_limits": {
            "phi_min": art.input_limits.phi_min, "phi_max": art.input_limits.phi_max,
            "delta_e_min_rad": art.input_limits.delta_e_min_rad,
            "delta_e_max_rad": art.input_limits.delta_e_max_rad,
        },
        "actuator_filter": {
            "omega_n_rad_per_s": art.actuator_filter.omega_n_rad_per_s, "zeta": art.actuator_filter.zeta,
            "a_u": _lst(art.actuator_filter.a_u), "b_u": _lst(art.actuator_filter.b_u),
            "c_u": _lst(art.actuator_filter.c_u),
        },
        "trim_table": {
            "form": TRIM_FORM,
            "v_center_ftps": art.trim_table.v_center_ftps, "v_scale_ftps": art.trim_table.v_scale_ftps,
            "h_center_ft": art.trim_table.h_center_ft, "h_scale_ft": art.trim_table.h_scale_ft,
            "outputs": list(TRIM_OUTPUTS),
            "coefficients": _lst(art.trim_table.coefficients),
            "max_abs_fit_error": _lst(art.trim_table.max_abs_fit_error),
        },
        "certificate": {
            "X": _lst(cert.x), "W": _lst(cert.w), "A": _lst(cert.a), "B": _lst(cert.b), "C": _lst(cert.c),
            "B1": _lst(cert.b1), "alpha": list(cert.alpha), "mu": list(cert.mu), "gamma0": cert.gamma0,
            "scaling": _lst(cert.scaling), "common_x": cert.common_x, "min_margin": cert.min_margin,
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
    doc["content_sha256"] = hashlib.sha256(_canonical(doc)).hexdigest()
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


# ---------------------------------------------------------------- validation


class _Reader:
    """Typed field access that names the file and the field on failure."""

    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, where: str, what: str) -> ArtifactError:
        return ArtifactError(f"{self.source}: field '{where}': {what}")

    def table(self, raw: Any, where: str) -> dict[str, Any]:
        if not isinstance(raw, dict):
            raise self.fail(where, "missing or not an object")
        return raw

    def get(self, tab: dict[str, Any], key: str, where: str) -> Any:
        if key not in tab:
            raise self.fail(f"{where}.{key}" if where else key, "missing")
        return tab[key]

    def num(self, tab: dict[str, Any], key: str, where: str) -> float:
        val = self.get(tab, key, where)
        name = f"{where}.{key}" if where else key
        if isinstance(val, bool) or not isinstance(val, (int, float)):
            raise self.fail(name, f"must be a number, got {type(val).__name__}")
        if not math.isfinite(val):
            raise self.fail(name, f"must be finite, got {val!r}")
        return float(val)

    def text(self, tab: dict[str, Any], key: str, where: str) -> str:
        val = self.get(tab, key, where)
        if not isinstance(val, str):
            raise self.fail(f"{where}.{key}" if where else key, "must be a string")
        return val

    def array(self, tab: dict[str, Any], key: str, where: str, shape: tuple[int, ...]) -> NDArray[np.float64]:
        val = self.get(tab, key, where)
        name = f"{where}.{key}" if where else key
        try:
            arr = np.asarray(val, dtype=float)
        except (TypeError, ValueError) as exc:
            raise self.fail(name, f"not a numeric array ({exc})") from exc
        if arr.shape != shape:
            raise self.fail(name, f"shape {arr.shape}, expected {shape}")
        if not np.all(np.isfinite(arr)):
            raise self.fail(name, "contains non-finite values")
        return arr

    def vector(self, tab: dict[str, Any], key: str, where: str, n: int) -> tuple[float, ...]:
        return tuple(float(v) for v in self.array(tab, key, where, (n,)))


def artifact_from_dict(
    doc: Any, source: str = "<artifact>", *, expected_vehicle_sha256: str | None = None,
) -> GainsArtifact:
    """Validate a parsed artifact document and build the :class:`GainsArtifact`.

    Raises
    ------
    ArtifactError
        On any missing, ill-typed, mis-shaped or non-finite field, another schema, a
        vehicle hash other than ``expected_vehicle_sha256`` or a content-hash mismatch.
    """
    r = _Reader(source)
    top = r.table(doc, "<document>")
    if r.get(top, "schema", "") != SCHEMA_NAME:
        raise r.fail("schema", f"expected {SCHEMA_NAME!r}, got {top.get('schema')!r}")
    version = r.get(top, "schema_version", "")
    if isinstance(version, bool) or not isinstance(version, int) or version not in READABLE_VERSIONS:
        raise r.fail("schema_version", f"this loader reads versions {list(READABLE_VERSIONS)}, file has {version!r}")
    method = r.text(top, "method", "")
    if method not in METHODS:
        raise r.fail("method", f"must be one of {METHODS}, got {method!r}")
    created = r.text(top, "created_utc", "")
    veh = r.table(r.get(top, "vehicle", ""), "vehicle")
    vehicle_name = r.text(veh, "name", "vehicle")
    vehicle_sha = r.text(veh, "sha256", "vehicle")
    if expected_vehicle_sha256 is not None and vehicle_sha != expected_vehicle_sha256:
        raise r.fail(
            "vehicle.sha256",
            f"gains were designed for vehicle {vehicle_sha[:12]}..., this vehicle is {expected_vehicle_sha256[:12]}...",
        )
    names = r.get(top, "closed_loop_state_names", "")
    if names != list(CLOSED_LOOP_STATE_NAMES):
        raise r.fail("closed_loop_state_names", f"expected {list(CLOSED_LOOP_STATE_NAMES)}")

    try:
        parts = partitions_from_dict(r.table(r.get(top, "partitions", ""), "partitions"), f"{source} partitions")
    except PartitionFileError as exc:
        raise ArtifactError(f"{source}: field 'partitions': {exc}") from exc
    n = parts.n_modes
    if method == "lpv" and n != 1:
        raise r.fail("partitions", f"method 'lpv' has one mode, file has {n}")

    wts = r.table(r.get(top, "weights", ""), "weights")
    if r.get(wts, "type", "weights") != WEIGHT_TYPE:
        raise r.fail("weights.type", f"expected {WEIGHT_TYPE!r}")
    if (wts.get("velocity_degree"), wts.get("altitude_degree"), wts.get("n_vertices")) != (2, 1, N_VERTICES):
        raise r.fail("weights", f"expected velocity_degree 2, altitude_degree 1, n_vertices {N_VERTICES}")
    doms_raw = r.get(wts, "domains", "weights")
    if not isinstance(doms_raw, list) or len(doms_raw) != n:
        raise r.fail("weights.domains", f"expected a list of {n} boxes")
    domains: list[PolytopeDomain] = []
    for m, dr in enumerate(doms_raw):
        w = f"weights.domains[{m}]"
        dt = r.table(dr, w)
        try:
            domains.append(PolytopeDomain(
                r.num(dt, "velocity_min_ftps", w), r.num(dt, "velocity_max_ftps", w),
                r.num(dt, "altitude_min_ft", w), r.num(dt, "altitude_max_ft", w),
            ))
        except ValueError as exc:
            if isinstance(exc, ArtifactError):
                raise
            raise r.fail(w, str(exc)) from exc

    sw = r.table(r.get(top, "switching", ""), "switching")
    alpha = r.vector(sw, "alpha", "switching", n)
    mu = r.vector(sw, "mu", "switching", n)
    q_raw = r.get(sw, "q_max", "switching")
    if isinstance(q_raw, bool) or not isinstance(q_raw, int) or q_raw < 0:
        raise r.fail("switching.q_max", f"must be a non-negative integer, got {q_raw!r}")
    dwell = r.vector(sw, "dwell_time_s", "switching", n)
    if any(a <= 0 for a in alpha) or any(x < 1.0 for x in mu) or any(t < 0 for t in dwell):
        raise r.fail("switching", "needs alpha > 0, mu >= 1, dwell_time_s >= 0")

    perf = r.table(r.get(top, "performance", ""), "performance")
    gamma0 = r.num(perf, "gamma0", "performance")
    beta = r.num(perf, "beta", "performance")
    gamma = r.num(perf, "gamma", "performance")

    gains = r.array(top, "gains", "", (n, N_VERTICES, N_INPUTS, N_CL_STATES))

    lim = r.table(r.get(top, "input_limits", ""), "input_limits")
    limits = InputLimits(
        r.num(lim, "phi_min", "input_limits"), r.num(lim, "phi_max", "input_limits"),
        r.num(lim, "delta_e_min_rad", "input_limits"), r.num(lim, "delta_e_max_rad", "input_limits"),
    )
    if not (limits.phi_max > limits.phi_min and limits.delta_e_max_rad > limits.delta_e_min_rad):
        raise r.fail("input_limits", "empty input range")

    af = r.table(r.get(top, "actuator_filter", ""), "actuator_filter")
    filt = ActuatorFilter(
        r.num(af, "omega_n_rad_per_s", "actuator_filter"), r.num(af, "zeta", "actuator_filter"),
        r.array(af, "a_u", "actuator_filter", (N_FILTER_STATES, N_FILTER_STATES)),
        r.array(af, "b_u", "actuator_filter", (N_FILTER_STATES, N_INPUTS)),
        r.array(af, "c_u", "actuator_filter", (N_INPUTS, N_FILTER_STATES)),
    )

    tt = r.table(r.get(top, "trim_table", ""), "trim_table")
    if r.get(tt, "outputs", "trim_table") != list(TRIM_OUTPUTS):
        raise r.fail("trim_table.outputs", f"expected {list(TRIM_OUTPUTS)}")
    trim_tab = TrimTable(
        r.num(tt, "v_center_ftps", "trim_table"), r.num(tt, "v_scale_ftps", "trim_table"),
        r.num(tt, "h_center_ft", "trim_table"), r.num(tt, "h_scale_ft", "trim_table"),
        r.array(tt, "coefficients", "trim_table", (len(TRIM_OUTPUTS), 5)),
        r.array(tt, "max_abs_fit_error", "trim_table", (len(TRIM_OUTPUTS),)),
    )
    if trim_tab.v_scale_ftps == 0 or trim_tab.h_scale_ft == 0:
        raise r.fail("trim_table", "zero normalisation scale")

    ct = r.table(r.get(top, "certificate", ""), "certificate")
    common = r.get(ct, "common_x", "certificate")
    if not isinstance(common, bool):
        raise r.fail("certificate.common_x", "must be true or false")
    ns, nv = N_CL_STATES, N_VERTICES
    cert = Certificate(
        x=r.array(ct, "X", "certificate", (n, ns, ns)),
        w=r.array(ct, "W", "certificate", (n, nv, N_INPUTS, ns)),
        a=r.array(ct, "A", "certificate", (n, nv, ns, ns)),
        b=r.array(ct, "B", "certificate", (n, nv, ns, N_INPUTS)),
        c=r.array(ct, "C", "certificate", (n, nv, N_OUTPUTS, ns)),
        b1=r.array(ct, "B1", "certificate", (ns, N_EXOGENOUS)),
        alpha=r.vector(ct, "alpha", "certificate", n),
        mu=r.vector(ct, "mu", "certificate", n),
        gamma0=r.num(ct, "gamma0", "certificate"),
        scaling=r.array(ct, "scaling", "certificate", (ns, ns)),
        common_x=common,
        min_margin=r.num(ct, "min_margin", "certificate"),
    )

    sv = r.table(r.get(top, "solver", ""), "solver")
    solver = SolverInfo(r.text(sv, "name", "solver"), r.text(sv, "status", "solver"),
                        r.num(sv, "solve_time_s", "solver"))

    dg = r.table(r.get(top, "diagnostics", ""), "diagnostics")
    interior_raw = r.get(dg, "interior_max_eig", "diagnostics")
    interior = None if interior_raw is None else r.num(dg, "interior_max_eig", "diagnostics")
    settings = dg.get("settings", {})
    if not isinstance(settings, dict):
        raise r.fail("diagnostics.settings", "must be an object")
    diag = Diagnostics(
        r.num(dg, "max_gain", "diagnostics"), r.num(dg, "max_pole_modulus_rad_per_s", "diagnostics"),
        interior, settings,
    )

    region: CertifiedRegion | SectorRegion | None = None
    if "certified_region" in top:
        rg = r.table(r.get(top, "certified_region", ""), "certified_region")
        if rg.get("certificate") == "sector":
            region = region_from_json(r, rg, n, N_VERTICES, REGION_BOX_KEYS)
        else:
            region = _saturation_free_region(r, rg, n)
    schedule = None
    if "schedule" in top:
        if version < 2:
            raise r.fail("schedule", "a version-1 artifact has no schedule")
        schedule = schedule_from_json(r, top["schedule"], n, N_VERTICES, N_CL_STATES)

    digest = r.text(top, "content_sha256", "")
    if hashlib.sha256(_canonical(top)).hexdigest() != digest:
        raise r.fail("content_sha256", "does not match the content (file corrupted or edited by hand)")

    art = GainsArtifact(
        method=method, created_utc=created, vehicle_name=vehicle_name, vehicle_sha256=vehicle_sha,
        alpha=alpha, mu=mu, q_max=q_raw, dwell_time_s=dwell, gamma0=gamma0, beta=beta, gamma=gamma,
        partitions=parts, domains=tuple(domains), gains_physical=gains, input_limits=limits,
        actuator_filter=filt, trim_table=trim_tab, certificate=cert, solver=solver, diagnostics=diag,
        schema_version=version, certified_region=region, schedule=schedule,
    )
    if schedule is not None:
        t = cert.scaling
        t_inv = np.linalg.inv(t)
        a_phys = np.einsum("ij,mkjl,lp->mkip", t, cert.a, t_inv)
        failures = verify_schedule(schedule, region if isinstance(region, SectorRegion) else None, gains, a_phys,
                                   t @ cert.b[0, 0])
        if failures:
            raise r.fail("schedule", "the sector certificates do not hold: " + "; ".join(failures))
    return art


def _saturation_free_region(r: _Reader, rg: dict[str, Any], n: int) -> CertifiedRegion:
    """The ``certified_region`` of the region formulation (saturation-free box)."""
    bx = r.table(r.get(rg, "box", "certified_region"), "certified_region.box")
    box = {k: r.num(bx, k, "certified_region.box") for k in REGION_BOX_KEYS}
    region = CertifiedRegion(
        box=box, level=r.num(rg, "level", "certified_region"),
        box_level=r.vector(rg, "box_level", "certified_region", n),
        growth=r.num(rg, "growth", "certified_region"),
        input_bound=r.array(rg, "input_bound", "certified_region", (n, N_INPUTS)),
    )
    if any(v < 0 for v in box.values()) or not region.level > 0 or region.growth < 1:
        raise r.fail("certified_region", "needs box half-widths >= 0, level > 0 and growth >= 1")
    return region


def load_artifact(path: str | Path, *, expected_vehicle_sha256: str | None = None) -> GainsArtifact:
    """Read and validate a gains artifact.

    Parameters
    ----------
    path : str or Path
        The JSON file.
    expected_vehicle_sha256 : str, optional
        Refuse gains designed for another vehicle (``VehicleParams.sha256()``).

    Raises
    ------
    ArtifactError
        Naming the file and the field (see :func:`artifact_from_dict`).
    """
    p = Path(path)
    try:
        text = p.read_text()
    except FileNotFoundError as exc:
        raise ArtifactError(f"{p}: gains artifact not found") from exc
    except (OSError, UnicodeDecodeError) as exc:
        raise ArtifactError(f"{p}: cannot read the gains artifact: {exc}") from exc
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ArtifactError(f"{p}: not valid JSON (truncated or corrupt file): {exc}") from exc
    return artifact_from_dict(doc, str(p), expected_vehicle_sha256=expected_vehicle_sha256)
