"""Certified switched-LPV gains under PDT / MPDT switching, and the paper's baselines.

Entry point :func:`synthesize` (keyword-only). The design, for every method:

1. Augment every vertex of every partition polytope (:mod:`design.augment`); for
   ``"lpv"`` one polytope covers the whole envelope.
2. Change state coordinates for the solver, x_phys = T x_solver with T diagonal
   (:data:`STATE_SCALE`), keeping d and z in physical units so that gamma0 keeps its
   meaning. The gain bound K X K^T <= kappa I is invariant under the change; the bound
   X >= x_min I is stated in solver coordinates.
3. Exploit the cascade structure of the default model (``structured=True``): the
   flexible states are driven by the rigid body but feed nothing back and are not in z.
   We take K = 0 on the flexible states and X_i = blockdiag(X_i,rigid, X_i,flex): the LMIs
   are solved on the 11 rigid states and X_i,flex = t P is lifted in closed form
   (:mod:`design.cascade`), or, where that lift does not apply, the 15-state problem is
   solved with the block-diagonal X (:class:`design.lmi.FixedStates`). Either way the result
   is a certificate of eq. (15)/(17) as it stands, checked on the 15 states; the flexible
   modes stay exactly where they are in open loop (their sensors are not needed either).
   When the model couples the flexible states back into the rest, the full problem is
   solved instead.
4. Two-step design (MODEL.md section 4): minimise g = gamma0^2 with the gain bounded by
   ``kappa_cap`` (minimising gamma0 alone has no minimiser: its infimum, about 1, needs
   unbounded gains); then fix gamma0 = ``gamma0_factor`` x that optimum and minimise kappa
   (``formulation="paper"``) or the guaranteed cost over the cost box (the default, section 8
   of docs/synthesis.md; the saturation budget adds the certified box and input bound).
5. Check the certificate with numpy (:mod:`design.certificate`); refuse it on failure.
6. Dwell times and gamma (:mod:`design.dwell`), the trim table, and the artifact.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import multiprocessing
import time
import tomllib
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from design.augment import AugmentedPolytope, FilterMatrices, actuator_filter, augment_polytope
from design.cascade import lift_flexible, plan_cascade, rigid_data
from design.certificate import CertificateReport, check_certificate
from design.dwell import default_dwell_times, dwell_time_bounds, gamma_bound, q_bar
from design.lmi import (
    FixedStates,
    GainBound,
    LMIData,
    LMIInfeasible,
    LMISolution,
    PoleRegion,
    SolverOptions,
    solve_lmi,
)
from design.lpv import LPVModel, fit_lpv
from design.polytope import build_polytope, build_polytopes
from interfaces.artifact import (
    IDX_XU,
    METHODS,
    N_CL_STATES,
    REGION_BOX_AXES,
    TRIM_OUTPUTS,
    ActuatorFilter,
    Certificate,
    CertifiedRegion,
    Diagnostics,
    GainsArtifact,
    InputLimits,
    SolverInfo,
    TrimTable,
)
from interfaces.partitions import Partition, PartitionSet
from interfaces.state import N_OUTPUTS
from interfaces.weights import PolytopeDomain
from plant_sim.params import VehicleParams

Progress = Callable[[str], None]

STATE_SCALE: tuple[float, ...] = (
    1.0, 1.0,                      # H ft, V ft/s: z is measured in these units
    1e-4, 1e-4, 1e-4,              # alpha rad, theta rad, Q rad/s
    1e-3, 2e-2, 2e-4, 1e-2,        # eta1, eta1_dot, eta2, eta2_dot
    1.0, 1.0,                      # integrals of the H and V errors (ft s, ft)
    1e-3, 1e-2, 5e-4, 5e-3,        # f_phi, f_phi_dot, f_de rad, f_de_dot rad/s
)
"""Solver unit of each closed-loop state, in physical units: the state change that a 1 ft
(1 ft/s) tracking excursion typically produces (MODEL.md: the raw model spans ten
orders of magnitude)."""

SOLVER_BALANCE: tuple[float, ...] = (
    1.0, 1.0, 32.0, 32.0, 128.0, 400.0, 400.0, 400.0, 400.0, 8.0, 8.0, 128.0, 128.0, 128.0, 128.0,
)
"""Extra diagonal equilibration of the solver coordinates (x_design = diag(SOLVER_BALANCE) x_solver),
about sqrt(X_ii) of a typical solution in design coordinates, so that the solver sees X_ii ~ 1
and the eigenvalue margins are meaningful. Pure numerics: the bound X >= x_min I stays stated in
the design coordinates of :data:`STATE_SCALE`."""

RIGID = (0, 1, 2, 3, 4, 9, 10, 11, 12, 13, 14)
"""x_cl indices of the rigid body, the integrators and the filter."""
FLEX = (5, 6, 7, 8)
"""x_cl indices of the flexible states."""


class SynthesisError(RuntimeError):
    """The design could not be certified (infeasible, or the certificate check failed)."""


BOX_AXES: tuple[tuple[str, int, float], ...] = tuple((k, idx, unit) for k, (idx, unit) in REGION_BOX_AXES.items())
"""The axes of the certified deviation box (interfaces.artifact.REGION_BOX_AXES): key, closed-loop
state index, factor to the state's unit."""


