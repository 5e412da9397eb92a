/*
 * Compiled fast path of the WOMD Scenario decoder (rmpdata.converters.womd.decode).
 *
 * Two passes over a batch of serialized Scenario records (a list of bytes-like objects):
 *   count(records) -> tuple of element counts (timestamps, tracks, states, ...), or None if malformed;
 *   fill(records, counts, outputs) -> 0, or a negative code if malformed or the counts do not match,
 * where `outputs` are the writable buffers (numpy arrays, see compiled._output_layout) that Python
 * allocated from the counts. Both passes walk the records in the same order, so the counts of the first
 * pass are the sizes the second fills; every write of the second is checked against them as well.
 * Compilers that do not define __BYTE_ORDER__ (MSVC) or big-endian hosts do not build it: the optional
 * build then leaves the numpy path in use.
 *
 * Field numbers and wire types follow shared/spec/womd-format.md. Meaning matches the numpy decoder:
 * unknown fields are skipped, repeated scalars are packed or unpacked, field order is free, for a
 * singular field the last occurrence wins, presence is recorded per ObjectState / MapPoint field.
 *
 * Safety: every read is bounds-checked against the end of its message; nothing past a buffer is read.
 * Anything malformed (or merely unusual: tags above 2^32, 10-byte varints that overflow 64 bits) makes
 * the pass fail with a code; the caller then decodes the batch with the numpy path, which names the
 * precise problem. No Python exception is raised for bad input.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <stdint.h>
#include <string.h>

#if !defined(__BYTE_ORDER__) || __BYTE_ORDER__ != __ORDER_LITTLE_ENDIAN__
#error "the WOMD fast path reads little-endian doubles directly; the numpy path serves other hosts"
#endif

#define BAD (-1)

/* Bumped whenever the outputs of `fill` change: the Python side refuses a stale build (see womd/compiled.py). */
#define LAYOUT_VERSION 2

/* Wire types. */
#define W_VARINT 0
#define W_F64 1
#define W_LEN 2
#define W_F32 5

/* MapFeature body field numbers. */
#define K_LANE 3
#define K_LINE 4
#define K_EDGE 5
#define K_STOP 7
#define K_CROSSWALK 8
#define K_BUMP 9
#define K_DRIVEWAY 10

/* Columns of the per-scenario output (int64, S x NSCEN). */
enum {
    SC_ID_OFF, SC_ID_LEN, SC_ID_HAS, SC_CURRENT, SC_SDC, SC_SDC_HAS,
    SC_N_TS, SC_N_TRACKS, SC_N_PREDICT, SC_N_INTEREST, SC_N_FEATURES, SC_N_DMS, NSCEN
};
/* Per track (uint64, K x 3): id, type, number of states. */
enum { TR_ID, TR_TYPE, TR_N_STATES, NTRACK };
/* Per map feature (uint64, P x 6): id, kind, subtype, points, stop-sign lanes, lane interpolating. */
enum { FE_ID, FE_KIND, FE_SUBTYPE, FE_N_POINTS, FE_N_STOP_LANES, FE_INTERPOLATING, NFEAT };
/* Lane topology, in file order (uint64 rows). Entry/exit lanes (E x 3): feature, field (9/10), lane id. */
enum { LK_FEATURE, LK_FIELD, LK_LANE, NLINK };
/* LaneNeighbor (B x 7): feature, field (11/12), feature_id, self start/end, neighbour start/end. */
enum { NB_FEATURE, NB_FIELD, NB_ID, NB_SELF_START, NB_SELF_END, NB_START, NB_END, NNEIGHBOR };
/* BoundarySegment (U x 7): feature, field (13/14, or 11/12 inside a neighbour), neighbour row (or
   UINT64_MAX), lane start/end, boundary feature id, boundary type. */
enum { BS_FEATURE, BS_FIELD, BS_NEIGHBOR, BS_START, BS_END, BS_ID, BS_TYPE, NBOUNDARY };

/* The output buffers, in the order `fill` takes them. */
enum {
    O_SCEN, O_TS, O_TRACK,
    O_SX, O_SY, O_SZ, O_SLEN, O_SWID, O_SHEI, O_SHEAD, O_SVX, O_SVY, O_SVALID, O_SPRESENT,
    O_PRED, O_INTEREST,
    O_FEAT, O_SPEED, O_SPEED_HAS,
    O_PX, O_PY, O_PZ, O_PPRESENT,
    O_STOP_LANE, O_DMS,
    O_GLANE, O_GSTATE, O_GX, O_GY, O_GZ, O_GPRESENT,
    O_LINK, O_NEIGHBOR, O_BOUNDARY,
    NOUT
};

