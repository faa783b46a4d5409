/* The simulator's per-slot loop, compiled ahead of time: aoi_trace.kernel.slot_loop in C.
 *
 * The same IEEE double operations in the same order as the Python loop (and so as its numba
 * compilation): each sum starts from the same term and adds the products j = 0 .. d-1 in turn, a
 * multiplication then an addition, never fused. pyproject.toml compiles this file with
 * -ffp-contract=off and without -ffast-math; the #error below refuses a fast-math build.
 *
 * slot_loop(A, A_cl, BK, K, w_prev, restart_z, departure, departure_age, z, e, x0, aoi0,
 *           x, x_hat, u, aoi) -> None
 *
 * Every argument but aoi0 is a C-contiguous buffer: A, A_cl, BK (d, d), K (q, d), w_prev (n, d)
 * float64; restart_z, departure (n,) bool; departure_age (one per departure) int64. z and e hold
 * the carries z0 and e0 on entry and the last slot's z and e on return (d float64 each); x0 is the
 * carried x. The outputs x, x_hat (n, d), u (n, q) float64 and aoi (n,) int64 are written.
 *
 * decide(values, clip, idle, first, generated, last, delays, delay_at, delay_end, loop, transmission, slot,
 *        count, free, decided, until) -> (free, decided, count, status)
 *
 * The network simulator's max-error and index decisions, one packet at a time
 * (aoi_trace.network.simulator.NetworkSimulator._decide_by_state): while the channel frees before
 * slot until, serve the loop i of largest values[i, free - generated[i]] (N rows of one width;
 * with clip, ages past the width read its last column), ties to the loop never served (the lowest
 * number first), then to the smallest last decision; with idle, when that value is below 0 the
 * channel idles until some loop's index can reach 0 (first[i]: loop i's first age of index >= 0)
 * or until. A served loop i takes delays[delay_at[i]] (delay_at[i] < delay_end[i]) and frees the
 * channel max(Y, 1) slots later. generated, last, delay_at (N int64) are updated in place; the
 * decisions are written to loop (from 0), transmission and slot from index count on. status is -1
 * when the channel frees at or past until, -2 when an age reaches the width without clip (a wider
 * table is needed), and i >= 0 when loop i is to be served but its delays are used up; the state
 * returned is then the one before that decision.
 *
 * fill_records(buf, offsets, template, columns) -> None
 *
 * The MCAP writer's records of one channel (aoi_trace.recorders.mcaplog.encode.write_records): record r
 * is the template's bytes at buf[offsets[r]], then each column (position, width, values) writes its
 * value r, the width bytes at values[r * width], at that record's byte position. buf is a writable
 * buffer, offsets n int64, template the record's L constant bytes, values n * width bytes each; every
 * record lies inside buf and every value inside its record, or nothing is written.
 *
 * gather_records(buf, offsets, head, size, columns) -> bool
 *
 * The MCAP reader's records of one channel (aoi_trace.recorders.mcaplog.records.MessageLayout.gather),
 * fill_records undone: record r is the size bytes at buf[offsets[r]], and each column (position,
 * width, out) gets its value r, the width bytes at that record's byte position, at out[r * width].
 * offsets is a one-dimensional buffer of n int64 of any stride (a MessageIndex's offsets as a view of
 * its (log_time, offset) pairs); out is n * width writable bytes each. True when every record lies
 * inside buf and begins with head's 11 bytes (its opcode, length and channel id); False, and the outputs
 * are not to be used, when one does not.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdint.h>
#include <string.h>

#ifdef __FAST_MATH__
#error "aoi_trace._kernel must be compiled without -ffast-math: the logs depend on every bit"
#endif

#if defined(__clang__)
#pragma STDC FP_CONTRACT OFF
#endif

static void loop(Py_ssize_t n, Py_ssize_t d, Py_ssize_t q, const double *A, const double *A_cl,
                 const double *BK, const double *K, const double *w_prev, const unsigned char *restart_z,
                 const unsigned char *departure, const int64_t *departure_age, double *z, double *e,
                 const double *x0, int64_t aoi0, double *x, double *x_hat, double *u, int64_t *aoi,
                 double *scratch) {
    double *z_prev = scratch, *e_prev = scratch + d;
    int64_t age = aoi0;
    Py_ssize_t k = 0;
    for (Py_ssize_t m = 0; m < n; m++) {  /* slot m + 1 of the Python loop's rows */
        const double *w = w_prev + m * d;
        const double *x_last = m == 0 ? x0 : x + (m - 1) * d;
        memcpy(z_prev, z, (size_t)d * sizeof(double));
        memcpy(e_prev, e, (size_t)d * sizeof(double));
        for (Py_ssize_t i = 0; i < d; i++) {
            double s = w[i];
            if (!restart_z[m]) {
                for (Py_ssize_t j = 0; j < d; j++) {
                    s += A[i * d + j] * z_prev[j];
                }
            }
            z[i] = s;
        }
        if (departure[m]) {
            age = departure_age[k];
            k++;
            for (Py_ssize_t i = 0; i < d; i++) {
                e[i] = z[i];
            }
        } else {
            age += 1;
            for (Py_ssize_t i = 0; i < d; i++) {
                double s = w[i];
                for (Py_ssize_t j = 0; j < d; j++) {
                    s += A[i * d + j] * e_prev[j];
                }
                e[i] = s;
            }
        }
        aoi[m] = age;
        double *x_now = x + m * d, *x_hat_now = x_hat + m * d;
        for (Py_ssize_t i = 0; i < d; i++) {
            double s = w[i];
            for (Py_ssize_t j = 0; j < d; j++) {
                s += A_cl[i * d + j] * x_last[j] + BK[i * d + j] * e_prev[j];
            }
            x_now[i] = s;
            x_hat_now[i] = s - e[i];
        }
        for (Py_ssize_t r = 0; r < q; r++) {
            double s = 0.0;
            for (Py_ssize_t j = 0; j < d; j++) {
                s -= K[r * d + j] * x_hat_now[j];
            }
            u[m * q + r] = s;
        }
    }
}

