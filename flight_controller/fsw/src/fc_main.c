/*
 * fc_main.c: hsv-fc, the flight-controller process in C: a drop-in for `hsv fc` on the wire
 * (flight_controller/process.py is the specification; plant_link.py, injector.py, step_record.py,
 * failsafe.py and interfaces/injection.py the rest).
 *
 * Plant link: MAVLink 2 over TCP to the plant (or a serial line, --plant-serial, raw termios), HEARTBEAT
 * hello; per HSV_VEHICLE_STATE of step k the law's step and HSV_ACTUATOR_COMMAND of step k, after the
 * HSV_INJECTION messages due at k. INITIAL resets the law (and warms it), FINAL ends the flight, RESUME
 * re-joins a running plant without a jump (hsv_ctrl_bumpless_reset). A state whose time is not
 * step x period ends the flight; a non-finite one is answered with the last safe command (failsafe);
 * a silent stream engages the state-lost failsafe; in real time a plant silent for HSV_PLANT_TMO ends
 * the flight. Ground stations: fc_gs.c. Output: the JSON lines of `hsv fc`, the flight log, the summary.
 *
 * Started by `hsv fc --impl c` (hsv/fsw/launch.py), which validates the options, exports the tables
 * from the artifact and execs this program with explicit options (no environment is read here).
 */
#define _GNU_SOURCE
#include "fc.h"

#include <errno.h>
#include <fcntl.h>
#include <getopt.h>
#include <math.h>
#include <netdb.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <poll.h>
#include <sched.h>
#include <signal.h>
#include <stdarg.h>
#include <stdlib.h>
#include <string.h>
#include <sys/file.h>
#include <sys/prctl.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <termios.h>
#include <unistd.h>

#define PI 3.14159265358979323846
#define INJECT_GUST 1
#define INJECT_KICK 2
#define INJECT_ACTUATOR 4
#define INJECT_LINK_DROP 8

static fc_process process;
fc_process *FC = &process;

/* ------------------------------------------------------------------------------------------ failsafe */

static void failsafe_event(const char *kind, int cleared, double now, double after_s) {
    fc_summary *s = &FC->summary;
    fc_failsafe_event e = {kind, cleared, now, after_s, FC->last_step};
    if (s->n_events < FC_MAX_FAILSAFE_EVENTS) {
        s->events[s->n_events++] = e;
    } else {
        s->events_dropped++;
    }
    char buf[512];
    fc_json j;
    fc_json_init(&j, buf, sizeof buf, 0);
    fc_failsafe_event_json(&j, &e);
    fc_emit(&j);
}

void fc_failsafe_engage(unsigned bit, const char *kind, double now, double after_s, const char *text) {
    FC->failsafe_bits |= bit;
    failsafe_event(kind, 0, now, after_s);
    fc_gs_statustext(bit != FC_FAILSAFE_GCS_LOST ? 2 : 4, "%s", text);
}

void fc_failsafe_clear(unsigned bit, const char *kind, double now, const char *text) {
    if (!(FC->failsafe_bits & bit)) {
        return;
    }
    FC->failsafe_bits &= ~bit;
    failsafe_event(kind, 1, now, 0.0);
    fc_gs_statustext(5, "%s", text);
}

static void command_text(char *out, size_t n) {
    if (!FC->have_last_command) {
        snprintf(out, n, "(none yet: the plant holds its trim command)");
    } else {
        snprintf(out, n, "phi=%.4f delta_e=%.5f rad", FC->last_command[0], FC->last_command[1]);
    }
}

/* ------------------------------------------------------------------------------------------ injections */

static double radians(double deg) { return deg * (PI / 180.0); }
static double degrees(double rad) { return rad * (180.0 / PI); }

static int bounded(const char *name, double value, double limit, const char *unit, char *why, size_t n) {
    if (fabs(value) > limit) {
        snprintf(why, n, "%s %g %s is beyond +-%g %s", name, value, unit, limit, unit);
        return -1;
    }
    return 0;
}

/* _duration_steps and the check after it: a positive duration of no whole step is refused */
static int duration_steps(double duration_s, double period_s, int64_t *steps, char *why, size_t n) {
    if (duration_s < 0) {
        snprintf(why, n, "duration %g s is negative", duration_s);
        return -1;
    }
    *steps = (int64_t)nearbyint(duration_s / period_s);
    if (duration_s > 0 && *steps == 0) {
        snprintf(why, n, "duration %g s is shorter than half a control period", duration_s);
        return -1;
    }
    return 0;
}

/* interfaces.injection.injection_from_command */
static int injection_from_command(uint16_t command, const double p[7], int64_t next_step, double period_s,
                                  fc_injection *inj, char *why, size_t n) {
    for (int i = 0; i < 7; i++) {
        if (!isfinite(p[i])) {
            snprintf(why, n, "a parameter is not finite");
            return -1;
        }
    }
    double at_s = p[6];
    int64_t start;
    if (at_s < 0) {
        start = next_step;
    } else {
        double q = at_s / period_s;
        if (q > 9.0e15) {
            q = 9.0e15;
        }
        start = (int64_t)nearbyint(q);
        if (start < next_step) {
            snprintf(why, n, "start t = %g s is past (the next control step is t = %g s)", at_s,
                     (double)next_step * period_s);
            return -1;
        }
    }
    memset(inj, 0, sizeof *inj);
    inj->start_step = start;
    int64_t steps = 0;
    switch (command) {
    case 52100:
        if (bounded("gust alpha", p[0], 5.0, "deg", why, n) || bounded("gust airspeed", p[1], 1000.0, "ft/s", why, n)) {
            return -1;
        }
        if (p[0] == 0 && p[1] == 0) {
            snprintf(why, n, "a gust needs an alpha or an airspeed");
            return -1;
        }
        if (duration_steps(p[2], period_s, &steps, why, n)) {
            return -1;
        }
        inj->kind = INJECT_GUST;
        inj->n_steps = steps;
        inj->values[0] = p[1];
        inj->values[1] = radians(p[0]);
        return 0;
    case 52101:
        if (bounded("altitude kick", p[0], 10000.0, "ft", why, n) ||
            bounded("velocity kick", p[1], 1000.0, "ft/s", why, n) || bounded("alpha kick", p[2], 5.0, "deg", why, n) ||
            bounded("pitch-rate kick", p[3], 20.0, "deg/s", why, n)) {
            return -1;
        }
        if (p[0] == 0 && p[1] == 0 && p[2] == 0 && p[3] == 0) {
            snprintf(why, n, "a kick needs a non-zero H, V, alpha or Q");
            return -1;
        }
        inj->kind = INJECT_KICK;
        inj->n_steps = 1;
        inj->values[0] = p[0];
        inj->values[1] = p[1];
        inj->values[2] = radians(p[2]);
        inj->values[3] = radians(p[3]);
        return 0;
    case 52102: {
        double channel = nearbyint(p[0]), mode = nearbyint(p[1]), effectiveness = p[2];
        if (!(channel == 1 || channel == 2 || channel == 3) || channel != p[0]) {
            snprintf(why, n, "actuator channel %g is not 1 (phi), 2 (delta_e) or 3 (both)", p[0]);
            return -1;
        }
        if (!(mode == 0 || mode == 1) || mode != p[1]) {
            snprintf(why, n, "actuator fault mode %g is not 0 (stuck) or 1 (effectiveness)", p[1]);
            return -1;
        }
        if (mode == 1 && !(0.0 <= effectiveness && effectiveness <= 1.0)) {
            snprintf(why, n, "effectiveness %g is outside [0, 1]", effectiveness);
            return -1;
        }
        if (duration_steps(p[3], period_s, &steps, why, n)) {
            return -1;
        }
        inj->kind = INJECT_ACTUATOR;
        inj->n_steps = steps;
        inj->values[0] = channel;
        inj->values[1] = mode;
        inj->values[2] = mode == 1 ? effectiveness : 1.0;
        return 0;
    }
    default: {
        double periods = nearbyint(p[0]);
        if (periods != p[0] || !(1 <= periods && periods <= 100000)) {
            snprintf(why, n, "link drop of %g periods: a whole number in [1, 100000] needed", p[0]);
            return -1;
        }
        inj->kind = INJECT_LINK_DROP;
        inj->n_steps = (int64_t)periods;
        return 0;
    }
    }
}

