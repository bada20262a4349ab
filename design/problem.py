"""The design problem's coordinates and data: solver scaling, the rigid/flexible split, trims, headroom.

Shared by both formulations of the synthesis (:mod:`design.synthesis`: the paper's and the
saturation-free region's two-step LMIs; :mod:`design.sector_design`: the sector-certified
schedule). The solver coordinates are x_phys = T x_solver with T = diag(STATE_SCALE *
SOLVER_BALANCE) (docs/synthesis.md section 2, "Scaling and structure").
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from design.augment import AugmentedPolytope
from design.lmi_problem import LMIData
from design.lpv import LPVModel
from interfaces.arrays import FloatArray
from interfaces.artifact import TRIM_OUTPUTS, InputLimits, TrimTable
from interfaces.partitions import Partition, PartitionSet
from interfaces.schedule import SCHEDULE_STATES
from interfaces.weights import PolytopeDomain

Progress = Callable[[str], None]
"""Receives one line per stage of a design (``progress=`` of the design functions)."""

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

RIGID = SCHEDULE_STATES
"""x_cl indices of the rigid body, the integrators and the filter."""
FLEX = (5, 6, 7, 8)
"""x_cl indices of the flexible states."""


class SynthesisError(RuntimeError):
    """The design could not be certified (infeasible, or the certificate check failed)."""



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
                   n_grid: int = 9) -> FloatArray:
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



def is_cascade(data: LMIData) -> bool:
    """True when nothing outside the flexible states depends on them (MODEL.md section 1 default)."""
    r, f = np.array(RIGID), np.array(FLEX)
    return bool(
        np.all(data.a[:, :, r][:, :, :, f] == 0) and np.all(data.b[f] == 0)
        and np.all(data.b1[f] == 0) and np.all(data.c[:, f] == 0)
    )


def paper_vertex_data(augs: list[AugmentedPolytope], scale: FloatArray, alpha: tuple[float, ...],
                      mu: tuple[float, ...], common_x: bool) -> LMIData:
    """The vertex systems of eq. (15)/(17) in solver coordinates x_phys = diag(scale) x_solver, z = [H, V].

    d and z stay in physical units (B1 -> T^-1 B1, C -> C T), so gamma0 means the same in both.
    """
    ti = 1.0 / scale
    a = np.array([[ti[:, None] * ak * scale[None, :] for ak in ap.a] for ap in augs])
    return LMIData(a=a, b=ti[:, None] * augs[0].b, b1=ti[:, None] * augs[0].b1, c=augs[0].c * scale[None, :],
                   alpha=tuple(alpha), mu=tuple(mu), common_x=common_x)
