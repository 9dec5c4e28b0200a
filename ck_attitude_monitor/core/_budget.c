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
 * Two forms of the batch step. The vector form (AVX-512VL and AVX2 builds) runs on vectors of
 * four doubles (GCC vector extensions): a step on the columns of its 3x3 matrices; each entry
 * sees the element-wise operations of the Python formulas, except: the sums of a Frobenius
 * product run in another order, and the total is kept as S = sum of C Y^T with Sigma = S + S^T
 * (half the products a step); rounding only, ~1e-16 a step. The scalar form (the baseline
 * build: x86-64 without AVX2, ARM, where the compiler splits 256-bit vectors and the vector
 * form costs 3-4x as much) is the Python formulas in their order; every streaming step takes
 * it. The bound's first half runs four rows at a time in every build, its second half so in
 * the vector builds and row by row in the baseline, the same operations. The CPU picks the build at import (set_isa for the tests); no FMA
 * anywhere (-ffp-contract=off): the vector builds agree bit for bit, the bound in every build.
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

/* budget._SERIES: (-1)^m / m!, correctly rounded (as Python's int / int), set at import */
static double SERIES[12];

/* cos x = sum_k (-1)^k x^(2k) / (2k)!, k <= 9: within an ulp on [0, pi / 3] (the next term is
 * below 1e-18); correctly rounded coefficients (18! < 2^53), set at import */
#define COS_TERMS 10
static double COS_SERIES[COS_TERMS];

