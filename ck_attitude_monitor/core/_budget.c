/*
 * Compiled accumulators of ck_attitude_monitor.core.budget (optional; the Python path is the
 * fallback and the reference).
 *
 * The step formulas of budget.py (its module docstring: PAPER.md "Beyond the paper"), in the same
 * order of operations as its Python-float streaming path: C is the mean of the attitudes at the
 * step's ends; each term adds its X (3x3) and W (3) to the step's, from its sums before the
 * step, and the total covariance takes dSigma = C Y^T + Y C^T (Y = X + C diag(W) / 2) once; the
 * Gauss-Markov decay is step-exact (e^{-h/tau}, beta - 1 + e^{-beta} by its Taylor series below
 * 0.1). The tests check this kernel against the Python streaming and numpy batch paths to 1e-12.
 *
 * All state lives in one float64 buffer (layout below, mirrored by budget.py): the parameters,
 * the terms' running sums, the total covariance and the frozen traces of earlier settings.
 * Arrays come through the buffer protocol (C-contiguous float64), no numpy headers.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <string.h>

/* parameters */
#define P_ON 0          /* 5 flags: bias, random walk, Gauss-Markov, scale factor, misalignment */
#define P_VB 5          /* 3 bias variances per axis */
#define P_Q 8           /* random-walk density squared */
#define P_VGM 9         /* Gauss-Markov variance */
#define P_TAU 10        /* Gauss-Markov correlation time */
#define P_VSF 11        /* scale-factor variance */
#define P_VMIS 12       /* misalignment variance */
/* running sums */
#define S_BIAS_A 16     /* A = int C */
#define S_RW_T 25       /* time since the term started */
#define S_RW_K 26       /* K = int r C(r) dr */
#define S_RW_TR 35      /* the term's trace */
#define S_GM_H 36       /* H = int e^{-(t-r)/tau} C dr */
#define S_GM_TR 45      /* the term's trace */
#define S_SF_G 46       /* int C diag(w) */
#define S_MIS_G 55      /* g_ij = int C[:, i] w_j, 3 x 6 */
#define S_SIGMA 73      /* the total covariance, six entries */
#define S_FROZEN 79     /* the frozen traces of the five terms */
#define STATE_SIZE 84
#define TERMS 5

#define SERIES_BETA 0.1

/* budget.rotation_components: row-major C (world from body) of (w, x, y, z) */
static void rotation(const double *q, double *c)
{
    double w = q[0], x = q[1], y = q[2], z = q[3];
    double xx = x * x, yy = y * y, zz = z * z;
    double xy = x * y, xz = x * z, yz = y * z, wx = w * x, wy = w * y, wz = w * z;
    c[0] = 1.0 - 2.0 * (yy + zz);
    c[1] = 2.0 * (xy - wz);
    c[2] = 2.0 * (xz + wy);
    c[3] = 2.0 * (xy + wz);
    c[4] = 1.0 - 2.0 * (xx + zz);
    c[5] = 2.0 * (yz - wx);
    c[6] = 2.0 * (xz - wy);
    c[7] = 2.0 * (yz + wx);
    c[8] = 1.0 - 2.0 * (xx + yy);
}

/* budget._sym_product: six entries of a b^T + b a^T */
static void sym_product(const double *a, const double *b, double *out)
{
    double d00 = a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    double d11 = a[3] * b[3] + a[4] * b[4] + a[5] * b[5];
    double d22 = a[6] * b[6] + a[7] * b[7] + a[8] * b[8];
    out[0] = d00 + d00;
    out[1] = a[0] * b[3] + a[1] * b[4] + a[2] * b[5] + b[0] * a[3] + b[1] * a[4] + b[2] * a[5];
    out[2] = a[0] * b[6] + a[1] * b[7] + a[2] * b[8] + b[0] * a[6] + b[1] * a[7] + b[2] * a[8];
    out[3] = d11 + d11;
    out[4] = a[3] * b[6] + a[4] * b[7] + a[5] * b[8] + b[3] * a[6] + b[4] * a[7] + b[5] * a[8];
    out[5] = d22 + d22;
}

