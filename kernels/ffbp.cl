/* Factorized back-projection (clisar/imaging/ffbp.py): the leaf sub-images from the range
 * profiles, the pairwise merges, and the output pixels.
 *
 * A node's sub-image is sampled on (rho, xi) = (rho0 + i d_rho, xi0 + j d_xi), stored at
 * baseband (the carrier exp(j 2 pi k2c rho) removed), row-major (node, i, j). The node's frame
 * (row of NODE doubles): c_r, c_x, c_z (centre sensor position in the image plane's basis u_r,
 * u_x, n), |c|, A = |(c_r, c_x)|, d = (d_r, d_x) = -(c_r, c_x)/A, rho0, xi0. For an in-plane
 * point p = (r, x): rho = |p - c| - |c| = (r^2 + x^2 - 2(c_r r + c_x x)) / (|p - c| + |c|) and
 * xi = e.p with e = (-d_x, d_r); the inverse is exact: E = 2 rho |c| + rho^2 - xi^2,
 * alpha = E / (sqrt(A^2 + E) + A), p = alpha d + xi e. Coordinates are double throughout; every
 * phase is formed in double and reduced to a fraction of a cycle before the trigonometry, which
 * runs in the working precision.
 *
 * Interpolation: TAPS samples per axis at offsets -TAPS/2+1 .. TAPS/2 from floor(u), weights from
 * a table of ROWS + 1 rows (fractional offsets 0, 1/ROWS, .., 1) linearly interpolated; samples
 * outside a sub-image are zero (each is stored with a zero border, so a row of taps is one vector
 * load; the cross-axis weights come from a second table, each weight duplicated). Range profiles
 * (K samples, periodic): cubic Lagrange on 4.
 *
 * Defines: REAL_DOUBLE 0/1 (sub-images, weights and trigonometry in float or double); TAPS (2, 4
 * or 8); LW (reals per vector load, 4 or 8: the device's native width for the real type); ROWS
 * (table rows); NODE (doubles per node row); SPLIT_SINCOS (optional, the Oclgrind
 * simulator: sin and cos instead of sincos into private memory).
 */
#pragma OPENCL EXTENSION cl_khr_fp64 : enable
#include "real.h"

#ifndef TAPS
#error "TAPS (interpolation taps per axis, even) must be defined"
#endif
#ifndef ROWS
#error "ROWS (rows of the interpolation table) must be defined"
#endif
#ifndef NODE
#error "NODE (doubles per node row) must be defined"
#endif
#define HALF (TAPS / 2 - 1) /* first tap at floor(u) - HALF */
#define TWO_PI 6.283185307179586

#if REAL_DOUBLE
#define REALN(n) double##n
#else
#define REALN(n) float##n
#endif
/* loads of 4, 8 or 16 reals in pieces of LW (the widest the device's registers hold, 4 or 8): a
 * builtin taking or returning a wider vector gets a calling-convention note from clang on x86 */
#define LOAD4(p) vload4(0, p)
#if LW == 8
#define LOAD8(p) vload8(0, p)
#elif LW == 4
#define LOAD8(p) ((REALN(8))(vload4(0, p), vload4(1, p)))
#else
#error "LW (reals per vector load, 4 or 8) must be defined"
#endif
#define LOAD16(p) ((REALN(16))(LOAD8(p), LOAD8((p) + 8)))

