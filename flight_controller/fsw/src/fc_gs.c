/*
 * fc_gs.c: the ground-station side of hsv-fc, message for message the Python server's
 * (flight_controller/gs_server.py with gcs_commands.py, gcs_messages.py, gcs_streams.py, parameters.py,
 * navigation.py).
 *
 * Any number of stations (up to FC_MAX_STATIONS at once) on one TCP port; sends never block (a station
 * whose backlog passes 1 MiB is dropped); HEARTBEAT at 1 Hz (fixed), SYS_STATUS and EXTENDED_SYS_STATE at
 * 1 Hz, ATTITUDE, VFR_HUD, GLOBAL_POSITION_INT, ALTITUDE, LOCAL_POSITION_NED and HSV_CONTROLLER_STATUS at
 * HSV_GS_RATE, each station at the intervals it set with MAV_CMD_SET_MESSAGE_INTERVAL (GET answered by
 * MESSAGE_INTERVAL); STATUSTEXT on events; the commands of the one table COMMAND_PARAMS (the parameters
 * each uses must be finite, the others may hold NaN): the reference commands (178, 186, 43000, 43001)
 * checked against the envelope by hsv_ctrl_set_reference and ACKed, GET_HOME_POSITION, REQUEST_MESSAGE and
 * REQUEST_AUTOPILOT_CAPABILITIES (AUTOPILOT_VERSION), the message intervals; the injection commands; the
 * PARAM protocol; the (empty) mission list; COMMAND_INT answered COMMAND_LONG_ONLY; any other command
 * UNSUPPORTED (said once per id). MAV_CMD_SET_MESSAGE_INTERVAL for HSV_TELEMETRY (52004) streams one
 * control step per message to the station that asked.
 */
#define _GNU_SOURCE
#include "fc.h"

#include <errno.h>
#include <math.h>
#include <netdb.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <poll.h>
#include <stdarg.h>
#include <string.h>
#include <sys/socket.h>
#include <unistd.h>

#define M_PER_FT 0.3048
#define FT_PER_M (1.0 / 0.3048)
#define REFERENCE_RESOLUTION 0.01
#define EARTH_RADIUS_M 6371008.8
#define PI 3.14159265358979323846
#define GUIDED_CUSTOM_MODE 15
#define CONTROLLERS ((1u << 11) | (1u << 13) | (1u << 15))
#define NO_FENCE_HEALTHY (1u << 20)
#define MAV_CMD_HSV_INJECT_GUST 52100
#define MAV_CMD_HSV_INJECT_LINK_DROP 52103
#define CMD_DO_CHANGE_SPEED 178
#define CMD_DO_CHANGE_ALTITUDE 186
#define CMD_GUIDED_CHANGE_SPEED 43000
#define CMD_GUIDED_CHANGE_ALTITUDE 43001
#define CMD_GET_HOME_POSITION 410
#define CMD_GET_MESSAGE_INTERVAL 510
#define CMD_SET_MESSAGE_INTERVAL 511
#define CMD_REQUEST_MESSAGE 512
#define CMD_REQUEST_AUTOPILOT_CAPABILITIES 520
#define MSG_ID_HSV_TELEMETRY 52004
/* gcs_messages.CAPABILITIES: MAV_PROTOCOL_CAPABILITY_MAVLINK2 | _PARAM_ENCODE_C_CAST, and nothing the vehicle
 * lacks (COMMAND_INT, missions, FTP, SET_ATTITUDE_TARGET, ...) */
#define CAPABILITIES ((uint64_t)MAV_PROTOCOL_CAPABILITY_MAVLINK2 | (uint64_t)MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST)
/* the project's version (pyproject.toml; tests/test_stock_gcs.py checks that both controllers send the same) */
#define FC_VERSION_MAJOR 0u
#define FC_VERSION_MINOR 1u
#define FC_VERSION_PATCH 0u
#define FC_VERSION_TYPE FIRMWARE_VERSION_TYPE_OFFICIAL
#define DUE_SLACK_S 5e-4 /* gcs_streams.DUE_SLACK_S: a message is due this much before its time */
#define INTERVAL_STOPPED (-1)
#define INTERVAL_DEFAULT 0
#define N_STATUS_STREAM 2 /* the first FC_SCHEDULED entries: at the heartbeat period by default */

/* gcs_streams.SCHEDULED: SYS_STATUS and EXTENDED_SYS_STATE (STATUS_STREAM), then the step's messages in the
 * order stream_messages builds them (STEP_STREAM) */
static const uint32_t FC_SCHEDULED[FC_N_SCHEDULED] = {
    MAVLINK_MSG_ID_SYS_STATUS,          MAVLINK_MSG_ID_EXTENDED_SYS_STATE, MAVLINK_MSG_ID_ATTITUDE,
    MAVLINK_MSG_ID_VFR_HUD,             MAVLINK_MSG_ID_GLOBAL_POSITION_INT, MAVLINK_MSG_ID_ALTITUDE,
    MAVLINK_MSG_ID_LOCAL_POSITION_NED, MAVLINK_MSG_ID_HSV_CONTROLLER_STATUS};

/* gcs_commands.COMMAND_PARAMS: the one table of the commands answered and the parameters each uses (bit i - 1
 * for param i), which must be finite; the others may hold anything (NaN). Injections check all seven themselves */
#define P(i) (1u << ((i) - 1))
static const struct {
    uint16_t command;
    uint8_t used;
} COMMAND_PARAMS[] = {
    {CMD_DO_CHANGE_SPEED, P(2)},           /* 1 speed type, 3 throttle, 4: unused */
    {CMD_DO_CHANGE_ALTITUDE, P(1)},        /* 2 frame: any (sea level = home = terrain) */
    {CMD_GUIDED_CHANGE_SPEED, P(2)},       /* 1 speed type, 3 acceleration (the prefilter's) */
    {CMD_GUIDED_CHANGE_ALTITUDE, P(7)},    /* 3 climb rate (the prefilter's) */
    {CMD_GET_HOME_POSITION, 0},
    {CMD_GET_MESSAGE_INTERVAL, P(1)},
    {CMD_SET_MESSAGE_INTERVAL, P(1) | P(2)}, /* 7 response target: always the station that asked */
    {CMD_REQUEST_MESSAGE, P(1)},           /* 2-6 none of the messages takes one, 7 response target */
    {CMD_REQUEST_AUTOPILOT_CAPABILITIES, 0}, /* 1 (1: the version): answered whatever it holds */
};
#undef P

static uint8_t out_buffers[FC_MAX_STATIONS][FC_OUT_CAP];

/* ------------------------------------------------------------------------------------------ helpers */

static float f32(double v) {
    if (isnan(v)) {
        return NAN;
    }
    if (v > 3.4028234663852886e38) {
        return INFINITY;
    }
    if (v < -3.4028234663852886e38) {
        return -INFINITY;
    }
    return (float)v;
}

static int64_t clamp_i64(double v, int64_t lo, int64_t hi) {
    if (!(v >= (double)lo)) {
        return lo;
    }
    if (v >= (double)hi) {
        return hi;
    }
    return (int64_t)v;
}

/* Python's round() of a float to an int (half to even), clamped to [lo, hi] */
static int64_t pyround(double v, int64_t lo, int64_t hi) { return clamp_i64(nearbyint(v), lo, hi); }

static int64_t pymod(int64_t a, int64_t m) {
    int64_t r = a % m;
    return r < 0 ? r + m : r;
}

static uint16_t u16(uint64_t n) { return n > 65535u ? 65535u : (uint16_t)n; }

/* ------------------------------------------------------------------------------------------ stations */

static void drop(fc_station *st) {
    if (!st->used || st->dead) {
        return;
    }
    st->dead = 1;
    close(st->fd);
    st->fd = -1;
}

static void reap(fc_gs *gs) {
    for (int i = 0; i < FC_MAX_STATIONS; i++) {
        if (gs->stations[i].used && gs->stations[i].dead) {
            gs->stations[i].used = 0;
        }
    }
}