/* budget._dot9: Frobenius product */
static double dot9(const double *a, const double *b)
{
    return (a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3] + a[4] * b[4]
            + a[5] * b[5] + a[6] * b[6] + a[7] * b[7] + a[8] * b[8]);
}

/* budget._SERIES: (-1)^m / m!, correctly rounded (as Python's int / int), set at import */
static double SERIES[12];

static void init_series(void)
{
    double fact = 1.0;
    for (int m = 0; m < 12; m++) {
        if (m > 1)
            fact *= m;                                       /* exact: 11! < 2^53 */
        SERIES[m] = ((m % 2) ? -1.0 : 1.0) / fact;
    }
}

/* budget._beta_minus_one_plus_exp: beta - 1 + e^{-beta} without cancellation */
static double beta_minus_one_plus_exp(double beta)
{
    if (beta >= SERIES_BETA)
        return beta + expm1(-beta);
    double s = 0.0;
    for (int m = 11; m > 1; m--)
        s = (s + SERIES[m]) * beta;
    return s * beta;
}

/* GaussMarkovTerm._weights_of: decay e^{-beta}, grow tau (1 - e^{-beta}), quad 2 tau^2 (...) */
typedef struct {
    double h, decay, grow, quad;
} Weights;

static void gm_weights(double tau, double h, Weights *wt)
{
    double beta = h / tau;
    wt->h = h;
    wt->decay = exp(-beta);
    wt->grow = -tau * expm1(-beta);
    wt->quad = 2.0 * tau * tau * beta_minus_one_plus_exp(beta);
}

/* misalignment: g_ij = int C[:, i] w_j, (i, j) off-diagonal in the order of budget._OFFDIAG */
static const int OFF_I[6] = {0, 0, 1, 1, 2, 2};
static const int OFF_J[6] = {1, 2, 0, 2, 0, 1};

/* One step (Budget.step) given C at the step's ends: the terms that are on, in their order,
 * each adding to the step's X and W from its sums before the step, then the total. ``wt``
 * caches the Gauss-Markov weights of the last step length (kept while it repeats). */
