/*
 * controller.c: one control period of the switched-LPV law, the dwell-time supervisor and the
 * reference prefilter, in the order of flight_controller/controller.py (its module docstring is the
 * specification; prefilter.py, supervisor.py and interfaces/schedule.py the rest). No allocation.
 */
#include "hsv_fsw.h"

#include <math.h>
#include <stdio.h>
#include <string.h>

/* x_cl indices of the schedule's states (interfaces.schedule.SCHEDULE_STATES) */
static const int RIGID[HSV_N_RIGID] = {0, 1, 2, 3, 4, 9, 10, 11, 12, 13, 14};
/* plant-state unknowns of the feed-forward: alpha, theta, eta1, eta2 (FF_COLUMNS) */

/* ---------------------------------------------------------------- prefilter (prefilter.py) */

static void channel_reset(hsv_channel *c, double value) {
    c->value = value;
    c->rate = 0.0;
    c->target = value;
}

static void channel_advance(hsv_channel *c, const hsv_channel_tables *p, double dt) {
    double dv_max = p->accel_max * dt;
    double r = c->value, rd = c->rate;
    double new_r, new_rd;
    if (c->kind == HSV_PF_RATE) {
        double err = c->target - r;
        double brake = sqrt(2.0 * p->accel_max * fabs(err));
        double want = err >= 0.0 ? fmin(p->rate_up, brake) : -fmin(p->rate_down, brake);
        double d = want - rd;
        d = d < -dv_max ? -dv_max : (d > dv_max ? dv_max : d);
        new_rd = rd + d;
        new_r = r + 0.5 * (rd + new_rd) * dt;
        if ((c->target - new_r) * err <= 0.0) {
            new_r = c->target;
            new_rd = 0.0;
        }
        c->value = new_r;
        c->rate = new_rd;
        return;
    }
    new_r = p->ad[0] * r + p->ad[1] * rd + p->bd[0] * c->target;
    new_rd = p->ad[2] * r + p->ad[3] * rd + p->bd[1] * c->target;
    if (fabs(new_rd - rd) > dv_max) {
        new_rd = rd + (new_rd > rd ? dv_max : -dv_max);
        new_r = r + 0.5 * (rd + new_rd) * dt;
    }
    if (new_rd > p->rate_up || new_rd < -p->rate_down) {
        new_rd = new_rd > 0.0 ? p->rate_up : -p->rate_down;
        new_r = r + 0.5 * (rd + new_rd) * dt;
    }
    c->value = new_r;
    c->rate = new_rd;
}

/* ---------------------------------------------------------------- supervisor (supervisor.py) */

static int in_box(const double b[4], double v, double h) {
    return b[0] <= v && v <= b[1] && b[2] <= h && h <= b[3];
}

static int nearest_mode(const hsv_tables *t, double v, double h) {
    for (uint32_t i = 0; i < t->n_modes; i++) {
        if (in_box(t->core[i], v, h)) {
            return (int)i;
        }
    }
    int best = 0;
    double best_d = INFINITY;
    for (uint32_t i = 0; i < t->n_modes; i++) {
        const double *c = t->core[i];
        double dv = fmax(fmax(c[0] - v, 0.0), v - c[1]);
        double dh = fmax(fmax(c[2] - h, 0.0), h - c[3]);
        double d = dv / (c[1] - c[0]) + dh / (c[3] - c[2]);
        if (d < best_d) {
            best = (int)i;
            best_d = d;
        }
    }
    return best;
}

static double dwell_for(const hsv_tables *t, int mode) {
    if (t->rule == HSV_RULE_PDT) {
        double tau = 0.0;
        for (uint32_t i = 0; i < t->n_modes; i++) {
            tau = fmax(tau, t->tau_s[i]);
        }
        return tau;
    }
    return t->tau_s[mode];
}

