/* The framer's scan in C: everything but NMEA sentences and comment lines.
 *
 * drivers/gnss/framer.py calls run() wherever its NMEA side has nothing to decide; run()
 * skips the noise, finds every UBX / RTCM3 candidate (the sync byte and the header rules:
 * reserved bits, a message number / class and id with a rule, a length the rule allows)
 * and decides it with exactly the rules of drivers/gnss/headers.py (the tables come from
 * there, see configure()): structure, then one checksum.  It returns as soon as the NMEA
 * side may have something to say (a '$' that may start a sentence, a '#' at a line start)
 * or a candidate needs bytes the buffer does not have yet (the Python path decides those).
 * Hand-written because no library frames UBX / RTCM3 in C: pyubx2 and pyrtcm are pure
 * Python and decode every field; this only checks structure, length and checksum.
 * CRC-24Q is RTCM 10403's (poly 0x864CFB, init 0, no reflection, no final XOR), the table
 * built from the polynomial at import; the tests compare it with anycrc's CRC24-LTE-A.
 * xor8() is NMEA's checksum, plausible() the header rules alone (for the tests).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <stdint.h>
#include <string.h>
#ifdef __SSE2__
#include <emmintrin.h>
#endif

enum { R_NONE, R_FIXED, R_COUNTED, R_STRINGS, R_MSM };
enum { U_NONE, U_FIXED, U_COUNT, U_REPEAT, U_TEXT };
#define RTCM_ROW 16 /* number, kind, lo, hi, params... */
#define UBX_ROW 8   /* key, kind, params... */
#define MAX_STEPS 10

typedef struct { int kind, lo, hi, p[RTCM_ROW - 4]; } RtcmRule;
typedef struct { int kind, p[UBX_ROW - 2]; } UbxRule;

static RtcmRule rtcm[4096];
static UbxRule *ubx_rules;
static int16_t ubx_index[65536];
static uint32_t crc_table[256];
static int configured;

/* the byte classes of the noise between candidates: 1 sync, 2 '$' or '#' */
static uint8_t byte_class[256];

static void build_crc(void) {
    for (uint32_t i = 0; i < 256; i++) {
        uint32_t c = i << 16;
        for (int k = 0; k < 8; k++)
            c = (c & 0x800000) ? ((c << 1) ^ 0x864CFB) : (c << 1);
        crc_table[i] = c & 0xFFFFFF;
    }
}

static uint32_t crc24q(const uint8_t *d, Py_ssize_t n) {
    uint32_t c = 0;
    for (Py_ssize_t i = 0; i < n; i++)
        c = ((c << 8) & 0xFFFFFF) ^ crc_table[((c >> 16) ^ d[i]) & 0xFF];
    return c;
}

/* Candidates closer together than the lengths they claim (headers built to pass the
 * structure checks, every few bytes) would make direct checksums quadratic.  Per scan (one
 * buffer), the direct checksums may cover a quarter of the buffer's length (about what a
 * prefix pass costs); after that each costs O(1)
 * from prefix states of the buffer, extended as far as needed:
 *   CRC-24Q is linear (init 0, no final XOR): crc(d[i:j]) = P[j] ^ P[i] * x^(8 (j - i)) mod G
 *   with P[k] = crc(d[0:k]); the multiplication by x^(8 L) is a linear map, kept as three
 *   byte tables for the last L;
 *   Fletcher over d[lo:hi]: a = S[hi] - S[lo], b = T[hi] - T[lo] - (hi - lo) S[lo] with
 *   S[k] = sum d[0:k], T[k] = sum S[1..k] (mod 2^32, a multiple of 256). */
typedef struct {
    long scan;             /* the framer's scan number: the buffer these belong to */
    Py_ssize_t len, upto, upto_sums;  /* P known for k <= upto, S and T for k <= upto_sums */
    long direct;           /* bytes the direct checksums may still cover */
    uint32_t *P, *S, *T;
    int mul_len;           /* the L of mul_table */
    uint32_t mul_table[3][256];
} Prefix;
static Prefix pre = {-1};

