"""Gains scheduled by the Lyapunov level, and the sector certificates behind them (numpy only).

A sector-certified design (``hsv design synthesize``, the default formulation; docs/synthesis.md
section 8) holds several **levels**, from a gentle outer one certified over the required box to fast
inner ones certified on smaller sets. Level l has its own switched-LPV gains K^l_ik (eq. 14 of
Zhang et al. 2019 per level) and a certified set E_l = {x : x' P_l x <= 1} on the schedule's
states :data:`SCHEDULE_STATES` (x the closed-loop deviation there): E_l is invariant and contractive
for the saturated loop flown with K^l, under any switching of the modes (one P_l for all modes and
vertices, by the generalized sector condition; :class:`SectorSet`).

The law (:func:`select_level`, the same in every runner) flies the innermost level whose set holds
the state: it moves inward to level j once x' P_j x <= ``entry_value`` (< 1: hysteresis) and moves
out only when the state leaves the active level's set (x' P_l x > 1), which with the reference
held and no disturbance never happens (E_l is invariant): without disturbance the level only
grows, at most n_levels - 1 times, and the (M)PDT supervisor's switching of the modes is covered
by every level's certificate.

A :class:`SectorSet` is checked with :func:`check_sector` from the artifact alone.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Final, Protocol

import numpy as np

from interfaces.arrays import FloatArray, IntArray
from interfaces.state import IDX_ALPHA, IDX_H, IDX_Q, IDX_THETA, IDX_V

SCHEDULE_STATES: Final[tuple[int, ...]] = (0, 1, 2, 3, 4, 9, 10, 11, 12, 13, 14)
"""Closed-loop state indices of the sector certificates: H, V, alpha, theta, q, the two
integrators, the four filter states (the flexible states feed nothing back; the gains are zero on
them)."""

DEFAULT_ENTRY_VALUE: Final[float] = 0.95
"""x' P_j x at or below which the law moves inward to level j."""

REGION_BOX_AXES: Final[dict[str, tuple[int, float]]] = {
    "alpha_deg": (IDX_ALPHA, math.pi / 180.0), "theta_deg": (IDX_THETA, math.pi / 180.0),
    "q_degps": (IDX_Q, math.pi / 180.0), "altitude_ft": (IDX_H, 1.0), "velocity_ftps": (IDX_V, 1.0),
}
"""Axes of the certified deviation box: key -> (plant state index, factor from the key's unit to the
state's). The synthesis (design.synthesis), the measured region (hsv.roa) and the sector
certificates use these too."""
REGION_BOX_KEYS: Final[tuple[str, ...]] = tuple(REGION_BOX_AXES)
"""Axes of the certified deviation box (half-widths, physical units)."""


def box_half_widths(box: dict[str, float]) -> FloatArray:
    """A box's half-widths on the first five schedule states (H, V, alpha, theta, q), physical units."""
    out = np.zeros(5)
    r = list(SCHEDULE_STATES)
    for key, (idx, unit) in REGION_BOX_AXES.items():
        out[r.index(idx)] = float(box[key]) * unit
    return out


def box_vertices(half_widths: FloatArray) -> FloatArray:
    """One vertex of each +- pair of a box on the schedule's states (16 for its five axes)."""
    out = np.zeros((16, len(SCHEDULE_STATES)))
    for q, signs in enumerate(np.ndindex(2, 2, 2, 2)):
        out[q, :5] = np.asarray(half_widths) * np.array([1.0, *(1.0 - 2.0 * np.array(signs))])
    return out


def axis_points(half_widths: FloatArray) -> FloatArray:
    """A box's face centres, one sign (each offset alone; the certified sets are symmetric)."""
    out = np.zeros((5, len(SCHEDULE_STATES)))
    out[np.arange(5), np.arange(5)] = half_widths
    return out


SATURATED_STATES: Final[tuple[int, ...]] = (11, 13)
"""Closed-loop indices of the filter outputs f_phi, f_de: the plant input deviation, clipped at the headroom."""
N_PLANT_STATES: Final[int] = 9
"""Plant states at the top of x_cl (the rows the plant input enters)."""