@dataclass(frozen=True)
class RegionBudget:
    """The saturation budget: one for all four designs (the same set, bounds and effort weights).

    The closed loop must keep every input inside its headroom from any initial deviation in
    the box (the other closed-loop states at zero: integrators and filter start empty, the
    flexible modes at their trim), with a margin for the nonlinear plant (``headroom_fraction``).

    Besides the certified box, the budget sets the performance output and the cost box that
    step 2 of the design minimises the guaranteed cost over (Petersen's guaranteed-cost
    control: with d = 0 the z rows of eq. (15)/(17) make V(x0) a bound on the energy of z).
    The defaults are LQR-like weights (z = [0.01 H, 0.1 V, 10 v_phi, 100 v_de]) and the
    one-offset-at-a-time acceptance set of the saturation issue as the cost box; the
    docs/synthesis.md section on the certified region gives the measurements behind them.

    Attributes
    ----------
    alpha_deg, theta_deg, q_degps, altitude_ft, velocity_ftps : float
        Half-widths of the certified deviation box (physical units).
    headroom_fraction : float
        Share of the distance to each input limit, at the worst trim of the mode, that the
        linear certificate may use (the rest covers the nonlinear plant and the LPV fit).
    elevator_share : float
        A further share of that headroom for the elevator.
    effort_phi, effort_delta_e_per_rad : float
        Weights of the controller output v (the actuator filter's input) in the performance
        output z = [w_H H, w_V V, r_phi v_phi, r_de v_de].
    weight_altitude_per_ft, weight_velocity_per_ftps : float
        w_H and w_V of z (the paper's z is [H, V]: both 1).
    elevator_gain_weight : float
        R = diag(1, this) in a kappa step 2: R K X K^T R <= kappa I.
    cost_points : {"vertices", "axes"}
        The cost box's vertices (one of each +- pair) or its face centres.
    cost_alpha_deg, cost_theta_deg, cost_q_degps, cost_altitude_ft, cost_velocity_ftps : float
        Half-widths of the cost box (all 0: the certified box).
    """

    alpha_deg: float = 0.01
    theta_deg: float = 0.01
    q_degps: float = 0.03
    altitude_ft: float = 1.5
    velocity_ftps: float = 0.6
    headroom_fraction: float = 0.8
    elevator_share: float = 1.0
    effort_phi: float = 10.0
    effort_delta_e_per_rad: float = 100.0
    weight_altitude_per_ft: float = 0.01
    weight_velocity_per_ftps: float = 0.1
    elevator_gain_weight: float = 1.0
    cost_points: str = "vertices"
    cost_alpha_deg: float = 1.0
    cost_theta_deg: float = 1.0
    cost_q_degps: float = 2.0
    cost_altitude_ft: float = 200.0
    cost_velocity_ftps: float = 50.0

    def __post_init__(self) -> None:
        if self.cost_points not in ("vertices", "axes"):
            raise ValueError(f"cost_points must be 'vertices' or 'axes', got {self.cost_points!r}")
        for name, value in dataclasses.asdict(self).items():
            if name == "cost_points":
                continue
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"region budget {name} must be finite and >= 0, got {value!r}")
        for name in ("headroom_fraction", "elevator_share"):
            if not 0 < getattr(self, name) <= 1:
                raise ValueError(f"{name} must be in (0, 1], got {getattr(self, name)!r}")

    def box(self) -> dict[str, float]:
        """The box half-widths by axis name (as in ``certified_region``)."""
        return {key: float(getattr(self, key)) for key, _, _ in BOX_AXES}

    def cost_box(self) -> dict[str, float]:
        """The box of the guaranteed-cost objective: the ``cost_*`` half-widths, or the certified box."""
        cost = {key: float(getattr(self, f"cost_{key}")) for key, _, _ in BOX_AXES}
        return cost if any(v > 0 for v in cost.values()) else self.box()

    def cost_point_set(self, n_states: int) -> NDArray[np.float64]:
        """The points of the guaranteed-cost objective (``cost_points``: box vertices or face centres)."""
        box = self.cost_box()
        return axis_points(box, n_states) if self.cost_points == "axes" else box_vertices(box, n_states)

    def box_vertices(self, n_states: int) -> NDArray[np.float64]:
        """One vertex of each +- pair of the certified box, physical closed-loop coordinates (n_box, n_states)."""
        return box_vertices(self.box(), n_states)


def axis_points(box: dict[str, float], n_states: int) -> NDArray[np.float64]:
    """A box's face centres (one axis at a time, both signs), physical closed-loop coordinates."""
    out = []
    for key, idx, unit in BOX_AXES:
        for sgn in (1.0, -1.0):
            if box[key] > 0:
                v = np.zeros(n_states)
                v[idx] = sgn * box[key] * unit
                out.append(v)
    return np.array(out) if out else np.zeros((0, n_states))