static uint32_t gf_mulmod(uint32_t a, uint32_t b) { /* a * b mod G, 24-bit polynomials */
    uint32_t r = 0;
    for (int k = 23; k >= 0; k--) {
        r = (r & 0x800000) ? ((r << 1) ^ 0x864CFB) & 0xFFFFFF : (r << 1) & 0xFFFFFF;
        if ((b >> k) & 1)
            r ^= a;
    }
    return r;
}

static void set_mul(int L) { /* the tables of v -> v * x^(8 L) mod G */
    uint32_t c = 1, x8 = 0x100; /* x^0, x^8 */
    for (int e = L; e; e >>= 1, x8 = gf_mulmod(x8, x8))
        if (e & 1)
            c = gf_mulmod(c, x8);
    for (int pos = 0; pos < 3; pos++)
        for (uint32_t b = 0; b < 256; b++)
            pre.mul_table[pos][b] = gf_mulmod(b << (8 * pos), c);
    pre.mul_len = L;
}

static int prefix_reset(long scan, Py_ssize_t len) {
    if (pre.scan == scan && pre.len == len)
        return 0;
    PyMem_Free(pre.P);
    PyMem_Free(pre.S);
    PyMem_Free(pre.T);
    pre.P = pre.S = pre.T = NULL;
    pre.scan = scan;
    pre.len = len;
    pre.upto = pre.upto_sums = 0;
    pre.direct = (long)(len / 4);
    return 0;
}

/* P up to k = upto (crc) or S, T (sums): each computed only for the checksum that needs it */
static int prefix_extend(const uint8_t *buf, Py_ssize_t upto, int sums) {
    uint32_t **first = sums ? &pre.S : &pre.P;
    Py_ssize_t *known = sums ? &pre.upto_sums : &pre.upto;
    if (*first == NULL) {
        size_t n = sizeof(uint32_t) * (size_t)(pre.len + 1);
        *first = PyMem_Malloc(n);
        if (*first == NULL)
            return -1;
        (*first)[0] = 0;
        if (sums) {
            pre.T = PyMem_Malloc(n);
            if (pre.T == NULL)
                return -1;
            pre.T[0] = 0;
        }
        *known = 0;
    }
    if (sums) {
        uint32_t *S = pre.S, *T = pre.T;
        for (Py_ssize_t k = *known; k < upto; k++) {
            S[k + 1] = S[k] + buf[k];
            T[k + 1] = T[k] + S[k + 1];
        }
    } else {
        uint32_t *P = pre.P;
        for (Py_ssize_t k = *known; k < upto; k++) {
            uint32_t c = P[k];
            P[k + 1] = ((c << 8) & 0xFFFFFF) ^ crc_table[((c >> 16) ^ buf[k]) & 0xFF];
        }
    }
    if (upto > *known)
        *known = upto;
    return 0;
}

/* crc24q(buf[i:j]); -1 when memory runs out */
static long crc_span(const uint8_t *buf, Py_ssize_t i, Py_ssize_t j) {
    if (j - i <= pre.direct) {
        pre.direct -= (long)(j - i);
        return (long)crc24q(buf + i, j - i);
    }
    if (prefix_extend(buf, j, 0) < 0)
        return -1;
    if (pre.mul_len != (int)(j - i))
        set_mul((int)(j - i));
    uint32_t v = pre.P[i];
    uint32_t m = pre.mul_table[0][v & 0xFF] ^ pre.mul_table[1][(v >> 8) & 0xFF] ^
                 pre.mul_table[2][(v >> 16) & 0xFF];
    return (long)(pre.P[j] ^ m);
}

/* fletcher over buf[lo:hi] as a | b << 8; -1 when memory runs out */
static long fletcher_span(const uint8_t *buf, Py_ssize_t lo, Py_ssize_t hi) {
    if (hi - lo <= pre.direct) {
        pre.direct -= (long)(hi - lo);
        unsigned a = 0, b = 0;
        for (Py_ssize_t i = lo; i < hi; i++) {
            a += buf[i];
            b += a;
        }
        return (long)((a & 0xFF) | (b & 0xFF) << 8);
    }
    if (prefix_extend(buf, hi, 1) < 0)
        return -1;
    uint32_t a = pre.S[hi] - pre.S[lo];
    uint32_t b = pre.T[hi] - pre.T[lo] - (uint32_t)(hi - lo) * pre.S[lo];
    return (long)((a & 0xFF) | (b & 0xFF) << 8);
}

