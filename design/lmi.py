"""Solving the LMIs of Theorem 1 (eq. 15) and Corollary 1 (eq. 17): the formulation and the builder.

The problem (variables, data, the optional pole region and gain bound) is stated in
:mod:`design.lmi_problem`. Two formulations share it. The *structured* one (ours) Schur-eliminates the
disturbance channel: the rows and columns of B1 and -g I fold into B1 B1^T / g, so each
vertex LMI is 17 x 17 instead of 21 x 21. With g fixed (step 2 of the two-step design)
that term is constant; with g free (step 1) it is linear in h = 1/g, and minimising g is
solved as the equivalent problem of maximising h. The *straightforward* one keeps the
21 x 21 blocks and minimises g directly. The solver is always named.

Two builders produce the solver's problem: with Clarabel and the structured formulation,
:mod:`design.lmi_clarabel` writes the conic data itself; every other case (the unstructured
variants, SCS, ``modeller="cvxpy"``) is modelled in cvxpy by :mod:`design.lmi_cvxpy`.
"""

from __future__ import annotations

from design.lmi_clarabel import solve_clarabel_direct
from design.lmi_cvxpy import solve_cvxpy
from design.lmi_problem import (
    FixedStates,
    GainBound,
    LMIData,
    LMIRequest,
    LMISolution,
    Objective,
    PoleRegion,
    SolverOptions,
)


def solve_lmi(
    data: LMIData,
    *,
    objective: Objective,
    g_fixed: float | None = None,
    pole_region: PoleRegion | None = None,
    gain_bound: GainBound | None = None,
    structured: bool = True,
    options: SolverOptions | None = None,
    fixed: FixedStates | None = None,
) -> LMISolution:
    """Build and solve eq. (15)/(17) with the optional pole region and gain bound.

    Parameters
    ----------
    data : LMIData
        The vertex systems (solver coordinates).
    objective : {"gamma", "kappa"}
        Minimise g = gamma0^2, or minimise kappa with g fixed to ``g_fixed``.
    g_fixed : float, optional
        Required for ``objective="kappa"``.
    pole_region, gain_bound : optional
        See :class:`PoleRegion`, :class:`GainBound`. With ``objective="kappa"`` the gain
        bound's kappa is the objective; with "gamma" its ``kappa_cap`` (if any) is fixed.
    structured : bool
        Schur-eliminate the disturbance channel (17 x 17 blocks; with g free, maximise 1/g).
    options : SolverOptions, optional
        Solver and tolerances (default: Clarabel).
    fixed : FixedStates, optional
        Restrict X_i to block-diagonal form and K_ik to zero on the non-free states:
        fewer decision variables, the same full-size blocks.

    Raises
    ------
    LMIInfeasible
        When the solver reports infeasibility or fails.
    """
    opts = options if options is not None else SolverOptions()
    if objective in ("kappa", "cost") and g_fixed is None:
        raise ValueError(f"objective {objective!r} needs g_fixed")
    if objective == "cost" and data.cost_points is None:
        raise ValueError("objective 'cost' needs cost points (LMIData.cost_points)")
    if objective == "gamma" and g_fixed is not None:
        raise ValueError("objective 'gamma' minimises g: no g_fixed")
    region = pole_region if pole_region is not None else PoleRegion()
    bound = gain_bound if gain_bound is not None else GainBound()
    if opts.modeller not in ("direct", "cvxpy"):
        raise ValueError(f"modeller must be 'direct' or 'cvxpy', got {opts.modeller!r}")
    req = LMIRequest(data, objective, g_fixed, region, bound, opts, fixed, structured)
    if structured and opts.name == "CLARABEL" and opts.modeller == "direct":
        return solve_clarabel_direct(req)
    return solve_cvxpy(req)
