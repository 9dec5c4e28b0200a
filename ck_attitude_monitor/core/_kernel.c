/*
 * Compiled batch kernel of ck_attitude_monitor.core.integrator (optional; numpy is the fallback).
 *
 * The same steps as the streaming integrator, sample by sample: the fourth-order Magnus step
 * with two Gauss-Legendre nodes on the cubic through four neighbouring samples (POINT rates,
 * model 2.1), or the exact product of interval increments (INTERVAL rates, model 2.2); the
 * attitude is renormalised every step (to first order: its norm is 1 to rounding there). The
 * formulas are those of integrator.magnus4_weights, integrator.magnus4_theta and
 * su2.exp_rotvec_c, in the same order of operations; the tests check this kernel against the
 * streaming path and the numpy batch path. On x86-64 the POINT loop runs in two-lane SSE2
 * form (below), bit for bit the scalar one (CK_KERNEL_SCALAR selects the scalar form there),
 * built for the baseline and for AVX2 (chosen at import; set_isa for the tests).
 *
 * Also the estimator's batch screening (AttitudeEstimator._static_rejects and _span_end): the
 * rate limit over a batch, and the first time jump or gap of a span, in one pass each.
 *
 * Arrays come through the buffer protocol (C-contiguous float64 / int64), no numpy headers.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdint.h>
#include <string.h>
#if (defined(__SSE2__) || defined(_M_X64)) && !defined(CK_KERNEL_SCALAR)
#include <emmintrin.h>
#define CK_KERNEL_SSE2
#endif
#if defined(_MSC_VER)
#define ALWAYS_INLINE static __forceinline
#else
#define ALWAYS_INLINE static inline __attribute__((always_inline))
#endif

#define NS_PER_S 1e9
#define SMALL_ANGLE 1e-2

#define SQRT3_6 0.28867513459481287
#define SQRT3_12 0.14433756729740643

static const double GAUSS_OFFSET = SQRT3_6;
static const double MAGNUS_COMMUTATOR = SQRT3_12;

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
 * h2 apart; the Lagrange denominators are shared by the two steps (the scalar form of
 * point_loop; the SSE2 form repeats it lane by lane). */
static inline void magnus4_weights(double h0, double h1, double h2, double a[2][4],
                                   double b[2][4])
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

/* integrator.magnus4_theta: A + A x B over the four samples starting at rates[0] (used by the
 * scalar form of point_loop; the SSE2 form repeats it lane by lane). */
static inline void magnus4_theta(const double *a, const double *b, const double *rates,
                                 double *theta)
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

#ifdef CK_KERNEL_SSE2
/*
 * Two-lane form of point_loop (SSE2, part of every x86-64). Every lane does the scalar
 * operations of the functions above in the same order, so the results are the scalar form's
 * bit for bit; only the leading 0.0 + of the weighted sums is dropped (it could turn -0.0 into
 * +0.0, nothing else).
 *
 * - The committed step (interval 1, low lane) and the provisional step (interval 2, high lane)
 *   of a sample share the window's rates: their rotation vectors and exponentials are computed
 *   side by side, POINT_LAG samples ahead of the products (so the loop body holds independent
 *   work beside the dependency chain of the attitude); each sample's rates are broadcast once.
 *   New spacings (non-uniform stamps) give the Magnus weights of both steps in the two lanes
 *   too.
 * - The committed attitude after sample k is the left factor of two products: the provisional
 *   attitude at k and the committed attitude after k + 1. Both are computed side by side (low
 *   and high lane, component by component), with the committed attitude's components
 *   broadcast, and renormalised together.
 */