int fc_gs_station_pollable(const fc_station *st) { return st->used && !st->dead; }

/* send what the socket takes now (this closes the open telemetry batch); 0 when the station must be dropped */
static int flush_station(fc_station *st) {
    st->held_frames = 0;
    while (st->out_len > 0) {
        ssize_t n = send(st->fd, st->out + st->out_head, st->out_len, MSG_NOSIGNAL | MSG_DONTWAIT);
        if (n < 0) {
            if (errno == EAGAIN || errno == EWOULDBLOCK) {
                break;
            }
            if (errno == EINTR) {
                continue;
            }
            return 0;
        }
        st->out_head += (size_t)n;
        st->out_len -= (size_t)n;
    }
    if (st->out_len == 0) {
        st->out_head = 0;
    }
    return st->out_len <= FC_MAX_GS_BACKLOG;
}

static int append(fc_station *st, const uint8_t *data, size_t n) {
    if (st->out_head + st->out_len + n > FC_OUT_CAP) {
        memmove(st->out, st->out + st->out_head, st->out_len);
        st->out_head = 0;
    }
    if (st->out_len + n > FC_OUT_CAP) {
        return 0;
    }
    memcpy(st->out + st->out_head + st->out_len, data, n);
    st->out_len += n;
    return 1;
}

static void queue(fc_station *st, const uint8_t *data, size_t n) {
    if (!fc_gs_station_pollable(st)) {
        return;
    }
    if (!append(st, data, n) || !flush_station(st)) {
        drop(st);
    }
}

/* GroundStationConnection.frame: msg framed for this station, from the HSV component for an HSV_* message (else
 * from the autopilot), with that component's next sequence number on this link (the C library's finalize with the
 * station's own status advances it); its length */
static uint16_t station_frame(fc_station *st, mavlink_message_t *msg, uint8_t *buf) {
    const mavlink_msg_entry_t *e = mavlink_get_msg_entry(msg->msgid);
    if (e != NULL) {
        /* the packing finalize trimmed the payload's trailing zeros and wrote the checksum right after what is left:
         * zero those bytes again, or this finalize would take the checksum for payload (garbage in the last field) */
        if (msg->len < e->max_msg_len) {
            memset(_MAV_PAYLOAD_NON_CONST(msg) + msg->len, 0, (size_t)(e->max_msg_len - msg->len));
        }
        int hsv = msg->msgid >= FC_FIRST_HSV_MSG_ID;
        mavlink_finalize_message_buffer(msg, FC_SYSTEM_ID, hsv ? FC_HSV_COMPONENT_ID : FC_COMPONENT_ID, &st->tx[hsv],
                                        e->min_msg_len, e->max_msg_len, e->crc_extra);
    }
    return fc_to_bytes(msg, buf);
}

static void send_to(fc_gs *gs, fc_station *st, mavlink_message_t *msg) {
    (void)gs;
    if (!fc_gs_station_pollable(st)) {
        return;
    }
    uint8_t buf[MAVLINK_MAX_PACKET_LEN];
    uint16_t n = station_frame(st, msg, buf);
    queue(st, buf, n);
}

static void broadcast(fc_gs *gs, mavlink_message_t *msg) {
    for (int i = 0; i < FC_MAX_STATIONS; i++) {
        send_to(gs, &gs->stations[i], msg);
    }
}

/* ------------------------------------------------------------------------------------------ parameters */

static void add_param(fc_gs *gs, const char *name, double value, double lo, double hi, const char *unit,
                      int prefilter) {
    fc_param *p = &gs->params[gs->n_params++];
    memset(p, 0, sizeof *p);
    snprintf(p->name, sizeof p->name, "%s", name);
    p->value = value;
    p->minimum = lo;
    p->maximum = hi;
    p->unit = unit;
    p->prefilter = prefilter;
}

static int param_index(const fc_gs *gs, const char *name) {
    for (int i = 0; i < gs->n_params; i++) {
        if (strcmp(gs->params[i].name, name) == 0) {
            return i;
        }
    }
    return -1;
}

double fc_param_value(const fc_gs *gs, const char *name) {
    int i = param_index(gs, name);
    return i >= 0 ? gs->params[i].value : 0.0;
}

/* a PARAM_* message's param_id: up to 16 bytes, trailing NULs removed; 0 when it holds other NULs or
 * bytes that are not printable ASCII (no parameter has such a name) */
static int param_name(const char raw[16], char out[17]) {
    size_t n = 16;
    while (n > 0 && raw[n - 1] == '\0') {
        n--;
    }
    int clean = 1;
    for (size_t i = 0; i < n; i++) {
        unsigned char c = (unsigned char)raw[i];
        out[i] = (c >= 0x20 && c < 0x7f) ? (char)c : '?';
        if (c < 0x20 || c >= 0x7f) {
            clean = 0;
        }
    }
    out[n] = '\0';
    return clean;
}

static void param_value_msg(fc_gs *gs, int i, mavlink_message_t *msg) {
    char id[16] = {0};
    memcpy(id, gs->params[i].name, strlen(gs->params[i].name));
    mavlink_msg_param_value_pack_status(FC_SYSTEM_ID, FC_COMPONENT_ID, &gs->tx, msg, id, f32(gs->params[i].value),
                                        MAV_PARAM_TYPE_REAL32, (uint16_t)gs->n_params, (uint16_t)i);
}

static void apply_param(fc_gs *gs, int i, double value) {
    fc_param *p = &gs->params[i];
    hsv_tables *t = &FC->tables;
    /* p->prefilter 1..4: the rate it sets */
    double *const rates[] = {NULL, &t->velocity.rate_up, &t->velocity.rate_down, &t->altitude.rate_up,
                             &t->altitude.rate_down};
    if (p->prefilter >= 1 && p->prefilter <= 4) {
        *rates[p->prefilter] = value;
    }
    p->value = value;
}

/* ------------------------------------------------------------------------------------------ navigation */

static fc_start start_point(const fc_gs *gs) {
    fc_start s = {fc_param_value(gs, "HSV_START_LAT"), fc_param_value(gs, "HSV_START_LON"),
                  fc_param_value(gs, "HSV_START_HDG")};
    return s;
}

static double radians(double deg) { return deg * (PI / 180.0); }
static double degrees(double rad) { return rad * (180.0 / PI); }

static double wrap_360(double angle_deg) {
    double wrapped = fmod(angle_deg, 360.0);
    if (wrapped != 0.0 && wrapped < 0.0) {
        wrapped += 360.0; /* Python's % takes the divisor's sign */
    }
    return wrapped >= 360.0 ? 0.0 : wrapped;
}

/* navigation.great_circle_point */
static void great_circle_point(const fc_start *start, double distance_m, double *lat_deg, double *lon_deg,
                               double *heading_deg) {
    double lat0 = radians(start->lat), lon0 = radians(start->lon), psi0 = radians(start->heading);
    double n0[3] = {cos(lat0) * cos(lon0), cos(lat0) * sin(lon0), sin(lat0)};
    double north0[3] = {-sin(lat0) * cos(lon0), -sin(lat0) * sin(lon0), cos(lat0)};
    double east0[3] = {-sin(lon0), cos(lon0), 0.0};
    double e0[3];
    for (int i = 0; i < 3; i++) {
        e0[i] = cos(psi0) * north0[i] + sin(psi0) * east0[i];
    }
    double delta = distance_m / EARTH_RADIUS_M;
    double c = cos(delta), s = sin(delta);
    double n[3], t[3];
    for (int i = 0; i < 3; i++) {
        n[i] = c * n0[i] + s * e0[i];
        t[i] = c * e0[i] - s * n0[i];
    }
    double lat = atan2(n[2], hypot(n[0], n[1]));
    double lon = atan2(n[1], n[0]);
    double north[3] = {-sin(lat) * cos(lon), -sin(lat) * sin(lon), cos(lat)};
    double east[3] = {-sin(lon), cos(lon), 0.0};
    double te = t[0] * east[0] + t[1] * east[1] + t[2] * east[2];
    double tn = t[0] * north[0] + t[1] * north[1] + t[2] * north[2];
    *lat_deg = degrees(lat);
    *lon_deg = degrees(lon);
    *heading_deg = wrap_360(degrees(atan2(te, tn)));
}

