/*
 * Compiled fast paths of map segmentation (rmpdata.segments) and relative motion (rmpdata.relative).
 * Optional: without a C compiler the numpy paths, which give identical results bit for bit, are used.
 *
 * 1. segment(x, y, z, codes, polyline, point, densify, spacing, max_points, max_gap, balanced, min_edge,
 *            with_points)
 *
 *    takes the map columns as buffers (x, y, z float64; codes = scenario position, polyline_index and
 *    point_index int32; densify uint8 per row = "this row's polyline type is densified"; z and densify
 *    may be None) and does in one pass what the numpy path of segments.py does in many: check the row
 *    order and finiteness, interpolate points on long edges (spacing <= 0: none), cut runs into chunks
 *    and accumulate the per-segment sums. It works polyline by polyline in a small scratch buffer, so
 *    without `with_points` it writes nothing per point. It returns
 *
 *    - an int, the first offending row, when a row is out of order or non-finite (the caller then runs
 *      the numpy path, which names the precise problem), or
 *    - (num_points, points, segments): num_points = M' after densification; points = None or a tuple of
 *      bytearrays x, y (float64), row (int64), segment (int64), original (uint8), each M' long;
 *      segments = a tuple of bytearrays first_point, first_row (int64), sum_x, sum_y, sum_z, count_z,
 *      unit_x, unit_y (float64), num_edges (int64), each S long.
 *
 * 2. features(A, K, T, centre_x, centre_y, direction, flags, local_x, local_y, cos_h, sin_h, heading,
 *             step_valid, dx, dy, distance, rel_orientation)
 *
 *    the per-element block of rmpdata.relative.relative_features for A agents, K ranks and T steps.
 *    Per (agent, rank): centre_x, centre_y float32 segment centre relative to the agent's reference
 *    position, direction float64 segment direction, flags uint8 (bit 0: the rank exists, bit 1: the
 *    segment has a direction). Per (agent, step): local_x, local_y float32 agent position relative to the
 *    reference, cos_h, sin_h float32 heading cosine and sine, heading float64 wrapped to [-pi, pi),
 *    step_valid uint8. Outputs: four writable (A, K, T) float32 buffers, NaN where the step is not
 *    valid or the rank does not exist (and rel_orientation also where there is no direction).
 *
 * 3. string_runs(offsets, data, large) -> bytearray of int64 run starts: the rows where a string column
 *    (Arrow offsets int32, or int64 when `large`, and its data buffer) differs from the row before, and
 *    row 0. Long runs of few values (scenario ids, polyline types) are found without hashing a row.
 *
 * 4. squared_distances(A, S, W, centres, reference, first, count, out): out (A, W) float64 writable;
 *    out[a, j] = (cx - rx)^2 + (cy - ry)^2 for the candidate segment first[a] + j (j < count[a]) of
 *    centres (S, 2) float64 and the agent's reference (A, 2) float64, infinity for j >= count[a].
 *
 * Bit-for-bit equal to the numpy paths: every value is made by the same IEEE operations in the same
 * order (interpolation x0 + (k / n) * (x1 - x0); edge length sqrt(dx*dx + dy*dy); sums accumulated point
 * by point from 0.0, like numpy.bincount; float32 products and sums as numpy's float32 ufuncs). setup.py
 * disables FMA contraction, which would change the rounding of a*b + c. Transcendental functions (atan2,
 * hypot of the sums, heading sines) stay on the Python side so both paths share them.
 */
#define PY_SSIZE_T_CLEAN
#define _USE_MATH_DEFINES /* M_PI on MSVC */
#include <Python.h>
#include <math.h>
#include <stdint.h>
#include <string.h>

/* Bumped whenever an input or output of a function changes: the Python side refuses a stale build. */
#define LAYOUT_VERSION 2

typedef struct {
    Py_buffer view;
    int held;
} Input;

