"""Certified saturation regions by the generalized sector condition, and the gains that enlarge them.

The saturated closed loop (the augmented plant of :mod:`design.augment`, eq. 14 of Zhang et al.
2019, on the rigid states of :data:`interfaces.schedule.SCHEDULE_STATES`: H, V, alpha, theta, q,
the two integrators and the four filter states; the flexible states feed nothing back and the gains
are zero on them) is

    x' = (A + B K) x - Bp psi(y),    y = Cs x,    psi(y) = y - sat(y),

where y is the actuator filter's output (the plant input deviation, clipped at the headroom u0
from the trim input to the nearer limit), Bp the plant's input columns and B the filter's input.
The generalized sector condition (Gomes da Silva and Tarbouriech, IEEE TAC 50 (2005); Tarbouriech
et al., *Stability and Stabilization of Linear Systems with Saturating Actuators*, Springer 2011,
ch. 3): for any diagonal T > 0 and any G, psi' T (psi - G x) <= 0 wherever |(Cs - G)_j x| <= u0_j.
So V = x' P x decreases along every trajectory in E = {x' P x <= 1} (E is invariant and in the
region of attraction) when, with W = P^-1, Z = G W and S = T^-1,

    [[He((A + B K) W) + 2 delta W, -Bp S + Z'], [*, -2 S]] < 0          (sector LMI)
    [[W, (Cs_j W - Z_j)'], [*, u0_j^2]] >= 0,  j = 1, 2                   (E inside the slab)

at every vertex system. With K free the first is linear in (W, Y = K W, Z, S) (K = Y W^-1), the
synthesis of :func:`design_level`; with K given, :func:`analyse` finds the largest box s x (the
required offsets) inside some such E. S is one per mode (the term Bp S stays affine in the
polytope weights); Z one per vertex. A common P certifies any switching; mode-wise P_i with
V_j <= mu V_i at switches and decay alpha_i certify the (M)PDT signals, with the box inside
{V_i <= 1 / mu^Qbar} (the growth of Lemma 2; :func:`analyse` with ``modewise``).

Numerics: the LMIs are solved in scaled coordinates x_s = D x (:func:`sector_scale`: the box's
half-widths on the first five states) with the saturated channels normalised to unit rows; every
result is checked with numpy (:func:`interfaces.schedule.check_sector`) and the certified scale is
computed from the returned P, never taken from the solver.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TypeVar

import numpy as np
import scipy.linalg

from design.conic import ConicError, ConicProblem, ConicSettings, Variable, block
from design.lmi_problem import VertexSystems
from interfaces.arrays import FloatArray
from interfaces.schedule import SectorSet, box_scale_of, check_sector, loop_matrices

_T = TypeVar("_T")

DESIGN_MARGINS: tuple[float, ...] = (1e-5, 1e-4, 1e-3)
"""Margins of the strict LMIs of :func:`design_level` in the scaled coordinates (W there is of order 1
to 100), tried in turn until the solution passes the numpy check (a solver stops a little inside its
tolerance)."""
ANALYSIS_ZOOMS: tuple[float, ...] = (1.0, 10.0, 100.0)
"""Factors on the solver scaling :func:`analyse` tries in turn (after the first, the balanced scaling of
:func:`balanced_scale`): W is of order (box scale)^-2 there, and for gains whose certified set is a
hundredth of the box the margins could swamp it."""
ANALYSIS_MARGINS: tuple[float, ...] = (1e-4, 1e-3, 1e-5)
"""The same for :func:`analyse` (a single frozen system's optimum is tight: 1e-5 failed the check there
three times in four)."""

FILTER_SCALE: tuple[float, ...] = (1e-4, 1e-3, 0.3, 0.03, 3.0, 0.3)
"""Scale of the integrator and filter states in :func:`sector_scale` (per ft s, ft, unit throttle,
per s, per rad, s per rad): a unit scaled state is about what the required box excites."""


class SectorError(RuntimeError):
    """No certificate: the LMIs are infeasible, the solver stopped, or the numpy check failed."""


@dataclass(frozen=True)
class SaturatedLoop(VertexSystems):
    """The vertex systems of the saturated loop on the schedule's states (physical units).

    Attributes
    ----------
    a : ndarray (n_modes, n_vertices, n, n)
        Open-loop augmented A_bar on the rigid states.
    b : ndarray (n, m)
        The controller's input (the filter input; the same at every vertex).
    bp : ndarray (n_modes, n_vertices, n, m)
        The plant's input columns (where the clipped filter output enters).
    cs : ndarray (m, n)
        The saturated signal y = Cs x (the filter outputs).
    u0 : ndarray (n_modes, m)
        Headroom of each channel (distance from the trim input to the nearer limit).
    """

    a: FloatArray
    b: FloatArray
    bp: FloatArray
    cs: FloatArray
    u0: FloatArray

    def closed(self, gains: FloatArray) -> FloatArray:
        """A + B K per vertex for gains (n_modes, n_vertices, m, n)."""
        out: FloatArray = self.a + np.einsum("rm,ikmc->ikrc", self.b, gains)
        return out


def loop_from_augmented(a_full: FloatArray, b_full: FloatArray, u0: FloatArray) -> SaturatedLoop:
    """The saturated loop from the augmented vertex systems (physical; :func:`interfaces.schedule.loop_matrices`).

    ``a_full`` (n_modes, n_vertices, 15, 15), ``b_full`` (15, m), ``u0`` (n_modes, m) the headroom.
    """
    a, b, bp, cs = loop_matrices(a_full, b_full)
    return SaturatedLoop(a, b, bp, cs, np.asarray(u0, dtype=float))


def sector_scale(box_half_widths: FloatArray) -> FloatArray:
    """The diagonal D of the solver coordinates x_s = D x: 1 / half-width on H, V, alpha, theta, q."""
    hw = np.asarray(box_half_widths, dtype=float)
    return np.concatenate([np.where(hw > 0, 1.0 / np.where(hw > 0, hw, 1.0), 1.0), FILTER_SCALE])


@dataclass(frozen=True)
class _Scaled:
    a: FloatArray
    b: FloatArray
    bp: FloatArray
    cs: FloatArray
    u0: FloatArray
    nu: FloatArray
    d: FloatArray


def _scaled(loop: SaturatedLoop, scale: FloatArray) -> _Scaled:
    """Solver coordinates: x_s = D x, each saturated channel divided by the norm nu_j of its row."""
    d = np.asarray(scale, dtype=float)
    cs_s = loop.cs / d[None, :]
    nu = np.linalg.norm(cs_s, axis=1)
    return _Scaled(
        a=d[None, None, :, None] * loop.a / d[None, None, None, :], b=d[:, None] * loop.b,
        bp=d[None, None, :, None] * loop.bp * nu[None, None, None, :], cs=cs_s / nu[:, None],
        u0=loop.u0 / nu[None, :], nu=nu, d=d,
    )


def _he(m: FloatArray) -> FloatArray:
    out: FloatArray = m + np.swapaxes(m, -1, -2)
    return out


class _Builder:
    """The sector LMIs of one problem, common or mode-wise W, on a :class:`ConicProblem`."""

    def __init__(self, sc: _Scaled, n_w: int, eps: float, z_per_vertex: bool = True) -> None:
        self.sc = sc
        self.eps = eps
        self.prob = ConicProblem()
        n, m = sc.a.shape[-1], sc.b.shape[1]
        self.n, self.m = n, m
        self.w = [self.prob.symmetric(n) for _ in range(n_w)]
        # Z (G = Z W^-1) per vertex, or one per mode (the design: a sixth of the slab LMIs)
        self.z_per_vertex = z_per_vertex
        if z_per_vertex:
            self.z = [[self.prob.matrix(m, n) for _ in range(sc.a.shape[1])] for _ in range(sc.a.shape[0])]
        else:
            self.z = [[self.prob.matrix(m, n)] * sc.a.shape[1] for _ in range(sc.a.shape[0])]
        self.s = [self.prob.diagonal(m) for _ in range(sc.a.shape[0])]

    def w_of(self, mode: int) -> Variable:
        return self.w[0] if len(self.w) == 1 else self.w[mode]

    def sector(self, mode: int, vertex: int, a_w: FloatArray, extra: list[tuple[Variable, FloatArray]],
               decay: float) -> None:
        """-[[He(A W) + 2 decay W + extra, -Bp S + Z'], [*, -2 S]] - eps I >= 0, A W given as coefficients."""
        n, m = self.n, self.m
        d = n + m
        w = self.w_of(mode)
        terms = [(w, -block(d, [(0, 0, _he(a_w) + 2.0 * decay * w.basis)]))]
        terms += [(v, -block(d, [(0, 0, c)])) for v, c in extra]
        z = self.z[mode][vertex]
        terms.append((z, -block(d, [(0, n, np.swapaxes(z.basis, 1, 2))])))
        bp = self.sc.bp[mode, vertex]
        s = self.s[mode]
        terms.append((s, -block(d, [(0, n, -np.einsum("rm,pmq->prq", bp, s.basis)), (n, n, -2.0 * s.basis)])))
        self.prob.psd(-self.eps * np.eye(d), terms)

    def inclusion(self, mode: int, vertex: int) -> None:
        """[[W, (c_j W - Z_j)'], [*, u0_j^2]] >= 0 per channel (E inside the sector condition's slab)."""
        if vertex > 0 and not self.z_per_vertex:
            return
        n = self.n
        w = self.w_of(mode)
        z = self.z[mode][vertex]
        for j in range(self.m):
            const = np.zeros((n + 1, n + 1))
            const[n, n] = self.sc.u0[mode, j] ** 2
            cw = np.einsum("q,pqr->pr", self.sc.cs[j], w.basis)[:, None, :]
            self.prob.psd(const, [(w, block(n + 1, [(0, 0, w.basis), (n, 0, cw)])),
                                  (z, block(n + 1, [(n, 0, -z.basis[:, j:j + 1, :])]))])

    def contains(self, w: Variable, points: FloatArray, level: Variable, weight: float = 1.0) -> None:
        """[[level weight, v'], [v, W]] >= 0 for every (scaled) point: v' W^-1 v <= level weight."""
        n = self.n
        for v in points:
            const = np.zeros((n + 1, n + 1))
            const[0, 1:] = const[1:, 0] = v
            lev = np.zeros((1, n + 1, n + 1))
            lev[0, 0, 0] = weight
            self.prob.psd(const, [(level, lev), (w, block(n + 1, [(1, 1, w.basis)]))])

    def a_times(self, a: FloatArray, w: Variable) -> FloatArray:
        out: FloatArray = np.einsum("rq,pqc->prc", a, w.basis)
        return out


SOLVER_TRIES: tuple[ConicSettings, ...] = (
    ConicSettings(tol_gap=1e-8, tol_feas=1e-8, iterative_refinement=False),
    ConicSettings(tol_gap=1e-8, tol_feas=1e-8, iterative_refinement=True),
    ConicSettings(tol_gap=1e-8, tol_feas=1e-8, iterative_refinement=True, extra={"equilibrate_enable": False}),
)
"""Clarabel settings tried in turn: the fast one, with iterative refinement, and without Clarabel's
equilibration (which stopped at its first step on the high-gain loops of the paper formulation)."""


DESIGN_TOLERANCE = 1e-7
"""Clarabel's gap and feasibility tolerance in :func:`design_level`: 6 % fewer iterations over a
schedule than at 1e-8, the fractions equal to three digits; the numpy check decides either way."""
ANALYSIS_TOLERANCE = 1e-6
"""The same in :func:`analyse`: a quarter fewer iterations than at 1e-8, box scales 0.1 % smaller (the
scale is computed from the checked P, so a looser stop certifies a little less, never more)."""


def _solve(b: _Builder, objective: list[tuple[Variable, FloatArray]], tol: float = 1e-8) -> FloatArray:
    last: ConicError | None = None
    for base in SOLVER_TRIES:
        opts = dataclasses.replace(base, tol_gap=tol, tol_feas=tol)
        try:
            return b.prob.solve(objective, opts).x
        except ConicError as exc:
            last = exc
    raise SectorError(f"sector LMIs: {last}")


def _physical(sc: _Scaled, w_s: list[FloatArray], z_s: list[list[FloatArray]],
              s_s: list[FloatArray]) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(P per W, G per vertex, T per mode) in physical coordinates: P = D W^-1 D, G = N Z W^-1 D, T = S^-1 / nu^2."""
    d = sc.d
    p_s = [np.linalg.inv(0.5 * (w + w.T)) for w in w_s]
    p = np.array([d[:, None] * ps * d[None, :] for ps in p_s])
    g = np.array([[sc.nu[:, None] * (z @ p_s[0 if len(p_s) == 1 else i]) * d[None, :] for z in row]
                  for i, row in enumerate(z_s)])
    t = np.array([1.0 / (np.diag(s) * sc.nu**2) for s in s_s])
    return p, g, t


def _certificate(loop: SaturatedLoop, gains: FloatArray, p: FloatArray, g: FloatArray, t: FloatArray,
                 scale: FloatArray, decay: tuple[float, ...], growth: float) -> SectorSet:
    """The checked set: shrink P to meet the slab exactly if the solver was a little outside (never larger)."""
    cert = SectorSet(p=p, g=g, t=t, u0=loop.u0, scale=np.asarray(scale, dtype=float), decay=decay, growth=growth)
    max_eig, inclusion = check_sector(cert, loop.closed(gains), loop.bp, loop.cs)
    if not (max_eig < 0 and np.all(np.isfinite(p))):
        raise SectorError(f"sector LMI fails the numpy check: largest eigenvalue {max_eig:.3g}")
    if inclusion > 1.0:
        cert = SectorSet(p=p * inclusion, g=g, t=t * inclusion, u0=loop.u0, scale=cert.scale, decay=decay,
                         growth=growth)
    return cert


def balanced_scale(loop: SaturatedLoop, gains: FloatArray, scale: FloatArray) -> FloatArray:
    """``scale`` times the diagonal that balances the mean closed loop (scipy's matrix_balance, powers of 2).

    The high-gain loops of the paper formulation have entries of 1e4 in the box's coordinates, which
    stopped Clarabel at its first step; balanced, they are of order one.
    """
    d = np.asarray(scale, dtype=float)
    a = np.mean(loop.closed(gains).reshape(-1, *loop.a.shape[2:]), axis=0)
    _, t = scipy.linalg.matrix_balance(d[:, None] * a / d[None, :], permute=False, separate=True)
    out: FloatArray = d / np.asarray(t[0], dtype=float)
    return out


@dataclass(frozen=True)
class Analysis:
    """What :func:`analyse` certified: the set, its box scale and the structure of P."""

    certificate: SectorSet
    box_scale: float
    structure: str


def _first_passing(zooms: list[FloatArray], margins: tuple[float, ...],
                   attempt: Callable[[FloatArray, float], _T]) -> _T:
    """The first solution that passes the numpy check: every margin at the first scale, then at the next."""
    last: SectorError | None = None
    for zoom in zooms:
        for eps in margins:
            try:
                return attempt(zoom, eps)
            except SectorError as exc:
                last = exc
    assert last is not None
    raise last


def analyse(loop: SaturatedLoop, gains: FloatArray, points: FloatArray, scale: FloatArray, *,
            modewise: tuple[tuple[float, ...], float, int] | None = None) -> Analysis:
    """The largest s with s x (each point) inside a certified set of these gains (a GEVP in beta = 1/s^2).

    Parameters
    ----------
    loop : SaturatedLoop
    gains : ndarray (n_modes, n_vertices, m, n)
        Physical gains on the schedule's states.
    points : ndarray (q, n)
        The box vertices (one of each +- pair), physical.
    scale : ndarray (n,)
        :func:`sector_scale`.
    modewise : (alpha per mode, mu, Q_max), optional
        One P_i per mode, V_i' <= -alpha_i V_i, V_j <= mu V_i at switches, the box inside
        {V_i <= mu^-(Q_max + 1)} (Lemma 2's growth); default one common P (any switching).

    Raises
    ------
    SectorError
        Infeasible, or no margin gives a solution that passes the numpy check.
    """
    zooms = [np.asarray(scale, dtype=float) * z for z in ANALYSIS_ZOOMS]
    zooms.insert(1, balanced_scale(loop, gains, scale))
    return _first_passing(zooms, ANALYSIS_MARGINS, lambda z, eps: _analyse(loop, gains, points, z, modewise, eps))


def _analyse(loop: SaturatedLoop, gains: FloatArray, points: FloatArray, scale: FloatArray,
             modewise: tuple[tuple[float, ...], float, int] | None, eps: float) -> Analysis:
    sc = _scaled(loop, scale)
    nm, nv = loop.n_modes, loop.n_vertices
    a_cl = _scaled(SaturatedLoop(loop.closed(gains), loop.b, loop.bp, loop.cs, loop.u0), scale).a
    b = _Builder(sc, nm if modewise is not None else 1, eps)
    beta = b.prob.scalar()
    decay = tuple(modewise[0]) if modewise is not None else (0.0,) * nm
    growth = 1.0
    if modewise is not None:
        mu, q_max = modewise[1], modewise[2]
        growth = mu ** (q_max + 1)
        for i in range(nm):
            for j in range(nm):
                if i != j:  # V_j <= mu V_i: P_j <= mu P_i, i.e. W_i <= mu W_j
                    wi, wj = b.w[i], b.w[j]
                    b.prob.psd(-eps * np.eye(b.n), [(wj, mu * wj.basis), (wi, -wi.basis)])
    for i in range(nm):
        w = b.w_of(i)
        for k in range(nv):
            b.sector(i, k, b.a_times(a_cl[i, k], w), [], 0.5 * decay[i])
            b.inclusion(i, k)
    pts = np.asarray(points, dtype=float) * sc.d[None, :]
    for w in b.w:
        b.contains(w, pts, beta, 1.0 / growth)
    x = _solve(b, [(beta, np.ones(1))], ANALYSIS_TOLERANCE)
    p, g, t = _physical(sc, [w.value(x) for w in b.w], [[z.value(x) for z in row] for row in b.z],
                        [s.value(x) for s in b.s])
    cert = _certificate(loop, gains, p, g, t, scale, decay, growth)
    return Analysis(cert, box_scale_of(cert, points), "modewise" if modewise is not None else "common")


@dataclass(frozen=True)
class Level:
    """One designed level: gains certified on {x' P x <= 1} (P common over modes and vertices)."""

    gains: FloatArray
    certificate: SectorSet
    fraction: float
    pole_max_real: float


def design_level(loop: SaturatedLoop, scale: FloatArray, *, pole_max_real: float, disk_radius: float,
                 points: FloatArray | None = None, nested: SectorSet | None = None) -> Level:
    """Gains with the largest certified set, their linear poles in Re < pole_max_real and |s| < disk_radius.

    The set is the largest either as s with s x (each point) inside it (min beta with
    v' W^-1 v <= beta), or, for ``nested``, as the fraction c of a previous level's set it holds
    (max c2 with W - c2 W_prev >= 0: {x' P_prev x <= c2} inside {x' P x <= 1}). The pole regions
    are Chilali and Gahinet's half-plane and disk on the same W at every vertex.

    Raises
    ------
    SectorError
        Infeasible, or no margin gives a solution that passes the numpy check.
    """
    if (points is None) == (nested is None):
        raise ValueError("design_level needs points or a nested set, not both")
    zooms = [np.asarray(scale, dtype=float) * z for z in ANALYSIS_ZOOMS]
    return _first_passing(zooms, DESIGN_MARGINS,
                          lambda z, eps: _design(loop, z, pole_max_real, disk_radius, points, nested, eps))


def _design(loop: SaturatedLoop, scale: FloatArray, pole_max_real: float, disk_radius: float,
            points: FloatArray | None, nested: SectorSet | None, eps: float) -> Level:
    sc = _scaled(loop, scale)
    nm, nv, n, m = loop.n_modes, loop.n_vertices, loop.a.shape[-1], loop.b.shape[1]
    b = _Builder(sc, 1, eps, z_per_vertex=False)
    w = b.w[0]
    ys = [[b.prob.matrix(m, n) for _ in range(nv)] for _ in range(nm)]
    sigma = -float(pole_max_real)
    r = float(disk_radius)
    for i in range(nm):
        for k in range(nv):
            aw = b.a_times(sc.a[i, k], w)
            by = np.einsum("rm,pmc->prc", sc.b, ys[i][k].basis)
            b.sector(i, k, aw, [(ys[i][k], _he(by))], 0.0)
            b.inclusion(i, k)
            b.prob.psd(-eps * np.eye(n), [(w, -(_he(aw) + 2.0 * sigma * w.basis)), (ys[i][k], -_he(by))])
        # the disk at the mode's centre system (the mean of its vertices: A W + B Y is affine in the
        # weights) instead of at every vertex: it keeps the gains implementable at 100 Hz (the largest
        # vertex pole modulus is checked after the design) at a sixth of the cost of the largest blocks
        a_mid = b.a_times(sc.a[i].mean(axis=0), w)
        terms = [(w, -block(2 * n, [(0, 0, -r * w.basis), (n, n, -r * w.basis), (0, n, a_mid)]))]
        for k in range(nv):
            by = np.einsum("rm,pmc->prc", sc.b, ys[i][k].basis) / nv
            terms.append((ys[i][k], -block(2 * n, [(0, n, by)])))
        b.prob.psd(-eps * np.eye(2 * n), terms)
    obj = b.prob.scalar()
    if points is not None:
        b.contains(w, np.asarray(points, dtype=float) * sc.d[None, :], obj)
        sign = 1.0
    else:
        assert nested is not None
        p_prev_s = nested.p[0] / (sc.d[:, None] * sc.d[None, :])
        w_prev = np.linalg.inv(0.5 * (p_prev_s + p_prev_s.T))
        b.prob.psd(-eps * np.eye(n), [(w, w.basis), (obj, -w_prev[None])])
        sign = -1.0
    x = _solve(b, [(obj, np.array([sign]))], DESIGN_TOLERANCE)
    w_val = w.value(x)
    w_inv = np.linalg.inv(0.5 * (w_val + w_val.T))
    gains = np.array([[ys[i][k].value(x) @ w_inv * sc.d[None, :] for k in range(nv)] for i in range(nm)])
    p, g, t = _physical(sc, [w_val], [[z.value(x) for z in row] for row in b.z], [s.value(x) for s in b.s])
    cert = _certificate(loop, gains, p, g, t, scale, (0.0,) * nm, 1.0)
    if points is not None:
        frac = box_scale_of(cert, np.asarray(points, dtype=float))
    else:
        assert nested is not None
        frac = nested_fraction(nested.p[0], cert.p[0])
    return Level(gains, cert, frac, float(pole_max_real))


def nested_fraction(p_outer: FloatArray, p_inner: FloatArray) -> float:
    """The largest c with c E_outer inside E_inner: c^2 = 1 / lambda_max(P_outer^-1/2 P_inner P_outer^-1/2)."""
    lo = np.linalg.cholesky(p_outer)
    m = np.linalg.solve(lo, np.linalg.solve(lo, p_inner).T)
    return 1.0 / math.sqrt(float(np.linalg.eigvalsh(0.5 * (m + m.T))[-1]))
