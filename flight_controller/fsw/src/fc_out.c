/*
 * fc_out.c: what hsv-fc writes: JSON as Python's json.dumps(sort_keys=True) writes it (the caller
 * gives the keys in sorted order), the flight log (flight_controller/telemetry.py FlightLogWriter:
 * csv.writer rows of repr()s with "\r\n" line ends), and the summary (FlightControllerSummary.to_json).
 */
#define _GNU_SOURCE
#include "fc.h"

#include <errno.h>
#include <fcntl.h>
#include <inttypes.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

/* ------------------------------------------------------------------------------------------ JSON */

static void jput(fc_json *j, const char *s, size_t n) {
    if (j->len + n + 1 > j->cap) {
        n = j->len + 1 < j->cap ? j->cap - j->len - 1 : 0;
    }
    memcpy(j->buf + j->len, s, n);
    j->len += n;
    j->buf[j->len] = '\0';
}

static void jputs(fc_json *j, const char *s) { jput(j, s, strlen(s)); }

static void newline(fc_json *j) {
    if (!j->indent) {
        return;
    }
    jputs(j, "\n");
    for (int i = 0; i < j->depth * j->indent; i++) {
        jputs(j, " ");
    }
}

/* before a value or a key: the separator of the enclosing container */
static void item(fc_json *j) {
    if (j->depth == 0) {
        return;
    }
    if (!j->first[j->depth]) {
        jputs(j, j->indent ? "," : ", ");
    }
    j->first[j->depth] = 0;
    newline(j);
}

/* before a value: a value right after its key takes no separator */
static void value(fc_json *j) {
    if (j->after_key) {
        j->after_key = 0;
        return;
    }
    item(j);
}

static void put_string(fc_json *j, const char *s);

void fc_json_init(fc_json *j, char *buf, size_t cap, int indent) {
    memset(j, 0, sizeof *j);
    j->buf = buf;
    j->cap = cap;
    j->indent = indent;
    buf[0] = '\0';
}

static void open_container(fc_json *j, const char *ch) {
    value(j);
    jputs(j, ch);
    if (j->depth < 15) {
        j->depth++;
    }
    j->first[j->depth] = 1;
}

static void close_container(fc_json *j, const char *ch) {
    int empty = j->first[j->depth];
    if (j->depth > 0) {
        j->depth--;
    }
    if (!empty) {
        newline(j);
    }
    jputs(j, ch);
}

void fc_json_obj(fc_json *j) { open_container(j, "{"); }
void fc_json_arr(fc_json *j) { open_container(j, "["); }
void fc_json_end_obj(fc_json *j) { close_container(j, "}"); }
void fc_json_end_arr(fc_json *j) { close_container(j, "]"); }

void fc_json_key(fc_json *j, const char *key) {
    item(j);
    put_string(j, key);
    jputs(j, ": ");
    j->after_key = 1;
}

void fc_json_raw(fc_json *j, const char *text) {
    value(j);
    jputs(j, text);
}

void fc_json_int(fc_json *j, int64_t v) {
    char b[32];
    snprintf(b, sizeof b, "%" PRId64, v);
    fc_json_raw(j, b);
}

void fc_json_u64(fc_json *j, uint64_t v) {
    char b[32];
    snprintf(b, sizeof b, "%" PRIu64, v);
    fc_json_raw(j, b);
}

void fc_json_num(fc_json *j, double v) {
    char b[40];
    if (isnan(v)) {
        fc_json_raw(j, "NaN");
    } else if (isinf(v)) {
        fc_json_raw(j, v > 0 ? "Infinity" : "-Infinity");
    } else {
        hsv_repr_double(v, b, sizeof b);
        fc_json_raw(j, b);
    }
}

void fc_json_bool(fc_json *j, int v) { fc_json_raw(j, v ? "true" : "false"); }
void fc_json_null(fc_json *j) { fc_json_raw(j, "null"); }

void fc_json_str(fc_json *j, const char *s) {
    value(j);
    put_string(j, s);
}