static int get_input(PyObject *obj, Input *in, Py_ssize_t itemsize, Py_ssize_t rows, const char *name)
{
    in->held = 0;
    if (obj == Py_None) return 0;
    if (PyObject_GetBuffer(obj, &in->view, PyBUF_C_CONTIGUOUS) < 0) return -1;
    in->held = 1;
    if (in->view.len != itemsize * rows) {
        PyErr_Format(PyExc_ValueError, "%s: expected %zd bytes, got %zd", name, itemsize * rows, in->view.len);
        return -1;
    }
    return 0;
}

static void release_input(Input *in)
{
    if (in->held) PyBuffer_Release(&in->view);
    in->held = 0;
}

/* Pieces edge i (row i -> i + 1) is cut into: 1 unless it lies in one polyline, is densified and longer
 * than the spacing (then ceil(length / spacing), as numpy.ceil(numpy.hypot(dx, dy) / spacing)). */
static inline int64_t edge_pieces(const double *x, const double *y, const uint8_t *same, const uint8_t *densify,
                                  Py_ssize_t i, double spacing)
{
    if (spacing <= 0.0 || !same[i] || (densify != NULL && !densify[i])) return 1;
    double dx = x[i + 1] - x[i], dy = y[i + 1] - y[i];
    if (!(dx * dx + dy * dy > spacing * spacing)) return 1;
    return (int64_t)ceil(hypot(dx, dy) / spacing);
}

/* A growable array of 8-byte values (raw memory: usable without the GIL). */
typedef struct {
    char *data;
    Py_ssize_t size, capacity;
} Grow;

static int grow_to(Grow *g, Py_ssize_t size)
{
    if (size <= g->capacity) return 0;
    Py_ssize_t capacity = g->capacity ? g->capacity : 1024;
    while (capacity < size) capacity *= 2;
    char *data = PyMem_RawRealloc(g->data, (size_t)capacity * 8);
    if (data == NULL) return -1;
    g->data = data, g->capacity = capacity;
    return 0;
}

enum { P_X, P_Y, P_ROW, P_SEGMENT, P_ORIGINAL, NPOINT };
static const Py_ssize_t POINT_SIZE[NPOINT] = {8, 8, 8, 8, 1};
enum { S_FIRST, S_ROW, S_SUM_X, S_SUM_Y, S_SUM_Z, S_COUNT_Z, S_UNIT_X, S_UNIT_Y, S_EDGES, NSEGMENT };
/* Scratch of the polyline in work: its points after densification and its edge lengths. */
enum { W_X, W_Y, W_Z, W_ROW, W_LENGTH, NWORK };