def box_vertices(box: dict[str, float], n_states: int) -> NDArray[np.float64]:
    """One vertex of each +- pair of a box (half-widths by :data:`BOX_AXES` key), physical coordinates."""
    half = [(idx, box[key] * unit) for key, idx, unit in BOX_AXES if box[key] > 0]
    if not half:
        return np.zeros((0, n_states))
    out = []
    for signs in itertools.product((1.0, -1.0), repeat=len(half) - 1):
        v = np.zeros(n_states)
        for (idx, h), sgn in zip(half, (1.0, *signs), strict=True):
            v[idx] = sgn * h
        out.append(v)
    return np.array(out)


@dataclass(frozen=True)
class DesignSettings:
    """Everything that defines one design (defaults: the paper's parameters, our choices).

    Attributes
    ----------
    method : {"pdt", "mpdt", "arbitrary", "lpv"}
    alpha, mu : tuple of float
        Per mode (PDT: equal values). Arbitrary and LPV use mu = 1 (one X).
    q_max : int
        Q_max of Lemma 1.
    dwell_time_s : tuple of float or None
        Dwell times at which gamma = beta gamma0 is evaluated; default twice the bounds.
    gamma0_factor : float
        Step 2 fixes gamma0 = gamma0_factor x the step-1 optimum.
    kappa_cap : float
        Gain bound K X K^T <= kappa_cap I during step 1.
    x_min : float
        X_i >= x_min I in the design coordinates of :data:`STATE_SCALE`.
    pole_region : PoleRegion
        Closed-loop pole region at every vertex.
    structured : bool
        Exploit the structure (cascade reduction, Schur fold, solver settings) or solve the
        full 15-state problem with 21 x 21 blocks and the solver's tight defaults.
    scaled : bool
        Solve in scaled, equilibrated coordinates or in physical ones. Ours: both True;
        the straightforward formulation: both False.
    solver : SolverOptions
    interior_samples : int
        Random interior points per mode in the certificate check.
    region : RegionBudget or None
        The saturation budget (certified box, input headroom, control effort in z); None
        for the paper's LMIs alone.
    step2_objective : {"kappa", "cost"}
        Step 2 at the fixed gamma0: minimise the gain bound kappa (the paper's two-step design),
        or the guaranteed cost max_v v^T X_i^-1 v >= integral |z|^2 over the box vertices
        (needs a region budget with a box).
    """

    method: str
    alpha: tuple[float, ...]
    mu: tuple[float, ...]
    q_max: int = 3
    dwell_time_s: tuple[float, ...] | None = None
    gamma0_factor: float = 1.2
    kappa_cap: float = 1.0
    x_min: float = 1e-2
    pole_region: PoleRegion = field(default_factory=lambda: PoleRegion(max_real_part=-0.1))
    structured: bool = True
    scaled: bool = True
    solver: SolverOptions = field(default_factory=SolverOptions)
    interior_samples: int = 200
    region: RegionBudget | None = None
    step2_objective: str = "kappa"

    def to_json(self) -> dict[str, Any]:
        """JSON-ready settings (stored in the artifact's diagnostics)."""
        return {
            "method": self.method, "alpha": list(self.alpha), "mu": list(self.mu), "q_max": self.q_max,
            "dwell_time_s": None if self.dwell_time_s is None else list(self.dwell_time_s),
            "gamma0_factor": self.gamma0_factor, "kappa_cap": self.kappa_cap, "x_min": self.x_min,
            "pole_region": self.pole_region.to_json(), "structured": self.structured, "scaled": self.scaled,
            "solver": self.solver.name, "solver_margin": self.solver.margin,
            "interior_samples": self.interior_samples, "state_scale": list(STATE_SCALE),
            "solver_balance": list(SOLVER_BALANCE),
            "region": None if self.region is None else dataclasses.asdict(self.region),
            "step2_objective": self.step2_objective,
        }


FORMULATIONS: tuple[str, ...] = ("region", "paper")
"""``"region"`` (default): the paper's LMIs plus the saturation budget (:class:`RegionBudget`),
step 2 minimising the guaranteed cost over the cost box, pole region Re < -0.025, gamma0 twice its
optimum. ``"paper"``: the paper's LMIs alone, step 2 minimising the gain bound kappa,
Re < -0.1, gamma0 1.2 times its optimum (the designs before the budget)."""


def default_settings(method: str, n_modes: int = 3, formulation: str = "region", **overrides: Any) -> DesignSettings:
    """The paper's parameters: PDT alpha 0.005, mu 1.65; MPDT alpha [0.005, 0.007, 0.009]; Q_max 3.

    Arbitrary switching and the single LPV controller use alpha = 0.005 and mu = 1. The
    ``formulation`` (:data:`FORMULATIONS`) sets the budget, step 2's objective, the pole region
    and the gamma0 factor; ``overrides`` replace any field after that.
    """
    if formulation not in FORMULATIONS:
        raise ValueError(f"formulation must be one of {FORMULATIONS}, got {formulation!r}")
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    if method == "pdt":
        alpha, mu = (0.005,) * n_modes, (1.65,) * n_modes
    elif method == "mpdt":
        base = (0.005, 0.007, 0.009)
        alpha = base if n_modes == 3 else tuple(np.linspace(0.005, 0.009, n_modes).tolist())
        mu = (1.65,) * n_modes
    elif method == "arbitrary":
        alpha, mu = (0.005,) * n_modes, (1.0,) * n_modes
    else:
        alpha, mu = (0.005,), (1.0,)
    chosen = DesignSettings(method=method, alpha=alpha, mu=mu)
    if formulation == "region":
        chosen = dataclasses.replace(chosen, region=RegionBudget(), step2_objective="cost", gamma0_factor=2.0,
                                     pole_region=PoleRegion(max_real_part=-0.025))
    return dataclasses.replace(chosen, **overrides)


