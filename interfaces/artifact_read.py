"""Reading and checking the gains artifact: every field typed, shaped and finite, and the file's own hashes.

:func:`load_artifact` reads a file, :func:`artifact_from_dict` checks a parsed document against the
layout of :mod:`interfaces.artifact_schema` and builds the :class:`GainsArtifact`; an
:class:`ArtifactError` names the file and the field. Beyond the shapes it refuses another schema or
version, a vehicle hash other than the expected one, a ``content_sha256`` that does not match
(:func:`interfaces.artifact_write.canonical_json`), and a sector schedule whose certificates do not
hold against the stored vertex systems (:func:`interfaces.schedule.verify_schedule`).
"""

from __future__ import annotations

import hashlib
import math
from pathlib import Path
from typing import Any

import numpy as np

from interfaces.arrays import FloatArray
from interfaces.artifact_schema import (
    CLOSED_LOOP_STATE_NAMES,
    METHODS,
    N_CL_STATES,
    N_EXOGENOUS,
    N_FILTER_STATES,
    READABLE_VERSIONS,
    SCHEMA_NAME,
    TRIM_OUTPUTS,
    WEIGHT_TYPE,
    ActuatorFilter,
    ArtifactError,
    Certificate,
    CertifiedRegion,
    Diagnostics,
    GainsArtifact,
    InputLimits,
    SolverInfo,
    TrimTable,
)
from interfaces.artifact_write import canonical_json
from interfaces.input_files import read_json
from interfaces.paper_form import N_TERMS
from interfaces.partitions import PartitionFileError, partitions_from_dict
from interfaces.schedule import REGION_BOX_KEYS, SectorRegion, region_from_json, schedule_from_json, verify_schedule
from interfaces.state import N_INPUTS, N_OUTPUTS
from interfaces.weights import N_VERTICES, PolytopeDomain


class _Reader:
    """Typed field access that names the file and the field on failure."""

    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, where: str, what: str) -> ArtifactError:
        return ArtifactError(f"{self.source}: field '{where}': {what}")

    def table(self, raw: Any, where: str) -> dict[str, Any]:
        if not isinstance(raw, dict):
            raise self.fail(where, "missing or not an object")
        return raw

    def get(self, tab: dict[str, Any], key: str, where: str) -> Any:
        if key not in tab:
            raise self.fail(f"{where}.{key}" if where else key, "missing")
        return tab[key]

    def num(self, tab: dict[str, Any], key: str, where: str) -> float:
        val = self.get(tab, key, where)
        name = f"{where}.{key}" if where else key
        if isinstance(val, bool) or not isinstance(val, (int, float)):
            raise self.fail(name, f"must be a number, got {type(val).__name__}")
        if not math.isfinite(val):
            raise self.fail(name, f"must be finite, got {val!r}")
        return float(val)

    def text(self, tab: dict[str, Any], key: str, where: str) -> str:
        val = self.get(tab, key, where)
        if not isinstance(val, str):
            raise self.fail(f"{where}.{key}" if where else key, "must be a string")
        return val

    def array(self, tab: dict[str, Any], key: str, where: str, shape: tuple[int, ...]) -> FloatArray:
        val = self.get(tab, key, where)
        name = f"{where}.{key}" if where else key
        try:
            arr = np.asarray(val, dtype=float)
        except (TypeError, ValueError) as exc:
            raise self.fail(name, f"not a numeric array ({exc})") from exc
        if arr.shape != shape:
            raise self.fail(name, f"shape {arr.shape}, expected {shape}")
        if not np.all(np.isfinite(arr)):
            raise self.fail(name, "contains non-finite values")
        return arr

    def vector(self, tab: dict[str, Any], key: str, where: str, n: int) -> tuple[float, ...]:
        return tuple(float(v) for v in self.array(tab, key, where, (n,)))