static void nav_update(fc_nav *nav, int64_t step, double t_s, double velocity_ftps, double gamma_rad) {
    if (step == nav->step) {
        return;
    }
    double speed = velocity_ftps * M_PER_FT;
    double ground = speed * cos(gamma_rad);
    if (step < nav->step || nav->step < 0) {
        nav->distance_m = 0.0;
    } else {
        nav->distance_m += 0.5 * (nav->ground_mps + ground) * (t_s - nav->t_s);
    }
    nav->step = step;
    nav->t_s = t_s;
    nav->ground_mps = ground;
    nav->climb_mps = speed * sin(gamma_rad);
}

static void track(fc_gs *gs, const fc_sample *s) {
    nav_update(&gs->nav, s->step, s->t_s, s->x[1], s->x[3] - s->x[2]);
}

/* ------------------------------------------------------------------------------------------ messages */

void fc_gs_heartbeat(fc_gs *gs, mavlink_message_t *msg) { fc_heartbeat(&gs->tx, msg); }

void fc_heartbeat(mavlink_status_t *tx, mavlink_message_t *msg) {
    uint8_t base = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | MAV_MODE_FLAG_STABILIZE_ENABLED | MAV_MODE_FLAG_GUIDED_ENABLED;
    uint8_t status = MAV_STATE_STANDBY;
    if (FC->flying) {
        base |= MAV_MODE_FLAG_SAFETY_ARMED;
        status = FC->failsafe_bits ? MAV_STATE_CRITICAL : MAV_STATE_ACTIVE;
    }
    mavlink_msg_heartbeat_pack_status(FC_SYSTEM_ID, FC_COMPONENT_ID, tx, msg, MAV_TYPE_FIXED_WING,
                                      MAV_AUTOPILOT_GENERIC, base, GUIDED_CUSTOM_MODE, status);
}

static void sys_status(fc_gs *gs, mavlink_message_t *msg) {
    unsigned bits = FC->failsafe_bits;
    uint32_t enabled = FC->linked ? CONTROLLERS : 0;
    uint32_t holding = FC_FAILSAFE_STATE_LOST | FC_FAILSAFE_STATE_REJECTED;
    uint32_t health = NO_FENCE_HEALTHY | ((bits & holding) ? 0 : CONTROLLERS);
    uint64_t sig = gs->guard.enabled ? fc_sign_rejected(&gs->guard.counters) : 0;
    uint64_t plant = FC->plant.attached ? fc_intake_rejected(&FC->plant.counters) : 0;
    mavlink_msg_sys_status_pack_status(FC_SYSTEM_ID, FC_COMPONENT_ID, &gs->tx, msg, CONTROLLERS, enabled, health, 0,
                                       65535, -1, -1, 0, u16(fc_intake_rejected(&gs->counters)), u16(sig), u16(plant),
                                       u16(bits), u16(FC->summary.states_rejected), 0, 0, 0);
}

/* gcs_messages.vehicle_time_us: the vehicle's clock is the simulation's (the step's t_s, in us) */
static uint64_t vehicle_time_us(double t_s) { return (uint64_t)pyround(t_s * 1e6, 0, INT64_MAX); }

static void home_position(fc_gs *gs, mavlink_message_t *msg) {
    const fc_start *s = &gs->nav.start;
    double half = radians(s->heading) / 2.0;
    float q[4] = {f32(cos(half)), 0.0f, 0.0f, f32(sin(half))};
    uint64_t usec = vehicle_time_us(FC->have_last ? FC->last.t_s : 0.0); /* the last step flown's */
    mavlink_msg_home_position_pack_status(FC_SYSTEM_ID, FC_COMPONENT_ID, &gs->tx, msg,
                                          (int32_t)pyround(s->lat * 1e7, INT32_MIN, INT32_MAX),
                                          (int32_t)pyround(s->lon * 1e7, INT32_MIN, INT32_MAX), 0, 0.0f, 0.0f, 0.0f, q,
                                          0.0f, 0.0f, 0.0f, usec);
}

/* gcs_messages.extended_sys_state_message: in the air while flying, else undefined; no VTOL */
static void extended_sys_state(fc_gs *gs, mavlink_message_t *msg) {
    mavlink_msg_extended_sys_state_pack_status(FC_SYSTEM_ID, FC_COMPONENT_ID, &gs->tx, msg, MAV_VTOL_STATE_UNDEFINED,
                                               FC->flying ? MAV_LANDED_STATE_IN_AIR : MAV_LANDED_STATE_UNDEFINED);
}

/* gcs_messages.autopilot_version_message: the capabilities, the project's version; nothing else known (0) */
static void autopilot_version(fc_gs *gs, mavlink_message_t *msg) {
    static const uint8_t zeros[18] = {0};
    uint32_t version = (FC_VERSION_MAJOR << 24) | (FC_VERSION_MINOR << 16) | (FC_VERSION_PATCH << 8) | FC_VERSION_TYPE;
    mavlink_msg_autopilot_version_pack_status(FC_SYSTEM_ID, FC_COMPONENT_ID, &gs->tx, msg, CAPABILITIES, version, 0, 0,
                                              0, zeros, zeros, zeros, 0, 0, 0, zeros);
}

static int16_t cm_s(double v_mps) { return (int16_t)pyround(v_mps * 100.0, -32768, 32767); }

enum {
    STREAM_ATTITUDE,
    STREAM_VFR_HUD,
    STREAM_GLOBAL_POSITION,
    STREAM_ALTITUDE,
    STREAM_LOCAL_POSITION,
    STREAM_STATUS,
    N_STREAM
};

/* gcs_messages.stream_messages of the step s (in FC_SCHEDULED's order of the step's messages; LOCAL_POSITION_NED
 * from home in the azimuthal equidistant frame: the ground distance along the start heading) */