/* json.dumps(ensure_ascii=True): the short escapes, \u00XX for other control bytes; the texts here are
 * ASCII (a non-ASCII byte is written as \u00XX of that byte) */
static void put_string(fc_json *j, const char *s) {
    jputs(j, "\"");
    static const char SHORT_FROM[] = "\"\\\n\r\t\b\f", SHORT_TO[] = "\"\\nrtbf";
    for (const unsigned char *p = (const unsigned char *)s; *p; p++) {
        const char *at = strchr(SHORT_FROM, *p);
        char b[8];
        if (at != NULL) {
            b[0] = '\\';
            b[1] = SHORT_TO[at - SHORT_FROM];
            jput(j, b, 2);
        } else if (*p < 0x20 || *p >= 0x7f) {
            snprintf(b, sizeof b, "\\u%04x", *p);
            jputs(j, b);
        } else {
            jput(j, (const char *)p, 1);
        }
    }
    jputs(j, "\"");
}

void fc_emit(const fc_json *j) {
    fputs(j->buf, stdout);
    fputc('\n', stdout);
    fflush(stdout);
}

/* ------------------------------------------------------------------------------------------ flight log */

static const char *const COLUMNS =
    "t_s,step,altitude_ft,velocity_ftps,alpha_rad,theta_rad,pitch_rate_radps,eta1,eta1_dot_per_s,eta2,"
    "eta2_dot_per_s,phi,delta_e_rad,reference_altitude_ft,reference_velocity_ftps,commanded_altitude_ft,"
    "commanded_velocity_ftps,lyapunov,dwell_elapsed_s,dwell_required_s,w0,w1,w2,w3,w4,w5,compute_us,mode,"
    "mode_proposed,waiting,flags,switches,deadline_misses,injection,cycle_us,t_portion_elapsed_s,"
    "t_portion_switches,switch_allowed,truth_w1_ftps,truth_w2_ftps2,truth_gust_u_ftps,truth_gust_alpha_rad";

static char log_buffer[1 << 20];

static int make_parents(const char *path) {
    char tmp[4096];
    size_t n = strlen(path);
    if (n >= sizeof tmp) {
        return -1;
    }
    memcpy(tmp, path, n + 1);
    for (size_t i = 1; i < n; i++) {
        if (tmp[i] == '/') {
            tmp[i] = '\0';
            if (mkdir(tmp, 0777) != 0 && errno != EEXIST) {
                return -1;
            }
            tmp[i] = '/';
        }
    }
    return 0;
}

int fc_log_open(fc_log *log, const char *path, char *err, size_t err_len) {
    memset(log, 0, sizeof *log);
    make_parents(path);
    log->fh = fopen(path, "w");
    if (log->fh == NULL) {
        snprintf(err, err_len, "cannot write the flight log %s: %s", path, strerror(errno));
        return -1;
    }
    setvbuf(log->fh, log_buffer, _IOFBF, sizeof log_buffer);
    fputs(COLUMNS, log->fh);
    fputs("\r\n", log->fh);
    log->flushed_s = fc_mono();
    return 0;
}

static char *put_num(char *p, double v) { return p + hsv_repr_double(v, p, 40); }

static char *put_int(char *p, int64_t v) { return p + sprintf(p, "%" PRId64, v); }