/* Injection.describe */
static void describe(const fc_injection *inj, double period_s, char *out, size_t n) {
    char lasting[64], at[96], what[200];
    const double *v = inj->values;
    if (inj->n_steps == 0) {
        snprintf(lasting, sizeof lasting, "for the rest of the flight");
    } else {
        snprintf(lasting, sizeof lasting, "for %lld steps", (long long)inj->n_steps);
    }
    snprintf(at, sizeof at, "at step %lld (t = %g s)", (long long)inj->start_step, (double)inj->start_step * period_s);
    if (inj->kind == INJECT_GUST) {
        snprintf(what, sizeof what, "gust u = %g ft/s, alpha = %g deg", v[0], degrees(v[1]));
    } else if (inj->kind == INJECT_KICK) {
        snprintf(what, sizeof what, "kick dH = %g ft, dV = %g ft/s, dalpha = %g deg, dQ = %g deg/s", v[0], v[1],
                 degrees(v[2]), degrees(v[3]));
        snprintf(lasting, sizeof lasting, "once");
    } else if (inj->kind == INJECT_ACTUATOR) {
        int channel = (int)v[0];
        const char *chan = channel == 1 ? "phi" : (channel == 2 ? "delta_e" : "phi and delta_e");
        if ((int)v[1] == 0) {
            snprintf(what, sizeof what, "%s stuck", chan);
        } else {
            snprintf(what, sizeof what, "%s effectiveness %g", chan, v[2]);
        }
    } else {
        snprintf(what, sizeof what, "plant link dropped");
    }
    snprintf(out, n, "inject %s %s %s", what, at, lasting);
}

int fc_inject(uint16_t command, const float params[7], char *text, size_t text_len) {
    fc_plant *pl = &FC->plant;
    double p[7];
    for (int i = 0; i < 7; i++) {
        p[i] = (double)params[i];
    }
    fc_injection inj;
    if (injection_from_command(command, p, FC->last_step + 1, FC->cfg.control_period_s, &inj, text, text_len) != 0) {
        return -1;
    }
    if (pl->n_pending >= FC_MAX_PENDING_INJECTIONS) {
        snprintf(text, text_len, "%d injections already queued", FC_MAX_PENDING_INJECTIONS);
        return -1;
    }
    /* sorted by start step, stable (list.sort) */
    size_t at = pl->n_pending;
    while (at > 0 && pl->pending[at - 1].start_step > inj.start_step) {
        at--;
    }
    memmove(&pl->pending[at + 1], &pl->pending[at], (pl->n_pending - at) * sizeof inj);
    pl->pending[at] = inj;
    pl->n_pending++;
    describe(&inj, FC->cfg.control_period_s, text, text_len);
    return 0;
}

static int injection_active(const fc_injection *inj, int64_t step) {
    return step >= inj->start_step && (inj->n_steps == 0 || step < inj->start_step + inj->n_steps);
}

static int injection_ended(const fc_injection *inj, int64_t step) {
    return inj->n_steps > 0 && step >= inj->start_step + inj->n_steps;
}

/* InjectionRelay.due: the queued injections to forward with the command of step (a late one starts now) */
static size_t injections_due(int64_t step, fc_injection *out, size_t cap) {
    fc_plant *pl = &FC->plant;
    size_t n = 0;
    while (pl->n_pending > 0 && pl->pending[0].start_step <= step && n < cap) {
        fc_injection inj = pl->pending[0];
        memmove(&pl->pending[0], &pl->pending[1], (pl->n_pending - 1) * sizeof inj);
        pl->n_pending--;
        if (inj.start_step < step) {
            inj.start_step = step;
        }
        out[n++] = inj;
    }
    size_t kept = 0;
    for (size_t i = 0; i < pl->n_forwarded; i++) {
        if (!injection_ended(&pl->forwarded[i], step)) {
            pl->forwarded[kept++] = pl->forwarded[i];
        }
    }
    pl->n_forwarded = kept;
    for (size_t i = 0; i < n; i++) {
        if (pl->n_forwarded == FC_MAX_FORWARDED_INJECTIONS) { /* the oldest permanent one makes room */
            memmove(&pl->forwarded[0], &pl->forwarded[1], (pl->n_forwarded - 1) * sizeof out[0]);
            pl->n_forwarded--;
        }
        pl->forwarded[pl->n_forwarded++] = out[i];
    }
    pl->sent += n;
    return n;
}

static int injection_bits(int64_t step) {
    int bits = 0;
    for (size_t i = 0; i < FC->plant.n_forwarded; i++) {
        if (injection_active(&FC->plant.forwarded[i], step)) {
            bits |= FC->plant.forwarded[i].kind;
        }
    }
    return bits;
}

/* ------------------------------------------------------------------------------------------ plant link */

/* write everything (blocking semantics on a non-blocking descriptor); 0 on a closed or reset link */
static int write_all(int fd, int serial, const uint8_t *p, size_t n) {
    double stuck_since = -1.0;
    while (n > 0) {
        ssize_t w = serial ? write(fd, p, n) : send(fd, p, n, MSG_NOSIGNAL);
        if (w > 0) {
            p += w;
            n -= (size_t)w;
            stuck_since = -1.0;
            continue;
        }
        if (w < 0 && (errno == EAGAIN || errno == EWOULDBLOCK || errno == EINTR)) {
            double now = fc_mono();
            if (stuck_since < 0) {
                stuck_since = now;
            } else if (serial && now - stuck_since > 5.0) {
                return 0; /* a line that takes no byte for 5 s (SerialPort's write timeout) */
            }
            struct pollfd pfd = {fd, POLLOUT, 0};
            if (fc_poll(&pfd, 1, 1.0) < 0 && errno == EINTR && fc_stop_signal) {
                return 0;
            }
            continue;
        }
        return 0;
    }
    return 1;
}

/* MavlinkStream.send_or_close: a reset link is marked closed, never raised */
static int plant_send(mavlink_message_t *msg) {
    fc_plant *pl = &FC->plant;
    if (!pl->attached || pl->closed) {
        return 0;
    }
    uint8_t buf[MAVLINK_MAX_PACKET_LEN];
    uint16_t n = fc_to_bytes(msg, buf);
    if (!write_all(pl->fd, pl->serial, buf, n)) {
        pl->closed = 1;
        return 0;
    }
    return 1;
}

static void plant_tick(void) {
    if (FC->plant.guard.enabled) {
        fc_guard_tick(&FC->plant.guard);
    }
}

static void plant_heartbeat(mavlink_message_t *msg) {
    plant_tick();
    fc_heartbeat(&FC->plant.tx, msg);
}