static void step_c(double *s, double h, const double *c0, const double *c1, const double *w,
                   Weights *wt)
{
    double c[9], x[9] = {0.0}, wd[3] = {0.0}, d[6], cc = 0.0;
    for (int k = 0; k < 9; k++)
        c[k] = 0.5 * (c0[k] + c1[k]);
    if (s[P_ON + 1] || s[P_ON + 2])
        cc = dot9(c, c);                           /* shared by the two traces below */
    if (s[P_ON]) {                                           /* BiasTerm */
        double *a = s + S_BIAS_A;
        double hv[3] = {h * s[P_VB], h * s[P_VB + 1], h * s[P_VB + 2]};
        for (int i = 0; i < 9; i += 3)
            for (int j = 0; j < 3; j++)
                x[i + j] = x[i + j] + hv[j] * a[i + j];
        for (int j = 0; j < 3; j++)
            wd[j] = wd[j] + h * hv[j];
        for (int k = 0; k < 9; k++)
            a[k] = a[k] + h * c[k];
    }
    if (s[P_ON + 1]) {                                       /* RandomWalkTerm */
        double q = s[P_Q], t0 = s[S_RW_T], *kmat = s + S_RW_K;
        double g = h * h * (3.0 * t0 + h) / 6.0;
        double qh = q * h, wq = 2.0 * q * g;
        for (int k = 0; k < 9; k++)
            x[k] = x[k] + qh * kmat[k];
        for (int j = 0; j < 3; j++)
            wd[j] = wd[j] + wq;
        s[S_RW_TR] += q * (h * (2.0 * dot9(c, kmat)) + 2.0 * g * cc);
        double kk = h * (t0 + 0.5 * h);
        for (int k = 0; k < 9; k++)
            kmat[k] = kmat[k] + kk * c[k];
        s[S_RW_T] = t0 + h;
    }
    if (s[P_ON + 2]) {                                       /* GaussMarkovTerm */
        if (wt->h != h)
            gm_weights(s[P_TAU], h, wt);
        double v = s[P_VGM], *hm = s + S_GM_H;
        double vg = v * wt->grow, vq = v * wt->quad;
        for (int k = 0; k < 9; k++)
            x[k] = x[k] + vg * hm[k];
        for (int j = 0; j < 3; j++)
            wd[j] = wd[j] + vq;
        s[S_GM_TR] += v * (wt->grow * (2.0 * dot9(c, hm)) + wt->quad * cc);
        for (int k = 0; k < 9; k++)
            hm[k] = wt->decay * hm[k] + wt->grow * c[k];
    }
    if (s[P_ON + 3]) {                                       /* ScaleFactorTerm */
        double *g = s + S_SF_G, vh = s[P_VSF] * h;
        double vw[3] = {vh * w[0], vh * w[1], vh * w[2]};
        double hw[3] = {h * w[0], h * w[1], h * w[2]};
        for (int i = 0; i < 9; i += 3)
            for (int j = 0; j < 3; j++)
                x[i + j] = x[i + j] + vw[j] * g[i + j];
        for (int j = 0; j < 3; j++)
            wd[j] = wd[j] + vw[j] * (h * w[j]);
        for (int i = 0; i < 9; i += 3)
            for (int j = 0; j < 3; j++)
                g[i + j] = g[i + j] + c[i + j] * hw[j];
    }
    if (s[P_ON + 4]) {                                       /* MisalignmentTerm */
        double *g = s + S_MIS_G, vh = s[P_VMIS] * h;
        double vw[3] = {vh * w[0], vh * w[1], vh * w[2]};
        double hw[3] = {h * w[0], h * w[1], h * w[2]};
        double xm[9] = {0.0};
        for (int k = 0; k < 3; k++)
            for (int m = 0; m < 6; m++)
                xm[3 * k + OFF_I[m]] = xm[3 * k + OFF_I[m]] + vw[OFF_J[m]] * g[6 * k + m];
        for (int k = 0; k < 9; k++)
            x[k] = x[k] + xm[k];
        double w0 = w[0] * w[0], w1 = w[1] * w[1], w2 = w[2] * w[2];
        wd[0] = wd[0] + vh * (h * (w1 + w2));
        wd[1] = wd[1] + vh * (h * (w0 + w2));
        wd[2] = wd[2] + vh * (h * (w0 + w1));
        for (int k = 0; k < 3; k++)
            for (int m = 0; m < 6; m++)
                g[6 * k + m] = g[6 * k + m] + c[3 * k + OFF_I[m]] * hw[OFF_J[m]];
    }
    /* C X^T + X C^T + C diag(W) C^T = C Y^T + Y C^T with Y = X + C diag(W) / 2 */
    double half[3] = {0.5 * wd[0], 0.5 * wd[1], 0.5 * wd[2]};
    for (int i = 0; i < 9; i += 3)
        for (int j = 0; j < 3; j++)
            x[i + j] = x[i + j] + half[j] * c[i + j];
    sym_product(c, x, d);
    double *sigma = s + S_SIGMA;
    for (int k = 0; k < 6; k++)
        sigma[k] = sigma[k] + d[k];
}

/* One step between attitudes (w, x, y, z). */
static void step(double *s, double h, const double *qb, const double *qa, const double *w)
{
    double c0[9], c1[9];
    Weights wt = {NAN, 0.0, 0.0, 0.0};
    rotation(qb, c0);
    rotation(qa, c1);
    step_c(s, h, c0, c1, w, &wt);
}

