"""What defines one design (:class:`DesignSettings`, :func:`default_settings`) and what it returns.

Three formulations (:data:`FORMULATIONS`): ``"sector"`` (default: the level-scheduled gains certified
by the generalized sector condition, :mod:`design.sector_design`), ``"region"`` (the paper's LMIs with
the saturation-free box and the guaranteed cost) and ``"paper"`` (the paper's LMIs alone).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from design.budget import RegionBudget
from design.certificate import CertificateReport
from design.lmi_problem import LMISolution, PoleRegion, SolverOptions
from design.problem import SOLVER_BALANCE, STATE_SCALE
from design.schedule import SectorBudget
from interfaces.artifact import METHODS, GainsArtifact
from interfaces.config_checks import check_choice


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
    sector: SectorBudget | None = None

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
            "sector": None if self.sector is None else dataclasses.asdict(self.sector),
        }


FORMULATIONS: tuple[str, ...] = ("sector", "region", "paper")
"""``"sector"`` (default): gains scheduled by the Lyapunov level, certified by the generalized sector
condition over the required box (:class:`design.schedule.SectorBudget`; the method's class gives
the H-infinity certificate of eq. (15)/(17) those gains carry). ``"region"``: the paper's LMIs plus
the saturation budget (:class:`RegionBudget`), step 2 minimising the guaranteed cost over the cost
box, pole region Re < -0.025, gamma0 twice its optimum. ``"paper"``: the paper's LMIs alone, step 2
minimising the gain bound kappa, Re < -0.1, gamma0 1.2 times its optimum (the designs before the budget)."""


def default_settings(method: str, n_modes: int = 3, formulation: str = "sector", **overrides: Any) -> DesignSettings:
    """The paper's parameters: PDT alpha 0.005, mu 1.65; MPDT alpha [0.005, 0.007, 0.009]; Q_max 3.

    Arbitrary switching and the single LPV controller use alpha = 0.005 and mu = 1. The
    ``formulation`` (:data:`FORMULATIONS`) sets the budget, step 2's objective, the pole region
    and the gamma0 factor; ``overrides`` replace any field after that.
    """
    check_choice("formulation", formulation, FORMULATIONS)
    check_choice("method", method, METHODS)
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
    if formulation == "sector":
        chosen = dataclasses.replace(chosen, sector=SectorBudget(), pole_region=PoleRegion())
    elif formulation == "region":
        chosen = dataclasses.replace(chosen, region=RegionBudget(), step2_objective="cost", gamma0_factor=2.0,
                                     pole_region=PoleRegion(max_real_part=-0.025))
    return dataclasses.replace(chosen, **overrides)


@dataclass(frozen=True)
class SynthesisResult:
    """A certified design: the artifact, its certificate report and the solves.

    ``total_time_s`` is the wall time of :func:`design.synthesis.synthesize` and ``cpu_time_s`` the
    CPU time of the process over the same span (independent of other jobs on the machine). The
    two-step formulations keep their two solves; the sector formulation has none of them (its
    levels and certificates are in the artifact's ``schedule``) and reports ``solve_time_s``.
    """

    artifact: GainsArtifact
    report: CertificateReport
    step1: LMISolution | None
    step2: LMISolution | None
    total_time_s: float
    cpu_time_s: float = 0.0
    solve_time_s: float = 0.0

    def summary(self) -> dict[str, Any]:
        """The JSON printed by ``hsv design synthesize --json``."""
        a = self.artifact
        s1, s2 = self.step1, self.step2
        region = a.certified_region
        formulation = "sector" if a.schedule is not None else "paper" if region is None else "region"
        out: dict[str, Any] = {
            "method": a.method, "n_modes": a.n_modes, "gamma0": a.gamma0,
            "gamma0_opt": None if s1 is None else s1.gamma0,
            "gamma": a.gamma, "beta": a.beta, "alpha": list(a.alpha), "mu": list(a.mu), "q_max": a.q_max,
            "dwell_time_s": list(a.dwell_time_s),
            "dwell_time_used_s": a.diagnostics.settings.get("dwell_time_used_s"),
            "certificate_min_margin": self.report.min_margin,
            "interior_max_eig": self.report.interior_max_eig,
            "solve_time_s": self.solve_time_s if s1 is None or s2 is None else s1.solve_time_s + s2.solve_time_s,
            "build_time_s": None if s1 is None or s2 is None else s1.build_time_s + s2.build_time_s,
            "total_time_s": self.total_time_s, "cpu_time_s": self.cpu_time_s,
            "status": "certified" if s2 is None else s2.status, "status_step1": None if s1 is None else s1.status,
            "solver": a.solver.name, "kappa": None if s2 is None else s2.kappa,
            "guaranteed_cost": None if s2 is None else s2.cost, "formulation": formulation,
            "max_gain": a.diagnostics.max_gain, "max_pole_modulus": a.diagnostics.max_pole_modulus_rad_per_s,
            "max_closed_loop_real_part": float(self.report.closed_loop_max_real.max()),
            "vehicle_sha256": a.vehicle_sha256,
            "certified_region": None if region is None else region.to_json(),
        }
        if a.schedule is not None:
            out["levels"] = [{"pole_max_real": lv.pole_max_real, "fraction": lv.fraction, "gamma0": lv.gamma0,
                              "max_gain": float(np.abs(lv.gains).max())} for lv in a.schedule.levels]
            out["gamma0_outer"] = a.schedule.levels[0].gamma0
        return out