typedef struct {
    int fill;
    /* Running counts (first pass) / write positions (second pass). */
    Py_ssize_t T, K, R, Q, I, P, N, L, D, G, E, B, U;
    /* Capacities of the outputs (second pass): every write is checked against them. */
    Py_ssize_t capT, capK, capR, capQ, capI, capP, capN, capL, capD, capG, capE, capB, capU;
    /* Outputs (second pass only). */
    int64_t *scen;
    double *ts;
    uint64_t *track;
    double *sx, *sy, *sz;
    float *slen, *swid, *shei, *shead, *svx, *svy;
    uint64_t *svalid;
    uint8_t *spresent; /* 10 x R: presence of x y z length width height heading vx vy valid */
    uint64_t *pred;    /* Q x 2: track_index, difficulty (raw varints) */
    uint64_t *interest;
    uint64_t *feat;
    double *speed;
    uint8_t *speed_has;
    double *px, *py, *pz;
    uint8_t *ppresent; /* 3 x N: presence of x y z */
    uint64_t *stop_lane;
    int64_t *dms;
    uint64_t *glane, *gstate;
    double *gx, *gy, *gz;
    uint8_t *gpresent; /* 3 x G */
    uint64_t *link, *neighbor, *boundary; /* E x NLINK, B x NNEIGHBOR, U x NBOUNDARY */
    uint64_t scratch[8]; /* the row the first pass writes to (it only counts) */
} Ctx;

/* In the second pass: is there room for `k` more elements at position `at` of capacity `cap`? */
#define NO_ROOM(c, at, cap, k) ((c)->fill && (at) + (Py_ssize_t)(k) > (cap))

static inline double ld_f64(const uint8_t *p) { double v; memcpy(&v, p, 8); return v; }
static inline float ld_f32(const uint8_t *p) { float v; memcpy(&v, p, 4); return v; }

/* A varint at *pp that must end before `end`. 0 on success. */
static inline int rd_varint(const uint8_t **pp, const uint8_t *end, uint64_t *out)
{
    const uint8_t *p = *pp;
    if (p < end && *p < 0x80) {
        *out = *p;
        *pp = p + 1;
        return 0;
    }
    uint64_t v = 0;
    for (int i = 0; i < 10; i++) {
        if (p >= end) return BAD;
        uint8_t b = *p++;
        if (i == 9 && b > 1) return BAD; /* more than 64 bits */
        v |= (uint64_t)(b & 0x7F) << (7 * i);
        if (b < 0x80) {
            *out = v;
            *pp = p;
            return 0;
        }
    }
    return BAD;
}

typedef struct {
    uint32_t num;
    int wire;
    uint64_t v;          /* the value of a varint field */
    const uint8_t *data; /* the value of a fixed field, or the payload of a length-delimited one */
    size_t len;
} Field;

/* The next field at *pp (before `end`). 0 on success. */
static inline int next_field(const uint8_t **pp, const uint8_t *end, Field *f)
{
    uint64_t tag, n;
    f->v = 0;
    f->data = NULL;
    f->len = 0;
    if (rd_varint(pp, end, &tag)) return BAD;
    if (tag > 0xFFFFFFFFu || (tag >> 3) == 0) return BAD;
    f->num = (uint32_t)(tag >> 3);
    f->wire = (int)(tag & 7);
    switch (f->wire) {
    case W_VARINT:
        return rd_varint(pp, end, &f->v);
    case W_F64:
        if (end - *pp < 8) return BAD;
        f->data = *pp;
        f->len = 8;
        *pp += 8;
        return 0;
    case W_F32:
        if (end - *pp < 4) return BAD;
        f->data = *pp;
        f->len = 4;
        *pp += 4;
        return 0;
    case W_LEN:
        if (rd_varint(pp, end, &n)) return BAD;
        if (n > (uint64_t)(end - *pp)) return BAD;
        f->data = *pp;
        f->len = (size_t)n;
        *pp += n;
        return 0;
    default:
        return BAD; /* groups (3, 4) and 6, 7 */
    }
}

/* The next field at *pp, like next_field; fields first..last must be varints and are stored at
   v[num - first]. 1 when the field was one of them, 0 when it is another one (in *f), BAD if malformed. */
static inline int next_field_varints(const uint8_t **pp, const uint8_t *end, Field *f, uint32_t first,
                                     uint32_t last, uint64_t *v)
{
    if (next_field(pp, end, f)) return BAD;
    if (f->num < first || f->num > last) return 0;
    if (f->wire != W_VARINT) return BAD;
    v[f->num - first] = f->v;
    return 1;
}

/* The next row of `width` values of `table` (rows so far *rows, capacity `cap`), and *rows + 1 rows from
   now on. NULL when there is no room (second pass); the first pass only counts: it gets a scratch row. */
static inline uint64_t *next_row(Ctx *c, uint64_t *table, Py_ssize_t *rows, Py_ssize_t cap, int width)
{
    if (NO_ROOM(c, *rows, cap, 1)) return NULL;
    uint64_t *row = c->fill ? table + (Py_ssize_t)width * *rows : c->scratch;
    (*rows)++;
    return row;
}

/* One value appended (second pass) at out[*at], capacity `cap`. 0 on success. */
static inline int push_u64(Ctx *c, uint64_t *out, Py_ssize_t *at, Py_ssize_t cap, uint64_t v)
{
    uint64_t *row = next_row(c, out, at, cap, 1);
    if (row == NULL) return BAD;
    *row = v;
    return 0;
}