/* nbits (<= 64) big-endian bits from bit `at` of d[0:n], zeros past n */
static uint64_t bits(const uint8_t *d, Py_ssize_t n, int at, int nbits) {
    if (nbits == 0)
        return 0;
    int first = at >> 3, last = (at + nbits - 1) >> 3; /* at most 9 bytes */
    unsigned __int128 v = 0;
    for (int k = first; k <= last; k++)
        v = (v << 8) | (k < n ? d[k] : 0);
    int tail = 7 - ((at + nbits - 1) & 7); /* bits after the field in its last byte */
    v >>= tail;
    return nbits == 64 ? (uint64_t)v : (uint64_t)v & ((UINT64_C(1) << nbits) - 1);
}

/* 1: fits, 0: does not, -1: the buffer ends before the bytes that tell */
static int rtcm_structure(const RtcmRule *r, const uint8_t *buf, Py_ssize_t p, int length,
                          Py_ssize_t end) {
    if (r->kind == R_MSM) {
        Py_ssize_t n = length < 30 ? length : 30;
        if (p + n > end)
            return -1;
        const uint8_t *d = buf + p;
        int sats = __builtin_popcountll(bits(d, n, 73, 64));
        int signals = __builtin_popcountll(bits(d, n, 137, 32));
        int cells = sats * signals;
        if (cells > 64 || 169 + cells > 8 * length)
            return 0;
        int set = cells ? __builtin_popcountll(bits(d, n, 169, cells)) : 0;
        long total = 169L + cells + (long)sats * r->p[0] + (long)set * r->p[1];
        return (total + 7) / 8 == length;
    }
    if (r->kind == R_COUNTED) { /* head_bits, per_bits, at, width, popcount */
        int at = r->p[2], width = r->p[3];
        Py_ssize_t lo = p + at / 8, hi = p + (at + width + 7) / 8;
        if (hi > end)
            return -1;
        uint64_t count = bits(buf + lo, hi - lo, at % 8, width);
        if (r->p[4])
            count = (uint64_t)__builtin_popcountll(count);
        long total = r->p[0] + (long)count * r->p[1];
        return (total + 7) / 8 == length;
    }
    if (r->kind == R_STRINGS) { /* most_each, nsteps, steps... */
        int at = 0, most = r->p[0], nsteps = r->p[1];
        for (int k = 0; k < nsteps; k++) {
            int step = r->p[2 + k];
            if (step) {
                at += step;
                continue;
            }
            if (at >= length)
                return 0;
            if (p + at >= end)
                return -1;
            int count = buf[p + at];
            if (count > most)
                return 0;
            at += 1 + count;
        }
        return at == length;
    }
    return 1; /* fixed: the bounds decided */
}

static int ubx_plausible(const UbxRule *r, int length) {
    const int *p = r->p;
    switch (r->kind) {
    case U_FIXED:
        for (int k = 0; k < p[0]; k++)
            if (p[1 + k] == length)
                return 1;
        return 0;
    case U_COUNT: { /* base, per, at: a count 0..255 */
        int base = p[0], per = p[1];
        return length >= base && (length - base) % per == 0 && (length - base) / per <= 255;
    }
    case U_REPEAT: /* base, per, most */
        return length >= p[0] && length <= p[2] && (length - p[0]) % p[1] == 0;
    case U_TEXT: /* most */
        return length <= p[0];
    }
    return 0;
}

/* 1 fits, 0 not, -1 needs more bytes */
static int ubx_structure(const UbxRule *r, const uint8_t *buf, Py_ssize_t q, int length,
                         Py_ssize_t end) {
    if (r->kind == U_COUNT) {
        Py_ssize_t at = q + r->p[2];
        if (at >= end)
            return -1;
        return r->p[0] + r->p[1] * buf[at] == length;
    }
    if (r->kind == U_TEXT || r->kind == U_REPEAT) {
        if (q + length > end)
            return -1;
        for (Py_ssize_t i = q; i < q + length; i++) {
            uint8_t b = buf[i];
            int ok = r->kind == U_TEXT ? (b == 9 || b == 10 || b == 13 || (b >= 0x20 && b <= 0x7E))
                                       : (b == 0 || (b >= 0x20 && b <= 0x7E));
            if (!ok)
                return 0;
        }
    }
    return 1;
}