@dataclass(frozen=True)
class SynthesisResult:
    """A certified design: the artifact, its certificate report and the two solves.

    ``total_time_s`` is the wall time of :func:`synthesize` and ``cpu_time_s`` the CPU time
    of the process over the same span (independent of other jobs on the machine).
    """

    artifact: GainsArtifact
    report: CertificateReport
    step1: LMISolution
    step2: LMISolution
    total_time_s: float
    cpu_time_s: float = 0.0

    def summary(self) -> dict[str, Any]:
        """The JSON printed by ``hsv design synthesize --json``."""
        a = self.artifact
        return {
            "method": a.method, "n_modes": a.n_modes, "gamma0": a.gamma0, "gamma0_opt": self.step1.gamma0,
            "gamma": a.gamma, "beta": a.beta, "alpha": list(a.alpha), "mu": list(a.mu), "q_max": a.q_max,
            "dwell_time_s": list(a.dwell_time_s),
            "dwell_time_used_s": a.diagnostics.settings.get("dwell_time_used_s"),
            "certificate_min_margin": self.report.min_margin,
            "interior_max_eig": self.report.interior_max_eig,
            "solve_time_s": self.step1.solve_time_s + self.step2.solve_time_s,
            "build_time_s": self.step1.build_time_s + self.step2.build_time_s,
            "total_time_s": self.total_time_s, "cpu_time_s": self.cpu_time_s,
            "status": self.step2.status, "status_step1": self.step1.status, "solver": self.step2.solver,
            "kappa": self.step2.kappa, "guaranteed_cost": self.step2.cost,
            "formulation": "paper" if a.certified_region is None else "region",
            "max_gain": a.diagnostics.max_gain, "max_pole_modulus": a.diagnostics.max_pole_modulus_rad_per_s,
            "max_closed_loop_real_part": float(self.report.closed_loop_max_real.max()),
            "vehicle_sha256": a.vehicle_sha256,
            "certified_region": None if a.certified_region is None else a.certified_region.to_json(),
        }


class BudgetFileError(ValueError):
    """A budget file that cannot be read or holds a bad value (the message names the file and key)."""


_BUDGET_TABLES: dict[str, tuple[str, ...]] = {
    "box": tuple(key for key, _, _ in BOX_AXES),
    "cost_box": (*(key for key, _, _ in BOX_AXES), "points"),
    "inputs": ("headroom_fraction", "elevator_share"),
    "performance": ("weight_altitude_per_ft", "weight_velocity_per_ftps", "effort_phi", "effort_delta_e_per_rad",
                    "elevator_gain_weight"),
    "pole_region": ("max_real_part",),
}


def load_budget(path: str | Path) -> tuple[RegionBudget, PoleRegion | None]:
    """Read a budget file (TOML; ``design/data/budget_example.toml`` shows every key).

    Returns the :class:`RegionBudget` and the pole region it asks for (None: the default).

    Raises
    ------
    BudgetFileError
        Missing or malformed file, an unknown table or key, a non-numeric or out-of-range value.
    """
    p = Path(path)
    try:
        raw = tomllib.loads(p.read_text())
    except FileNotFoundError as exc:
        raise BudgetFileError(f"{p}: budget file not found") from exc
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise BudgetFileError(f"{p}: cannot read the budget file: {exc}") from exc
    values: dict[str, Any] = {}
    pole: PoleRegion | None = None
    for table, body in raw.items():
        if table not in _BUDGET_TABLES or not isinstance(body, dict):
            raise BudgetFileError(f"{p}: unknown table [{table}] (expected {sorted(_BUDGET_TABLES)})")
        for key, val in body.items():
            if key not in _BUDGET_TABLES[table]:
                raise BudgetFileError(f"{p}: [{table}] has no key {key!r} (expected {list(_BUDGET_TABLES[table])})")
            if table == "cost_box" and key == "points":
                if val not in ("vertices", "axes"):
                    raise BudgetFileError(f"{p}: [cost_box] points must be 'vertices' or 'axes', got {val!r}")
                values["cost_points"] = val
                continue
            if isinstance(val, bool) or not isinstance(val, int | float) or not math.isfinite(val):
                raise BudgetFileError(f"{p}: [{table}] {key} must be a finite number, got {val!r}")
            if table == "pole_region":
                if not val < 0:
                    raise BudgetFileError(f"{p}: [pole_region] max_real_part must be negative, got {val!r}")
                pole = PoleRegion(max_real_part=float(val))
            else:
                values[f"cost_{key}" if table == "cost_box" else key] = float(val)
    try:
        return RegionBudget(**values), pole
    except ValueError as exc:
        raise BudgetFileError(f"{p}: {exc}") from exc