/* A repeated varint field `f`, unpacked (one varint) or packed (a payload of them): appended at out[*at...]. */
static int repeated_varints(Ctx *c, const Field *f, uint64_t *out, Py_ssize_t *at, Py_ssize_t cap)
{
    if (f->wire == W_VARINT) return push_u64(c, out, at, cap, f->v);
    if (f->wire != W_LEN) return BAD;
    const uint8_t *p = f->data, *end = f->data + f->len;
    while (p < end) {
        uint64_t v;
        if (rd_varint(&p, end, &v) || push_u64(c, out, at, cap, v)) return BAD;
    }
    return 0;
}

/* A parser of one sub-message kind (its payload p..end). */
typedef int (*Parser)(Ctx *c, const uint8_t *p, const uint8_t *end);

/* The length-delimited field `f` through `parse`. 0 on success. */
static inline int sub_message(Ctx *c, const Field *f, Parser parse)
{
    if (f->wire != W_LEN) return BAD;
    return parse(c, f->data, f->data + f->len);
}

/* The fast case of a double field numbered first..last (< 16): its one-byte tag and 8 bytes at *pp. 1 when
   it is one (stored at v[num - first], has[num - first] = 1, *pp moved past it), else 0. */
static inline int one_byte_f64(const uint8_t **pp, const uint8_t *end, uint32_t first, uint32_t last,
                               double *v, uint8_t *has)
{
    const uint8_t *p = *pp;
    uint32_t num = (uint32_t)(*p >> 3);
    if ((*p & 7) != W_F64 || num < first || num > last || end - p < 9) return 0;
    v[num - first] = ld_f64(p + 1);
    has[num - first] = 1;
    *pp = p + 9;
    return 1;
}

/* A double field numbered first..last, already read into `f` (the general case): stored at v[num - first]
   with has[num - first] = 1. 1 when `f` is one of them, 0 when it is another field, BAD for a wrong wire type. */
static inline int f64_field(const Field *f, uint32_t first, uint32_t last, double *v, uint8_t *has)
{
    if (f->num < first || f->num > last) return 0;
    if (f->wire != W_F64) return BAD;
    v[f->num - first] = ld_f64(f->data);
    has[f->num - first] = 1;
    return 1;
}

/* MapPoint: 1 x, 2 y, 3 z (doubles); presence flags at present[0], present[stride], present[2 * stride]. */
static int parse_point(const uint8_t *p, const uint8_t *end, double *x, double *y, double *z, uint8_t *present,
                       Py_ssize_t stride)
{
    if (end - p == 27 && p[0] == 0x09 && p[9] == 0x11 && p[18] == 0x19) { /* x, y, z in field order */
        *x = ld_f64(p + 1);
        *y = ld_f64(p + 10);
        *z = ld_f64(p + 19);
        present[0] = present[stride] = present[2 * stride] = 1;
        return 0;
    }
    double v[3] = {0.0, 0.0, 0.0};
    uint8_t has[3] = {0, 0, 0};
    while (p < end) {
        if (one_byte_f64(&p, end, 1, 3, v, has)) continue; /* the common case */
        Field f;
        if (next_field(&p, end, &f) || f64_field(&f, 1, 3, v, has) < 0) return BAD;
    }
    *x = v[0];
    *y = v[1];
    *z = v[2];
    present[0] = has[0];
    present[stride] = has[1];
    present[2 * stride] = has[2];
    return 0;
}

/* ObjectState: 2-4 center (double), 5-10 length width height heading vx vy (float), 11 valid (bool). */
static int parse_state(Ctx *c, const uint8_t *p, const uint8_t *end)
{
    Py_ssize_t r = c->R, cap = c->capR;
    /* The two layouts of (nearly) every state in the files, in field order: all ten fields (59 bytes),
       or an invalid state with center_z and valid only (11 bytes). Read at fixed offsets. */
    if (end - p == 59 && p[0] == 0x11 && p[9] == 0x19 && p[18] == 0x21 && p[27] == 0x2D && p[32] == 0x35 &&
        p[37] == 0x3D && p[42] == 0x45 && p[47] == 0x4D && p[52] == 0x55 && p[57] == 0x58 && p[58] < 0x80) {
        c->sx[r] = ld_f64(p + 1);
        c->sy[r] = ld_f64(p + 10);
        c->sz[r] = ld_f64(p + 19);
        c->slen[r] = ld_f32(p + 28);
        c->swid[r] = ld_f32(p + 33);
        c->shei[r] = ld_f32(p + 38);
        c->shead[r] = ld_f32(p + 43);
        c->svx[r] = ld_f32(p + 48);
        c->svy[r] = ld_f32(p + 53);
        c->svalid[r] = p[58];
        for (int k = 0; k < 10; k++) c->spresent[k * cap + r] = 1;
        return 0;
    }
    if (end - p == 11 && p[0] == 0x21 && p[9] == 0x58 && p[10] < 0x80) {
        c->sx[r] = c->sy[r] = 0.0;
        c->sz[r] = ld_f64(p + 1);
        c->slen[r] = c->swid[r] = c->shei[r] = c->shead[r] = c->svx[r] = c->svy[r] = 0.0f;
        c->svalid[r] = p[10];
        for (int k = 0; k < 10; k++) c->spresent[k * cap + r] = (k == 2 || k == 9);
        return 0;
    }
    double d[3] = {0.0, 0.0, 0.0};
    float f32[6] = {0, 0, 0, 0, 0, 0};
    uint64_t valid = 0;
    uint8_t has[10] = {0};
    while (p < end) {
        if (one_byte_f64(&p, end, 2, 4, d, has)) continue;
        uint8_t t = *p;
        if ((t & 7) == W_F32 && t >= 0x2D && t <= 0x55 && end - p >= 5) {
            int k = (t >> 3) - 5;
            f32[k] = ld_f32(p + 1);
            has[3 + k] = 1;
            p += 5;
            continue;
        }
        if (t == 0x58 && end - p >= 2 && p[1] < 0x80) {
            valid = p[1];
            has[9] = 1;
            p += 2;
            continue;
        }
        Field f;
        if (next_field(&p, end, &f)) return BAD;
        int got = f64_field(&f, 2, 4, d, has);
        if (got < 0) return BAD;
        if (got) continue;
        if (f.num >= 5 && f.num <= 10) {
            if (f.wire != W_F32) return BAD;
            f32[f.num - 5] = ld_f32(f.data);
            has[3 + f.num - 5] = 1;
        } else if (f.num == 11) {
            if (f.wire != W_VARINT) return BAD;
            valid = f.v;
            has[9] = 1;
        }
    }
    c->sx[r] = d[0];
    c->sy[r] = d[1];
    c->sz[r] = d[2];
    c->slen[r] = f32[0];
    c->swid[r] = f32[1];
    c->shei[r] = f32[2];
    c->shead[r] = f32[3];
    c->svx[r] = f32[4];
    c->svy[r] = f32[5];
    c->svalid[r] = valid;
    for (int k = 0; k < 10; k++) c->spresent[k * cap + r] = has[k];
    return 0;
}