static void stream_messages(fc_gs *gs, const fc_sample *s, mavlink_message_t msgs[N_STREAM]) {
    track(gs, s);
    double lat, lon, heading_deg;
    great_circle_point(&gs->nav.start, gs->nav.distance_m, &lat, &lon, &heading_deg);
    uint64_t boot_us = vehicle_time_us(s->t_s);
    uint32_t boot_ms = (uint32_t)((boot_us / 1000u) & 0xFFFFFFFFu);
    double heading_rad = radians(heading_deg);
    double alt_m = s->x[0] * M_PER_FT;
    int32_t alt_mm = (int32_t)pyround(alt_m * 1000.0, INT32_MIN, INT32_MAX);
    double th = 100.0 * s->phi;
    th = th > 100.0 ? 100.0 : (th < 0.0 ? 0.0 : th);
    uint16_t throttle = (uint16_t)(isnan(th) ? 0 : (int)th);
    double ground = gs->nav.ground_mps, climb = gs->nav.climb_mps;
    mavlink_msg_attitude_pack_status(FC_SYSTEM_ID, FC_COMPONENT_ID, &gs->tx, &msgs[STREAM_ATTITUDE], boot_ms, 0.0f,
                                     f32(s->x[3]), f32(remainder(heading_rad, 2.0 * PI)), 0.0f, f32(s->x[4]), 0.0f);
    mavlink_msg_vfr_hud_pack_status(FC_SYSTEM_ID, FC_COMPONENT_ID, &gs->tx, &msgs[STREAM_VFR_HUD],
                                    f32(s->x[1] * M_PER_FT), f32(ground),
                                    (int16_t)pymod(pyround(heading_deg, -1000000, 1000000), 360), throttle, f32(alt_m),
                                    f32(climb));
    mavlink_msg_global_position_int_pack_status(
        FC_SYSTEM_ID, FC_COMPONENT_ID, &gs->tx, &msgs[STREAM_GLOBAL_POSITION], boot_ms,
        (int32_t)pyround(lat * 1e7, INT32_MIN, INT32_MAX), (int32_t)pyround(lon * 1e7, INT32_MIN, INT32_MAX), alt_mm,
        alt_mm, cm_s(ground * cos(heading_rad)), cm_s(ground * sin(heading_rad)), cm_s(-climb),
        (uint16_t)pymod(pyround(heading_deg * 100.0, -100000000, 100000000), 36000));
    mavlink_msg_altitude_pack_status(FC_SYSTEM_ID, FC_COMPONENT_ID, &gs->tx, &msgs[STREAM_ALTITUDE], boot_us,
                                     f32(alt_m), f32(alt_m), f32(alt_m), f32(alt_m), f32(alt_m), -1.0f);
    double home_rad = radians(gs->nav.start.heading), d_m = gs->nav.distance_m;
    mavlink_msg_local_position_ned_pack_status(FC_SYSTEM_ID, FC_COMPONENT_ID, &gs->tx, &msgs[STREAM_LOCAL_POSITION],
                                               boot_ms, f32(d_m * cos(home_rad)), f32(d_m * sin(home_rad)), f32(-alt_m),
                                               f32(ground * cos(home_rad)), f32(ground * sin(home_rad)), f32(-climb));
    float w[6];
    for (int i = 0; i < 6; i++) {
        w[i] = f32(s->w[i]);
    }
    mavlink_msg_hsv_controller_status_pack_status(
        FC_SYSTEM_ID, FC_COMPONENT_ID, &gs->tx, &msgs[STREAM_STATUS], (uint64_t)pyround(s->t_s * 1e6, 0, INT64_MAX),
        (uint32_t)s->step, f32(s->x[1]), f32(s->x[0]), f32(s->dwell_elapsed_s), f32(s->dwell_required_s), w,
        f32(s->lyapunov), f32(s->commanded_altitude_ft), f32(s->commanded_velocity_ftps),
        f32(s->reference_altitude_ft), f32(s->reference_velocity_ftps), f32(s->phi), f32(s->delta_e_rad),
        (uint32_t)s->switches, (uint32_t)s->deadline_misses, (uint32_t)FC->summary.states_received,
        (uint32_t)FC->summary.commands_refused, (uint8_t)s->mode, (uint8_t)s->mode_proposed, (uint8_t)s->waiting,
        (uint8_t)(FC->plant.up ? 1 : 0));
}

void fc_gs_statustext(int severity, const char *fmt, ...) {
    fc_gs *gs = &FC->gs;
    char text[512];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(text, sizeof text, fmt, ap);
    va_end(ap);
    size_t n = strlen(text);
    if (n > 400) {
        n = 400;
    }
    size_t chunks = n == 0 ? 1 : (n + 49) / 50;
    uint16_t ident = chunks > 1 ? (uint16_t)(((int64_t)(fc_mono() * 1000.0) % 65535) + 1) : 0;
    for (size_t c = 0; c < chunks; c++) {
        char chunk[50] = {0};
        size_t off = c * 50, len = n - off < 50 ? n - off : 50;
        memcpy(chunk, text + off, len);
        mavlink_message_t msg;
        mavlink_msg_statustext_pack_status(FC_SYSTEM_ID, FC_COMPONENT_ID, &gs->tx, &msg, (uint8_t)severity, chunk,
                                           ident, (uint8_t)c);
        broadcast(gs, &msg);
    }
}

static void ack(fc_gs *gs, fc_station *st, const mavlink_message_t *req, uint16_t command, uint8_t result) {
    mavlink_message_t msg;
    mavlink_msg_command_ack_pack_status(FC_SYSTEM_ID, FC_COMPONENT_ID, &gs->tx, &msg, command, result, 0, 0,
                                        req->sysid, req->compid);
    send_to(gs, st, &msg);
}

/* ------------------------------------------------------------------------------------------ commands */

/* gcs_commands.reference_command (its used parameter finite): the MAV_RESULT and the reason (or acceptance note) */
static uint8_t reference_command(const mavlink_command_long_t *cmd, char *reason, size_t reason_len) {
    reason[0] = '\0';
    if (!FC->linked) {
        snprintf(reason, reason_len, "not linked to the plant yet");
        return MAV_RESULT_TEMPORARILY_REJECTED;
    }
    double h_new = FC->ctrl.altitude.target, v_new = FC->ctrl.velocity.target;
    uint16_t c = cmd->command;
    if (c == CMD_DO_CHANGE_SPEED || c == CMD_GUIDED_CHANGE_SPEED) {
        double speed_mps = cmd->param2;
        if (c == CMD_DO_CHANGE_SPEED && speed_mps == -1.0) {
            return MAV_RESULT_ACCEPTED;
        }
        v_new = nearbyint(speed_mps * FT_PER_M / REFERENCE_RESOLUTION) * REFERENCE_RESOLUTION;
    } else {
        double alt_m = c == CMD_DO_CHANGE_ALTITUDE ? cmd->param1 : cmd->param7;
        h_new = nearbyint(alt_m * FT_PER_M / REFERENCE_RESOLUTION) * REFERENCE_RESOLUTION;
    }
    char why[256];
    int rate_limited = c == CMD_GUIDED_CHANGE_SPEED || c == CMD_GUIDED_CHANGE_ALTITUDE;
    if (hsv_ctrl_set_reference(&FC->ctrl, h_new, v_new, rate_limited, why, sizeof why) != 0) {
        snprintf(reason, reason_len, "reference refused: %s", why);
        return MAV_RESULT_DENIED;
    }
    snprintf(reason, reason_len, "reference H=%.2f ft V=%.2f ft/s", h_new, v_new);
    return MAV_RESULT_ACCEPTED;
}

static void on_injection(fc_gs *gs, fc_station *st, const mavlink_message_t *req, const mavlink_command_long_t *cmd) {
    float params[7] = {cmd->param1, cmd->param2, cmd->param3, cmd->param4, cmd->param5, cmd->param6, cmd->param7};
    int same = gs->have_last_injection && gs->last_injection_sys == req->sysid &&
               gs->last_injection_comp == req->compid && gs->last_injection_cmd == cmd->command;
    for (int i = 0; same && i < 7; i++) {
        same = params[i] == gs->last_injection_params[i];
    }
    char reason[400] = "";
    uint8_t result;
    if (cmd->confirmation > 0 && same) {
        result = MAV_RESULT_ACCEPTED;
    } else if (!FC->linked) {
        result = MAV_RESULT_TEMPORARILY_REJECTED;
        snprintf(reason, sizeof reason, "injection refused: not linked to the plant yet");
    } else {
        char text[300];
        if (fc_inject(cmd->command, params, text, sizeof text) != 0) {
            result = MAV_RESULT_DENIED;
            snprintf(reason, sizeof reason, "injection refused: %s", text);
        } else {
            result = MAV_RESULT_ACCEPTED;
            snprintf(reason, sizeof reason, "queued: %s", text);
            gs->have_last_injection = 1;
            gs->last_injection_sys = req->sysid;
            gs->last_injection_comp = req->compid;
            gs->last_injection_cmd = cmd->command;
            memcpy(gs->last_injection_params, params, sizeof params);
        }
    }
    int accepted = result == MAV_RESULT_ACCEPTED;
    if (reason[0]) {
        fc_gs_statustext(accepted ? 6 : 4, "%s", reason);
        if (accepted) {
            FC->summary.injections_accepted++;
        } else {
            FC->summary.injections_refused++;
        }
    }
    ack(gs, st, req, cmd->command, result);
}

/* the COMMAND_PARAMS entry of a command: its used-parameter bits, or -1 when the command is not in the table */
static int command_params(uint16_t command) {
    for (size_t i = 0; i < sizeof COMMAND_PARAMS / sizeof COMMAND_PARAMS[0]; i++) {
        if (COMMAND_PARAMS[i].command == command) {
            return COMMAND_PARAMS[i].used;
        }
    }
    return -1;
}