static void init_series(void)
{
    double even = 1.0;
    for (int k = 0; k < COS_TERMS; k++) {
        if (k > 0)
            even *= (2.0 * k - 1.0) * (2.0 * k);                 /* (2k)!, exact */
        COS_SERIES[k] = ((k % 2) ? -1.0 : 1.0) / even;
    }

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

/* misalignment: g_ij = int C[:, i] w_j, (i, j) off-diagonal in the order of budget._OFFDIAG
 * (pair m has i = m / 2) */
static const int OFF_I[6] = {0, 0, 1, 1, 2, 2};
static const int OFF_J[6] = {1, 2, 0, 2, 0, 1};

/* -- the scalar step: the baseline build's (SSE2 on x86-64 without AVX2, ARM), and every
 * streaming step -------------------------------------------------------------------------
 * The Python formulas in their order, on the state buffer directly (row-major sums, the six
 * entries of the total): what the generic vector code below costs 3-4x as much as where the
 * compiler splits its 256-bit vectors. */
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


/* -- the step on column vectors ------------------------------------------------------------
 * A 3x3 matrix is held as its three columns, each a vector of four doubles (rows 0..2, lane 3
 * zero); a step's operations are the element-wise ones of budget.py on whole columns (the
 * exceptions, rounding only, in the header). The running sums stay in vectors for a whole batch
 * and go back to the state buffer (its row-major layout) at its end. */
typedef double v4 __attribute__((vector_size(32)));
typedef long long v4i __attribute__((vector_size(32)));
#define INLINE static inline __attribute__((always_inline))
/* lanes of one vector, or of two (4..7: the second's) */
#if defined(__clang__)
#define PICK(q, a, b, c, d) __builtin_shufflevector((q), (q), a, b, c, d)
#define PICK2(p, q, a, b, c, d) __builtin_shufflevector((p), (q), a, b, c, d)
#else
#define PICK(q, a, b, c, d) __builtin_shuffle((q), (v4i){a, b, c, d})
#define PICK2(p, q, a, b, c, d) __builtin_shuffle((p), (q), (v4i){a, b, c, d})
#endif

/* Which instruction set runs the loops: the best the CPU has of AVX-512 (VL: the same 256-bit
 * vectors with 32 registers, the budget's running sums stay in them), AVX2 and the baseline
 * (SSE2 on x86-64, NEON on ARM). The two vector builds run the same element-wise operations
 * (the same numbers); the baseline runs the scalar step (the same to rounding) and the same
 * bound (see the header; set_isa lets the tests run each). */
enum { ISA_BASELINE, ISA_AVX2, ISA_AVX512, ISA_COUNT };
static const char *const ISA_NAMES[ISA_COUNT] = {"baseline", "avx2", "avx512"};
static int isa = ISA_BASELINE;
#if defined(__x86_64__) && defined(__GNUC__)
#define AVX2 __attribute__((target("avx2")))
#define AVX512 __attribute__((target("avx2,avx512f,avx512vl")))
static int isa_supported(int which)
{
    if (which == ISA_AVX512)
        return __builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512vl");
    return which == ISA_BASELINE || __builtin_cpu_supports("avx2");
}
#else                                        /* elsewhere (ARM: NEON): the baseline only */
#define AVX2
#define AVX512
static int isa_supported(int which)
{
    return which == ISA_BASELINE;
}
#endif

typedef struct {
    v4 a[3], k[3], hm[3], gsf[3], gmis[6];
    v4 half_sigma[3];                        /* S with S + S^T the total (columns) */
    v4 vb;                                   /* the bias variances per axis */
    double rw_t, rw_tr, gm_tr;
    int on[TERMS];
} VState;

INLINE double hsum3(v4 v)
{
    return (v[0] + v[1]) + v[2];
}

/* column j of a row-major 3x3 at m (lane 3 zero); and back */
INLINE v4 column(const double *m, int j, int stride)
{
    return (v4){m[j], m[stride + j], m[2 * stride + j], 0.0};
}

INLINE void put_column(v4 v, double *m, int j, int stride)
{
    m[j] = v[0];
    m[stride + j] = v[1];
    m[2 * stride + j] = v[2];
}

static void vstate_load(const double *s, VState *v)
{
    for (int t = 0; t < TERMS; t++)
        v->on[t] = s[P_ON + t] != 0.0;
    for (int j = 0; j < 3; j++) {
        v->a[j] = column(s + S_BIAS_A, j, 3);
        v->k[j] = column(s + S_RW_K, j, 3);
        v->hm[j] = column(s + S_GM_H, j, 3);
        v->gsf[j] = column(s + S_SF_G, j, 3);
    }
    for (int m = 0; m < 6; m++)
        v->gmis[m] = column(s + S_MIS_G, m, 6);
    const double *sg = s + S_SIGMA;             /* (xx, xy, xz, yy, yz, zz) */
    v->half_sigma[0] = 0.5 * (v4){sg[0], sg[1], sg[2], 0.0};
    v->half_sigma[1] = 0.5 * (v4){sg[1], sg[3], sg[4], 0.0};
    v->half_sigma[2] = 0.5 * (v4){sg[2], sg[4], sg[5], 0.0};
    v->vb = (v4){s[P_VB], s[P_VB + 1], s[P_VB + 2], 0.0};
    v->rw_t = s[S_RW_T];
    v->rw_tr = s[S_RW_TR];
    v->gm_tr = s[S_GM_TR];
}

/* the six entries (xx, xy, xz, yy, yz, zz) of the total S + S^T, and its trace */
INLINE double sigma_six(const VState *v, double *out)
{
    const v4 *s = v->half_sigma;
    v4 first = PICK2(s[0], s[1], 0, 1, 2, 5);                     /* S00 S10 S20 S11 */
    v4 mirror = PICK2(PICK2(s[0], s[1], 0, 4, 0, 5), s[2], 0, 1, 4, 3);   /* S00 S01 S02 S11 */
    v4 last = PICK2(s[1], s[2], 2, 6, 2, 6), last_mirror = PICK(s[2], 1, 2, 1, 2);
    v4 head = first + mirror, tail = last + last_mirror;          /* + S12, S22 and S21, S22 */
    memcpy(out, &head, sizeof(head));
    out[4] = tail[0];
    out[5] = tail[1];
    return (head[0] + head[3]) + tail[1];
}

static void vstate_store(const VState *v, double *s)
{
    for (int j = 0; j < 3; j++) {
        put_column(v->a[j], s + S_BIAS_A, j, 3);
        put_column(v->k[j], s + S_RW_K, j, 3);
        put_column(v->hm[j], s + S_GM_H, j, 3);
        put_column(v->gsf[j], s + S_SF_G, j, 3);
    }
    for (int m = 0; m < 6; m++)
        put_column(v->gmis[m], s + S_MIS_G, m, 6);
    sigma_six(v, s + S_SIGMA);
    s[S_RW_T] = v->rw_t;
    s[S_RW_TR] = v->rw_tr;
    s[S_GM_TR] = v->gm_tr;
}

/* budget.rotation_components of (w, x, y, z) as columns, in registers: column j is
 * base + sign * (2 (P + R)) with P, R the lanes' products (the same operations per entry) */

INLINE void rotation_columns(const double *quat, v4 *c)
{
    v4 q;
    memcpy(&q, quat, sizeof(q));
    v4 p0 = PICK(q, 2, 1, 1, 0) * PICK(q, 2, 2, 3, 0);      /* yy, xy, xz */
    v4 r0 = PICK(q, 3, 0, 0, 0) * (PICK(q, 3, 3, 2, 0) * (v4){1, 1, -1, 0});
    v4 p1 = PICK(q, 1, 1, 2, 0) * PICK(q, 2, 1, 3, 0);      /* xy, xx, yz */
    v4 r1 = PICK(q, 0, 3, 0, 0) * (PICK(q, 3, 3, 1, 0) * (v4){-1, 1, 1, 0});
    v4 p2 = PICK(q, 1, 2, 1, 0) * PICK(q, 3, 3, 1, 0);      /* xz, yz, xx */
    v4 r2 = PICK(q, 0, 0, 2, 0) * (PICK(q, 2, 1, 2, 0) * (v4){1, -1, 1, 0});
    c[0] = (v4){1, 0, 0, 0} + (v4){-1, 1, 1, 0} * (2.0 * (p0 + r0));
    c[1] = (v4){0, 1, 0, 0} + (v4){1, -1, 1, 0} * (2.0 * (p1 + r1));
    c[2] = (v4){0, 0, 1, 0} + (v4){1, 1, -1, 0} * (2.0 * (p2 + r2));
}

/* Frobenius product of two column-held matrices */
INLINE double vdot9(const v4 *a, const v4 *b)
{
    return hsum3(a[0] * b[0] + a[1] * b[1] + a[2] * b[2]);
}

/* The same for three pairs at once: lanes 0 and 1 of the result hold the first two, lane 0 of
 * *third the third, each summed as hsum3 does ((l0 + l1) + l2, lane 3 zero) */
INLINE v4 vdot9_three(const v4 *a1, const v4 *b1, const v4 *a2, const v4 *b2, const v4 *a3,
                      const v4 *b3, v4 *third)
{
    v4 t1 = a1[0] * b1[0] + a1[1] * b1[1] + a1[2] * b1[2];
    v4 t2 = a2[0] * b2[0] + a2[1] * b2[1] + a2[2] * b2[2];
    v4 t3 = a3[0] * b3[0] + a3[1] * b3[1] + a3[2] * b3[2];
    v4 pairs = PICK2(t1, t2, 0, 4, 2, 6) + PICK2(t1, t2, 1, 5, 3, 7);   /* l0 + l1, l2 + l3 */
    v4 single = PICK(t3, 0, 2, 0, 2) + PICK(t3, 1, 3, 1, 3);
    *third = PICK(single, 0, 0, 0, 0) + PICK(single, 1, 1, 1, 1);
    return PICK(pairs, 0, 1, 0, 1) + PICK(pairs, 2, 3, 2, 3);
}

/* One step (Budget.step): C at the step's ends c0, c1, mean rate w (lane 3 zero); the terms
 * that are on, in their order, add to X and W from their sums before the step, then the total
 * takes dSigma = C Y^T + Y C^T, Y = X + C diag(W) / 2 (W and the per-axis factors as vectors,
 * each lane the scalar formula). ``wt`` caches the Gauss-Markov weights. */
INLINE void vstep(VState *v, const double *s, double h, const v4 *c0, const v4 *c1, v4 w,
                  Weights *wt)
{
    v4 c[3], x[3] = {{0.0}}, zero = {0.0}, wd = zero, hw = h * w;
    double cc = 0.0, ck = 0.0, ch = 0.0;          /* C:C, C:K and C:H for the two traces */
    for (int j = 0; j < 3; j++)
        c[j] = 0.5 * (c0[j] + c1[j]);
    if (v->on[1] || v->on[2]) {
        v4 third, dots = vdot9_three(c, c, c, v->k, c, v->hm, &third);
        cc = dots[0];
        ck = dots[1];
        ch = third[0];
    }
    if (v->on[0]) {            /* BiasTerm (X starts at 0: the first term sets it, +0 or -0) */
        v4 hv = h * v->vb;
        for (int j = 0; j < 3; j++) {
            x[j] = hv[j] * v->a[j];
            v->a[j] = v->a[j] + h * c[j];
        }
        wd = wd + h * hv;
    }
    if (v->on[1]) {                                          /* RandomWalkTerm */
        double q = s[P_Q], t0 = v->rw_t;
        double g = h * h * (3.0 * t0 + h) / 6.0;
        double qh = q * h, wq = 2.0 * q * g, kk = h * (t0 + 0.5 * h);
        for (int j = 0; j < 3; j++)
            x[j] = x[j] + qh * v->k[j];
        wd = wd + wq;
        v->rw_tr += q * (h * (2.0 * ck) + 2.0 * g * cc);
        for (int j = 0; j < 3; j++)
            v->k[j] = v->k[j] + kk * c[j];
        v->rw_t = t0 + h;
    }
    if (v->on[2]) {                                          /* GaussMarkovTerm */
        if (wt->h != h)
            gm_weights(s[P_TAU], h, wt);
        double gv = s[P_VGM], vg = gv * wt->grow, vq = gv * wt->quad;
        for (int j = 0; j < 3; j++)
            x[j] = x[j] + vg * v->hm[j];
        wd = wd + vq;
        v->gm_tr += gv * (wt->grow * (2.0 * ch) + wt->quad * cc);
        for (int j = 0; j < 3; j++)
            v->hm[j] = wt->decay * v->hm[j] + wt->grow * c[j];
    }
    if (v->on[3]) {                                          /* ScaleFactorTerm */
        v4 vw = (s[P_VSF] * h) * w;
        for (int j = 0; j < 3; j++) {
            x[j] = x[j] + vw[j] * v->gsf[j];
            v->gsf[j] = v->gsf[j] + c[j] * hw[j];
        }
        wd = wd + vw * hw;
    }
    if (v->on[4]) {                                          /* MisalignmentTerm */
        double vh = s[P_VMIS] * h;
        v4 vw = vh * w, w2 = w * w;
        for (int i = 0; i < 3; i++) {                /* pairs 2 i, 2 i + 1: columns i */
            int m0 = 2 * i, m1 = 2 * i + 1;
            v4 xm = vw[OFF_J[m0]] * v->gmis[m0];
            xm = xm + vw[OFF_J[m1]] * v->gmis[m1];
            x[i] = x[i] + xm;
            v->gmis[m0] = v->gmis[m0] + c[i] * hw[OFF_J[m0]];
            v->gmis[m1] = v->gmis[m1] + c[i] * hw[OFF_J[m1]];
        }
        v4 others = PICK(w2, 1, 0, 0, 3) + PICK(w2, 2, 2, 1, 3);   /* sum over j != i */
        wd = wd + vh * (h * others);
    }
    v4 half = 0.5 * wd;
    for (int j = 0; j < 3; j++)
        x[j] = x[j] + half[j] * c[j];
    for (int b = 0; b < 3; b++) {          /* column b of C Y^T (the total is S + S^T) */
        v4 d = c[0] * x[0][b];
        d = d + c[1] * x[1][b];
        d = d + c[2] * x[2][b];
        v->half_sigma[b] = v->half_sigma[b] + d;
    }
}

/* Each term's trace now (frozen traces included; the sums' part only for a term that is on);
 * s holds the parameters and the frozen traces. */
INLINE void vtraces(const VState *v, const double *s, double *tr)
{
    for (int t = 0; t < TERMS; t++)
        tr[t] = s[S_FROZEN + t];
    if (v->on[0])
        tr[0] += (s[P_VB] * hsum3(v->a[0] * v->a[0]) + s[P_VB + 1] * hsum3(v->a[1] * v->a[1])
                  + s[P_VB + 2] * hsum3(v->a[2] * v->a[2]));
    if (v->on[1])
        tr[1] += v->rw_tr;
    if (v->on[2])
        tr[2] += v->gm_tr;
    if (v->on[3])
        tr[3] += s[P_VSF] * vdot9(v->gsf, v->gsf);
    if (v->on[4])
        tr[4] += s[P_VMIS] * (vdot9(v->gmis, v->gmis) + vdot9(v->gmis + 3, v->gmis + 3));
}

/* n steps (py_batch): load the sums, run, store them; the total after each step into total
 * and its trace into trace, each term's trace into traces unless it is NULL. Compiled for
 * AVX-512 and AVX2 (the same element-wise operations, no FMA: the same numbers); the baseline
 * build runs run_batch_scalar instead. */
INLINE void run_steps(
    double *s, const long long *st, long long before, const double *q_first, const double *att,
    const double *w, const double *prev, double *total, double *trace, double *traces,
    Py_ssize_t n)
{
    double local[STATE_SIZE];                /* a private copy: no aliasing with the outputs */
    VState v;
    v4 c0[3], c1[3];                         /* C at the step's ends; the end is reused */
    Weights wt = {NAN, 0.0, 0.0, 0.0};
    memcpy(local, s, sizeof(local));
    vstate_load(local, &v);
    rotation_columns(q_first, c0);
    for (Py_ssize_t k = 0; k < n; k++) {
        double h = (double)(st[k] - before) / 1e9;         /* np.diff(...) / NS_PER_S */
        const double *r = w + 3 * k;
        v4 rate = {r[0], r[1], r[2], 0.0};
        if (prev != NULL) {                                 /* budget.mean_rates */
            const double *p = k ? w + 3 * (k - 1) : prev;
            rate = ((v4){p[0], p[1], p[2], 0.0} + rate) * 0.5;
        }
        before = st[k];
        rotation_columns(att + 4 * k, c1);
        vstep(&v, local, h, c0, c1, rate, &wt);
        for (int j = 0; j < 3; j++)
            c0[j] = c1[j];
        trace[k] = sigma_six(&v, total + 6 * k);
        if (traces != NULL)
            vtraces(&v, local, traces + TERMS * k);
    }
    vstate_store(&v, local);
    memcpy(s, local, sizeof(local));
}

/* run_steps without traces (the loop the offline path runs) and with them (the shares) */
#define RUN_BATCH_BODY                                                                      \
    {                                                                                       \
        if (traces == NULL)                                                                 \
            run_steps(s, st, before, q_first, att, w, prev, total, trace, NULL, n);         \
        else                                                                                \
            run_steps(s, st, before, q_first, att, w, prev, total, trace, traces, n);       \
    }
#define RUN_BATCH_ARGS                                                                      \
    (double *s, const long long *st, long long before, const double *q_first,              \
     const double *att, const double *w, const double *prev, double *total, double *trace,  \
     double *traces, Py_ssize_t n)

AVX512 static void run_batch_avx512 RUN_BATCH_ARGS RUN_BATCH_BODY
AVX2 static void run_batch_avx2 RUN_BATCH_ARGS RUN_BATCH_BODY

/* The baseline build's batch: the scalar step on a private copy of the state. */
static void run_batch_scalar RUN_BATCH_ARGS
{
    double local[STATE_SIZE];                /* a private copy: no aliasing with the outputs */
    double c[2][9];                          /* C at the step's ends; the end is reused */
    Weights wt = {NAN, 0.0, 0.0, 0.0};
    memcpy(local, s, sizeof(local));
    rotation(q_first, c[0]);
    for (Py_ssize_t k = 0; k < n; k++) {
        double *c0 = c[k & 1], *c1 = c[(k + 1) & 1];
        double h = (double)(st[k] - before) / 1e9;         /* np.diff(...) / NS_PER_S */
        double mean[3];
        const double *rate = w + 3 * k;
        if (prev != NULL) {                                 /* budget.mean_rates */
            const double *p = k ? w + 3 * (k - 1) : prev;
            for (int i = 0; i < 3; i++)
                mean[i] = (p[i] + rate[i]) * 0.5;
            rate = mean;
        }
        before = st[k];
        rotation(att + 4 * k, c1);
        step_c(local, h, c0, c1, rate, &wt);
        const double *sg = local + S_SIGMA;
        memcpy(total + 6 * k, sg, 6 * sizeof(double));
        trace[k] = (sg[0] + sg[3]) + sg[5];
        if (traces != NULL)
            traces_now(local, traces + TERMS * k);
    }
    memcpy(s, local, sizeof(local));
}

/* -- the bound, four rows at a time (the element-wise operations of gchi.eigvalsh3 and
 * QuantileTable.lookup on each lane; a short tail runs through a padded block) ------------ */
INLINE v4 select4(v4i mask, v4 yes, v4 no)
{
    return (v4)(((v4i)yes & mask) | ((v4i)no & ~mask));
}

INLINE v4 sqrt4(v4 x)
{
    v4 r;
    for (int l = 0; l < 4; l++)
        r[l] = sqrt(x[l]);
    return r;
}

/* gchi.eigvalsh3 up to the angle: q, p and the clipped r of four matrices (six entries each:
 * cv[m] holds entry m of the four); the eigenvalues are then q + 2 p c and q - p (c + sqrt(3)
 * sin) with c = cos(acos(r) / 3): the caller takes acos from numpy's vectorised trigonometry,
 * finish4 the cosine from a series. */
INLINE void prep4(const v4 *cv, v4 *q_out, v4 *p_out, v4 *r_out)
{
    v4 xx = cv[0], xy = cv[1], xz = cv[2], yy = cv[3], yz = cv[4], zz = cv[5];
    v4 zero = {0.0}, one = zero + 1.0;
    v4 q = (xx + yy + zz) / 3.0;
    v4 p1 = xy * xy + xz * xz + yz * yz;
    v4 a = xx - q, b = yy - q, d = zz - q;
    v4 p = sqrt4((a * a + b * b + d * d + 2.0 * p1) / 6.0);
    v4 safe = select4(p > zero, p, one);
    v4 det = (a * (b * d - yz * yz) - xy * (xy * d - yz * xz) + xz * (xy * yz - b * xz));
    v4 r = det / (2.0 * (safe * safe * safe));
    r = select4(r < -one, -one, select4(r > one, one, r));  /* as np.clip: NaN stays NaN */
    *q_out = q;
    *p_out = p;
    *r_out = r;
}

/* c = cos(theta / 3) for theta = acos(r) in [0, pi] (the series above, Horner in x^2) */
INLINE v4 cos_third4(v4 theta)
{
    v4 x = theta / 3.0, y = x * x, c = (v4){0.0} + COS_SERIES[COS_TERMS - 1];
    for (int k = COS_TERMS - 2; k > 0; k--)
        c = COS_SERIES[k] + y * c;
    return 1.0 + y * c;
}

/* The rest of gchi.eigvalsh3 from c = cos(acos(r) / 3), then QuantileTable.lookup (bilinear):
 * four bounds. */
INLINE v4 finish4(const double *table, int points, v4 q, v4 p, v4 c)
{
    static const double SQRT3 = 1.7320508075688772;          /* math.sqrt(3.0) */
    v4 zero = {0.0}, one = zero + 1.0;
    v4 sn = one - c * c;
    sn = sqrt4(select4(sn > zero, sn, zero));
    v4 e1 = q + 2.0 * p * c;
    v4 e3 = q - p * (c + SQRT3 * sn);                        /* 2 p cos(phi + 2 pi / 3) */
    v4 e2 = 3.0 * q - e1 - e3;
    v4i live = e1 > zero;
    v4 ra = e2 / e1, rb = e3 / e1;
    v4i nan = (ra != ra) | (rb != rb);                       /* not finite: no index */
    v4i unused = nan | ~live;
    double scale = points - 1;
    v4 fa = select4(ra < zero, zero, select4(ra > one, one, ra)) * scale;
    v4 fb = select4(rb < zero, zero, select4(rb > one, one, rb)) * scale;
    fa = select4(unused, zero, fa);
    fb = select4(unused, zero, fb);
    v4 ta, tb, t00, t01, t10, t11;
    for (int l = 0; l < 4; l++) {                            /* the cell of each lane */
        int ia = (int)fa[l], ib = (int)fb[l];
        ia = ia < points - 2 ? ia : points - 2;
        ib = ib < points - 2 ? ib : points - 2;
        ta[l] = fa[l] - ia;
        tb[l] = fb[l] - ib;
        const double *t0 = table + ia * points + ib, *t1 = t0 + points;
        t00[l] = t0[0];
        t01[l] = t0[1];
        t10[l] = t1[0];
        t11[l] = t1[1];
    }
    v4 v = ((1 - ta) * ((1 - tb) * t00 + tb * t01) + ta * ((1 - tb) * t10 + tb * t11));
    v4 bound = sqrt4(select4(live, e1, zero)) * v;
    return select4(live, select4(nan, zero + NAN, bound), zero);
}

/* cos_third4 on one value */
static double cos_third(double theta)
{
    double x = theta / 3.0, y = x * x, c = COS_SERIES[COS_TERMS - 1];
    for (int k = COS_TERMS - 2; k > 0; k--)
        c = COS_SERIES[k] + y * c;
    return 1.0 + y * c;
}

/* finish4 on one row, for the baseline build (the same operations: the same numbers), with
 * cos_third below: the generic vector code costs twice as much where it is split. */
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

/* gchi.covariance_rows of one row: row-major (offset + iso I) + the six entries b6 */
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

/* Four rows of py_bound_prep: b6 (4, 6), iso (4,) -> q, p, r (4,) each. */
INLINE void prep_block(const double *b6, const double *off, const double *iso, double *q,
                       double *p, double *r)
{
    v4 cv[6], isov, qv, pv, rv;
    memcpy(&isov, iso, sizeof(isov));
    for (int m = 0; m < 6; m++) {
        v4 entry = {b6[m], b6[6 + m], b6[12 + m], b6[18 + m]};
        cv[m] = (off[SIX_OF9[m]] + isov * EYE9[SIX_OF9[m]]) + entry;
    }
    prep4(cv, &qv, &pv, &rv);
    memcpy(q, &qv, sizeof(qv));
    memcpy(p, &pv, sizeof(pv));
    memcpy(r, &rv, sizeof(rv));
}

/* py_bound_prep's rows: four at a time, the last (n mod 4) through a zero-padded block */
INLINE void bound_prep_rows(const double *b6, const double *off, const double *iso, double *q,
                            double *p, double *r, double *cov, Py_ssize_t n)
{
    Py_ssize_t k = 0;
    for (; k + 4 <= n; k += 4)
        prep_block(b6 + 6 * k, off, iso + k, q + k, p + k, r + k);
    if (k < n) {
        size_t rest = (size_t)(n - k);
        double rows[24] = {0.0}, iso4[4] = {0.0}, q4[4], p4[4], r4[4];
        memcpy(rows, b6 + 6 * k, rest * 6 * sizeof(double));
        memcpy(iso4, iso + k, rest * sizeof(double));
        prep_block(rows, off, iso4, q4, p4, r4);
        memcpy(q + k, q4, rest * sizeof(double));
        memcpy(p + k, p4, rest * sizeof(double));
        memcpy(r + k, r4, rest * sizeof(double));
    }
    if (cov != NULL)
        for (k = 0; k < n; k++)
            cov9_row(off, iso[k], b6 + 6 * k, cov + 9 * k);
}

/* Four rows of py_bound_finish (at most pi when clip is set; NaN stays NaN). */
INLINE void finish_block(const double *table, int points, const double *q, const double *p,
                         const double *c, double *out, int clip)
{
    v4 qv, pv, cv, pi = {M_PI, M_PI, M_PI, M_PI};
    memcpy(&qv, q, sizeof(qv));
    memcpy(&pv, p, sizeof(pv));
    memcpy(&cv, c, sizeof(cv));
    v4 v = finish4(table, points, qv, pv, cv);
    if (clip)
        v = select4(v > pi, pi, v);
    memcpy(out, &v, sizeof(v));
}

/* c = cos(theta / 3) of m <= FINISH_TILE rows (a separate loop: in finish4's chain the series'
 * latency would add to the division's, the table's and the root's) */
#define FINISH_TILE 256
INLINE void cos_third_rows(const double *theta, double *c, Py_ssize_t m)
{
    Py_ssize_t j = 0;
    for (; j + 4 <= m; j += 4) {
        v4 t;
        memcpy(&t, theta + j, sizeof(t));
        t = cos_third4(t);
        memcpy(c + j, &t, sizeof(t));
    }
    if (j < m) {
        double t4[4] = {0.0}, c4[4];
        memcpy(t4, theta + j, (size_t)(m - j) * sizeof(double));
        v4 t;
        memcpy(&t, t4, sizeof(t));
        t = cos_third4(t);
        memcpy(c4, &t, sizeof(t));
        memcpy(c + j, c4, (size_t)(m - j) * sizeof(double));
    }
}

/* py_bound_finish's rows, tile by tile: the cosines, then four rows at a time, the last
 * (n mod 4) through a padded block (q = c = 1, p = 0: a bound of 0) */
INLINE void bound_finish_rows(const double *table, int points, const double *q, const double *p,
                              const double *theta, double *out, int clip, Py_ssize_t n)
{
    for (Py_ssize_t a = 0; a < n; a += FINISH_TILE) {
        Py_ssize_t m = n - a < FINISH_TILE ? n - a : FINISH_TILE, k = 0;
        double c[FINISH_TILE];
        cos_third_rows(theta + a, c, m);
        for (; k + 4 <= m; k += 4)
            finish_block(table, points, q + a + k, p + a + k, c + k, out + a + k, clip);
        if (k < m) {
            size_t rest = (size_t)(m - k);
            double q4[4] = {1.0, 1.0, 1.0, 1.0}, p4[4] = {0.0}, c4[4] = {1.0, 1.0, 1.0, 1.0};
            double o4[4];
            memcpy(q4, q + a + k, rest * sizeof(double));
            memcpy(p4, p + a + k, rest * sizeof(double));
            memcpy(c4, c + k, rest * sizeof(double));
            finish_block(table, points, q4, p4, c4, o4, clip);
            memcpy(out + a + k, o4, rest * sizeof(double));
        }
    }
}

/* -- the loops for each instruction set, and the choice (isa, above; the bound's loops gain
 * nothing from AVX-512's registers and run their AVX2 build there) */

#define PREP_ARGS (const double *b6, const double *off, const double *iso, double *q,       \
                   double *p, double *r, double *cov, Py_ssize_t n)
