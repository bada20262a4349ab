/*
 * fc.h: the flight-controller process hsv-fc (the C counterpart of `hsv fc`, flight_controller/process.py).
 *
 * One thread, one poll loop over the plant link (TCP or a serial line), the ground-station port and
 * its stations. Everything is allocated at start-up (fixed arrays, the compute times in a histogram);
 * the loop itself never allocates. The Python modules each part mirrors are named where it lives:
 * fc_wire.c (interfaces/frames.py, interfaces/signing.py, the sending side of interfaces/mavlink.py),
 * fc_gs.c (gs_server.py, gcs_commands.py, gcs_messages.py, parameters.py, navigation.py),
 * fc_out.c (telemetry.py's flight log, the JSON lines of hsv/service.py, the summary of fc_config.py),
 * fc_main.c (process.py, plant_link.py, injector.py, step_record.py, failsafe.py, interfaces/injection.py).
 */
#ifndef HSV_FC_H
#define HSV_FC_H

#include <stddef.h>
#include <stdint.h>
#include <stdio.h>

#include "hsv_fsw.h"

/* the generated MAVLink headers (build/fsw/mavlink, from the project's dialect): common.xml's code has
 * enumerators beyond int (-Wpedantic) and takes addresses of packed members; nothing else warns */
#define MAVLINK_MAX_SIGNING_STREAMS 64 /* signing streams remembered per link (only verified frames make one) */
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wpedantic"
#pragma GCC diagnostic ignored "-Waddress-of-packed-member"
#include "hsv/mavlink.h"
#pragma GCC diagnostic pop

/* ------------------------------------------------------------------------------------------ limits */

#define FC_MAX_STATIONS 32              /* stations served at once; more are accepted and closed */
#define FC_GS_READ_BYTES 1024           /* GS_READ_BYTES: most bytes read from one station per loop turn */
#define FC_PLANT_READ_BYTES 65536
#define FC_MAX_FRAME_LEN 280            /* interfaces.frames.MAX_FRAME_LEN */
#define FC_MAX_GS_BACKLOG (1u << 20)    /* MAX_GS_BACKLOG_BYTES: a station holding more is dropped */
#define FC_TELEMETRY_BACKLOG (1u << 18) /* TELEMETRY_BACKLOG_BYTES: an HSV_TELEMETRY past it is dropped, counted */
#define FC_TELEMETRY_BATCH_MAX 20       /* interfaces.topics.TELEMETRY_BATCH_MAX: frames written at once */
#define FC_TELEMETRY_BATCH_PERIOD_S 0.02
#define FC_OUT_CAP (FC_MAX_GS_BACKLOG + 8192u)
#define FC_MAX_PENDING_INJECTIONS 256
#define FC_MAX_FORWARDED_INJECTIONS 256
#define FC_MAX_FAILSAFE_EVENTS 4096
#define FC_MAX_UNSUPPORTED_TOLD 256
#define FC_COMPUTE_LINEAR_BINS 20000u /* compute times below 200 us in bins of 0.01 us */
#define FC_COMPUTE_BIN_US 0.01
#define FC_COMPUTE_LOG_BINS 1100u /* from 200 us up (to about 11 s), bins 1 % wide; beyond: the last */
#define FC_IDLE_FLUSH_S 0.002           /* IDLE_FLUSH_S */
#define FC_N_PARAMS_MAX 10
#define FC_N_SCHEDULED 8 /* gcs_streams.SCHEDULED: the streamed messages whose interval a station sets */

#define FC_FAILSAFE_STATE_LOST 1
#define FC_FAILSAFE_GCS_LOST 2
#define FC_FAILSAFE_STATE_REJECTED 4

#define FC_SYSTEM_ID 1    /* SYSTEM_ID_VEHICLE */
#define FC_COMPONENT_ID 1 /* COMPONENT_ID_AUTOPILOT */
#define FC_HSV_COMPONENT_ID 25 /* COMPONENT_ID_HSV: the HSV_* messages to ground stations */
#define FC_FIRST_HSV_MSG_ID 52000u /* FIRST_HSV_MSG_ID */
#define FC_PLANT_LINK_ID 2

#define FC_STATE_FLAG_LOCKSTEP 1
#define FC_STATE_FLAG_FINAL 2
#define FC_STATE_FLAG_INITIAL 8
#define FC_STATE_FLAG_RESUME 16

/* ------------------------------------------------------------------------------------ configuration */

