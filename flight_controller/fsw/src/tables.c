/*
 * tables.c: read and check the start-up tables written by `hsv fsw export` (hsv/fsw/export.py holds
 * the writer and the authoritative layout). Little-endian; a header of fixed size, then the payload
 * of doubles in the order of hsv_tables; the payload's FNV-1a 64 checksum in the header.
 */
#include "hsv_fsw.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define HEADER_BYTES 124u
static const char MAGIC[8] = {'H', 'S', 'V', 'F', 'S', 'W', 'T', '\0'};

static uint32_t get_u32(const unsigned char *p) {
    return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) | ((uint32_t)p[3] << 24);
}

static uint64_t get_u64(const unsigned char *p) {
    return (uint64_t)get_u32(p) | ((uint64_t)get_u32(p + 4) << 32);
}

static double get_f64(const unsigned char *p) {
    uint64_t bits = get_u64(p);
    double d;
    memcpy(&d, &bits, sizeof d);
    return d;
}

static uint64_t fnv1a64(const unsigned char *p, size_t n) {
    uint64_t h = 1469598103934665603ull;
    for (size_t i = 0; i < n; i++) {
        h ^= p[i];
        h *= 1099511628211ull;
    }
    return h;
}

typedef struct {
    const unsigned char *p;
    size_t left;
    int bad;
} reader;

static void take(reader *r, double *dst, size_t n) {
    for (size_t i = 0; i < n; i++) {
        if (r->left < 8) {
            r->bad = 1;
            return;
        }
        double v = get_f64(r->p);
        if (!isfinite(v)) {
            r->bad = 2;
            return;
        }
        dst[i] = v;
        r->p += 8;
        r->left -= 8;
    }
}

static int fail(char *err, size_t err_len, int code, const char *what) {
    if (err != NULL && err_len > 0) {
        snprintf(err, err_len, "%s", what);
    }
    return code;
}

static size_t payload_doubles(uint32_t m, uint32_t l) {
    return 1 + 4 + 36 + 29 + 4 + 9u * m + 2 + 18 + 1 + (size_t)l * m * HSV_N_VERTICES * 2 * HSV_N_CL +
           (size_t)l * HSV_N_RIGID * HSV_N_RIGID + (size_t)m * HSV_N_VERTICES * HSV_N_FF * HSV_N_FF +
           (size_t)m * HSV_N_CL * HSV_N_CL;
}