/* One ObjectState of a track (second pass: decoded into the state columns). */
static inline int add_state(Ctx *c, const uint8_t *p, const uint8_t *end)
{
    if (NO_ROOM(c, c->R, c->capR, 1)) return BAD;
    if (c->fill && parse_state(c, p, end)) return BAD;
    c->R++;
    return 0;
}

/* Track: 1 id, 2 object_type, 3 states. */
static int parse_track(Ctx *c, const uint8_t *p, const uint8_t *end)
{
    uint64_t v[2] = {0, 0}; /* id, object_type */
    uint64_t states = 0;
    while (p < end) {
        /* Runs of states: tag 0x1A and a one-byte length. */
        if (*p == 0x1A && end - p >= 2 && p[1] < 0x80) {
            const uint8_t *body = p + 2, *body_end = body + p[1];
            if (body_end > end || add_state(c, body, body_end)) return BAD;
            states++;
            p = body_end;
            continue;
        }
        Field f;
        int got = next_field_varints(&p, end, &f, 1, 2, v);
        if (got < 0) return BAD;
        if (got == 0 && f.num == 3) {
            if (sub_message(c, &f, add_state)) return BAD;
            states++;
        }
    }
    uint64_t *row = next_row(c, c->track, &c->K, c->capK, NTRACK);
    if (row == NULL) return BAD;
    row[TR_ID] = v[0];
    row[TR_TYPE] = v[1];
    row[TR_N_STATES] = states;
    return 0;
}

/* One point of a map feature (second pass: decoded into the point columns). */
static inline int add_point(Ctx *c, const uint8_t *p, const uint8_t *end)
{
    if (NO_ROOM(c, c->N, c->capN, 1)) return BAD;
    if (c->fill) {
        Py_ssize_t n = c->N;
        if (parse_point(p, end, c->px + n, c->py + n, c->pz + n, c->ppresent + n, c->capN)) return BAD;
    }
    c->N++;
    return 0;
}

/* An entry/exit lane id (field 9 or 10) of the lane being parsed (feature c->P). */
static int add_link(Ctx *c, uint32_t field, uint64_t lane)
{
    uint64_t *row = next_row(c, c->link, &c->E, c->capE, NLINK);
    if (row == NULL) return BAD;
    row[LK_FEATURE] = (uint64_t)c->P;
    row[LK_FIELD] = field;
    row[LK_LANE] = lane;
    return 0;
}

/* BoundarySegment: 1 lane_start_index, 2 lane_end_index, 3 boundary_feature_id, 4 boundary_type. */
static int parse_boundary(Ctx *c, uint32_t field, uint64_t neighbor, const uint8_t *p, const uint8_t *end)
{
    uint64_t v[4] = {0, 0, 0, 0};
    while (p < end) {
        Field f;
        if (next_field_varints(&p, end, &f, 1, 4, v) < 0) return BAD;
    }
    uint64_t *row = next_row(c, c->boundary, &c->U, c->capU, NBOUNDARY);
    if (row == NULL) return BAD;
    row[BS_FEATURE] = (uint64_t)c->P;
    row[BS_FIELD] = field;
    row[BS_NEIGHBOR] = neighbor;
    row[BS_START] = v[0];
    row[BS_END] = v[1];
    row[BS_ID] = v[2];
    row[BS_TYPE] = v[3];
    return 0;
}

/* LaneNeighbor: 1 feature_id, 2 self_start_index, 3 self_end_index, 4 neighbor_start_index,
   5 neighbor_end_index, 6 boundaries (BoundarySegment). */