/* PlantLink.answer: the injections starting at this step, then the command */
static int plant_answer(const mavlink_hsv_vehicle_state_t *st, double phi, double de, double compute_us, int mode,
                        int flags) {
    fc_plant *pl = &FC->plant;
    double period_s = FC->cfg.control_period_s;
    if (pl->n_pending > 0) {
        fc_injection due[FC_MAX_PENDING_INJECTIONS];
        size_t n = injections_due((int64_t)st->step, due, FC_MAX_PENDING_INJECTIONS);
        for (size_t i = 0; i < n; i++) {
            mavlink_message_t msg;
            plant_tick();
            mavlink_msg_hsv_injection_pack_status(
                FC_SYSTEM_ID, FC_COMPONENT_ID, &pl->tx, &msg,
                (uint64_t)nearbyint((double)due[i].start_step * period_s * 1e6), (uint32_t)due[i].start_step,
                (uint32_t)due[i].n_steps, due[i].values, (uint16_t)(pl->sent % 65536), (uint8_t)due[i].kind);
            plant_send(&msg);
            FC->summary.injections_applied++;
            char text[300];
            describe(&due[i], period_s, text, sizeof text);
            fc_gs_statustext(5, "%s", text);
        }
    }
    mavlink_message_t msg;
    plant_tick();
    float cu = compute_us > 3.4e38 ? 3.4e38f : (float)compute_us;
    mavlink_msg_hsv_actuator_command_pack_status(FC_SYSTEM_ID, FC_COMPONENT_ID, &pl->tx, &msg, st->time_usec, st->step,
                                                 phi, de, cu, (uint8_t)mode, (uint8_t)flags);
    return plant_send(&msg);
}

static double dwell_required(int mode) { return hsv_ctrl_dwell_required(&FC->ctrl, mode); }

static void sample_truth(fc_sample *s, const mavlink_hsv_vehicle_state_t *st) {
    s->truth[0] = (double)st->truth_w1_ftps;
    s->truth[1] = (double)st->truth_w2_ftps2;
    s->truth[2] = (double)st->truth_gust_u_ftps;
    s->truth[3] = (double)st->truth_gust_alpha_rad;
}

/* StepRecord.answered */
static void record_answered(const mavlink_hsv_vehicle_state_t *st, const double x[HSV_N_STATES], const hsv_output *out,
                            double compute_us, int sat, int injection) {
    fc_summary *s = &FC->summary;
    s->commands_sent++;
    s->steps++;
    fc_compute_add(&s->compute, compute_us);
    s->switches = (uint64_t)out->switches;
    fc_sample *r = &FC->last;
    r->t_s = st->t_s;
    r->step = st->step;
    memcpy(r->x, x, sizeof r->x);
    r->phi = out->phi;
    r->delta_e_rad = out->delta_e_rad;
    r->reference_altitude_ft = out->reference_altitude_ft;
    r->reference_velocity_ftps = out->reference_velocity_ftps;
    r->commanded_altitude_ft = out->commanded_altitude_ft;
    r->commanded_velocity_ftps = out->commanded_velocity_ftps;
    r->lyapunov = out->lyapunov;
    r->dwell_elapsed_s = out->dwell_elapsed_s;
    r->dwell_required_s = dwell_required(out->mode);
    memcpy(r->w, out->weights, sizeof r->w);
    r->compute_us = compute_us;
    r->mode = out->mode + 1;
    r->mode_proposed = out->mode_proposed + 1;
    r->waiting = out->waiting ? 1 : 0;
    r->flags = sat | (out->integrator_frozen ? 4 : 0);
    r->switches = out->switches;
    r->deadline_misses = st->deadline_misses;
    r->injection = injection;
    r->cycle_us = FC->cycle_us;
    r->t_portion_elapsed_s = out->t_portion_elapsed_s;
    r->t_portion_switches = out->t_portion_switches;
    r->switch_allowed = out->switch_allowed ? 1 : 0;
    sample_truth(r, st);
    FC->have_last = 1;
    if (FC->have_log) {
        fc_log_write(&FC->log, r);
    }
    fc_gs_telemetry(&FC->gs, r);
}

/* StepRecord.held: a held row repeats the last state with this state's time, command and counters */
static void record_held(const mavlink_hsv_vehicle_state_t *st, double phi, double de, double compute_us,
                        int injection) {
    fc_summary *s = &FC->summary;
    s->commands_sent++;
    s->steps++;
    s->held_steps++;
    if (!FC->have_last) {
        return;
    }
    fc_sample *r = &FC->last;
    r->t_s = st->t_s;
    r->step = st->step;
    r->phi = phi;
    r->delta_e_rad = de;
    r->compute_us = compute_us;
    r->deadline_misses = st->deadline_misses;
    r->cycle_us = FC->cycle_us;
    r->injection = injection;
    sample_truth(r, st);
    if (FC->have_log) {
        fc_log_write(&FC->log, r);
    }
}

static void hold_step(const mavlink_hsv_vehicle_state_t *st, double t0) {
    if (!FC->have_last_command) {
        return;
    }
    double phi = FC->last_command[0], de = FC->last_command[1];
    double compute_us = (fc_perf() - t0) * 1e6;
    int mode = FC->have_last ? (int)FC->last.mode : 1;
    if (!plant_answer(st, phi, de, compute_us, mode, 0)) {
        return;
    }
    record_held(st, phi, de, compute_us, injection_bits((int64_t)st->step));
}

static void emit_linked(double t_s, int64_t resumed_at) {
    char buf[256];
    fc_json j;
    fc_json_init(&j, buf, sizeof buf, 0);
    fc_json_obj(&j);
    fc_json_key_str(&j, "event", "linked");
    fc_json_key(&j, "lockstep");
    fc_json_bool(&j, FC->lockstep);
    if (resumed_at >= 0) {
        fc_json_key_int(&j, "resumed_at_step", resumed_at);
    }
    fc_json_key_num(&j, "t_s", t_s);
    fc_json_end_obj(&j);
    fc_emit(&j);
}

static void resume(const mavlink_hsv_vehicle_state_t *st, const double x[HSV_N_STATES]) {
    for (int i = 0; i < HSV_N_STATES; i++) {
        if (!isfinite(x[i])) {
            fc_gs_statustext(0, "cannot resume at step %u: non-finite plant state", st->step);
            snprintf(FC->summary.end_reason, sizeof FC->summary.end_reason,
                     "controller failure: non-finite state at resume");
            FC->done = 1;
            return;
        }
    }
    int have = FC->have_pending_resume;
    if (hsv_ctrl_bumpless_reset(&FC->ctrl, st->t_s, x, have ? FC->pending_resume : NULL) != 0) {
        fc_gs_statustext(0, "cannot resume at step %u: non-finite plant state", st->step);
        snprintf(FC->summary.end_reason, sizeof FC->summary.end_reason,
                 "controller failure: non-finite state at resume");
        FC->done = 1;
        return;
    }
    FC->have_last_command = have;
    if (have) {
        FC->last_command[0] = FC->pending_resume[0];
        FC->last_command[1] = FC->pending_resume[1];
    }
    FC->linked = 1;
    FC->summary.resumes++;
    emit_linked(st->t_s, (int64_t)st->step);
    char cmd[120];
    command_text(cmd, sizeof cmd);
    fc_gs_statustext(5, "re-joined the plant at step %u, command continues from %s; reference = current (H, V)",
                     st->step, cmd);
}

