/*
 * repr.c: a double as Python's repr() writes it (the flight log's and the JSON lines' number format).
 *
 * Python's repr is the shortest decimal string that reads back to the same double (David Gay's
 * mode 0), in fixed notation when the decimal point position decpt (value = 0.d1d2... x 10^decpt)
 * is in (-4, 16], otherwise in exponent notation with at least two exponent digits; a fixed-notation
 * integer keeps ".0". The shortest digits are found with the C library's correctly rounded %.*e
 * and strtod: the fewest significant digits whose nearest decimal reads back exactly (a binary
 * search from 15 digits down for the short ones; 16 or 17 digits for the rest).
 */
#include "hsv_fsw.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static int reads_back(const char *digits, int decpt, double v) {
    char buf[48];
    size_t n = 0;
    buf[n++] = digits[0];
    buf[n++] = '.';
    for (const char *d = digits + 1; *d; d++) {
        buf[n++] = *d;
    }
    buf[n++] = 'e';
    int e = decpt - 1;
    if (e < 0) {
        buf[n++] = '-';
        e = -e;
    }
    char rev[8];
    int k = 0;
    do {
        rev[k++] = (char)('0' + e % 10);
        e /= 10;
    } while (e > 0);
    while (k > 0) {
        buf[n++] = rev[--k];
    }
    buf[n] = '\0';
    return strtod(buf, NULL) == v;
}

/* the p-digit decimal one unit above (dir 1) or below (dir -1) digits[0..p) */
static void neighbour(const char *digits, int decpt, int p, int dir, char out[24], int *out_decpt) {
    memcpy(out, digits, (size_t)p + 1);
    *out_decpt = decpt;
    int i = p - 1;
    if (dir > 0) {
        while (i >= 0 && out[i] == '9') {
            out[i--] = '0';
        }
        if (i >= 0) {
            out[i]++;
        } else {
            out[0] = '1';
            *out_decpt = decpt + 1;
        }
        return;
    }
    while (i >= 0 && out[i] == '0') {
        out[i--] = '9';
    }
    out[i]--; /* digits[0] is never 0: i >= 0 here */
    if (out[0] == '0') {
        memmove(out, out + 1, (size_t)p - 1);
        out[p - 1] = '9';
        *out_decpt = decpt - 1;
    }
}

/* the n-digit decimal one unit above, or else one unit below, digits (decimal point *decpt): 1 when it reads back
 * to v, and digits and *decpt then hold it */
static int neighbour_reads_back(char digits[24], int n, int *decpt, double v) {
    for (int dir = 1; dir >= -1; dir -= 2) {
        char other[24];
        int other_decpt;
        neighbour(digits, *decpt, n, dir, other, &other_decpt);
        if (reads_back(other, other_decpt, v)) {
            memcpy(digits, other, (size_t)n + 1);
            *decpt = other_decpt;
            return 1;
        }
    }
    return 0;
}

/* the shortest digits of v > 0 with p significant digits (p in 1..17): the nearest p-digit decimal,
 * or when it does not read back (the wide side of a power of two) a neighbour that does; 1 when found */
static int try_digits(double v, int p, char digits[24], int *decpt) {
    char buf[40];
    snprintf(buf, sizeof buf, "%.*e", p - 1, v);
    /* buf: d[.ddd]e[+-]XX */
    const char *s = buf;
    int n = 0;
    for (; *s != 'e'; s++) {
        if (*s != '.') {
            digits[n++] = *s;
        }
    }
    digits[n] = '\0';
    *decpt = atoi(s + 1) + 1;
    if (strtod(buf, NULL) == v) {
        return 1;
    }
    return neighbour_reads_back(digits, n, decpt, v);
}

/* p-digit candidate from the 17 correctly rounded digits d17 (decimal point d17_decpt): 1 when the
 * nearest p-digit decimal to a, or a neighbour of it, reads back to a. The 17 digits round to the
 * nearest p digits exactly unless their tail is a bare 5 (a tie in d17 that a need not be): then the
 * library rounds a itself. */
static int candidate(double a, const char d17[18], int d17_decpt, int p, char digits[24], int *decpt) {
    if (p >= 17) {
        memcpy(digits, d17, 18);
        *decpt = d17_decpt;
        return 1;
    }
    int tie = d17[p] == '5';
    for (int i = p + 1; tie && i < 17; i++) {
        tie = d17[i] == '0';
    }
    if (tie) {
        return try_digits(a, p, digits, decpt);
    }
    memcpy(digits, d17, (size_t)p);
    digits[p] = '\0';
    *decpt = d17_decpt;
    if (d17[p] >= '5') {
        char up[24];
        int up_decpt;
        neighbour(digits, *decpt, p, 1, up, &up_decpt);
        memcpy(digits, up, (size_t)p + 1);
        *decpt = up_decpt;
    }
    if (reads_back(digits, *decpt, a)) {
        return 1;
    }
    return neighbour_reads_back(digits, p, decpt, a);
}