static int parse_neighbor(Ctx *c, uint32_t field, const uint8_t *p, const uint8_t *end)
{
    uint64_t v[5] = {0, 0, 0, 0, 0};
    Py_ssize_t row_index = c->B;
    while (p < end) {
        Field f;
        int got = next_field_varints(&p, end, &f, 1, 5, v);
        if (got < 0) return BAD;
        if (got == 0 && f.num == 6) {
            if (f.wire != W_LEN) return BAD;
            if (parse_boundary(c, field, (uint64_t)row_index, f.data, f.data + f.len)) return BAD;
        }
    }
    uint64_t *row = next_row(c, c->neighbor, &c->B, c->capB, NNEIGHBOR);
    if (row == NULL) return BAD;
    row[NB_FEATURE] = (uint64_t)c->P;
    row[NB_FIELD] = field;
    row[NB_ID] = v[0];
    row[NB_SELF_START] = v[1];
    row[NB_SELF_END] = v[2];
    row[NB_START] = v[3];
    row[NB_END] = v[4];
    return 0;
}

/* The body of a map feature of `kind`; fills points, subtype, speed limit and stop-sign lanes. */
static int parse_body(Ctx *c, int kind, const uint8_t *p, const uint8_t *end, uint64_t *subtype,
                      double *speed, uint8_t *speed_has, uint64_t *points, uint64_t *stop_lanes,
                      uint64_t *interpolating)
{
    const uint8_t *position = NULL, *position_end = NULL;
    int points_field = kind == K_LANE ? 8 : (kind == K_LINE || kind == K_EDGE || kind == K_STOP) ? 2 : 1;
    uint8_t point_tag = (uint8_t)((points_field << 3) | W_LEN);
    while (p < end) {
        /* Runs of points: their tag and a one-byte length (not for stop signs: one position). */
        if (*p == point_tag && kind != K_STOP && end - p >= 2 && p[1] < 0x80) {
            const uint8_t *body = p + 2, *body_end = body + p[1];
            if (body_end > end) return BAD;
            if (add_point(c, body, body_end)) return BAD;
            (*points)++;
            p = body_end;
            continue;
        }
        Field f;
        if (next_field(&p, end, &f)) return BAD;
        if (f.num == (uint32_t)points_field) {
            if (f.wire != W_LEN) return BAD;
            if (kind == K_STOP) { /* one optional position: the last one wins */
                position = f.data;
                position_end = f.data + f.len;
            } else {
                if (add_point(c, f.data, f.data + f.len)) return BAD;
                (*points)++;
            }
            continue;
        }
        switch (kind) {
        case K_LANE:
            switch (f.num) {
            case 1:
                if (f.wire != W_F64) return BAD;
                *speed = ld_f64(f.data);
                *speed_has = 1;
                break;
            case 2:
                if (f.wire != W_VARINT) return BAD;
                *subtype = f.v;
                break;
            case 3:
                if (f.wire != W_VARINT) return BAD;
                *interpolating = f.v;
                break;
            case 9: case 10:
                if (f.wire == W_VARINT) {
                    if (add_link(c, f.num, f.v)) return BAD;
                } else if (f.wire == W_LEN) {
                    const uint8_t *q = f.data, *q_end = f.data + f.len;
                    while (q < q_end) {
                        uint64_t v;
                        if (rd_varint(&q, q_end, &v)) return BAD;
                        if (add_link(c, f.num, v)) return BAD;
                    }
                } else {
                    return BAD;
                }
                break;
            case 11: case 12:
                if (f.wire != W_LEN) return BAD;
                if (parse_neighbor(c, f.num, f.data, f.data + f.len)) return BAD;
                break;
            case 13: case 14:
                if (f.wire != W_LEN) return BAD;
                if (parse_boundary(c, f.num, UINT64_MAX, f.data, f.data + f.len)) return BAD;
                break;
            default:
                break;
            }
            break;
        case K_LINE: case K_EDGE:
            if (f.num == 1) {
                if (f.wire != W_VARINT) return BAD;
                *subtype = f.v;
            }
            break;
        case K_STOP:
            if (f.num == 1) {
                Py_ssize_t before = c->L;
                if (repeated_varints(c, &f, c->stop_lane, &c->L, c->capL)) return BAD;
                *stop_lanes += (uint64_t)(c->L - before);
            }
            break;
        default:
            break; /* polygons: only the points field is known */
        }
    }
    if (position != NULL) {
        if (add_point(c, position, position_end)) return BAD;
        (*points)++;
    }
    return 0;
}

