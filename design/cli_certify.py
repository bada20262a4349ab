"""``hsv design certify | tradeoff``: the certified saturation region of gains, and speed against size.

Imported whenever ``hsv`` builds its parser: only the standard library (and the stdlib-only
:mod:`design.cli_inputs`) at module level.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from design.cli_inputs import artifact_arg, comma_floats, fitted_model_args, vehicle_arg
from interfaces.cli_text import add_command
from interfaces.errors import UsageError

DEFAULT_ARTIFACT = Path("artifacts") / "gains-pdt.json"
"""The scheduled law ``hsv design tradeoff`` marks when no --artifact is given (if it exists)."""


def _say(message: str) -> None:
    print(f"[certify] {message}", file=sys.stderr, flush=True)


def _budget(path: str | None) -> Any:
    from design.budget import BudgetFileError, load_sector_budget
    from design.schedule import SectorBudget

    if path is None:
        return SectorBudget()
    try:
        return load_sector_budget(path)
    except BudgetFileError as exc:
        raise UsageError(str(exc)) from exc


def _cmd_certify(args: argparse.Namespace) -> int:
    """``hsv design certify``: the artifact's certified box; exit 1 when the gains have no sector certificate.

    The largest box s x (the required offsets) inside a set the generalized sector condition certifies
    for the artifact's gains, with the actuator saturation: envelope-wide (one common P, and for
    PDT/MPDT mode-wise P_i with the (M)PDT growth; the better is reported) and frozen at the four trims.
    A missing, corrupt or tampered artifact is refused (exit 2).
    """
    from design.certify import certify_artifact
    from design.sector import SectorError

    vehicle = vehicle_arg(args.vehicle)
    art = artifact_arg(args.artifact)  # its stored certificates are re-checked on load
    if art.vehicle_sha256 != vehicle.sha256():
        _say(f"warning: {args.artifact} was designed for vehicle {art.vehicle_sha256[:12]}..., the trims "
             f"(headroom) are this vehicle's {vehicle.sha256()[:12]}...")
    _say(f"{art.method}: the generalized sector condition on {art.n_modes} mode(s) x 6 vertices"
         + ("" if art.schedule is None else f" (the outer of {len(art.schedule.levels)} levels)"))
    try:
        rep = certify_artifact(art, vehicle, _budget(args.budget), progress=_say)
    except SectorError as exc:
        print(f"hsv: design certify: no sector certificate for these gains: {exc}", file=sys.stderr)
        return 1
    out: dict[str, Any] = {"method": art.method, **rep.to_json(), "artifact": str(args.artifact)}
    stored = art.certified_region
    out["stored_box_scale"] = getattr(stored, "box_scale", None)
    if art.schedule is not None:
        out["levels"] = [{"pole_max_real": lv.pole_max_real, "fraction": lv.fraction, "gamma0": lv.gamma0}
                         for lv in art.schedule.levels]
    if args.json:
        print(json.dumps(out, indent=2, allow_nan=False))
    else:
        trims = ", ".join(f"{t['label']} {t['box_scale']:.3f}" for t in rep.per_trim)
        axes = ", ".join(f"{k} {v:.3g}" for k, v in rep.axes.items())
        print(f"{art.method}: certified box x {rep.box_scale:.3f} envelope-wide ({rep.structure} P); frozen: "
              f"{trims}; along each axis alone: {axes}")
    return 0


def _cmd_tradeoff(args: argparse.Namespace) -> int:
    """``hsv design tradeoff``: the sweep's figure and table, and where a scheduled law lands.

    One-function designs (the largest certified box for a pole half-plane) over a sweep of half-planes;
    writes DIR/tradeoff.json and DIR/tradeoff.png and marks a scheduled law (--artifact) where it lands.
    """
    from design.certify import DEFAULT_TRADEOFF_POLES, artifact_loop, plot_tradeoff, slowest_pole, tradeoff
    from design.sector import SectorError

    budget = _budget(args.budget)
    t0 = time.perf_counter()
    scheduled = None
    if args.artifact is None and DEFAULT_ARTIFACT.exists():
        args.artifact = str(DEFAULT_ARTIFACT)
    if args.artifact is not None:
        art = artifact_arg(args.artifact)
        loop = artifact_loop(art, budget.headroom_fraction)
        if art.schedule is not None:
            import numpy as np

            from interfaces.schedule import SCHEDULE_STATES

            inner = art.schedule.levels[-1].gains[:, :, :, list(SCHEDULE_STATES)]
            region = art.certified_region
            scheduled = {"box_scale": float(getattr(region, "box_scale", art.schedule.levels[0].fraction)),
                         "slowest_pole_real": slowest_pole(loop, np.asarray(inner)),
                         "levels": len(art.schedule.levels), "artifact": str(args.artifact)}
    else:
        loop = _loop_from_model(args)
    poles = tuple(args.poles) if args.poles is not None else DEFAULT_TRADEOFF_POLES
    _say(f"one-function designs over {len(poles)} pole half-planes")
    try:
        points = tradeoff(loop, budget, poles, progress=_say)
    except SectorError as exc:
        print(f"hsv: design tradeoff: {exc}", file=sys.stderr)
        return 1
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    fig = plot_tradeoff(points, scheduled, out_dir)
    rows = [{"pole_max_real": p.pole_max_real, "slowest_pole_real": p.slowest_pole_real, "box_scale": p.box_scale,
             "product": -p.slowest_pole_real * p.box_scale, "max_gain": p.max_gain} for p in points]
    doc = {"one_function": rows, "scheduled": scheduled, "required": budget.box(), "figure": str(fig),
           "seconds": time.perf_counter() - t0}
    (out_dir / "tradeoff.json").write_text(json.dumps(doc, indent=2, allow_nan=False))
    _say(f"wrote {out_dir / 'tradeoff.json'} and {fig}")
    if args.json:
        print(json.dumps(doc, indent=2, allow_nan=False))
    else:
        for r in rows:
            print(f"Re < {r['pole_max_real']:7.3f}: slowest {r['slowest_pole_real']:8.4f} rad/s, box x "
                  f"{r['box_scale']:.3f} (product {r['product']:.4f})")
        if scheduled is not None:
            print(f"scheduled law: box x {scheduled['box_scale']:.3f}, slowest {scheduled['slowest_pole_real']:.4f} "
                  f"rad/s ({scheduled['levels']} levels)")
    return 0


def _loop_from_model(args: argparse.Namespace) -> Any:
    """The switched design's saturated loop from the vehicle and partitions (no artifact)."""
    from design.sector_design import saturated_loop
    from design.synthesis import default_settings, design_problem

    vehicle, parts, lpv = fitted_model_args(args, _say)
    s = default_settings("pdt", parts.n_modes)
    augs, _, _, _, headroom = design_problem(vehicle, parts, s, lpv, None)
    assert s.sector is not None
    return saturated_loop(augs, headroom, s.sector.headroom_fraction)