/* w[k] = the table's weights at fractional offset t (rows linearly interpolated, as one vector) */
#if TAPS == 2
typedef REALN(2) tapv;
#define LOAD_TAPS(p) vload2(0, p)
#define STORE_TAPS(v, p) vstore2(v, 0, p)
#elif TAPS == 4
typedef REALN(4) tapv;
#define LOAD_TAPS(p) LOAD4(p)
#define STORE_TAPS(v, p) vstore4(v, 0, p)
#elif LW == 8
typedef REALN(8) tapv;
#define LOAD_TAPS(p) LOAD8(p)
#define STORE_TAPS(v, p) vstore8(v, 0, p)
#else
typedef REALN(8) tapv;
#define LOAD_TAPS(p) LOAD8(p)
#define STORE_TAPS(v, p) (vstore4((v).lo, 0, p), vstore4((v).hi, 1, p))
#endif
inline void table_weights(__global const real *tab, const real t, real *w)
{
    const real xr = t * (real)ROWS;
    const int i = min((int)xr, ROWS - 1);
    const real f = xr - (real)i;
    __global const real *a = tab + i * TAPS;
    const tapv lo = LOAD_TAPS(a), hi = LOAD_TAPS(a + TAPS);
    STORE_TAPS(lo + f * (hi - lo), w);
}

/* Sub-images are stored with a zero border of TAPS/2 samples on every side: a node's block is
 * (n_rho + TAPS) x (n_xi + TAPS), sample (i, j) at row i + TAPS/2, column j + TAPS/2. */
#define PAD (TAPS / 2)
inline size_t stored(const int nd, const int i, const int j, const int n_rho, const int n_xi)
{
    return ((size_t)nd * (n_rho + TAPS) + (i + PAD)) * (size_t)(n_xi + TAPS) + (j + PAD);
}

/* One row of TAPS complex samples as a vector of 2 TAPS reals, and the table row of the same
 * weights, each duplicated (for the real and imaginary parts). */
#if TAPS == 2
typedef REALN(4) rowv;
#define VLOAD_ROW(p) LOAD4(p)
#define REDUCE(v) ((v).lo + (v).hi)
#elif TAPS == 4
typedef REALN(8) rowv;
#define VLOAD_ROW(p) LOAD8(p)
#define REDUCE(v) ((v).lo.lo + (v).lo.hi + (v).hi.lo + (v).hi.hi)
#elif TAPS == 8
typedef REALN(16) rowv;
#define VLOAD_ROW(p) LOAD16(p)
#define REDUCE(v)                                                                                  \
    ((v).lo.lo.lo + (v).lo.lo.hi + (v).lo.hi.lo + (v).lo.hi.hi + (v).hi.lo.lo + (v).hi.lo.hi + (v).hi.hi.lo +      \
     (v).hi.hi.hi)
#else
#error "TAPS must be 2, 4 or 8"
#endif

/* The baseband sub-image sub (one node's stored block) at fractional indices (u, v) =
 * ((rho - rho0)/d_rho, (xi - xi0)/d_xi); zero where floor(u) or floor(v) leaves [-1, n - 1] (the
 * border then holds every tap) */
inline real2 interp(__global const real2 *sub, const int n_rho, const int n_xi, __global const real *tab,
                    __global const real *tab2, const double u, const double v)
{
    if (!(u >= -1.0 && u < n_rho && v >= -1.0 && v < n_xi))
        return (real2)(0);
    const double bu = floor(u), bv = floor(v);
    real wu[TAPS];
    table_weights(tab, (real)(u - bu), wu);
    const real tv = (real)(v - bv) * (real)ROWS;
    const int iv = min((int)tv, ROWS - 1);
    const real fv = tv - (real)iv;
    const rowv lo = VLOAD_ROW(tab2 + iv * 2 * TAPS), hi = VLOAD_ROW(tab2 + (iv + 1) * 2 * TAPS);
    const rowv wv = lo + fv * (hi - lo);
    /* first tap (i, j) = (floor(u) - HALF, floor(v) - HALF), stored at (+PAD, +PAD) */
    __global const real *s = (__global const real *)(sub + ((size_t)((int)bu - HALF + PAD) * (size_t)(n_xi + TAPS) +
                                                              (size_t)((int)bv - HALF + PAD)));
    rowv acc = (rowv)(0);
    for (int a = 0; a < TAPS; ++a) {
        acc += wu[a] * VLOAD_ROW(s);
        s += 2 * (n_xi + TAPS);
    }
    return REDUCE(acc * wv);
}