def artifact_from_dict(
    doc: Any, source: str = "<artifact>", *, expected_vehicle_sha256: str | None = None,
) -> GainsArtifact:
    """Validate a parsed artifact document and build the :class:`GainsArtifact`.

    Raises
    ------
    ArtifactError
        On any missing, ill-typed, mis-shaped or non-finite field, another schema, a
        vehicle hash other than ``expected_vehicle_sha256`` or a content-hash mismatch.
    """
    r = _Reader(source)
    top = r.table(doc, "<document>")
    if r.get(top, "schema", "") != SCHEMA_NAME:
        raise r.fail("schema", f"expected {SCHEMA_NAME!r}, got {top.get('schema')!r}")
    version = r.get(top, "schema_version", "")
    if isinstance(version, bool) or not isinstance(version, int) or version not in READABLE_VERSIONS:
        raise r.fail("schema_version", f"this loader reads versions {list(READABLE_VERSIONS)}, file has {version!r}")
    method = r.text(top, "method", "")
    if method not in METHODS:
        raise r.fail("method", f"must be one of {METHODS}, got {method!r}")
    created = r.text(top, "created_utc", "")
    veh = r.table(r.get(top, "vehicle", ""), "vehicle")
    vehicle_name = r.text(veh, "name", "vehicle")
    vehicle_sha = r.text(veh, "sha256", "vehicle")
    if expected_vehicle_sha256 is not None and vehicle_sha != expected_vehicle_sha256:
        raise r.fail(
            "vehicle.sha256",
            f"gains were designed for vehicle {vehicle_sha[:12]}..., this vehicle is {expected_vehicle_sha256[:12]}...",
        )
    names = r.get(top, "closed_loop_state_names", "")
    if names != list(CLOSED_LOOP_STATE_NAMES):
        raise r.fail("closed_loop_state_names", f"expected {list(CLOSED_LOOP_STATE_NAMES)}")

    try:
        parts = partitions_from_dict(r.table(r.get(top, "partitions", ""), "partitions"), f"{source} partitions")
    except PartitionFileError as exc:
        raise ArtifactError(f"{source}: field 'partitions': {exc}") from exc
    n = parts.n_modes
    if method == "lpv" and n != 1:
        raise r.fail("partitions", f"method 'lpv' has one mode, file has {n}")

    wts = r.table(r.get(top, "weights", ""), "weights")
    if r.get(wts, "type", "weights") != WEIGHT_TYPE:
        raise r.fail("weights.type", f"expected {WEIGHT_TYPE!r}")
    if (wts.get("velocity_degree"), wts.get("altitude_degree"), wts.get("n_vertices")) != (2, 1, N_VERTICES):
        raise r.fail("weights", f"expected velocity_degree 2, altitude_degree 1, n_vertices {N_VERTICES}")
    doms_raw = r.get(wts, "domains", "weights")
    if not isinstance(doms_raw, list) or len(doms_raw) != n:
        raise r.fail("weights.domains", f"expected a list of {n} boxes")
    domains: list[PolytopeDomain] = []
    for m, dr in enumerate(doms_raw):
        w = f"weights.domains[{m}]"
        dt = r.table(dr, w)
        try:
            domains.append(PolytopeDomain(
                r.num(dt, "velocity_min_ftps", w), r.num(dt, "velocity_max_ftps", w),
                r.num(dt, "altitude_min_ft", w), r.num(dt, "altitude_max_ft", w),
            ))
        except ValueError as exc:
            if isinstance(exc, ArtifactError):
                raise
            raise r.fail(w, str(exc)) from exc

    sw = r.table(r.get(top, "switching", ""), "switching")
    alpha = r.vector(sw, "alpha", "switching", n)
    mu = r.vector(sw, "mu", "switching", n)
    q_raw = r.get(sw, "q_max", "switching")
    if isinstance(q_raw, bool) or not isinstance(q_raw, int) or q_raw < 0:
        raise r.fail("switching.q_max", f"must be a non-negative integer, got {q_raw!r}")
    dwell = r.vector(sw, "dwell_time_s", "switching", n)
    if any(a <= 0 for a in alpha) or any(x < 1.0 for x in mu) or any(t < 0 for t in dwell):
        raise r.fail("switching", "needs alpha > 0, mu >= 1, dwell_time_s >= 0")

    perf = r.table(r.get(top, "performance", ""), "performance")
    gamma0 = r.num(perf, "gamma0", "performance")
    beta = r.num(perf, "beta", "performance")
    gamma = r.num(perf, "gamma", "performance")

    gains = r.array(top, "gains", "", (n, N_VERTICES, N_INPUTS, N_CL_STATES))

    lim = r.table(r.get(top, "input_limits", ""), "input_limits")
    limits = InputLimits(
        r.num(lim, "phi_min", "input_limits"), r.num(lim, "phi_max", "input_limits"),
        r.num(lim, "delta_e_min_rad", "input_limits"), r.num(lim, "delta_e_max_rad", "input_limits"),
    )
    if not (limits.phi_max > limits.phi_min and limits.delta_e_max_rad > limits.delta_e_min_rad):
        raise r.fail("input_limits", "empty input range")

    af = r.table(r.get(top, "actuator_filter", ""), "actuator_filter")
    filt = ActuatorFilter(
        r.num(af, "omega_n_rad_per_s", "actuator_filter"), r.num(af, "zeta", "actuator_filter"),
        r.array(af, "a_u", "actuator_filter", (N_FILTER_STATES, N_FILTER_STATES)),
        r.array(af, "b_u", "actuator_filter", (N_FILTER_STATES, N_INPUTS)),
        r.array(af, "c_u", "actuator_filter", (N_INPUTS, N_FILTER_STATES)),
    )

    tt = r.table(r.get(top, "trim_table", ""), "trim_table")
    if r.get(tt, "outputs", "trim_table") != list(TRIM_OUTPUTS):
        raise r.fail("trim_table.outputs", f"expected {list(TRIM_OUTPUTS)}")
    trim_tab = TrimTable(
        r.num(tt, "v_center_ftps", "trim_table"), r.num(tt, "v_scale_ftps", "trim_table"),
        r.num(tt, "h_center_ft", "trim_table"), r.num(tt, "h_scale_ft", "trim_table"),
        r.array(tt, "coefficients", "trim_table", (len(TRIM_OUTPUTS), N_TERMS)),
        r.array(tt, "max_abs_fit_error", "trim_table", (len(TRIM_OUTPUTS),)),
    )
    if trim_tab.v_scale_ftps == 0 or trim_tab.h_scale_ft == 0:
        raise r.fail("trim_table", "zero normalisation scale")

    ct = r.table(r.get(top, "certificate", ""), "certificate")
    common = r.get(ct, "common_x", "certificate")
    if not isinstance(common, bool):
        raise r.fail("certificate.common_x", "must be true or false")
    for key, value in (("alpha", alpha), ("mu", mu)):
        if r.vector(ct, key, "certificate", n) != value:
            raise r.fail(f"certificate.{key}", f"differs from switching.{key} (the LMIs checked are not those flown)")
    if r.num(ct, "gamma0", "certificate") != gamma0:
        raise r.fail("certificate.gamma0", "differs from performance.gamma0")
    ns, nv = N_CL_STATES, N_VERTICES
    cert = Certificate(
        x=r.array(ct, "X", "certificate", (n, ns, ns)),
        w=r.array(ct, "W", "certificate", (n, nv, N_INPUTS, ns)),
        a=r.array(ct, "A", "certificate", (n, nv, ns, ns)),
        b=r.array(ct, "B", "certificate", (n, nv, ns, N_INPUTS)),
        c=r.array(ct, "C", "certificate", (n, nv, N_OUTPUTS, ns)),
        b1=r.array(ct, "B1", "certificate", (ns, N_EXOGENOUS)),
        scaling=r.array(ct, "scaling", "certificate", (ns, ns)),
        common_x=common,
        min_margin=r.num(ct, "min_margin", "certificate"),
    )

    sv = r.table(r.get(top, "solver", ""), "solver")
    solver = SolverInfo(r.text(sv, "name", "solver"), r.text(sv, "status", "solver"),
                        r.num(sv, "solve_time_s", "solver"))

    dg = r.table(r.get(top, "diagnostics", ""), "diagnostics")
    interior_raw = r.get(dg, "interior_max_eig", "diagnostics")
    interior = None if interior_raw is None else r.num(dg, "interior_max_eig", "diagnostics")
    settings = dg.get("settings", {})
    if not isinstance(settings, dict):
        raise r.fail("diagnostics.settings", "must be an object")
    diag = Diagnostics(
        r.num(dg, "max_gain", "diagnostics"), r.num(dg, "max_pole_modulus_rad_per_s", "diagnostics"),
        interior, settings,
    )

    region: CertifiedRegion | SectorRegion | None = None
    if "certified_region" in top:
        rg = r.table(r.get(top, "certified_region", ""), "certified_region")
        if rg.get("certificate") == "sector":
            region = region_from_json(r, rg, n, N_VERTICES, REGION_BOX_KEYS)
        else:
            region = _saturation_free_region(r, rg, n)
    schedule = None
    if "schedule" in top:
        if version < 2:
            raise r.fail("schedule", "a version-1 artifact has no schedule")
        schedule = schedule_from_json(r, top["schedule"], n, N_VERTICES, N_CL_STATES)

    digest = r.text(top, "content_sha256", "")
    if hashlib.sha256(canonical_json(top)).hexdigest() != digest:
        raise r.fail("content_sha256", "does not match the content (file corrupted or edited by hand)")

    art = GainsArtifact(
        method=method, created_utc=created, vehicle_name=vehicle_name, vehicle_sha256=vehicle_sha,
        alpha=alpha, mu=mu, q_max=q_raw, dwell_time_s=dwell, gamma0=gamma0, beta=beta, gamma=gamma,
        partitions=parts, domains=tuple(domains), gains_physical=gains, input_limits=limits,
        actuator_filter=filt, trim_table=trim_tab, certificate=cert, solver=solver, diagnostics=diag,
        schema_version=version, certified_region=region, schedule=schedule,
    )
    if schedule is not None:
        t = cert.scaling
        t_inv = np.linalg.inv(t)
        a_phys = np.einsum("ij,mkjl,lp->mkip", t, cert.a, t_inv)
        failures = verify_schedule(schedule, region if isinstance(region, SectorRegion) else None, gains, a_phys,
                                   t @ cert.b[0, 0])
        if failures:
            raise r.fail("schedule", "the sector certificates do not hold: " + "; ".join(failures))
    return art


