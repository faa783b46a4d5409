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
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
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

static PyMethodDef methods[] = {
    {"slot_loop", slot_loop, METH_VARARGS, "The simulator's per-slot loop (aoi_trace.kernel.slot_loop), in C."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_kernel", NULL, -1, methods, NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit__kernel(void) { return PyModule_Create(&module); }