#define FINISH_ARGS (const double *table, int points, const double *q, const double *p,     \
                     const double *theta, double *out, int clip, Py_ssize_t n)
AVX2 static void prep_avx2 PREP_ARGS
{
    bound_prep_rows(b6, off, iso, q, p, r, cov, n);
}
static void prep_baseline PREP_ARGS
{
    bound_prep_rows(b6, off, iso, q, p, r, cov, n);
}
AVX2 static void finish_avx2 FINISH_ARGS
{
    bound_finish_rows(table, points, q, p, theta, out, clip, n);
}
static void finish_baseline FINISH_ARGS
{
    for (Py_ssize_t a = 0; a < n; a += FINISH_TILE) {       /* the cosines first, as above */
        Py_ssize_t m = n - a < FINISH_TILE ? n - a : FINISH_TILE;
        double c[FINISH_TILE];
        for (Py_ssize_t k = 0; k < m; k++)
            c[k] = cos_third(theta[a + k]);
        for (Py_ssize_t k = 0; k < m; k++) {
            double v = finish_one(table, points, q[a + k], p[a + k], c[k]);
            out[a + k] = clip && v > M_PI ? M_PI : v;        /* NaN stays NaN */
        }
    }
}

static void prep_dispatch PREP_ARGS
{
    (isa != ISA_BASELINE ? prep_avx2 : prep_baseline)(b6, off, iso, q, p, r, cov, n);
}