/* gcs_commands.nonfinite_param: the first used parameter (1-7) that is not finite, 0 when all are */
static int nonfinite_param(int used, const mavlink_command_long_t *cmd) {
    const float p[7] = {cmd->param1, cmd->param2, cmd->param3, cmd->param4, cmd->param5, cmd->param6, cmd->param7};
    for (int i = 0; i < 7; i++) {
        if (used > 0 && (used & (1 << i)) && !isfinite(p[i])) {
            return i + 1;
        }
    }
    return 0;
}

/* a message id in a (finite) float parameter: int() truncates; -1 for one no message id can be */
static int64_t param_msg_id(float p) { return fabs((double)p) < 1e15 ? (int64_t)p : -1; }

/* GroundStationServer.message_now: the message msg_id as it would be sent now; 0 for one this vehicle does not
 * send (or one of the step's before the first step) */
static int message_now(fc_gs *gs, int64_t msg_id, mavlink_message_t *reply) {
    static const struct {
        uint32_t msg_id;
        void (*build)(fc_gs *gs, mavlink_message_t *msg);
    } ON_REQUEST[] = {
        {MAVLINK_MSG_ID_HEARTBEAT, fc_gs_heartbeat},     {MAVLINK_MSG_ID_SYS_STATUS, sys_status},
        {MAVLINK_MSG_ID_EXTENDED_SYS_STATE, extended_sys_state}, {MAVLINK_MSG_ID_HOME_POSITION, home_position},
        {MAVLINK_MSG_ID_AUTOPILOT_VERSION, autopilot_version},
    };
    for (size_t k = 0; k < sizeof ON_REQUEST / sizeof ON_REQUEST[0]; k++) {
        if ((int64_t)ON_REQUEST[k].msg_id == msg_id) {
            ON_REQUEST[k].build(gs, reply);
            return 1;
        }
    }
    for (int k = N_STATUS_STREAM; k < FC_N_SCHEDULED && FC->have_last; k++) {
        if ((int64_t)FC_SCHEDULED[k] == msg_id) {
            mavlink_message_t msgs[N_STREAM];
            stream_messages(gs, &FC->last, msgs);
            *reply = msgs[k - N_STATUS_STREAM];
            return 1;
        }
    }
    return 0;
}

/* GcsCommands.on_request: GET_HOME_POSITION, REQUEST_MESSAGE (param1 the id, finite by the table),
 * REQUEST_AUTOPILOT_CAPABILITIES: ACCEPTED then the message to the station that asked, or DENIED */
static void on_request(fc_gs *gs, fc_station *st, const mavlink_message_t *req, const mavlink_command_long_t *cmd) {
    int64_t msg_id;
    if (cmd->command == CMD_GET_HOME_POSITION) {
        msg_id = MAVLINK_MSG_ID_HOME_POSITION;
    } else if (cmd->command == CMD_REQUEST_AUTOPILOT_CAPABILITIES) {
        msg_id = MAVLINK_MSG_ID_AUTOPILOT_VERSION;
    } else {
        msg_id = param_msg_id(cmd->param1);
    }
    mavlink_message_t reply;
    int have = message_now(gs, msg_id, &reply);
    ack(gs, st, req, cmd->command, have ? MAV_RESULT_ACCEPTED : MAV_RESULT_DENIED);
    if (have) {
        send_to(gs, st, &reply);
    }
}

/* the index of msg_id in FC_SCHEDULED, -1 when it is not streamed with a settable interval */
static int scheduled_index(int64_t msg_id) {
    for (int k = 0; k < FC_N_SCHEDULED; k++) {
        if ((int64_t)FC_SCHEDULED[k] == msg_id) {
            return k;
        }
    }
    return -1;
}

/* StreamSchedule.interval_s with GroundStationServer.stream_timing: the interval in force for the station's k-th
 * streamed message (s; -1 when stopped): the default or what it asked, at least the control period */
static double interval_s(const fc_gs *gs, const fc_station *st, int k) {
    int32_t asked = st->asked_us[k];
    if (asked == INTERVAL_STOPPED) {
        return -1.0;
    }
    double def = k < N_STATUS_STREAM ? FC->cfg.heartbeat_period_s : 1.0 / fc_param_value(gs, "HSV_GS_RATE");
    double iv = asked == INTERVAL_DEFAULT ? def : (double)asked * 1e-6;
    return iv > FC->cfg.control_period_s ? iv : FC->cfg.control_period_s;
}

/* GcsCommands.on_set_interval: for the station that asked, HSV_TELEMETRY every N control steps
 * (gs_port.telemetry_every: param2 = 0 or at most the control period in us every step, a longer interval every
 * round(param2 / period)-th, -1 none) or a streamed message's interval (gcs_streams.interval_request: 0 the
 * default, -1 stop, 1 to INT32_MAX us; due at once); DENIED with the reason for another value, HEARTBEAT, or a
 * message not streamed */
static void on_set_interval(fc_gs *gs, fc_station *st, const mavlink_message_t *req,
                            const mavlink_command_long_t *cmd) {
    double interval_us = cmd->param2;
    int64_t msg_id = param_msg_id(cmd->param1);
    int ok = 0, k = scheduled_index(msg_id);
    char reason[200] = "";
    if (msg_id == MSG_ID_HSV_TELEMETRY) {
        double period_us = FC->cfg.control_period_s * 1e6;
        ok = 1;
        if (interval_us == -1.0) {
            st->telemetry_every = 0;
        } else if (interval_us >= 0.0) {
            st->telemetry_every = interval_us <= period_us ? 1 : pyround(interval_us / period_us, 1, INT32_MAX);
        } else {
            ok = 0;
        }
    } else if (k >= 0) {
        ok = 1;
        if (interval_us == -1.0) {
            st->asked_us[k] = INTERVAL_STOPPED;
        } else if (interval_us >= 0.0 && interval_us <= (double)INT32_MAX) {
            st->asked_us[k] = interval_us > 0.0 ? (int32_t)pyround(interval_us, 1, INT32_MAX) : INTERVAL_DEFAULT;
        } else {
            ok = 0;
        }
        if (ok) {
            st->next_s[k] = 0.0;
            st->wake_s = 0.0;
        }
    } else if (msg_id == MAVLINK_MSG_ID_HEARTBEAT) {
        snprintf(reason, sizeof reason, "HEARTBEAT's interval is fixed (the link's liveness)");
    } else {
        snprintf(reason, sizeof reason, "message %lld is not streamed", (long long)msg_id);
    }
    if (!ok && !reason[0]) {
        snprintf(reason, sizeof reason, "interval %g us refused: 0 (default), -1 (stop) or 1 to 2147483647 us",
                 interval_us);
    }
    if (reason[0]) {
        fc_gs_statustext(4, "%s", reason);
    }
    ack(gs, st, req, cmd->command, ok ? MAV_RESULT_ACCEPTED : MAV_RESULT_DENIED);
}

/* GcsCommands.on_get_interval: ACCEPTED, then MESSAGE_INTERVAL with the interval in force for this station (us;
 * -1 stopped, 0 a message not streamed); DENIED for an id beyond MESSAGE_INTERVAL's uint16 */