#define N_BUFFERS 15

static PyObject *slot_loop(PyObject *self, PyObject *args) {
    (void)self;
    Py_buffer b[N_BUFFERS];
    long long aoi0;
    memset(b, 0, sizeof(b));
    /* A A_cl BK K w_prev restart_z departure departure_age z e x0 | aoi0 | x x_hat u aoi */
    if (!PyArg_ParseTuple(args, "y*y*y*y*y*y*y*y*w*w*y*Lw*w*w*w*:slot_loop", &b[0], &b[1], &b[2], &b[3], &b[4],
                          &b[5], &b[6], &b[7], &b[8], &b[9], &b[10], &aoi0, &b[11], &b[12], &b[13], &b[14])) {
        for (int i = 0; i < N_BUFFERS; i++) {
            if (b[i].obj != NULL) PyBuffer_Release(&b[i]);
        }
        return NULL;
    }
    PyObject *result = NULL;
    double *scratch = NULL;
    const Py_ssize_t f = (Py_ssize_t)sizeof(double), g = (Py_ssize_t)sizeof(int64_t);
    Py_ssize_t d = b[8].len / f;
    Py_ssize_t n = d > 0 ? b[4].len / (f * d) : 0;
    Py_ssize_t q = d > 0 ? b[3].len / (f * d) : 0;
    if (d <= 0 || b[0].len != d * d * f || b[1].len != d * d * f || b[2].len != d * d * f ||
        b[3].len != q * d * f || b[4].len != n * d * f || b[5].len != n || b[6].len != n ||
        b[7].len % g != 0 || b[9].len != d * f || b[10].len != d * f || b[11].len != n * d * f ||
        b[12].len != n * d * f || b[13].len != n * q * f || b[14].len != n * g) {
        PyErr_SetString(PyExc_ValueError, "slot_loop: the buffers' sizes do not agree with one another");
        goto done;
    }
    const unsigned char *departure = b[6].buf;
    Py_ssize_t departures = 0;
    for (Py_ssize_t m = 0; m < n; m++) departures += departure[m] != 0;
    if (departures > b[7].len / g) {
        PyErr_SetString(PyExc_ValueError, "slot_loop: fewer departure ages than departures");
        goto done;
    }
    scratch = PyMem_Malloc((size_t)(2 * d) * sizeof(double));
    if (scratch == NULL) {
        PyErr_NoMemory();
        goto done;
    }
    Py_BEGIN_ALLOW_THREADS
    loop(n, d, q, b[0].buf, b[1].buf, b[2].buf, b[3].buf, b[4].buf, b[5].buf, departure, b[7].buf, b[8].buf,
         b[9].buf, b[10].buf, (int64_t)aoi0, b[11].buf, b[12].buf, b[13].buf, b[14].buf, scratch);
    Py_END_ALLOW_THREADS
    result = Py_None;
    Py_INCREF(result);
done:
    PyMem_Free(scratch);
    for (int i = 0; i < N_BUFFERS; i++) PyBuffer_Release(&b[i]);
    return result;
}