void fc_log_write(fc_log *log, const fc_sample *s) {
    if (log->fh == NULL) {
        return;
    }
    char row[2048];
    char *p = row;
    p = put_num(p, s->t_s);
    *p++ = ',';
    p = put_int(p, s->step);
    for (int i = 0; i < HSV_N_STATES; i++) {
        *p++ = ',';
        p = put_num(p, s->x[i]);
    }
    const double tail1[] = {s->phi, s->delta_e_rad, s->reference_altitude_ft, s->reference_velocity_ftps,
                            s->commanded_altitude_ft, s->commanded_velocity_ftps, s->lyapunov, s->dwell_elapsed_s,
                            s->dwell_required_s, s->w[0], s->w[1], s->w[2], s->w[3], s->w[4], s->w[5],
                            s->compute_us};
    for (size_t i = 0; i < sizeof tail1 / sizeof tail1[0]; i++) {
        *p++ = ',';
        p = put_num(p, tail1[i]);
    }
    const int64_t ints[] = {s->mode, s->mode_proposed, s->waiting, s->flags, s->switches, s->deadline_misses,
                            s->injection};
    for (size_t i = 0; i < sizeof ints / sizeof ints[0]; i++) {
        *p++ = ',';
        p = put_int(p, ints[i]);
    }
    *p++ = ',';
    p = put_num(p, s->cycle_us);
    *p++ = ',';
    p = put_num(p, s->t_portion_elapsed_s);
    *p++ = ',';
    p = put_int(p, s->t_portion_switches);
    *p++ = ',';
    p = put_int(p, s->switch_allowed);
    for (int i = 0; i < 4; i++) {
        *p++ = ',';
        p = put_num(p, s->truth[i]);
    }
    *p++ = '\r';
    *p++ = '\n';
    fwrite(row, 1, (size_t)(p - row), log->fh);
    log->rows++;
}

void fc_log_flush_every(fc_log *log, double now_s, double period_s) {
    if (log->fh != NULL && now_s - log->flushed_s >= period_s) {
        fflush(log->fh);
        log->flushed_s = now_s;
    }
}

void fc_log_close(fc_log *log) {
    if (log->fh != NULL) {
        fclose(log->fh);
        log->fh = NULL;
    }
}

/* ------------------------------------------------------------------------------------------ summary */

void fc_json_key_u64(fc_json *j, const char *key, uint64_t v) {
    fc_json_key(j, key);
    fc_json_u64(j, v);
}

void fc_json_key_int(fc_json *j, const char *key, int64_t v) {
    fc_json_key(j, key);
    fc_json_int(j, v);
}

void fc_json_key_num(fc_json *j, const char *key, double v) {
    fc_json_key(j, key);
    fc_json_num(j, v);
}

void fc_json_key_str(fc_json *j, const char *key, const char *v) {
    fc_json_key(j, key);
    fc_json_str(j, v);
}

/* keys[i]: values[i] for each i, in the order given (the caller's sorted order) */
static void key_u64s(fc_json *j, const char *const *keys, const uint64_t *values, size_t n) {
    for (size_t i = 0; i < n; i++) {
        fc_json_key_u64(j, keys[i], values[i]);
    }
}

/* key_u64s of two arrays declared alongside, checked to be of one length */
#define KEY_U64S(j, keys, values)                                                                                      \
    do {                                                                                                               \
        _Static_assert(sizeof(keys) / sizeof(keys)[0] == sizeof(values) / sizeof(values)[0], "a key for each value"); \
        key_u64s((j), (keys), (values), sizeof(values) / sizeof(values)[0]);                                           \
    } while (0)

/* interfaces.frames.IntakeCounters.as_dict() */
static void counters_json(fc_json *j, const fc_counters *c) {
    static const char *const KEYS[] = {"accepted", "bad_crc", "bad_header", "bad_payload", "bad_signature",
                                       "bytes_accepted", "bytes_discarded", "bytes_in", "garbage", "rejected",
                                       "truncated", "unknown_id"};
    const uint64_t values[] = {c->accepted, c->bad_crc, c->bad_header, c->bad_payload, c->bad_signature,
                               c->bytes_accepted, c->bytes_discarded, c->bytes_in, c->garbage,
                               fc_intake_rejected(c), c->truncated, c->unknown_id};
    fc_json_obj(j);
    KEY_U64S(j, KEYS, values);
    fc_json_end_obj(j);
}

/* interfaces.signing.SigningCounters.as_dict() */
static void signing_json(fc_json *j, const fc_sign_counters *c) {
    static const char *const KEYS[] = {"accepted_signed", "accepted_unsigned", "bad_signature", "rejected", "replay",
                                       "stale", "unsigned"};
    const uint64_t values[] = {c->accepted_signed, c->accepted_unsigned, c->bad_signature, fc_sign_rejected(c),
                               c->replay, c->stale, c->unsigned_refused};
    fc_json_obj(j);
    KEY_U64S(j, KEYS, values);
    fc_json_end_obj(j);
}