typedef struct {
    const char *tables_path;
    int unlink_tables;
    const char *plant_host;
    int plant_port;
    const char *plant_serial;
    int baud;
    const char *gs_host;
    int gs_port;
    double connect_timeout_s, plant_timeout_s, gcs_timeout_s, lockstep_state_timeout_s;
    int state_timeout_periods;
    double heartbeat_period_s, gs_stream_hz;
    const char *signing_key_path, *plant_signing_key_path;
    int have_signing_key, have_plant_signing_key;
    uint8_t signing_key[32], plant_signing_key[32];
    int rt_priority, cpu, keep_cpu_awake;
    double spin_s;
    double start_lat, start_lon, start_heading;
    const char *log_path, *summary_path;
    double control_period_s; /* the tables' */
} fc_config;

/* ------------------------------------------------------------------------------------------ wire */

/* interfaces.frames.IntakeCounters */
typedef struct {
    uint64_t bytes_in, bytes_accepted, bytes_discarded, accepted, garbage, bad_header, bad_crc, unknown_id,
        bad_signature, bad_payload, truncated;
} fc_counters;

/* interfaces.signing.SigningCounters */
typedef struct {
    uint64_t accepted_signed, accepted_unsigned, unsigned_refused, bad_signature, replay, stale;
} fc_sign_counters;

enum fc_policy { FC_POLICY_STRICT = 0, FC_POLICY_COMMANDS = 1 };

/* the signing state of one link (interfaces.signing.SignatureGuard on the C library's signing) */
typedef struct {
    int enabled;
    int policy;
    mavlink_signing_t signing;
    mavlink_signing_streams_t streams;
    fc_sign_counters counters;
} fc_guard;

/* interfaces.frames.FrameIntake: arbitrary bytes in, checked messages out, every rejection counted */
typedef struct {
    uint8_t *buf;
    size_t cap, len;
    int in_garbage;
    fc_counters *counters;
    fc_guard *guard; /* NULL: no key */
} fc_intake;

typedef void (*fc_msg_fn)(void *ctx, const mavlink_message_t *msg, int authenticated);

uint64_t fc_intake_rejected(const fc_counters *c);
uint64_t fc_sign_rejected(const fc_sign_counters *c);
void fc_intake_init(fc_intake *in, uint8_t *buf, size_t cap, fc_counters *counters, fc_guard *guard);
/* append bytes (at most cap - len: callers read no more than that) and hand out the messages completed */
void fc_intake_feed(fc_intake *in, const uint8_t *data, size_t n, fc_msg_fn fn, void *ctx);
/* the held-back bytes are complete (the stream went idle or ended) */
void fc_intake_flush(fc_intake *in, fc_msg_fn fn, void *ctx);
void fc_guard_init(fc_guard *g, const uint8_t key[32], int policy, uint8_t link_id, int sign_outgoing);
/* MAVLink 2 signing timestamp now (10 us ticks since 2015-01-01) */
uint64_t fc_signing_now(void);
/* a packed message as bytes to send (signed when the status's signing signs): length */
uint16_t fc_to_bytes(mavlink_message_t *msg, uint8_t *out);
/* give the outgoing timestamp the clock (ClockedSigning) before a signed message is packed */
void fc_guard_tick(fc_guard *g);

/* ------------------------------------------------------------------------------------------ clocks */

double fc_mono(void);  /* time.monotonic() */
double fc_perf(void);  /* time.perf_counter() */
double fc_wall(void);  /* time.time() */
extern volatile int fc_stop_signal;
/* ppoll with the termination signals unblocked for its duration; -1 with errno EINTR when one came */
int fc_poll(void *fds, unsigned long n, double timeout_s);

/* ------------------------------------------------------------------------------------------ output */

/* a JSON text built in a caller's buffer (sorted keys are the caller's order) */
typedef struct {
    char *buf;
    size_t cap, len;
    int indent;      /* 0: one line (json.dumps), 2: json.dumps(indent=2) */
    int depth;
    int first[16];
    int after_key;
} fc_json;

void fc_json_init(fc_json *j, char *buf, size_t cap, int indent);
void fc_json_obj(fc_json *j);
void fc_json_arr(fc_json *j);
void fc_json_end_obj(fc_json *j);
void fc_json_end_arr(fc_json *j);
void fc_json_key(fc_json *j, const char *key);
void fc_json_int(fc_json *j, int64_t v);
void fc_json_u64(fc_json *j, uint64_t v);
void fc_json_num(fc_json *j, double v);
void fc_json_str(fc_json *j, const char *s);
void fc_json_bool(fc_json *j, int v);
void fc_json_null(fc_json *j);
void fc_json_raw(fc_json *j, const char *text);
/* a key and its value: fc_json_key, then the value's writer */
void fc_json_key_u64(fc_json *j, const char *key, uint64_t v);
void fc_json_key_int(fc_json *j, const char *key, int64_t v);
void fc_json_key_num(fc_json *j, const char *key, double v);
void fc_json_key_str(fc_json *j, const char *key, const char *v);
/* print a one-line JSON event on stdout, flushed */
void fc_emit(const fc_json *j);