#define VEC2(x) {(x), (x)}
static const union { double d[2]; __m128d v; } vec_const[] = {
    {VEC2(SMALL_ANGLE * SMALL_ANGLE)}, {VEC2(0.5)}, {VEC2(1.0)}, {VEC2(1.0 / 3840.0)},
    {VEC2(1.0 / 48.0)}, {VEC2(1.0 / 384.0)}, {VEC2(0.125)}, {VEC2(1.5)}, {{-1.0, 1.0}},
    {VEC2(NS_PER_S)}, {VEC2(SQRT3_6)}, {VEC2(SQRT3_12)},
};
#undef VEC2
#define VEC_SMALL2 vec_const[0].v
#define VEC_HALF vec_const[1].v
#define VEC_ONE vec_const[2].v
#define TAYLOR_K4 vec_const[3].v              /* the constants of exp_rotvec's Taylor branch */
#define TAYLOR_K2 vec_const[4].v
#define TAYLOR_C4 vec_const[5].v
#define TAYLOR_C2 vec_const[6].v
#define VEC_THREE_HALVES vec_const[7].v
#define SIGN_ONES vec_const[8].v              /* the numerators of magnus4_weights' inverses */
#define VEC_NS_PER_S vec_const[9].v
#define VEC_GAUSS_OFFSET vec_const[10].v      /* GAUSS_OFFSET, MAGNUS_COMMUTATOR */
#define VEC_COMMUTATOR vec_const[11].v
#define GAUSS_NODE(i) ((i) == 0 ? _mm_sub_pd(VEC_HALF, VEC_GAUSS_OFFSET) \
                       : _mm_add_pd(VEC_HALF, VEC_GAUSS_OFFSET))

#define POINT_LAG 8        /* samples the exponentials run ahead of the products (power of 2) */
#define SLOT(j) ((j) & (POINT_LAG - 1))

/* magnus4_weights of the spacings d0, d1, d2 (ns), start 1 in the low lanes and start 2 in the
 * high lanes of wa, wb: the scalar function's operations lane by lane. */
static void magnus4_weights_pair(int64_t d0, int64_t d1, int64_t d2, __m128d wa[4],
                                 __m128d wb[4])
{
    __m128d h0h1 = _mm_div_pd(_mm_set_pd((double)d1, (double)d0), VEC_NS_PER_S);
    double h2 = (double)d2 / NS_PER_S;
    __m128d h1h2 = _mm_unpacklo_pd(_mm_unpackhi_pd(h0h1, h0h1), _mm_set_sd(h2));
    __m128d h01h12 = _mm_add_pd(h0h1, h1h2);                  /* h0 + h1, h1 + h2 */
    double span = _mm_cvtsd_f64(h01h12) + h2;
    __m128d h0 = _mm_unpacklo_pd(h0h1, h0h1), h1 = _mm_unpackhi_pd(h0h1, h0h1);
    __m128d h2v = _mm_set1_pd(h2), spanv = _mm_set1_pd(span);
    /* inv0, inv1 = -1 / (h0 h01 span), 1 / (h0 h1 h12); inv2, inv3 = -1 / (h01 h1 h2),
     * 1 / (span h12 h2) */
    __m128d h01_h1 = _mm_shuffle_pd(h01h12, h0h1, 2);
    __m128d inv01 = _mm_div_pd(SIGN_ONES, _mm_mul_pd(_mm_mul_pd(h0, h01_h1),
                                                     _mm_unpackhi_pd(spanv, h01h12)));
    __m128d inv23 = _mm_div_pd(SIGN_ONES, _mm_mul_pd(_mm_mul_pd(_mm_unpacklo_pd(h01h12, spanv),
                                                                _mm_unpackhi_pd(h0h1, h01h12)),
                                                     h2v));
    __m128d inv[4] = {_mm_unpacklo_pd(inv01, inv01), _mm_unpackhi_pd(inv01, inv01),
                      _mm_unpacklo_pd(inv23, inv23), _mm_unpackhi_pd(inv23, inv23)};
    __m128d h = h1h2, offset = _mm_unpacklo_pd(h0h1, h01h12);       /* (h1, h2), (h0, h01) */
    __m128d node[2][4];
    for (int i = 0; i < 2; i++) {
        __m128d e0 = _mm_add_pd(offset, _mm_mul_pd(GAUSS_NODE(i), h));
        __m128d e1 = _mm_sub_pd(e0, h0);
        __m128d e2 = _mm_sub_pd(e1, h1);
        __m128d e3 = _mm_sub_pd(e2, h2v);
        __m128d p01 = _mm_mul_pd(e0, e1), p23 = _mm_mul_pd(e2, e3);
        node[i][0] = _mm_mul_pd(_mm_mul_pd(e1, p23), inv[0]);
        node[i][1] = _mm_mul_pd(_mm_mul_pd(e0, p23), inv[1]);
        node[i][2] = _mm_mul_pd(_mm_mul_pd(p01, e3), inv[2]);
        node[i][3] = _mm_mul_pd(_mm_mul_pd(p01, e2), inv[3]);
    }
    __m128d half = _mm_mul_pd(VEC_HALF, h), k = _mm_mul_pd(VEC_COMMUTATOR, h);
    for (int j = 0; j < 4; j++) {
        wa[j] = _mm_mul_pd(half, _mm_add_pd(node[0][j], node[1][j]));
        wb[j] = _mm_mul_pd(k, _mm_sub_pd(node[1][j], node[0][j]));
    }
}

