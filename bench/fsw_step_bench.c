/* The C flight software's control step timed alone (bench/bench_fsw.py compiles and runs this).
 *
 *   fsw_step_bench TABLES STATES H0_FT V0_FT H_REF_FT V_REF_FT
 *
 * TABLES is a file of `hsv fsw export`; STATES holds rows of 10 doubles (t_s and the 9 plant states, native
 * byte order) that the Python controller was flown on. The controller is reset at the first state with
 * the reference (H0, V0), given the reference (H_REF, V_REF) as a ground station would, and stepped on
 * every row; each hsv_ctrl_step is timed with CLOCK_MONOTONIC. Prints one JSON object: the step count,
 * p50 / p99 / max / mean in microseconds (the first 100 steps left out, as the Python figures), and the
 * sum of the commands, which bench_fsw.py compares with the Python controller's on the same states. */
#define _POSIX_C_SOURCE 199309L
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "hsv_fsw.h"

static unsigned char *read_file(const char *path, size_t *len) {
    FILE *f = fopen(path, "rb");
    if (f == NULL) {
        return NULL;
    }
    unsigned char *buf = NULL;
    if (fseek(f, 0, SEEK_END) == 0) {
        long size = ftell(f);
        if (size > 0 && fseek(f, 0, SEEK_SET) == 0) {
            buf = malloc((size_t)size);
            if (buf != NULL && fread(buf, 1, (size_t)size, f) != (size_t)size) {
                free(buf);
                buf = NULL;
            }
            *len = (size_t)size;
        }
    }
    fclose(f);
    return buf;
}

static double now_s(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

static int by_value(const void *a, const void *b) {
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

int main(int argc, char **argv) {
    if (argc != 7) {
        fprintf(stderr, "usage: %s TABLES STATES H0_FT V0_FT H_REF_FT V_REF_FT\n", argv[0]);
        return 2;
    }
    size_t tables_len = 0, states_len = 0;
    unsigned char *raw = read_file(argv[1], &tables_len);
    double *rows = (double *)read_file(argv[2], &states_len);
    const size_t row = 1 + HSV_N_STATES;
    if (raw == NULL || rows == NULL || states_len % (row * sizeof(double)) != 0) {
        fprintf(stderr, "fsw_step_bench: cannot read %s or %s (or a partial row)\n", argv[1], argv[2]);
        return 2;
    }
    size_t n = states_len / (row * sizeof(double));
    hsv_tables *tables = malloc(hsv_sizeof_tables());
    hsv_ctrl *ctrl = malloc(hsv_sizeof_ctrl());
    double *us = malloc(n * sizeof(double));
    char err[256];
    if (tables == NULL || ctrl == NULL || us == NULL || n <= 100) {
        fprintf(stderr, "fsw_step_bench: out of memory or fewer than 101 states\n");
        return 2;
    }
    if (hsv_tables_parse(raw, tables_len, tables, err, sizeof err) != 0) {
        fprintf(stderr, "fsw_step_bench: %s: %s\n", argv[1], err);
        return 2;
    }
    hsv_ctrl_init(ctrl, tables);
    double ref0[2] = {atof(argv[3]), atof(argv[4])};
    if (hsv_ctrl_reset(ctrl, rows[0], rows + 1, ref0) != 0 ||
        hsv_ctrl_set_reference(ctrl, atof(argv[5]), atof(argv[6]), 0, err, sizeof err) != 0) {
        fprintf(stderr, "fsw_step_bench: reset or reference refused: %s\n", err);
        return 2;
    }
    double command_sum = 0.0;
    hsv_output out;
    for (size_t k = 0; k < n; k++) {
        const double *r = rows + k * row;
        double t0 = now_s();
        int rc = hsv_ctrl_step(ctrl, r[0], r + 1, &out);
        us[k] = (now_s() - t0) * 1e6;
        if (rc != 0) {
            fprintf(stderr, "fsw_step_bench: step %zu refused its state\n", k);
            return 1;
        }
        command_sum += out.phi + out.delta_e_rad;
    }
    size_t m = n - 100;
    double mean = 0.0;
    for (size_t k = 0; k < m; k++) {
        mean += us[100 + k];
    }
    mean /= (double)m;
    qsort(us + 100, m, sizeof(double), by_value);
    const double *v = us + 100;
    printf("{\"steps\": %zu, \"p50\": %.6g, \"p99\": %.6g, \"max\": %.6g, \"mean\": %.6g, \"command_sum\": %.17g}\n",
           m, v[m / 2], v[(size_t)lround(0.99 * (double)(m - 1))], v[m - 1], mean, command_sum);
    return 0;
}
