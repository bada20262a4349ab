"""``hsv fsw export | build | compare``: the C flight software's start-up tables, its build, and its flights
against the Python controller's.

Imported whenever ``hsv`` builds its parser: only the standard library at module level.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from interfaces.cli_text import add_command


def _usage_error(message: str) -> Exception:
    from interfaces.errors import UsageError

    return UsageError(message)


def _cmd_export(args: argparse.Namespace) -> int:
    """``hsv fsw export``: write the table file of ``--artifact`` to ``--out``.

    Every matrix the controller computes at start-up, computed by the Python controller's code, with the
    artifact's content hash and a checksum (hsv/fsw/export.py documents the layout).
    """
    from hsv.fsw.export import artifact_sha, export_tables
    from interfaces.artifact import ArtifactError, load_artifact

    try:
        art = load_artifact(args.artifact)
    except ArtifactError as exc:
        raise _usage_error(str(exc)) from exc
    try:
        path = export_tables(art, args.out)
    except OSError as exc:
        raise _usage_error(f"cannot write {args.out}: {exc}") from exc
    doc = {"tables": str(path), "bytes": path.stat().st_size, "artifact": str(args.artifact),
           "artifact_sha256": artifact_sha(art), "method": art.method,
           "levels": 1 if art.schedule is None else len(art.schedule.levels), "modes": art.n_modes}
    print(json.dumps(doc, indent=2) if args.json else f"wrote {path} ({doc['bytes']} bytes, {art.method}, "
          f"{doc['levels']} level(s)) from {args.artifact}")
    return 0


def _cmd_build(args: argparse.Namespace) -> int:
    """``hsv fsw build``: build the library and the executable; exit 1 when the build fails.

    make in flight_controller/fsw/ with gcc (or $CC): -std=c11 -O2 -Wall -Wextra -Wpedantic -Werror; the
    MAVLink C headers of the project's dialect are generated first (pymavlink's mavgen, build/fsw/mavlink).
    """
    from hsv.fsw.build import BuildError, build, build_lock

    try:
        with build_lock():
            res = build()
    except BuildError as exc:
        print(f"hsv: fsw build: {exc}", file=sys.stderr)
        return 1
    doc = {"library": str(res.library), "executable": str(res.executable), "compiler": res.compiler,
           "seconds": res.seconds}
    print(json.dumps(doc, indent=2) if args.json else f"built {res.library} and {res.executable} with {res.compiler} "
          f"in {res.seconds:.2f} s")
    return 0


def _cmd_compare(args: argparse.Namespace) -> int:
    """``hsv fsw compare``: fly each scenario with both controllers and compare the two flights.

    Each scenario flown by hsv up --lockstep twice, --fc-impl python then c; the flight_log.csv files
    compared in every numeric column to --tolerance of the column's scale, the modes step by step, and
    the command and injection counts. Exit 0 when every scenario is equal, 1 when one differs or a
    flight fails.
    """
    from pathlib import Path

    from hsv.fsw.compare import CompareError, compare_scenario
    from hsv.scenario import ScenarioError, load_scenario

    names = args.scenario or ["paper"]
    for name in names:
        try:
            load_scenario(name)
        except ScenarioError as exc:
            raise _usage_error(str(exc)) from exc
    if not Path(args.artifact).exists():
        raise _usage_error(f"{args.artifact}: no such gains artifact (hsv design synthesize --out {args.artifact})")
    runs_dir = Path(args.runs_dir)
    results = []
    for name in names:
        try:
            results.append(compare_scenario(name, artifact=args.artifact, runs_dir=runs_dir,
                                            duration_s=args.duration, tolerance=args.tolerance))
        except CompareError as exc:
            print(f"hsv: fsw compare: {exc}", file=sys.stderr)
            return 1
    doc = {"equal": all(r["equal"] for r in results), "tolerance": args.tolerance, "artifact": args.artifact,
           "scenarios": results}
    if args.json:
        print(json.dumps(doc, indent=2))
    else:
        for r in results:
            verdict = "equal" if r["equal"] else "DIFFERENT"
            print(f"{r['scenario']}: {verdict}: {r['steps']} steps, worst {r['worst_column']} "
                  f"{r['worst_relative_error']:.2e} of its scale, modes {'equal' if r['modes_equal'] else 'differ'} "
                  f"({len(r['switch_steps'])} switches), {r['saturated_steps']} saturated steps, commands accepted "
                  f"{r['counts']['commands_accepted']['python']}/{r['counts']['commands_accepted']['c']}")
    return 0 if doc["equal"] else 1


def register(sub: Any) -> Any:
    """Add the ``fsw`` command group."""
    parser = sub.add_parser("fsw", help="the flight software in C: start-up tables, build, back-to-back flights",
                            description="The C flight software (fsw/): its start-up tables from a gains artifact, "
                                        "and its build (gcc and make; build/fsw/, git-ignored).")
    fsub = parser.add_subparsers(dest="fsw_command", metavar="STEP")
    fsub.required = True
    e = add_command(fsub, "export", _cmd_export, help="write the C code's start-up tables from a gains artifact")
    e.add_argument("--artifact", metavar="PATH", required=True, help="gains artifact")
    e.add_argument("--out", metavar="FILE", required=True, help="table file to write")
    e.add_argument("--json", action="store_true", help="print JSON")
    b = add_command(fsub, "build", _cmd_build,
                    help="compile the C flight software (build/fsw/libhsvfsw.so, build/fsw/hsv-fc)")
    b.add_argument("--json", action="store_true", help="print JSON")
    c = add_command(fsub, "compare", _cmd_compare,
                    help="fly scenarios with the Python and the C controller, compare the logs")
    c.add_argument("--scenario", action="append", metavar="NAME|TOML",
                   help="scenario to fly (repeatable; default paper)")
    c.add_argument("--duration", type=float, default=None, help="cut each flight to S simulated seconds")
    c.add_argument("--artifact", default="artifacts/gains-pdt.json", help="gains artifact both controllers fly")
    c.add_argument("--runs-dir", default="runs", help="parent of the two run directories of each scenario")
    c.add_argument("--tolerance", type=float, default=1e-9, help="relative to each column's scale (1e-9)")
    c.add_argument("--json", action="store_true", help="print JSON")
    return fsub
