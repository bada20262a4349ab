"""``hsv design trim | linearize | lpv | polytopes | poles | validate``: the model half of the design chain.

Paper Section 2 (Zhang et al. 2019): trim and Jacobian linearization of eq. (1), the
polynomial LPV fit of eq. (2) / Appendix A, the partitions and tensor-product polytopes
of eq. (4), the open-loop poles (Fig. 6a) and the model check of Remark 1 (Fig. 3).

This module is imported whenever ``hsv`` builds its parser, so it imports only the
standard library (and the stdlib-only :mod:`design.cli_inputs`) at module level; numpy, the
design chain and matplotlib are imported inside the handlers.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from design.cli_inputs import partitions_arg, vehicle_arg
from interfaces.cli_text import add_command
from interfaces.errors import UsageError

if TYPE_CHECKING:
    from design.lpv import LPVModel
    from plant_sim.params import VehicleParams


def _print_json(obj: Any) -> None:
    print(json.dumps(obj, indent=2, allow_nan=False))


def _fit(args: argparse.Namespace, p: VehicleParams) -> LPVModel:
    from design.lpv import fit_lpv
    from design.trim import TrimError

    if args.n_velocity < 3 or args.n_altitude < 2:
        raise UsageError("--n-velocity must be >= 3 and --n-altitude >= 2 (the fit has 5 terms)")
    try:
        return fit_lpv(p, n_velocity=args.n_velocity, n_altitude=args.n_altitude)
    except TrimError as exc:
        raise UsageError(str(exc)) from exc


def _point(args: argparse.Namespace) -> tuple[float, float]:
    if args.velocity is None or args.altitude is None:
        raise UsageError("--velocity FTPS and --altitude FT are required")
    return float(args.velocity), float(args.altitude)


def _progress(label: str) -> Any:
    """A progress callback on stderr: one updating line on a terminal, else a line per tenth."""
    tty = sys.stderr.isatty()

    def report(done: int, total: int) -> None:
        if tty:
            print(f"\r{label}: {done}/{total}", end="\n" if done == total else "", file=sys.stderr, flush=True)
        elif done == total or done * 10 // total != (done - 1) * 10 // total:
            print(f"{label}: {done}/{total}", file=sys.stderr, flush=True)

    return report


# ---------------------------------------------------------------- trim


def _cmd_trim(args: argparse.Namespace) -> int:
    """``hsv design trim``: the trim at ``--velocity``/``--altitude``, or over the envelope grid (``--grid``).

    Level-flight trim of eq. (1) (MODEL.md section 2, step 1). Exit 2 outside the envelope or when the
    trim does not converge.
    """
    import numpy as np

    from design.trim import TrimError, trim, trim_grid
    from interfaces.envelope import DEFAULT_ENVELOPE

    p = vehicle_arg(args.vehicle)
    if not args.grid:
        v, h = _point(args)
        try:
            tp = trim(p, v, h)
        except TrimError as exc:
            raise UsageError(str(exc)) from exc
        rec = tp.to_json()
        if args.json:
            _print_json(rec)
        else:
            print(f"trim at V = {v:g} ft/s, H = {h:g} ft ({p.name})")
            print(f"  alpha   = {rec['alpha_deg']:.4f} deg")
            print(f"  phi     = {rec['phi']:.4f}")
            print(f"  delta_e = {rec['delta_e_deg']:.4f} deg")
            print(f"  eta1    = {rec['eta1']:.5g}, eta2 = {rec['eta2']:.5g}")
            print(f"  max |x'| = {rec['residual']:.3g} after {rec['iterations']} Newton iterations")
        return 0
    if args.velocity is not None or args.altitude is not None:
        raise UsageError("--grid trims the whole envelope; do not give --velocity/--altitude with it")
    if args.n_velocity < 1 or args.n_altitude < 1:
        raise UsageError("--n-velocity and --n-altitude must be >= 1")
    e = DEFAULT_ENVELOPE
    vs = np.linspace(e.velocity_min_ftps, e.velocity_max_ftps, args.n_velocity)
    hs = np.linspace(e.altitude_min_ft, e.altitude_max_ft, args.n_altitude)
    try:
        grid = trim_grid(p, vs, hs, progress=_progress("trim grid"))
    except TrimError as exc:
        raise UsageError(str(exc)) from exc
    points = list(grid.flat())
    worst = max(points, key=lambda tp: tp.residual)
    summary = {
        "vehicle": p.name,
        "n_velocity": int(args.n_velocity),
        "n_altitude": int(args.n_altitude),
        "n_points": len(points),
        "worst_residual": worst.residual,
        "worst_at": {"velocity_ftps": worst.velocity_ftps, "altitude_ft": worst.altitude_ft},
        "alpha_deg_range": [min(tp.to_json()["alpha_deg"] for tp in points),
                            max(tp.to_json()["alpha_deg"] for tp in points)],
        "points": [tp.to_json() for tp in points],
    }
    if args.json:
        _print_json(summary)
    else:
        print(f"trimmed {len(points)} points; worst max |x'| = {worst.residual:.3g} "
              f"at V = {worst.velocity_ftps:g} ft/s, H = {worst.altitude_ft:g} ft")
    return 0


# ---------------------------------------------------------------- linearize


def _cmd_linearize(args: argparse.Namespace) -> int:
    """``hsv design linearize``: A, B, C and the open-loop poles at one trim.

    Jacobian linearization of eq. (1) at a level-flight trim (paper eq. 2).
    """
    import numpy as np

    from design.linearize import linearize
    from design.trim import TrimError, trim
    from interfaces.state import INPUT_NAMES, STATE_NAMES

    p = vehicle_arg(args.vehicle)
    v, h = _point(args)
    try:
        tp = trim(p, v, h)
    except TrimError as exc:
        raise UsageError(str(exc)) from exc
    lm = linearize(p, tp.state, tp.input, method=args.method)
    poles = np.linalg.eigvals(lm.a)
    poles = poles[np.lexsort((poles.imag, poles.real))]
    rec = {
        "method": args.method,
        "trim": tp.to_json(),
        "state_names": list(STATE_NAMES),
        "input_names": list(INPUT_NAMES),
        "output_names": ["altitude_ft", "velocity_ftps"],
        "A": lm.a.tolist(),
        "B": lm.b.tolist(),
        "C": lm.c.tolist(),
        "open_loop_poles": [[float(z.real), float(z.imag)] for z in poles],
    }
    if args.json:
        _print_json(rec)
    else:
        with np.printoptions(precision=5, linewidth=160):
            print(f"linearization ({args.method}) at V = {v:g} ft/s, H = {h:g} ft")
            print(f"states {', '.join(STATE_NAMES)}; inputs {', '.join(INPUT_NAMES)}")
            print("A =", lm.a, sep="\n")
            print("B =", lm.b, sep="\n")
            print("open-loop poles:", ", ".join(f"{z:.4g}" for z in poles))
    return 0


# ---------------------------------------------------------------- lpv


def lpv_report(lpv: LPVModel) -> dict[str, Any]:
    """JSON-ready LPV fit report: raw coefficients, fit errors and the Appendix A comparison.

    Parameters
    ----------
    lpv : LPVModel
        The fit (paper eq. 2, App. A form).

    Returns
    -------
    dict
        ``terms``, ``coefficients`` {entry: [c0..c4]} for every entry that is not
        identically zero, ``fit_error`` (worst relative, its entry, per entry), and
        ``appendix_a`` (see :meth:`design.appendix_a.AppendixComparison.to_json`).
    """
    import numpy as np

    from design.appendix_a import compare_with_paper, entry_name
    from design.lpv import TERM_NAMES

    raw_a, raw_b = lpv.raw_coefficients()
    errs = lpv.fit_errors()
    coefficients: dict[str, list[float]] = {}
    per_entry: dict[str, dict[str, float]] = {}
    for key, raw, jac in (("a", raw_a, lpv.jac_a), ("b", raw_b, lpv.jac_b)):
        nz = np.max(np.abs(jac), axis=(0, 1)) > 0
        for r, c in zip(*np.nonzero(nz), strict=True):
            name = entry_name(key, int(r), int(c))
            coefficients[name] = [float(x) for x in raw[r, c]]
            per_entry[name] = {"relative": float(errs[f"rel_{key}"][r, c]), "absolute": float(errs[f"abs_{key}"][r, c])}
    worst_name = max(per_entry, key=lambda n: per_entry[n]["relative"])
    nv, nh = lpv.jac_a.shape[:2]
    return {
        "form": "c0 + c1 V + c2 V^2 + c3 H + c4 V H (V in ft/s, H in ft)",
        "terms": list(TERM_NAMES),
        "grid": {"n_velocity": int(nv), "n_altitude": int(nh)},
        "naming": "a_rc = A[r-1][c-1]; b1j = B[j-1][0] (phi column), b2j = B[j-1][1] (delta_e column)",
        "coefficients": coefficients,
        "fit_error": {
            "definition": "max over the trim grid of |fit - Jacobian| / max |Jacobian| of the entry",
            "worst_relative": lpv.worst_relative_fit_error(),
            "worst_entry": worst_name,
            "per_entry": per_entry,
        },
        "appendix_a": compare_with_paper(lpv).to_json(),
    }


def _cmd_lpv(args: argparse.Namespace) -> int:
    """``hsv design lpv``: the fit's errors and its comparison with the paper's Appendix A.

    Fit every entry of A, B as c0 + c1 V + c2 V^2 + c3 H + c4 V H (App. A).
    """
    p = vehicle_arg(args.vehicle)
    rep = lpv_report(_fit(args, p))
    if args.json:
        _print_json(rep)
        return 0
    fe = rep["fit_error"]
    print(f"LPV fit on a {rep['grid']['n_velocity']} x {rep['grid']['n_altitude']} trim grid: worst relative fit "
          f"error {fe['worst_relative']:.3%} ({fe['worst_entry']})")
    cmp = rep["appendix_a"]
    tol = cmp["tolerance_relative"]
    print(f"Appendix A comparison at the 4 corners and the centre (agree = within {tol:.0%} everywhere):")
    for name, e in cmp["entries"].items():
        mark = "agree" if e["agree"] else "DIFFER"
        print(f"  {name}: ours {e['ours'][-1]: .5g}  paper {e['paper'][-1]: .5g} (centre); "
              f"worst {e['worst_relative_difference']:.1%}  {mark}")
    for name, why in cmp["not_compared"].items():
        print(f"  {name}: not compared ({why})")
    return 0


# ---------------------------------------------------------------- polytopes


def _domain_json(d: Any) -> dict[str, float]:
    return {
        "velocity_min_ftps": d.velocity_lo_ftps, "velocity_max_ftps": d.velocity_hi_ftps,
        "altitude_min_ft": d.altitude_lo_ft, "altitude_max_ft": d.altitude_hi_ft,
    }


def _cmd_polytopes(args: argparse.Namespace) -> int:
    """``hsv design polytopes``: each partition's polytope and its approximation errors.

    Vertex systems and convex weights of each partition (paper eq. 4).
    """
    from design.polytope import approximation_errors, build_polytopes, hosvd_singular_values
    from interfaces.weights import N_VERTICES

    p = vehicle_arg(args.vehicle)
    parts = partitions_arg(args.partitions)
    lpv = _fit(args, p)
    out: list[dict[str, Any]] = []
    for poly in build_polytopes(lpv, parts):
        part = poly.partition
        out.append({
            "name": part.name,
            "core": _domain_json(part.core),
            "domain": _domain_json(part.domain),
            "n_vertices": N_VERTICES,
            "weights": "tensor-product Bernstein: degree 2 in V, 1 in H (interfaces.weights)",
            "approximation_error": approximation_errors(lpv, poly),
            "hosvd_singular_values": hosvd_singular_values(lpv, part),
        })
    rep = {
        "partitions": parts.to_json(),
        "error_definition": "max over points of |polytope - reference| / max |trim Jacobian| of the entry",
        "polytopes": out,
    }
    if args.json:
        _print_json(rep)
        return 0
    for rec in out:
        d = rec["domain"]
        err = rec["approximation_error"]
        sv = rec["hosvd_singular_values"]
        print(f"{rec['name']}: V in [{d['velocity_min_ftps']:.6g}, {d['velocity_max_ftps']:.6g}] ft/s, "
              f"H in [{d['altitude_min_ft']:.6g}, {d['altitude_max_ft']:.6g}] ft, {rec['n_vertices']} vertices; "
              f"error vs fit {err['vs_fit']:.2e}, vs trim Jacobians {err['vs_trim']:.2e}")
        print("   HOSVD singular values: V " + ", ".join(f"{x:.3g}" for x in sv["velocity"])
              + "; H " + ", ".join(f"{x:.3g}" for x in sv["altitude"]))
    return 0


# ---------------------------------------------------------------- poles


def poles_summary(lpv: LPVModel) -> dict[str, Any]:
    """Open-loop pole summary over the fit's trim grid (paper Fig. 6a).

    Returns
    -------
    dict
        ``n_trims``, ``unstable_real_pole`` [min, max] (the largest real part at each
        trim), ``flexible_mode_frequencies_radps`` {mode1: [min, max], mode2: [min, max]}
        (imaginary parts of the two fastest pairs).
    """
    import numpy as np

    from design.figures import open_loop_poles

    poles, _ = open_loop_poles(lpv)
    max_re = poles.real.max(axis=1)
    im = np.sort(np.abs(poles.imag), axis=1)
    # each pair appears twice in |imag|: the top two entries are mode 2, the next two mode 1
    f2, f1 = im[:, -1], im[:, -3]
    return {
        "n_trims": int(poles.shape[0]),
        "unstable_real_pole": [float(max_re.min()), float(max_re.max())],
        "flexible_mode_frequencies_radps": {
            "mode1": [float(f1.min()), float(f1.max())], "mode2": [float(f2.min()), float(f2.max())],
        },
    }


def _cmd_poles(args: argparse.Namespace) -> int:
    """``hsv design poles``: DIR/poles.png and the pole summary (paper Fig. 6a)."""
    from design.figures import plot_poles

    p = vehicle_arg(args.vehicle)
    lpv = _fit(args, p)
    path = plot_poles(lpv, Path(args.out))
    rep = {"written": [str(path)], **poles_summary(lpv)}
    if args.json:
        _print_json(rep)
    else:
        print(path)
    return 0


# ---------------------------------------------------------------- validate


def _cmd_validate(args: argparse.Namespace) -> int:
    """``hsv design validate``: DIR/validate.png and the largest LPV-vs-nonlinear difference.

    The model check of the paper's Remark 1 / Fig. 3.
    """
    from design.figures import plot_validation
    from design.polytope import build_polytopes
    from design.trim import TrimError
    from design.validate import StepSequence, validate_lpv

    p = vehicle_arg(args.vehicle)
    parts = partitions_arg(args.partitions)
    if not (args.duration > 0 and args.dt > 0 and args.dt <= args.duration):
        raise UsageError("need 0 < --dt <= --duration")
    if parts.mode_of(args.velocity, args.altitude) is None:
        source = args.partitions or "the default partition file"
        raise UsageError(f"({args.velocity:g} ft/s, {args.altitude:g} ft) is in no partition of {source}")
    lpv = _fit(args, p)
    seq = StepSequence(phi_step=args.phi_step, elevator_step_rad=math.radians(args.elevator_step_deg))
    try:
        res = validate_lpv(p, build_polytopes(lpv, parts), velocity_ftps=args.velocity, altitude_ft=args.altitude,
                           duration_s=args.duration, dt_s=args.dt, sequence=seq)
    except TrimError as exc:
        raise UsageError(str(exc)) from exc
    path = plot_validation(res, Path(args.out))
    rep = {"written": [str(path)], "sequence": {
        "phi_step": seq.phi_step, "elevator_step_deg": args.elevator_step_deg,
        "plus_on_s": [seq.t1_s, seq.t2_s], "minus_on_s": [seq.t2_s, seq.t3_s],
    }, **res.to_json()}
    if args.json:
        _print_json(rep)
    else:
        print(path)
        worst = max(res.max_relative_difference().items(), key=lambda kv: kv[1])
        print(f"largest LPV-vs-nonlinear difference: {worst[1]:.2%} of the response, state {worst[0]}")
    return 0


# ---------------------------------------------------------------- registration


def _common(parser: argparse.ArgumentParser, *, partitions: bool = False, grid: bool = False) -> None:
    parser.add_argument("--vehicle", metavar="PATH", default=None,
                        help="vehicle parameter file (TOML, like plant_sim/data/vehicle_default.toml)")
    if partitions:
        parser.add_argument("--partitions", metavar="PATH", default=None,
                            help="partition file (TOML, like design/data/partitions.toml)")
    if grid:
        parser.add_argument("--n-velocity", type=int, default=17, metavar="N", help="trim grid velocities (17)")
        parser.add_argument("--n-altitude", type=int, default=11, metavar="M", help="trim grid altitudes (11)")
    parser.add_argument("--json", action="store_true", help="print one JSON object on stdout")


def register(dsub: Any) -> None:
    """Add the model subcommands to the ``hsv design`` subparsers."""
    p = add_command(dsub, "trim", _cmd_trim, help="level-flight trim at one point or over the envelope grid")
    p.add_argument("--velocity", type=float, metavar="FTPS")
    p.add_argument("--altitude", type=float, metavar="FT")
    p.add_argument("--grid", action="store_true", help="trim the whole envelope grid (progress on stderr)")
    _common(p, grid=True)

    p = add_command(dsub, "linearize", _cmd_linearize, help="Jacobian A, B, C at a trim")
    p.add_argument("--velocity", type=float, metavar="FTPS", required=True)
    p.add_argument("--altitude", type=float, metavar="FT", required=True)
    p.add_argument("--method", choices=("complex-step", "central"), default="complex-step")
    _common(p)

    p = add_command(dsub, "lpv", _cmd_lpv, help="polynomial LPV fit and comparison with the paper's Appendix A")
    _common(p, grid=True)

    p = add_command(dsub, "polytopes", _cmd_polytopes, help="tensor-product polytopes of each partition")
    _common(p, partitions=True, grid=True)

    p = add_command(dsub, "poles", _cmd_poles, help="open-loop poles over the envelope (PNG, paper Fig. 6a)")
    p.add_argument("--out", metavar="DIR", required=True, help="directory for poles.png")
    _common(p, grid=True)

    p = add_command(dsub, "validate", _cmd_validate,
                    help="nonlinear vs polytopic LPV model under the same input (PNG, Fig. 3)")
    p.add_argument("--out", metavar="DIR", required=True, help="directory for validate.png")
    p.add_argument("--velocity", type=float, default=9000.0, metavar="FTPS", help="trim velocity (9000)")
    p.add_argument("--altitude", type=float, default=87500.0, metavar="FT", help="trim altitude (87500)")
    p.add_argument("--duration", type=float, default=1.5, metavar="S", help="horizon, s (1.5; the open loop is "
                   "unstable)")
    p.add_argument("--dt", type=float, default=1e-3, metavar="S", help="RK4 step, s (0.001)")
    p.add_argument("--phi-step", type=float, default=0.01, help="fuel-ratio step amplitude (0.01)")
    p.add_argument("--elevator-step-deg", type=float, default=0.1, help="elevator step amplitude, deg (0.1)")
    _common(p, partitions=True, grid=True)