static void finish_dispatch FINISH_ARGS
{
    (isa != ISA_BASELINE ? finish_avx2 : finish_baseline)(table, points, q, p, theta, out, clip,
                                                          n);
}

static void run_batch RUN_BATCH_ARGS
{
    static void (*const loops[ISA_COUNT]) RUN_BATCH_ARGS = {
        run_batch_scalar, run_batch_avx2, run_batch_avx512};
    loops[isa](s, st, before, q_first, att, w, prev, total, trace, traces, n);
}

PyDoc_STRVAR(isa_doc,
"set_isa(name) -> str\n\n"
"Run the loops with 'avx512', 'avx2' (if the CPU has it) or 'baseline'; None keeps the\n"
"current choice. Returns the choice before the call (for the tests, which run each).");

static PyObject *py_set_isa(PyObject *self, PyObject *arg)
{
    (void)self;
    PyObject *before = PyUnicode_FromString(ISA_NAMES[isa]);
    if (before == NULL || arg == Py_None)
        return before;
    const char *name = PyUnicode_Check(arg) ? PyUnicode_AsUTF8(arg) : NULL;
    for (int which = 0; name != NULL && which < ISA_COUNT; which++)
        if (strcmp(name, ISA_NAMES[which]) == 0 && isa_supported(which)) {
            isa = which;
            return before;
        }
    Py_DECREF(before);
    PyErr_SetString(PyExc_ValueError, "budget kernel: set_isa takes 'baseline', or 'avx2' or "
                    "'avx512' on a CPU that has it");
    return NULL;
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
    prep_dispatch((const double *)b[0].buf, (const double *)b[1].buf,
                    (const double *)b[2].buf, (double *)b[3].buf, (double *)b[4].buf,
                    (double *)b[5].buf, nbuf == 7 ? (double *)b[6].buf : NULL, n);
    Py_END_ALLOW_THREADS
    release_all(b, nbuf);
    Py_RETURN_NONE;
}