/* one control step as recorded (interfaces.topics.TelemetrySample, field for field) */
typedef struct {
    double t_s;
    int64_t step;
    double x[HSV_N_STATES];
    double phi, delta_e_rad;
    double reference_altitude_ft, reference_velocity_ftps, commanded_altitude_ft, commanded_velocity_ftps;
    double lyapunov, dwell_elapsed_s, dwell_required_s;
    double w[HSV_N_VERTICES];
    double compute_us;
    int64_t mode, mode_proposed, waiting, flags, switches, deadline_misses, injection;
    double cycle_us, t_portion_elapsed_s;
    int64_t t_portion_switches, switch_allowed;
    double truth[4];
} fc_sample;

/* the flight log (FlightLogWriter): csv rows of repr()s, "\r\n" line ends, flushed at least every second */
typedef struct {
    FILE *fh;
    double flushed_s;
    uint64_t rows;
} fc_log;

int fc_log_open(fc_log *log, const char *path, char *err, size_t err_len);
void fc_log_write(fc_log *log, const fc_sample *s);
void fc_log_flush_every(fc_log *log, double now_s, double period_s);
void fc_log_close(fc_log *log);

/* ------------------------------------------------------------------------------------------ summary */

typedef struct {
    const char *kind;
    int cleared;
    double monotonic_s, after_s;
    int64_t step;
} fc_failsafe_event;

/* a failsafe event as the controller prints it and the summary lists it (FailsafeMonitor's events) */
void fc_failsafe_event_json(fc_json *j, const fc_failsafe_event *e);

/* flight_controller.fc_config.FlightControllerSummary */
/* The compute times of the summary's percentiles in fixed memory (no allocation, nothing grows in the loop):
 * counts per bin, the exact maximum. A percentile is its bin's middle: within 0.005 us below 200 us, 0.5 %
 * above (the Python controller sorts every value; both are wall-clock figures, never compared for equality). */
typedef struct {
    uint64_t linear[FC_COMPUTE_LINEAR_BINS];
    uint64_t log[FC_COMPUTE_LOG_BINS];
    uint64_t n;
    double max_us;
} fc_compute_hist;

void fc_compute_add(fc_compute_hist *h, double us);
/* the value of rank `rank` (0-based) of the sorted times, as its bin's middle (the maximum for the last) */
double fc_compute_at(const fc_compute_hist *h, uint64_t rank);

typedef struct {
    uint64_t states_received, commands_sent, steps, switches, commands_accepted, commands_refused, deadline_misses,
        gs_clients, telemetry_published, telemetry_puts, telemetry_dropped, telemetry_failed_puts,
        commands_unsupported, commands_unauthenticated, states_rejected, state_losses, gcs_losses, resumes,
        held_steps, injections_accepted, injections_refused, injections_applied, gs_telemetry_sent,
        gs_telemetry_dropped;
    fc_failsafe_event events[FC_MAX_FAILSAFE_EVENTS];
    size_t n_events, events_dropped;
    int gs_link_set, gs_link_signing;
    fc_counters gs_frames;
    fc_sign_counters gs_signing;
    int plant_link_set, plant_link_signing;
    fc_counters plant_frames;
    fc_sign_counters plant_signing;
    fc_compute_hist compute;
    int have_final_state;
    double final_state[HSV_N_STATES];
    char end_reason[160];
} fc_summary;

/* the summary as FlightControllerSummary.to_json() (keys sorted); extra: the --summary file's
 * "method" and "process" keys */
void fc_summary_json(fc_json *j, fc_summary *s, const char *method);
int fc_write_summary_file(const char *path, fc_summary *s, const char *method);

/* ------------------------------------------------------------------------------------------ the process */

typedef struct {
    int kind;
    int64_t start_step, n_steps;
    double values[4];
} fc_injection;

/* one ground station (GroundStationConnection) */
typedef struct {
    int fd;
    int used, dead;
    fc_intake intake;
    uint8_t inbuf[FC_GS_READ_BYTES + FC_MAX_FRAME_LEN + 16];
    uint8_t *out; /* FC_OUT_CAP bytes */
    size_t out_head, out_len;
    double last_heard_s, last_bytes_s;
    int heard, lost_reported;
    int64_t telemetry_every; /* 0: no HSV_TELEMETRY stream, else the steps with step % N == 0 */
    uint64_t telemetry_dropped;
    int held_frames; /* HSV_TELEMETRY frames at the end of the backlog not yet offered to the socket */
    double held_since_s;
    uint64_t order; /* accept order (the Python dict's iteration order) */
    mavlink_status_t tx[2]; /* this station's senders (sequence numbers): [0] the autopilot, [1] the HSV component */
    /* gcs_streams.StreamSchedule: per streamed message (FC_SCHEDULED order, fc_gs.c) what the station asked
     * (0 the default interval, -1 stopped, else us) and when it is next due (monotonic s); wake_s the earliest */
    int32_t asked_us[FC_N_SCHEDULED];
    double next_s[FC_N_SCHEDULED];
    double wake_s;
} fc_station;

