"""The campaign's closed loop compiled: the switched-LPV law, its supervisor and the vehicle, per run.

One call of :func:`fly_block` advances every run of a chunk over a block of control steps. Each
run is a row of the chunk's arrays and is flown on its own (no quantity mixes rows), so a run's
result does not depend on the chunk it is flown in, its position there, or the machine's worker
count: a campaign split over local processes or a Dask cluster, and ``hsv sim --case`` flying
one run alone, give the same bits.

Per control step k (t_k = k h), the compiled twin of
:meth:`flight_controller.controller.SwitchedLPVController.step` (same law, same order of
decisions; ``tests/test_campaign.py`` checks it against :func:`hsv.sim.simulate`):

1. the measurement is the true state of step k - d (d whole periods of transport delay) plus
   the step's sensor noise;
2. the shared prefiltered reference of step k (precomputed: it depends on no run) gives the
   equilibrium and, with the feed-forward, its climb and acceleration deviation
   (:func:`flight_controller.controller.feedforward_deviation`, solved here by Gaussian
   elimination with partial pivoting);
3. the supervisor proposes and gates the mode (hysteresis on the measured V, H; the PDT/MPDT
   tau- and T-portion rule of :class:`flight_controller.supervisor.Supervisor`), and records
   every switch;
4. the gain level of the schedule (the innermost certified set holding x_cl, with the law's inward
   threshold: :func:`interfaces.schedule.select_level`, the same function compiled), v = K^l_i(rho) x_cl
   (eq. 14), the actuator filter's period average, saturation and
   conditional integration, the filter's exact discretisation;
5. the vehicle (its own, dispersed constants) flies the clipped command over h / dt RK4 steps
   (:func:`plant_sim.equations.rk4_point`, the one model) under the scenario's disturbance (a table per plant step,
   the bits of :func:`plant_sim.model.paper_disturbance`) and the gust sample of
   step k (u_g, alpha_g = w_g / V, held; :mod:`plant_sim.turbulence`), then the gust advances.

A run departs when its state is not finite or its angle of attack leaves the reference's trim
by more than ``depart_alpha_rad``; it is then frozen (the rest of its record is NaN).

Numba caches this kernel on disk under a stamp that holds the sources of every module it inlines
(:mod:`plant_sim.jit`): an edit to :mod:`plant_sim.equations`, :mod:`plant_sim.turbulence`,
:mod:`interfaces.schedule` or the law's functions recompiles it.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Callable
from typing import Any

import numpy as np

from flight_controller.switching import TIME_TOL_S
from interfaces import schedule
from interfaces.schedule import select_level
from plant_sim.compiled import compiled_equations
from plant_sim.equations import gust_angle_of_attack_rad, held_terms, rk4_point
from plant_sim.jit import compile_functions
from plant_sim.turbulence import compiled_filter, gust_next, gust_output

RULE_DWELL, RULE_ARBITRARY, RULE_NONE = 0, 1, 2
"""Switching classes of the kernel: PDT/MPDT gate (per-mode tau), any switch, no switch."""
N_REF = 11
"""Columns of the reference table: H_r, V_r, H_r', V_r', alpha_eq, phi_eq, de_eq, eta1_eq, eta2_eq, H_c, V_c."""
N_REC = 18
"""Columns of a recorded run: t, x (9), phi, de, mode, H_r, V_r, u_g, w_g, saturated."""
F_XE, F_XU, F_ENTERED, F_RUN_LEN, N_F = 0, 2, 6, 7, 8
I_MODE, I_FIRST, I_RUN_COUNT, I_SWITCHES, I_DEPARTED, I_CLIPPED, I_LEVEL, N_I = 0, 1, 2, 3, 4, 5, 6, 7
O_DEPART_T, O_MAX_EH, O_MAX_EV, N_O = 0, 1, 2, 3


def _solve6(m: Any, r0: float, r1: float) -> tuple[float, float, float, float, float, float]:
    """Solve m d = [r0, r1, 0, 0, 0, 0] (6 x 6, partial pivoting); m is overwritten."""
    b = np.zeros(6)
    b[0], b[1] = r0, r1
    for col in range(6):
        piv = col
        best = abs(m[col, col])
        for r in range(col + 1, 6):
            if abs(m[r, col]) > best:
                best, piv = abs(m[r, col]), r
        if piv != col:
            for c in range(6):
                m[col, c], m[piv, c] = m[piv, c], m[col, c]
            b[col], b[piv] = b[piv], b[col]
        for r in range(col + 1, 6):
            f = m[r, col] / m[col, col]
            for c in range(col, 6):
                m[r, c] -= f * m[col, c]
            b[r] -= f * b[col]
    d = np.zeros(6)
    for r in range(5, -1, -1):
        acc = b[r]
        for c in range(r + 1, 6):
            acc -= m[r, c] * d[c]
        d[r] = acc / m[r, r]
    return d[0], d[1], d[2], d[3], d[4], d[5]


def _quadratic(r: Any, x: Any) -> float:
    """x' P x = |R x|^2 with R the upper Cholesky factor of P (half the products of x' P x)."""
    acc = 0.0
    for a in range(x.shape[0]):
        row = 0.0
        for b in range(a, x.shape[0]):
            row += r[a, b] * x[b]
        acc += row * row
    return acc


def _nearest_core(core: Any, v: float, h: float) -> int:
    """First partition whose core holds (V, H), else the nearest core (as the supervisor)."""
    best, best_d = 0, math.inf
    for i in range(core.shape[0]):
        dv = max(core[i, 0] - v, 0.0, v - core[i, 1])
        dh = max(core[i, 2] - h, 0.0, h - core[i, 3])
        d = dv / (core[i, 1] - core[i, 0]) + dh / (core[i, 3] - core[i, 2])
        if d < best_d:
            best, best_d = i, d
    return best


def fly_block(
    k0: int, k1: int, ref: Any, gains: Any, lyap: Any, entry_value: float, lam_dom: Any, sup_dom: Any, core: Any,
    tau: Any,
    rule: int, q_max: int, period_t_s: float, init_dwell: bool, ff: Any, ff_on: bool,
    a_d: Any, b_d: Any, c_avg: Any, d_avg: Any, lim: Any, anti_windup: bool,
    h: float, dt: float, ratio: int, dist: Any,
    g_phi: Any, g_lf: Any, g_c: Any, gust_on: bool, depart_alpha_rad: float, env_every: int,
    consts: Any, x: Any, xf: Any, xi: Any, gx: Any, delay_buf: Any, outf: Any,
    sw_t: Any, sw_m: Any, env: Any, normals: Any, noise: Any, rec: Any,
) -> None:
    """Advance every run (row) of the chunk over control steps k0 .. k1 - 1 (module docstring).

    Shared: ``ref`` (K, :data:`N_REF`); ``gains`` (L, M, 6, 2, 15) per gain level (L = 1 without a
    schedule); ``lyap`` (L, 11, 11) the upper Cholesky factors R_l of the levels' certified sets