/* The exponentials of one sample's steps, component by component (c, x, y, z): the committed
 * step (interval 1) in the low lanes, the provisional one (interval 2) in the high lanes. */
typedef struct {
    __m128d q[4];
} point_operands;

/* State of the operand pipeline: the Magnus weights of both steps as lane pairs (kept while
 * the spacings repeat) and the broadcast rates of the last four samples. */
typedef struct {
    __m128d wa[4], wb[4];               /* low lane: committed step, high lane: provisional */
    __m128d rates[4][3];                /* sample j at rates[j % 4] */
    int64_t key0, key1, key2;
    int have;
    int rising;                         /* every stamp so far above the one before */
} point_state;

ALWAYS_INLINE void broadcast_rates(point_state *ps, const double *r, Py_ssize_t j)
{
    __m128d *slot = ps->rates[j & 3];
    slot[0] = _mm_load1_pd(r + 3 * j);
    slot[1] = _mm_load1_pd(r + 3 * j + 1);
    slot[2] = _mm_load1_pd(r + 3 * j + 2);
}

/* The operands of sample k (stamps t + k .. t + k + 3, rates of samples k .. k + 3, the last
 * one broadcast here); checks the newest stamp spacing. */
ALWAYS_INLINE void operands_of(point_state *ps, const int64_t *t, const double *r,
                               Py_ssize_t k, point_operands *op)
{
    const int64_t *s = t + k;
    int64_t d0 = s[1] - s[0], d1 = s[2] - s[1], d2 = s[3] - s[2];
    ps->rising &= d2 > 0;
    if (!ps->have || d0 != ps->key0 || d1 != ps->key1 || d2 != ps->key2) {
        magnus4_weights_pair(d0, d1, d2, ps->wa, ps->wb);
        ps->key0 = d0;
        ps->key1 = d1;
        ps->key2 = d2;
        ps->have = 1;
    }
    broadcast_rates(ps, r, k + 3);
    /* magnus4_theta, both steps */
    const __m128d *w = ps->rates[k & 3];
    __m128d ax = _mm_mul_pd(ps->wa[0], w[0]), ay = _mm_mul_pd(ps->wa[0], w[1]);
    __m128d az = _mm_mul_pd(ps->wa[0], w[2]), bx = _mm_mul_pd(ps->wb[0], w[0]);
    __m128d by = _mm_mul_pd(ps->wb[0], w[1]), bz = _mm_mul_pd(ps->wb[0], w[2]);
    for (int j = 1; j < 4; j++) {
        w = ps->rates[(k + j) & 3];
        ax = _mm_add_pd(ax, _mm_mul_pd(ps->wa[j], w[0]));
        ay = _mm_add_pd(ay, _mm_mul_pd(ps->wa[j], w[1]));
        az = _mm_add_pd(az, _mm_mul_pd(ps->wa[j], w[2]));
        bx = _mm_add_pd(bx, _mm_mul_pd(ps->wb[j], w[0]));
        by = _mm_add_pd(by, _mm_mul_pd(ps->wb[j], w[1]));
        bz = _mm_add_pd(bz, _mm_mul_pd(ps->wb[j], w[2]));
    }
    __m128d tx = _mm_add_pd(ax, _mm_sub_pd(_mm_mul_pd(ay, bz), _mm_mul_pd(az, by)));
    __m128d ty = _mm_add_pd(ay, _mm_sub_pd(_mm_mul_pd(az, bx), _mm_mul_pd(ax, bz)));
    __m128d tz = _mm_add_pd(az, _mm_sub_pd(_mm_mul_pd(ax, by), _mm_mul_pd(ay, bx)));
    /* exp_rotvec, both steps: the Taylor branch side by side, else lane by lane */
    __m128d a2 = _mm_add_pd(_mm_add_pd(_mm_mul_pd(tx, tx), _mm_mul_pd(ty, ty)),
                            _mm_mul_pd(tz, tz));
    __m128d c, dx, dy, dz;
    if (_mm_movemask_pd(_mm_cmplt_pd(a2, VEC_SMALL2)) == 3) {
        __m128d kk = _mm_add_pd(VEC_HALF, _mm_mul_pd(a2, _mm_sub_pd(_mm_mul_pd(a2, TAYLOR_K4),
                                                                    TAYLOR_K2)));
        c = _mm_add_pd(VEC_ONE, _mm_mul_pd(a2, _mm_sub_pd(_mm_mul_pd(a2, TAYLOR_C4),
                                                          TAYLOR_C2)));
        dx = _mm_mul_pd(kk, tx);
        dy = _mm_mul_pd(kk, ty);
        dz = _mm_mul_pd(kk, tz);
    } else {
        double lo[4], hi[4];
        exp_rotvec(_mm_cvtsd_f64(tx), _mm_cvtsd_f64(ty), _mm_cvtsd_f64(tz), lo);
        exp_rotvec(_mm_cvtsd_f64(_mm_unpackhi_pd(tx, tx)), _mm_cvtsd_f64(_mm_unpackhi_pd(ty, ty)),
                   _mm_cvtsd_f64(_mm_unpackhi_pd(tz, tz)), hi);
        c = _mm_set_pd(hi[0], lo[0]);
        dx = _mm_set_pd(hi[1], lo[1]);
        dy = _mm_set_pd(hi[2], lo[2]);
        dz = _mm_set_pd(hi[3], lo[3]);
    }
    op->q[0] = c;
    op->q[1] = dx;
    op->q[2] = dy;
    op->q[3] = dz;
}