static void on_get_interval(fc_gs *gs, fc_station *st, const mavlink_message_t *req,
                            const mavlink_command_long_t *cmd) {
    int64_t msg_id = param_msg_id(cmd->param1);
    if (msg_id < 0 || msg_id > 65535) {
        ack(gs, st, req, cmd->command, MAV_RESULT_DENIED);
        return;
    }
    int k = scheduled_index(msg_id);
    int64_t us = 0;
    if (msg_id == MSG_ID_HSV_TELEMETRY) {
        double every = (double)st->telemetry_every; /* round(every * period_s * 1e6), in Python's order */
        us = st->telemetry_every > 0 ? pyround(every * FC->cfg.control_period_s * 1e6, 0, INT32_MAX) : -1;
    } else if (k >= 0) {
        double iv = interval_s(gs, st, k);
        us = iv < 0.0 ? -1 : pyround(iv * 1e6, 0, INT32_MAX);
    } else if (msg_id == MAVLINK_MSG_ID_HEARTBEAT) {
        us = pyround(FC->cfg.heartbeat_period_s * 1e6, 0, INT32_MAX);
    }
    ack(gs, st, req, cmd->command, MAV_RESULT_ACCEPTED);
    mavlink_message_t msg;
    mavlink_msg_message_interval_pack_status(FC_SYSTEM_ID, FC_COMPONENT_ID, &gs->tx, &msg, (uint16_t)msg_id,
                                             (int32_t)us);
    send_to(gs, st, &msg);
}

static int told_unsupported(fc_gs *gs, uint16_t command) {
    for (int i = 0; i < gs->n_unsupported_told; i++) {
        if (gs->unsupported_told[i] == command) {
            return 1;
        }
    }
    if (gs->n_unsupported_told < FC_MAX_UNSUPPORTED_TOLD) {
        gs->unsupported_told[gs->n_unsupported_told++] = command;
        return 0;
    }
    return 1; /* the table is full: stay quiet rather than repeat */
}

/* GcsCommands.on_command: a COMMAND_LONG for this vehicle (or every vehicle), checked against COMMAND_PARAMS */
static void on_command(fc_gs *gs, fc_station *st, const mavlink_message_t *req) {
    mavlink_command_long_t cmd;
    mavlink_msg_command_long_decode(req, &cmd);
    if (cmd.target_system != 0 && cmd.target_system != FC_SYSTEM_ID) {
        return;
    }
    uint16_t c = cmd.command;
    if (c >= MAV_CMD_HSV_INJECT_GUST && c <= MAV_CMD_HSV_INJECT_LINK_DROP) {
        on_injection(gs, st, req, &cmd);
        return;
    }
    int used = command_params(c);
    int bad = nonfinite_param(used, &cmd);
    int reference = c == CMD_DO_CHANGE_SPEED || c == CMD_DO_CHANGE_ALTITUDE || c == CMD_GUIDED_CHANGE_SPEED ||
                    c == CMD_GUIDED_CHANGE_ALTITUDE;
    if (!reference && !bad && used >= 0) {
        if (c == CMD_SET_MESSAGE_INTERVAL) {
            on_set_interval(gs, st, req, &cmd);
        } else if (c == CMD_GET_MESSAGE_INTERVAL) {
            on_get_interval(gs, st, req, &cmd);
        } else {
            on_request(gs, st, req, &cmd);
        }
        return;
    }
    /* GcsCommands.on_reference_or_refused: ACKed, the reason (or acceptance note) first, counted */
    char reason[400] = "";
    uint8_t result;
    if (used < 0) {
        result = MAV_RESULT_UNSUPPORTED;
        FC->summary.commands_unsupported++;
        if (!told_unsupported(gs, c)) {
            snprintf(reason, sizeof reason, "command %u unsupported", (unsigned)c);
        }
    } else if (bad) {
        result = MAV_RESULT_DENIED;
        if (reference) {
            snprintf(reason, sizeof reason, "reference refused: param%d is not finite", bad);
        } else {
            snprintf(reason, sizeof reason, "command %u refused: param%d is not finite", (unsigned)c, bad);
        }
    } else {
        result = reference_command(&cmd, reason, sizeof reason);
    }
    int accepted = result == MAV_RESULT_ACCEPTED;
    if (reference) {
        if (accepted) {
            FC->summary.commands_accepted++;
        } else {
            FC->summary.commands_refused++;
        }
    }
    if (reason[0]) {
        fc_gs_statustext(accepted ? 6 : 4, "%s", reason);
    }
    ack(gs, st, req, c, result);
}

static void on_param_set(fc_gs *gs, const mavlink_message_t *req) {
    mavlink_param_set_t ps;
    mavlink_msg_param_set_decode(req, &ps);
    char name[17];
    int clean = param_name(ps.param_id, name);
    int i = clean ? param_index(gs, name) : -1;
    if (i < 0) {
        fc_gs_statustext(4, "unknown parameter %s", name);
        return;
    }
    fc_param *p = &gs->params[i];
    double value = (double)ps.param_value;
    int refused = !(isfinite(value) && p->minimum <= value && value <= p->maximum);
    if (refused) {
        fc_gs_statustext(4, "%s=%g refused: outside [%g, %g] %s", name, value, p->minimum, p->maximum, p->unit);
    } else {
        apply_param(gs, i, value);
    }
    mavlink_message_t msg;
    param_value_msg(gs, i, &msg);
    broadcast(gs, &msg);
    if (!refused && strncmp(name, "HSV_START_", 10) == 0) {
        gs->nav.start = start_point(gs);
        home_position(gs, &msg);
        broadcast(gs, &msg);
    }
}

static void on_message(fc_gs *gs, fc_station *st, const mavlink_message_t *msg, int authenticated, double now) {
    int authentic = authenticated || !gs->guard.enabled;
    if (authentic) {
        st->last_heard_s = now;
        st->heard = 1;
        gs->gcs_last_heard_s = now;
        st->lost_reported = 0;
        gs->gcs_ever_heard = 1;
        fc_failsafe_clear(FC_FAILSAFE_GCS_LOST, "gcs_lost", now, "ground station back");
    }
    uint32_t id = msg->msgid;
    if ((id == MAVLINK_MSG_ID_COMMAND_LONG || id == MAVLINK_MSG_ID_COMMAND_INT || id == MAVLINK_MSG_ID_PARAM_SET ||
         id == MAVLINK_MSG_ID_SET_MODE) &&
        !authentic) {
        FC->summary.commands_unauthenticated++;
        return;
    }
    mavlink_message_t out;
    switch (id) {
    case MAVLINK_MSG_ID_COMMAND_LONG:
        on_command(gs, st, msg);
        break;
    case MAVLINK_MSG_ID_COMMAND_INT: {
        mavlink_command_int_t ci;
        mavlink_msg_command_int_decode(msg, &ci);
        ack(gs, st, msg, ci.command, MAV_RESULT_COMMAND_LONG_ONLY);
        break;
    }
    case MAVLINK_MSG_ID_MISSION_REQUEST_LIST: {
        mavlink_mission_request_list_t rl;
        mavlink_msg_mission_request_list_decode(msg, &rl);
        mavlink_msg_mission_count_pack_status(FC_SYSTEM_ID, FC_COMPONENT_ID, &gs->tx, &out, msg->sysid, msg->compid,
                                              0, rl.mission_type);
        send_to(gs, st, &out);
        break;
    }
    case MAVLINK_MSG_ID_PARAM_REQUEST_LIST:
        for (int i = 0; i < gs->n_params; i++) {
            param_value_msg(gs, i, &out);
            send_to(gs, st, &out);
        }
        break;
    case MAVLINK_MSG_ID_PARAM_REQUEST_READ: {
        mavlink_param_request_read_t rr;
        mavlink_msg_param_request_read_decode(msg, &rr);
        char name[17];
        int i = param_name(rr.param_id, name) ? param_index(gs, name) : -1;
        if (i < 0 && rr.param_index >= 0 && rr.param_index < gs->n_params) {
            i = rr.param_index;
        }
        if (i >= 0) {
            param_value_msg(gs, i, &out);
            send_to(gs, st, &out);
        }
        break;
    }
    case MAVLINK_MSG_ID_PARAM_SET:
        on_param_set(gs, msg);
        break;
    default:
        break;
    }
}

typedef struct {
    fc_gs *gs;
    fc_station *st;
    double now;
} msg_ctx;

static void station_message(void *ctx, const mavlink_message_t *msg, int authenticated) {
    msg_ctx *c = ctx;
    on_message(c->gs, c->st, msg, authenticated, c->now);
}

