/*
 * Compiled fast paths of map segmentation (rmpdata.segments) and relative motion (rmpdata.relative).
 * Optional: without a C compiler the numpy paths, which give identical results bit for bit, are used.
 *
 * 1. segment(x, y, z, codes, polyline, point, densify, spacing, max_points, max_gap, balanced, min_edge)
 *
 * takes the map columns as buffers (x, y, z float64; codes = scenario position, polyline_index and
 * point_index int32; densify uint8 per row = "this row's polyline type is densified"; z and densify may
 * be None) and does, in one call, what the numpy path of segments.py does in many passes: check the row
 * order and finiteness, interpolate points on long edges, cut runs into chunks, and accumulate the
 * per-segment sums. It returns
 *
 *   - an int, the first offending row, when a row is out of order or non-finite (the caller then runs the
 *     numpy path, which names the precise problem), or
 *   - a tuple of bytearrays (wrapped by numpy.frombuffer on the Python side):
 *     per point (M'): x, y, z (float64), row (int64), segment (int64), original (uint8);
 *     per segment (S): first_point (int64), sum_x, sum_y, sum_z, count_z, unit_x, unit_y (float64),
 *     num_edges (int64).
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
 * Bit-for-bit equal to the numpy paths: every value is made by the same IEEE operations in the same order
 * (interpolation x0 + (k / n) * (x1 - x0); edge length sqrt(dx*dx + dy*dy); sums accumulated point by
 * point from 0.0, like numpy.bincount; float32 products and sums as numpy's elementwise float32 ufuncs). Build flags disable FMA contraction (see setup.py), which would
 * otherwise change the rounding of a*b + c. Transcendental functions (atan2, hypot of the sums) stay on
 * the Python side so both paths share them.
 */
#define PY_SSIZE_T_CLEAN
#define _USE_MATH_DEFINES /* M_PI on MSVC */
#include <Python.h>
#include <math.h>
#include <stdint.h>
#include <string.h>

/* Bumped whenever the inputs or outputs of `segment` or `features` change: the Python side refuses a stale build. */
#define LAYOUT_VERSION 1

enum { P_X, P_Y, P_Z, P_ROW, P_SEGMENT, P_ORIGINAL, NPOINT };
enum { S_FIRST, S_SUM_X, S_SUM_Y, S_SUM_Z, S_COUNT_Z, S_UNIT_X, S_UNIT_Y, S_EDGES, NSEGMENT };
static const size_t POINT_SIZE[NPOINT] = {8, 8, 8, 8, 8, 1};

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
static int64_t edge_pieces(const double *x, const double *y, const uint8_t *same, const uint8_t *densify,
                           Py_ssize_t i, double spacing)
{
    if (spacing <= 0.0 || !same[i] || (densify != NULL && !densify[i])) return 1;
    double dx = x[i + 1] - x[i], dy = y[i + 1] - y[i];
    if (!(dx * dx + dy * dy > spacing * spacing)) return 1;
    return (int64_t)ceil(hypot(dx, dy) / spacing);
}

