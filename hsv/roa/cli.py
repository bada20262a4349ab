"""``hsv design roa``: the measured region of attraction of a gains design (nonlinear, saturated plant).

See :mod:`hsv.roa.flight` for the rule and :mod:`hsv.roa.region` for the measurement. Imported whenever ``hsv`` builds
its parser: only the standard library (and the stdlib-only
:mod:`design.cli_inputs`) at module level; numpy, the plant and the
controller are imported inside the handler.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

from design.cli_inputs import artifact_arg, vehicle_arg
from interfaces.cli_text import add_command
from interfaces.errors import UsageError

AXIS_LABELS: tuple[tuple[str, str], ...] = (
    ("alpha_deg", "alpha (deg)"), ("theta_deg", "theta (deg)"), ("q_degps", "Q (deg/s)"),
    ("altitude_ft", "H (ft)"), ("velocity_ftps", "V (ft/s)"),
)


def _progress(message: str) -> None:
    print(f"[roa] {message}", file=sys.stderr, flush=True)


def _positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from exc
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return value


def _cmd_roa(args: argparse.Namespace) -> int:
    """``hsv design roa``: the measured region of attraction, its map and the certified boundary's flights.

    Largest initial offset from trim (alpha, theta, Q, H, V; both signs) that recovers, by bisection, at
    each partition centre and the paper's initial point, all flights of one bisection iteration batched;
    a 2-D map (alpha x H) at the paper's point with the certified box and the certified set's section;
    the certified box's boundary flown at the four trims and the envelope's corners. Progress goes to
    stderr.
    """
    from design.trim import TrimError
    from hsv.roa.certified import certified_box, certified_section
    from hsv.roa.flight import REQUIRED_BOX, RecoveryRule, default_cases
    from hsv.roa.region import certified_inside_measured, map_half_widths, measure_roa, plot_roa_map, roa_map

    t_start = time.perf_counter()
    if args.map_points != 0 and args.map_points < 2:
        raise UsageError(f"--map-points must be 0 (no map) or >= 2, got {args.map_points}")
    if args.iterations < 0:
        raise UsageError(f"--iterations must be >= 0, got {args.iterations}")
    vehicle = vehicle_arg(args.vehicle)
    art = artifact_arg(args.artifact, expected_vehicle_sha256=vehicle.sha256())
    rule = RecoveryRule(horizon_s=args.horizon)
    try:
        cases = default_cases(art, vehicle)
    except TrimError as exc:
        raise UsageError(f"cannot trim the measurement points: {exc}") from exc
    region = getattr(art, "certified_region", None)
    box = certified_box(region)
    _progress(f"{art.method}: {len(cases)} trims x 5 axes x 2 signs, {rule.horizon_s:g} s flights, "
              f"1 + {args.iterations} batched runs")
    # the certified half-widths are flown too (seeds), so "certified inside measured" is decided by
    # flights at the box's faces, not by the resolution of the bisection
    # and so is the required set (REQUIRED_BOX): required_inside_measured is decided by flights at it
    seeds = [REQUIRED_BOX] if box is None else [box, REQUIRED_BOX]
    result = measure_roa(art, vehicle, cases, rule=rule, iterations=args.iterations, seeds=seeds, progress=_progress)
    _progress(f"bisection done in {result.wall_s:.1f} s")
    map_png: str | None = None
    if args.map_points:
        measured = result.points[-1]  # the paper's initial point (last of default_cases)
        section = certified_section(region)
        wa, wh = map_half_widths(measured, box, result.max_offsets, section=section)
        _progress(f"map at {measured.case.label}: {args.map_points} x {args.map_points} flights over "
                  f"alpha +-{wa:.3g} deg x H +-{wh:.3g} ft")
        rmap = roa_map(art, vehicle, measured.case, alpha_half_width_deg=wa, altitude_half_width_ft=wh,
                       n_points=args.map_points, rule=rule)
        out = Path(args.out) / f"roa-map-{art.method}.png"
        try:
            plot_roa_map(rmap, out, box=box, measured=measured, section=section,
                         title=f"{art.method}: region of attraction at V = {measured.case.velocity_ftps:g} ft/s, "
                               f"H = {measured.case.altitude_ft:g} ft ({rule.horizon_s:g} s)")
        except OSError as exc:
            raise UsageError(f"cannot write {out}: {exc}") from exc
        map_png = str(out)
        _progress(f"map: {rmap.counts()} -> {out}")
    inside = None if box is None else certified_inside_measured(result, box)
    boundary = None if box is None or not args.boundary else _fly_boundary(art, vehicle, cases, box, rule)
    doc: dict[str, Any] = {
        "method": art.method,
        "points": [p.to_json() for p in result.points],
        "certified_region": None if region is None else region.to_json(),
        "certified_inside_measured": inside,
        "required_box": dict(REQUIRED_BOX),
        "required_inside_measured": certified_inside_measured(result, REQUIRED_BOX),
        "certified_box": box,
        "certified_boundary_recovered": None if boundary is None else all(b["recovered"] == b["flights"]
                                                                            for b in boundary),
        "certified_boundary": boundary,
        "rule": rule.describe(),
        "map_png": map_png,
        "wall_s": time.perf_counter() - t_start,
    }
    if args.json:
        print(json.dumps(doc, indent=2, allow_nan=False))
        return 0
    _print_table(doc, result, box)
    return 0


def _fly_boundary(art: Any, vehicle: Any, cases: list[Any], box: dict[str, float], rule: Any) -> list[dict[str, Any]]:
    """The certified box's 32 vertices and 10 face centres flown at every trim and the envelope's corners."""
    from hsv.roa.certified import envelope_corner_cases
    from hsv.roa.region import fly_certified_boundary

    trims = [*cases, *envelope_corner_cases(art, vehicle)]
    _progress(f"certified boundary: 42 points x {len(trims)} trims (the four and the envelope's corners), "
              f"{rule.horizon_s:g} s flights")
    out = []
    for b in fly_certified_boundary(art, vehicle, trims, box=box, rule=rule):
        o = b.outcome
        out.append({"label": b.case.label, "velocity_ftps": b.case.velocity_ftps, "altitude_ft": b.case.altitude_ft,
                    "flights": int(o.settled.size), "recovered": int(o.settled.sum()),
                    "departed": int(o.departed.sum()),
                    "worst_altitude_error_ft": _finite_max(o.altitude_error_ft),
                    "worst_velocity_error_ftps": _finite_max(o.velocity_error_ftps)})
        _progress(f"  {b.case.label}: {out[-1]['recovered']} of {out[-1]['flights']} recover")
    return out


def _finite_max(values: Any) -> float | None:
    import numpy as np

    v = np.abs(np.asarray(values, dtype=float))
    v = v[np.isfinite(v)]
    return float(v.max()) if v.size else None


def _print_table(doc: dict[str, Any], result: Any, box: dict[str, float] | None) -> None:
    """The readable form: one block per trim, one row per axis."""
    print(f"{doc['method']}: measured region of attraction (largest recovering offset from trim per axis)")
    print(f"rule: {doc['rule']}")
    for p in result.points:
        c = p.case
        extra = "" if p.trim_recovers else "  (the trim itself does not recover)"
        print(f"\n{c.label}: V = {c.velocity_ftps:g} ft/s, H = {c.altitude_ft:g} ft{extra}")
        head = f"  {'axis':<12} {'neg':>10} {'pos':>10}"
        if box is not None:
            head += f" {'certified':>10}  inside"
        print(head)
        for key, label in AXIS_LABELS:
            neg, pos = p.axes[key]
            bound = result.max_offsets[key]
            row = f"  {label:<12} {_fmt(neg, bound)} {_fmt(pos, bound)}"
            if box is not None:
                ok = neg <= -box[key] and pos >= box[key]
                row += f" {'+-' + format(box[key], '.4g'):>10}  {'yes' if ok else 'NO'}"
            print(row)
    print()
    if box is None:
        print("certified region: none in this artifact")
    else:
        print(f"certified box inside the measured region at every point: "
              f"{'yes' if doc['certified_inside_measured'] else 'NO'}")
    print(f"required set {doc['required_box']} inside the measured region at every point: "
          f"{'yes' if doc['required_inside_measured'] else 'NO'}")
    if doc["certified_boundary"] is not None:
        for b in doc["certified_boundary"]:
            print(f"certified boundary at {b['label']}: {b['recovered']} of {b['flights']} recover")
    if doc["map_png"] is not None:
        print(f"map: {doc['map_png']}")
    print(f"wall time {doc['wall_s']:.1f} s (values marked >= reached the search bound)")


def _fmt(value: float, bound: float) -> str:
    """A signed value, marked '>=' when it reached the search bound."""
    text = f"{value:+.4g}"
    return f"{'>=' + text if abs(value) >= bound else text:>10}"


def register(dsub: Any) -> None:
    """Add ``roa`` to the ``hsv design`` subparsers."""
    p = add_command(dsub, "roa", _cmd_roa,
                    help="measured region of attraction of a gains design on the nonlinear saturated plant")
    p.add_argument("--artifact", metavar="PATH", required=True, help="gains artifact (hsv design synthesize)")
    p.add_argument("--vehicle", metavar="TOML", default=None, help="vehicle parameter file (default: shipped)")
    p.add_argument("--horizon", metavar="S", type=_positive, default=150.0,
                   help="simulated seconds per flight; settling is judged at its end (default 150)")
    p.add_argument("--iterations", metavar="K", type=int, default=8,
                   help="bisection iterations after the first run (default 8; log scale, ~3.6%% resolution)")
    p.add_argument("--out", metavar="DIR", default="artifacts", help="directory of the map PNG (default artifacts)")
    p.add_argument("--map-points", metavar="N", type=int, default=21,
                   help="the map is N x N flights (default 21; 0: no map)")
    p.add_argument("--no-boundary", dest="boundary", action="store_false",
                   help="skip flying the certified box's 32 vertices and 10 face centres at the trims and the "
                        "envelope's corners (certified_boundary_recovered)")
    p.add_argument("--json", action="store_true", help="print JSON")