static PyObject *segment(PyObject *self, PyObject *args)
{
    PyObject *ox, *oy, *oz, *ocodes, *opoly, *opoint, *odensify;
    double spacing, max_gap, min_edge;
    Py_ssize_t max_points;
    int balanced, with_points;
    if (!PyArg_ParseTuple(args, "OOOOOOOdndpdp:segment", &ox, &oy, &oz, &ocodes, &opoly, &opoint, &odensify,
                          &spacing, &max_points, &max_gap, &balanced, &min_edge, &with_points))
        return NULL;
    if (max_points < 1) {
        PyErr_SetString(PyExc_ValueError, "max_points must be >= 1");
        return NULL;
    }
    Input ix, iy, iz, icodes, ipoly, ipoint, idensify;
    Input *inputs[] = {&ix, &iy, &iz, &icodes, &ipoly, &ipoint, &idensify};
    for (int k = 0; k < 7; k++) inputs[k]->held = 0;
    PyObject *result = NULL, *points[NPOINT] = {0}, *segments[NSEGMENT] = {0};
    uint8_t *same = NULL;
    int32_t *pieces = NULL;
    Grow work[NWORK], seg[NSEGMENT];
    memset(work, 0, sizeof work);
    memset(seg, 0, sizeof seg);

    if (PyObject_GetBuffer(ox, &ix.view, PyBUF_C_CONTIGUOUS) < 0) goto done;
    ix.held = 1;
    const Py_ssize_t m = ix.view.len / 8;
    if (get_input(oy, &iy, 8, m, "y") || get_input(oz, &iz, 8, m, "z") || get_input(ocodes, &icodes, 4, m, "codes") ||
        get_input(opoly, &ipoly, 4, m, "polyline") || get_input(opoint, &ipoint, 4, m, "point") ||
        get_input(odensify, &idensify, 1, m, "densify"))
        goto done;
    if (!iy.held || !icodes.held || !ipoly.held || !ipoint.held) {
        PyErr_SetString(PyExc_TypeError, "y, codes, polyline and point are required");
        goto done;
    }
    const double *x = ix.view.buf, *y = iy.view.buf, *z = iz.held ? iz.view.buf : NULL;
    const int32_t *codes = icodes.view.buf, *poly = ipoly.view.buf, *point = ipoint.view.buf;
    const uint8_t *densify = idensify.held ? idensify.view.buf : NULL;

    /* Validation and the same-polyline flag of every edge (same[i]: rows i and i + 1, same polyline). */
    same = PyMem_Calloc(m > 0 ? (size_t)m : 1, 1);
    if (same == NULL) {
        PyErr_NoMemory();
        goto done;
    }
    Py_ssize_t bad = -1, total = 0;
    for (Py_ssize_t i = 0; i < m; i++) {
        if (!isfinite(x[i]) || !isfinite(y[i])) {
            bad = i;
            break;
        }
        if (i > 0) {
            int same_scenario = codes[i] == codes[i - 1];
            int same_polyline = same_scenario && poly[i] == poly[i - 1];
            if (codes[i] < codes[i - 1] || (same_scenario && poly[i] < poly[i - 1]) ||
                (same_polyline && point[i] <= point[i - 1])) {
                bad = i;
                break;
            }
            same[i - 1] = (uint8_t)same_polyline;
        }
    }
    if (bad >= 0) {
        result = PyLong_FromSsize_t(bad);
        goto done;
    }
    pieces = PyMem_Malloc(m > 0 ? (size_t)m * sizeof(int32_t) : 1);
    if (pieces == NULL) {
        PyErr_NoMemory();
        goto done;
    }
    for (Py_ssize_t i = 0; i < m; i++) {
        int64_t n = edge_pieces(x, y, same, densify, i, spacing);
        if (n > INT32_MAX) { /* an edge of more than 2^31 interpolated points: leave it to numpy */
            result = PyLong_FromSsize_t(i);
            goto done;
        }
        pieces[i] = (int32_t)n, total += (Py_ssize_t)n;
    }

    double *px = NULL, *py = NULL;
    int64_t *prow = NULL, *pseg = NULL;
    uint8_t *porig = NULL;
    if (with_points) {
        for (int k = 0; k < NPOINT; k++) {
            points[k] = PyByteArray_FromStringAndSize(NULL, POINT_SIZE[k] * total);
            if (points[k] == NULL) goto done;
        }
        px = (double *)PyByteArray_AS_STRING(points[P_X]), py = (double *)PyByteArray_AS_STRING(points[P_Y]);
        prow = (int64_t *)PyByteArray_AS_STRING(points[P_ROW]);
        pseg = (int64_t *)PyByteArray_AS_STRING(points[P_SEGMENT]);
        porig = (uint8_t *)PyByteArray_AS_STRING(points[P_ORIGINAL]);
    }

    int failed = 0;
    Py_ssize_t base = 0, num_segments = 0; /* points and segments of the polylines done */
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t i0 = 0; i0 < m && !failed;) {
        /* The polyline: rows i0 .. i1 - 1. */
        Py_ssize_t i1 = i0 + 1;
        while (i1 < m && same[i1 - 1]) i1++;
        Py_ssize_t n_dense = 0;
        for (Py_ssize_t i = i0; i < i1; i++) n_dense += pieces[i];
        for (int k = 0; k < NWORK; k++)
            if (grow_to(&work[k], n_dense)) failed = 1;
        if (failed) break;
        double *wx = (double *)work[W_X].data, *wy = (double *)work[W_Y].data, *wz = (double *)work[W_Z].data;
        double *wlen = (double *)work[W_LENGTH].data;
        int64_t *wrow = (int64_t *)work[W_ROW].data;
        /* Densify: every row, then the interpolated points of its edge. */
        Py_ssize_t j = 0;
        for (Py_ssize_t i = i0; i < i1; i++) {
            const int32_t n_pieces = pieces[i];
            double zi = z ? z[i] : NAN;
            wx[j] = x[i], wy[j] = y[i], wz[j] = zi, wrow[j] = i, j++;
            for (int32_t k = 1; k < n_pieces; k++, j++) {
                double f = (double)k / (double)n_pieces;
                wx[j] = x[i] + f * (x[i + 1] - x[i]);
                wy[j] = y[i] + f * (y[i + 1] - y[i]);
                wz[j] = zi + f * ((z ? z[i + 1] : NAN) - zi);
                wrow[j] = i;
            }
        }
        for (Py_ssize_t q = 0; q + 1 < n_dense; q++) {
            double dx = wx[q + 1] - wx[q], dy = wy[q + 1] - wy[q];
            wlen[q] = sqrt(dx * dx + dy * dy);
        }
        /* Runs: stretches without an edge longer than max_gap; a run of n points is cut into C =
         * ceil(n / P) chunks, chunk c starting at ceil(c n / C) (balanced) or c P (greedy). */
        for (Py_ssize_t run = 0; run < n_dense && !failed;) {
            Py_ssize_t end = run + 1;
            while (end < n_dense && wlen[end - 1] <= max_gap) end++;
            Py_ssize_t n = end - run, chunks = (n + max_points - 1) / max_points;
            for (int k = 0; k < NSEGMENT; k++)
                if (grow_to(&seg[k], num_segments + chunks)) failed = 1;
            if (failed) break;
            for (Py_ssize_t c = 0; c < chunks; c++) {
                Py_ssize_t f = run + (balanced ? (c * n + chunks - 1) / chunks : c * max_points);
                Py_ssize_t e = c + 1 < chunks
                                   ? run + (balanced ? ((c + 1) * n + chunks - 1) / chunks : (c + 1) * max_points)
                                   : end;
                double sx = 0.0, sy = 0.0, sz = 0.0, cz = 0.0, ux = 0.0, uy = 0.0;
                int64_t edges = 0;
                for (Py_ssize_t q = f; q < e; q++) {
                    sx += wx[q];
                    sy += wy[q];
                    if (isfinite(wz[q])) sz += wz[q], cz += 1.0;
                    if (q + 1 < e && wlen[q] > min_edge) {
                        ux += (wx[q + 1] - wx[q]) / wlen[q];
                        uy += (wy[q + 1] - wy[q]) / wlen[q];
                        edges++;
                    }
                    if (pseg) pseg[base + q] = num_segments;
                }
                Py_ssize_t s = num_segments++;
                ((int64_t *)seg[S_FIRST].data)[s] = base + f;
                ((int64_t *)seg[S_ROW].data)[s] = wrow[f];
                ((double *)seg[S_SUM_X].data)[s] = sx;
                ((double *)seg[S_SUM_Y].data)[s] = sy;
                ((double *)seg[S_SUM_Z].data)[s] = sz;
                ((double *)seg[S_COUNT_Z].data)[s] = cz;
                ((double *)seg[S_UNIT_X].data)[s] = ux;
                ((double *)seg[S_UNIT_Y].data)[s] = uy;
                ((int64_t *)seg[S_EDGES].data)[s] = edges;
            }
            run = end;
        }
        if (px) {
            memcpy(px + base, wx, (size_t)n_dense * 8);
            memcpy(py + base, wy, (size_t)n_dense * 8);
            memcpy(prow + base, wrow, (size_t)n_dense * 8);
            for (Py_ssize_t q = 0; q < n_dense; q++) porig[base + q] = q == 0 || wrow[q] != wrow[q - 1];
        }
        base += n_dense;
        i0 = i1;
    }
    Py_END_ALLOW_THREADS
    if (failed) {
        PyErr_NoMemory();
        goto done;
    }
    for (int k = 0; k < NSEGMENT; k++) {
        segments[k] = PyByteArray_FromStringAndSize(seg[k].data, 8 * num_segments);
        if (segments[k] == NULL) goto done;
    }
    PyObject *point_tuple = Py_None, *segment_tuple = PyTuple_New(NSEGMENT);
    if (segment_tuple == NULL) goto done;
    for (int k = 0; k < NSEGMENT; k++) PyTuple_SET_ITEM(segment_tuple, k, segments[k]), segments[k] = NULL;
    if (with_points) {
        point_tuple = PyTuple_New(NPOINT);
        if (point_tuple == NULL) {
            Py_DECREF(segment_tuple);
            goto done;
        }
        for (int k = 0; k < NPOINT; k++) PyTuple_SET_ITEM(point_tuple, k, points[k]), points[k] = NULL;
    } else {
        Py_INCREF(point_tuple);
    }
    result = Py_BuildValue("(nNN)", total, point_tuple, segment_tuple);