/* the shortest digits of a > 0 that read back (whether p digits can is monotone in p: search) */
static void shortest(double a, char digits[24], int *decpt) {
    char buf[40], d17[18];
    snprintf(buf, sizeof buf, "%.16e", a);
    int n = 0;
    const char *s = buf;
    for (; *s != 'e'; s++) {
        if (*s != '.') {
            d17[n++] = *s;
        }
    }
    d17[n] = '\0';
    int d17_decpt = atoi(s + 1) + 1;
    if (!candidate(a, d17, d17_decpt, 16, digits, decpt)) {
        candidate(a, d17, d17_decpt, 17, digits, decpt);
        return;
    }
    char d2[24];
    int e2;
    if (!candidate(a, d17, d17_decpt, 15, d2, &e2)) {
        return; /* 16 digits (the usual case of a computed value) */
    }
    int lo = 1, hi = 15;
    while (lo < hi) {
        int mid = (lo + hi) / 2;
        if (candidate(a, d17, d17_decpt, mid, d2, &e2)) {
            hi = mid;
        } else {
            lo = mid + 1;
        }
    }
    candidate(a, d17, d17_decpt, hi, digits, decpt);
}

static size_t put(char *out, size_t cap, size_t pos, char ch) {
    if (pos + 1 < cap) {
        out[pos] = ch;
    }
    return pos + 1;
}

size_t hsv_repr_double(double v, char *out, size_t cap) {
    if (cap == 0) {
        return 0;
    }
    if (isnan(v)) {
        return (size_t)snprintf(out, cap, "nan");
    }
    if (isinf(v)) {
        return (size_t)snprintf(out, cap, v > 0 ? "inf" : "-inf");
    }
    if (v == 0.0) {
        return (size_t)snprintf(out, cap, signbit(v) ? "-0.0" : "0.0");
    }
    char digits[24];
    int decpt = 0;
    double a = fabs(v);
    if (a < 9007199254740992.0 && a == floor(a)) {
        /* an integer below 2^53: its own digits are the shortest */
        char buf[24];
        int n = snprintf(buf, sizeof buf, "%.0f", a);
        decpt = n;
        while (n > 1 && buf[n - 1] == '0') {
            n--;
        }
        memcpy(digits, buf, (size_t)n);
        digits[n] = '\0';
    } else {
        shortest(a, digits, &decpt);
    }
    size_t nd = strlen(digits);
    while (nd > 1 && digits[nd - 1] == '0') {
        digits[--nd] = '\0';
    }
    size_t pos = 0;
    if (v < 0) {
        pos = put(out, cap, pos, '-');
    }
    if (decpt <= -4 || decpt > 16) {
        pos = put(out, cap, pos, digits[0]);
        if (nd > 1) {
            pos = put(out, cap, pos, '.');
            for (size_t i = 1; i < nd; i++) {
                pos = put(out, cap, pos, digits[i]);
            }
        }
        int e = decpt - 1;
        pos = put(out, cap, pos, 'e');
        pos = put(out, cap, pos, e < 0 ? '-' : '+');
        char eb[16];
        snprintf(eb, sizeof eb, "%02d", e < 0 ? -e : e);
        for (const char *p = eb; *p; p++) {
            pos = put(out, cap, pos, *p);
        }
    } else if (decpt <= 0) {
        pos = put(out, cap, pos, '0');
        pos = put(out, cap, pos, '.');
        for (int i = 0; i < -decpt; i++) {
            pos = put(out, cap, pos, '0');
        }
        for (size_t i = 0; i < nd; i++) {
            pos = put(out, cap, pos, digits[i]);
        }
    } else if ((size_t)decpt < nd) {
        for (size_t i = 0; i < nd; i++) {
            if (i == (size_t)decpt) {
                pos = put(out, cap, pos, '.');
            }
            pos = put(out, cap, pos, digits[i]);
        }
    } else {
        for (size_t i = 0; i < nd; i++) {
            pos = put(out, cap, pos, digits[i]);
        }
        for (size_t i = nd; i < (size_t)decpt; i++) {
            pos = put(out, cap, pos, '0');
        }
        pos = put(out, cap, pos, '.');
        pos = put(out, cap, pos, '0');
    }
    out[pos < cap ? pos : cap - 1] = '\0';
    return pos;
}
