"""``hsv fsw compare``: the C flight software and the Python controller flown back to back.

Each scenario is flown twice by ``hsv up --lockstep`` (the same plant, artifact and ports policy), once
with ``--fc-impl python`` and once with ``--fc-impl c``, and the two ``flight_log.csv`` files are compared
column by column: every numeric column to ``tolerance`` of the column's scale (its largest magnitude in the
Python flight; the wall-clock columns of :data:`interfaces.topics.WALL_CLOCK_FIELDS` are not in the flight
log), the modes step by step (so the switch steps), and the summaries' command and injection counts. A
lockstep flight is deterministic, so any difference beyond round-off is a difference of the two codes.
"""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from interfaces.topics import WALL_CLOCK_FIELDS

TOLERANCE = 1e-9
"""Largest difference accepted in a numeric column, relative to the column's scale (issue 20)."""

TEXT_COLUMNS = ("method",)
"""flight_log.csv columns that are not numbers."""

COUNTS = ("commands_accepted", "commands_refused", "switches", "steps")
"""summary.json counts that must be equal between the two flights."""


class CompareError(RuntimeError):
    """A flight of the comparison did not complete (its ``hsv up`` failed)."""


def fly(scenario: str, impl: str, *, artifact: str, runs_dir: Path, duration_s: float | None,
        timeout_s: float) -> dict[str, Any]:
    """One ``hsv up --lockstep --viewer none --json`` flight with ``--fc-impl impl``; its summary.json.

    Raises
    ------
    CompareError
        ``hsv up`` exited non-zero or printed no summary (its stderr's tail in the message).
    """
    from hsv.orchestrator import free_port

    argv = [sys.executable, "-m", "hsv", "up", "--lockstep", "--scenario", scenario, "--artifact", artifact,
            "--viewer", "none", "--runs-dir", str(runs_dir), "--fc-impl", impl, "--quiet", "--json",
            "--plant-port", str(free_port()), "--gs-port", str(free_port()), "--zenoh-port", str(free_port()),
            *(["--duration", repr(duration_s)] if duration_s is not None else [])]
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=timeout_s, check=False)
    try:
        summary = dict(json.loads(proc.stdout))
    except ValueError:
        summary = {}
    if proc.returncode != 0 or not summary.get("run_dir"):
        tail = proc.stderr.strip().splitlines()[-5:]
        raise CompareError(f"hsv up --fc-impl {impl} --scenario {scenario} exited {proc.returncode}: "
                           + " | ".join(tail))
    return summary


def read_log(path: Path) -> tuple[list[str], list[dict[str, str]]]:
    """The header and rows of a flight_log.csv."""
    with path.open(newline="") as fh:
        reader = csv.DictReader(fh)
        rows = list(reader)
        return list(reader.fieldnames or []), rows


def _relative_error(reference: list[float], other: list[float]) -> float:
    """max |other - reference| over the column's scale (max |reference|, 1 for an all-zero column);
    NaN in both at the same step counts as equal, NaN in one as infinitely far."""
    scale = max((abs(v) for v in reference if math.isfinite(v)), default=0.0) or 1.0
    worst = 0.0
    for a, b in zip(reference, other, strict=True):
        if math.isnan(a) and math.isnan(b):
            continue
        d = abs(b - a)
        worst = max(worst, d if math.isfinite(d) else math.inf)
    return worst / scale


def compare_logs(python_log: Path, c_log: Path, tolerance: float = TOLERANCE) -> dict[str, Any]:
    """Column-by-column comparison of two flight logs (the Python controller's is the reference).

    Returns
    -------
    dict
        ``steps``, ``columns`` (relative error per numeric column), ``worst_column`` and
        ``worst_relative_error``, ``modes_equal``, ``switch_steps`` (the Python flight's, and ``c``'s when
        they differ), ``saturated_steps``, ``integrator_frozen_steps``, ``waiting_steps`` and ``equal``.
    """
    head_py, py = read_log(python_log)
    head_c, c = read_log(c_log)
    out: dict[str, Any] = {"steps": len(py), "steps_c": len(c), "header_equal": head_py == head_c}
    if len(py) != len(c) or head_py != head_c:
        out.update(equal=False, columns={}, modes_equal=False)
        return out
    columns = [h for h in head_py if h not in TEXT_COLUMNS and h not in WALL_CLOCK_FIELDS]
    errors = {h: _relative_error([float(r[h]) for r in py], [float(r[h]) for r in c]) for h in columns}
    worst = max(errors, key=lambda h: errors[h]) if errors else ""

    def switch_steps(rows: list[dict[str, str]]) -> list[int]:
        return [int(rows[k]["step"]) for k in range(1, len(rows)) if rows[k]["mode"] != rows[k - 1]["mode"]]

    modes_equal = [r["mode"] for r in py] == [r["mode"] for r in c]
    out.update(columns=errors, worst_column=worst, worst_relative_error=errors.get(worst, 0.0),
               modes_equal=modes_equal, switch_steps=switch_steps(py),
               saturated_steps=sum(r["saturated_phi"] == "1" or r["saturated_delta_e"] == "1" for r in py),
               integrator_frozen_steps=sum(r["integrator_frozen"] == "1" for r in py),
               waiting_steps=sum(r["waiting"] == "1" for r in py),
               injection_steps=sum(r["injection"] not in ("0", "") for r in py),
               text_equal=all(a[h] == b[h] for a, b in zip(py, c, strict=True) for h in TEXT_COLUMNS if h in a))
    if not modes_equal:
        out["switch_steps_c"] = switch_steps(c)
    out["equal"] = bool(modes_equal and out["text_equal"] and all(e <= tolerance for e in errors.values()))
    return out


def compare_scenario(scenario: str, *, artifact: str, runs_dir: Path, duration_s: float | None,
                     tolerance: float = TOLERANCE, timeout_s: float = 1800.0) -> dict[str, Any]:
    """Fly ``scenario`` with both controllers and compare the flights (:func:`compare_logs` and the counts).

    Raises
    ------
    CompareError
        One of the flights failed.
    """
    flights: dict[str, dict[str, Any]] = {}
    wall: dict[str, float] = {}
    for impl in ("python", "c"):
        t0 = time.monotonic()
        flights[impl] = fly(scenario, impl, artifact=artifact, runs_dir=runs_dir, duration_s=duration_s,
                            timeout_s=timeout_s)
        wall[impl] = time.monotonic() - t0
        print(f"compare: {scenario} with the {impl} controller: {flights[impl]['steps']} steps in "
              f"{wall[impl]:.1f} s ({flights[impl]['run_dir']})", file=sys.stderr, flush=True)
    py, c = flights["python"], flights["c"]
    out = compare_logs(Path(py["run_dir"]) / "flight_log.csv", Path(c["run_dir"]) / "flight_log.csv", tolerance)
    counts = {k: {"python": py.get(k), "c": c.get(k)} for k in COUNTS}
    counts["injections_accepted"] = {impl: (f.get("injections") or {}).get("accepted") for impl, f in flights.items()}
    counts_equal = all(v["python"] == v["c"] for v in counts.values())
    out.update(scenario=scenario, duration_s=py.get("duration_s"), tolerance=tolerance, counts=counts,
               counts_equal=counts_equal, tracks={impl: f.get("tracks") for impl, f in flights.items()},
               runs={impl: f["run_dir"] for impl, f in flights.items()}, command_wall_s=wall)
    out["equal"] = bool(out["equal"] and counts_equal)
    return out