/* The decisions of decide() (the file's opening comment); returns the status. */
static Py_ssize_t decide_loop(Py_ssize_t n, Py_ssize_t width, const double *values, int clip, int idle,
                              const int64_t *first, int64_t *generated, int64_t *last, const int64_t *delays,
                              int64_t *delay_at, const int64_t *delay_end, int64_t *out_loop, int64_t *out_y,
                              int64_t *out_slot, Py_ssize_t capacity, Py_ssize_t *count, int64_t *free_slot,
                              int64_t *decided, int64_t until) {
    int64_t free = *free_slot, k = *decided;
    Py_ssize_t c = *count, status = -1;
    while (free < until) {
        int64_t oldest = generated[0];
        for (Py_ssize_t i = 1; i < n; i++) {
            if (generated[i] < oldest) oldest = generated[i];
        }
        if (!clip && free - oldest >= width) {
            status = -2;
            break;
        }
        /* Python's max(): the first value, replaced by each one greater than it; then ties by last decision */
        Py_ssize_t best = 0;
        int64_t age = free - generated[0];
        double top = values[clip && age >= width ? width - 1 : age];
        if (!isnan(top)) {
            for (Py_ssize_t i = 1; i < n; i++) {
                age = free - generated[i];
                double v = values[i * width + (clip && age >= width ? width - 1 : age)];
                if (v > top) {
                    top = v;
                    best = i;
                } else if (v == top && last[i] < last[best]) {
                    best = i;
                }
            }
        }
        if (idle && top < 0.0) { /* waiting beats sending: idle until some loop's index can reach 0 */
            int64_t skip = until - free;
            for (Py_ssize_t i = 0; i < n; i++) {
                int64_t now = free - generated[i];
                int64_t wait = (first[i] > now + 1 ? first[i] : now + 1) - now;
                if (wait < skip) skip = wait;
            }
            free += skip;
            continue;
        }
        if (delay_at[best] >= delay_end[best]) {
            status = best;
            break;
        }
        if (c >= capacity) {
            status = -3;
            break;
        }
        int64_t y = delays[delay_at[best]++];
        out_loop[c] = best;
        out_y[c] = y;
        out_slot[c] = free;
        c++;
        generated[best] = free;
        last[best] = k++;
        free += y > 1 ? y : 1;
    }
    *free_slot = free;
    *decided = k;
    *count = c;
    return status;
}

#define N_DECIDE 10