/* Each term's trace now (frozen traces included; the sums' part only for a term that is on). */
static void traces_now(const double *s, double *tr)
{
    for (int t = 0; t < TERMS; t++)
        tr[t] = s[S_FROZEN + t];
    if (s[P_ON]) {
        const double *a = s + S_BIAS_A;
        tr[0] += (s[P_VB] * (a[0] * a[0] + a[3] * a[3] + a[6] * a[6])
                  + s[P_VB + 1] * (a[1] * a[1] + a[4] * a[4] + a[7] * a[7])
                  + s[P_VB + 2] * (a[2] * a[2] + a[5] * a[5] + a[8] * a[8]));
    }
    if (s[P_ON + 1])
        tr[1] += s[S_RW_TR];
    if (s[P_ON + 2])
        tr[2] += s[S_GM_TR];
    if (s[P_ON + 3])
        tr[3] += s[P_VSF] * dot9(s + S_SF_G, s + S_SF_G);
    if (s[P_ON + 4])
        tr[4] += s[P_VMIS] * (dot9(s + S_MIS_G, s + S_MIS_G)
                              + dot9(s + S_MIS_G + 9, s + S_MIS_G + 9));
}

/* gchi.eigvalsh3 up to the angle (same operations): q, p and the clipped r of one matrix
 * (six entries); the eigenvalues are then q + 2 p c and q - p (c + sqrt(3) sin) with
 * c = cos(acos(r) / 3), which the caller takes from numpy's vectorised trigonometry. */
static void prep_one(const double *cv, double *q_out, double *p_out, double *r_out)
{
    double xx = cv[0], xy = cv[1], xz = cv[2], yy = cv[3], yz = cv[4], zz = cv[5];
    double q = (xx + yy + zz) / 3.0;
    double p1 = xy * xy + xz * xz + yz * yz;
    double a = xx - q, b = yy - q, d = zz - q;
    double p = sqrt((a * a + b * b + d * d + 2.0 * p1) / 6.0);
    double safe = p > 0 ? p : 1.0;
    double det = (a * (b * d - yz * yz) - xy * (xy * d - yz * xz) + xz * (xy * yz - b * xz));
    double r = det / (2.0 * (safe * safe * safe));
    *r_out = r < -1.0 ? -1.0 : (r > 1.0 ? 1.0 : r);          /* as np.clip: NaN stays NaN */
    *q_out = q;
    *p_out = p;
}

/* The rest of gchi.eigvalsh3 from c, then QuantileTable.lookup (bilinear): the bound. */
static double finish_one(const double *table, int points, double q, double p, double c)
{
    static const double SQRT3 = 1.7320508075688772;          /* math.sqrt(3.0) */
    double sn = 1.0 - c * c;
    sn = sqrt(sn > 0.0 ? sn : 0.0);
    double e1 = q + 2.0 * p * c;
    double e3 = q - p * (c + SQRT3 * sn);                    /* 2 p cos(phi + 2 pi / 3) */
    double e2 = 3.0 * q - e1 - e3;
    if (!(e1 > 0))
        return 0.0;
    int scale = points - 1;
    double ra = e2 / e1, rb = e3 / e1;
    if (ra != ra || rb != rb)                                /* not finite: no index */
        return NAN;
    double fa = (ra < 0.0 ? 0.0 : (ra > 1.0 ? 1.0 : ra)) * scale;
    double fb = (rb < 0.0 ? 0.0 : (rb > 1.0 ? 1.0 : rb)) * scale;
    int ia = (int)fa, ib = (int)fb;
    ia = ia < scale - 1 ? ia : scale - 1;
    ib = ib < scale - 1 ? ib : scale - 1;
    double ta = fa - ia, tb = fb - ib;
    const double *t0 = table + ia * points + ib, *t1 = t0 + points;
    double v = ((1 - ta) * ((1 - tb) * t0[0] + tb * t0[1])
                + ta * ((1 - tb) * t1[0] + tb * t1[1]));
    return sqrt(e1 > 0.0 ? e1 : 0.0) * v;
}

static void release_all(Py_buffer *b, int count)
{
    for (int i = 0; i < count; i++)
        PyBuffer_Release(&b[i]);
}

/* the white part of the rate-white model: offset (row-major 9) + iso I, then + the budget */
static const double EYE9[9] = {1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0};
static const int FULL_FROM6[9] = {0, 1, 2, 1, 3, 4, 2, 4, 5};
static const int SIX_OF9[6] = {0, 1, 2, 4, 5, 8};