P_l = R_l' R_l on the schedule's states and
    ``entry_value`` the inward threshold (:func:`interfaces.schedule.select_level`, compiled here);
    ``lam_dom``, ``sup_dom``,
    ``core`` (M, 4) boxes [V_lo, V_hi, H_lo, H_hi] of the weights, the hysteresis and the
    partition cores; ``tau`` (M,); ``ff`` (M, 6, 6, 6); the filter's ``a_d`` (4, 4), ``b_d``
    (4, 2), ``c_avg`` (2, 4), ``d_avg`` (2, 2); ``lim`` = [phi_lo, phi_hi, de_lo, de_hi]; the
    gust's ``g_phi``, ``g_lf`` (3, 3), ``g_c`` (2, 3); ``dist`` (K h / dt, 2) the disturbances (w1,
    w2) per plant step, or (0, 2) for none.
    Per run (row j): ``consts`` (N, 39) vehicle constants; ``x`` (N, 9) state; ``xf`` (N,
    :data:`N_F`) and ``xi`` (N, :data:`N_I`) controller and outcome state; ``gx`` (N, 3) gust
    filter state; ``delay_buf`` (N, d + 1, 9); ``outf`` (N, :data:`N_O`); ``sw_t``, ``sw_m``
    (N, S) switch record; ``env`` (N, E, 2) errors (V - V_r, H - H_r) every ``env_every``
    steps; ``normals`` (N, k1 - k0, 3) gust noise; ``noise`` (N, k1 - k0 or 0, 9) sensor noise
    (already scaled); ``rec`` (K or 0, :data:`N_REC`) the record of row 0 (``hsv sim --case``).
    """
    n_run = x.shape[0]
    n_buf = delay_buf.shape[1]
    delay = n_buf - 1
    n_sw = sw_t.shape[1]
    has_noise = noise.shape[1] > 0
    recording = rec.shape[0] > 0
    xm = np.empty(9)
    kv = np.empty((2, 15))
    xcl = np.empty(15)
    mm = np.empty((6, 6))
    n_lev = gains.shape[0]
    vals = np.empty(n_lev)
    xr = np.empty(11)
    has_dist = dist.shape[0] > 0
    for j in range(n_run):
        c = consts[j]
        for k in range(k0, k1):
            if xi[j, I_DEPARTED] != 0:
                if k % env_every == 0:
                    env[j, k // env_every, 0] = np.nan
                    env[j, k // env_every, 1] = np.nan
                continue
            t = k * h
            # 1. measurement: delayed true state plus noise
            slot = k % n_buf
            for i in range(9):
                delay_buf[j, slot, i] = x[j, i]
            src = (k - delay) % n_buf if k >= delay else 0  # before d steps: the initial state
            for i in range(9):
                xm[i] = delay_buf[j, src, i] + (noise[j, k - k0, i] if has_noise else 0.0)
            hm, vm = xm[0], xm[1]
            h_r, v_r, h_rate, v_rate = ref[k, 0], ref[k, 1], ref[k, 2], ref[k, 3]
            e_h, e_v = x[j, 0] - h_r, x[j, 1] - v_r
            if abs(e_h) > outf[j, O_MAX_EH]:
                outf[j, O_MAX_EH] = abs(e_h)
            if abs(e_v) > outf[j, O_MAX_EV]:
                outf[j, O_MAX_EV] = abs(e_v)
            if k % env_every == 0:
                env[j, k // env_every, 0] = e_v
                env[j, k // env_every, 1] = e_h
            # 3. supervisor
            mode = xi[j, I_MODE]
            inside = (sup_dom[mode, 0] <= vm <= sup_dom[mode, 1]) and (sup_dom[mode, 2] <= hm <= sup_dom[mode, 3])
            if not inside:
                proposed = _nearest_core(core, vm, hm)
                if proposed != mode:
                    held = t - xf[j, F_ENTERED]
                    first_ok = xi[j, I_FIRST] != 0 and init_dwell
                    tau_done = first_ok or held >= tau[mode] + TIME_TOL_S
                    if rule == RULE_ARBITRARY:
                        allowed = True
                    elif rule == RULE_NONE:
                        allowed = False
                    else:
                        allowed = tau_done or (xi[j, I_RUN_COUNT] + 1 <= q_max
                                               and xf[j, F_RUN_LEN] + held <= period_t_s - TIME_TOL_S)
                    if allowed:
                        if rule == RULE_DWELL:
                            if tau_done:
                                xi[j, I_RUN_COUNT] = 0
                                xf[j, F_RUN_LEN] = 0.0
                            else:
                                xi[j, I_RUN_COUNT] += 1
                                xf[j, F_RUN_LEN] += held
                        ns = xi[j, I_SWITCHES]
                        if ns < n_sw:
                            sw_t[j, ns] = t
                            sw_m[j, ns] = proposed
                        xi[j, I_SWITCHES] = ns + 1
                        xi[j, I_MODE] = proposed
                        xi[j, I_FIRST] = 0
                        xf[j, F_ENTERED] = t
                        mode = proposed
            # weights, clipped to the active domain
            tt = (vm - lam_dom[mode, 0]) / (lam_dom[mode, 1] - lam_dom[mode, 0])
            ss = (hm - lam_dom[mode, 2]) / (lam_dom[mode, 3] - lam_dom[mode, 2])
            tt = 0.0 if tt < 0.0 else (1.0 if tt > 1.0 else tt)
            ss = 0.0 if ss < 0.0 else (1.0 if ss > 1.0 else ss)
            uu, rr = 1.0 - tt, 1.0 - ss
            b0, b1, b2 = uu * uu, 2.0 * tt * uu, tt * tt
            l0, l1, l2, l3, l4, l5 = b0 * rr, b0 * ss, b1 * rr, b1 * ss, b2 * rr, b2 * ss
            # 2. equilibrium and feed-forward
            ea, phi_eq, de_eq, e1q, e2q = ref[k, 4], ref[k, 5], ref[k, 6], ref[k, 7], ref[k, 8]
            et = ea
            if ff_on and (h_rate != 0.0 or v_rate != 0.0):
                for r in range(6):
                    for q in range(6):
                        mm[r, q] = (l0 * ff[mode, 0, r, q] + l1 * ff[mode, 1, r, q] + l2 * ff[mode, 2, r, q]
                                    + l3 * ff[mode, 3, r, q] + l4 * ff[mode, 4, r, q] + l5 * ff[mode, 5, r, q])
                da, dth, d1, d2, dp, dd = _solve6(mm, h_rate, v_rate)
                ea, et, e1q, e2q = ea + da, et + dth, e1q + d1, e2q + d2
                phi_eq, de_eq = phi_eq + dp, de_eq + dd
            # 4. law, filter, saturation, anti-windup
            xcl[0], xcl[1], xcl[2], xcl[3], xcl[4] = hm - h_r, vm - v_r, xm[2] - ea, xm[3] - et, xm[4]
            xcl[5], xcl[6], xcl[7], xcl[8] = xm[5] - e1q, xm[6], xm[7] - e2q, xm[8]
            for i in range(6):
                xcl[9 + i] = xf[j, F_XE + i]
            lev = xi[j, I_LEVEL]
            if n_lev > 1:
                for i in range(5):
                    xr[i] = xcl[i]
                for i in range(6):
                    xr[5 + i] = xcl[9 + i]
                # select_level reads the outer levels' values only when the state has left the active
                # level's set: inside it, only the active and the inner levels' forms are evaluated
                vals[lev] = _quadratic(lyap[lev], xr)
                lo = 0 if vals[lev] > 1.0 else lev
                for q_l in range(lo):
                    vals[q_l] = math.inf
                for q_l in range(lo, n_lev):
                    if q_l != lev:
                        vals[q_l] = _quadratic(lyap[q_l], xr)
                lev = select_level(vals, lev, entry_value)
                xi[j, I_LEVEL] = lev
            g = gains[lev]
            for r in range(2):
                for q in range(15):
                    kv[r, q] = (l0 * g[mode, 0, r, q] + l1 * g[mode, 1, r, q] + l2 * g[mode, 2, r, q]
                                + l3 * g[mode, 3, r, q] + l4 * g[mode, 4, r, q] + l5 * g[mode, 5, r, q])
            v0 = 0.0
            v1 = 0.0
            for q in range(15):
                v0 += kv[0, q] * xcl[q]
                v1 += kv[1, q] * xcl[q]
            xu0, xu1, xu2, xu3 = xf[j, F_XU], xf[j, F_XU + 1], xf[j, F_XU + 2], xf[j, F_XU + 3]
            f0 = c_avg[0, 0] * xu0 + c_avg[0, 1] * xu1 + c_avg[0, 2] * xu2 + c_avg[0, 3] * xu3 \
                + d_avg[0, 0] * v0 + d_avg[0, 1] * v1
            f1 = c_avg[1, 0] * xu0 + c_avg[1, 1] * xu1 + c_avg[1, 2] * xu2 + c_avg[1, 3] * xu3 \
                + d_avg[1, 0] * v0 + d_avg[1, 1] * v1
            u_phi = phi_eq + f0
            u_de = de_eq + f1
            hi0, hi1, lo0, lo1 = u_phi > lim[1], u_de > lim[3], u_phi < lim[0], u_de < lim[2]
            phi = min(max(u_phi, lim[0]), lim[1])
            de = min(max(u_de, lim[2]), lim[3])
            saturated = hi0 or hi1 or lo0 or lo1
            if saturated:
                xi[j, I_CLIPPED] += 1
            dxe_h = (hm - h_r) * h
            dxe_v = (vm - v_r) * h
            frozen = False
            if anti_windup and saturated:
                dv0 = kv[0, 9] * dxe_h + kv[0, 10] * dxe_v
                dv1 = kv[1, 9] * dxe_h + kv[1, 10] * dxe_v
                frozen = (hi0 and dv0 > 0.0) or (lo0 and dv0 < 0.0) or (hi1 and dv1 > 0.0) or (lo1 and dv1 < 0.0)
            if not frozen:
                xf[j, F_XE] += dxe_h
                xf[j, F_XE + 1] += dxe_v
            for i in range(4):
                xf[j, F_XU + i] = (a_d[i, 0] * xu0 + a_d[i, 1] * xu1 + a_d[i, 2] * xu2 + a_d[i, 3] * xu3
                                   + b_d[i, 0] * v0 + b_d[i, 1] * v1)
            # 5. vehicle, gust held over the period
            ug, wg, ag = 0.0, 0.0, 0.0
            if gust_on:
                ug, wg = gust_output(g_c, gx[j, 0], gx[j, 1], gx[j, 2])
                ag = gust_angle_of_attack_rad(wg, x[j, 1])
            if recording and j == 0:
                rec[k, 0] = t
                for i in range(9):
                    rec[k, 1 + i] = x[j, i]
                rec[k, 10], rec[k, 11], rec[k, 12] = phi, de, mode
                rec[k, 13], rec[k, 14], rec[k, 15], rec[k, 16] = h_r, v_r, ug, wg
                rec[k, 17] = 1.0 if saturated else 0.0
            t3, t2, t1, t0, cl_u, cd_u, cm_u, n2_u = held_terms(c, phi, de)
            s0, s1, s2, s3, s4 = x[j, 0], x[j, 1], x[j, 2], x[j, 3], x[j, 4]
            s5, s6, s7, s8 = x[j, 5], x[j, 6], x[j, 7], x[j, 8]
            for i in range(ratio):
                w1, w2 = 0.0, 0.0
                if has_dist:
                    w1, w2 = dist[k * ratio + i, 0], dist[k * ratio + i, 1]
                s0, s1, s2, s3, s4, s5, s6, s7, s8 = rk4_point(
                    c, s0, s1, s2, s3, s4, s5, s6, s7, s8, t3, t2, t1, t0, cl_u, cd_u, cm_u, n2_u,
                    w1, w2, ug, ag, dt, False)
            x[j, 0], x[j, 1], x[j, 2], x[j, 3], x[j, 4] = s0, s1, s2, s3, s4
            x[j, 5], x[j, 6], x[j, 7], x[j, 8] = s5, s6, s7, s8
            if gust_on:
                n = normals[j, k - k0]
                gx[j, 0], gx[j, 1], gx[j, 2] = gust_next(g_phi, g_lf, gx[j, 0], gx[j, 1], gx[j, 2], n[0], n[1], n[2])
            finite = True
            for i in range(9):
                if not math.isfinite(x[j, i]):
                    finite = False
            alpha_next = ref[k + 1, 4] if k + 1 < ref.shape[0] else ref[k, 4]
            if not finite or abs(x[j, 2] - alpha_next) > depart_alpha_rad:
                xi[j, I_DEPARTED] = 1
                outf[j, O_DEPART_T] = (k + 1) * h


_compiled: dict[str, Any] = {}


def compiled_fly_block() -> Callable[..., None]:
    """:func:`fly_block` compiled by numba on first use (:func:`plant_sim.jit.compile_functions`; cached on disk
    under a stamp of every source it inlines), with the compiled vehicle, gust filter and level selection."""
    if not _compiled:
        uses = {**compiled_equations(), **compiled_filter(),
                **compile_functions(schedule, ("select_level",), inline=("select_level",))}
        inline = ("_solve6", "_quadratic", "_nearest_core")
        _compiled.update(compile_functions(sys.modules[__name__], (*inline, "fly_block"), inline=inline, uses=uses))
    fly: Callable[..., None] = _compiled["fly_block"]
    return fly