static PyObject *decide(PyObject *self, PyObject *args) {
    (void)self;
    Py_buffer b[N_DECIDE];
    int clip, idle;
    Py_ssize_t count;
    long long free, decided, until;
    memset(b, 0, sizeof(b));
    /* values | clip idle | first generated last delays delay_at delay_end loop transmission slot | count free
     * decided until */
    if (!PyArg_ParseTuple(args, "y*ppy*w*w*y*w*y*w*w*w*nLLL:decide", &b[0], &clip, &idle, &b[1], &b[2], &b[3], &b[4],
                          &b[5], &b[6], &b[7], &b[8], &b[9], &count, &free, &decided, &until)) {
        for (int i = 0; i < N_DECIDE; i++) {
            if (b[i].obj != NULL) PyBuffer_Release(&b[i]);
        }
        return NULL;
    }
    PyObject *result = NULL;
    const Py_ssize_t f = (Py_ssize_t)sizeof(double), g = (Py_ssize_t)sizeof(int64_t);
    Py_ssize_t n = b[2].len / g;
    Py_ssize_t width = n > 0 ? b[0].len / (f * n) : 0;
    Py_ssize_t capacity = b[7].len / g;
    Py_ssize_t n_delays = b[4].len / g;
    if (n <= 0 || width <= 0 || b[0].len != n * width * f || b[2].len != n * g || b[1].len != n * g ||
        b[3].len != n * g || b[5].len != n * g || b[6].len != n * g || b[4].len % g != 0 ||
        b[7].len % g != 0 || b[8].len != capacity * g || b[9].len != capacity * g || count < 0 ||
        count > capacity) {
        PyErr_SetString(PyExc_ValueError, "decide: the buffers' sizes do not agree with one another");
        goto done;
    }
    const int64_t *generated = b[2].buf, *at = b[5].buf, *end = b[6].buf;
    for (Py_ssize_t i = 0; i < n; i++) {
        if (generated[i] > free || at[i] < 0 || at[i] > end[i] || end[i] > n_delays) {
            PyErr_SetString(PyExc_ValueError, "decide: a loop's generation slot or delays are out of range");
            goto done;
        }
    }
    int64_t free_slot = free, k = decided;
    Py_ssize_t status;
    Py_BEGIN_ALLOW_THREADS
    status = decide_loop(n, width, b[0].buf, clip, idle, b[1].buf, b[2].buf, b[3].buf, b[4].buf, b[5].buf, end,
                         b[7].buf, b[8].buf, b[9].buf, capacity, &count, &free_slot, &k, (int64_t)until);
    Py_END_ALLOW_THREADS
    if (status == -3) {
        PyErr_SetString(PyExc_ValueError, "decide: more decisions than the output holds");
        goto done;
    }
    result = Py_BuildValue("LLnn", (long long)free_slot, (long long)k, count, status);
done:
    for (int i = 0; i < N_DECIDE; i++) PyBuffer_Release(&b[i]);
    return result;
}

#define MAX_COLUMNS 16

/* Copy one column's values into the records at offsets + position: fixed widths as fixed-size copies. */
static void fill_column(unsigned char *buf, const int64_t *offsets, Py_ssize_t n, Py_ssize_t position,
                        Py_ssize_t width, const unsigned char *values) {
    switch (width) {
        case 4:
            for (Py_ssize_t r = 0; r < n; r++) memcpy(buf + offsets[r] + position, values + 4 * r, 4);
            break;
        case 8:
            for (Py_ssize_t r = 0; r < n; r++) memcpy(buf + offsets[r] + position, values + 8 * r, 8);
            break;
        default:
            for (Py_ssize_t r = 0; r < n; r++) memcpy(buf + offsets[r] + position, values + width * r, (size_t)width);
    }
}

/* The columns (position, width, buffer) of fill_records and gather_records, parsed with format ("nny*" or
 * "nnw*" and the caller's name): each value of width bytes inside a record of size bytes, each buffer n * width
 * bytes. 0 when all are; -1 with the error set when one is not. *got counts the buffers held, to release. */
static int parse_columns(PyObject *columns, const char *format, const char *name, Py_ssize_t size, Py_ssize_t n,
                         Py_ssize_t *position, Py_ssize_t *width, Py_buffer *values, Py_ssize_t *got) {
    for (*got = 0; *got < PyTuple_GET_SIZE(columns); (*got)++) {
        Py_ssize_t c = *got;
        if (!PyArg_ParseTuple(PyTuple_GET_ITEM(columns, c), format, &position[c], &width[c], &values[c])) {
            return -1;
        }
        if (position[c] < 0 || width[c] < 0 || width[c] > size - position[c] || values[c].len != n * width[c]) {
            PyErr_Format(PyExc_ValueError, "%s: a column's values do not fit its records", name);
            (*got)++;
            return -1;
        }
    }
    return 0;
}

