"""Synthesis benchmark: the default (sector) designs, the two-step designs they replaced, and variants.

For every method (pdt, mpdt, arbitrary, lpv) and every variant the design is run and its
certificate checked with numpy:

* ``ours``: the default formulation (the sector-certified schedule of 12 levels, shared by the
  switched methods, its levels and region designed as parallel tasks, then each method's
  H-infinity certificate; docs/synthesis.md section 8), all four designs in a pool of ``--jobs``
  worker processes (default 2, the machine's cores); the target: <= 15 s from submitting the four
  designs to the last result;
* ``ours_serial``: the same designs one after the other in this process (jobs = 1);
* ``region``: the baseline in the same run, the two-step region formulation the sector designs
  replaced (saturation-free box, guaranteed cost), the four in the same pool;

and, for the two-step LMIs of Theorem 1 / Corollary 1 themselves (the region formulation):

* ``region_serial``: scaled and equilibrated coordinates, gains zero on the flexible states and the
  cascade reduction (the 11-state rigid problem, the flexible block of X lifted in closed form:
  :mod:`design.cascade`), the disturbance channel Schur-folded, the conic data
  written directly for Clarabel (no cvxpy), Clarabel with the faer factorisation on one
  thread, no iterative refinement, a looser gap in step 1, one design after the other in this
  process (the per-design times the speed-ups of the variants below use);
* ``scaled_only``: our coordinates, but the full 15-state problem, 21 x 21 blocks in both
  steps, modelled in cvxpy, Clarabel with tight tolerances and iterative refinement (its
  defaults): the first variant that certifies;
* ``straightforward``: the same in physical coordinates (no scaling, no structure): the
  target's reference, which never certifies (Clarabel stops with a numerical error), so that
  its time is a time to failure and ``targets.note`` says how the target is read against it;
* ``scs``: our formulation (modelled in cvxpy) solved by SCS.

Prints one JSON document: per method and variant the wall and CPU time, per step the time
spent building the solver's data (cvxpy: its compilation) and solving (as the solver reports
it) and the iterations, the certificate margin (negative: certified), gamma0 and max gain;
then the totals, the speed-ups and the targets. The LPV fit (shared by every design) is timed
apart. Usage::

    .venv/bin/python bench/bench_synthesis.py [--methods pdt,lpv] [--skip scs,straightforward] [--jobs 2]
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

from design.lmi_problem import LMISolution, SolverOptions
from design.lpv import fit_lpv
from design.problem import SynthesisError
from design.settings import DesignSettings, SynthesisResult, default_settings
from design.synthesis_pool import synthesize_methods
from interfaces.partitions import PartitionSet, load_partitions
from plant_sim.params import VehicleParams, default_vehicle

VARIANTS = ("ours", "ours_serial", "region", "region_serial", "scaled_only", "straightforward", "scs")
POOLED = ("ours", "ours_serial", "region", "region_serial")
"""Variants run as one batch of four designs (the others one design at a time)."""
SCS_MAX_ITERS = 5000
TOTAL_TARGET_S = 15.0
SPEEDUP_TARGET = 5.0
MARGIN_RTOL = 0.05
"""Margins within 5 % count as equal: every certified variant ends at the imposed eps = 1e-5 (the
constraints are active), to within the solver's accuracy."""


def _settings(method: str, variant: str, n_modes: int) -> DesignSettings:
    n = 1 if method == "lpv" else n_modes
    if variant in ("ours", "ours_serial"):
        return default_settings(method, n)
    s = default_settings(method, n, formulation="region")
    if variant == "straightforward":
        return dataclasses.replace(s, structured=False, scaled=False)
    if variant == "scaled_only":
        return dataclasses.replace(s, structured=False)
    if variant == "scs":
        # SCS is first order: 1e-6 tolerances and an iteration cap keep its run to about a minute
        return dataclasses.replace(s, solver=SolverOptions(name="SCS", extra={"eps_abs": 1e-6, "eps_rel": 1e-6,
                                                                             "max_iters": SCS_MAX_ITERS}))
    return s


def _margin_ok(ours: float | None, base: float | None) -> bool:
    """Ours certified, and the baseline refused or its margin not better than ours by more than MARGIN_RTOL."""
    if ours is None or ours >= 0:
        return False
    return base is None or ours <= base * (1.0 - MARGIN_RTOL)


def _speedup_met(v: dict[str, Any]) -> bool:
    """Ours certified and, against a baseline that certifies, >= SPEEDUP_TARGET faster at an equal or better margin."""
    if v["margin_ours"] is None or v["margin_ours"] >= 0:
        return False
    if not v["baseline_certified"]:
        return True
    return bool(v["speedup"] >= SPEEDUP_TARGET and _margin_ok(v["margin_ours"], v["margin_baseline"]))


def _step(sol: LMISolution) -> dict[str, Any]:
    return {"build_time_s": sol.build_time_s, "solve_time_s": sol.solve_time_s, "wall_time_s": sol.wall_time_s,
            "iterations": sol.iterations, "status": sol.status}


def _row(method: str, variant: str, res: SynthesisResult | SynthesisError) -> dict[str, Any]:
    row: dict[str, Any] = {"method": method, "variant": variant}
    if isinstance(res, SynthesisError):
        return row | {"certified": False, "error": str(res)[:300]}
    region = res.artifact.certified_region
    out = row | {
        "certified": True, "certificate_min_margin": res.report.min_margin, "gamma0": res.artifact.gamma0,
        "max_gain": res.artifact.diagnostics.max_gain, "wall_time_s": res.total_time_s, "cpu_time_s": res.cpu_time_s,
        "box_scale": getattr(region, "box_scale", None),
    }
    if res.step1 is not None and res.step2 is not None:
        out |= {"gamma0_opt": res.step1.gamma0, "kappa": res.step2.kappa, "step1": _step(res.step1),
                "step2": _step(res.step2)}
    return out