def loop_matrices(a_full: FloatArray, b_full: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """(A, B, Bp, Cs) of the saturated loop on :data:`SCHEDULE_STATES` from the augmented vertex systems.

    ``a_full`` (n_modes, n_vertices, 15, 15) and ``b_full`` (15, m) in physical coordinates: A_bar and
    B_bar of eq. (14) (design.augment). Bp holds the plant rows of A_bar's filter-output columns
    (where the clipped input enters the plant), Cs selects the filter outputs.
    """
    r = list(SCHEDULE_STATES)
    cols = list(SATURATED_STATES)
    bp_full = np.zeros((*a_full.shape[:3], len(cols)))
    bp_full[:, :, :N_PLANT_STATES, :] = a_full[:, :, :N_PLANT_STATES, :][:, :, :, cols]
    cs = np.zeros((len(cols), len(r)))
    for j, col in enumerate(cols):
        cs[j, r.index(col)] = 1.0
    return a_full[:, :, r][:, :, :, r], b_full[r], bp_full[:, :, r, :], cs


@dataclass(frozen=True)
class SectorSet:
    """A certified set {x : x' P x <= 1} of the saturated loop and its sector matrices (physical).

    The certificate: for every mode i and vertex k, with A_cl = A_ik + B K_ik,
    [[He(P_i A_cl) + decay_i P_i, -P_i Bp_ik + G_ik' T_i], [*, -2 T_i]] < 0 and
    [[P_i, (Cs - G_ik)_j'], [*, u0_ij^2]] >= 0 for each channel j (:func:`check_sector`).

    Attributes
    ----------
    p : ndarray (1 or n_modes, n, n)
        P (one common matrix, or one per mode with ``growth`` > 1).
    g : ndarray (n_modes, n_vertices, m, n)
        G_ik of the sector condition.
    t : ndarray (n_modes, m)
        diag T_i > 0.
    u0 : ndarray (n_modes, m)
        The headroom of each channel (distance from the trim input to the nearer limit).
    scale : ndarray (n,)
        The diagonal D of the coordinates x_s = D x in which the LMIs are checked.
    decay : tuple of float
        Per mode: V' <= -decay_i V in the set.
    growth : float
        With mode-wise P: mu^Qbar, the box lies in {V_i <= 1 / growth} (1 for one P).
    """

    p: FloatArray
    g: FloatArray
    t: FloatArray
    u0: FloatArray
    scale: FloatArray
    decay: tuple[float, ...]
    growth: float

    def p_of(self, mode: int) -> FloatArray:
        """P of a mode."""
        out: FloatArray = self.p[0 if self.p.shape[0] == 1 else mode]
        return out


def check_sector(cert: SectorSet, a_cl: FloatArray, bp: FloatArray, cs: FloatArray) -> tuple[float, float]:
    """(largest eigenvalue of the sector LMIs, largest slab use) of a certificate, by numpy.

    The sector LMI of each vertex is evaluated in the coordinates x_s = D x with the dead-zone
    rows scaled by T^-1/2 (a congruence: the sign is that of the LMI) and divided by the largest
    eigenvalue of P_s; it holds when the first number is negative. The second is the largest
    (Cs - G)_j P^-1 (Cs - G)_j' / u0_j^2: the set lies in the sector condition's slab when it is <= 1.
    A non-positive P or T gives +inf.
    """
    d = np.asarray(cert.scale, dtype=float)
    dd = d[:, None] * d[None, :]
    n_modes, n_vert = a_cl.shape[:2]
    worst, use = -math.inf, 0.0
    for i in range(n_modes):
        p_s = cert.p_of(i) / dd
        t = np.asarray(cert.t[i], dtype=float)
        if not (np.all(t > 0) and np.all(np.isfinite(p_s))):
            return math.inf, math.inf
        p_eig = np.linalg.eigvalsh(0.5 * (p_s + p_s.T))
        if p_eig[0] <= 0:
            return math.inf, math.inf
        p_inv = np.linalg.inv(p_s)
        t_half = 1.0 / np.sqrt(t)
        for k in range(n_vert):
            a_s = d[:, None] * a_cl[i, k] / d[None, :]
            bp_s = d[:, None] * bp[i, k]
            g_s = cert.g[i, k] / d[None, :]
            pa = p_s @ a_s
            off = (-p_s @ bp_s + g_s.T * t[None, :]) * t_half[None, :]
            m = np.block([[pa + pa.T + cert.decay[i] * p_s, off], [off.T, -2.0 * np.eye(t.size)]])
            worst = max(worst, float(np.linalg.eigvalsh(0.5 * (m + m.T))[-1]) / float(p_eig[-1]))
            r = cs / d[None, :] - g_s
            for j in range(r.shape[0]):
                use = max(use, float(r[j] @ p_inv @ r[j]) / float(cert.u0[i, j]) ** 2)
    return worst, use


def box_scale_of(cert: SectorSet, points: FloatArray) -> float:
    """The largest s with s v inside every mode's set {V_i <= 1 / growth} for every point v (inf for none)."""
    pts = np.asarray(points, dtype=float)
    if pts.shape[0] == 0:
        return math.inf
    reach = max(float(np.max(np.einsum("qa,ab,qb->q", pts, p, pts))) for p in cert.p)
    return 1.0 / math.sqrt(cert.growth * reach)


def select_level(values: Sequence[float] | FloatArray, current: int, entry_value: float) -> int:
    """The level to fly from the level values V_l = x' P_l x (levels ordered outer to inner).

    Leave the active level only when the state is outside its set (V > 1): then the innermost
    level whose set holds it, else level 0. Then move inward to the innermost level j with
    V_j <= ``entry_value``. Written in plain loops: the campaign kernel compiles this function.
    """
    level = current
    n = len(values)
    if values[current] > 1.0:
        level = 0
        for j in range(n):
            if values[j] <= 1.0:
                level = j
    for j in range(level + 1, n):
        if values[j] <= entry_value:
            level = j
    return level


def select_levels(values: FloatArray, current: IntArray, entry_value: float) -> IntArray:
    """:func:`select_level` for N states at once: ``values`` (n_levels, N), ``current`` (N,)."""
    n_levels, n = values.shape
    cols = np.arange(n)
    index = np.arange(n_levels)[:, None]
    level = np.asarray(current, dtype=np.int64).copy()
    left = values[level, cols] > 1.0
    if left.any():
        inside = values <= 1.0
        innermost = np.max(np.where(inside, index, 0), axis=0)
        level = np.where(left, innermost, level)
    inward = (values <= entry_value) & (index > level[None, :])
    out: IntArray = np.maximum(level, np.max(np.where(inward, index, 0), axis=0))
    return out


@dataclass(frozen=True)
class GainLevel:
    """One level of the schedule.

    Attributes
    ----------
    gains : ndarray (n_modes, 6, 2, 15)
        K^l_ik in physical coordinates (zero on the flexible states).
    sector : SectorSet
        Its certified set (one P for all modes).
    pole_max_real : float
        The linear closed-loop poles of every vertex lie left of this (rad/s).
    fraction : float
        Outer level: the box scale its design certified; inner: the largest c with c E_(l-1) in E_l.
    gamma0 : float or None
        The weighted L2 gain of eq. (15)/(17) these gains are certified for (the method's class);
        None where it was not computed (the budget's ``hinf_levels``).
    x : ndarray (n_modes, 15, 15) or None
        That certificate's X_i, in the coordinates x_phys = diag(scaling) x_solver.
    scaling : ndarray (15,) or None
        Those coordinates (balanced for this level's gains).
    """

    gains: FloatArray
    sector: SectorSet
    pole_max_real: float
    fraction: float
    gamma0: float | None
    x: FloatArray | None
    scaling: FloatArray | None


@dataclass(frozen=True)
class GainSchedule:
    """The levels (outer to inner) and the inward threshold of :func:`select_level`."""

    levels: tuple[GainLevel, ...]
    entry_value: float = DEFAULT_ENTRY_VALUE

    def lyapunov_stack(self) -> FloatArray:
        """P_l on the schedule's states, shape (n_levels, n, n)."""
        return np.array([lv.sector.p[0] for lv in self.levels])


@dataclass(frozen=True)
class SectorRegion:
    """The certified region of a design's outer gains, the schedule's level 0 (``certified_region``, ``"sector"``).

    Attributes
    ----------
    sector : SectorSet
        The set that certifies it (common P, or mode-wise P_i with the (M)PDT growth).
    box : dict of str to float
        The required box (half-widths by axis).
    box_scale : float
        The largest s with s x box inside the set (envelope-wide).
    axes : dict of str to float
        The largest offset along each axis alone inside the set.
    per_trim : tuple of dict
        Frozen at each trim: ``label``, ``velocity_ftps``, ``altitude_ft``, ``box_scale``.
    structure : {"common", "modewise"}
        One P for every mode, or one per mode.
    """

    sector: SectorSet
    box: dict[str, float]
    box_scale: float
    axes: dict[str, float]
    per_trim: tuple[dict[str, Any], ...]
    structure: str

    def to_json(self) -> dict[str, Any]:
        """JSON form (the artifact's ``certified_region``)."""
        return {"certificate": "sector", "box": dict(self.box), "box_scale": self.box_scale, "axes": dict(self.axes),
                "per_trim": [dict(t) for t in self.per_trim], "lyapunov_structure": self.structure,
                **sector_to_json(self.sector)}


def verify_schedule(schedule: GainSchedule, region: SectorRegion | None, gains: FloatArray, a_full: FloatArray,
                    b_full: FloatArray) -> list[str]:
    """What fails when every level's and the region's sector certificate is re-checked (empty: all hold).

    ``gains`` are the artifact's gains (the innermost level's), ``a_full``, ``b_full`` its vertex systems
    (physical); the region is the outer level's.
    """
    a, b, bp, cs = loop_matrices(a_full, b_full)
    r = list(SCHEDULE_STATES)
    out = []
    if not np.array_equal(schedule.levels[-1].gains, gains):
        out.append("the schedule's innermost level is not the artifact's gains")
    checks = [(f"level {q}", lv.sector, lv.gains) for q, lv in enumerate(schedule.levels)]
    if region is not None:
        checks.append(("certified region", region.sector, schedule.levels[0].gains))
    for name, cert, k in checks:
        a_cl = a + np.einsum("rm,ikmc->ikrc", b, k[:, :, :, r])
        worst, use = check_sector(cert, a_cl, bp, cs)
        if not worst < 0:
            out.append(f"{name}: sector LMI fails (largest eigenvalue {worst:.3g})")
        if not use <= 1.0 + 1e-9:
            out.append(f"{name}: the set leaves the sector condition's slab ({use:.6g} x the headroom)")
    if region is not None:
        scale = box_scale_of(region.sector, box_vertices(box_half_widths(region.box)))
        if not scale >= region.box_scale * (1.0 - 1e-9):
            out.append(f"certified region: the box scale is {scale:.6g}, not the {region.box_scale:.6g} it claims")
    return out


def region_from_json(r: FieldReader, raw: Any, n_modes: int, n_vertices: int, box_keys: Sequence[str]) -> SectorRegion:
    """Read a :class:`SectorRegion`."""
    tab = r.table(raw, "certified_region")
    bx = r.table(r.get(tab, "box", "certified_region"), "certified_region.box")
    ax = r.table(r.get(tab, "axes", "certified_region"), "certified_region.axes")
    raw_trims = r.get(tab, "per_trim", "certified_region")
    if not isinstance(raw_trims, list):
        raise r.fail("certified_region.per_trim", "needs a list")
    trims = []
    for q, item in enumerate(raw_trims):
        where = f"certified_region.per_trim[{q}]"
        t = r.table(item, where)
        label = r.get(t, "label", where)
        if not isinstance(label, str):
            raise r.fail(f"{where}.label", "must be a string")
        trims.append({"label": label, **{k: r.num(t, k, where) for k in ("velocity_ftps", "altitude_ft", "box_scale")}})
    structure = r.get(tab, "lyapunov_structure", "certified_region")
    if structure not in ("common", "modewise"):
        raise r.fail("certified_region.lyapunov_structure", f"must be 'common' or 'modewise', got {structure!r}")
    return SectorRegion(
        sector=sector_from_json(r, tab, "certified_region", n_modes, n_vertices),
        box={k: r.num(bx, k, "certified_region.box") for k in box_keys},
        box_scale=r.num(tab, "box_scale", "certified_region"),
        axes={k: r.num(ax, k, "certified_region.axes") for k in box_keys}, per_trim=tuple(trims),
        structure=structure,
    )


class FieldReader(Protocol):
    """What :func:`schedule_from_json` needs of the artifact loader's field reader."""

    def fail(self, where: str, what: str) -> Exception: ...
    def table(self, raw: Any, where: str) -> dict[str, Any]: ...
    def get(self, tab: dict[str, Any], key: str, where: str) -> Any: ...
    def num(self, tab: dict[str, Any], key: str, where: str) -> float: ...
    def array(self, tab: dict[str, Any], key: str, where: str, shape: tuple[int, ...]) -> FloatArray: ...


def _lst(a: FloatArray) -> Any:
    return np.asarray(a, dtype=float).tolist()


def sector_to_json(s: SectorSet) -> dict[str, Any]:
    """JSON form of a :class:`SectorSet`."""
    return {"lyapunov": _lst(s.p), "sector_g": _lst(s.g), "sector_t": _lst(s.t), "input_bound": _lst(s.u0),
            "scale": _lst(s.scale), "decay": list(s.decay), "growth": s.growth}


def sector_from_json(r: FieldReader, tab: dict[str, Any], where: str, n_modes: int, n_vertices: int) -> SectorSet:
    """Read a :class:`SectorSet` (shapes checked against the artifact's modes)."""
    n, m = len(SCHEDULE_STATES), 2
    raw_p = np.asarray(r.get(tab, "lyapunov", where), dtype=float)
    n_p = raw_p.shape[0] if raw_p.ndim == 3 else 0
    if n_p not in (1, n_modes):
        raise r.fail(f"{where}.lyapunov", f"needs 1 or {n_modes} matrices of {n} x {n}, got shape {raw_p.shape}")
    decay = r.array(tab, "decay", where, (n_modes,))
    out = SectorSet(
        p=r.array(tab, "lyapunov", where, (n_p, n, n)), g=r.array(tab, "sector_g", where, (n_modes, n_vertices, m, n)),
        t=r.array(tab, "sector_t", where, (n_modes, m)), u0=r.array(tab, "input_bound", where, (n_modes, m)),
        scale=r.array(tab, "scale", where, (n,)), decay=tuple(float(v) for v in decay),
        growth=r.num(tab, "growth", where),
    )
    if not (np.all(out.t > 0) and np.all(out.u0 > 0) and np.all(out.scale > 0) and out.growth >= 1.0):
        raise r.fail(where, "needs sector_t, input_bound and scale > 0 and growth >= 1")
    return out


def schedule_to_json(s: GainSchedule) -> dict[str, Any]:
    """JSON form of a :class:`GainSchedule`."""
    return {"entry_value": s.entry_value, "states": list(SCHEDULE_STATES), "levels": [
        {"gains": _lst(lv.gains), "pole_max_real": lv.pole_max_real, "fraction": lv.fraction, "gamma0": lv.gamma0,
         "certificate_x": None if lv.x is None else _lst(lv.x),
         "certificate_scaling": None if lv.scaling is None else _lst(lv.scaling),
         **sector_to_json(lv.sector)} for lv in s.levels]}


def schedule_from_json(r: FieldReader, raw: Any, n_modes: int, n_vertices: int, n_cl: int) -> GainSchedule:
    """Read and validate a :class:`GainSchedule` (the ``schedule`` of the artifact)."""
    tab = r.table(raw, "schedule")
    if r.get(tab, "states", "schedule") != list(SCHEDULE_STATES):
        raise r.fail("schedule.states", f"expected {list(SCHEDULE_STATES)}")
    entry = r.num(tab, "entry_value", "schedule")
    if not 0.0 < entry <= 1.0:
        raise r.fail("schedule.entry_value", f"must be in (0, 1], got {entry!r}")
    raw_levels = r.get(tab, "levels", "schedule")
    if not isinstance(raw_levels, list) or not raw_levels:
        raise r.fail("schedule.levels", "needs a non-empty list")
    levels = []
    for q, item in enumerate(raw_levels):
        where = f"schedule.levels[{q}]"
        lv = r.table(item, where)
        sector = sector_from_json(r, lv, where, n_modes, n_vertices)
        if sector.p.shape[0] != 1:
            raise r.fail(f"{where}.lyapunov", "a level needs one P for all modes")
        levels.append(GainLevel(
            gains=r.array(lv, "gains", where, (n_modes, n_vertices, 2, n_cl)), sector=sector,
            pole_max_real=r.num(lv, "pole_max_real", where), fraction=r.num(lv, "fraction", where),
            gamma0=None if lv.get("gamma0") is None else r.num(lv, "gamma0", where),
            x=None if lv.get("certificate_x") is None else r.array(lv, "certificate_x", where, (n_modes, n_cl, n_cl)),
            scaling=None if lv.get("certificate_scaling") is None
            else r.array(lv, "certificate_scaling", where, (n_cl,)),
        ))
    return GainSchedule(tuple(levels), entry)