static void on_state(const mavlink_message_t *msg) {
    double t0 = fc_perf();
    FC->cycle_us = FC->have_state_perf ? (t0 - FC->state_perf_s) * 1e6 : 0.0;
    FC->state_perf_s = t0;
    FC->have_state_perf = 1;
    mavlink_hsv_vehicle_state_t st;
    mavlink_msg_hsv_vehicle_state_decode(msg, &st);
    double x[HSV_N_STATES] = {st.altitude_ft, st.velocity_ftps, st.alpha_rad, st.theta_rad, st.pitch_rate_radps,
                              st.eta1, st.eta1_dot_per_s, st.eta2, st.eta2_dot_per_s};
    fc_summary *s = &FC->summary;
    s->states_received++;
    s->deadline_misses = st.deadline_misses;
    int flags = st.flags;
    FC->lockstep = (flags & FC_STATE_FLAG_LOCKSTEP) != 0;
    double now = fc_mono();
    char text[300];
    if (FC->failsafe_bits & FC_FAILSAFE_STATE_LOST) {
        snprintf(text, sizeof text, "state stream back at step %u: resuming (integrator and filter kept)", st.step);
        fc_failsafe_clear(FC_FAILSAFE_STATE_LOST, "state_lost", now, text);
    }
    if ((flags & FC_STATE_FLAG_RESUME) && !FC->linked) {
        resume(&st, x);
        if (FC->done) {
            return;
        }
    }
    if (flags & FC_STATE_FLAG_INITIAL) {
        /* one throw-away step warms the law's code paths, the reset restores its initial state */
        hsv_output warm;
        if (hsv_ctrl_reset(&FC->ctrl, st.t_s, x, NULL) != 0 || hsv_ctrl_step(&FC->ctrl, st.t_s, x, &warm) != 0) {
            fc_gs_statustext(0, "non-finite initial plant state: cannot reset the controller");
            snprintf(s->end_reason, sizeof s->end_reason, "controller failure: non-finite initial state");
            FC->done = 1;
            return;
        }
        hsv_ctrl_reset(&FC->ctrl, st.t_s, x, NULL);
        FC->have_last_command = 1;
        FC->last_command[0] = warm.phi;
        FC->last_command[1] = warm.delta_e_rad;
        FC->linked = 1;
        emit_linked(st.t_s, -1);
        fc_gs_statustext(6, "plant linked, controller reset");
        return;
    }
    if (flags & FC_STATE_FLAG_FINAL) {
        memcpy(s->final_state, x, sizeof x);
        s->have_final_state = 1;
        snprintf(s->end_reason, sizeof s->end_reason, "flight complete");
        FC->done = 1;
        return;
    }
    FC->flying = 1;
    FC->last_step = st.step;
    double period = FC->cfg.control_period_s;
    double expected = (double)st.step * period;
    if (fabs(st.t_s - expected) > 1e-6 * (expected > 1.0 ? expected : 1.0)) { /* NaN: the finiteness test's */
        char t_text[40], p_text[40];
        hsv_repr_double(st.t_s, t_text, sizeof t_text);
        hsv_repr_double(period, p_text, sizeof p_text);
        fc_gs_statustext(0, "state time %s s at step %u does not match the control period %s s", t_text, st.step,
                         p_text);
        snprintf(s->end_reason, sizeof s->end_reason, "controller failure: state time does not match the control period");
        FC->done = 1;
        return;
    }
    int finite = isfinite(st.t_s);
    for (int i = 0; i < HSV_N_STATES; i++) {
        finite = finite && isfinite(x[i]);
    }
    char cmd[120];
    if (!finite) {
        /* a corrupt state never reaches the law: the last safe command holds for this step */
        s->states_rejected++;
        if (!(FC->failsafe_bits & FC_FAILSAFE_STATE_REJECTED)) {
            command_text(cmd, sizeof cmd);
            snprintf(text, sizeof text, "non-finite plant state at step %u: holding last command %s", st.step, cmd);
            fc_failsafe_engage(FC_FAILSAFE_STATE_REJECTED, "state_rejected", now, 0.0, text);
        }
        hold_step(&st, t0);
        return;
    }
    if (FC->failsafe_bits & FC_FAILSAFE_STATE_REJECTED) { /* the text only when there is one to say */
        snprintf(text, sizeof text, "plant state finite again at step %u", st.step);
        fc_failsafe_clear(FC_FAILSAFE_STATE_REJECTED, "state_rejected", now, text);
    }
    hsv_output out;
    int rc = hsv_ctrl_step(&FC->ctrl, st.t_s, x, &out);
    if (rc != 0 || !isfinite(out.phi) || !isfinite(out.delta_e_rad)) { /* never: the law gives none */
        s->states_rejected++;
        command_text(cmd, sizeof cmd);
        snprintf(text, sizeof text, "non-finite command at step %u: holding last command %s", st.step, cmd);
        fc_failsafe_engage(FC_FAILSAFE_STATE_REJECTED, "command_nonfinite", now, 0.0, text);
        hold_step(&st, t0);
        return;
    }
    FC->have_last_command = 1;
    FC->last_command[0] = out.phi;
    FC->last_command[1] = out.delta_e_rad;
    int sat = (out.saturated_phi ? 1 : 0) | (out.saturated_delta_e ? 2 : 0);
    double compute_us = (fc_perf() - t0) * 1e6;
    if (!plant_answer(&st, out.phi, out.delta_e_rad, compute_us, out.mode + 1, sat)) {
        return;
    }
    record_answered(&st, x, &out, compute_us, sat, injection_bits((int64_t)st.step));
}

static void plant_message(void *ctx, const mavlink_message_t *msg, int authenticated) {
    (void)ctx;
    (void)authenticated;
    if (FC->done) {
        return; /* _on_plant_messages returns at the end of the flight */
    }
    if (msg->msgid == MAVLINK_MSG_ID_HSV_VEHICLE_STATE) {
        FC->last_state_s = fc_mono();
        on_state(msg);
    } else if (msg->msgid == MAVLINK_MSG_ID_HSV_ACTUATOR_COMMAND) {
        /* the plant's last applied command, sent before a RESUME state (restart) */
        mavlink_hsv_actuator_command_t c;
        mavlink_msg_hsv_actuator_command_decode(msg, &c);
        FC->have_pending_resume = 1;
        FC->pending_resume[0] = c.phi;
        FC->pending_resume[1] = c.delta_e_rad;
    }
}

enum { READ_NONE = 0, READ_DATA = 1, READ_CLOSED = 2 };

static int plant_read_once(uint8_t *buf, size_t cap, size_t *n) {
    fc_plant *pl = &FC->plant;
    ssize_t r = pl->serial ? read(pl->fd, buf, cap) : recv(pl->fd, buf, cap, MSG_DONTWAIT);
    if (r > 0) {
        *n = (size_t)r;
        return READ_DATA;
    }
    if (r < 0 && (errno == EAGAIN || errno == EWOULDBLOCK || errno == EINTR)) {
        return READ_NONE;
    }
    return READ_CLOSED;
}

static uint8_t plant_rx[FC_PLANT_READ_BYTES];

/* link.receive / link._take: what the link holds now through the intake; the end flushes it */
static void plant_take(int kind, size_t n) {
    fc_plant *pl = &FC->plant;
    if (kind == READ_DATA) {
        fc_intake_feed(&pl->intake, plant_rx, n, plant_message, NULL);
    } else if (kind == READ_CLOSED) {
        pl->closed = 1;
        fc_intake_flush(&pl->intake, plant_message, NULL);
    }
}

static void plant_read(void) {
    size_t n = 0;
    int kind = plant_read_once(plant_rx, sizeof plant_rx, &n);
    plant_take(kind, n);
}

/* link.spin_receive: poll for up to spin_s; 0 when nothing came */
static int plant_spin(double spin_s) {
    fc_plant *pl = &FC->plant;
    if (pl->intake.len > 0) {
        return 0;
    }
    double end = fc_perf() + spin_s;
    for (;;) {
        size_t n = 0;
        int kind = plant_read_once(plant_rx, sizeof plant_rx, &n);
        if (kind != READ_NONE) {
            plant_take(kind, n);
            return 1;
        }
        if (fc_perf() >= end) {
            return 0;
        }
        sched_yield();
    }
}

