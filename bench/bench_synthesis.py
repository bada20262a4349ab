"""Synthesis benchmark: our formulation against the straightforward one and against SCS, same run.

For every method (pdt, mpdt, arbitrary, lpv) and every variant the two-step design is run
and the certificate checked with numpy:

* ``ours``: scaled and equilibrated coordinates, gains zero on the flexible states with a
  block-diagonal X (fewer unknowns), the disturbance channel Schur-folded in step 2,
  Clarabel with the faer factorisation, no iterative refinement, a looser gap in step 1;
* ``scaled_only``: our coordinates, but the full 15-state problem, 21 x 21 blocks in both
  steps, Clarabel with tight tolerances and iterative refinement (its defaults);
* ``straightforward``: the same in physical coordinates (no scaling, no structure);
* ``scs``: our formulation solved by SCS.

Prints one JSON document: per method and variant the wall time, solver time, certificate
margin (negative: certified), gamma0, max gain and status, plus the totals and the speed-up
of ours over each other variant (a variant that is refused still has a time). Usage::

    .venv/bin/python bench/bench_synthesis.py [--methods pdt,lpv] [--skip scs]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import sys
import time
from typing import Any

from design.lmi import SolverOptions
from design.lpv import fit_lpv
from design.synthesis import SynthesisError, default_settings, synthesize
from interfaces.partitions import load_partitions
from plant_sim.params import default_vehicle

VARIANTS = ("ours", "scaled_only", "straightforward", "scs")
SCS_MAX_ITERS = 5000


def _settings(method: str, variant: str, n_modes: int) -> Any:
    n = 1 if method == "lpv" else n_modes
    s = default_settings(method, n)
    if variant == "straightforward":
        return dataclasses.replace(s, structured=False, scaled=False)
    if variant == "scaled_only":
        return dataclasses.replace(s, structured=False)
    if variant == "scs":
        # SCS is first order: 1e-6 tolerances and an iteration cap keep its run to about a minute
        return dataclasses.replace(s, solver=SolverOptions(name="SCS", extra={"eps_abs": 1e-6, "eps_rel": 1e-6,
                                                                             "max_iters": SCS_MAX_ITERS}))
    return s


def run(methods: list[str], variants: list[str]) -> dict[str, Any]:
    """Run every (method, variant) and collect the figures."""
    vehicle = default_vehicle()
    parts = load_partitions()
    lpv = fit_lpv(vehicle)
    rows: list[dict[str, Any]] = []
    for method in methods:
        for variant in variants:
            t0 = time.perf_counter()
            row: dict[str, Any] = {"method": method, "variant": variant}
            try:
                res = synthesize(vehicle=vehicle, partitions=parts, settings=_settings(method, variant, parts.n_modes),
                                 lpv=lpv)
                row |= {
                    "certified": True, "certificate_min_margin": res.report.min_margin,
                    "gamma0": res.artifact.gamma0, "max_gain": res.artifact.diagnostics.max_gain,
                    "solve_time_s": res.step1.solve_time_s + res.step2.solve_time_s,
                    "status": [res.step1.status, res.step2.status],
                }
            except SynthesisError as exc:
                row |= {"certified": False, "error": str(exc)[:300]}
            row["wall_time_s"] = time.perf_counter() - t0
            print(f"[bench] {method:9s} {variant:15s} {row['wall_time_s']:7.2f} s  "
                  f"margin {row.get('certificate_min_margin')}", file=sys.stderr, flush=True)
            rows.append(row)
    totals = {v: sum(r["wall_time_s"] for r in rows if r["variant"] == v) for v in variants}
    speedups: dict[str, dict[str, float]] = {}
    if "ours" in variants:
        for base_name in ("scaled_only", "straightforward", "scs"):
            if base_name not in variants:
                continue
            speedups[base_name] = {}
            for method in methods:
                ours = next(r for r in rows if r["method"] == method and r["variant"] == "ours")
                base = next(r for r in rows if r["method"] == method and r["variant"] == base_name)
                speedups[base_name][method] = base["wall_time_s"] / ours["wall_time_s"]
    return {
        "benchmark": "synthesis", "machine": {"cpus": os.cpu_count(), "python": platform.python_version()},
        "rows": rows, "total_wall_time_s": totals, "speedup_of_ours_over": speedups,
        "target": "ours: all four methods <= 10 s total; each >= 5x faster than straightforward at an equal or "
                  "better (more negative) margin",
    }


def main() -> int:
    """Parse the options, run, print JSON."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--methods", default="pdt,mpdt,arbitrary,lpv")
    ap.add_argument("--skip", default="", help="comma-separated variants to skip")
    args = ap.parse_args()
    skip = {v for v in args.skip.split(",") if v}
    out = run([m for m in args.methods.split(",") if m], [v for v in VARIANTS if v not in skip])
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