done:
    for (int k = 0; k < NPOINT; k++) Py_XDECREF(points[k]);
    for (int k = 0; k < NSEGMENT; k++) Py_XDECREF(segments[k]);
    for (int k = 0; k < NWORK; k++) PyMem_RawFree(work[k].data);
    for (int k = 0; k < NSEGMENT; k++) PyMem_RawFree(seg[k].data);
    PyMem_Free(same);
    PyMem_Free(pieces);
    for (int k = 0; k < 7; k++) release_input(inputs[k]);
    return result;
}

/* Whether the n bytes at a and b are equal (inline: the ids compared are short). */
static inline int same_bytes(const char *a, const char *b, int64_t n)
{
    for (; n >= 8; n -= 8, a += 8, b += 8) {
        uint64_t u, v;
        memcpy(&u, a, 8), memcpy(&v, b, 8);
        if (u != v) return 0;
    }
    for (; n > 0; n--, a++, b++)
        if (*a != *b) return 0;
    return 1;
}

/* Row starts of the runs of equal values of an Arrow string column; see the header comment (3.). */
static PyObject *string_runs(PyObject *self, PyObject *args)
{
    PyObject *ooffsets, *odata;
    int large;
    if (!PyArg_ParseTuple(args, "OOp:string_runs", &ooffsets, &odata, &large)) return NULL;
    Py_buffer offsets, data;
    if (PyObject_GetBuffer(ooffsets, &offsets, PyBUF_C_CONTIGUOUS) < 0) return NULL;
    if (PyObject_GetBuffer(odata, &data, PyBUF_C_CONTIGUOUS) < 0) {
        PyBuffer_Release(&offsets);
        return NULL;
    }
    const Py_ssize_t width = large ? 8 : 4, rows = offsets.len / width - 1;
    PyObject *result = NULL;
    int64_t *off = NULL;
    Grow starts = {0};
    if (rows < 0 || offsets.len % width) {
        PyErr_SetString(PyExc_ValueError, "string_runs: offsets must hold rows + 1 integers");
        goto done;
    }
    /* Widen the offsets once (int32 columns are the usual case) and check them. */
    off = PyMem_RawMalloc((size_t)(rows + 1) * 8);
    if (off == NULL) {
        PyErr_NoMemory();
        goto done;
    }
    for (Py_ssize_t i = 0; i <= rows; i++) off[i] = large ? ((const int64_t *)offsets.buf)[i] : ((const int32_t *)offsets.buf)[i];
    for (Py_ssize_t i = 0; i < rows; i++)
        if (off[i] > off[i + 1]) {
            PyErr_SetString(PyExc_ValueError, "string_runs: offsets decrease");
            goto done;
        }
    if (rows > 0 && (off[0] < 0 || off[rows] > data.len)) {
        PyErr_SetString(PyExc_ValueError, "string_runs: offsets point outside the data");
        goto done;
    }
    const char *bytes = data.buf;
    if (rows > 0) {
        if (grow_to(&starts, 1)) goto nomemory;
        ((int64_t *)starts.data)[starts.size++] = 0;
    }
    /* Compare each row with the first row of the current run. */
    Py_ssize_t head = 0;
    for (Py_ssize_t i = 1; i < rows; i++) {
        const int64_t length = off[i + 1] - off[i];
        if (length == off[head + 1] - off[head] && same_bytes(bytes + off[i], bytes + off[head], length)) continue;
        if (grow_to(&starts, starts.size + 1)) goto nomemory;
        ((int64_t *)starts.data)[starts.size++] = i;
        head = i;
    }
    result = PyByteArray_FromStringAndSize(starts.data ? starts.data : "", 8 * starts.size);
    goto done;
nomemory:
    PyErr_NoMemory();
done:
    PyMem_RawFree(off);
    PyMem_RawFree(starts.data);
    PyBuffer_Release(&offsets);
    PyBuffer_Release(&data);
    return result;
}