static int plant_closed(void) {
    if (!FC->plant.closed) {
        return 0;
    }
    FC->plant.up = 0;
    if (FC->summary.end_reason[0] == '\0') {
        snprintf(FC->summary.end_reason, sizeof FC->summary.end_reason, "plant disconnected");
    }
    FC->done = 1;
    return 1;
}

/* ------------------------------------------------------------------------------------------ the loop */

static void dispatch_gs(struct pollfd *fds, size_t from, size_t n, const int *slot) {
    fc_gs *gs = &FC->gs;
    for (size_t i = from; i < n; i++) {
        if (!fds[i].revents) {
            continue;
        }
        if (slot[i] < 0) {
            fc_gs_accept(gs);
        } else if (fc_gs_station_pollable(&gs->stations[slot[i]])) {
            fc_gs_readable(gs, &gs->stations[slot[i]]);
        }
        if (FC->done) {
            return;
        }
    }
}

/* the ground-station descriptors after index from: the listening socket (slot -1), then the stations */
static size_t gs_fds(struct pollfd *fds, int *slot, size_t from) {
    fc_gs *gs = &FC->gs;
    size_t n = from;
    if (gs->listen_fd >= 0) {
        fds[n].fd = gs->listen_fd;
        fds[n].events = POLLIN;
        fds[n].revents = 0;
        slot[n++] = -1;
    }
    for (int i = 0; i < FC_MAX_STATIONS; i++) {
        if (fc_gs_station_pollable(&gs->stations[i])) {
            fds[n].fd = gs->stations[i].fd;
            fds[n].events = POLLIN;
            fds[n].revents = 0;
            slot[n++] = i;
        }
    }
    return n;
}

static void periodic(double now) {
    mavlink_message_t hb;
    if (fc_gs_periodic(&FC->gs, now, NULL) && FC->plant.up) {
        plant_heartbeat(&hb);
        plant_send(&hb);
    }
    if (FC->have_log) {
        fc_log_flush_every(&FC->log, now, 1.0);
    }
    FC->next_periodic_s = FC->gs.next_due_s;
}

static double state_timeout_s(void) {
    return FC->lockstep ? FC->cfg.lockstep_state_timeout_s
                        : (double)FC->cfg.state_timeout_periods * FC->cfg.control_period_s;
}

/* _serve_gs_for: the ground stations served while the plant is not there yet */
static void serve_gs_for(double duration_s) {
    double end = fc_mono() + duration_s;
    struct pollfd fds[FC_MAX_STATIONS + 2];
    int slot[FC_MAX_STATIONS + 2];
    while (!fc_stop_signal) {
        double remaining = end - fc_mono();
        if (remaining <= 0) {
            return;
        }
        size_t n = gs_fds(fds, slot, 0);
        if (fc_poll(fds, n, remaining) > 0) {
            dispatch_gs(fds, 0, n, slot);
        }
        periodic(fc_mono());
    }
}

static int set_baud(struct termios *tio, int baud) {
    static const struct {
        int baud;
        speed_t speed;
    } table[] = {{9600, B9600},       {19200, B19200},     {38400, B38400},     {57600, B57600},
                 {115200, B115200},   {230400, B230400},   {460800, B460800},   {500000, B500000},
                 {576000, B576000},   {921600, B921600},   {1000000, B1000000}, {1152000, B1152000},
                 {1500000, B1500000}, {2000000, B2000000}, {2500000, B2500000}, {3000000, B3000000},
                 {3500000, B3500000}, {4000000, B4000000}};
    for (size_t i = 0; i < sizeof table / sizeof table[0]; i++) {
        if (table[i].baud == baud) {
            cfsetispeed(tio, table[i].speed);
            cfsetospeed(tio, table[i].speed);
            return 0;
        }
    }
    return -1;
}

static int baud_supported(int baud) {
    struct termios tio;
    memset(&tio, 0, sizeof tio);
    return set_baud(&tio, baud) == 0;
}

/* the serial device in raw mode (8N1, no flow control, no echo), non-blocking; -1 with errno */
static int open_serial(const char *dev, int baud, char *err, size_t err_len) {
    int fd = open(dev, O_RDWR | O_NOCTTY | O_NONBLOCK | O_CLOEXEC);
    if (fd < 0) {
        snprintf(err, err_len, "%s", strerror(errno));
        return -1;
    }
    struct termios tio;
    if (tcgetattr(fd, &tio) != 0) {
        snprintf(err, err_len, "not a serial line (%s)", strerror(errno));
        close(fd);
        return -1;
    }
    if (flock(fd, LOCK_EX | LOCK_NB) != 0) { /* exclusive, as pyserial's exclusive=True */
        snprintf(err, err_len, "in use by another process (%s)", strerror(errno));
        close(fd);
        return -1;
    }
    cfmakeraw(&tio);
    tio.c_cflag |= CLOCAL | CREAD;
    tio.c_cflag &= ~(tcflag_t)CSTOPB;
    tio.c_cflag &= ~(tcflag_t)CRTSCTS;
    tio.c_iflag &= ~(tcflag_t)(IXON | IXOFF | IXANY);
    tio.c_cc[VMIN] = 1; /* with O_NONBLOCK an empty read is EAGAIN, never a 0 that would read as the end */
    tio.c_cc[VTIME] = 0;
    if (set_baud(&tio, baud) != 0 || tcsetattr(fd, TCSANOW, &tio) != 0) {
        snprintf(err, err_len, "cannot set %d baud raw mode (%s)", baud, strerror(errno));
        close(fd);
        return -1;
    }
    tcflush(fd, TCIFLUSH); /* what the line held before the flight is not the plant's */
    return fd;
}

/* a TCP connection to host:port within timeout_s; -1 with the reason */
static int tcp_connect(const char *host, int port, double timeout_s, char *err, size_t err_len) {
    struct addrinfo hints, *res = NULL;
    memset(&hints, 0, sizeof hints);
    hints.ai_family = AF_UNSPEC;
    hints.ai_socktype = SOCK_STREAM;
    char portbuf[16];
    snprintf(portbuf, sizeof portbuf, "%d", port);
    int rc = getaddrinfo(host, portbuf, &hints, &res);
    if (rc != 0 || res == NULL) {
        snprintf(err, err_len, "%s", gai_strerror(rc));
        return -1;
    }
    int fd = -1;
    for (struct addrinfo *a = res; a != NULL && fd < 0; a = a->ai_next) {
        fd = socket(a->ai_family, SOCK_STREAM | SOCK_NONBLOCK | SOCK_CLOEXEC, 0);
        if (fd < 0) {
            continue;
        }
        if (connect(fd, a->ai_addr, a->ai_addrlen) != 0) {
            if (errno != EINPROGRESS) {
                snprintf(err, err_len, "%s", strerror(errno));
                close(fd);
                fd = -1;
                continue;
            }
            struct pollfd pfd = {fd, POLLOUT, 0};
            int soerr = 0;
            socklen_t len = sizeof soerr;
            if (fc_poll(&pfd, 1, timeout_s) <= 0 || getsockopt(fd, SOL_SOCKET, SO_ERROR, &soerr, &len) != 0 ||
                soerr != 0) {
                snprintf(err, err_len, "%s", soerr ? strerror(soerr) : "timed out");
                close(fd);
                fd = -1;
                continue;
            }
        }
    }
    freeaddrinfo(res);
    if (fd >= 0) {
        int one = 1;
        setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
    }
    return fd;
}