/* MapFeature: 1 id, then one of the bodies (the last one set wins, as the numpy path reads it). */
static int parse_feature(Ctx *c, const uint8_t *p, const uint8_t *end)
{
    uint64_t id = 0, subtype = 0, points = 0, stop_lanes = 0, interpolating = 0;
    int kind = 0;
    const uint8_t *body = NULL, *body_end = NULL;
    double speed = 0.0;
    uint8_t speed_has = 0;
    while (p < end) {
        Field f;
        int got = next_field_varints(&p, end, &f, 1, 1, &id);
        if (got < 0) return BAD;
        if (got == 0 && f.num >= K_LANE && f.num <= K_DRIVEWAY && f.num != 6) { /* 6 is not a feature kind */
            if (f.wire != W_LEN) return BAD;
            kind = (int)f.num;
            body = f.data;
            body_end = f.data + f.len;
        }
    }
    if (body != NULL &&
        parse_body(c, kind, body, body_end, &subtype, &speed, &speed_has, &points, &stop_lanes, &interpolating))
        return BAD;
    Py_ssize_t at = c->P;
    uint64_t *row = next_row(c, c->feat, &c->P, c->capP, NFEAT);
    if (row == NULL) return BAD;
    row[FE_ID] = id;
    row[FE_KIND] = (uint64_t)kind;
    row[FE_SUBTYPE] = subtype;
    row[FE_N_POINTS] = points;
    row[FE_N_STOP_LANES] = stop_lanes;
    row[FE_INTERPOLATING] = interpolating;
    if (c->fill) {
        c->speed[at] = speed;
        c->speed_has[at] = speed_has;
    }
    return 0;
}

/* TrafficSignalLaneState: 1 lane, 2 state, 3 stop_point (a MapPoint; the last one wins). */
static int parse_lane_state(Ctx *c, const uint8_t *p, const uint8_t *end)
{
    uint64_t v[2] = {0, 0}; /* lane, state */
    const uint8_t *stop = NULL, *stop_end = NULL;
    while (p < end) {
        Field f;
        int got = next_field_varints(&p, end, &f, 1, 2, v);
        if (got < 0) return BAD;
        if (got == 0 && f.num == 3) {
            if (f.wire != W_LEN) return BAD;
            stop = f.data;
            stop_end = f.data + f.len;
        }
    }
    if (NO_ROOM(c, c->G, c->capG, 1)) return BAD;
    if (c->fill) {
        Py_ssize_t g = c->G;
        c->glane[g] = v[0];
        c->gstate[g] = v[1];
        if (stop != NULL) {
            if (parse_point(stop, stop_end, c->gx + g, c->gy + g, c->gz + g, c->gpresent + g, c->capG)) return BAD;
        } else {
            c->gx[g] = c->gy[g] = c->gz[g] = 0.0;
            c->gpresent[g] = c->gpresent[c->capG + g] = c->gpresent[2 * c->capG + g] = 0;
        }
    }
    c->G++;
    return 0;
}

/* DynamicMapState: 1 lane_states. */
static int parse_dms(Ctx *c, const uint8_t *p, const uint8_t *end)
{
    int64_t states = 0;
    while (p < end) {
        Field f;
        if (next_field(&p, end, &f)) return BAD;
        if (f.num == 1) {
            if (sub_message(c, &f, parse_lane_state)) return BAD;
            states++;
        }
    }
    if (NO_ROOM(c, c->D, c->capD, 1)) return BAD;
    if (c->fill) c->dms[c->D] = states;
    c->D++;
    return 0;
}

/* RequiredPrediction: 1 track_index, 2 difficulty. */
static int parse_required(Ctx *c, const uint8_t *p, const uint8_t *end)
{
    uint64_t v[2] = {0, 0}; /* track_index, difficulty */
    while (p < end) {
        Field f;
        if (next_field_varints(&p, end, &f, 1, 2, v) < 0) return BAD;
    }
    uint64_t *row = next_row(c, c->pred, &c->Q, c->capQ, 2);
    if (row == NULL) return BAD;
    row[0] = v[0];
    row[1] = v[1];
    return 0;
}

/* Scenario. */
static int parse_scenario(Ctx *c, Py_ssize_t s, const uint8_t *p, const uint8_t *end)
{
    const uint8_t *base = p;
    int64_t id_off = 0, id_len = 0, id_has = 0, sdc_has = 0;
    uint64_t current = 0, sdc = 0;
    Py_ssize_t T0 = c->T, K0 = c->K, Q0 = c->Q, I0 = c->I, P0 = c->P, D0 = c->D;
    while (p < end) {
        /* Runs of unpacked timestamps: tag 0x09 and 8 bytes. */
        if (*p == 0x09 && end - p >= 9) {
            if (NO_ROOM(c, c->T, c->capT, 1)) return BAD;
            if (c->fill) c->ts[c->T] = ld_f64(p + 1);
            c->T++;
            p += 9;
            continue;
        }
        Field f;
        if (next_field(&p, end, &f)) return BAD;
        switch (f.num) {
        case 1:
            if (f.wire == W_F64) {
                if (NO_ROOM(c, c->T, c->capT, 1)) return BAD;
                if (c->fill) c->ts[c->T] = ld_f64(f.data);
                c->T++;
            } else if (f.wire == W_LEN) {
                if (f.len % 8) return BAD;
                if (NO_ROOM(c, c->T, c->capT, f.len / 8)) return BAD;
                if (c->fill) memcpy(c->ts + c->T, f.data, f.len);
                c->T += (Py_ssize_t)(f.len / 8);
            } else {
                return BAD;
            }
            break;
        case 2:
            if (sub_message(c, &f, parse_track)) return BAD;
            break;
        case 4:
            if (repeated_varints(c, &f, c->interest, &c->I, c->capI)) return BAD;
            break;
        case 5:
            if (f.wire != W_LEN) return BAD;
            id_off = f.data - base;
            id_len = (int64_t)f.len;
            id_has = 1;
            break;
        case 6:
            if (f.wire != W_VARINT) return BAD;
            sdc = f.v;
            sdc_has = 1;
            break;
        case 7:
            if (sub_message(c, &f, parse_dms)) return BAD;
            break;
        case 8:
            if (sub_message(c, &f, parse_feature)) return BAD;
            break;
        case 10:
            if (f.wire != W_VARINT) return BAD;
            current = f.v;
            break;
        case 11:
            if (sub_message(c, &f, parse_required)) return BAD;
            break;
        default:
            break;
        }
    }
    if (c->fill) {
        int64_t *row = c->scen + NSCEN * s;
        row[SC_ID_OFF] = id_off;
        row[SC_ID_LEN] = id_len;
        row[SC_ID_HAS] = id_has;
        row[SC_CURRENT] = (int64_t)current;
        row[SC_SDC] = (int64_t)sdc;
        row[SC_SDC_HAS] = sdc_has;
        row[SC_N_TS] = c->T - T0;
        row[SC_N_TRACKS] = c->K - K0;
        row[SC_N_PREDICT] = c->Q - Q0;
        row[SC_N_INTEREST] = c->I - I0;
        row[SC_N_FEATURES] = c->P - P0;
        row[SC_N_DMS] = c->D - D0;
    }
    return 0;
}