/* Four samples per work-item, in the lanes of double4 / real4 vectors: consecutive xi samples of
 * one row of one node (the row padded to whole vectors; lanes past n_xi are computed, not stored) */
typedef double4 dv;
typedef REALN(4) rv;
#if REAL_DOUBLE
#define TO_RV(x) (x)
#define TO_DV(x) (x)
#else
#define TO_RV(x) convert_float4(x)
#define TO_DV(x) convert_double4(x)
#endif

/* c + j s = exp(j 2 pi cyc), cyc reduced in double first: to [-1/2, 1/2] for the double builtin,
 * or (float) to a quarter turn q and y in [-pi/4, pi/4], then Taylor polynomials to y^9 and y^8
 * (truncation below 3e-8) rotated by q: one float builtin sincos costs several times more */
inline void phasor4(const dv cyc, rv *c, rv *s)
{
#if REAL_DOUBLE
    const rv t = TWO_PI * (cyc - rint(cyc));
#if defined(SPLIT_SINCOS) && SPLIT_SINCOS
    *c = cos(t);
    *s = sin(t);
#else
    rv c_;
    *s = sincos(t, &c_);
    *c = c_;
#endif
#else
    const dv quarter = 4.0 * (cyc - rint(cyc));
    const dv qd = rint(quarter);
    const rv y = convert_float4((quarter - qd) * 1.5707963267948966);
    const rv y2 = y * y;
    const rv sn = y * (1.0f + y2 * (-1.0f / 6 + y2 * (1.0f / 120 + y2 * (-1.0f / 5040 + y2 * (1.0f / 362880)))));
    const rv cs = 1.0f + y2 * (-0.5f + y2 * (1.0f / 24 + y2 * (-1.0f / 720 + y2 * (1.0f / 40320))));
    const int4 q = convert_int4(qd) & 3; /* quarter turns, 0..3 */
    const int4 odd = (q & 1) != 0, neg_c = (q == 1) | (q == 2), neg_s = q >= 2;
    const rv c0 = select(cs, sn, odd), s0 = select(sn, cs, odd);
    *c = select(c0, -c0, neg_c);
    *s = select(s0, -s0, neg_s);
#endif
}

/* the work-item's node, row and first column, and its four points (in-plane px, py) */
#define SAMPLES_OF_WORK_ITEM                                                                          \
    const int g = get_global_id(0);                                                                   \
    const int nb = (n_xi + 3) / 4, per = n_rho * nb;                                                  \
    if (g >= NS)                                                                                      \
        return;                                                                                       \
    const int nd = g / per, i = (g - nd * per) / nb, j0 = 4 * (g - nd * per - i * nb);               \
    __global const double *P = nodes + NODE * nd;                                                     \
    const double rho = P[7] + i * d_rho;                                                              \
    const dv xi = P[8] + (dv)((double)j0, (double)(j0 + 1), (double)(j0 + 2), (double)(j0 + 3)) * d_xi; \
    const dv e_ = 2.0 * rho * P[3] + rho * rho - xi * xi;                                             \
    const dv alpha = e_ / (sqrt(P[4] * P[4] + e_) + P[4]);                                            \
    const dv px = alpha * P[5] - xi * P[6], py = alpha * P[6] + xi * P[5];