/* connect_plant: retry for the connect timeout (serving the ground stations), sign, say hello */
static int connect_plant(char *err, size_t err_len) {
    const fc_config *cfg = &FC->cfg;
    double deadline = fc_mono() + cfg->connect_timeout_s;
    char why[256] = "";
    int fd;
    for (;;) {
        if (fc_stop_signal) {
            return -2;
        }
        fd = cfg->plant_serial != NULL ? open_serial(cfg->plant_serial, cfg->baud, why, sizeof why)
                                       : tcp_connect(cfg->plant_host, cfg->plant_port, 1.0, why, sizeof why);
        if (fd >= 0) {
            break;
        }
        if (fc_mono() > deadline) {
            if (cfg->plant_serial != NULL) {
                snprintf(err, err_len, "plant serial line %s not usable within %g s: %s", cfg->plant_serial,
                         cfg->connect_timeout_s, why);
            } else {
                snprintf(err, err_len, "plant at %s:%d not reachable within %g s", cfg->plant_host, cfg->plant_port,
                         cfg->connect_timeout_s);
            }
            return -1;
        }
        serve_gs_for(0.05);
    }
    fc_plant *pl = &FC->plant;
    pl->fd = fd;
    pl->serial = cfg->plant_serial != NULL;
    if (cfg->have_plant_signing_key) {
        fc_guard_init(&pl->guard, cfg->plant_signing_key, FC_POLICY_STRICT, FC_PLANT_LINK_ID, 1);
        pl->tx.signing = &pl->guard.signing;
        pl->tx.signing_streams = &pl->guard.streams;
    }
    fc_intake_init(&pl->intake, pl->inbuf, sizeof pl->inbuf, &pl->counters, pl->guard.enabled ? &pl->guard : NULL);
    pl->attached = 1;
    pl->up = 1;
    mavlink_message_t hb;
    plant_heartbeat(&hb);
    plant_send(&hb);
    return 0;
}

static void loop(void) {
    const fc_config *cfg = &FC->cfg;
    fc_plant *pl = &FC->plant;
    struct pollfd fds[FC_MAX_STATIONS + 3];
    int slot[FC_MAX_STATIONS + 3];
    FC->last_state_s = fc_mono();
    while (!FC->done) {
        if (fc_stop_signal) {
            FC->interrupted = 1;
            return;
        }
        double now = fc_mono();
        double wait_s = FC->next_periodic_s - now;
        wait_s = wait_s > 0.1 ? 0.1 : (wait_s < 0.0 ? 0.0 : wait_s);
        if (FC->flying && !(FC->failsafe_bits & FC_FAILSAFE_STATE_LOST)) {
            double left = FC->last_state_s + state_timeout_s() - now;
            left = left < 0.0 ? 0.0 : left;
            wait_s = left < wait_s ? left : wait_s;
        }
        if (pl->intake.len > 0) {
            wait_s = wait_s < FC_IDLE_FLUSH_S ? wait_s : FC_IDLE_FLUSH_S;
        } else if (FC->flying && FC->lockstep && cfg->spin_s > 0) {
            if (plant_spin(wait_s < cfg->spin_s ? wait_s : cfg->spin_s)) {
                /* the state came while spinning: answer it, then look again */
                if (FC->done || plant_closed()) {
                    return;
                }
                periodic(fc_mono());
                continue;
            }
        }
        fds[0].fd = pl->fd;
        fds[0].events = POLLIN;
        fds[0].revents = 0;
        size_t n = gs_fds(fds, slot, 1);
        int ready = fc_poll(fds, n, wait_s);
        if (ready < 0 && errno == EINTR) {
            continue;
        }
        if (ready == 0 && pl->intake.len > 0) {
            /* the plant link went idle with a partial frame held back: release it */
            fc_intake_flush(&pl->intake, plant_message, NULL);
            if (FC->done) {
                return;
            }
        }
        if (ready > 0) {
            if (fds[0].revents) { /* the plant's state first: a station's burst must not delay the command */
                plant_read();
                if (FC->done) {
                    return;
                }
                if (plant_closed()) {
                    return;
                }
            }
            dispatch_gs(fds, 1, n, slot);
            if (FC->done) {
                return;
            }
        }
        now = fc_mono();
        periodic(now);
        double silent_s = now - FC->last_state_s;
        double timeout_s = state_timeout_s();
        if (FC->flying && !(FC->failsafe_bits & FC_FAILSAFE_STATE_LOST) && silent_s > timeout_s) {
            char cmd[120], text[300];
            command_text(cmd, sizeof cmd);
            snprintf(text, sizeof text, "state stream lost (%.3f s): holding last command %s, controller state frozen",
                     silent_s, cmd);
            fc_failsafe_engage(FC_FAILSAFE_STATE_LOST, "state_lost", now, silent_s, text);
            FC->summary.state_losses++;
        }
        if (FC->flying && !FC->lockstep && silent_s > fc_param_value(&FC->gs, "HSV_PLANT_TMO")) {
            fc_gs_statustext(2, "plant link lost: no state for %.1f s", silent_s);
            snprintf(FC->summary.end_reason, sizeof FC->summary.end_reason, "plant timeout");
            return;
        }
    }
}

/* ------------------------------------------------------------------------------------------ real time */

static pid_t spinner = -1;

static void enter_realtime(void) {
    const fc_config *cfg = &FC->cfg;
    if (cfg->cpu >= 0) {
        cpu_set_t set;
        CPU_ZERO(&set);
        CPU_SET(cfg->cpu, &set);
        if (sched_setaffinity(0, sizeof set, &set) != 0) {
            fprintf(stderr, "hsv fc: CPU %d refused ([Errno %d] %s); running on any CPU\n", cfg->cpu, errno,
                    strerror(errno));
        }
    }
    if (cfg->rt_priority > 0) {
        struct sched_param sp;
        memset(&sp, 0, sizeof sp);
        sp.sched_priority = cfg->rt_priority;
        if (sched_setscheduler(0, SCHED_FIFO, &sp) != 0) {
            fprintf(stderr, "hsv fc: real-time priority %d refused ([Errno %d] %s); running at normal priority\n",
                    cfg->rt_priority, errno, strerror(errno));
        }
    }
    if (cfg->keep_cpu_awake && cfg->cpu >= 0) {
        /* interfaces.realtime.keep_cpu_awake: a SCHED_IDLE busy loop on the loop's CPU, dying with us */
        pid_t parent = getpid();
        pid_t pid = fork();
        if (pid == 0) {
            prctl(PR_SET_PDEATHSIG, SIGKILL);
            if (getppid() != parent) {
                _exit(0);
            }
            sigset_t none;
            sigemptyset(&none);
            sigprocmask(SIG_SETMASK, &none, NULL);
            signal(SIGTERM, SIG_DFL);
            signal(SIGINT, SIG_DFL);
            struct sched_param sp;
            memset(&sp, 0, sizeof sp);
            sched_setscheduler(0, SCHED_IDLE, &sp);
            for (;;) {
                __asm__ volatile("" ::: "memory");
            }
        }
        spinner = pid;
    }
}

static void stop_spinner(void) {
    if (spinner > 0) {
        kill(spinner, SIGTERM);
        waitpid(spinner, NULL, 0);
        spinner = -1;
    }
}

/* ------------------------------------------------------------------------------------------ start-up */

static void on_signal(int sig) {
    (void)sig;
    fc_stop_signal = 1;
}

static int usage_error(const char *fmt, ...) __attribute__((format(printf, 1, 2)));
static int usage_error(const char *fmt, ...) {
    va_list ap;
    va_start(ap, fmt);
    fprintf(stderr, "hsv fc: error: ");
    vfprintf(stderr, fmt, ap);
    fprintf(stderr, "\n");
    va_end(ap);
    return 2;
}

