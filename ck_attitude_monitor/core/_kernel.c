/*
 * Compiled batch kernel of ck_attitude_monitor.core.integrator (optional; numpy is the fallback).
 *
 * The same steps as the streaming integrator, sample by sample: the fourth-order Magnus step
 * with two Gauss-Legendre nodes on the cubic through four neighbouring samples (POINT rates,
 * model 2.1), or the exact product of interval increments (INTERVAL rates, model 2.2); the
 * attitude is renormalised every step (to first order: its norm is 1 to rounding there). The
 * formulas are those of integrator.magnus4_weights, integrator.magnus4_theta and
 * su2.exp_rotvec_c, in the same order of operations; the tests check this kernel against the
 * streaming path and the numpy batch path.
 *
 * Arrays come through the buffer protocol (C-contiguous float64 / int64), no numpy headers.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdint.h>

#define NS_PER_S 1e9
#define SMALL_ANGLE 1e-2

static const double GAUSS_OFFSET = 0.28867513459481287;     /* sqrt(3) / 6 */
static const double MAGNUS_COMMUTATOR = 0.14433756729740643; /* sqrt(3) / 12 */

static void quat_mul(const double *a, const double *b, double *out)
{
    double w = a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3];
    double x = a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2];
    double y = a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1];
    double z = a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0];
    out[0] = w;
    out[1] = x;
    out[2] = y;
    out[3] = z;
}

/* Renormalise a quaternion whose norm is 1 to rounding (a product of unit quaternions):
 * 1/sqrt(n) = 1.5 - n/2 + O((n-1)^2), exact to double precision there. */
static void renormalize(double *q)
{
    double n = q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3];
    double s = 1.5 - 0.5 * n;
    q[0] *= s;
    q[1] *= s;
    q[2] *= s;
    q[3] *= s;
}

/* su2.exp_rotvec_c: [cos(|t|/2), sin(|t|/2) t/|t|], Taylor branch below SMALL_ANGLE. */
static void exp_rotvec(double tx, double ty, double tz, double *q)
{
    double a2 = tx * tx + ty * ty + tz * tz;
    double k, c;
    if (a2 < SMALL_ANGLE * SMALL_ANGLE) {         /* |t| < SMALL_ANGLE, no square root */
        k = 0.5 + a2 * (a2 * (1.0 / 3840.0) - 1.0 / 48.0);
        c = 1.0 + a2 * (a2 * (1.0 / 384.0) - 0.125);
    } else {
        double a = sqrt(a2);
        k = sin(0.5 * a) / a;
        c = cos(0.5 * a);
    }
    q[0] = c;
    q[1] = k * tx;
    q[2] = k * ty;
    q[3] = k * tz;
}

/* integrator.magnus4_weights for starts 1 (a[0], b[0]) and 2 (a[1], b[1]) of a window h0, h1,
 * h2 apart; the Lagrange denominators are shared by the two steps. */
static void magnus4_weights(double h0, double h1, double h2, double a[2][4], double b[2][4])
{
    double h01 = h0 + h1, h12 = h1 + h2;
    double span = h01 + h2;
    double inv0 = -1.0 / (h0 * h01 * span), inv1 = 1.0 / (h0 * h1 * h12);
    double inv2 = -1.0 / (h01 * h1 * h2), inv3 = 1.0 / (span * h12 * h2);
    for (int s = 0; s < 2; s++) {
        double h = s == 0 ? h1 : h2;
        double offset = s == 0 ? h0 : h01;
        double node[2][4];
        for (int i = 0; i < 2; i++) {
            double c = i == 0 ? 0.5 - GAUSS_OFFSET : 0.5 + GAUSS_OFFSET;
            double e0 = offset + c * h;
            double e1 = e0 - h0;
            double e2 = e1 - h1;
            double e3 = e2 - h2;
            double p01 = e0 * e1, p23 = e2 * e3;
            node[i][0] = e1 * p23 * inv0;
            node[i][1] = e0 * p23 * inv1;
            node[i][2] = p01 * e3 * inv2;
            node[i][3] = p01 * e2 * inv3;
        }
        double half = 0.5 * h, k = MAGNUS_COMMUTATOR * h;
        for (int j = 0; j < 4; j++) {
            a[s][j] = half * (node[0][j] + node[1][j]);
            b[s][j] = k * (node[1][j] - node[0][j]);
        }
    }
}

/* integrator.magnus4_theta: A + A x B over the four samples starting at rates[0]. */
static void magnus4_theta(const double *a, const double *b, const double *rates, double *theta)
{
    double ax = 0.0, ay = 0.0, az = 0.0, bx = 0.0, by = 0.0, bz = 0.0;
    for (int j = 0; j < 4; j++) {
        const double *r = rates + 3 * j;
        ax = ax + a[j] * r[0];
        ay = ay + a[j] * r[1];
        az = az + a[j] * r[2];
        bx = bx + b[j] * r[0];
        by = by + b[j] * r[1];
        bz = bz + b[j] * r[2];
    }
    theta[0] = ax + (ay * bz - az * by);
    theta[1] = ay + (az * bx - ax * bz);
    theta[2] = az + (ax * by - ay * bx);
}

/* Parse (stamps, rates, committed, out) and check their sizes for ``lead`` samples before the
 * batch; on failure the buffers are released and an exception is set. */