def _poles(text: str) -> tuple[float, ...]:
    vals = comma_floats(text)
    if not all(v < 0 for v in vals):
        raise argparse.ArgumentTypeError("expected negative pole half-planes (rad/s)")
    return vals


def register(dsub: Any) -> None:
    """Add ``certify`` and ``tradeoff`` to the ``hsv design`` subparsers."""
    c = add_command(dsub, "certify", _cmd_certify,
                    help="the certified saturation region of a gains artifact (generalized sector condition)")
    c.add_argument("--artifact", metavar="PATH", required=True, help="gains artifact (any formulation)")
    c.add_argument("--vehicle", metavar="TOML", default=None, help="vehicle parameter file (default: shipped)")
    c.add_argument("--budget", metavar="TOML", default=None,
                   help="budget file whose [sector] table sets the required box and headroom (default: shipped)")
    c.add_argument("--json", action="store_true", help="print JSON")

    t = add_command(dsub, "tradeoff", _cmd_tradeoff,
                    help="slowest pole against certified box scale: one quadratic function, and a scheduled law")
    t.add_argument("--out", metavar="DIR", required=True, help="output directory")
    t.add_argument("--artifact", metavar="PATH", default=None,
                   help="a scheduled artifact: its loop and where its law lands (default: artifacts/gains-pdt.json "
                        "when present, else the shipped model's switched polytopes and no marker)")
    t.add_argument("--poles", type=_poles, default=None, metavar="LIST",
                   help="comma-separated pole half-planes, rad/s, written --poles=-0.02,-0.08 (default -0.01 ... -0.2)")
    t.add_argument("--vehicle", metavar="TOML", default=None, help="vehicle parameter file (default: shipped)")
    t.add_argument("--partitions", metavar="TOML", default=None, help="partition file (default: shipped)")
    t.add_argument("--budget", metavar="TOML", default=None, help="budget file ([sector] table)")
    t.add_argument("--json", action="store_true", help="print JSON")