/* budget.covariance_rows of one row: row-major (offset + iso I) + the six entries b6 */
static void cov9_row(const double *off, double iso, const double *b6, double *out)
{
    for (int m = 0; m < 9; m++)
        out[m] = (off[m] + iso * EYE9[m]) + b6[FULL_FROM6[m]];
}

/* Parse (b6 (n, 6), offset (9,), iso (n,), out (n, 9)) and check their sizes. */
static int parse_iso(PyObject *args, Py_buffer *b, Py_ssize_t *n)
{
    if (!PyArg_ParseTuple(args, "y*y*y*w*", &b[0], &b[1], &b[2], &b[3]))
        return 0;
    *n = b[2].len / (Py_ssize_t)sizeof(double);
    if (b[0].len != *n * (Py_ssize_t)(6 * sizeof(double))
            || b[1].len != (Py_ssize_t)(9 * sizeof(double))
            || b[3].len != *n * (Py_ssize_t)(9 * sizeof(double))) {
        release_all(b, 4);
        PyErr_SetString(PyExc_ValueError, "budget kernel: array sizes do not match");
        return 0;
    }
    return 1;
}

PyDoc_STRVAR(cov9_iso_doc,
"cov9_iso(b6, offset, iso, out)\n\n"
"Row-major covariances (offset + iso I) + b6 of each row: b6 float64 (n, 6) the budget's six\n"
"entries, offset float64 (9,) row-major, iso float64 (n,), out float64 (n, 9).");

static PyObject *py_cov9_iso(PyObject *self, PyObject *args)
{
    Py_buffer b[4];
    Py_ssize_t n;
    (void)self;
    if (!parse_iso(args, b, &n))
        return NULL;
    Py_BEGIN_ALLOW_THREADS
    const double *b6 = (const double *)b[0].buf, *off = (const double *)b[1].buf;
    const double *iso = (const double *)b[2].buf;
    double *out = (double *)b[3].buf;
    for (Py_ssize_t k = 0; k < n; k++)
        cov9_row(off, iso[k], b6 + 6 * k, out + 9 * k);
    Py_END_ALLOW_THREADS
    for (int i = 0; i < 4; i++)
        PyBuffer_Release(&b[i]);
    Py_RETURN_NONE;
}

PyDoc_STRVAR(bound_prep_doc,
"bound_prep(b6, offset, iso, q, p, r, cov9)\n\n"
"The first half of the bound of each row's (offset + iso I) + b6: b6 float64 (n, 6), offset\n"
"float64 (9,) row-major, iso float64 (n,); writes q, p and the clipped r (each (n,)) of the\n"
"closed-form eigenvalues (gchi.eigvalsh3), and the covariances into cov9 (n, 9) as cov9_iso\n"
"does, unless it is None.");

static PyObject *py_bound_prep(PyObject *self, PyObject *args)
{
    Py_buffer b[7];
    PyObject *cov_obj;
    int nbuf = 6;
    (void)self;
    if (!PyArg_ParseTuple(args, "y*y*y*w*w*w*O", &b[0], &b[1], &b[2], &b[3], &b[4], &b[5],
                          &cov_obj))
        return NULL;
    if (cov_obj != Py_None) {
        if (PyObject_GetBuffer(cov_obj, &b[6], PyBUF_WRITABLE | PyBUF_C_CONTIGUOUS) < 0) {
            release_all(b, 6);
            return NULL;
        }
        nbuf = 7;
    }
    Py_ssize_t row = (Py_ssize_t)sizeof(double);
    Py_ssize_t n = b[2].len / row;
    if (b[0].len != 6 * n * row || b[1].len != 9 * row || b[3].len != n * row
            || b[4].len != n * row || b[5].len != n * row
            || (nbuf == 7 && b[6].len != 9 * n * row)) {
        release_all(b, nbuf);
        PyErr_SetString(PyExc_ValueError, "budget kernel: array sizes do not match");
        return NULL;
    }
    Py_BEGIN_ALLOW_THREADS
    const double *b6 = (const double *)b[0].buf, *off = (const double *)b[1].buf;
    const double *iso = (const double *)b[2].buf;
    double *q = (double *)b[3].buf, *p = (double *)b[4].buf, *r = (double *)b[5].buf;
    double *cov = nbuf == 7 ? (double *)b[6].buf : NULL;
    for (Py_ssize_t k = 0; k < n; k++) {
        double cv[6];
        for (int m = 0; m < 6; m++)
            cv[m] = (off[SIX_OF9[m]] + iso[k] * EYE9[SIX_OF9[m]]) + b6[6 * k + m];
        prep_one(cv, q + k, p + k, r + k);
        if (cov != NULL)
            cov9_row(off, iso[k], b6 + 6 * k, cov + 9 * k);
    }
    Py_END_ALLOW_THREADS
    release_all(b, nbuf);
    Py_RETURN_NONE;
}