/* ------------------------------------------------------------------------------------------ the port */

void fc_gs_init(fc_gs *gs) {
    const fc_config *cfg = &FC->cfg;
    memset(gs, 0, sizeof *gs);
    gs->listen_fd = -1;
    for (int i = 0; i < FC_MAX_STATIONS; i++) {
        gs->stations[i].fd = -1;
        gs->stations[i].out = out_buffers[i];
    }
    if (cfg->have_signing_key) {
        fc_guard_init(&gs->guard, cfg->signing_key, FC_POLICY_COMMANDS, 0, 0);
    }
    add_param(gs, "HSV_PLANT_TMO", cfg->plant_timeout_s, 0.1, 600.0, "s", 0);
    add_param(gs, "HSV_GCS_TMO", cfg->gcs_timeout_s, 0.5, 600.0, "s", 0);
    add_param(gs, "HSV_GS_RATE", cfg->gs_stream_hz, 0.1, 50.0, "Hz", 0);
    add_param(gs, "HSV_START_LAT", cfg->start_lat, -90.0, 90.0, "deg", 0);
    add_param(gs, "HSV_START_LON", cfg->start_lon, -180.0, 180.0, "deg", 0);
    add_param(gs, "HSV_START_HDG", cfg->start_heading, 0.0, 360.0, "deg", 0);
    const hsv_tables *t = &FC->tables;
    add_param(gs, "HSV_RATE_V_UP", t->velocity.rate_up, 0.1, 100.0, "ft/s^2", 1);
    add_param(gs, "HSV_RATE_V_DN", t->velocity.rate_down, 0.1, 100.0, "ft/s^2", 2);
    add_param(gs, "HSV_RATE_H_UP", t->altitude.rate_up, 0.1, 500.0, "ft/s", 3);
    add_param(gs, "HSV_RATE_H_DN", t->altitude.rate_down, 0.1, 500.0, "ft/s", 4);
    gs->nav.start = start_point(gs);
    gs->nav.step = -1;
}

int fc_gs_listen(fc_gs *gs, char *err, size_t err_len) {
    const fc_config *cfg = &FC->cfg;
    struct addrinfo hints, *res = NULL;
    memset(&hints, 0, sizeof hints);
    hints.ai_family = AF_INET;
    hints.ai_socktype = SOCK_STREAM;
    hints.ai_flags = AI_PASSIVE;
    char port[16];
    snprintf(port, sizeof port, "%d", cfg->gs_port);
    int rc = getaddrinfo(cfg->gs_host, port, &hints, &res);
    if (rc != 0 || res == NULL) {
        snprintf(err, err_len, "cannot resolve the ground-station address %s: %s", cfg->gs_host, gai_strerror(rc));
        return -1;
    }
    int fd = socket(AF_INET, SOCK_STREAM | SOCK_NONBLOCK | SOCK_CLOEXEC, 0);
    int one = 1;
    if (fd < 0 || setsockopt(fd, SOL_SOCKET, SO_REUSEADDR, &one, sizeof one) != 0 ||
        bind(fd, res->ai_addr, res->ai_addrlen) != 0 || listen(fd, 8) != 0) {
        snprintf(err, err_len, "cannot listen on %s:%d: %s", cfg->gs_host, cfg->gs_port, strerror(errno));
        if (fd >= 0) {
            close(fd);
        }
        freeaddrinfo(res);
        return -1;
    }
    freeaddrinfo(res);
    struct sockaddr_in addr;
    socklen_t len = sizeof addr;
    getsockname(fd, (struct sockaddr *)&addr, &len);
    gs->listen_fd = fd;
    gs->port = ntohs(addr.sin_port);
    return gs->port;
}

void fc_gs_accept(fc_gs *gs) {
    int fd = accept4(gs->listen_fd, NULL, NULL, SOCK_NONBLOCK | SOCK_CLOEXEC);
    if (fd < 0) {
        return;
    }
    int one = 1;
    setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
    reap(gs);
    fc_station *st = NULL;
    for (int i = 0; i < FC_MAX_STATIONS && st == NULL; i++) {
        if (!gs->stations[i].used) {
            st = &gs->stations[i];
        }
    }
    if (st == NULL) {
        close(fd); /* every slot taken */
        return;
    }
    uint8_t *out = st->out;
    memset(st, 0, sizeof *st);
    st->out = out;
    st->fd = fd;
    st->used = 1;
    st->order = gs->next_order++;
    double now = fc_mono();
    st->last_heard_s = now;
    st->last_bytes_s = now;
    fc_intake_init(&st->intake, st->inbuf, sizeof st->inbuf, &gs->counters, gs->guard.enabled ? &gs->guard : NULL);
    FC->summary.gs_clients++;
    mavlink_message_t hb;
    fc_gs_heartbeat(gs, &hb);
    send_to(gs, st, &hb);
}

void fc_gs_readable(fc_gs *gs, fc_station *st) {
    uint8_t data[FC_GS_READ_BYTES];
    ssize_t n = recv(st->fd, data, sizeof data, MSG_DONTWAIT);
    if (n < 0 && (errno == EAGAIN || errno == EWOULDBLOCK || errno == EINTR)) {
        return;
    }
    if (n <= 0) {
        fc_intake_flush(&st->intake, NULL, NULL); /* counted; what it held is not acted on */
        drop(st);
        reap(gs);
        return;
    }
    double now = fc_mono();
    st->last_bytes_s = now;
    msg_ctx ctx = {gs, st, now};
    fc_intake_feed(&st->intake, data, (size_t)n, station_message, &ctx);
    reap(gs);
}

/* gs_port.StationPort.send_telemetry: HSV_TELEMETRY (packed once, framed for each) for every station that asked
 * for this step (step % every == 0), appended to its ordered backlog as the open batch (written when full, or by
 * the next write, or by fc_gs_periodic when TELEMETRY_BATCH_PERIOD_S old); a frame the backlog has no room for
 * (TELEMETRY_BACKLOG_BYTES) is counted, never the station's link, and told once per station */
void fc_gs_telemetry(fc_gs *gs, const fc_sample *s) {
    int packed = 0;
    mavlink_message_t msg;
    uint8_t buf[MAVLINK_MAX_PACKET_LEN];
    double now = 0.0;
    for (int i = 0; i < FC_MAX_STATIONS; i++) {
        fc_station *st = &gs->stations[i];
        if (!fc_gs_station_pollable(st) || st->telemetry_every <= 0 || s->step % st->telemetry_every != 0) {
            continue;
        }
        if (!packed) {
            float w[6];
            for (int k = 0; k < 6; k++) {
                w[k] = f32(s->w[k]);
            }
            mavlink_msg_hsv_telemetry_pack_status(
                FC_SYSTEM_ID, FC_COMPONENT_ID, &gs->tx, &msg, s->t_s, (uint32_t)s->step, s->x[0], s->x[1], s->x[2],
                s->x[3], s->x[4], s->x[5], s->x[6], s->x[7], s->x[8], s->phi, s->delta_e_rad, s->reference_altitude_ft,
                s->reference_velocity_ftps, s->commanded_altitude_ft, s->commanded_velocity_ftps, s->lyapunov,
                f32(s->dwell_elapsed_s), f32(s->dwell_required_s), w, f32(s->compute_us), (uint8_t)s->mode,
                (uint8_t)s->mode_proposed, (uint8_t)s->waiting, (uint8_t)s->flags, (uint32_t)s->switches,
                (uint32_t)s->deadline_misses, (uint8_t)s->injection, f32(s->cycle_us), f32(s->t_portion_elapsed_s),
                (uint32_t)s->t_portion_switches, (uint8_t)s->switch_allowed, f32(s->truth[0]), f32(s->truth[1]),
                f32(s->truth[2]), f32(s->truth[3]));
            now = fc_mono();
            packed = 1;
        }
        uint16_t n = station_frame(st, &msg, buf);
        if (st->out_len + n > FC_TELEMETRY_BACKLOG || !append(st, buf, n)) {
            st->telemetry_dropped++;
            FC->summary.gs_telemetry_dropped++;
            if (st->telemetry_dropped == 1) {
                fc_gs_statustext(4, "telemetry to a ground station dropped from step %lld: its backlog is full "
                                    "(counted in gs_telemetry_dropped)", (long long)s->step);
            }
            continue;
        }
        if (st->held_frames == 0) {
            st->held_since_s = now;
        }
        st->held_frames++;
        FC->summary.gs_telemetry_sent++;
        if (st->held_frames >= FC_TELEMETRY_BATCH_MAX && !flush_station(st)) {
            drop(st);
        }
    }
    reap(gs);
}