/* Buffers of the records of a batch, held while a pass runs. */
typedef struct {
    Py_ssize_t n;
    Py_buffer *views;
} Records;

static void release_records(Records *r)
{
    for (Py_ssize_t i = 0; i < r->n; i++) PyBuffer_Release(&r->views[i]);
    PyMem_Free(r->views);
    r->views = NULL;
    r->n = 0;
}

static int acquire_records(PyObject *seq, Records *r)
{
    PyObject *fast = PySequence_Fast(seq, "records must be a sequence of bytes-like objects");
    if (fast == NULL) return -1;
    Py_ssize_t n = PySequence_Fast_GET_SIZE(fast);
    r->views = PyMem_Calloc(n > 0 ? (size_t)n : 1, sizeof(Py_buffer));
    r->n = 0;
    if (r->views == NULL) {
        Py_DECREF(fast);
        PyErr_NoMemory();
        return -1;
    }
    for (Py_ssize_t i = 0; i < n; i++) {
        if (PyObject_GetBuffer(PySequence_Fast_GET_ITEM(fast, i), &r->views[i], PyBUF_SIMPLE) < 0) {
            Py_DECREF(fast);
            release_records(r);
            return -1;
        }
        r->n = i + 1;
    }
    Py_DECREF(fast);
    return 0;
}

static int run_pass(Ctx *c, Records *r)
{
    int status = 0;
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t s = 0; s < r->n; s++) {
        const uint8_t *p = (const uint8_t *)r->views[s].buf;
        if (parse_scenario(c, s, p, p + r->views[s].len)) {
            status = BAD;
            break;
        }
    }
    Py_END_ALLOW_THREADS
    return status;
}

static PyObject *womd_count(PyObject *self, PyObject *args)
{
    PyObject *seq;
    if (!PyArg_ParseTuple(args, "O:count", &seq)) return NULL;
    Records r;
    if (acquire_records(seq, &r) < 0) return NULL;
    Ctx c;
    memset(&c, 0, sizeof c);
    int status = run_pass(&c, &r);
    release_records(&r);
    if (status) Py_RETURN_NONE;
    return Py_BuildValue("(nnnnnnnnnnnnn)", c.T, c.K, c.R, c.Q, c.I, c.P, c.N, c.L, c.D, c.G, c.E, c.B, c.U);
}