def envelope_partition_set(partitions: PartitionSet) -> PartitionSet:
    """One partition covering the whole envelope (the single LPV controller)."""
    e = partitions.envelope
    box = PolytopeDomain(e.velocity_min_ftps, e.velocity_max_ftps, e.altitude_min_ft, e.altitude_max_ft)
    return PartitionSet(e, (Partition("envelope", box, box),), 0.0, 0.0)


def fit_trim_table(lpv: LPVModel) -> TrimTable:
    """Least-squares fit of [alpha, phi, delta_e, eta1, eta2] on the LPV trim grid (paper form)."""
    rows, targets = [], []
    for i, v in enumerate(lpv.grid.velocities_ftps):
        for j, h in enumerate(lpv.grid.altitudes_ft):
            tp = lpv.grid.points[i][j]
            rows.append(lpv.basis(float(v), float(h)))
            targets.append([tp.alpha_rad, tp.phi, tp.delta_e_rad, tp.eta1, tp.eta2])
    phi = np.array(rows)
    y = np.array(targets)
    coef, *_ = np.linalg.lstsq(phi, y, rcond=None)
    err = np.max(np.abs(phi @ coef - y), axis=0)
    assert len(TRIM_OUTPUTS) == y.shape[1]
    return TrimTable(lpv.v_center_ftps, lpv.v_scale_ftps, lpv.h_center_ft, lpv.h_scale_ft, coef.T.copy(), err)


def input_headroom(trim_table: TrimTable, domain: PolytopeDomain, limits: InputLimits,
                   n_grid: int = 9) -> NDArray[np.float64]:
    """Distance from the trim input to the nearer limit, per channel, at the worst trim of a domain.

    The trim table (its polynomial fit of the level-flight trims) is evaluated on an
    ``n_grid`` x ``n_grid`` grid over the domain; returns [phi, delta_e_rad].
    """
    lo = np.array([limits.phi_min, limits.delta_e_min_rad])
    hi = np.array([limits.phi_max, limits.delta_e_max_rad])
    worst = np.full(2, np.inf)
    for v in np.linspace(domain.velocity_lo_ftps, domain.velocity_hi_ftps, n_grid):
        for h in np.linspace(domain.altitude_lo_ft, domain.altitude_hi_ft, n_grid):
            out = trim_table.evaluate(float(v), float(h))
            u = np.array([out[TRIM_OUTPUTS.index("phi")], out[TRIM_OUTPUTS.index("delta_e_rad")]])
            worst = np.minimum(worst, np.minimum(hi - u, u - lo))
    if not np.all(worst > 0):
        raise SynthesisError(f"a trim input of the domain {domain} is at or beyond its limit (headroom {worst})")
    return worst


def growth_level(s: DesignSettings) -> float:
    """1 / (the largest growth of V across switches): mu_max^Qbar under (M)PDT (Lemma 2), 1 for one X.

    Under (M)PDT a trajectory starting in {V_sigma(0) <= 1 / mu_max^Qbar} stays in
    {V_sigma(t) <= 1} (docs/synthesis.md, the certified region).
    """
    if s.method in ("arbitrary", "lpv"):
        return 1.0
    return math.exp(-q_bar(s.q_max) * math.log(max(s.mu)))


def _lmi_data(augs: list[AugmentedPolytope], scale: NDArray[np.float64], s: DesignSettings,
              headroom: NDArray[np.float64] | None = None) -> LMIData:
    ti = 1.0 / scale
    a = np.array([[ti[:, None] * ak * scale[None, :] for ak in ap.a] for ap in augs])
    c = augs[0].c * scale[None, :]
    data = LMIData(
        a=a, b=ti[:, None] * augs[0].b, b1=ti[:, None] * augs[0].b1, c=c,
        alpha=tuple(s.alpha), mu=tuple(s.mu), common_x=s.method == "arbitrary" or len(augs) == 1,
    )
    r = s.region
    if r is None:
        return data
    n, m = c.shape[1], augs[0].b.shape[1]
    effort = np.diag([r.effort_phi, r.effort_delta_e_per_rad])
    c_w = np.diag([r.weight_altitude_per_ft, r.weight_velocity_per_ftps]) @ c
    data = dataclasses.replace(data, c=np.vstack([c_w, np.zeros((m, n))]),
                               d=np.vstack([np.zeros((c.shape[0], m)), effort]))
    pts = r.cost_point_set(n)
    if pts.shape[0] > 0:
        data = dataclasses.replace(data, cost_points=pts * ti[None, :])
    box = r.box_vertices(n)
    if box.shape[0] == 0 or headroom is None:
        return data
    input_rows = np.zeros((m, n))
    for j in range(m):
        input_rows[j, IDX_XU + 2 * j] = scale[IDX_XU + 2 * j]              # u_j = f_j (filter output)
    return dataclasses.replace(
        data, box=box * ti[None, :], box_level=(growth_level(s),) * len(augs),
        input_rows=input_rows, input_bound=np.array(headroom) * np.array(
            [r.headroom_fraction, r.headroom_fraction * r.elevator_share])[None, :],
    )