static int may_switch(const hsv_ctrl *c, double t_s) {
    const hsv_tables *t = c->t;
    if (t->rule == HSV_RULE_ARBITRARY) {
        return 1;
    }
    if (t->rule == HSV_RULE_NONE) {
        return 0;
    }
    double held = t_s - c->entered_s;
    if (c->first_interval && t->initial_dwell_satisfied) {
        return 1;
    }
    if (held >= dwell_for(t, c->mode) + t->time_tol_s) {
        return 1;
    }
    return (uint32_t)(c->run_count + 1) <= t->q_max && c->run_len_s + held <= t->persistence_s - t->time_tol_s;
}

static void commit_switch(hsv_ctrl *c, double t_s, int new_mode) {
    const hsv_tables *t = c->t;
    double held = t_s - c->entered_s;
    int tau_done = (c->first_interval && t->initial_dwell_satisfied) || held >= dwell_for(t, c->mode) + t->time_tol_s;
    if (t->rule == HSV_RULE_PDT || t->rule == HSV_RULE_MPDT) {
        if (tau_done) {
            c->run_count = 0;
            c->run_len_s = 0.0;
        } else {
            c->run_count += 1;
            c->run_len_s += held;
        }
    }
    c->mode = new_mode;
    c->entered_s = t_s;
    c->first_interval = 0;
    c->switches += 1;
}

/* ---------------------------------------------------------------- the level rule (schedule.py) */

int hsv_select_level(const double *values, int n, int current, double entry_value) {
    int level = current;
    if (values[current] > 1.0) {
        level = 0;
        for (int j = 0; j < n; j++) {
            if (values[j] <= 1.0) {
                level = j;
            }
        }
    }
    for (int j = level + 1; j < n; j++) {
        if (values[j] <= entry_value) {
            level = j;
        }
    }
    return level;
}

/* ---------------------------------------------------------------- helpers */

/* Solve m d = [r0, r1, 0, 0, 0, 0] (6 x 6, partial pivoting); m is overwritten. */
static void solve6(double m[HSV_N_FF][HSV_N_FF], double r0, double r1, double d[HSV_N_FF]) {
    double b[HSV_N_FF] = {r0, r1, 0.0, 0.0, 0.0, 0.0};
    for (int col = 0; col < HSV_N_FF; col++) {
        int piv = col;
        double best = fabs(m[col][col]);
        for (int r = col + 1; r < HSV_N_FF; r++) {
            if (fabs(m[r][col]) > best) {
                best = fabs(m[r][col]);
                piv = r;
            }
        }
        if (piv != col) {
            for (int k = 0; k < HSV_N_FF; k++) {
                double tmp = m[col][k];
                m[col][k] = m[piv][k];
                m[piv][k] = tmp;
            }
            double tmp = b[col];
            b[col] = b[piv];
            b[piv] = tmp;
        }
        for (int r = col + 1; r < HSV_N_FF; r++) {
            double f = m[r][col] / m[col][col];
            for (int k = col; k < HSV_N_FF; k++) {
                m[r][k] -= f * m[col][k];
            }
            b[r] -= f * b[col];
        }
    }
    for (int r = HSV_N_FF - 1; r >= 0; r--) {
        double acc = b[r];
        for (int k = r + 1; k < HSV_N_FF; k++) {
            acc -= m[r][k] * d[k];
        }
        d[r] = acc / m[r][r];
    }
}

static void trim_at(const hsv_tables *t, double v_ftps, double h_ft, double out[5]) {
    double v = (v_ftps - t->trim_norm[0]) * t->trim_norm[1];
    double hh = (h_ft - t->trim_norm[2]) * t->trim_norm[3];
    double v2 = v * v, vh = v * hh;
    for (int i = 0; i < 5; i++) {
        const double *c = t->trim_coef[i];
        out[i] = c[0] + c[1] * v + c[2] * v2 + c[3] * hh + c[4] * vh;
    }
}

static int finite_state(const double x[HSV_N_STATES]) {
    for (int i = 0; i < HSV_N_STATES; i++) {
        if (!isfinite(x[i])) {
            return 0;
        }
    }
    return 1;
}

/* ---------------------------------------------------------------- API */