/* quat_mul(a, b) then renormalize, in both lanes: a broadcast (a0, a0), ..., (a3, a3), b and
 * the result component by component. */
ALWAYS_INLINE void quat_mul_renormalize(const __m128d a[4], const __m128d b[4], __m128d q[4])
{
    __m128d w = _mm_sub_pd(_mm_sub_pd(_mm_sub_pd(_mm_mul_pd(a[0], b[0]), _mm_mul_pd(a[1], b[1])),
                                      _mm_mul_pd(a[2], b[2])), _mm_mul_pd(a[3], b[3]));
    __m128d x = _mm_sub_pd(_mm_add_pd(_mm_add_pd(_mm_mul_pd(a[0], b[1]), _mm_mul_pd(a[1], b[0])),
                                      _mm_mul_pd(a[2], b[3])), _mm_mul_pd(a[3], b[2]));
    __m128d y = _mm_add_pd(_mm_add_pd(_mm_sub_pd(_mm_mul_pd(a[0], b[2]), _mm_mul_pd(a[1], b[3])),
                                      _mm_mul_pd(a[2], b[0])), _mm_mul_pd(a[3], b[1]));
    __m128d z = _mm_add_pd(_mm_sub_pd(_mm_add_pd(_mm_mul_pd(a[0], b[3]), _mm_mul_pd(a[1], b[2])),
                                      _mm_mul_pd(a[2], b[1])), _mm_mul_pd(a[3], b[0]));
    __m128d n = _mm_add_pd(_mm_add_pd(_mm_add_pd(_mm_mul_pd(w, w), _mm_mul_pd(x, x)),
                                      _mm_mul_pd(y, y)), _mm_mul_pd(z, z));
    __m128d s = _mm_sub_pd(VEC_THREE_HALVES, _mm_mul_pd(VEC_HALF, n));
    q[0] = _mm_mul_pd(w, s);
    q[1] = _mm_mul_pd(x, s);
    q[2] = _mm_mul_pd(y, s);
    q[3] = _mm_mul_pd(z, s);
}

/* The four components of a vector pair, one vector per component. */
#define MAP4(v, f) do { (v)[0] = f(0); (v)[1] = f(1); (v)[2] = f(2); (v)[3] = f(3); } while (0)