/* GroundStationConnection.release_due: a backlog with no open batch, or a batch that is full or old */
static int release_due(const fc_station *st, double now) {
    if (st->held_frames == 0) {
        return st->out_len > 0;
    }
    return st->held_frames >= FC_TELEMETRY_BATCH_MAX || now - st->held_since_s >= FC_TELEMETRY_BATCH_PERIOD_S;
}

/* StreamSchedule.due: the station's messages due at now, DUE_SLACK_S early (bit k for FC_SCHEDULED[k]), each
 * then scheduled one interval after its last time, or after now when that has passed (a stopped one never) */
static unsigned due_messages(const fc_gs *gs, fc_station *st, double now) {
    if (now + DUE_SLACK_S < st->wake_s) {
        return 0;
    }
    unsigned due = 0;
    double wake = INFINITY;
    for (int k = 0; k < FC_N_SCHEDULED; k++) {
        double due_s = st->next_s[k];
        if (!(now + DUE_SLACK_S < due_s)) {
            double iv = interval_s(gs, st, k);
            if (iv < 0.0) {
                st->next_s[k] = INFINITY;
            } else {
                due |= 1u << k;
                st->next_s[k] = due_s + iv > now ? due_s + iv : now + iv;
            }
        }
        if (st->next_s[k] < wake) {
            wake = st->next_s[k];
        }
    }
    st->wake_s = wake;
    return due;
}

/* GroundStationServer.stream: each station the streamed messages due to it, in FC_SCHEDULED order, each message
 * built once for all; the step's before the first step are skipped (their time goes by) */
static void stream(fc_gs *gs, double now) {
    mavlink_message_t status[N_STATUS_STREAM], step[N_STREAM];
    unsigned built = 0; /* bit k: FC_SCHEDULED[k] built (the step's all at once) */
    for (int i = 0; i < FC_MAX_STATIONS; i++) {
        fc_station *st = &gs->stations[i];
        if (!fc_gs_station_pollable(st)) {
            continue;
        }
        unsigned due = due_messages(gs, st, now);
        for (int k = 0; k < FC_N_SCHEDULED && due; k++) {
            if (!(due & (1u << k))) {
                continue;
            }
            if (k < N_STATUS_STREAM) {
                if (!(built & (1u << k))) {
                    message_now(gs, FC_SCHEDULED[k], &status[k]);
                    built |= 1u << k;
                }
                send_to(gs, st, &status[k]);
            } else if (FC->have_last) {
                if (!(built & (1u << N_STATUS_STREAM))) {
                    stream_messages(gs, &FC->last, step);
                    built |= 1u << N_STATUS_STREAM;
                }
                send_to(gs, st, &step[k - N_STATUS_STREAM]);
            }
        }
    }
}

int fc_gs_periodic(fc_gs *gs, double now, mavlink_message_t *hb_out) {
    int hb = 0;
    mavlink_message_t msg;
    if (now >= gs->next_hb_s) {
        gs->next_hb_s = now + FC->cfg.heartbeat_period_s;
        fc_gs_heartbeat(gs, &msg);
        broadcast(gs, &msg);
        hb = 1;
    }
    double gcs_tmo = fc_param_value(gs, "HSV_GCS_TMO");
    for (int i = 0; i < FC_MAX_STATIONS; i++) {
        fc_station *st = &gs->stations[i];
        if (!fc_gs_station_pollable(st)) {
            continue;
        }
        if (!st->lost_reported && now - st->last_heard_s > gcs_tmo) {
            st->lost_reported = 1;
            fc_gs_statustext(4, "ground station silent: reference holds");
        }
        if (st->intake.len > 0 && now - st->last_bytes_s > 0.1) {
            msg_ctx ctx = {gs, st, now};
            fc_intake_flush(&st->intake, station_message, &ctx); /* an idle stream with a false start held back */
        }
    }
    if (gs->gcs_ever_heard && !(FC->failsafe_bits & FC_FAILSAFE_GCS_LOST)) {
        int heard = 0;
        for (int i = 0; i < FC_MAX_STATIONS; i++) {
            const fc_station *st = &gs->stations[i];
            heard |= fc_gs_station_pollable(st) && st->heard && !st->lost_reported;
        }
        if (!heard) {
            char text[200];
            snprintf(text, sizeof text,
                     "ground station lost (%g s without an authenticated message): holding the current reference",
                     gcs_tmo);
            FC->summary.gcs_losses++;
            fc_failsafe_engage(FC_FAILSAFE_GCS_LOST, "gcs_lost", now, now - gs->gcs_last_heard_s, text);
        }
    }
    if (FC->have_last) {
        track(gs, &FC->last);
    }
    stream(gs, now);
    double due_s = gs->next_hb_s;
    for (int i = 0; i < FC_MAX_STATIONS; i++) {
        fc_station *st = &gs->stations[i];
        if (!fc_gs_station_pollable(st)) {
            continue;
        }
        if (st->wake_s < due_s) {
            due_s = st->wake_s;
        }
        if (release_due(st, now)) {
            if (!flush_station(st)) {
                drop(st);
            }
        } else if (st->held_frames > 0 && st->held_since_s + FC_TELEMETRY_BATCH_PERIOD_S < due_s) {
            due_s = st->held_since_s + FC_TELEMETRY_BATCH_PERIOD_S;
        }
    }
    reap(gs);
    gs->next_due_s = due_s;
    if (hb && hb_out != NULL) {
        fc_gs_heartbeat(gs, hb_out); /* the same heartbeat, for the plant (packed again there) */
    }
    return hb;
}

void fc_gs_flush_pending(fc_gs *gs) {
    for (int i = 0; i < FC_MAX_STATIONS; i++) {
        if (fc_gs_station_pollable(&gs->stations[i])) {
            fc_intake_flush(&gs->stations[i].intake, NULL, NULL);
        }
    }
}

void fc_gs_link_report(fc_gs *gs) {
    fc_summary *s = &FC->summary;
    s->gs_link_set = 1;
    s->gs_frames = gs->counters;
    s->gs_link_signing = gs->guard.enabled;
    s->gs_signing = gs->guard.counters;
}

void fc_gs_close(fc_gs *gs) {
    fc_gs_flush_pending(gs);
    fc_gs_link_report(gs);
    /* send every station's backlog (up to 1 s each), then drop them */
    for (int i = 0; i < FC_MAX_STATIONS; i++) {
        fc_station *st = &gs->stations[i];
        if (!fc_gs_station_pollable(st)) {
            continue;
        }
        double deadline = fc_mono() + 1.0;
        while (st->out_len > 0 && fc_mono() < deadline) {
            ssize_t n = send(st->fd, st->out + st->out_head, st->out_len, MSG_NOSIGNAL | MSG_DONTWAIT);
            if (n > 0) {
                st->out_head += (size_t)n;
                st->out_len -= (size_t)n;
                continue;
            }
            if (n < 0 && errno != EAGAIN && errno != EWOULDBLOCK && errno != EINTR) {
                break;
            }
            struct pollfd pfd = {st->fd, POLLOUT, 0};
            fc_poll(&pfd, 1, deadline - fc_mono());
        }
        drop(st);
    }
    reap(gs);
    if (gs->listen_fd >= 0) {
        close(gs->listen_fd);
        gs->listen_fd = -1;
    }
}