size_t hsv_sizeof_tables(void) { return sizeof(hsv_tables); }
size_t hsv_sizeof_ctrl(void) { return sizeof(hsv_ctrl); }
size_t hsv_sizeof_output(void) { return sizeof(hsv_output); }

void hsv_ctrl_init(hsv_ctrl *c, const hsv_tables *t) {
    memset(c, 0, sizeof *c);
    c->t = t;
    c->altitude.kind = (int)t->prefilter_kind;
    c->velocity.kind = (int)t->prefilter_kind;
    c->first_interval = 1;
}

int hsv_ctrl_reset(hsv_ctrl *c, double t_s, const double x[HSV_N_STATES], const double *ref) {
    if (!finite_state(x) || !isfinite(t_s)) {
        return -1;
    }
    if (ref == NULL) {
        channel_reset(&c->altitude, x[0]);
        channel_reset(&c->velocity, x[1]);
    } else {
        channel_reset(&c->altitude, ref[0]);
        channel_reset(&c->velocity, ref[1]);
    }
    memset(c->tail, 0, sizeof c->tail);
    c->trim_valid = 0;
    c->level = 0;
    c->mode = nearest_mode(c->t, x[1], x[0]);
    c->entered_s = t_s;
    c->first_interval = 1;
    c->run_count = 0;
    c->run_len_s = 0.0;
    c->switches = 0;
    return 0;
}

static void say(char *why, size_t why_len, const char *fmt, double a, double b, double c) {
    if (why != NULL && why_len > 0) {
        snprintf(why, why_len, fmt, a, b, c);
    }
}

static const char *nonfinite_text(double v) {
    return isnan(v) ? "nan" : (v > 0 ? "inf" : "-inf");
}

int hsv_ctrl_set_reference(hsv_ctrl *c, double altitude_ft, double velocity_ftps, int rate_limited, char *why,
                           size_t why_len) {
    /* the reasons of interfaces.envelope.Envelope.why_outside, word for word */
    const double *e = c->t->envelope;
    if (!isfinite(velocity_ftps)) {
        if (why != NULL && why_len > 0) {
            snprintf(why, why_len, "velocity %s ft/s is not finite", nonfinite_text(velocity_ftps));
        }
        return -1;
    }
    if (!isfinite(altitude_ft)) {
        if (why != NULL && why_len > 0) {
            snprintf(why, why_len, "altitude %s ft is not finite", nonfinite_text(altitude_ft));
        }
        return -1;
    }
    if (!(e[0] <= velocity_ftps && velocity_ftps <= e[1])) {
        say(why, why_len, "velocity %g ft/s outside the envelope [%g, %g] ft/s", velocity_ftps, e[0], e[1]);
        return -1;
    }
    if (!(e[2] <= altitude_ft && altitude_ft <= e[3])) {
        say(why, why_len, "altitude %g ft outside the envelope [%g, %g] ft", altitude_ft, e[2], e[3]);
        return -1;
    }
    int kind = rate_limited ? HSV_PF_RATE : (int)c->t->prefilter_kind;
    c->altitude.target = altitude_ft;
    c->altitude.kind = kind;
    c->velocity.target = velocity_ftps;
    c->velocity.kind = kind;
    return 0;
}

double hsv_ctrl_dwell_required(const hsv_ctrl *c, int mode) {
    if (mode < 0 || (uint32_t)mode >= c->t->n_modes) {
        return 0.0;
    }
    return dwell_for(c->t, mode);
}

/* lambda_k(V, H) of a mode, (V, H) clipped to its box (flight_controller.law.SwitchedLPVLaw.weights) */
static void weights_at(const hsv_tables *t, int mode, double velocity_ftps, double altitude_ft,
                       double lam[HSV_N_VERTICES]) {
    const double *d = t->domain[mode];
    double tt = (velocity_ftps - d[0]) * (1.0 / (d[1] - d[0]));
    double ss = (altitude_ft - d[2]) * (1.0 / (d[3] - d[2]));
    tt = tt < 0.0 ? 0.0 : (tt > 1.0 ? 1.0 : tt);
    ss = ss < 0.0 ? 0.0 : (ss > 1.0 ? 1.0 : ss);
    double u = 1.0 - tt, r = 1.0 - ss;
    double b0 = u * u, b1 = 2.0 * tt * u, b2 = tt * tt;
    lam[0] = b0 * r;
    lam[1] = b0 * ss;
    lam[2] = b1 * r;
    lam[3] = b1 * ss;
    lam[4] = b2 * r;
    lam[5] = b2 * ss;
}

