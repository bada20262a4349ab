"""The gains artifact's schema: its constants, its dataclasses and the JSON layout they map to.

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
    eigenvalue over all checked blocks (negative: certified). ``alpha``, ``mu`` and ``gamma0``
    repeat ``switching`` and ``performance`` so that the object stands alone; a file whose copies
    differ is refused (it would certify one problem and fly another).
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
Writing is :mod:`interfaces.artifact_write`, reading and checking :mod:`interfaces.artifact_read`;
:mod:`interfaces.artifact` is the public face of all three.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Final

import numpy as np

from interfaces.arrays import FloatArray
from interfaces.paper_form import NormalisedBasis
from interfaces.partitions import PartitionSet
from interfaces.schedule import REGION_BOX_KEYS, GainSchedule, SectorRegion
from interfaces.state import N_INPUTS, N_OUTPUTS, N_STATES, STATE_NAMES
from interfaces.weights import PolytopeDomain, polytope_weights

__all__ = [
    "CLOSED_LOOP_STATE_NAMES", "IDX_XE", "IDX_XU", "METHODS", "N_CL_STATES", "N_EXOGENOUS", "SCHEMA_VERSION",
    "TRIM_OUTPUTS", "ActuatorFilter", "ArtifactError", "Certificate", "CertifiedRegion", "Diagnostics",
    "GainsArtifact", "InputLimits", "SolverInfo", "TrimTable",
]
"""What callers use, through :mod:`interfaces.artifact` (the rest serves the reader and the writer)."""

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


def as_json_list(a: FloatArray) -> Any:
    """An array as nested lists of floats (row major), the artifact's form of a matrix."""
    return np.asarray(a, dtype=float).tolist()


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
    a_u: FloatArray
    b_u: FloatArray
    c_u: FloatArray


@dataclass(frozen=True)
class TrimTable(NormalisedBasis):
    """Paper-form polynomial fit of the trim over the envelope (:mod:`interfaces.paper_form`).

    Attributes
    ----------
    v_center_ftps, v_scale_ftps, h_center_ft, h_scale_ft : float
        Normalisation v = (V - v_center)/v_scale, h = (H - h_center)/h_scale (:class:`NormalisedBasis`).
    coefficients : ndarray (5, 5)
        Row r: output :data:`TRIM_OUTPUTS` [r]; columns the terms [1, v, v^2, h, v h].
    max_abs_fit_error : ndarray (5,)
        Largest |fit - trim| on the fit grid per output.
    """

    coefficients: FloatArray
    max_abs_fit_error: FloatArray

    def evaluate(self, velocity_ftps: float, altitude_ft: float) -> FloatArray:
        """[alpha_rad, phi, delta_e_rad, eta1, eta2] at (V, H) (no clipping)."""
        out: FloatArray = self.coefficients @ self.basis(velocity_ftps, altitude_ft)
        return out


@dataclass(frozen=True)
class Certificate:
    """The LMI solution in solver coordinates (x_phys = scaling @ x_solver).

    The LMIs' alpha, mu and gamma0 are the artifact's own (:attr:`GainsArtifact.alpha`, ``mu``,
    ``gamma0``), held there once; the JSON repeats them in its ``certificate`` object, and reading
    refuses a file whose two copies differ.

    Attributes
    ----------
    x : ndarray (n_modes, 15, 15)
    w : ndarray (n_modes, 6, 2, 15)
    a : ndarray (n_modes, 6, 15, 15)
    b : ndarray (n_modes, 6, 15, 2)
    c : ndarray (n_modes, 6, 2, 15)
    b1 : ndarray (15, 4)
    scaling : ndarray (15, 15)
    common_x : bool
        True when one X serves every mode (arbitrary switching).
    min_margin : float
        Largest eigenvalue over all checked LMI blocks (negative: certified).
    """

    x: FloatArray
    w: FloatArray
    a: FloatArray
    b: FloatArray
    c: FloatArray
    b1: FloatArray
    scaling: FloatArray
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
    input_bound: FloatArray

    def to_json(self) -> dict[str, Any]:
        """JSON-ready form (the ``certified_region`` of the artifact and of ``--json`` outputs)."""
        return {"box": {k: float(self.box[k]) for k in REGION_BOX_KEYS}, "level": self.level,
                "box_level": list(self.box_level), "growth": self.growth,
                "input_bound": as_json_list(self.input_bound)}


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
    gains_physical: FloatArray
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

    def gains(self, mode: int) -> FloatArray:
        """Vertex gains K_ik of one mode, physical coordinates, shape (6, 2, 15)."""
        self._check_mode(mode)
        out: FloatArray = self.gains_physical[mode]
        return out

    def domain(self, mode: int) -> PolytopeDomain:
        """The polytope box of one mode (where its weights and gains are valid)."""
        self._check_mode(mode)
        return self.domains[mode]

    def weights(self, mode: int, velocity_ftps: float, altitude_ft: float) -> FloatArray:
        """lambda_k(V, H) of one mode (eq. 4), shape (6,)."""
        return polytope_weights(self.domain(mode), velocity_ftps, altitude_ft)

    def gain_at(self, mode: int, velocity_ftps: float, altitude_ft: float) -> FloatArray:
        """K_i(rho) = sum_k lambda_k K_ik (eq. 14), shape (2, 15), physical coordinates."""
        lam = self.weights(mode, velocity_ftps, altitude_ft)
        out: FloatArray = np.tensordot(lam, self.gains(mode), axes=1)
        return out

    def trim_at(self, velocity_ftps: float, altitude_ft: float) -> tuple[FloatArray, FloatArray]:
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