def is_cascade(data: LMIData) -> bool:
    """True when nothing outside the flexible states depends on them (MODEL.md section 1 default)."""
    r, f = np.array(RIGID), np.array(FLEX)
    return bool(
        np.all(data.a[:, :, r][:, :, :, f] == 0) and np.all(data.b[f] == 0)
        and np.all(data.b1[f] == 0) and np.all(data.c[:, f] == 0)
    )


RIGID_MARGIN_FACTOR = 1.1
"""The rigid-only problem of the cascade reduction is solved with margins this factor above the
certificate's, so that the lifted 15-state blocks keep ``eps`` (:func:`design.cascade.lift_flexible`)."""


def _solve_two_step(
    full: LMIData, s: DesignSettings, say: Progress,
) -> tuple[LMISolution, LMISolution, NDArray[np.float64], NDArray[np.float64], CertificateReport, dict[str, Any]]:
    """Steps 1 and 2 and the certificate check; also what the cascade reduction did (for the diagnostics)."""
    region = s.pole_region
    cascade = s.structured and is_cascade(full)
    plan = plan_cascade(full, region, RIGID, FLEX) if cascade else None
    # the cascade reduction when its closed-form lift applies; else K = 0 on the flexible states
    # with a block-diagonal X on the 15-state problem (a non-default pole region, mu = 1, ...)
    fixed = FixedStates(RIGID) if cascade and plan is None else None
    data = rigid_data(full, RIGID) if plan is not None else full
    # the unstructured variants use Clarabel's own defaults (qdldl, tolerances 1e-8, refinement)
    opts = s.solver if s.structured else dataclasses.replace(
        s.solver, tol_gap=1e-8, tol_feas=1e-8, iterative_refinement=True, direct_solve_method=None)
    if plan is not None:
        opts = dataclasses.replace(opts, margin=RIGID_MARGIN_FACTOR * opts.margin)
    # the same bound in either coordinates: X_solver >= x_min I, i.e. X_phys >= x_min T T^T
    floor_diag = s.x_min / np.array(SOLVER_BALANCE) ** 2 if s.scaled else s.x_min * np.array(STATE_SCALE) ** 2
    kept = list(RIGID) if plan is not None else list(range(full.a.shape[-1]))
    floor = GainBound(x_floor_diag=tuple(floor_diag[kept]))
    say(f"step 1: minimise gamma0 with K X K^T <= {s.kappa_cap:g} I "
        f"({data.n_modes} mode(s) x {data.n_vertices} vertices, {data.a.shape[-1]} states)")
    # step 1 only supplies the number gamma0_opt (its matrices are discarded): a looser gap suffices
    opts1 = dataclasses.replace(opts, tol_gap=1e-4) if s.structured else opts
    step1 = solve_lmi(data, objective="gamma", pole_region=region, structured=s.structured, options=opts1,
                      gain_bound=dataclasses.replace(floor, kappa_cap=s.kappa_cap), fixed=fixed)
    g2 = (s.gamma0_factor * step1.gamma0) ** 2
    say(f"  gamma0 optimum {step1.gamma0:.6g} ({step1.status}, {step1.solve_time_s:.2f} s); "
        f"step 2: gamma0 = {math.sqrt(g2):.6g}, minimise " +
        ("the guaranteed cost over the cost box" if s.step2_objective == "cost" else "kappa"))
    if s.step2_objective == "cost":
        try:
            step2 = solve_lmi(data, objective="cost", g_fixed=g2, pole_region=region, gain_bound=floor,
                              structured=s.structured, options=opts, fixed=fixed)
        except LMIInfeasible as exc:
            # a numerical stop of the fast settings (faer, no refinement): once more with Clarabel's
            # defaults (qdldl, iterative refinement), which are slower but more robust
            refined = dataclasses.replace(opts, iterative_refinement=True, direct_solve_method=None)
            say(f"  step 2 stopped ({exc}); again with iterative refinement")
            step2 = solve_lmi(data, objective="cost", g_fixed=g2, pole_region=region, gain_bound=floor,
                              structured=s.structured, options=refined, fixed=fixed)
        say(f"  guaranteed cost over the box {step2.cost:.4g} ({step2.status}, {step2.solve_time_s:.2f} s); "
            "checking the certificate")
    else:
        weights = None if s.region is None else (1.0, s.region.elevator_gain_weight)
        step2 = solve_lmi(data, objective="kappa", g_fixed=g2, pole_region=region,
                          gain_bound=dataclasses.replace(floor, channel_weights=weights), structured=s.structured,
                          options=opts, fixed=fixed)
        say(f"  kappa {step2.kappa:.4g} ({step2.status}, {step2.solve_time_s:.2f} s); checking the certificate")
    x, w = step2.x, step2.w
    how: dict[str, Any] = {"cascade_reduction": "rigid_lift" if plan is not None else
                           "block_diagonal" if fixed is not None else "none"}
    if plan is not None:
        x, w, t = lift_flexible(full, plan, x, w, g2, region=region, margin=s.solver.margin,
                                x_floor_flex=np.diag(floor_diag[list(FLEX)]))
        how["flex_lift_t"] = t
        say(f"  flexible block lifted: X_f = {t:.3g} P")
    report = check_certificate(full, x, w, g2, pole_region=region, interior_samples=s.interior_samples,
                               region_sigma=step2.sigma)
    return step1, step2, x, w, report, how


