/*
 * fc_wire.c: bytes in and out of a MAVLink 2 link.
 *
 * The intake is interfaces/frames.py's FrameIntake: it finds frame starts itself, a candidate whose
 * CRC fails (or whose id is unknown, so its CRC cannot be checked) costs one byte and scanning resumes
 * after its start marker, a candidate whose CRC passed but whose signature is refused is dropped
 * whole, and every byte is accounted for (bytes_in = bytes_accepted + bytes_discarded + pending).
 * The signature check is the C library's mavlink_signature_check (signature first, then the stream's
 * timestamp: a forged frame never touches the stream table), under the policies of
 * interfaces/signing.py: STRICT (everything signed, the plant link) and COMMAND_LINK_POLICY (HEARTBEAT
 * and the parameter reads may come unsigned, the ground-station port).
 */
#define _GNU_SOURCE
#include "fc.h"

#include <errno.h>
#include <poll.h>
#include <signal.h>
#include <string.h>
#include <time.h>

#define MAGIC_V1 0xFE
#define MAGIC_V2 0xFD

volatile int fc_stop_signal = 0;

double fc_mono(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + (double)ts.tv_nsec * 1e-9;
}

double fc_perf(void) { return fc_mono(); }

double fc_wall(void) {
    struct timespec ts;
    clock_gettime(CLOCK_REALTIME, &ts);
    return (double)ts.tv_sec + (double)ts.tv_nsec * 1e-9;
}

uint64_t fc_signing_now(void) {
    struct timespec ts;
    clock_gettime(CLOCK_REALTIME, &ts);
    int64_t s = (int64_t)ts.tv_sec - 1420070400;
    if (s < 0) {
        return 0;
    }
    return (uint64_t)s * 100000u + (uint64_t)ts.tv_nsec / 10000u;
}

int fc_poll(void *fds, unsigned long n, double timeout_s) {
    sigset_t open_mask;
    sigemptyset(&open_mask);
    if (timeout_s < 0) {
        timeout_s = 0;
    }
    struct timespec ts;
    ts.tv_sec = (time_t)timeout_s;
    ts.tv_nsec = (long)((timeout_s - (double)ts.tv_sec) * 1e9);
    if (ts.tv_nsec >= 1000000000L) {
        ts.tv_nsec = 999999999L;
    }
    return ppoll((struct pollfd *)fds, (nfds_t)n, &ts, &open_mask);
}

uint64_t fc_intake_rejected(const fc_counters *c) {
    return c->garbage + c->bad_header + c->bad_crc + c->unknown_id + c->bad_signature + c->bad_payload + c->truncated;
}

uint64_t fc_sign_rejected(const fc_sign_counters *c) {
    return c->unsigned_refused + c->bad_signature + c->replay + c->stale;
}

void fc_intake_init(fc_intake *in, uint8_t *buf, size_t cap, fc_counters *counters, fc_guard *guard) {
    in->buf = buf;
    in->cap = cap;
    in->len = 0;
    in->in_garbage = 0;
    in->counters = counters;
    in->guard = guard;
}

void fc_guard_init(fc_guard *g, const uint8_t key[32], int policy, uint8_t link_id, int sign_outgoing) {
    memset(g, 0, sizeof *g);
    g->enabled = 1;
    g->policy = policy;
    memcpy(g->signing.secret_key, key, 32);
    g->signing.link_id = link_id;
    g->signing.flags = sign_outgoing ? MAVLINK_SIGNING_FLAG_SIGN_OUTGOING : 0;
    g->signing.timestamp = fc_signing_now();
}

void fc_guard_tick(fc_guard *g) {
    uint64_t now = fc_signing_now();
    if (g->signing.timestamp < now) {
        g->signing.timestamp = now;
    }
}

uint16_t fc_to_bytes(mavlink_message_t *msg, uint8_t *out) { return mavlink_msg_to_send_buffer(out, msg); }

static int policy_allows_unsigned(int policy, uint32_t msgid) {
    if (policy == FC_POLICY_COMMANDS) {
        return msgid == MAVLINK_MSG_ID_HEARTBEAT || msgid == MAVLINK_MSG_ID_PARAM_REQUEST_READ ||
               msgid == MAVLINK_MSG_ID_PARAM_REQUEST_LIST;
    }
    return 0;
}

enum { DECODED = 0, DROP_BYTE = 1, DROP_FRAME = 2 };