/* the 5 header bytes at h: reserved bits zero and a length within the bounds of the rule of
 * the message number (length 0: the empty frame, any number) */
static int rtcm_plausible(const uint8_t *h) {
    if (h[1] & 0xFC)
        return 0;
    int length = (h[1] & 0x03) << 8 | h[2];
    if (!length)
        return 1;
    const RtcmRule *r = &rtcm[h[3] << 4 | h[4] >> 4];
    return length >= 2 && r->kind != R_NONE && length >= r->lo && length <= r->hi;
}

/* the 6 header bytes at h: sync, a class and id with a rule, a length it allows */
static int ubx_header(const uint8_t *h, int max_payload) {
    if (h[1] != 0x62)
        return 0;
    int idx = ubx_index[h[2] << 8 | h[3]];
    int length = h[4] | h[5] << 8;
    return idx >= 0 && length <= max_payload && ubx_plausible(&ubx_rules[idx], length);
}

/* the first byte at or after pos that is not noise (byte_class 0), or end: one by one for
 * the first 16 bytes (floods of sync bytes, '$' runs), then 16 bytes a step where SSE2 is
 * there (x86-64 always) */
static Py_ssize_t skip_noise(const uint8_t *buf, Py_ssize_t pos, Py_ssize_t end) {
    Py_ssize_t first = end - pos > 16 ? pos + 16 : end;
    while (pos < first && !byte_class[buf[pos]])
        pos++;
    if (pos < first || pos == end)
        return pos;
#ifdef __SSE2__
    const __m128i rtcm = _mm_set1_epi8((char)0xD3), ubx = _mm_set1_epi8((char)0xB5),
                  dollar = _mm_set1_epi8('$'), hash = _mm_set1_epi8('#');
    for (; pos + 16 <= end; pos += 16) {
        __m128i v = _mm_loadu_si128((const __m128i *)(buf + pos));
        __m128i hit = _mm_or_si128(_mm_or_si128(_mm_cmpeq_epi8(v, rtcm), _mm_cmpeq_epi8(v, ubx)),
                                   _mm_or_si128(_mm_cmpeq_epi8(v, dollar), _mm_cmpeq_epi8(v, hash)));
        int mask = _mm_movemask_epi8(hit);
        if (mask)
            return pos + __builtin_ctz((unsigned)mask);
    }
#endif
    while (pos < end && !byte_class[buf[pos]])
        pos++;
    return pos;
}

typedef struct {
    long ubx_frames, ubx_bad, rtcm_frames, rtcm_bad, binary, skipped, no_checksum;
} Counts;

enum { NOMEM = -3, NOISE = -2, WAIT = -1 };

/* the candidate at s: its stop (a frame), s + 1 (refused or bad checksum), NOISE (no
 * plausible header: an ordinary byte) or WAIT (the buffer ends before it is decided) */
static Py_ssize_t rtcm_at(const uint8_t *buf, Py_ssize_t s, Py_ssize_t end, Counts *c) {
    if (s + 5 > end)
        return WAIT;
    if (!rtcm_plausible(buf + s))
        return NOISE;
    int length = (buf[s + 1] & 0x03) << 8 | buf[s + 2];
    if (length) {
        const RtcmRule *r = &rtcm[buf[s + 3] << 4 | buf[s + 4] >> 4];
        int ok = rtcm_structure(r, buf, s + 3, length, end);
        if (ok < 0)
            return WAIT;
        if (!ok)
            return s + 1;
    }
    Py_ssize_t stop = s + 3 + length + 3;
    if (stop > end)
        return WAIT;
    long want = (long)buf[stop - 3] << 16 | (long)buf[stop - 2] << 8 | buf[stop - 1];
    long got = crc_span(buf, s, stop - 3);
    if (got < 0)
        return NOMEM;
    if (got != want) {
        c->rtcm_bad++;
        return s + 1;
    }
    c->rtcm_frames++;
    c->binary += stop - s;
    return stop;
}