PyDoc_STRVAR(bound_finish_doc,
"bound_finish(table, q, p, theta, out, clip)\n\n"
"The second half: from bound_prep's q, p and theta = acos(r) (each (n,)) the bounds\n"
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
    finish_dispatch((const double *)b[0].buf, points, (const double *)b[1].buf,
                    (const double *)b[2].buf, (const double *)b[3].buf, (double *)b[4].buf,
                    clip, n);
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
"batch(state, stamps, last_ns, q_first, att, w, prev, total, trace, traces)\n\n"
"n steps (Budget.steps_summary): stamps int64 (n,) the samples' stamps, last_ns the stamp\n"
"before the first (each step h = (stamp - previous) / 1e9 s), q_first float64 (4,) the\n"
"attitude before the first step, att float64 (n, 4) the attitude after each, w float64 (n, 3)\n"
"the samples' rates, prev float64 (3,) the rate before the first sample (each step's rate is\n"
"then the mean of its two ends, point-rate sensors) or None (the sample's rate, interval\n"
"averages); state updated in place; total float64 (n, 6) receives the six entries of the\n"
"total covariance after each step and trace float64 (n,) its trace ((xx + yy) + zz), traces\n"
"float64 (n, 5) (or None: not computed) each term's trace.");

static PyObject *py_batch(PyObject *self, PyObject *args)
{
    Py_buffer b[9];
    PyObject *prev_obj, *traces_obj;
    long long last_ns;
    Py_ssize_t n;
    int nbuf = 0, ok = 1;
    (void)self;
    if (!PyArg_ParseTuple(args, "w*y*Ly*y*y*Ow*w*O", &b[0], &b[1], &last_ns, &b[2], &b[3],
                          &b[4], &prev_obj, &b[5], &b[6], &traces_obj))
        return NULL;
    nbuf = 7;
    if (prev_obj != Py_None) {
        if (PyObject_GetBuffer(prev_obj, &b[nbuf], PyBUF_C_CONTIGUOUS) < 0)
            ok = 0;
        else
            nbuf++;
    }
    int prev_at = prev_obj != Py_None ? 7 : -1;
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
               || b[6].len != n * (Py_ssize_t)sizeof(double)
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
    double *total = (double *)b[5].buf, *trace = (double *)b[6].buf;
    double *traces = traces_at >= 0 ? (double *)b[traces_at].buf : NULL;
    run_batch(s, st, last_ns, (const double *)b[2].buf, att, w, prev, total, trace, traces, n);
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
    {"set_isa", py_set_isa, METH_O, isa_doc},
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
    for (int which = 0; which < ISA_COUNT; which++)
        if (isa_supported(which))
            isa = which;
    PyObject *m = PyModule_Create(&module);
    if (m != NULL && PyModule_AddIntConstant(m, "STATE_SIZE", STATE_SIZE) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