PyDoc_STRVAR(bound_finish_doc,
"bound_finish(table, q, p, c, out, clip)\n\n"
"The second half: from bound_prep's q, p and c = cos(acos(r) / 3) (each (n,)) the bounds\n"
"into out (n,), with the table float64 (m, m) of r_p / sqrt(l1) (QuantileTable.table); at\n"
"most pi when clip is true (NaN stays NaN).");

static PyObject *py_bound_finish(PyObject *self, PyObject *args)
{
    Py_buffer b[5];
    int clip;
    (void)self;
    if (!PyArg_ParseTuple(args, "y*y*y*y*w*p", &b[0], &b[1], &b[2], &b[3], &b[4], &clip))
        return NULL;
    Py_ssize_t row = (Py_ssize_t)sizeof(double);
    Py_ssize_t n = b[4].len / row, cells = b[0].len / row;
    int points = (int)(sqrt((double)cells) + 0.5);
    if (points < 2 || (Py_ssize_t)points * points != cells || b[1].len != n * row
            || b[2].len != n * row || b[3].len != n * row) {
        release_all(b, 5);
        PyErr_SetString(PyExc_ValueError, "budget kernel: array sizes do not match");
        return NULL;
    }
    Py_BEGIN_ALLOW_THREADS
    const double *table = (const double *)b[0].buf, *q = (const double *)b[1].buf;
    const double *p = (const double *)b[2].buf, *c = (const double *)b[3].buf;
    double *out = (double *)b[4].buf;
    for (Py_ssize_t k = 0; k < n; k++) {
        double v = finish_one(table, points, q[k], p[k], c[k]);
        out[k] = clip && v > M_PI ? M_PI : v;                /* NaN stays NaN */
    }
    Py_END_ALLOW_THREADS
    release_all(b, 5);
    Py_RETURN_NONE;
}

static int get_state(PyObject *obj, Py_buffer *view)
{
    if (PyObject_GetBuffer(obj, view, PyBUF_WRITABLE | PyBUF_C_CONTIGUOUS) < 0)
        return 0;
    if (view->len != (Py_ssize_t)(STATE_SIZE * sizeof(double))) {
        PyBuffer_Release(view);
        PyErr_Format(PyExc_ValueError, "budget kernel: the state must be %d float64",
                     STATE_SIZE);
        return 0;
    }
    return 1;
}

/* n floats of a tuple or list (no copy for those) */
static int tuple_doubles(PyObject *t, double *out, Py_ssize_t n)
{
    PyObject *seq = PySequence_Fast(t, "budget kernel: expected a sequence of floats");
    if (seq == NULL)
        return 0;
    if (PySequence_Fast_GET_SIZE(seq) != n) {
        Py_DECREF(seq);
        PyErr_Format(PyExc_ValueError, "budget kernel: expected %zd floats", n);
        return 0;
    }
    PyObject **items = PySequence_Fast_ITEMS(seq);
    for (Py_ssize_t i = 0; i < n; i++) {
        out[i] = PyFloat_AsDouble(items[i]);
        if (out[i] == -1.0 && PyErr_Occurred()) {
            Py_DECREF(seq);
            return 0;
        }
    }
    Py_DECREF(seq);
    return 1;
}