ALWAYS_INLINE int point_loop_body(const int64_t *t, const double *r, double *q, double *out,
                                  Py_ssize_t n)
{
    point_state ps;
    point_operands ring[POINT_LAG];     /* sample j at ring[SLOT(j)] */
    __m128d a[4], b[4], p[4];
    if (n <= 0)
        return 1;
    ps.have = 0;
    ps.rising = t[1] > t[0] && t[2] > t[1];
    for (Py_ssize_t j = 0; j < 3; j++)
        broadcast_rates(&ps, r, j);
    Py_ssize_t lead = n < POINT_LAG ? n : POINT_LAG;
    for (Py_ssize_t k = 0; k < lead; k++)
        operands_of(&ps, t, r, k, &ring[k]);
    /* a: the committed attitude after sample k, broadcast; first k = 0 */
#define LOAD_Q(i) _mm_load1_pd(q + (i))
#define FIRST_COMMIT(i) _mm_unpacklo_pd(ring[0].q[i], ring[0].q[i])
#define PAIRED(i) _mm_shuffle_pd(cur->q[i], next->q[i], 1)
#define LAST_PROVISIONAL(i) _mm_unpackhi_pd(ring[SLOT(k)].q[i], ring[SLOT(k)].q[i])
#define HIGH_LANE(i) _mm_unpackhi_pd(p[i], p[i])
    MAP4(a, LOAD_Q);
    MAP4(b, FIRST_COMMIT);
    quat_mul_renormalize(a, b, p);
    MAP4(a, HIGH_LANE);
    /* sample k: the provisional attitude at k (low lanes) and the committed one after k + 1
     * (high lanes); the slot of k is then free for the operands of k + POINT_LAG */
    Py_ssize_t k = 0;
    for (; k + 1 < n; k++) {
        const point_operands *cur = &ring[SLOT(k)], *next = &ring[SLOT(k + 1)];
        MAP4(b, PAIRED);
        quat_mul_renormalize(a, b, p);
        _mm_storeu_pd(out + 4 * k, _mm_unpacklo_pd(p[0], p[1]));
        _mm_storeu_pd(out + 4 * k + 2, _mm_unpacklo_pd(p[2], p[3]));
        MAP4(a, HIGH_LANE);
        if (k + POINT_LAG < n)
            operands_of(&ps, t, r, k + POINT_LAG, &ring[SLOT(k)]);
    }
    MAP4(b, LAST_PROVISIONAL);                  /* the last sample: provisional only */
    quat_mul_renormalize(a, b, p);
    _mm_storeu_pd(out + 4 * k, _mm_unpacklo_pd(p[0], p[1]));
    _mm_storeu_pd(out + 4 * k + 2, _mm_unpacklo_pd(p[2], p[3]));
    _mm_storeu_pd(q, _mm_unpacklo_pd(a[0], a[1]));
    _mm_storeu_pd(q + 2, _mm_unpacklo_pd(a[2], a[3]));
#undef LOAD_Q
#undef FIRST_COMMIT
#undef PAIRED
#undef LAST_PROVISIONAL
#undef HIGH_LANE
    return ps.rising;
}

/* The loop built twice: for the baseline (SSE2) and, on x86-64 with GCC or clang, for AVX2 (the
 * same intrinsics in VEX form: fewer register moves, the same operations; no FMA in either). */
#if defined(__x86_64__) && defined(__GNUC__)
#define CK_KERNEL_AVX2
__attribute__((target("avx2"))) static int point_loop_avx2(const int64_t *t, const double *r,
                                                           double *q, double *out,
                                                           Py_ssize_t n)
{
    return point_loop_body(t, r, q, out, n);
}
#endif

static int point_loop_sse2(const int64_t *t, const double *r, double *q, double *out,
                           Py_ssize_t n)
{
    return point_loop_body(t, r, q, out, n);
}

static int use_avx2 = 0;                 /* set at import where the CPU has AVX2 (set_isa) */