/* one candidate frame of n bytes at p (its length from its header): the message, or what to drop */
static int decode(fc_intake *in, const uint8_t *p, size_t n, mavlink_message_t *msg, int *authenticated) {
    fc_counters *c = in->counters;
    int v2 = p[0] == MAGIC_V2;
    size_t header = v2 ? 10 : 6;
    uint8_t len = p[1];
    uint32_t msgid = v2 ? ((uint32_t)p[7] | ((uint32_t)p[8] << 8) | ((uint32_t)p[9] << 16)) : p[5];
    int signed_frame = v2 && (p[2] & MAVLINK_IFLAG_SIGNED);
    const mavlink_msg_entry_t *entry = mavlink_get_msg_entry(msgid);
    if (entry == NULL) {
        c->unknown_id++;
        return DROP_BYTE;
    }
    uint16_t crc = crc_calculate(p + 1, (uint16_t)(header - 1 + len));
    crc_accumulate(entry->crc_extra, &crc);
    uint16_t got = (uint16_t)(p[header + len] | (p[header + len + 1] << 8));
    if (crc != got) {
        c->bad_crc++;
        return DROP_BYTE;
    }
    memset(msg, 0, sizeof *msg);
    msg->magic = p[0];
    msg->len = len;
    if (v2) {
        msg->incompat_flags = p[2];
        msg->compat_flags = p[3];
        msg->seq = p[4];
        msg->sysid = p[5];
        msg->compid = p[6];
    } else {
        msg->seq = p[2];
        msg->sysid = p[3];
        msg->compid = p[4];
    }
    msg->msgid = msgid;
    memcpy(_MAV_PAYLOAD_NON_CONST(msg), p + header, len);
    msg->ck[0] = p[header + len];
    msg->ck[1] = p[header + len + 1];
    msg->checksum = got;
    if (signed_frame) {
        memcpy(msg->signature, p + header + len + 2, MAVLINK_SIGNATURE_BLOCK_LEN);
    }
    (void)n;
    *authenticated = 0;
    fc_guard *g = in->guard;
    if (g != NULL && g->enabled) {
        if (signed_frame) {
            fc_guard_tick(g); /* new streams are judged against max(our timestamp, the clock) */
            if (!mavlink_signature_check(&g->signing, &g->streams, msg)) {
                switch (g->signing.last_status) {
                case MAVLINK_SIGNING_STATUS_REPLAY:
                    g->counters.replay++;
                    break;
                case MAVLINK_SIGNING_STATUS_OLD_TIMESTAMP:
                case MAVLINK_SIGNING_STATUS_TOO_MANY_STREAMS:
                    g->counters.stale++;
                    break;
                default:
                    g->counters.bad_signature++;
                    break;
                }
                c->bad_signature++;
                return DROP_FRAME;
            }
            g->counters.accepted_signed++;
            *authenticated = 1;
        } else if (policy_allows_unsigned(g->policy, msgid)) {
            g->counters.accepted_unsigned++;
        } else {
            g->counters.unsigned_refused++;
            c->bad_signature++;
            return DROP_FRAME;
        }
    }
    return DECODED;
}

static size_t next_marker(const uint8_t *p, size_t n) {
    for (size_t i = 0; i < n; i++) {
        if (p[i] == MAGIC_V1 || p[i] == MAGIC_V2) {
            return i;
        }
    }
    return n;
}

/* the length of the frame whose first 3 bytes are at p; 0 when a v2 header has flags it does not know */
static size_t frame_length(const uint8_t *p) {
    if (p[0] == MAGIC_V1) {
        return 6u + p[1] + 2u;
    }
    if (p[2] & ~MAVLINK_IFLAG_SIGNED) {
        return 0;
    }
    return 10u + p[1] + 2u + ((p[2] & MAVLINK_IFLAG_SIGNED) ? MAVLINK_SIGNATURE_BLOCK_LEN : 0u);
}

static void drain(fc_intake *in, int final, fc_msg_fn fn, void *ctx) {
    fc_counters *c = in->counters;
    size_t pos = 0;
    mavlink_message_t msg;
    while (pos < in->len) {
        const uint8_t *p = in->buf + pos;
        size_t left = in->len - pos;
        size_t start = next_marker(p, left);
        if (start != 0) {
            if (!in->in_garbage) {
                c->garbage++;
                in->in_garbage = 1;
            }
            c->bytes_discarded += start;
            pos += start;
            continue;
        }
        in->in_garbage = 0;
        /* fewer than the 3 bytes that tell a frame's length count as a frame too short */
        size_t frame_len = left < 3 ? 3 : frame_length(p);
        if (frame_len == 0) {
            c->bad_header++;
            c->bytes_discarded++;
            pos++;
            continue;
        }
        if (left < frame_len) {
            if (!final) {
                break;
            }
            c->truncated++;
            c->bytes_discarded++;
            pos++;
            continue;
        }
        int authenticated = 0;
        int r = decode(in, p, frame_len, &msg, &authenticated);
        if (r != DECODED) {
            size_t drop = r == DROP_FRAME ? frame_len : 1u;
            c->bytes_discarded += drop;
            pos += drop;
            continue;
        }
        pos += frame_len;
        c->bytes_accepted += frame_len;
        c->accepted++;
        if (fn != NULL) {
            fn(ctx, &msg, authenticated);
        }
    }
    if (pos > 0) {
        memmove(in->buf, in->buf + pos, in->len - pos);
        in->len -= pos;
    }
}

void fc_intake_feed(fc_intake *in, const uint8_t *data, size_t n, fc_msg_fn fn, void *ctx) {
    if (n > in->cap - in->len) {
        n = in->cap - in->len; /* never: callers read at most what fits */
    }
    memcpy(in->buf + in->len, data, n);
    in->len += n;
    in->counters->bytes_in += n;
    drain(in, 0, fn, ctx);
}

void fc_intake_flush(fc_intake *in, fc_msg_fn fn, void *ctx) { drain(in, 1, fn, ctx); }