def _variant(methods: list[str], variant: str, vehicle: VehicleParams, parts: PartitionSet, lpv: Any,
             jobs: int) -> tuple[list[dict[str, Any]], float]:
    settings = [_settings(m, variant, parts.n_modes) for m in methods]
    t0 = time.perf_counter()
    results = synthesize_methods(vehicle=vehicle, partitions=parts, settings=settings, lpv=lpv, jobs=jobs)
    wall = time.perf_counter() - t0
    rows = []
    for method, res in zip(methods, results, strict=True):
        row = _row(method, variant, res)
        if "wall_time_s" not in row:  # refused: no result to time, so the share of the batch
            row["wall_time_s"] = None
        rows.append(row)
        print(f"[bench] {method:9s} {variant:15s} {row['wall_time_s'] or float('nan'):7.2f} s  "
              f"margin {row.get('certificate_min_margin')}", file=sys.stderr, flush=True)
    return rows, wall


def run(methods: list[str], variants: list[str], jobs: int) -> dict[str, Any]:
    """Run every (method, variant) and collect the figures."""
    vehicle = default_vehicle()
    parts = load_partitions()
    t0 = time.perf_counter()
    lpv = fit_lpv(vehicle)
    lpv_fit_s = time.perf_counter() - t0
    load_start = os.getloadavg()
    rows: list[dict[str, Any]] = []
    batch_wall: dict[str, float] = {}
    for variant in variants:
        # the baselines fail by a solver error after a while: time them one by one, in this process
        if variant in POOLED:
            got, wall = _variant(methods, variant, vehicle, parts, lpv, jobs if variant in ("ours", "region") else 1)
            rows += got
            batch_wall[variant] = wall
        else:
            wall = 0.0
            for method in methods:
                t1 = time.perf_counter()
                got, _ = _variant([method], variant, vehicle, parts, lpv, 1)
                got[0]["wall_time_s"] = got[0]["wall_time_s"] or time.perf_counter() - t1
                rows += got
                wall += time.perf_counter() - t1
            batch_wall[variant] = wall

    def find(method: str, variant: str) -> dict[str, Any] | None:
        return next((r for r in rows if r["method"] == method and r["variant"] == variant), None)

    ref = "region_serial" if "region_serial" in variants else "region"
    speedups: dict[str, dict[str, Any]] = {}
    for base_name in ("scaled_only", "straightforward", "scs"):
        if base_name not in variants or ref not in variants:
            continue
        speedups[base_name] = {}
        for method in methods:
            ours, base = find(method, ref), find(method, base_name)
            assert ours is not None and base is not None
            speedups[base_name][method] = {
                "speedup": base["wall_time_s"] / ours["wall_time_s"], "baseline_certified": base["certified"],
                "margin_ours": ours.get("certificate_min_margin"),
                "margin_baseline": base.get("certificate_min_margin"),
            }
    targets: dict[str, Any] = {}
    if "ours" in variants:
        targets["all_four_total_s"] = batch_wall["ours"]
        targets["total_met"] = batch_wall["ours"] <= TOTAL_TARGET_S
        if "ours_serial" in batch_wall:
            targets["pool_speedup_over_serial"] = batch_wall["ours_serial"] / batch_wall["ours"]
            # the machine's floor for the pool: the same designs' serial time spread over the workers
            targets["pool_floor_s"] = batch_wall["ours_serial"] / jobs
            targets["ratio_to_pool_floor"] = batch_wall["ours"] / targets["pool_floor_s"]
        if "region" in batch_wall:
            # the same run's baseline: the two-step designs the sector schedule replaced, same pool
            targets["ratio_to_region_baseline"] = batch_wall["ours"] / batch_wall["region"]
    for base_name in ("straightforward", "scaled_only"):
        if base_name in speedups:
            targets[f"speedup_{SPEEDUP_TARGET:g}x_vs_{base_name}_met"] = {
                m: _speedup_met(v) for m, v in speedups[base_name].items()
            }
    if "straightforward" in speedups:
        targets["note"] = (
            "a baseline that never certifies has no time to an equal margin: against it the target holds whenever "
            "ours certifies (its wall time is a time to failure, and the ratio is reported but means little); the "
            "like-for-like ratio is against scaled_only, the first variant that certifies")
    return {
        "benchmark": "synthesis",
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version(), "loadavg_start": load_start,
                    "loadavg_end": os.getloadavg()},
        "parallel": (f"ours and region: the designs in a pool of {jobs} worker processes (fork; ours: the schedule's "
                     "levels and regions as parallel tasks, then the designs), Clarabel on one thread; every other "
                     "variant one design after the other in one process"),
        "lpv_fit_s": lpv_fit_s, "rows": rows, "batch_wall_time_s": batch_wall, "speedup_of_ours_over": speedups,
        "speedup_reference": ref, "targets": targets,
        "target": f"ours: all four methods <= {TOTAL_TARGET_S:g} s in the pool, region (the two-step baseline) in the "
                  f"same run; region_serial: each >= {SPEEDUP_TARGET:g}x faster than straightforward at an equal or "
                  "better (more negative) margin",
    }


def main() -> int:
    """Parse the options, run, print JSON."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--methods", default="pdt,mpdt,arbitrary,lpv")
    ap.add_argument("--skip", default="", help="comma-separated variants to skip")
    ap.add_argument("--jobs", type=int, default=2, help="worker processes for 'ours' (default 2)")
    args = ap.parse_args()
    skip = {v for v in args.skip.split(",") if v}
    out = run([m for m in args.methods.split(",") if m], [v for v in VARIANTS if v not in skip], args.jobs)
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