static int point_loop(const int64_t *t, const double *r, double *q, double *out, Py_ssize_t n)
{
#ifdef CK_KERNEL_AVX2
    if (use_avx2)
        return point_loop_avx2(t, r, q, out, n);
#endif
    return point_loop_sse2(t, r, q, out, n);
}
#else
static int point_loop(const int64_t *t, const double *r, double *q, double *out, Py_ssize_t n)
{
    double theta[3], dq[4];
    int64_t key0 = 0, key1 = 0, key2 = 0;
    double wa[2][4], wb[2][4];
    int have = 0;
    int rising = n <= 0 || (t[1] > t[0] && t[2] > t[1]);
    for (Py_ssize_t k = 0; k < n; k++) {
        const int64_t *s = t + k;
        int64_t d0 = s[1] - s[0], d1 = s[2] - s[1], d2 = s[3] - s[2];
        rising &= d2 > 0;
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
    return rising;
}
#endif

static int interval_loop(const int64_t *t, const double *r, double *q, double *out,
                         Py_ssize_t n)
{
    double dq[4];
    int rising = 1;
    for (Py_ssize_t k = 0; k < n; k++) {
        rising &= t[k + 1] > t[k];
        double h = (double)(t[k + 1] - t[k]) / NS_PER_S;
        const double *w = r + 3 * (k + 1);
        exp_rotvec(w[0] * h, w[1] * h, w[2] * h, dq);
        quat_mul(q, dq, q);
        renormalize(q);
        for (int i = 0; i < 4; i++)
            out[4 * k + i] = q[i];
    }
    return rising;
}

PyDoc_STRVAR(point_batch_doc,
"point_batch(stamps_ns, rates, committed, out)\n\n"
"POINT rates: stamps_ns int64 (n + 3), rates float64 (n + 3, 3) with the three samples before\n"
"the batch first; committed float64 (4,) is the committed attitude, updated in place; out\n"
"float64 (n, 4) receives the attitude at each new stamp. Returns whether the stamps increase\n"
"strictly (if not, committed and out hold no meaningful values).");

static PyObject *point_batch(PyObject *self, PyObject *args)
{
    Py_buffer buf[4];
    Py_ssize_t n;
    (void)self;
    if (!parse_batch(args, buf, 3, &n))
        return NULL;
    int rising;
    Py_BEGIN_ALLOW_THREADS
    rising = point_loop((const int64_t *)buf[0].buf, (const double *)buf[1].buf,
                        (double *)buf[2].buf, (double *)buf[3].buf, n);
    Py_END_ALLOW_THREADS
    release(buf);
    return PyBool_FromLong(rising);
}

PyDoc_STRVAR(interval_batch_doc,
"interval_batch(stamps_ns, rates, committed, out)\n\n"
"INTERVAL rates: stamps_ns int64 (n + 1) with the stamp before the batch first, rates float64\n"
"(n + 1, 3) aligned with them (the first row unused); committed float64 (4,) updated in place;\n"
"out float64 (n, 4). Returns whether the stamps increase strictly, as point_batch.");

static PyObject *interval_batch(PyObject *self, PyObject *args)
{
    Py_buffer buf[4];
    Py_ssize_t n;
    (void)self;
    if (!parse_batch(args, buf, 1, &n))
        return NULL;
    int rising;
    Py_BEGIN_ALLOW_THREADS
    rising = interval_loop((const int64_t *)buf[0].buf, (const double *)buf[1].buf,
                           (double *)buf[2].buf, (double *)buf[3].buf, n);
    Py_END_ALLOW_THREADS
    release(buf);
    return PyBool_FromLong(rising);
}

/* -- the estimator's batch screening ----------------------------------------------------- */
PyDoc_STRVAR(rates_within_doc,
"rates_within(rates, limit2) -> bool\n\n"
"Whether every row of rates float64 (n, 3) has wx*wx + wy*wy + wz*wz <= limit2 (as\n"
"AttitudeEstimator.classify computes it; a NaN or infinite rate fails).");

static PyObject *rates_within(PyObject *self, PyObject *args)
{
    Py_buffer view;
    double limit2;
    int ok = 1;
    (void)self;
    if (!PyArg_ParseTuple(args, "y*d", &view, &limit2))
        return NULL;
    if (view.len % (Py_ssize_t)(3 * sizeof(double)) != 0) {
        PyBuffer_Release(&view);
        PyErr_SetString(PyExc_ValueError, "kernel: rates must be float64 (n, 3)");
        return NULL;
    }
    Py_ssize_t n = view.len / (Py_ssize_t)(3 * sizeof(double));
    const double *w = (const double *)view.buf;
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t k = 0; k < n; k++) {
        const double *r = w + 3 * k;
        ok &= r[0] * r[0] + r[1] * r[1] + r[2] * r[2] <= limit2;      /* NaN: false */
    }
    Py_END_ALLOW_THREADS
    PyBuffer_Release(&view);
    return PyBool_FromLong(ok);
}

