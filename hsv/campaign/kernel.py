"""The campaign's closed loop compiled: the switched-LPV law, its supervisor and the vehicle, per run.

One call of :func:`fly_block` advances every run of a chunk over a block of control steps. Each
run is a row of the chunk's arrays and is flown on its own (no quantity mixes rows), so a run's
result does not depend on the chunk it is flown in, its position there, or the machine's worker
count: a campaign split over local processes or a Dask cluster, and ``hsv sim --case`` flying
one run alone, give the same bits.

Per control step k (t_k = k h), the law of
:meth:`flight_controller.controller.SwitchedLPVController.step`, flown through its compiled form
in :mod:`flight_controller.law` and :mod:`flight_controller.supervisor` (the functions, not a
copy; ``tests/test_campaign.py`` checks the loop against :func:`hsv.sim.simulate`):

1. the measurement is the true state of step k - d (d whole periods of transport delay) plus
   the step's sensor noise;
2. the supervisor proposes and gates the mode (:func:`flight_controller.supervisor.supervise`:
   hysteresis on the measured V, H; the PDT/MPDT tau- and T-portion rule), and the kernel
   records every switch;
3. the law in the active mode, one call of :func:`flight_controller.law.control_step` (the
   same function the batch controller flies, :func:`hsv.batch_controller.step_columns`): the
   weights of eq. (4); the shared prefiltered reference of step k (precomputed by the Python
   controller's prefilter: it depends on no run) gives the equilibrium and, with the
   feed-forward, its climb and acceleration deviation; the gain level of the schedule
   (:func:`interfaces.schedule.select_level`); then v = K^l_i(rho) x_cl (eq. 14), the actuator
   filter's period average, saturation and conditional integration, the filter's exact
   discretisation; the kernel records the level and counts the clipped steps;
4. the vehicle (its own, dispersed constants) flies the clipped command over h / dt RK4 steps
   (:func:`plant_sim.equations.rk4_point`, the one model) under the scenario's disturbance (a
   table per plant step, the bits of :func:`plant_sim.equations.paper_disturbance`) and the gust
   sample of step k (u_g, alpha_g = w_g / V, :func:`plant_sim.equations.gust_angle_of_attack_rad`,
   held; :mod:`plant_sim.turbulence`), then the gust advances.

A run departs when its state is not finite or its angle of attack leaves the reference's trim
by more than ``depart_alpha_rad``; it is then frozen (the rest of its record is NaN).

Numba caches this kernel on disk under a stamp that holds the sources of every module it inlines
(:mod:`plant_sim.jit`): an edit to :mod:`plant_sim.equations`, :mod:`plant_sim.turbulence`,
:mod:`interfaces.schedule`, :mod:`flight_controller.law` or :mod:`flight_controller.supervisor`
recompiles it.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Callable
from typing import Any

import numpy as np

from flight_controller import law, supervisor
from flight_controller.law import control_step, stacked_filter, step_scratch
from flight_controller.supervisor import RULE_ARBITRARY, RULE_DWELL, RULE_NONE, supervise
from interfaces import schedule
from plant_sim.compiled import compiled_equations
from plant_sim.equations import gust_angle_of_attack_rad, held_terms, rk4_point
from plant_sim.jit import compile_functions
from plant_sim.turbulence import compiled_filter, gust_next, gust_output

__all__ = ["N_F", "N_I", "N_O", "N_REC", "N_REF", "RULE_ARBITRARY", "RULE_DWELL", "RULE_NONE", "compiled_fly_block",
           "fly_block"]

N_REF = 11
"""Columns of the reference table: H_r, V_r, H_r', V_r', alpha_eq, phi_eq, de_eq, eta1_eq, eta2_eq, H_c, V_c."""
N_REC = 18
"""Columns of a recorded run: t, x (9), phi, de, mode, H_r, V_r, u_g, w_g, saturated."""
F_XE, F_XU, F_ENTERED, F_RUN_LEN, N_F = 0, 2, 6, 7, 8
I_MODE, I_FIRST, I_RUN_COUNT, I_SWITCHES, I_DEPARTED, I_CLIPPED, I_LEVEL, N_I = 0, 1, 2, 3, 4, 5, 6, 7
O_DEPART_T, O_MAX_EH, O_MAX_EV, N_O = 0, 1, 2, 3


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
    P_l = R_l' R_l on the schedule's states and ``entry_value`` the inward threshold
    (:func:`interfaces.schedule.select_level`, compiled here); ``lam_dom`` (M, 4) the boxes of the
    weights (:func:`flight_controller.law.clipped_weights`); ``sup_dom``, ``core`` (M, 4) boxes
    [V_lo, V_hi, H_lo, H_hi] of the hysteresis and the partition cores; ``tau`` (M,); ``ff`` (M, 6,
    6, 6); the filter's ``a_d`` (4, 4), ``b_d`` (4, 2), ``c_avg`` (2, 4), ``d_avg`` (2, 2); ``lim``
    = [phi_lo, phi_hi, de_lo, de_hi]; the gust's ``g_phi``, ``g_lf`` (3, 3), ``g_c`` (2, 3);
    ``dist`` (K h / dt, 2) the disturbances (w1, w2) per plant step, or (0, 2) for none.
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
    xcl = np.empty(15)
    vals, kv, mm = step_scratch(gains.shape[0])
    fm = stacked_filter(a_d, b_d, c_avg, d_avg)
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
                xcl[i] = delay_buf[j, src, i] + (noise[j, k - k0, i] if has_noise else 0.0)
            hm, vm = xcl[0], xcl[1]
            h_r, v_r = ref[k, 0], ref[k, 1]
            e_h, e_v = x[j, 0] - h_r, x[j, 1] - v_r
            if abs(e_h) > outf[j, O_MAX_EH]:
                outf[j, O_MAX_EH] = abs(e_h)
            if abs(e_v) > outf[j, O_MAX_EV]:
                outf[j, O_MAX_EV] = abs(e_v)
            if k % env_every == 0:
                env[j, k // env_every, 0] = e_v
                env[j, k // env_every, 1] = e_h
            # 2. supervisor (flight_controller.supervisor.supervise)
            mode = xi[j, I_MODE]
            mode, _, switched, entered, first, run_count, run_len = supervise(
                sup_dom[mode, 0], sup_dom[mode, 1], sup_dom[mode, 2], sup_dom[mode, 3], core, tau, rule, q_max,
                period_t_s, init_dwell, t, vm, hm, mode, xf[j, F_ENTERED], xi[j, I_FIRST] != 0, xi[j, I_RUN_COUNT],
                xf[j, F_RUN_LEN])
            if switched:
                ns = xi[j, I_SWITCHES]
                if ns < n_sw:
                    sw_t[j, ns] = t
                    sw_m[j, ns] = mode
                xi[j, I_SWITCHES] = ns + 1
                xi[j, I_MODE], xi[j, I_FIRST], xi[j, I_RUN_COUNT] = mode, 1 if first else 0, run_count
                xf[j, F_ENTERED], xf[j, F_RUN_LEN] = entered, run_len
            # 3. the law (flight_controller.law.control_step) on the run's integrator and filter states
            for i in range(6):
                xcl[9 + i] = xf[j, F_XE + i]
            phi, de, saturated, xi[j, I_LEVEL] = control_step(
                xcl, ref, k, mode, lam_dom, ff, ff_on, gains, lyap, entry_value, xi[j, I_LEVEL], fm, lim, anti_windup,
                h, vals, kv, mm)
            for i in range(6):
                xf[j, F_XE + i] = xcl[9 + i]
            if saturated:
                xi[j, I_CLIPPED] += 1
            # 4. vehicle, gust held over the period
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
        level = compile_functions(schedule, ("select_level",), inline=("select_level",))
        uses = {**compiled_equations(), **compiled_filter(),
                **compile_functions(law, law.COMPILED, inline=law.COMPILED, uses=level),
                **compile_functions(supervisor, supervisor.COMPILED, inline=supervisor.COMPILED)}
        _compiled.update(compile_functions(sys.modules[__name__], ("fly_block",), uses=uses))
    fly: Callable[..., None] = _compiled["fly_block"]
    return fly