static PyObject *womd_fill(PyObject *self, PyObject *args)
{
    PyObject *seq, *outs;
    PyObject *counts_obj;
    if (!PyArg_ParseTuple(args, "OOO!:fill", &seq, &counts_obj, &PyTuple_Type, &outs)) return NULL;
    Py_ssize_t n[13];
    if (!PyArg_ParseTuple(counts_obj, "nnnnnnnnnnnnn", &n[0], &n[1], &n[2], &n[3], &n[4], &n[5], &n[6], &n[7],
                          &n[8], &n[9], &n[10], &n[11], &n[12]))
        return NULL;
    for (int i = 0; i < 13; i++) {
        if (n[i] < 0 || n[i] > PY_SSIZE_T_MAX / 64) {
            PyErr_SetString(PyExc_ValueError, "fill: counts out of range");
            return NULL;
        }
    }
    if (PyTuple_GET_SIZE(outs) != NOUT) {
        PyErr_Format(PyExc_ValueError, "fill: expected %d output buffers", NOUT);
        return NULL;
    }
    Records r;
    if (acquire_records(seq, &r) < 0) return NULL;
    Py_ssize_t S = r.n, T = n[0], K = n[1], R = n[2], Q = n[3], I = n[4], P = n[5], N = n[6], L = n[7],
               D = n[8], G = n[9], E = n[10], B = n[11], U = n[12];
    /* Required size in bytes of every output. */
    Py_ssize_t need[NOUT] = {
        [O_SCEN] = S * NSCEN * 8, [O_TS] = T * 8, [O_TRACK] = K * NTRACK * 8,
        [O_SX] = R * 8, [O_SY] = R * 8, [O_SZ] = R * 8, [O_SLEN] = R * 4, [O_SWID] = R * 4,
        [O_SHEI] = R * 4, [O_SHEAD] = R * 4, [O_SVX] = R * 4, [O_SVY] = R * 4, [O_SVALID] = R * 8,
        [O_SPRESENT] = R * 10, [O_PRED] = Q * 16, [O_INTEREST] = I * 8,
        [O_FEAT] = P * NFEAT * 8, [O_SPEED] = P * 8, [O_SPEED_HAS] = P,
        [O_PX] = N * 8, [O_PY] = N * 8, [O_PZ] = N * 8, [O_PPRESENT] = N * 3,
        [O_STOP_LANE] = L * 8, [O_DMS] = D * 8,
        [O_GLANE] = G * 8, [O_GSTATE] = G * 8, [O_GX] = G * 8, [O_GY] = G * 8, [O_GZ] = G * 8,
        [O_GPRESENT] = G * 3,
        [O_LINK] = E * NLINK * 8, [O_NEIGHBOR] = B * NNEIGHBOR * 8, [O_BOUNDARY] = U * NBOUNDARY * 8,
    };
    Py_buffer views[NOUT];
    void *ptr[NOUT];
    int got = 0;
    PyObject *result = NULL;
    for (; got < NOUT; got++) {
        if (PyObject_GetBuffer(PyTuple_GET_ITEM(outs, got), &views[got], PyBUF_WRITABLE | PyBUF_C_CONTIGUOUS) < 0)
            goto done;
        if (views[got].len != need[got]) {
            PyErr_Format(PyExc_ValueError, "fill: output %d has %zd bytes, needs %zd", got, views[got].len,
                         need[got]);
            got++;
            goto done;
        }
        ptr[got] = views[got].buf;
    }
    Ctx c;
    memset(&c, 0, sizeof c);
    c.fill = 1;
    c.scen = ptr[O_SCEN];
    c.ts = ptr[O_TS];
    c.track = ptr[O_TRACK];
    c.sx = ptr[O_SX];
    c.sy = ptr[O_SY];
    c.sz = ptr[O_SZ];
    c.slen = ptr[O_SLEN];
    c.swid = ptr[O_SWID];
    c.shei = ptr[O_SHEI];
    c.shead = ptr[O_SHEAD];
    c.svx = ptr[O_SVX];
    c.svy = ptr[O_SVY];
    c.svalid = ptr[O_SVALID];
    c.spresent = ptr[O_SPRESENT];
    c.pred = ptr[O_PRED];
    c.interest = ptr[O_INTEREST];
    c.feat = ptr[O_FEAT];
    c.speed = ptr[O_SPEED];
    c.speed_has = ptr[O_SPEED_HAS];
    c.px = ptr[O_PX];
    c.py = ptr[O_PY];
    c.pz = ptr[O_PZ];
    c.ppresent = ptr[O_PPRESENT];
    c.stop_lane = ptr[O_STOP_LANE];
    c.dms = ptr[O_DMS];
    c.glane = ptr[O_GLANE];
    c.gstate = ptr[O_GSTATE];
    c.gx = ptr[O_GX];
    c.gy = ptr[O_GY];
    c.gz = ptr[O_GZ];
    c.gpresent = ptr[O_GPRESENT];
    c.link = ptr[O_LINK];
    c.neighbor = ptr[O_NEIGHBOR];
    c.boundary = ptr[O_BOUNDARY];
    c.capT = T; c.capK = K; c.capR = R; c.capQ = Q; c.capI = I;
    c.capP = P; c.capN = N; c.capL = L; c.capD = D; c.capG = G;
    c.capE = E; c.capB = B; c.capU = U;
    {
        /* Every write is checked against the capacities, so counts that do not belong to these records
           (or a buffer changed since the first pass) give a failure code, never an overrun. */
        int status = run_pass(&c, &r);
        if (!status && (c.T != T || c.K != K || c.R != R || c.Q != Q || c.I != I || c.P != P || c.N != N ||
                        c.L != L || c.D != D || c.G != G || c.E != E || c.B != B || c.U != U))
            status = -2;
        result = PyLong_FromLong(status);
    }
done:
    for (int i = 0; i < got; i++) PyBuffer_Release(&views[i]);
    release_records(&r);
    return result;
}

static PyMethodDef methods[] = {
    {"count", womd_count, METH_VARARGS,
     "count(records) -> (timestamps, tracks, states, predictions, interest, features, points, stop_lanes, "
     "dynamic_states, lane_states, lane_links, lane_neighbors, boundary_segments), or None if a record is "
     "malformed."},
    {"fill", womd_fill, METH_VARARGS,
     "fill(records, counts, outputs) -> 0 on success, a negative code if a record is malformed."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_fast",
    "Compiled fast path of the WOMD Scenario decoder (see rmpdata.converters.womd.decode).", -1, methods,
};

PyMODINIT_FUNC PyInit__fast(void)
{
    PyObject *m = PyModule_Create(&module);
    if (m != NULL && PyModule_AddIntConstant(m, "LAYOUT_VERSION", LAYOUT_VERSION) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