int hsv_ctrl_bumpless_reset(hsv_ctrl *c, double t_s, const double x[HSV_N_STATES], const double *u_last) {
    /* flight_controller.process.bumpless_reset, in its order */
    if (hsv_ctrl_reset(c, t_s, x, NULL) != 0) {
        return -1;
    }
    if (u_last == NULL) {
        return 0;
    }
    const hsv_tables *t = c->t;
    double altitude_ft = x[0], velocity_ftps = x[1];
    double tr[5];
    trim_at(t, velocity_ftps, altitude_ft, tr);
    double x_eq[HSV_N_STATES] = {altitude_ft, velocity_ftps, tr[0], tr[0], 0.0, tr[3], 0.0, tr[4], 0.0};
    double f0 = u_last[0] - tr[1], f1 = u_last[1] - tr[2];
    double x_u[4] = {f0, 0.0, f1, 0.0};
    int mode = c->mode;
    double lam[HSV_N_VERTICES];
    weights_at(t, mode, velocity_ftps, altitude_ft, lam);
    /* the law's gain: the innermost level (the artifact's gains_physical) */
    uint32_t level = t->n_levels - 1;
    double k[2][HSV_N_CL];
    for (int i = 0; i < 2; i++) {
        for (int j = 0; j < HSV_N_CL; j++) {
            double acc = 0.0;
            for (int v = 0; v < HSV_N_VERTICES; v++) {
                acc += lam[v] * t->gains[level][mode][v][i][j];
            }
            k[i][j] = acc;
        }
    }
    double rhs[2];
    for (int i = 0; i < 2; i++) {
        double acc = 0.0;
        for (int j = 0; j < HSV_N_STATES; j++) {
            acc += k[i][j] * (x[j] - x_eq[j]);
        }
        double acc_u = 0.0;
        for (int j = 0; j < 4; j++) {
            acc_u += k[i][11 + j] * x_u[j];
        }
        rhs[i] = (i == 0 ? f0 : f1) - (acc + acc_u);
    }
    /* solve k[:, 9:11] x_e = rhs (LU with partial pivoting; a singular block keeps x_e at zero) */
    double a00 = k[0][9], a01 = k[0][10], a10 = k[1][9], a11 = k[1][10];
    double b0 = rhs[0], b1 = rhs[1];
    if (fabs(a10) > fabs(a00)) {
        double s;
        s = a00; a00 = a10; a10 = s;
        s = a01; a01 = a11; a11 = s;
        s = b0; b0 = b1; b1 = s;
    }
    double x_e[2] = {0.0, 0.0};
    if (a00 != 0.0) {
        double l = a10 / a00;
        double u11 = a11 - l * a01;
        if (u11 != 0.0) {
            x_e[1] = (b1 - l * b0) / u11;
            x_e[0] = (b0 - a01 * x_e[1]) / a00;
        }
    }
    memcpy(c->tail + 2, x_u, sizeof x_u);
    if (isfinite(x_e[0]) && isfinite(x_e[1])) {
        c->tail[0] = x_e[0];
        c->tail[1] = x_e[1];
    }
    return 0;
}