PyDoc_STRVAR(step_doc,
"step(state, h, q_before, q_after, w)\n\n"
"One step of h s between attitudes (w, x, y, z) (tuples) at mean body rate w (tuple of 3);\n"
"state float64 (84,) is updated in place (Budget.step).");

static PyObject *py_step(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    Py_buffer view;
    double qb[4], qa[4], w[3], h;
    (void)self;
    if (nargs != 5) {
        PyErr_SetString(PyExc_TypeError, "step() takes 5 arguments");
        return NULL;
    }
    h = PyFloat_AsDouble(args[1]);
    if (h == -1.0 && PyErr_Occurred())
        return NULL;
    if (!tuple_doubles(args[2], qb, 4) || !tuple_doubles(args[3], qa, 4)
            || !tuple_doubles(args[4], w, 3))
        return NULL;
    if (!get_state(args[0], &view))
        return NULL;
    step((double *)view.buf, h, qb, qa, w);
    PyBuffer_Release(&view);
    Py_RETURN_NONE;
}

PyDoc_STRVAR(summary_doc,
"summary(state) -> tuple\n\n"
"The five terms' traces (frozen traces included, in the order of the terms) and the six\n"
"entries of the total covariance now: 11 floats (Budget.summary).");

static PyObject *py_summary(PyObject *self, PyObject *arg)
{
    Py_buffer view;
    double out[TERMS + 6];
    (void)self;
    if (!get_state(arg, &view))
        return NULL;
    traces_now((const double *)view.buf, out);
    memcpy(out + TERMS, (const double *)view.buf + S_SIGMA, 6 * sizeof(double));
    PyBuffer_Release(&view);
    PyObject *t = PyTuple_New(TERMS + 6);
    if (t == NULL)
        return NULL;
    for (int k = 0; k < TERMS + 6; k++) {
        PyObject *f = PyFloat_FromDouble(out[k]);
        if (f == NULL) {
            Py_DECREF(t);
            return NULL;
        }
        PyTuple_SET_ITEM(t, k, f);
    }
    return t;
}

PyDoc_STRVAR(batch_doc,
"batch(state, stamps, last_ns, q_first, att, w, prev, total, traces)\n\n"
"n steps (Budget.steps_summary): stamps int64 (n,) the samples' stamps, last_ns the stamp\n"
"before the first (each step h = (stamp - previous) / 1e9 s), q_first float64 (4,) the\n"
"attitude before the first step, att float64 (n, 4) the attitude after each, w float64 (n, 3)\n"
"the samples' rates, prev float64 (3,) the rate before the first sample (each step's rate is\n"
"then the mean of its two ends, point-rate sensors) or None (the sample's rate, interval\n"
"averages); state updated in place; total float64 (n, 6) receives the six entries of the\n"
"total covariance after each step, traces float64 (n, 5) (or None: not computed) each term's\n"
"trace.");