#define STORE_LANE(l)                                                                                  \
    if (j0 + l < n_xi)                                                                                 \
        out[stored(nd, i, j0 + l, n_rho, n_xi)] = (real2)(acc_re.s##l, acc_im.s##l);
#define STORE_LANES STORE_LANE(0) STORE_LANE(1) STORE_LANE(2) STORE_LANE(3)

/* Leaves: sample (node, i, j) = sum over the node's observed pulses p (first[node] ..
 * first[node + 1] of the sensor rows) of Q_p(dR_p) exp(j 2 pi k2c (dR_p - rho)), with
 * dR_p = |p - s_p| - |s_p| = (r^2 + x^2 - 2(s_r r + s_x x)) / (|p - s_p| + |s_p|) from the pulse's
 * sensor position (sens rows s_r, s_x, s_z, |s|: -R^T l in the plane's basis). Q (NP, K + 3)
 * real2: each pulse's K-periodic profile extended by one sample before and two after (entry e is
 * sample e - 1 mod K); kdk = K dk.
 * NS: work-items, nodes * n_rho * ceil(n_xi / 4). */
__kernel void ffbp_leaves(__global const real2 *Q, __global const double *sens, __global const int *first,
                          const int K, const double kdk, const double k2c, __global const double *nodes,
                          const int n_rho, const int n_xi, const double d_rho, const double d_xi,
                          const int NS, __global real2 *out)
{
    SAMPLES_OF_WORK_ITEM
    const double inv_k = 1.0 / K;
    rv acc_re = (rv)(0), acc_im = (rv)(0);
    const dv pp = px * px + py * py;
    for (int n = first[nd]; n < first[nd + 1]; ++n) {
        __global const double *S = sens + 4 * n;
        const dv er = px - S[0], ex = py - S[1];
        const dv dr = (pp - 2.0 * (S[0] * px + S[1] * py)) / (sqrt(er * er + ex * ex + S[2] * S[2]) + S[3]);
        dv u = dr * kdk;
        u -= K * floor(u * inv_k); /* periodic: u in [0, K] */
        const dv fu = fmin(floor(u), (dv)(K - 1));
        const int4 ib = convert_int4(fu);
        const rv t = TO_RV(u - fu);
        const rv tm = t - 1, tp = t + 1, t2 = t - 2;
        const rv w0 = -t * tm * t2 / 6, w1 = tp * tm * t2 / 2, w2 = -tp * t * t2 / 2, w3 = tp * t * tm / 6;
        /* the taps ib - 1 .. ib + 2 are entries ib .. ib + 3 of the extended row */
        __global const real *row = (__global const real *)(Q + (size_t)n * (K + 3));
        rv v_re, v_im;
#define TAP_LANE(l)                                                                                    \
    {                                                                                                  \
        const REALN(8) q = LOAD8(row + 2 * ib.s##l);                                                   \
        v_re.s##l = q.s0 * w0.s##l + q.s2 * w1.s##l + q.s4 * w2.s##l + q.s6 * w3.s##l;                 \
        v_im.s##l = q.s1 * w0.s##l + q.s3 * w1.s##l + q.s5 * w2.s##l + q.s7 * w3.s##l;                 \
    }
        TAP_LANE(0) TAP_LANE(1) TAP_LANE(2) TAP_LANE(3)
#undef TAP_LANE
        rv c, sn;
        phasor4(k2c * (dr - rho), &c, &sn);
        acc_re += v_re * c - v_im * sn;
        acc_im += v_re * sn + v_im * c;
    }
    STORE_LANES
}

/* The four points' child values: child block cb of frame C interpolated at (px, py), times
 * exp(j 2 pi k2c (rho_c - ref)), added to (acc_re, acc_im) */
inline void add_child(__global const real2 *cb, __global const double *C, const int cn_rho, const int cn_xi,
                      const double cd_rho, const double cd_xi, __global const real *tab, __global const real *tab2,
                      const dv px, const dv py, const double k2c, const double ref, rv *acc_re, rv *acc_im)
{
    const dv er = px - C[0], ex = py - C[1];
    const dv dist = sqrt(er * er + ex * ex + C[2] * C[2]);
    const dv rc = (px * px + py * py - 2.0 * (C[0] * px + C[1] * py)) / (dist + C[3]);
    const dv u = (rc - C[7]) / cd_rho, v = (C[5] * py - C[6] * px - C[8]) / cd_xi;
    rv v_re, v_im;
#define INTERP_LANE(l)                                                                                 \
    {                                                                                                  \
        const real2 w = interp(cb, cn_rho, cn_xi, tab, tab2, u.s##l, v.s##l);                          \
        v_re.s##l = w.x;                                                                               \
        v_im.s##l = w.y;                                                                               \
    }
    INTERP_LANE(0) INTERP_LANE(1) INTERP_LANE(2) INTERP_LANE(3)
#undef INTERP_LANE
    rv c, sn;
    phasor4(k2c * (rc - ref), &c, &sn);
    *acc_re += v_re * c - v_im * sn;
    *acc_im += v_re * sn + v_im * c;
}

/* Merges: parent sample (node, i, j) at its point p = sum over the children 2 node, 2 node + 1 of
 * child(rho_c(p), xi_c(p)) exp(j 2 pi k2c (rho_c(p) - rho)). NS as for the leaves. */
__kernel void ffbp_merge(__global const real2 *child, __global const double *cnodes, const int cn_rho,
                         const int cn_xi, const double cd_rho, const double cd_xi, __global const double *nodes,
                         const int n_rho, const int n_xi, const double d_rho, const double d_xi, const double k2c,
                         __global const real *tab, __global const real *tab2, const int NS, __global real2 *out)
{
    SAMPLES_OF_WORK_ITEM
    rv acc_re = (rv)(0), acc_im = (rv)(0);
    for (int c = 2 * nd; c < 2 * nd + 2; ++c)
        add_child(child + (size_t)c * (cn_rho + TAPS) * (cn_xi + TAPS), cnodes + NODE * c, cn_rho, cn_xi, cd_rho,
                  cd_xi, tab, tab2, px, py, k2c, rho, &acc_re, &acc_im);
    STORE_LANES
}

/* Output: pixel (i, j) at (rax[i], xax[j]) = scale * sum over the NN last sub-images of
 * sub(rho(p), xi(p)) exp(j 2 pi k2c rho(p)); four pixels of a row per work-item, NS work-items
 * (NR * ceil(NC / 4)); out (NR NC) double2, row-major. */
__kernel void ffbp_output(__global const real2 *sub, __global const double *nodes, const int NN, const int n_rho,
                          const int n_xi, const double d_rho, const double d_xi, __global const real *tab,
                          __global const real *tab2, __global const double *rax, __global const double *xax,
                          const int NR, const int NC, const double k2c, const double scale, const int NS,
                          __global double2 *out)
{
    const int g = get_global_id(0);
    if (g >= NS)
        return;
    const int nb = (NC + 3) / 4, i = g / nb, j0 = 4 * (g - i * nb);
    const dv px = (dv)(rax[i]);
    const dv py = (dv)(xax[j0], xax[min(j0 + 1, NC - 1)], xax[min(j0 + 2, NC - 1)], xax[min(j0 + 3, NC - 1)]);
    rv acc_re = (rv)(0), acc_im = (rv)(0);
    for (int c = 0; c < NN; ++c)
        add_child(sub + (size_t)c * (n_rho + TAPS) * (n_xi + TAPS), nodes + NODE * c, n_rho, n_xi, d_rho, d_xi, tab,
                  tab2, px, py, k2c, 0.0, &acc_re, &acc_im);
    const dv re = scale * TO_DV(acc_re), im = scale * TO_DV(acc_im);
    out[(size_t)i * NC + j0] = (double2)(re.s0, im.s0);
    if (j0 + 1 < NC)
        out[(size_t)i * NC + j0 + 1] = (double2)(re.s1, im.s1);
    if (j0 + 2 < NC)
        out[(size_t)i * NC + j0 + 2] = (double2)(re.s2, im.s2);
    if (j0 + 3 < NC)
        out[(size_t)i * NC + j0 + 3] = (double2)(re.s3, im.s3);
}