/* Acquire n C-contiguous buffers of exactly bytes[i] bytes each, those from first_writable on writable.
 * Returns how many are held (n on success; fewer, with a Python error set, on failure). */
static int acquire_buffers(PyObject **objs, const Py_ssize_t *bytes, int n, int first_writable, const char *name,
                           Py_buffer *views)
{
    for (int i = 0; i < n; i++) {
        int flags = i >= first_writable ? PyBUF_WRITABLE | PyBUF_C_CONTIGUOUS : PyBUF_C_CONTIGUOUS;
        if (PyObject_GetBuffer(objs[i], &views[i], flags) < 0) return i;
        if (views[i].len != bytes[i]) {
            PyErr_Format(PyExc_ValueError, "%s: buffer %d has %zd bytes, expected %zd", name, i, views[i].len,
                         bytes[i]);
            PyBuffer_Release(&views[i]);
            return i;
        }
    }
    return n;
}

/* Squared distances of agents to their candidate segments; see the header comment (4.). */
static PyObject *squared_distances(PyObject *self, PyObject *args)
{
    PyObject *ocentres, *oreference, *ofirst, *ocount, *oout;
    Py_ssize_t A, S, W;
    if (!PyArg_ParseTuple(args, "nnnOOOOO:squared_distances", &A, &S, &W, &ocentres, &oreference, &ofirst, &ocount,
                          &oout))
        return NULL;
    Py_buffer views[5];
    PyObject *objs[5] = {ocentres, oreference, ofirst, ocount, oout};
    const Py_ssize_t sizes[5] = {16 * S, 16 * A, 8 * A, 8 * A, 8 * A * W};
    PyObject *result = NULL;
    const int got = acquire_buffers(objs, sizes, 5, 4, "squared_distances", views);
    if (got < 5) goto done;
    const double *centres = views[0].buf, *reference = views[1].buf;
    const int64_t *first = views[2].buf, *count = views[3].buf;
    double *out = views[4].buf;
    for (Py_ssize_t a = 0; a < A; a++)
        if (first[a] < 0 || count[a] < 0 || count[a] > W || first[a] + count[a] > S) {
            PyErr_SetString(PyExc_ValueError, "squared_distances: a candidate range is outside the segments");
            goto done;
        }
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t a = 0; a < A; a++) {
        const double rx = reference[2 * a], ry = reference[2 * a + 1];
        const double *c = centres + 2 * first[a];
        double *row = out + a * W;
        Py_ssize_t j = 0;
        for (; j < count[a]; j++) {
            const double dx = c[2 * j] - rx, dy = c[2 * j + 1] - ry;
            row[j] = dx * dx + dy * dy;
        }
        for (; j < W; j++) row[j] = INFINITY;
    }
    Py_END_ALLOW_THREADS
    result = Py_None;
    Py_INCREF(result);