static PyObject *fill_records(PyObject *self, PyObject *args) {
    (void)self;
    Py_buffer buf, offsets, template;
    PyObject *columns;
    Py_buffer values[MAX_COLUMNS];
    Py_ssize_t position[MAX_COLUMNS], width[MAX_COLUMNS];
    Py_ssize_t k = 0, got = 0;
    PyObject *result = NULL;
    memset(values, 0, sizeof(values));
    memset(&buf, 0, sizeof(buf));
    memset(&offsets, 0, sizeof(offsets));
    memset(&template, 0, sizeof(template));
    if (!PyArg_ParseTuple(args, "w*y*y*O!:fill_records", &buf, &offsets, &template, &PyTuple_Type, &columns)) {
        if (buf.obj != NULL) PyBuffer_Release(&buf);
        if (offsets.obj != NULL) PyBuffer_Release(&offsets);
        if (template.obj != NULL) PyBuffer_Release(&template);
        return NULL;
    }
    const Py_ssize_t g = (Py_ssize_t)sizeof(int64_t), size = template.len;
    const Py_ssize_t n = offsets.len / g;
    if (offsets.len % g != 0 || PyTuple_GET_SIZE(columns) > MAX_COLUMNS) {
        PyErr_SetString(PyExc_ValueError, "fill_records: offsets are not int64, or too many columns");
        goto done;
    }
    if (parse_columns(columns, "nny*:fill_records column", "fill_records", size, n, position, width, values, &got) < 0) {
        goto done;
    }
    const int64_t *at = offsets.buf;
    for (Py_ssize_t r = 0; r < n; r++) {
        if (at[r] < 0 || at[r] > buf.len - size) {
            PyErr_SetString(PyExc_ValueError, "fill_records: a record does not lie inside the buffer");
            goto done;
        }
    }
    Py_BEGIN_ALLOW_THREADS
    unsigned char *out = buf.buf;
    for (Py_ssize_t r = 0; r < n; r++) memcpy(out + at[r], template.buf, (size_t)size);
    for (k = 0; k < got; k++) fill_column(out, at, n, position[k], width[k], values[k].buf);
    Py_END_ALLOW_THREADS
    result = Py_None;
    Py_INCREF(result);
done:
    for (k = 0; k < got; k++) PyBuffer_Release(&values[k]);
    PyBuffer_Release(&buf);
    PyBuffer_Release(&offsets);
    PyBuffer_Release(&template);
    return result;
}

/* Offset r of a one-dimensional int64 buffer of any stride (a view need not be aligned). */
static inline int64_t offset_at(const char *offsets, Py_ssize_t stride, Py_ssize_t r) {
    int64_t o;
    memcpy(&o, offsets + r * stride, sizeof(o));
    return o;
}

/* Copy one column's values out of the records at offsets + position: fixed widths as fixed-size copies. */
static void gather_column(const unsigned char *buf, const char *offsets, Py_ssize_t stride, Py_ssize_t n,
                          Py_ssize_t position, Py_ssize_t width, unsigned char *out) {
    const unsigned char *at = buf + position;
    switch (width) {
        case 8:
            for (Py_ssize_t r = 0; r < n; r++) memcpy(out + 8 * r, at + offset_at(offsets, stride, r), 8);
            break;
        case 16:
            for (Py_ssize_t r = 0; r < n; r++) memcpy(out + 16 * r, at + offset_at(offsets, stride, r), 16);
            break;
        default:
            for (Py_ssize_t r = 0; r < n; r++) {
                memcpy(out + width * r, at + offset_at(offsets, stride, r), (size_t)width);
            }
    }
}

/* A Message record's opcode (1 byte), record length (8) and channel id (2). */
#define HEAD_BYTES 11
/* Records checked and copied out together while they are still in the first-level cache: 64 at a time, a
 * 4e6-slot log's decoding took 0.18-0.28 s of CPU, against 0.40-0.50 s in passes over a whole channel. */
