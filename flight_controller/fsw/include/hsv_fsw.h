/*
 * hsv_fsw.h: the switched-LPV flight software (Zhang et al. 2019, eq. 14 and Fig. 4) in C11.
 *
 * The start-up tables are the file `hsv fsw export` writes from a gains artifact (every matrix the
 * Python controller computes once at start-up, computed by the same Python code: the filter's exact
 * discretisation, the prefilter's, the feed-forward matrices, the levels' certified sets). This
 * code never parses JSON and never allocates after hsv_tables_load: one control step is the
 * arithmetic of flight_controller/controller.py's SwitchedLPVController.step, in the same order.
 */
#ifndef HSV_FSW_H
#define HSV_FSW_H

#include <stddef.h>
#include <stdint.h>

#define HSV_MAX_MODES 8
#define HSV_MAX_LEVELS 32
#define HSV_N_VERTICES 6
#define HSV_N_STATES 9
#define HSV_N_CL 15
#define HSV_N_RIGID 11
#define HSV_N_FF 6
#define HSV_TABLES_VERSION 1u

enum hsv_rule { HSV_RULE_PDT = 0, HSV_RULE_MPDT = 1, HSV_RULE_ARBITRARY = 2, HSV_RULE_NONE = 3 };
enum hsv_prefilter_kind { HSV_PF_SECOND_ORDER = 0, HSV_PF_RATE = 1 };

typedef struct {
    double rate_up, rate_down, accel_max;
    double ad[4];          /* exact ZOH of the second-order shape: a00 a01 a10 a11 */
    double bd[2];
} hsv_channel_tables;

/* Everything the controller reads, fixed-size (no allocation). */
typedef struct {
    char artifact_sha256[65];
    uint32_t n_modes, n_levels;
    uint32_t rule, q_max, initial_dwell_satisfied, anti_windup, feedforward, prefilter_kind;
    double period_s;
    double lo[2], hi[2];
    double a_d[4][4], b_d[4][2], c_avg[2][4], d_avg[2][2];
    double trim_norm[4];                       /* v_center, 1/v_scale, h_center, 1/h_scale */
    double trim_coef[5][5];                    /* alpha, phi, delta_e, eta1, eta2 x (1, v, v^2, h, v h) */
    double envelope[4];                        /* v_min, v_max, h_min, h_max */
    double domain[HSV_MAX_MODES][4];           /* v_lo, v_hi, h_lo, h_hi: the polytope box (weights, hysteresis) */
    double core[HSV_MAX_MODES][4];             /* the partition's core */
    double tau_s[HSV_MAX_MODES], persistence_s, time_tol_s;
    hsv_channel_tables altitude, velocity;
    double entry_value;
    double gains[HSV_MAX_LEVELS][HSV_MAX_MODES][HSV_N_VERTICES][2][HSV_N_CL];
    double level_p[HSV_MAX_LEVELS][HSV_N_RIGID][HSV_N_RIGID];
    double ff[HSV_MAX_MODES][HSV_N_VERTICES][HSV_N_FF][HSV_N_FF];
    double lyap[HSV_MAX_MODES][HSV_N_CL][HSV_N_CL];
} hsv_tables;

typedef struct {
    double value, rate, target;
    int kind;
} hsv_channel;

typedef struct {
    const hsv_tables *t;
    hsv_channel altitude, velocity;
    int mode, first_interval, run_count, switches, level;
    double entered_s, run_len_s;
    double tail[6];                            /* x_e (2), x_u (4) */
    int trim_valid;
    double trim_key[2], eq[6], u_eq[2];
} hsv_ctrl;

/* One control step's output (flight_controller.controller.ControlOutput). */
typedef struct {
    double phi, delta_e_rad;
    int32_t mode, mode_proposed, waiting, switches;
    double weights[HSV_N_VERTICES];
    double dwell_elapsed_s, lyapunov;
    double reference_altitude_ft, reference_velocity_ftps, commanded_altitude_ft, commanded_velocity_ftps;
    int32_t saturated_phi, saturated_delta_e, integrator_frozen;
    double filter_input[2];
    int32_t t_portion_switches;
    double t_portion_elapsed_s;
    int32_t switch_allowed, level;
    double level_value;
} hsv_output;

/* Load and check the tables (magic, version, sizes, checksum, finiteness); 0 on success, else a
 * negative code with the reason in err. */
int hsv_tables_load(const char *path, hsv_tables *t, char *err, size_t err_len);
/* hsv_tables_load from a buffer (the same checks). */
int hsv_tables_parse(const unsigned char *buf, size_t len, hsv_tables *t, char *err, size_t err_len);

void hsv_ctrl_init(hsv_ctrl *c, const hsv_tables *t);
/* Start at t_s in state x: filter and integrators at zero, the mode from the partitions; the
 * reference at x's (H, V) or at ref[0] = H, ref[1] = V when ref is not NULL. -1 for a non-finite state. */
int hsv_ctrl_reset(hsv_ctrl *c, double t_s, const double x[HSV_N_STATES], const double *ref);
/* A new reference; 0 accepted, else -1 with the reason in why (the reference is unchanged; the reasons
 * are interfaces.envelope.Envelope.why_outside's). */
int hsv_ctrl_set_reference(hsv_ctrl *c, double altitude_ft, double velocity_ftps, int rate_limited, char *why,
                           size_t why_len);
/* Re-join a running plant without a jump (flight_controller.process.bumpless_reset): hsv_ctrl_reset at
 * (t_s, x), then the actuator filter at u_last - u_eq with zero rates and the integrator so that the
 * filter input equals that output; u_last NULL keeps the plain reset. -1 for a non-finite state. */
int hsv_ctrl_bumpless_reset(hsv_ctrl *c, double t_s, const double x[HSV_N_STATES], const double *u_last);
/* The dwell time the rule applies to a (0-based) mode (telemetry's dwell_required_s). */
double hsv_ctrl_dwell_required(const hsv_ctrl *c, int mode);
/* One control period; -1 (and no output) for a non-finite state. */
int hsv_ctrl_step(hsv_ctrl *c, double t_s, const double x[HSV_N_STATES], hsv_output *out);
/* sizeof(hsv_tables), sizeof(hsv_ctrl), sizeof(hsv_output): for bindings that allocate them. */
size_t hsv_sizeof_tables(void);
size_t hsv_sizeof_ctrl(void);
size_t hsv_sizeof_output(void);
/* v as Python's repr() writes it (shortest round trip; "nan", "inf", "-0.0", "1e-05", "86000.0"):
 * the flight log's and the JSON lines' numbers. Returns the length (out holds at most cap - 1 of it). */
size_t hsv_repr_double(double v, char *out, size_t cap);
/* The level rule of interfaces.schedule.select_level. */
int hsv_select_level(const double *values, int n, int current, double entry_value);

#endif