static void release(Py_buffer buf[4])
{
    for (int i = 0; i < 4; i++)
        PyBuffer_Release(&buf[i]);
}

static int parse_batch(PyObject *args, Py_buffer buf[4], Py_ssize_t lead, Py_ssize_t *n)
{
    if (!PyArg_ParseTuple(args, "y*y*w*w*", &buf[0], &buf[1], &buf[2], &buf[3]))
        return 0;
    *n = buf[3].len / (Py_ssize_t)(4 * sizeof(double));
    if (buf[0].len != (*n + lead) * (Py_ssize_t)sizeof(int64_t)
            || buf[1].len != (*n + lead) * (Py_ssize_t)(3 * sizeof(double))
            || buf[2].len != (Py_ssize_t)(4 * sizeof(double))
            || buf[3].len != *n * (Py_ssize_t)(4 * sizeof(double))) {
        PyErr_SetString(PyExc_ValueError, "kernel: array sizes do not match");
        release(buf);
        return 0;
    }
    return 1;
}

static void point_loop(const int64_t *t, const double *r, double *q, double *out, Py_ssize_t n)
{
    double theta[3], dq[4];
    int64_t key0 = 0, key1 = 0, key2 = 0;
    double wa[2][4], wb[2][4];
    int have = 0;
    for (Py_ssize_t k = 0; k < n; k++) {
        const int64_t *s = t + k;
        int64_t d0 = s[1] - s[0], d1 = s[2] - s[1], d2 = s[3] - s[2];
        if (!have || d0 != key0 || d1 != key1 || d2 != key2) {   /* kept while spacings repeat */
            magnus4_weights((double)d0 / NS_PER_S, (double)d1 / NS_PER_S,
                            (double)d2 / NS_PER_S, wa, wb);
            key0 = d0;
            key1 = d1;
            key2 = d2;
            have = 1;
        }
        const double *w = r + 3 * k;
        magnus4_theta(wa[0], wb[0], w, theta);                 /* committed: interval 1 */
        exp_rotvec(theta[0], theta[1], theta[2], dq);
        quat_mul(q, dq, q);
        renormalize(q);
        magnus4_theta(wa[1], wb[1], w, theta);                 /* provisional: interval 2 */
        exp_rotvec(theta[0], theta[1], theta[2], dq);
        quat_mul(q, dq, out + 4 * k);
        renormalize(out + 4 * k);
    }
}

static void interval_loop(const int64_t *t, const double *r, double *q, double *out,
                          Py_ssize_t n)
{
    double dq[4];
    for (Py_ssize_t k = 0; k < n; k++) {
        double h = (double)(t[k + 1] - t[k]) / NS_PER_S;
        const double *w = r + 3 * (k + 1);
        exp_rotvec(w[0] * h, w[1] * h, w[2] * h, dq);
        quat_mul(q, dq, q);
        renormalize(q);
        for (int i = 0; i < 4; i++)
            out[4 * k + i] = q[i];
    }
}

PyDoc_STRVAR(point_batch_doc,
"point_batch(stamps_ns, rates, committed, out)\n\n"
"POINT rates: stamps_ns int64 (n + 3), rates float64 (n + 3, 3) with the three samples before\n"
"the batch first; committed float64 (4,) is the committed attitude, updated in place; out\n"
"float64 (n, 4) receives the attitude at each new stamp.");

static PyObject *point_batch(PyObject *self, PyObject *args)
{
    Py_buffer buf[4];
    Py_ssize_t n;
    (void)self;
    if (!parse_batch(args, buf, 3, &n))
        return NULL;
    Py_BEGIN_ALLOW_THREADS
    point_loop((const int64_t *)buf[0].buf, (const double *)buf[1].buf, (double *)buf[2].buf,
               (double *)buf[3].buf, n);
    Py_END_ALLOW_THREADS
    release(buf);
    Py_RETURN_NONE;
}

PyDoc_STRVAR(interval_batch_doc,
"interval_batch(stamps_ns, rates, committed, out)\n\n"
"INTERVAL rates: stamps_ns int64 (n + 1) with the stamp before the batch first, rates float64\n"
"(n + 1, 3) aligned with them (the first row unused); committed float64 (4,) updated in place;\n"
"out float64 (n, 4).");

static PyObject *interval_batch(PyObject *self, PyObject *args)
{
    Py_buffer buf[4];
    Py_ssize_t n;
    (void)self;
    if (!parse_batch(args, buf, 1, &n))
        return NULL;
    Py_BEGIN_ALLOW_THREADS
    interval_loop((const int64_t *)buf[0].buf, (const double *)buf[1].buf, (double *)buf[2].buf,
                  (double *)buf[3].buf, n);
    Py_END_ALLOW_THREADS
    release(buf);
    Py_RETURN_NONE;
}

static PyMethodDef methods[] = {
    {"point_batch", point_batch, METH_VARARGS, point_batch_doc},
    {"interval_batch", interval_batch, METH_VARARGS, interval_batch_doc},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_kernel",
    "Compiled batch steps of ck_attitude_monitor.core.integrator (see _kernel.c).", -1, methods,
    NULL, NULL, NULL, NULL,
};

PyMODINIT_FUNC PyInit__kernel(void)
{
    return PyModule_Create(&module);
}