static void link_json(fc_json *j, int set, int signing, const fc_counters *frames, const fc_sign_counters *sig) {
    fc_json_obj(j);
    if (set) {
        fc_json_key(j, "frames");
        counters_json(j, frames);
        if (signing) {
            fc_json_key(j, "signing");
            signing_json(j, sig);
        }
    }
    fc_json_end_obj(j);
}

void fc_failsafe_event_json(fc_json *j, const fc_failsafe_event *e) {
    fc_json_obj(j);
    if (!e->cleared) {
        fc_json_key_num(j, "after_s", e->after_s);
    }
    fc_json_key_str(j, "event", e->cleared ? "failsafe_cleared" : "failsafe");
    fc_json_key_str(j, "kind", e->kind);
    fc_json_key_num(j, "monotonic_s", e->monotonic_s);
    fc_json_key_int(j, "step", e->step);
    fc_json_end_obj(j);
}

#define FC_COMPUTE_LINEAR_TOP_US (FC_COMPUTE_BIN_US * FC_COMPUTE_LINEAR_BINS)
#define FC_COMPUTE_LOG_RATIO 1.01

void fc_compute_add(fc_compute_hist *h, double us) {
    if (!(us >= 0.0)) { /* NaN or a clock that went back: counted as 0 */
        us = 0.0;
    }
    if (us < FC_COMPUTE_LINEAR_TOP_US) {
        h->linear[(size_t)(us / FC_COMPUTE_BIN_US)]++;
    } else {
        double k = floor(log(us / FC_COMPUTE_LINEAR_TOP_US) / log(FC_COMPUTE_LOG_RATIO));
        h->log[k < (double)(FC_COMPUTE_LOG_BINS - 1) ? (size_t)k : FC_COMPUTE_LOG_BINS - 1]++;
    }
    if (h->n == 0 || us > h->max_us) {
        h->max_us = us;
    }
    h->n++;
}

double fc_compute_at(const fc_compute_hist *h, uint64_t rank) {
    if (rank + 1 >= h->n) {
        return h->max_us;
    }
    uint64_t seen = 0;
    for (size_t b = 0; b < FC_COMPUTE_LINEAR_BINS; b++) {
        seen += h->linear[b];
        if (seen > rank) {
            return ((double)b + 0.5) * FC_COMPUTE_BIN_US;
        }
    }
    for (size_t b = 0; b < FC_COMPUTE_LOG_BINS; b++) {
        seen += h->log[b];
        if (seen > rank) {
            double mid = FC_COMPUTE_LINEAR_TOP_US * pow(FC_COMPUTE_LOG_RATIO, (double)b + 0.5);
            return mid < h->max_us ? mid : h->max_us;
        }
    }
    return h->max_us;
}