/* interfaces.signing.load_key: a private regular file of exactly 32 bytes */
static int load_key(const char *path, uint8_t key[32]) {
    int fd = open(path, O_RDONLY | O_CLOEXEC);
    if (fd < 0) {
        return usage_error("%s: cannot open signing key: %s", path, strerror(errno));
    }
    struct stat st;
    int rc = 0;
    if (fstat(fd, &st) != 0 || !S_ISREG(st.st_mode)) {
        rc = usage_error("%s: signing key is not a regular file", path);
    } else if (st.st_mode & 077) {
        rc = usage_error("%s: signing key mode %04o lets group/others access it; run chmod 600 %s", path,
                         (unsigned)(st.st_mode & 07777), path);
    } else if (st.st_size != 32) {
        rc = usage_error("%s: signing key size is %lld bytes, expected 32 (write one with hsv keygen --out PATH)", path,
                         (long long)st.st_size);
    } else if (read(fd, key, 32) != 32) {
        rc = usage_error("%s: signing key changed while being read", path);
    }
    close(fd);
    return rc;
}

static int parse_double(const char *flag, const char *text, double *out) {
    char *end = NULL;
    errno = 0;
    double v = strtod(text, &end);
    if (end == text || *end != '\0' || errno != 0) {
        return usage_error("argument %s: invalid float value: '%s'", flag, text);
    }
    *out = v;
    return 0;
}

static int parse_int(const char *flag, const char *text, int *out) {
    char *end = NULL;
    errno = 0;
    long v = strtol(text, &end, 10);
    if (end == text || *end != '\0' || errno != 0 || v < -2147483647L || v > 2147483647L) {
        return usage_error("argument %s: invalid int value: '%s'", flag, text);
    }
    *out = (int)v;
    return 0;
}

static const char *USAGE =
    "usage: hsv-fc --tables FILE [--unlink-tables] [--plant-host H] [--plant-port N | --plant-serial DEVICE --baud N]\n"
    "              [--gs-host H] [--gs-port N] [--connect-timeout S] [--plant-timeout S] [--gcs-timeout S]\n"
    "              [--lockstep-state-timeout S] [--state-timeout-periods N] [--signing-key PATH]\n"
    "              [--plant-signing-key PATH] [--rt-priority N] [--cpu N] [--keep-cpu-awake] [--spin-us US]\n"
    "              [--start-lat DEG] [--start-lon DEG] [--start-heading DEG] [--log PATH] [--summary PATH]\n"
    "The C flight controller (usually started by `hsv fc --impl c`, which exports the tables from a gains\n"
    "artifact and passes every option explicitly). JSON event lines on stdout, as `hsv fc`.\n";

static int parse_args(int argc, char **argv, fc_config *cfg) {
    enum {
        O_TABLES = 256, O_UNLINK, O_PHOST, O_PPORT, O_SERIAL, O_BAUD, O_GHOST, O_GPORT, O_CONNECT, O_PTMO, O_GTMO,
        O_LTMO, O_STP, O_KEY, O_PKEY, O_RTP, O_CPU, O_AWAKE, O_SPIN, O_LAT, O_LON, O_HDG, O_LOG, O_SUMMARY, O_HELP
    };
    static const struct option opts[] = {
        {"tables", required_argument, NULL, O_TABLES},
        {"unlink-tables", no_argument, NULL, O_UNLINK},
        {"plant-host", required_argument, NULL, O_PHOST},
        {"plant-port", required_argument, NULL, O_PPORT},
        {"plant-serial", required_argument, NULL, O_SERIAL},
        {"baud", required_argument, NULL, O_BAUD},
        {"gs-host", required_argument, NULL, O_GHOST},
        {"gs-port", required_argument, NULL, O_GPORT},
        {"connect-timeout", required_argument, NULL, O_CONNECT},
        {"plant-timeout", required_argument, NULL, O_PTMO},
        {"gcs-timeout", required_argument, NULL, O_GTMO},
        {"lockstep-state-timeout", required_argument, NULL, O_LTMO},
        {"state-timeout-periods", required_argument, NULL, O_STP},
        {"signing-key", required_argument, NULL, O_KEY},
        {"plant-signing-key", required_argument, NULL, O_PKEY},
        {"rt-priority", required_argument, NULL, O_RTP},
        {"cpu", required_argument, NULL, O_CPU},
        {"keep-cpu-awake", no_argument, NULL, O_AWAKE},
        {"spin-us", required_argument, NULL, O_SPIN},
        {"start-lat", required_argument, NULL, O_LAT},
        {"start-lon", required_argument, NULL, O_LON},
        {"start-heading", required_argument, NULL, O_HDG},
        {"log", required_argument, NULL, O_LOG},
        {"summary", required_argument, NULL, O_SUMMARY},
        {"help", no_argument, NULL, O_HELP},
        {NULL, 0, NULL, 0},
    };
    double spin_us = 1000.0;
    int c, rc = 0;
    opterr = 0;
    while (rc == 0 && (c = getopt_long(argc, argv, "", opts, NULL)) != -1) {
        switch (c) {
        case O_TABLES: cfg->tables_path = optarg; break;
        case O_UNLINK: cfg->unlink_tables = 1; break;
        case O_PHOST: cfg->plant_host = optarg; break;
        case O_PPORT: rc = parse_int("--plant-port", optarg, &cfg->plant_port); break;
        case O_SERIAL: cfg->plant_serial = optarg[0] ? optarg : NULL; break;
        case O_BAUD: rc = parse_int("--baud", optarg, &cfg->baud); break;
        case O_GHOST: cfg->gs_host = optarg; break;
        case O_GPORT: rc = parse_int("--gs-port", optarg, &cfg->gs_port); break;
        case O_CONNECT: rc = parse_double("--connect-timeout", optarg, &cfg->connect_timeout_s); break;
        case O_PTMO: rc = parse_double("--plant-timeout", optarg, &cfg->plant_timeout_s); break;
        case O_GTMO: rc = parse_double("--gcs-timeout", optarg, &cfg->gcs_timeout_s); break;
        case O_LTMO: rc = parse_double("--lockstep-state-timeout", optarg, &cfg->lockstep_state_timeout_s); break;
        case O_STP: rc = parse_int("--state-timeout-periods", optarg, &cfg->state_timeout_periods); break;
        case O_KEY: cfg->signing_key_path = optarg[0] ? optarg : NULL; break;
        case O_PKEY: cfg->plant_signing_key_path = optarg[0] ? optarg : NULL; break;
        case O_RTP: rc = parse_int("--rt-priority", optarg, &cfg->rt_priority); break;
        case O_CPU: rc = optarg[0] ? parse_int("--cpu", optarg, &cfg->cpu) : (cfg->cpu = -1, 0); break;
        case O_AWAKE: cfg->keep_cpu_awake = 1; break;
        case O_SPIN: rc = parse_double("--spin-us", optarg, &spin_us); break;
        case O_LAT: rc = parse_double("--start-lat", optarg, &cfg->start_lat); break;
        case O_LON: rc = parse_double("--start-lon", optarg, &cfg->start_lon); break;
        case O_HDG: rc = parse_double("--start-heading", optarg, &cfg->start_heading); break;
        case O_LOG: cfg->log_path = optarg[0] ? optarg : NULL; break;
        case O_SUMMARY: cfg->summary_path = optarg[0] ? optarg : NULL; break;
        case O_HELP: fputs(USAGE, stdout); exit(0);
        default:
            fputs(USAGE, stderr);
            return usage_error("unrecognized or incomplete option: %s", argv[optind - 1]);
        }
    }
    if (rc != 0) {
        return rc;
    }
    if (optind < argc) {
        return usage_error("unrecognized arguments: %s", argv[optind]);
    }
    if (cfg->tables_path == NULL) {
        return usage_error("--tables FILE is required (hsv fsw export --artifact A --out FILE writes one)");
    }
    if (!(spin_us >= 0 && spin_us < 1e6)) {
        return usage_error("--spin-us must be in [0, 1e6), got %g", spin_us);
    }
    cfg->spin_s = spin_us * 1e-6;
    if (cfg->state_timeout_periods < 1) {
        return usage_error("--state-timeout-periods must be at least 1, got %d", cfg->state_timeout_periods);
    }
    const struct {
        const char *flag;
        double v, lo, hi;
    } ranges[] = {{"--start-lat", cfg->start_lat, -90, 90},
                  {"--start-lon", cfg->start_lon, -180, 180},
                  {"--start-heading", cfg->start_heading, 0, 360}};
    for (size_t i = 0; i < 3; i++) {
        if (!(ranges[i].lo <= ranges[i].v && ranges[i].v <= ranges[i].hi)) {
            return usage_error("%s must be in [%g, %g] deg, got %g", ranges[i].flag, ranges[i].lo, ranges[i].hi,
                               ranges[i].v);
        }
    }
    const struct {
        const char *flag;
        double v;
    } positive[] = {{"--lockstep-state-timeout", cfg->lockstep_state_timeout_s},
                    {"--gcs-timeout", cfg->gcs_timeout_s},
                    {"--plant-timeout", cfg->plant_timeout_s}};
    for (size_t i = 0; i < 3; i++) {
        if (!(positive[i].v > 0)) {
            return usage_error("%s must be positive, got %g", positive[i].flag, positive[i].v);
        }
    }
    if (cfg->keep_cpu_awake && cfg->cpu < 0) {
        return usage_error("--keep-cpu-awake needs --cpu (the CPU to keep awake)");
    }
    if (cfg->plant_serial != NULL && !baud_supported(cfg->baud)) {
        return usage_error("--baud %d is not a serial line speed this build knows (9600 ... 4000000)", cfg->baud);
    }
    if (cfg->signing_key_path != NULL && (rc = load_key(cfg->signing_key_path, cfg->signing_key)) != 0) {
        return rc;
    }
    cfg->have_signing_key = cfg->signing_key_path != NULL;
    if (cfg->plant_signing_key_path != NULL && (rc = load_key(cfg->plant_signing_key_path, cfg->plant_signing_key))) {
        return rc;
    }
    cfg->have_plant_signing_key = cfg->plant_signing_key_path != NULL;
    return 0;
}