static Py_ssize_t ubx_at(const uint8_t *buf, Py_ssize_t s, Py_ssize_t end, int max_payload,
                         Counts *c) {
    if (s + 6 > end)
        return WAIT;
    if (!ubx_header(buf + s, max_payload))
        return NOISE;
    int idx = ubx_index[buf[s + 2] << 8 | buf[s + 3]];
    int length = buf[s + 4] | buf[s + 5] << 8;
    int ok = ubx_structure(&ubx_rules[idx], buf, s + 6, length, end);
    if (ok < 0)
        return WAIT;
    if (!ok)
        return s + 1;
    Py_ssize_t stop = s + 8 + length;
    if (stop > end)
        return WAIT;
    long sums = fletcher_span(buf, s + 2, stop - 2);
    if (sums < 0)
        return NOMEM;
    if ((sums & 0xFF) != buf[stop - 2] || sums >> 8 != buf[stop - 1]) {
        c->ubx_bad++;
        return s + 1;
    }
    c->ubx_frames++;
    c->binary += stop - s;
    return stop;
}

static PyObject *run(PyObject *self, PyObject *args) {
    Py_buffer view;
    Py_ssize_t pos;
    int max_payload, max_line, line_start;
    long scan;
    if (!configured) {
        PyErr_SetString(PyExc_RuntimeError, "_binscan.configure() was not called");
        return NULL;
    }
    if (!PyArg_ParseTuple(args, "y*niilp", &view, &pos, &max_payload, &max_line, &scan,
                          &line_start))
        return NULL;
    const uint8_t *buf = view.buf;
    Py_ssize_t end = view.len;
    if (pos < 0 || pos > end) {
        PyBuffer_Release(&view);
        PyErr_SetString(PyExc_ValueError, "pos outside the buffer");
        return NULL;
    }
    prefix_reset(scan, end);
    Counts c = {0};
    while (pos < end) {
        Py_ssize_t clean = skip_noise(buf, pos, end); /* noise: the common case */
        c.skipped += clean - pos;
        pos = clean;
        if (pos == end)
            break;
        uint8_t cls = byte_class[buf[pos]];
        if (cls == 2 && buf[pos] == '$') {
            /* A '$' and a printable run without '*' of at most max_line - 1 bytes that ends
             * at a control byte (not CR, LF), a '$' or a high byte is noise: the framer's
             * junk rule, no_checksum.  Anything else is the NMEA side's to decide. */
            Py_ssize_t k = pos + 1, most = pos + max_line;
            while (k < end && k < most && buf[k] >= 0x20 && buf[k] <= 0x7E && buf[k] != '$' &&
                   buf[k] != '*')
                k++;
            if (k >= end || !(buf[k] < 0x20 || buf[k] >= 0x7F || buf[k] == '$') ||
                buf[k] == '\r' || buf[k] == '\n')
                break;
            c.no_checksum++;
            c.skipped += k - pos;
            pos = k;
            continue;
        }
        if (cls == 2 && (pos ? buf[pos - 1] == '\n' : line_start))
            break; /* a '#' at a line start: a comment */
        if (cls != 1) { /* a '#' elsewhere: noise */
            c.skipped++;
            pos++;
            continue;
        }
        Py_ssize_t next = buf[pos] == 0xB5 ? ubx_at(buf, pos, end, max_payload, &c)
                                           : rtcm_at(buf, pos, end, &c);
        if (next == WAIT)
            break;
        if (next == NOMEM) {
            PyBuffer_Release(&view);
            return PyErr_NoMemory();
        }
        if (next == NOISE || next == pos + 1) {
            c.skipped++;
            pos++;
        } else {
            pos = next;
        }
    }
    PyBuffer_Release(&view);
    return Py_BuildValue("nlllllll", pos, c.ubx_frames, c.ubx_bad, c.rtcm_frames, c.rtcm_bad,
                         c.binary, c.skipped, c.no_checksum);
}