static PyObject *py_batch(PyObject *self, PyObject *args)
{
    Py_buffer b[9];
    PyObject *prev_obj, *traces_obj;
    long long last_ns;
    Py_ssize_t n;
    int nbuf = 0, ok = 1;
    (void)self;
    if (!PyArg_ParseTuple(args, "w*y*Ly*y*y*Ow*O", &b[0], &b[1], &last_ns, &b[2], &b[3], &b[4],
                          &prev_obj, &b[5], &traces_obj))
        return NULL;
    nbuf = 6;
    if (prev_obj != Py_None) {
        if (PyObject_GetBuffer(prev_obj, &b[nbuf], PyBUF_C_CONTIGUOUS) < 0)
            ok = 0;
        else
            nbuf++;
    }
    int prev_at = prev_obj != Py_None ? 6 : -1;
    int traces_at = -1;
    if (ok && traces_obj != Py_None) {
        if (PyObject_GetBuffer(traces_obj, &b[nbuf], PyBUF_WRITABLE | PyBUF_C_CONTIGUOUS) < 0)
            ok = 0;
        else
            traces_at = nbuf++;
    }
    n = b[1].len / (Py_ssize_t)sizeof(long long);
    if (ok && (b[0].len != (Py_ssize_t)(STATE_SIZE * sizeof(double))
               || b[1].len != n * (Py_ssize_t)sizeof(long long)
               || b[2].len != (Py_ssize_t)(4 * sizeof(double))
               || b[3].len != n * (Py_ssize_t)(4 * sizeof(double))
               || b[4].len != n * (Py_ssize_t)(3 * sizeof(double))
               || b[5].len != n * (Py_ssize_t)(6 * sizeof(double))
               || (prev_at >= 0 && b[prev_at].len != (Py_ssize_t)(3 * sizeof(double)))
               || (traces_at >= 0
                   && b[traces_at].len != n * (Py_ssize_t)(TERMS * sizeof(double))))) {
        PyErr_SetString(PyExc_ValueError, "budget kernel: array sizes do not match");
        ok = 0;
    }
    if (!ok) {
        for (int i = 0; i < nbuf; i++)
            PyBuffer_Release(&b[i]);
        return NULL;
    }
    Py_BEGIN_ALLOW_THREADS
    double *s = (double *)b[0].buf;
    const long long *st = (const long long *)b[1].buf;
    const double *att = (const double *)b[3].buf, *w = (const double *)b[4].buf;
    const double *prev = prev_at >= 0 ? (const double *)b[prev_at].buf : NULL;
    double *total = (double *)b[5].buf;
    double *traces = traces_at >= 0 ? (double *)b[traces_at].buf : NULL;
    double local[STATE_SIZE];                /* a private copy: no aliasing with the outputs */
    double c[2][9];                          /* C at the step's ends; the end is reused */
    Weights wt = {NAN, 0.0, 0.0, 0.0};
    long long before = last_ns;
    memcpy(local, s, sizeof(local));
    rotation((const double *)b[2].buf, c[0]);
    for (Py_ssize_t k = 0; k < n; k++) {
        double *c0 = c[k & 1], *c1 = c[(k + 1) & 1];
        double h = (double)(st[k] - before) / 1e9;         /* np.diff(...) / NS_PER_S */
        double mean[3];
        const double *rate = w + 3 * k;
        if (prev != NULL) {                                 /* estimator._mean_rates_of */
            const double *p = k ? w + 3 * (k - 1) : prev;
            for (int i = 0; i < 3; i++)
                mean[i] = (p[i] + rate[i]) * 0.5;
            rate = mean;
        }
        before = st[k];
        rotation(att + 4 * k, c1);
        step_c(local, h, c0, c1, rate, &wt);
        memcpy(total + 6 * k, local + S_SIGMA, 6 * sizeof(double));
        if (traces != NULL)
            traces_now(local, traces + TERMS * k);
    }
    memcpy(s, local, sizeof(local));
    Py_END_ALLOW_THREADS
    for (int i = 0; i < nbuf; i++)
        PyBuffer_Release(&b[i]);
    Py_RETURN_NONE;
}

static PyMethodDef methods[] = {
    {"step", (PyCFunction)(void (*)(void))py_step, METH_FASTCALL, step_doc},
    {"summary", py_summary, METH_O, summary_doc},
    {"batch", py_batch, METH_VARARGS, batch_doc},
    {"bound_prep", py_bound_prep, METH_VARARGS, bound_prep_doc},
    {"bound_finish", py_bound_finish, METH_VARARGS, bound_finish_doc},
    {"cov9_iso", py_cov9_iso, METH_VARARGS, cov9_iso_doc},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_budget",
    "Compiled accumulators of ck_attitude_monitor.core.budget (see _budget.c).", -1, methods,
    NULL, NULL, NULL, NULL,
};

PyMODINIT_FUNC PyInit__budget(void)
{
    init_series();
    PyObject *m = PyModule_Create(&module);
    if (m != NULL && PyModule_AddIntConstant(m, "STATE_SIZE", STATE_SIZE) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