def synthesize(
    *,
    vehicle: VehicleParams,
    partitions: PartitionSet,
    settings: DesignSettings,
    lpv: LPVModel | None = None,
    filt: FilterMatrices | None = None,
    progress: Progress | None = None,
) -> SynthesisResult:
    """Design and certify switched-LPV gains (Theorem 1 / Corollary 1 of Zhang et al. 2019).

    Parameters
    ----------
    vehicle : VehicleParams
    partitions : PartitionSet
        The modes (ignored for ``"lpv"``, which uses the whole envelope).
    settings : DesignSettings
        See :func:`default_settings`.
    lpv : LPVModel, optional
        A fitted model (fitted here when omitted).
    filt : FilterMatrices, optional
        The actuator filter (default omega_n 12 rad/s, zeta 0.8).
    progress : callable, optional
        Receives one line per stage.

    Raises
    ------
    SynthesisError
        Infeasible, or the certificate check failed (nothing is returned to write).
    design.dwell.DwellTimeError
        A requested dwell time below the bound.
    """
    say: Progress = progress if progress is not None else (lambda _msg: None)
    t0 = time.perf_counter()
    c0 = time.process_time()
    s = settings
    if s.method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {s.method!r}")
    parts = envelope_partition_set(partitions) if s.method == "lpv" else partitions
    if len(s.alpha) != parts.n_modes or len(s.mu) != parts.n_modes:
        raise ValueError(f"alpha and mu need {parts.n_modes} values for {parts.n_modes} modes")
    if s.method in ("arbitrary", "lpv") and any(m != 1.0 for m in s.mu):
        raise ValueError(f"method {s.method!r} uses one Lyapunov matrix: mu must be 1")
    dwell_bounds = dwell_time_bounds(s.alpha, s.mu, s.q_max)
    tau_used = s.dwell_time_s if s.dwell_time_s is not None else default_dwell_times(s.alpha, s.mu, s.q_max)
    beta_val, _ = gamma_bound(1.0, s.alpha, s.mu, s.q_max, tau_used)  # checks tau before solving

    if lpv is None:
        say("fitting the LPV model")
        lpv = fit_lpv(vehicle, envelope=parts.envelope)
    f = filt if filt is not None else actuator_filter()
    polys = [build_polytope(lpv, parts.partitions[0])] if s.method == "lpv" else build_polytopes(lpv, parts)
    augs = [augment_polytope(p, f) for p in polys]
    scale = np.array(STATE_SCALE) * np.array(SOLVER_BALANCE) if s.scaled else np.ones(N_CL_STATES)
    trim_tab = fit_trim_table(lpv)
    limits = InputLimits(vehicle.phi_min, vehicle.phi_max, vehicle.delta_e_min_rad, vehicle.delta_e_max_rad)
    headroom = np.array([input_headroom(trim_tab, p.domain, limits) for p in parts.partitions])
    full = _lmi_data(augs, scale, s, headroom)
    try:
        step1, step2, x, w, report, how = _solve_two_step(full, s, say)
    except LMIInfeasible as exc:
        raise SynthesisError(f"{s.method}: LMIs infeasible: {exc}") from exc
    if not report.passed:
        raise SynthesisError(f"{s.method}: certificate check failed: " + "; ".join(report.failures))
    say(f"  certificate passed: min margin {report.min_margin:.3g}, interior {report.interior_max_eig}")

    k_solver = np.array([[w[i, k] @ np.linalg.inv(x[i]) for k in range(full.n_vertices)] for i in range(full.n_modes)])
    k_phys = k_solver / scale[None, None, None, :]
    g2 = step2.g
    gamma0 = math.sqrt(g2)
    gamma = beta_val * gamma0
    n = full.n_modes
    cert = Certificate(
        x=x, w=w, a=full.a, b=np.broadcast_to(full.b, (n, full.n_vertices, *full.b.shape)).copy(),
        c=np.broadcast_to(full.c[:N_OUTPUTS], (n, full.n_vertices, N_OUTPUTS, full.c.shape[1])).copy(), b1=full.b1,
        alpha=tuple(s.alpha), mu=tuple(s.mu), gamma0=gamma0, scaling=np.diag(scale),
        common_x=full.common_x, min_margin=report.min_margin,
    )
    total = time.perf_counter() - t0
    diag_settings = s.to_json() | {
        "dwell_time_used_s": list(tau_used), "kappa": step2.kappa, "gamma0_opt": step1.gamma0,
        **how,
        "solve_time_step1_s": step1.solve_time_s, "solve_time_step2_s": step2.solve_time_s,
    }
    region = None
    if full.has_region:
        assert s.region is not None and full.input_bound is not None and step2.sigma is not None
        level = growth_level(s)
        region = CertifiedRegion(box=s.region.box(), level=1.0 / step2.sigma, box_level=(level,) * n,
                                 growth=1.0 / level, input_bound=np.array(full.input_bound))
    art = GainsArtifact(
        method=s.method, created_utc=datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        vehicle_name=vehicle.name, vehicle_sha256=vehicle.sha256(),
        alpha=tuple(s.alpha), mu=tuple(s.mu), q_max=s.q_max, dwell_time_s=dwell_bounds,
        gamma0=gamma0, beta=beta_val, gamma=gamma, partitions=parts,
        domains=tuple(p.domain for p in parts.partitions), gains_physical=k_phys,
        input_limits=limits,
        actuator_filter=ActuatorFilter(f.omega_n_rad_per_s, f.zeta, f.a_u, f.b_u, f.c_u),
        trim_table=trim_tab, certificate=cert,
        solver=SolverInfo(step2.solver, step2.status, step1.solve_time_s + step2.solve_time_s),
        diagnostics=Diagnostics(
            max_gain=float(np.abs(k_phys).max()), max_pole_modulus_rad_per_s=report.max_pole_modulus,
            interior_max_eig=report.interior_max_eig, settings=diag_settings,
        ),
        certified_region=region,
    )
    return SynthesisResult(art, report, step1, step2, total, time.process_time() - c0)


