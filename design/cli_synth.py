"""``hsv design synthesize | table2``: the synthesis half of the design chain.

Paper Section 3 (Zhang et al. 2019): the LMIs of Theorem 1 (MPDT, eq. 15) and
Corollary 1 (PDT, eq. 17), the baselines (arbitrary switching, a single LPV controller),
the certificate check, the dwell-time bounds (Lemmas 1-2) and Table 2.

Imported whenever ``hsv`` builds its parser: only the standard library (and the stdlib-only
:mod:`design.cli_inputs`) at module level;
numpy, cvxpy and the design chain are imported inside the handlers.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from design.cli_inputs import comma_floats, fitted_model_args, partitions_arg, vehicle_arg
from interfaces.cli_text import add_command
from interfaces.errors import UsageError

METHOD_CHOICES = ("pdt", "mpdt", "arbitrary", "lpv")


def _progress(message: str) -> None:
    print(f"[synthesize] {message}", file=sys.stderr, flush=True)


def _per_mode(vals: tuple[float, ...] | None, n: int, name: str) -> tuple[float, ...] | None:
    if vals is None:
        return None
    if len(vals) == 1:
        return vals * n
    if len(vals) != n:
        raise UsageError(f"--{name} needs 1 or {n} values (one per mode), got {len(vals)}")
    return vals


def _settings(args: argparse.Namespace, n_modes: int) -> Any:
    import dataclasses

    from design.budget import BudgetFileError, has_sector_table, load_sector_budget
    from design.lmi_problem import PoleRegion
    from design.synthesis import default_settings

    n = 1 if args.method == "lpv" else n_modes
    formulation = args.formulation
    if args.budget is not None:
        try:
            sector_file = has_sector_table(args.budget)
        except BudgetFileError as exc:
            raise UsageError(str(exc)) from exc
        if formulation is None:
            # a budget file with a [sector] table is the default formulation's; without it, the region's
            formulation = "sector" if sector_file else "region"
    formulation = formulation or "sector"
    s = default_settings(args.method, n, formulation=formulation)
    if formulation == "sector":
        two_step = [name for name, val in (("--gamma0-factor", args.gamma0_factor), ("--kappa-cap", args.kappa_cap),
                                           ("--x-min", args.x_min), ("--pole-max-real", args.pole_max_real),
                                           ("--pole-disk-radius", args.pole_disk_radius)) if val is not None]
        two_step += ["--no-pole-region"] if args.no_pole_region else []
        two_step += ["--straightforward"] if args.straightforward else []
        if two_step or args.solver != "CLARABEL" or args.modeller != "direct":
            raise UsageError(f"{', '.join(two_step) or '--solver/--modeller'} apply to the two-step formulations "
                               "(--formulation region or paper); the sector formulation's levels are set in the "
                               "[sector] table of a budget file (design/data/budget_example.toml)")
    over: dict[str, Any] = {}
    for key, name in (("alpha", "alpha"), ("mu", "mu"), ("dwell_time_s", "dwell-time")):
        vals = _per_mode(getattr(args, key), n, name)
        if vals is not None:
            over[key] = vals
    if args.method == "pdt" and "alpha" in over and len(set(over["alpha"])) > 1:
        raise UsageError("--alpha: PDT (Corollary 1) has one alpha for all modes; use --method mpdt")
    for key in ("q_max", "gamma0_factor", "kappa_cap", "x_min", "interior_samples"):
        val = getattr(args, key)
        if val is not None:
            over[key] = val
    if args.pole_max_real is not None or args.pole_disk_radius is not None or args.no_pole_region:
        over["pole_region"] = PoleRegion(
            max_real_part=None if args.no_pole_region else (
                args.pole_max_real if args.pole_max_real is not None else s.pole_region.max_real_part),
            disk_radius=args.pole_disk_radius, disk_center=args.pole_disk_center,
        )
    if args.budget is not None and formulation == "sector":
        try:
            over["sector"] = load_sector_budget(args.budget)
        except BudgetFileError as exc:
            raise UsageError(str(exc)) from exc
    elif args.budget is not None:
        from design.budget import load_budget

        try:
            budget, pole = load_budget(args.budget)
        except BudgetFileError as exc:
            raise UsageError(str(exc)) from exc
        over["region"] = budget
        if pole is not None and "pole_region" not in over:
            over["pole_region"] = pole
    if args.straightforward:
        over["structured"] = False
        over["scaled"] = False
    if args.solver != "CLARABEL" or args.modeller != "direct":
        over["solver"] = dataclasses.replace(s.solver, name=args.solver, modeller=args.modeller)
    try:
        return dataclasses.replace(s, **over)
    except (TypeError, ValueError) as exc:
        raise UsageError(str(exc)) from exc


def _cmd_synthesize(args: argparse.Namespace) -> int:
    """``hsv design synthesize``: one design's gains artifact; exit 1 when the synthesis is refused.

    Solve the LMIs of Theorem 1 (MPDT) / Corollary 1 (PDT) or a baseline, check the certificate with
    numpy, write the gains artifact. Progress goes to stderr.
    """
    from design.dwell import DwellTimeError
    from design.lpv import fit_lpv
    from design.synthesis import SynthesisError, synthesize
    from interfaces.artifact import save_artifact

    vehicle, parts = vehicle_arg(args.vehicle), partitions_arg(args.partitions)
    settings = _settings(args, parts.n_modes)
    out = Path(args.out) if args.out is not None else Path("artifacts") / f"gains-{args.method}.json"
    _progress("fitting the LPV model")
    lpv = fit_lpv(vehicle, envelope=parts.envelope)
    try:
        res = synthesize(vehicle=vehicle, partitions=parts, settings=settings, lpv=lpv, progress=_progress)
    except DwellTimeError as exc:
        raise UsageError(str(exc)) from exc
    except ValueError as exc:
        raise UsageError(str(exc)) from exc
    except SynthesisError as exc:
        print(f"hsv: synthesis refused, nothing written: {exc}", file=sys.stderr)
        return 1
    save_artifact(res.artifact, out)
    _progress(f"wrote {out}")
    summary: dict[str, Any] = {**res.summary(), "artifact": str(out)}
    if args.json:
        print(json.dumps(summary, indent=2, allow_nan=False))
    else:
        region = summary["certified_region"] or {}
        box = f", certified box x {region['box_scale']:.3g}" if "box_scale" in region else ""
        print(f"{summary['method']}: gamma0 = {summary['gamma0']:.6g}, beta = {summary['beta']:.4g}, "
              f"gamma = {summary['gamma']:.4g}, dwell time >= {[round(t, 1) for t in summary['dwell_time_s']]} s, "
              f"certificate margin {summary['certificate_min_margin']:.3g}, max gain {summary['max_gain']:.4g}, "
              f"max pole modulus {summary['max_pole_modulus']:.4g} rad/s{box} -> {out}")
    return 0


def _cmd_table2(args: argparse.Namespace) -> int:
    """``hsv design table2``: the rows of the paper's Table 2 with our model.

    gamma = beta gamma0 for the rows of Table 2 of Zhang et al. 2019, with the paper's gamma beside.
    """
    from design.synthesis import SynthesisError
    from design.table2 import table2

    vehicle, parts, lpv = fitted_model_args(args, _progress)
    try:
        rows = table2(vehicle=vehicle, partitions=parts, lpv=lpv, alpha=args.alpha, progress=_progress,
                      formulation=args.formulation)
    except SynthesisError as exc:
        print(f"hsv: table2: {exc}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps([r.to_json() for r in rows], indent=2, allow_nan=False))
    else:
        print(f"Table 2 (alpha = {args.alpha:g}; gamma = beta gamma0)")
        print(f"{'mu':>5} {'Q_max':>5} {'tau s':>7} {'gamma0':>8} {'beta':>7} {'gamma':>7} {'paper':>6} "
              f"{'design gamma0':>13} {'design gamma':>12}")
        for r in rows:
            if r.refused is not None or r.gamma0 is None or r.gamma is None or r.gamma0_design is None \
                    or r.gamma_design is None:
                print(f"{r.mu:5.2f} {r.q_max:5d} {r.tau_s:7.2f} {'refused':>8} {r.beta:7.4f} {'-':>7} "
                      f"{r.paper_gamma:6.2f}   ({r.refused})")
                continue
            print(f"{r.mu:5.2f} {r.q_max:5d} {r.tau_s:7.2f} {r.gamma0:8.4f} {r.beta:7.4f} {r.gamma:7.3f} "
                  f"{r.paper_gamma:6.2f} {r.gamma0_design:13.4f} {r.gamma_design:12.3f}")
    return 0


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--vehicle", metavar="TOML", default=None, help="vehicle parameter file (default: shipped)")
    p.add_argument("--partitions", metavar="TOML", default=None, help="partition file (default: shipped)")
    p.add_argument("--json", action="store_true", help="print JSON")


def register(dsub: Any) -> None:
    """Add ``synthesize`` and ``table2`` to the ``hsv design`` subparsers."""
    p = add_command(dsub, "synthesize", _cmd_synthesize,
                    help="certified switched-LPV gains (Theorem 1 / Corollary 1) -> gains artifact")
    p.add_argument("--method", choices=METHOD_CHOICES, default="pdt", help="switching framework (default pdt)")
    p.add_argument("--out", metavar="PATH", default=None, help="artifact path (default artifacts/gains-METHOD.json)")
    _common(p)
    p.add_argument("--alpha", type=comma_floats, default=None, help="decay rate(s), 1/s (default: the paper's)")
    p.add_argument("--mu", type=comma_floats, default=None, help="Lyapunov jump bound(s) (default 1.65)")
    p.add_argument("--q-max", dest="q_max", type=int, default=None, help="Q_max (default 3)")
    p.add_argument("--dwell-time", dest="dwell_time_s", type=comma_floats, default=None,
                   help="dwell time(s) in s at which gamma is evaluated (default: twice the bound); "
                        "a value below the (M)PDT bound is refused")
    p.add_argument("--gamma0-factor", type=float, default=None,
                   help="two-step formulations, step 2: gamma0 = factor x optimum (1.2)")
    p.add_argument("--kappa-cap", type=float, default=None, help="step 1 gain cap K X K^T <= cap I (1.0)")
    p.add_argument("--x-min", type=float, default=None, help="X_i >= x_min I in design coordinates (1e-2)")
    p.add_argument("--pole-max-real", type=float, default=None, help="pole half-plane Re(s) < value (-0.1)")
    p.add_argument("--pole-disk-radius", type=float, default=None, help="pole disk radius, rad/s (none)")
    p.add_argument("--pole-disk-center", type=float, default=0.0, help="pole disk centred at -value (0)")
    p.add_argument("--no-pole-region", action="store_true", help="drop the half-plane constraint")
    p.add_argument("--interior-samples", type=int, default=None, help="interior points per mode checked (200)")
    p.add_argument("--formulation", choices=("sector", "region", "paper"), default=None,
                   help="sector (default): gains scheduled by the Lyapunov level, certified over the required box "
                        "by the generalized sector condition, and the H-infinity certificate of eq. (15)/(17) in the "
                        "method's class; region: the paper's LMIs plus the saturation-free box, LQR-like z and the "
                        "guaranteed cost; paper: the paper's LMIs alone with the kappa step 2")
    p.add_argument("--budget", metavar="TOML", default=None,
                   help="budget file: its [sector] table sets the default formulation's box, headroom and levels, "
                        "its other tables the region formulation's (design/data/budget_example.toml holds the "
                        "defaults of both); without --formulation, a file with [sector] means sector, else region")
    p.add_argument("--straightforward", action="store_true",
                   help="the straightforward formulation (no scaling, full 15-state problem), for comparison")
    p.add_argument("--solver", choices=("CLARABEL", "SCS"), default="CLARABEL", help="conic solver (CLARABEL)")
    p.add_argument("--modeller", choices=("direct", "cvxpy"), default="direct",
                   help="direct: Clarabel's conic data built with numpy (fast, default); "
                        "cvxpy: the same LMIs modelled in cvxpy")

    t = add_command(dsub, "table2", _cmd_table2, help="the paper's Table 2 (gamma for mu, Q_max, tau) with our model")
    _common(t)
    t.add_argument("--formulation", choices=("paper", "region"), default="paper",
                   help="paper (default): the paper's LMIs alone, what its Table 2 measures; region: the "
                        "saturation-aware designs (a refused mu is reported as such)")
    t.add_argument("--alpha", type=float, default=0.2,
                   help="decay rate used (the paper gives none; 0.2 fits its numbers, MODEL.md section 4)")