static void emit_done(void) {
    static char buf[1 << 20];
    fc_json j;
    fc_json_init(&j, buf, sizeof buf, 0);
    fc_json_obj(&j);
    fc_json_key_str(&j, "event", "done");
    fc_json_key(&j, "summary");
    fc_summary_json(&j, &FC->summary, NULL);
    fc_json_end_obj(&j);
    fc_emit(&j);
}

/* FlightControllerProcess._shutdown */
static void shutdown_flight(void) {
    stop_spinner();
    if (FC->have_log) {
        fc_log_close(&FC->log);
    }
    fc_gs_flush_pending(&FC->gs);
    fc_gs_link_report(&FC->gs);
    fc_plant *pl = &FC->plant;
    if (pl->attached) {
        FC->summary.plant_link_set = 1;
        FC->summary.plant_frames = pl->counters;
        FC->summary.plant_link_signing = pl->guard.enabled;
        FC->summary.plant_signing = pl->guard.counters;
    }
    fc_gs_close(&FC->gs);
    if (pl->attached && pl->fd >= 0) {
        close(pl->fd);
        pl->fd = -1;
        pl->closed = 1;
    }
    emit_done();
}

static const char *method_of(uint32_t rule) {
    switch (rule) {
    case HSV_RULE_PDT: return "pdt";
    case HSV_RULE_MPDT: return "mpdt";
    case HSV_RULE_ARBITRARY: return "arbitrary";
    default: return "lpv";
    }
}

int main(int argc, char **argv) {
    fc_config *cfg = &FC->cfg;
    cfg->plant_host = "127.0.0.1";
    cfg->plant_port = 4560;
    cfg->baud = 921600;
    cfg->gs_host = "127.0.0.1";
    cfg->gs_port = 5760;
    cfg->connect_timeout_s = 600.0;
    cfg->plant_timeout_s = 5.0;
    cfg->gcs_timeout_s = 5.0;
    cfg->lockstep_state_timeout_s = 2.0;
    cfg->state_timeout_periods = 10;
    cfg->heartbeat_period_s = 1.0;
    cfg->gs_stream_hz = 10.0;
    cfg->cpu = -1;
    cfg->start_lat = 34.0;
    cfg->start_lon = -119.2;
    cfg->start_heading = 270.0;
    int rc = parse_args(argc, argv, cfg);
    if (rc != 0) {
        return rc;
    }
    char err[512];
    rc = hsv_tables_load(cfg->tables_path, &FC->tables, err, sizeof err);
    if (cfg->unlink_tables) {
        unlink(cfg->tables_path);
    }
    if (rc != 0) {
        return usage_error("%s: start-up tables refused: %s", cfg->tables_path, err);
    }
    cfg->control_period_s = FC->tables.period_s;
    FC->method = method_of(FC->tables.rule);
    hsv_ctrl_init(&FC->ctrl, &FC->tables);
    FC->last_step = -1;
    fc_summary *s = &FC->summary;
    /* SIGINT and SIGTERM end the flight like Ctrl-C does `hsv fc`: delivered only inside ppoll (fc_poll) */
    sigset_t block;
    sigemptyset(&block);
    sigaddset(&block, SIGINT);
    sigaddset(&block, SIGTERM);
    sigprocmask(SIG_BLOCK, &block, NULL);
    struct sigaction sa;
    memset(&sa, 0, sizeof sa);
    sa.sa_handler = on_signal;
    sigaction(SIGINT, &sa, NULL);
    sigaction(SIGTERM, &sa, NULL);
    signal(SIGPIPE, SIG_IGN);

    fc_gs_init(&FC->gs);
    FC->plant.fd = -1;
    if (fc_gs_listen(&FC->gs, err, sizeof err) < 0) {
        fprintf(stderr, "hsv fc: %s\n", err);
        return 1;
    }
    if (cfg->log_path != NULL) {
        if (fc_log_open(&FC->log, cfg->log_path, err, sizeof err) != 0) {
            fprintf(stderr, "hsv fc: %s\n", err);
            return 1;
        }
        FC->have_log = 1;
    }
    {
        char buf[128];
        fc_json j;
        fc_json_init(&j, buf, sizeof buf, 0);
        fc_json_obj(&j);
        fc_json_key_str(&j, "event", "ready");
        fc_json_key_int(&j, "gs_port", FC->gs.port);
        fc_json_key(&j, "zenoh");
        fc_json_bool(&j, 0);
        fc_json_end_obj(&j);
        fc_emit(&j);
    }
    int connected = connect_plant(err, sizeof err);
    if (connected == 0) {
        enter_realtime();
        loop();
    }
    if (fc_stop_signal) {
        FC->interrupted = 1;
        if (s->end_reason[0] == '\0') { /* before shutdown_flight: the done line says so too */
            snprintf(s->end_reason, sizeof s->end_reason, "interrupted");
        }
    }
    shutdown_flight();
    int status;
    if (connected == -1) {
        fprintf(stderr, "hsv fc: %s\n", err);
        status = 1;
    } else if (FC->interrupted) {
        status = 130;
    } else {
        status = strcmp(s->end_reason, "flight complete") == 0 || strcmp(s->end_reason, "plant disconnected") == 0 ? 0
                                                                                                                  : 1;
    }
    fc_write_summary_file(cfg->summary_path, s, FC->method);
    return status;
}