def _saturation_free_region(r: _Reader, rg: dict[str, Any], n: int) -> CertifiedRegion:
    """The ``certified_region`` of the region formulation (saturation-free box)."""
    bx = r.table(r.get(rg, "box", "certified_region"), "certified_region.box")
    box = {k: r.num(bx, k, "certified_region.box") for k in REGION_BOX_KEYS}
    region = CertifiedRegion(
        box=box, level=r.num(rg, "level", "certified_region"),
        box_level=r.vector(rg, "box_level", "certified_region", n),
        growth=r.num(rg, "growth", "certified_region"),
        input_bound=r.array(rg, "input_bound", "certified_region", (n, N_INPUTS)),
    )
    if any(v < 0 for v in box.values()) or not region.level > 0 or region.growth < 1:
        raise r.fail("certified_region", "needs box half-widths >= 0, level > 0 and growth >= 1")
    return region


def load_artifact(path: str | Path, *, expected_vehicle_sha256: str | None = None) -> GainsArtifact:
    """Read and validate a gains artifact.

    Parameters
    ----------
    path : str or Path
        The JSON file.
    expected_vehicle_sha256 : str, optional
        Refuse gains designed for another vehicle (``VehicleParams.sha256()``).

    Raises
    ------
    ArtifactError
        Naming the file and the field (see :func:`artifact_from_dict`).
    """
    p = Path(path)
    return artifact_from_dict(read_json(p, "gains artifact", ArtifactError), str(p),
                              expected_vehicle_sha256=expected_vehicle_sha256)