void fc_summary_json(fc_json *j, fc_summary *s, const char *method) {
    fc_json_obj(j);
    static const char *const COMMANDS[] = {"commands_accepted", "commands_refused", "commands_sent",
                                           "commands_unauthenticated", "commands_unsupported"};
    const uint64_t commands[] = {s->commands_accepted, s->commands_refused, s->commands_sent,
                                 s->commands_unauthenticated, s->commands_unsupported};
    KEY_U64S(j, COMMANDS, commands);
    fc_json_key(j, "compute_us");
    fc_json_obj(j);
    static const char *const PERCENTILES[] = {"max", "p50", "p99"};
    /* the rank of interfaces/percentiles.py: k = round(q (n - 1)), ties to even */
    uint64_t n = s->compute.n, last = n > 0 ? n - 1 : 0;
    uint64_t i50 = (uint64_t)nearbyint(0.5 * (double)last);
    uint64_t i99 = (uint64_t)nearbyint(0.99 * (double)last);
    i99 = i99 < last ? i99 : last;
    const double percentiles[] = {s->compute.max_us, fc_compute_at(&s->compute, i50),
                                  fc_compute_at(&s->compute, i99)};
    for (size_t i = 0; i < 3; i++) {
        fc_json_key(j, PERCENTILES[i]);
        if (n > 0) {
            fc_json_num(j, percentiles[i]);
        } else {
            fc_json_null(j);
        }
    }
    fc_json_end_obj(j);
    fc_json_key_u64(j, "deadline_misses", s->deadline_misses);
    fc_json_key_str(j, "end_reason", s->end_reason);
    fc_json_key(j, "failsafe_events");
    fc_json_arr(j);
    for (size_t i = 0; i < s->n_events; i++) {
        fc_failsafe_event_json(j, &s->events[i]);
    }
    fc_json_end_arr(j);
    fc_json_key(j, "final_state");
    fc_json_arr(j);
    if (s->have_final_state) {
        for (int i = 0; i < HSV_N_STATES; i++) {
            fc_json_num(j, s->final_state[i]);
        }
    }
    fc_json_end_arr(j);
    fc_json_key_u64(j, "gcs_losses", s->gcs_losses);
    fc_json_key_u64(j, "gs_clients", s->gs_clients);
    fc_json_key(j, "gs_link");
    link_json(j, s->gs_link_set, s->gs_link_signing, &s->gs_frames, &s->gs_signing);
    static const char *const GS_TO_LOG[] = {"gs_telemetry_dropped", "gs_telemetry_sent", "held_steps",
                                            "injections_accepted", "injections_applied", "injections_refused",
                                            "log_rows"};
    const uint64_t gs_to_log[] = {s->gs_telemetry_dropped, s->gs_telemetry_sent, s->held_steps,
                                  s->injections_accepted, s->injections_applied, s->injections_refused, s->steps};
    KEY_U64S(j, GS_TO_LOG, gs_to_log);
    if (method != NULL) {
        fc_json_key_str(j, "method", method);
    }
    fc_json_key(j, "plant_link");
    link_json(j, s->plant_link_set, s->plant_link_signing, &s->plant_frames, &s->plant_signing);
    if (method != NULL) {
        fc_json_key_str(j, "process", "fc");
    }
    static const char *const TAIL[] = {"resumes", "state_losses", "states_received", "states_rejected",
                                       "steps", "switches", "telemetry_dropped", "telemetry_failed_puts",
                                       "telemetry_published", "telemetry_puts"};
    const uint64_t tail[] = {s->resumes, s->state_losses, s->states_received, s->states_rejected,
                             s->steps, s->switches, s->telemetry_dropped, s->telemetry_failed_puts,
                             s->telemetry_published, s->telemetry_puts};
    KEY_U64S(j, TAIL, tail);
    fc_json_end_obj(j);
}

static char summary_text[1 << 20];

int fc_write_summary_file(const char *path, fc_summary *s, const char *method) {
    if (path == NULL || path[0] == '\0') {
        return 0;
    }
    fc_json j;
    fc_json_init(&j, summary_text, sizeof summary_text, 2);
    fc_summary_json(&j, s, method);
    make_parents(path);
    char tmp[4200];
    const char *slash = strrchr(path, '/');
    if (slash != NULL) {
        snprintf(tmp, sizeof tmp, "%.*s/.%s.%ld.tmp", (int)(slash - path), path, slash + 1, (long)getpid());
    } else {
        snprintf(tmp, sizeof tmp, ".%s.%ld.tmp", path, (long)getpid());
    }
    FILE *fh = fopen(tmp, "w");
    if (fh == NULL) {
        fprintf(stderr, "hsv fc: cannot write the summary %s: %s\n", path, strerror(errno));
        return -1;
    }
    fputs(j.buf, fh);
    fputc('\n', fh);
    if (fclose(fh) != 0 || rename(tmp, path) != 0) {
        fprintf(stderr, "hsv fc: cannot write the summary %s: %s\n", path, strerror(errno));
        unlink(tmp);
        return -1;
    }
    return 0;
}