static PyObject *segment(PyObject *self, PyObject *args)
{
    PyObject *ox, *oy, *oz, *ocodes, *opoly, *opoint, *odensify;
    double spacing, max_gap, min_edge;
    Py_ssize_t max_points;
    int balanced;
    if (!PyArg_ParseTuple(args, "OOOOOOOdndpd:segment", &ox, &oy, &oz, &ocodes, &opoly, &opoint, &odensify,
                          &spacing, &max_points, &max_gap, &balanced, &min_edge))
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
    double *length = NULL;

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
    Py_BEGIN_ALLOW_THREADS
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
    if (bad < 0)
        for (Py_ssize_t i = 0; i < m; i++) total += (Py_ssize_t)edge_pieces(x, y, same, densify, i, spacing);
    Py_END_ALLOW_THREADS
    if (bad >= 0) {
        result = PyLong_FromSsize_t(bad);
        goto done;
    }

    for (int k = 0; k < NPOINT; k++) {
        points[k] = PyByteArray_FromStringAndSize(NULL, (Py_ssize_t)POINT_SIZE[k] * total);
        if (points[k] == NULL) goto done;
    }
    double *px = (double *)PyByteArray_AS_STRING(points[P_X]), *py = (double *)PyByteArray_AS_STRING(points[P_Y]);
    double *pz = (double *)PyByteArray_AS_STRING(points[P_Z]);
    int64_t *prow = (int64_t *)PyByteArray_AS_STRING(points[P_ROW]);
    int64_t *pseg = (int64_t *)PyByteArray_AS_STRING(points[P_SEGMENT]);
    uint8_t *porig = (uint8_t *)PyByteArray_AS_STRING(points[P_ORIGINAL]);
    /* length[p]: edge p -> p + 1 in metres, or -1 where the two points are in different polylines. */
    length = PyMem_Malloc(total > 0 ? (size_t)total * sizeof(double) : 1);
    if (length == NULL) {
        PyErr_NoMemory();
        goto done;
    }
    Py_ssize_t num_segments = 0;

    Py_BEGIN_ALLOW_THREADS
    /* Densify: every row, then the interpolated points of its edge. */
    Py_ssize_t j = 0;
    for (Py_ssize_t i = 0; i < m; i++) {
        int64_t pieces = edge_pieces(x, y, same, densify, i, spacing);
        double zi = z ? z[i] : NAN;
        px[j] = x[i], py[j] = y[i], pz[j] = zi, prow[j] = i, porig[j] = 1, j++;
        for (int64_t k = 1; k < pieces; k++, j++) {
            double f = (double)k / (double)pieces;
            px[j] = x[i] + f * (x[i + 1] - x[i]);
            py[j] = y[i] + f * (y[i + 1] - y[i]);
            pz[j] = zi + f * ((z ? z[i + 1] : NAN) - zi);
            prow[j] = i, porig[j] = 0;
        }
    }
    /* Edges: within one polyline when their source row's edge is (interpolated points lie inside one
     * edge). Then count the segments: runs are maximal stretches of one polyline without an edge longer
     * than max_gap; a run of n points is cut into ceil(n / P) chunks. */
    Py_ssize_t run_points = 0;
    for (Py_ssize_t p = 0; p < total; p++) {
        int joined = p + 1 < total && (prow[p + 1] == prow[p] || same[prow[p]]);
        double dx = joined ? px[p + 1] - px[p] : 0.0, dy = joined ? py[p + 1] - py[p] : 0.0;
        length[p] = joined ? sqrt(dx * dx + dy * dy) : -1.0;
        run_points++;
        if (!(length[p] >= 0.0 && length[p] <= max_gap)) {
            num_segments += (run_points + max_points - 1) / max_points;
            run_points = 0;
        }
    }
    Py_END_ALLOW_THREADS

    for (int k = 0; k < NSEGMENT; k++) {
        segments[k] = PyByteArray_FromStringAndSize(NULL, 8 * num_segments);
        if (segments[k] == NULL) goto done;
    }
    int64_t *sfirst = (int64_t *)PyByteArray_AS_STRING(segments[S_FIRST]);
    int64_t *sedges = (int64_t *)PyByteArray_AS_STRING(segments[S_EDGES]);
    double *ssum[NSEGMENT];
    for (int k = S_SUM_X; k <= S_UNIT_Y; k++) ssum[k] = (double *)PyByteArray_AS_STRING(segments[k]);

    Py_BEGIN_ALLOW_THREADS
    /* Chunk c of a run of n points in C chunks starts at ceil(c n / C) (balanced) or c P (greedy); sums
     * are accumulated point by point from 0.0. */
    Py_ssize_t run = 0, s = 0;
    while (run < total) {
        Py_ssize_t end = run;
        while (length[end] >= 0.0 && length[end] <= max_gap) end++;
        end++; /* one past the run's last point */
        Py_ssize_t n = end - run, chunks = (n + max_points - 1) / max_points;
        for (Py_ssize_t c = 0; c < chunks; c++, s++) {
            Py_ssize_t f = run + (balanced ? (c * n + chunks - 1) / chunks : c * max_points);
            Py_ssize_t e = c + 1 < chunks ? run + (balanced ? ((c + 1) * n + chunks - 1) / chunks : (c + 1) * max_points)
                                          : end;
            double sx = 0.0, sy = 0.0, sz = 0.0, cz = 0.0, ux = 0.0, uy = 0.0;
            int64_t edges = 0;
            for (Py_ssize_t p = f; p < e; p++) {
                pseg[p] = s;
                sx += px[p];
                sy += py[p];
                if (isfinite(pz[p])) sz += pz[p], cz += 1.0;
                if (p + 1 < e && length[p] > min_edge) {
                    ux += (px[p + 1] - px[p]) / length[p];
                    uy += (py[p + 1] - py[p]) / length[p];
                    edges++;
                }
            }
            sfirst[s] = f, sedges[s] = edges;
            ssum[S_SUM_X][s] = sx, ssum[S_SUM_Y][s] = sy, ssum[S_SUM_Z][s] = sz, ssum[S_COUNT_Z][s] = cz;
            ssum[S_UNIT_X][s] = ux, ssum[S_UNIT_Y][s] = uy;
        }
        run = end;
    }
    Py_END_ALLOW_THREADS

    result = PyTuple_New(NPOINT + NSEGMENT);
    if (result == NULL) goto done;
    for (int k = 0; k < NPOINT; k++) PyTuple_SET_ITEM(result, k, points[k]), points[k] = NULL;
    for (int k = 0; k < NSEGMENT; k++) PyTuple_SET_ITEM(result, NPOINT + k, segments[k]), segments[k] = NULL;

done:
    for (int k = 0; k < NPOINT; k++) Py_XDECREF(points[k]);
    for (int k = 0; k < NSEGMENT; k++) Py_XDECREF(segments[k]);
    PyMem_Free(same);
    PyMem_Free(length);
    for (int k = 0; k < 7; k++) release_input(inputs[k]);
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
    const Py_ssize_t itemsize[NBUF] = {4, 4, 8, 1, 4, 4, 4, 4, 8, 1, 4, 4, 4, 4};
    const Py_ssize_t rows[NBUF] = {A * K, A * K, A * K, A * K, A * T, A * T, A * T, A * T, A * T, A * T,
                                   A * K * T, A * K * T, A * K * T, A * K * T};
    Py_buffer views[NBUF];
    int got = 0;
    PyObject *result = NULL;
    for (; got < NBUF; got++) {
        int flags = got >= DX ? PyBUF_WRITABLE | PyBUF_C_CONTIGUOUS : PyBUF_C_CONTIGUOUS;
        if (PyObject_GetBuffer(objs[got], &views[got], flags) < 0) goto done;
        if (views[got].len != itemsize[got] * rows[got]) {
            PyErr_Format(PyExc_ValueError, "features: buffer %d has %zd bytes, expected %zd", got, views[got].len,
                         itemsize[got] * rows[got]);
            PyBuffer_Release(&views[got]);
            goto done;
        }
    }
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