static PyObject *configure(PyObject *self, PyObject *args) {
    Py_buffer r, u;
    if (!PyArg_ParseTuple(args, "y*y*", &r, &u))
        return NULL;
    const int32_t *rows = r.buf;
    Py_ssize_t nr = r.len / (Py_ssize_t)(sizeof(int32_t) * RTCM_ROW);
    memset(rtcm, 0, sizeof rtcm);
    for (Py_ssize_t i = 0; i < nr; i++) {
        const int32_t *row = rows + i * RTCM_ROW;
        if (row[0] < 0 || row[0] > 4095)
            continue;
        RtcmRule *t = &rtcm[row[0]];
        t->kind = row[1];
        t->lo = row[2];
        t->hi = row[3];
        for (int k = 0; k < RTCM_ROW - 4; k++)
            t->p[k] = row[4 + k];
    }
    const int32_t *urows = u.buf;
    Py_ssize_t nu = u.len / (Py_ssize_t)(sizeof(int32_t) * UBX_ROW);
    PyMem_Free(ubx_rules);
    ubx_rules = PyMem_Calloc(nu ? nu : 1, sizeof(UbxRule));
    if (ubx_rules == NULL) {
        PyBuffer_Release(&r);
        PyBuffer_Release(&u);
        return PyErr_NoMemory();
    }
    for (int k = 0; k < 65536; k++)
        ubx_index[k] = -1;
    for (Py_ssize_t i = 0; i < nu && i < 32767; i++) {
        const int32_t *row = urows + i * UBX_ROW;
        ubx_index[row[0] & 0xFFFF] = (int16_t)i;
        ubx_rules[i].kind = row[1];
        for (int k = 0; k < UBX_ROW - 2; k++)
            ubx_rules[i].p[k] = row[2 + k];
    }
    PyBuffer_Release(&r);
    PyBuffer_Release(&u);
    configured = 1;
    Py_RETURN_NONE;
}

static PyObject *plausible(PyObject *self, PyObject *args) {
    Py_buffer view;
    int max_payload;
    if (!PyArg_ParseTuple(args, "y*i", &view, &max_payload))
        return NULL;
    const uint8_t *h = view.buf;
    int ok = view.len >= 6 && h[0] == 0xB5   ? ubx_header(h, max_payload)
             : view.len >= 5 && h[0] == 0xD3 ? rtcm_plausible(h)
                                             : 0;
    PyBuffer_Release(&view);
    return PyBool_FromLong(ok);
}

static PyObject *xor8(PyObject *self, PyObject *args) {
    Py_buffer view;
    if (!PyArg_ParseTuple(args, "y*", &view))
        return NULL;
    const uint8_t *d = view.buf;
    uint8_t x = 0;
    for (Py_ssize_t i = 0; i < view.len; i++)
        x ^= d[i];
    PyBuffer_Release(&view);
    return PyLong_FromLong(x);
}

static PyObject *py_crc24q(PyObject *self, PyObject *args) {
    Py_buffer view;
    if (!PyArg_ParseTuple(args, "y*", &view))
        return NULL;
    uint32_t v = crc24q(view.buf, view.len);
    PyBuffer_Release(&view);
    return PyLong_FromUnsignedLong(v);
}

static PyMethodDef methods[] = {
    {"configure", configure, METH_VARARGS,
     "configure(rtcm_rows, ubx_rows): the rule tables (int32 rows, see headers.py)"},
    {"run", run, METH_VARARGS,
     "run(buf, pos, max_ubx_payload, max_line_bytes, scan, line_start) -> (pos, ubx_frames, "
     "ubx_bad_checksum, rtcm_frames, rtcm_bad_crc, bytes_binary, bytes_skipped, no_checksum)"},
    {"plausible", plausible, METH_VARARGS,
     "plausible(header, max_ubx_payload) -> whether these UBX (6) / RTCM3 (5) header bytes "
     "pass the header rules"},
    {"xor8", xor8, METH_VARARGS, "xor8(data) -> the XOR of the bytes (NMEA's checksum)"},
    {"crc24q", py_crc24q, METH_VARARGS, "crc24q(data) -> RTCM3's CRC-24Q"},
    {NULL, NULL, 0, NULL}};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_binscan",
                                    "The framer's binary stretch in C.", -1, methods};

PyMODINIT_FUNC PyInit__binscan(void) {
    build_crc();
    memset(byte_class, 0, sizeof byte_class);
    byte_class[0xB5] = byte_class[0xD3] = 1;
    byte_class['$'] = byte_class['#'] = 2;
    for (int k = 0; k < 65536; k++)
        ubx_index[k] = -1;
    return PyModule_Create(&module);
}