typedef struct {
    char name[17];
    double value, minimum, maximum;
    const char *unit;
    int prefilter; /* 0: none, else 1..4: velocity up/down, altitude up/down */
} fc_param;

typedef struct {
    double lat, lon, heading;
} fc_start;

typedef struct {
    fc_start start;
    double distance_m;
    int64_t step;
    double t_s, ground_mps, climb_mps;
} fc_nav;

typedef struct {
    int listen_fd;
    int port;
    fc_station stations[FC_MAX_STATIONS];
    uint64_t next_order;
    fc_counters counters;
    fc_guard guard;
    mavlink_status_t tx;
    fc_param params[FC_N_PARAMS_MAX];
    int n_params;
    fc_nav nav;
    uint16_t unsupported_told[FC_MAX_UNSUPPORTED_TOLD];
    int n_unsupported_told;
    double next_hb_s, next_due_s;
    int gcs_ever_heard;
    double gcs_last_heard_s;
    int have_last_injection;
    uint8_t last_injection_sys, last_injection_comp;
    uint16_t last_injection_cmd;
    float last_injection_params[7];
} fc_gs;

typedef struct {
    int fd;
    int serial;
    int up, attached, closed;
    fc_intake intake;
    uint8_t inbuf[FC_PLANT_READ_BYTES + FC_MAX_FRAME_LEN + 16];
    fc_counters counters;
    fc_guard guard;
    mavlink_status_t tx;
    fc_injection pending[FC_MAX_PENDING_INJECTIONS];
    size_t n_pending;
    fc_injection forwarded[FC_MAX_FORWARDED_INJECTIONS];
    size_t n_forwarded;
    uint64_t sent;
} fc_plant;

typedef struct {
    fc_config cfg;
    hsv_tables tables;
    hsv_ctrl ctrl;
    const char *method;
    fc_summary summary;
    fc_gs gs;
    fc_plant plant;
    fc_log log;
    int have_log;
    unsigned failsafe_bits;
    int flying, linked, lockstep, done;
    int64_t last_step;
    double last_state_s;
    int have_last_command;
    double last_command[2];
    int have_pending_resume;
    double pending_resume[2];
    int have_state_perf;
    double state_perf_s, cycle_us;
    int have_last;
    fc_sample last;
    double next_periodic_s;
    int interrupted;
} fc_process;

extern fc_process *FC;

/* fc_gs.c */
int fc_gs_listen(fc_gs *gs, char *err, size_t err_len);
void fc_gs_init(fc_gs *gs);
void fc_gs_accept(fc_gs *gs);
void fc_gs_readable(fc_gs *gs, fc_station *st);
void fc_gs_statustext(int severity, const char *fmt, ...) __attribute__((format(printf, 2, 3)));
/* heartbeats, SYS_STATUS, timeouts, the ground-station failsafe, the streams; 1 when a heartbeat went out
 * (hb then holds it for the plant) */
int fc_gs_periodic(fc_gs *gs, double now, mavlink_message_t *hb);
void fc_gs_heartbeat(fc_gs *gs, mavlink_message_t *msg);
/* this vehicle's HEARTBEAT (armed while flying, critical in a failsafe) on the sender tx: the station's and the
 * plant's */
void fc_heartbeat(mavlink_status_t *tx, mavlink_message_t *msg);
void fc_gs_telemetry(fc_gs *gs, const fc_sample *s);
void fc_gs_flush_pending(fc_gs *gs); /* partial frames held back at the end are counted */
void fc_gs_link_report(fc_gs *gs);
void fc_gs_close(fc_gs *gs);
int fc_gs_station_pollable(const fc_station *st);
double fc_param_value(const fc_gs *gs, const char *name);

/* fc_main.c: what the ground-station side asks of the flight */
void fc_failsafe_engage(unsigned bit, const char *kind, double now, double after_s, const char *text);
void fc_failsafe_clear(unsigned bit, const char *kind, double now, const char *text);
/* queue an injection command for the plant: 0 and its description, or -1 and the reason */
int fc_inject(uint16_t command, const float params[7], char *text, size_t text_len);

#endif