int hsv_tables_parse(const unsigned char *buf, size_t len, hsv_tables *t, char *err, size_t err_len) {
    if (buf == NULL || t == NULL) {
        return fail(err, err_len, -1, "no buffer");
    }
    if (len >= sizeof MAGIC && memcmp(buf, MAGIC, sizeof MAGIC) != 0) {
        return fail(err, err_len, -2, "not an hsv fsw table file (magic)");
    }
    if (len < HEADER_BYTES) {
        return fail(err, err_len, -2, "header truncated");
    }
    uint32_t version = get_u32(buf + 8);
    if (version != HSV_TABLES_VERSION) {
        char what[96];
        snprintf(what, sizeof what, "table version %u, this build reads %u", (unsigned)version,
                 (unsigned)HSV_TABLES_VERSION);
        return fail(err, err_len, -3, what);
    }
    memset(t, 0, sizeof *t);
    t->n_modes = get_u32(buf + 12);
    t->n_levels = get_u32(buf + 16);
    t->rule = get_u32(buf + 20);
    t->q_max = get_u32(buf + 24);
    t->initial_dwell_satisfied = get_u32(buf + 28);
    t->anti_windup = get_u32(buf + 32);
    t->feedforward = get_u32(buf + 36);
    t->prefilter_kind = get_u32(buf + 40);
    memcpy(t->artifact_sha256, buf + 44, 64);
    t->artifact_sha256[64] = '\0';
    uint64_t n_doubles = get_u64(buf + 108);
    uint64_t checksum = get_u64(buf + 116);
    if (t->n_modes < 1 || t->n_modes > HSV_MAX_MODES || t->n_levels < 1 || t->n_levels > HSV_MAX_LEVELS) {
        return fail(err, err_len, -4, "modes or levels out of range");
    }
    if (t->rule > HSV_RULE_NONE || t->prefilter_kind > HSV_PF_RATE || t->initial_dwell_satisfied > 1 ||
        t->anti_windup > 1 || t->feedforward > 1) {
        return fail(err, err_len, -4, "a flag out of range");
    }
    if (n_doubles != payload_doubles(t->n_modes, t->n_levels) || len != HEADER_BYTES + 8u * n_doubles) {
        return fail(err, err_len, -5, "payload size does not match the header (truncated or corrupt)");
    }
    if (fnv1a64(buf + HEADER_BYTES, len - HEADER_BYTES) != checksum) {
        return fail(err, err_len, -6, "payload checksum mismatch (corrupt file)");
    }
    reader r = {buf + HEADER_BYTES, len - HEADER_BYTES, 0};
    uint32_t m = t->n_modes;
    take(&r, &t->period_s, 1);
    take(&r, t->lo, 2);
    take(&r, t->hi, 2);
    take(&r, &t->a_d[0][0], 16);
    take(&r, &t->b_d[0][0], 8);
    take(&r, &t->c_avg[0][0], 8);
    take(&r, &t->d_avg[0][0], 4);
    take(&r, t->trim_norm, 4);
    take(&r, &t->trim_coef[0][0], 25);
    take(&r, t->envelope, 4);
    for (uint32_t i = 0; i < m; i++) {
        take(&r, t->domain[i], 4);
        take(&r, t->core[i], 4);
    }
    take(&r, t->tau_s, m);
    take(&r, &t->persistence_s, 1);
    take(&r, &t->time_tol_s, 1);
    hsv_channel_tables *ch[2] = {&t->altitude, &t->velocity};
    for (int c = 0; c < 2; c++) {
        take(&r, &ch[c]->rate_up, 1);
        take(&r, &ch[c]->rate_down, 1);
        take(&r, &ch[c]->accel_max, 1);
        take(&r, ch[c]->ad, 4);
        take(&r, ch[c]->bd, 2);
    }
    take(&r, &t->entry_value, 1);
    for (uint32_t l = 0; l < t->n_levels; l++) {
        for (uint32_t i = 0; i < m; i++) {
            take(&r, &t->gains[l][i][0][0][0], HSV_N_VERTICES * 2 * HSV_N_CL);
        }
    }
    for (uint32_t l = 0; l < t->n_levels; l++) {
        take(&r, &t->level_p[l][0][0], HSV_N_RIGID * HSV_N_RIGID);
    }
    for (uint32_t i = 0; i < m; i++) {
        take(&r, &t->ff[i][0][0][0], HSV_N_VERTICES * HSV_N_FF * HSV_N_FF);
    }
    for (uint32_t i = 0; i < m; i++) {
        take(&r, &t->lyap[i][0][0], HSV_N_CL * HSV_N_CL);
    }
    if (r.bad != 0 || r.left != 0) {
        return fail(err, err_len, -7, r.bad == 2 ? "a table entry is not finite" : "payload layout mismatch");
    }
    if (!(t->period_s > 0.0) || !(t->entry_value > 0.0 && t->entry_value <= 1.0)) {
        return fail(err, err_len, -8, "control period or entry value out of range");
    }
    for (uint32_t i = 0; i < m; i++) {
        if (!(t->domain[i][1] > t->domain[i][0] && t->domain[i][3] > t->domain[i][2] &&
              t->core[i][1] > t->core[i][0] && t->core[i][3] > t->core[i][2])) {
            return fail(err, err_len, -8, "an empty polytope or core box");
        }
    }
    return 0;
}

int hsv_tables_load(const char *path, hsv_tables *t, char *err, size_t err_len) {
    FILE *f = fopen(path, "rb");
    if (f == NULL) {
        return fail(err, err_len, -10, "cannot open the table file");
    }
    if (fseek(f, 0, SEEK_END) != 0) {
        fclose(f);
        return fail(err, err_len, -10, "cannot read the table file");
    }
    long size = ftell(f);
    if (size <= 0 || size > 64L * 1024 * 1024 || fseek(f, 0, SEEK_SET) != 0) {
        fclose(f);
        return fail(err, err_len, -10, "table file empty or too large");
    }
    unsigned char *buf = malloc((size_t)size); /* start-up only: the control loop never allocates */
    if (buf == NULL) {
        fclose(f);
        return fail(err, err_len, -10, "out of memory");
    }
    size_t got = fread(buf, 1, (size_t)size, f);
    fclose(f);
    int rc = got == (size_t)size ? hsv_tables_parse(buf, (size_t)size, t, err, err_len)
                                 : fail(err, err_len, -10, "short read of the table file");
    free(buf);
    return rc;
}