def _synthesize_job(
    vehicle: VehicleParams, partitions: PartitionSet, settings: DesignSettings, lpv: LPVModel,
) -> SynthesisResult | SynthesisError:
    try:
        return synthesize(vehicle=vehicle, partitions=partitions, settings=settings, lpv=lpv)
    except SynthesisError as exc:
        return exc


_WORKER_INPUTS: dict[str, Any] = {}
"""In a worker process of :func:`synthesize_methods`: the vehicle, partitions and LPV model."""


def _init_worker(vehicle: VehicleParams, partitions: PartitionSet, lpv: LPVModel) -> None:
    _WORKER_INPUTS.update(vehicle=vehicle, partitions=partitions, lpv=lpv)


def _worker_job(settings: DesignSettings) -> SynthesisResult | SynthesisError:
    w = _WORKER_INPUTS
    return _synthesize_job(w["vehicle"], w["partitions"], settings, w["lpv"])


def synthesize_methods(
    *,
    vehicle: VehicleParams,
    partitions: PartitionSet,
    settings: Sequence[DesignSettings],
    lpv: LPVModel | None = None,
    jobs: int = 1,
    progress: Progress | None = None,
) -> list[SynthesisResult | SynthesisError]:
    """Several independent designs (e.g. the four methods), in ``jobs`` processes.

    Every design is the single-process :func:`synthesize` (Clarabel on one thread), so the
    results do not depend on ``jobs``; with ``jobs > 1`` they run in a pool of worker
    processes, the largest problems first. The workers are forked where the platform allows:
    no second import, and they inherit the LPV model (fitted once) bit for bit, so their
    results equal the serial ones exactly (with "spawn" the model is pickled, and gamma0 may
    differ from a serial run by about 1e-5).

    Parameters
    ----------
    vehicle, partitions, lpv
        As for :func:`synthesize` (the LPV model is fitted once here when omitted).
    settings : sequence of DesignSettings
        One per design.
    jobs : int
        Worker processes (1: in this process, one after the other).
    progress : callable, optional
        One line per finished design.

    Returns
    -------
    list
        Per design, in the order of ``settings``: its result, or the SynthesisError that refused it.
    """
    say: Progress = progress if progress is not None else (lambda _msg: None)
    if jobs < 1:
        raise ValueError(f"jobs must be at least 1, got {jobs}")
    if lpv is None:
        say("fitting the LPV model")
        lpv = fit_lpv(vehicle, envelope=partitions.envelope)
    out: list[SynthesisResult | SynthesisError | None] = [None] * len(settings)

    def done(i: int, res: SynthesisResult | SynthesisError) -> None:
        out[i] = res
        what = f"{res.total_time_s:.2f} s" if isinstance(res, SynthesisResult) else f"refused: {res}"
        say(f"{settings[i].method}: {what}")

    if jobs == 1:
        for i, s in enumerate(settings):
            done(i, _synthesize_job(vehicle, partitions, s, lpv))
    else:
        # longest first: the number of vertex blocks, then one X per mode before a common X
        order = sorted(range(len(settings)), key=lambda i: (
            -(1 if settings[i].method == "lpv" else partitions.n_modes), settings[i].method in ("arbitrary", "lpv")))
        # forked workers inherit the inputs as they are in memory: a pickled copy of the LPV model
        # is C-contiguous where the fitted one holds strided views, which changes the rounding
        # of the polytope products (1e-15) and, through the solver's path, gamma0 by ~1e-5
        methods = multiprocessing.get_all_start_methods()
        ctx = multiprocessing.get_context("fork" if "fork" in methods else "spawn")
        with ProcessPoolExecutor(max_workers=jobs, mp_context=ctx, initializer=_init_worker,
                                 initargs=(vehicle, partitions, lpv)) as pool:
            futures = {i: pool.submit(_worker_job, settings[i]) for i in order}
            for i in order:
                done(i, futures[i].result())
    return [r for r in out if r is not None]