done:
    for (int i = 0; i < got; i++) PyBuffer_Release(&views[i]);
    return result;
}

/* Float32 relative-motion features; see the header comment (2.) for the layout. */
static PyObject *features(PyObject *self, PyObject *args)
{
    enum { CX, CY, DIR, FLAGS, LX, LY, COS, SIN, HEAD, VALID, DX, DY, DIST, ORI, NBUF };
    Py_ssize_t A, K, T;
    PyObject *objs[NBUF];
    if (!PyArg_ParseTuple(args, "nnnOOOOOOOOOOOOOO:features", &A, &K, &T, &objs[CX], &objs[CY], &objs[DIR],
                          &objs[FLAGS], &objs[LX], &objs[LY], &objs[COS], &objs[SIN], &objs[HEAD], &objs[VALID],
                          &objs[DX], &objs[DY], &objs[DIST], &objs[ORI]))
        return NULL;
    if (A < 0 || K < 0 || T < 0) {
        PyErr_SetString(PyExc_ValueError, "features: negative shape");
        return NULL;
    }
    const Py_ssize_t AK = A * K, AT = A * T, AKT = A * K * T;
    const Py_ssize_t bytes[NBUF] = {4 * AK, 4 * AK, 8 * AK, AK, 4 * AT, 4 * AT, 4 * AT, 4 * AT, 8 * AT, AT,
                                    4 * AKT, 4 * AKT, 4 * AKT, 4 * AKT};
    Py_buffer views[NBUF];
    PyObject *result = NULL;
    const int got = acquire_buffers(objs, bytes, NBUF, DX, "features", views);
    if (got < NBUF) goto done;
    const float *cx = views[CX].buf, *cy = views[CY].buf, *lx = views[LX].buf, *ly = views[LY].buf;
    const float *cs = views[COS].buf, *sn = views[SIN].buf;
    const double *dir = views[DIR].buf, *head = views[HEAD].buf;
    const uint8_t *flag = views[FLAGS].buf, *valid = views[VALID].buf;
    float *odx = views[DX].buf, *ody = views[DY].buf, *odist = views[DIST].buf, *oori = views[ORI].buf;
    const float pi32 = (float)M_PI, two_pi32 = (float)(2.0 * M_PI);
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t a = 0; a < A; a++) {
        for (Py_ssize_t k = 0; k < K; k++) {
            const Py_ssize_t ak = a * K + k;
            const int exists = flag[ak] & 1, has_direction = (flag[ak] & 2) != 0;
            for (Py_ssize_t t = 0; t < T; t++) {
                const Py_ssize_t at = a * T + t, o = ak * T + t;
                if (!exists || !valid[at]) {
                    odx[o] = ody[o] = odist[o] = oori[o] = NAN;
                    continue;
                }
                /* One rounding per float32 operation, as numpy's elementwise ufuncs (no contraction). */
                const float rx = cx[ak] - lx[at], ry = cy[ak] - ly[at];
                const float c = cs[at], s = sn[at];
                odx[o] = c * rx + s * ry;
                ody[o] = c * ry - s * rx;
                odist[o] = sqrtf(rx * rx + ry * ry);
                if (!has_direction) {
                    oori[o] = NAN;
                    continue;
                }
                double diff = dir[ak] - head[at];
                diff = diff >= M_PI ? diff - 2.0 * M_PI : (diff < -M_PI ? diff + 2.0 * M_PI : diff);
                const float w = (float)diff;
                oori[o] = w >= pi32 ? w - two_pi32 : (w < -pi32 ? -pi32 : w);
            }
        }
    }
    Py_END_ALLOW_THREADS
    result = Py_None;
    Py_INCREF(result);
done:
    for (int i = 0; i < got; i++) PyBuffer_Release(&views[i]);
    return result;
}

static PyMethodDef methods[] = {
    {"segment", segment, METH_VARARGS, "Validate, densify and segment map points (see rmpdata/_kernels.c)."},
    {"features", features, METH_VARARGS, "Relative-motion features of (agent, rank, step) (see rmpdata/_kernels.c)."},
    {"string_runs", string_runs, METH_VARARGS, "Run starts of an Arrow string column (see rmpdata/_kernels.c)."},
    {"squared_distances", squared_distances, METH_VARARGS, "Agent-to-candidate squared distances (see rmpdata/_kernels.c)."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_kernels",
    "Compiled fast paths of rmpdata.segments and rmpdata.relative (optional; numpy gives identical results).", -1, methods,
};

PyMODINIT_FUNC PyInit__kernels(void)
{
    PyObject *mod = PyModule_Create(&module);
    if (mod == NULL) return NULL;
    if (PyModule_AddIntConstant(mod, "LAYOUT_VERSION", LAYOUT_VERSION) < 0) {
        Py_DECREF(mod);
        return NULL;
    }
    return mod;
}