PyDoc_STRVAR(span_end_doc,
"span_end(stamps, codes, last_ns, jump, gap, prev) -> (stop, event)\n\n"
"AttitudeEstimator._span_end in one pass: stamps int64 (n,), codes int8 (n,) (< 0: passes the\n"
"static checks), last_ns the last accepted stamp; prev int64 (n,) receives the last accepted\n"
"stamp before each sample (the running maximum of the candidates' stamps), up to the first\n"
"event: a candidate more than jump ns before it (a time jump) or more than gap ns after it\n"
"(a gap), each difference compared as a float64. Returns its index and True, or (n, False).");

static PyObject *span_end(PyObject *self, PyObject *args)
{
    Py_buffer b[3];
    long long last;
    double jump, gap;
    (void)self;
    if (!PyArg_ParseTuple(args, "y*y*Lddw*", &b[0], &b[1], &last, &jump, &gap, &b[2]))
        return NULL;
    Py_ssize_t n = b[0].len / (Py_ssize_t)sizeof(int64_t);
    if (b[0].len != n * (Py_ssize_t)sizeof(int64_t) || b[1].len != n
            || b[2].len != n * (Py_ssize_t)sizeof(int64_t)) {
        for (int i = 0; i < 3; i++)
            PyBuffer_Release(&b[i]);
        PyErr_SetString(PyExc_ValueError, "kernel: span_end array sizes do not match");
        return NULL;
    }
    const int64_t *st = (const int64_t *)b[0].buf;
    const signed char *codes = (const signed char *)b[1].buf;
    int64_t *prev = (int64_t *)b[2].buf, p = (int64_t)last;
    Py_ssize_t k = 0;
    int event = 0;
    Py_BEGIN_ALLOW_THREADS
    for (; k < n; k++) {
        prev[k] = p;
        if (codes[k] >= 0)
            continue;
        if ((double)(p - st[k]) > jump || (double)(st[k] - p) > gap) {
            event = 1;
            break;
        }
        p = st[k] > p ? st[k] : p;
    }
    Py_END_ALLOW_THREADS
    for (int i = 0; i < 3; i++)
        PyBuffer_Release(&b[i]);
    return Py_BuildValue("(nO)", k, event ? Py_True : Py_False);
}

#ifdef CK_KERNEL_AVX2
#define HAS_AVX2() __builtin_cpu_supports("avx2")
#else
#define HAS_AVX2() 0
#endif

PyDoc_STRVAR(set_isa_doc,
"set_isa(name) -> str\n\n"
"Run the POINT loop with 'avx2' (if built and the CPU has it) or 'baseline'; None keeps the\n"
"current choice. Returns the choice before the call (for the tests, which run both).");

static PyObject *set_isa(PyObject *self, PyObject *arg)
{
    (void)self;
#ifdef CK_KERNEL_AVX2
    int *flag = &use_avx2;
#else
    int none = 0, *flag = &none;
#endif
    PyObject *before = PyUnicode_FromString(*flag ? "avx2" : "baseline");
    if (before == NULL || arg == Py_None)
        return before;
    const char *name = PyUnicode_Check(arg) ? PyUnicode_AsUTF8(arg) : NULL;
    if (name != NULL && strcmp(name, "baseline") == 0) {
        *flag = 0;
    } else if (name != NULL && strcmp(name, "avx2") == 0 && HAS_AVX2()) {
        *flag = 1;
    } else {
        Py_DECREF(before);
        PyErr_SetString(PyExc_ValueError,
                        "kernel: set_isa takes 'baseline', or 'avx2' where it is built and the "
                        "CPU has it");
        return NULL;
    }
    return before;
}

static PyMethodDef methods[] = {
    {"set_isa", set_isa, METH_O, set_isa_doc},
    {"point_batch", point_batch, METH_VARARGS, point_batch_doc},
    {"interval_batch", interval_batch, METH_VARARGS, interval_batch_doc},
    {"rates_within", rates_within, METH_VARARGS, rates_within_doc},
    {"span_end", span_end, METH_VARARGS, span_end_doc},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_kernel",
    "Compiled batch steps of ck_attitude_monitor.core.integrator and the estimator's batch "
    "screening (see _kernel.c).", -1, methods,
    NULL, NULL, NULL, NULL,
};

PyMODINIT_FUNC PyInit__kernel(void)
{
#ifdef CK_KERNEL_AVX2
    use_avx2 = HAS_AVX2() != 0;
#endif
    return PyModule_Create(&module);
}