#define GATHER_BLOCK 64

static PyObject *gather_records(PyObject *self, PyObject *args) {
    (void)self;
    Py_buffer buf, offsets, head;
    Py_ssize_t size;
    PyObject *offsets_obj, *columns;
    Py_buffer out[MAX_COLUMNS];
    Py_ssize_t position[MAX_COLUMNS], width[MAX_COLUMNS];
    Py_ssize_t k = 0, got = 0;
    PyObject *result = NULL;
    memset(out, 0, sizeof(out));
    memset(&offsets, 0, sizeof(offsets));
    if (!PyArg_ParseTuple(args, "y*Oy*nO!:gather_records", &buf, &offsets_obj, &head, &size, &PyTuple_Type, &columns)) {
        return NULL;  /* "y*" releases what it took when a later argument fails */
    }
    if (PyObject_GetBuffer(offsets_obj, &offsets, PyBUF_STRIDES) < 0) {
        goto done;
    }
    if (offsets.ndim != 1 || offsets.itemsize != (Py_ssize_t)sizeof(int64_t) || head.len != HEAD_BYTES ||
        size < HEAD_BYTES || PyTuple_GET_SIZE(columns) > MAX_COLUMNS) {
        PyErr_SetString(PyExc_ValueError, "gather_records: offsets are not one-dimensional int64, or a bad head, "
                                          "size or column count");
        goto done;
    }
    const Py_ssize_t n = offsets.shape[0], stride = offsets.strides[0];
    if (parse_columns(columns, "nnw*:gather_records column", "gather_records", size, n, position, width, out, &got) < 0) {
        goto done;
    }
    const char *at = offsets.buf;
    const unsigned char *in = buf.buf;
    uint64_t head8;  /* bytes 0..7 and 3..10 of the head, compared as two words */
    uint64_t head_tail;
    memcpy(&head8, head.buf, 8);
    memcpy(&head_tail, (const unsigned char *)head.buf + 3, 8);
    int fits = 1;
    Py_BEGIN_ALLOW_THREADS
    /* a block of records at a time: its columns are copied while its records are still in the cache */
    for (Py_ssize_t first = 0; first < n && fits; first += GATHER_BLOCK) {
        const Py_ssize_t m = n - first < GATHER_BLOCK ? n - first : GATHER_BLOCK;
        const char *block = at + first * stride;
        for (Py_ssize_t r = 0; r < m && fits; r++) {
            int64_t o = offset_at(block, stride, r);
            uint64_t word, tail;
            fits = o >= 0 && o <= buf.len - size;
            if (fits) {
                memcpy(&word, in + o, 8);
                memcpy(&tail, in + o + 3, 8);
                fits = word == head8 && tail == head_tail;
            }
        }
        if (fits) {
            for (k = 0; k < got; k++) {
                gather_column(in, block, stride, m, position[k], width[k], (unsigned char *)out[k].buf + first * width[k]);
            }
        }
    }
    Py_END_ALLOW_THREADS
    result = PyBool_FromLong(fits);
done:
    for (k = 0; k < got; k++) PyBuffer_Release(&out[k]);
    if (offsets.obj != NULL) PyBuffer_Release(&offsets);
    PyBuffer_Release(&buf);
    PyBuffer_Release(&head);
    return result;
}

static PyMethodDef methods[] = {
    {"slot_loop", slot_loop, METH_VARARGS, "The simulator's per-slot loop (aoi_trace.kernel.slot_loop), in C."},
    {"decide", decide, METH_VARARGS, "The network simulator's max-error and index decisions (aoi_trace.kernel.decide)."},
    {"fill_records", fill_records, METH_VARARGS, "The MCAP writer's records of one channel (encode.write_records)."},
    {"gather_records", gather_records, METH_VARARGS, "The MCAP reader's records of one channel (MessageLayout.gather)."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_kernel", NULL, -1, methods, NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit__kernel(void) { return PyModule_Create(&module); }