int hsv_ctrl_step(hsv_ctrl *c, double t_s, const double x[HSV_N_STATES], hsv_output *out) {
    const hsv_tables *t = c->t;
    if (!finite_state(x) || !isfinite(t_s)) {
        return -1;
    }
    double altitude_ft = x[0], velocity_ftps = x[1];
    double h_r = c->altitude.value, v_r = c->velocity.value;
    if (!c->trim_valid || c->trim_key[0] != h_r || c->trim_key[1] != v_r) {
        double tr[5];
        trim_at(t, v_r, h_r, tr);
        c->eq[0] = h_r;
        c->eq[1] = v_r;
        c->eq[2] = tr[0];
        c->eq[3] = tr[0];
        c->eq[4] = tr[3];
        c->eq[5] = tr[4];
        c->u_eq[0] = tr[1];
        c->u_eq[1] = tr[2];
        c->trim_key[0] = h_r;
        c->trim_key[1] = v_r;
        c->trim_valid = 1;
    }
    /* supervisor: propose, gate, maybe switch */
    int proposed = in_box(t->domain[c->mode], velocity_ftps, altitude_ft) ? c->mode
                                                                           : nearest_mode(t, velocity_ftps, altitude_ft);
    int waiting = 0;
    if (proposed != c->mode) {
        if (may_switch(c, t_s)) {
            commit_switch(c, t_s, proposed);
        } else {
            waiting = 1;
        }
    }
    int mode = c->mode;
    double lam[HSV_N_VERTICES];
    weights_at(t, mode, velocity_ftps, altitude_ft, lam);
    /* equilibrium, moved by the feed-forward while the reference climbs or accelerates */
    double eh = c->eq[0], ev = c->eq[1], ea = c->eq[2], et = c->eq[3], e1 = c->eq[4], e2 = c->eq[5];
    double u_eq_phi = c->u_eq[0], u_eq_de = c->u_eq[1];
    double h_rate = c->altitude.rate, v_rate = c->velocity.rate;
    if (t->feedforward && (h_rate != 0.0 || v_rate != 0.0)) {
        double m[HSV_N_FF][HSV_N_FF];
        for (int i = 0; i < HSV_N_FF; i++) {
            for (int j = 0; j < HSV_N_FF; j++) {
                double acc = 0.0;
                for (int k = 0; k < HSV_N_VERTICES; k++) {
                    acc += lam[k] * t->ff[mode][k][i][j];
                }
                m[i][j] = acc;
            }
        }
        double dev[HSV_N_FF];
        solve6(m, h_rate, v_rate, dev);
        ea += dev[0];
        et += dev[1];
        e1 += dev[2];
        e2 += dev[3];
        u_eq_phi += dev[4];
        u_eq_de += dev[5];
    }
    double *tail = c->tail;
    double x_cl[HSV_N_CL] = {altitude_ft - eh, velocity_ftps - ev, x[2] - ea, x[3] - et, x[4], x[5] - e1, x[6],
                             x[7] - e2, x[8], tail[0], tail[1], tail[2], tail[3], tail[4], tail[5]};
    /* the level of the schedule */
    double level_value = 0.0;
    int level = 0;
    if (t->n_levels > 1) {
        double values[HSV_MAX_LEVELS];
        double xr[HSV_N_RIGID];
        for (int i = 0; i < HSV_N_RIGID; i++) {
            xr[i] = x_cl[RIGID[i]];
        }
        for (uint32_t l = 0; l < t->n_levels; l++) {
            double acc = 0.0;
            for (int i = 0; i < HSV_N_RIGID; i++) {
                double row = 0.0;
                for (int j = 0; j < HSV_N_RIGID; j++) {
                    row += t->level_p[l][i][j] * xr[j];
                }
                acc += row * xr[i];
            }
            values[l] = acc;
        }
        c->level = hsv_select_level(values, (int)t->n_levels, c->level, t->entry_value);
        level = c->level;
        level_value = values[level];
    }
    /* v = sum_k lambda_k K_ik x_cl (eq. 14) */
    double v0 = 0.0, v1 = 0.0;
    for (int k = 0; k < HSV_N_VERTICES; k++) {
        double y0 = 0.0, y1 = 0.0;
        for (int j = 0; j < HSV_N_CL; j++) {
            y0 += t->gains[level][mode][k][0][j] * x_cl[j];
            y1 += t->gains[level][mode][k][1][j] * x_cl[j];
        }
        v0 += lam[k] * y0;
        v1 += lam[k] * y1;
    }
    /* the filter's period average and next state: [C_avg; A_d] x_u + [D_avg; B_d] v */
    const double *xu = tail + 2;
    double f_avg[2], xu_next[4];
    for (int i = 0; i < 2; i++) {
        double acc = 0.0;
        for (int j = 0; j < 4; j++) {
            acc += t->c_avg[i][j] * xu[j];
        }
        f_avg[i] = acc + t->d_avg[i][0] * v0 + t->d_avg[i][1] * v1;
    }
    for (int i = 0; i < 4; i++) {
        double acc = 0.0;
        for (int j = 0; j < 4; j++) {
            acc += t->a_d[i][j] * xu[j];
        }
        xu_next[i] = acc + t->b_d[i][0] * v0 + t->b_d[i][1] * v1;
    }
    double lyap = 0.0;
    for (int i = 0; i < HSV_N_CL; i++) {
        double row = 0.0;
        for (int j = 0; j < HSV_N_CL; j++) {
            row += t->lyap[mode][i][j] * x_cl[j];
        }
        lyap += x_cl[i] * row;
    }
    double u_phi = u_eq_phi + f_avg[0], u_de = u_eq_de + f_avg[1];
    int sat_hi0 = u_phi > t->hi[0], sat_hi1 = u_de > t->hi[1];
    int sat_lo0 = u_phi < t->lo[0], sat_lo1 = u_de < t->lo[1];
    double phi = fmin(fmax(u_phi, t->lo[0]), t->hi[0]);
    double de = fmin(fmax(u_de, t->lo[1]), t->hi[1]);
    double h = t->period_s;
    double dxe_h = (altitude_ft - h_r) * h;
    double dxe_v = (velocity_ftps - v_r) * h;
    int frozen = 0;
    if (t->anti_windup && (sat_hi0 || sat_hi1 || sat_lo0 || sat_lo1)) {
        double k0h = 0.0, k0v = 0.0, k1h = 0.0, k1v = 0.0;
        for (int k = 0; k < HSV_N_VERTICES; k++) {
            k0h += lam[k] * t->gains[level][mode][k][0][9];
            k0v += lam[k] * t->gains[level][mode][k][0][10];
            k1h += lam[k] * t->gains[level][mode][k][1][9];
            k1v += lam[k] * t->gains[level][mode][k][1][10];
        }
        double dv0 = k0h * dxe_h + k0v * dxe_v, dv1 = k1h * dxe_h + k1v * dxe_v;
        frozen = (sat_hi0 && dv0 > 0.0) || (sat_lo0 && dv0 < 0.0) || (sat_hi1 && dv1 > 0.0) || (sat_lo1 && dv1 < 0.0);
    }
    if (!frozen) {
        tail[0] += dxe_h;
        tail[1] += dxe_v;
    }
    for (int i = 0; i < 4; i++) {
        tail[2 + i] = xu_next[i];
    }
    double c_h = c->altitude.target, c_v = c->velocity.target;
    channel_advance(&c->altitude, &t->altitude, h);
    channel_advance(&c->velocity, &t->velocity, h);
    if (out != NULL) {
        out->phi = phi;
        out->delta_e_rad = de;
        out->mode = mode;
        out->mode_proposed = proposed;
        out->waiting = waiting;
        out->switches = c->switches;
        memcpy(out->weights, lam, sizeof lam);
        out->dwell_elapsed_s = t_s - c->entered_s;
        out->lyapunov = lyap;
        out->reference_altitude_ft = h_r;
        out->reference_velocity_ftps = v_r;
        out->commanded_altitude_ft = c_h;
        out->commanded_velocity_ftps = c_v;
        out->saturated_phi = sat_hi0 || sat_lo0;
        out->saturated_delta_e = sat_hi1 || sat_lo1;
        out->integrator_frozen = frozen;
        out->filter_input[0] = v0;
        out->filter_input[1] = v1;
        out->t_portion_switches = c->run_count;
        out->t_portion_elapsed_s = c->run_len_s;
        out->switch_allowed = may_switch(c, t_s);
        out->level = level;
        out->level_value = level_value;
    }
    return 0;
}
