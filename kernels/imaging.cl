/* Fused elementwise kernels of the sparse imaging solvers (ADMM, adaptive ADMM, FISTA, OMP).
 *
 * Defines expected (set by clisar/imaging/problem.py):
 *   REAL_DOUBLE  1: complex128 buffers (interleaved double pairs); 0: complex64 (float pairs).
 *   WG           work-group size, a power of two; partial sums are reduced per work-group.
 *
 * Complex buffers are interleaved (re, im). Each kernel is one pass over memory: it reads and
 * writes every buffer it touches once and returns the reductions the solver's stopping rule
 * needs as NSUM partial sums per work-group (partial[group * NSUM + k]), added on the host in
 * double, so the solver loop reads back only a few hundred bytes per iteration.
 *
 * Work split (runtime arguments, so one build serves CPU and GPU layouts): elements are taken
 * four at a time ("quads": one 8-wide vector load of interleaved pairs, split with .even/.odd);
 * work-item g handles the quads q = g*qa, g*qa + qs, ... while q < min(nq, g*qa + ql).
 *   CPU: qa = ql = chunk, qs = 1 (each work-item streams one contiguous chunk);
 *   GPU: qa = 1, ql = nq, qs = global size (neighbouring work-items touch neighbouring quads).
 * The n - 4*nq trailing elements are handled by work-item 0 with the scalar twin of each body.
 * Sums are accumulated in blocks of SUM_BLOCK quads and the blocks added, which keeps float32
 * sums of 2048^2 elements at ~1e-6 relative error instead of ~1e-4.
 * Never build with relaxed math options: the soft threshold relies on IEEE division and sqrt.
 */
#ifndef REAL_DOUBLE
#error "REAL_DOUBLE must be defined (0 or 1)"
#endif
#ifndef WG
#error "WG (work-group size, a power of two) must be defined"
#endif
#if (WG & (WG - 1)) != 0
#error "WG must be a power of two"
#endif

#if REAL_DOUBLE
#pragma OPENCL EXTENSION cl_khr_fp64 : enable
typedef double real;
typedef double4 real4;
typedef double8 real8;
#define CONVERT_REAL4 convert_double4
#else
typedef float real;
typedef float4 real4;
typedef float8 real8;
#define CONVERT_REAL4 convert_float4
#endif

#define NSUM 8
#define SUM_BLOCK 64

inline real8 interleave(real4 re, real4 im)
{
    return (real8)(re.s0, im.s0, re.s1, im.s1, re.s2, im.s2, re.s3, im.s3);
}

inline real hsum(real4 v) { return (v.s0 + v.s1) + (v.s2 + v.s3); }

/* Factor f of the complex soft threshold soft(v, t) = f * v: 1 - t/|v| where |v| > t, else 0.
 * t >= 0, so |v| > t implies |v| > 0 and t/|v| < 1: no division by zero reaches the result
 * (a lane with |v| = 0 computes t/0 but select() discards it). */
inline real4 soft_factor4(real4 mag, real t)
{
    return select((real4)(0), (real4)(1) - (real4)(t) / mag, isgreater(mag, (real4)(t)));
}
inline real soft_factor1(real mag, real t)
{
    return mag > t ? (real)1 - t / mag : (real)0;
}

/* Reduce NSUM private sums over the work-group; work-item 0 stores the group's sums. */
inline void store_group_sums(const real *s, __local real *scratch, __global real *partial)
{
    const int lid = get_local_id(0);
#if WG > 1
    for (int k = 0; k < NSUM; ++k)
        scratch[k * WG + lid] = s[k];
    barrier(CLK_LOCAL_MEM_FENCE);
    for (int w = WG / 2; w > 0; w >>= 1) {
        if (lid < w)
            for (int k = 0; k < NSUM; ++k)
                scratch[k * WG + lid] += scratch[k * WG + lid + w];
        barrier(CLK_LOCAL_MEM_FENCE);
    }
    if (lid == 0)
        for (int k = 0; k < NSUM; ++k)
            partial[get_group_id(0) * NSUM + k] = scratch[k * WG];
#else
    (void)scratch;
    for (int k = 0; k < NSUM; ++k)
        partial[get_group_id(0) * NSUM + k] = s[k];
#endif
}

/* Loop skeleton shared by every kernel: BODY4(q) handles quad q and adds into the real4 block
 * accumulators b[]; BODY1(i) handles element i and adds into the real accumulators s[]. */
#define FOR_QUADS(BODY4)                                                                     \
    {                                                                                        \
        const int g = get_global_id(0);                                                      \
        const int q0 = g * qa;                                                               \
        const int qend = min(nq, q0 + ql);                                                   \
        int q = q0;                                                                          \
        while (q < qend) {                                                                   \
            real4 b[NSUM];                                                                   \
            for (int k = 0; k < NSUM; ++k)                                                   \
                b[k] = (real4)(0);                                                           \
            for (int blk = 0; blk < SUM_BLOCK && q < qend; ++blk, q += qs) {                 \
                BODY4(q)                                                                     \
            }                                                                                \
            for (int k = 0; k < NSUM; ++k)                                                   \
                s[k] += hsum(b[k]);                                                          \
        }                                                                                    \
    }
#define FOR_TAIL(BODY1)                                                                      \
    if (get_global_id(0) == 0) {                                                             \
        for (int i = 4 * nq; i < n; ++i) {                                                   \
            BODY1(i)                                                                         \
        }                                                                                    \
    }

/* ------------------------------------------------------------------------------------------
 * Fourier-domain update, W <- D ? a*Y + b*W : e*W   (D = 1 on observed samples, else 0)
 *   ADMM x-update numerator/denominator: a = 1/(1+rho), b = rho/(1+rho), e = 1;
 *   FISTA / projection onto the data:     a = 1, b = 0, e = 1;
 *   OMP residual D (Y - W):               a = 1, b = -1, e = 0.
 * sum 0: sum_D |W_in - Y|^2 (data misfit of the input spectrum).
 * ---------------------------------------------------------------------------------------- */
#define FOURIER4(q)                                                                          \
    real8 w = vload8(q, W);                                                                  \
    real8 y = vload8(q, Y);                                                                  \
    real4 d = CONVERT_REAL4(vload4(q, D));                                                   \
    real4 dr = w.even - y.even, di = w.odd - y.odd;                                          \
    b[0] += d * (dr * dr + di * di);                                                         \
    real4 orr = d * (a * y.even + bw * w.even) + ((real4)(1) - d) * (e * w.even);            \
    real4 oi = d * (a * y.odd + bw * w.odd) + ((real4)(1) - d) * (e * w.odd);                \
    vstore8(interleave(orr, oi), q, W);
#define FOURIER1(i)                                                                          \
    {                                                                                        \
        real wr = W[2 * i], wi = W[2 * i + 1], yr = Y[2 * i], yi = Y[2 * i + 1];             \
        real d = (real)D[i];                                                                 \
        real dr = wr - yr, di = wi - yi;                                                     \
        s[0] += d * (dr * dr + di * di);                                                     \
        W[2 * i] = d * (a * yr + bw * wr) + ((real)1 - d) * (e * wr);                         \
        W[2 * i + 1] = d * (a * yi + bw * wi) + ((real)1 - d) * (e * wi);                     \
    }

__kernel __attribute__((reqd_work_group_size(WG, 1, 1)))
void fourier_update(__global real *W, __global const real *Y, __global const uchar *D,
                    const real a, const real bw, const real e,
                    const int n, const int nq, const int qa, const int ql, const int qs,
                    __global real *partial)
{
    __local real scratch[NSUM * WG];
    real s[NSUM];
    for (int k = 0; k < NSUM; ++k)
        s[k] = 0;
    FOR_QUADS(FOURIER4)
    FOR_TAIL(FOURIER1)
    store_group_sums(s, scratch, partial);
}

/* ------------------------------------------------------------------------------------------
 * ADMM z- and u-updates, fused with forming the next x-update's input:
 *   V = X + U,  Z' = soft(V, t),  U' = V - Z',  W = Z' - U'      (W holds X on input)
 * sums: 0 |X - Z'|^2 (primal), 1 |Z' - Z|^2 (dual / rho), 2 |X|^2, 3 |Z'|^2, 4 |U'|^2,
 *       5 sum |X| (l1 for the objective), 6 |Z' - T|^2 if has_truth, 7 sum |Z'|.
 * ---------------------------------------------------------------------------------------- */
#define SHRINK4(q)                                                                           \
    real8 x = vload8(q, W);                                                                  \
    real8 z0 = vload8(q, Z);                                                                 \
    real8 u0 = vload8(q, U);                                                                 \
    real4 vr = x.even + u0.even, vi = x.odd + u0.odd;                                        \
    real4 f = soft_factor4(sqrt(vr * vr + vi * vi), t);                                      \
    real4 zr = f * vr, zi = f * vi;                                                          \
    real4 ur = vr - zr, ui = vi - zi;                                                        \
    real4 pr = x.even - zr, pi = x.odd - zi;                                                 \
    real4 cr = zr - z0.even, ci = zi - z0.odd;                                               \
    real4 x2 = x.even * x.even + x.odd * x.odd;                                              \
    real4 z2 = zr * zr + zi * zi;                                                            \
    b[0] += pr * pr + pi * pi;                                                               \
    b[1] += cr * cr + ci * ci;                                                               \
    b[2] += x2;                                                                              \
    b[3] += z2;                                                                              \
    b[4] += ur * ur + ui * ui;                                                               \
    b[5] += sqrt(x2);                                                                        \
    b[7] += sqrt(z2);                                                                        \
    if (has_truth) {                                                                         \
        real8 tt = vload8(q, T);                                                             \
        real4 er = zr - tt.even, ei = zi - tt.odd;                                           \
        b[6] += er * er + ei * ei;                                                           \
    }                                                                                        \
    vstore8(interleave(zr, zi), q, Z);                                                       \
    vstore8(interleave(ur, ui), q, U);                                                       \
    vstore8(interleave(zr - ur, zi - ui), q, W);
#define SHRINK1(i)                                                                           \
    {                                                                                        \
        real xr = W[2 * i], xi = W[2 * i + 1];                                               \
        real vr = xr + U[2 * i], vi = xi + U[2 * i + 1];                                     \
        real f = soft_factor1(sqrt(vr * vr + vi * vi), t);                                   \
        real zr = f * vr, zi = f * vi;                                                       \
        real ur = vr - zr, ui = vi - zi;                                                     \
        real pr = xr - zr, pi = xi - zi;                                                     \
        real cr = zr - Z[2 * i], ci = zi - Z[2 * i + 1];                                     \
        real x2 = xr * xr + xi * xi, z2 = zr * zr + zi * zi;                                 \
        s[0] += pr * pr + pi * pi;                                                           \
        s[1] += cr * cr + ci * ci;                                                           \
        s[2] += x2;                                                                          \
        s[3] += z2;                                                                          \
        s[4] += ur * ur + ui * ui;                                                           \
        s[5] += sqrt(x2);                                                                    \
        s[7] += sqrt(z2);                                                                    \
        if (has_truth) {                                                                     \
            real er = zr - T[2 * i], ei = zi - T[2 * i + 1];                                 \
            s[6] += er * er + ei * ei;                                                       \
        }                                                                                    \
        Z[2 * i] = zr;                                                                       \
        Z[2 * i + 1] = zi;                                                                   \
        U[2 * i] = ur;                                                                       \
        U[2 * i + 1] = ui;                                                                   \
        W[2 * i] = zr - ur;                                                                  \
        W[2 * i + 1] = zi - ui;                                                              \
    }

__kernel __attribute__((reqd_work_group_size(WG, 1, 1)))
void admm_shrink(__global real *W, __global real *Z, __global real *U, __global const real *T,
                 const real t, const int has_truth,
                 const int n, const int nq, const int qa, const int ql, const int qs,
                 __global real *partial)
{
    __local real scratch[NSUM * WG];
    real s[NSUM];
    for (int k = 0; k < NSUM; ++k)
        s[k] = 0;
    FOR_QUADS(SHRINK4)
    FOR_TAIL(SHRINK1)
    store_group_sums(s, scratch, partial);
}

/* ------------------------------------------------------------------------------------------
 * Penalty change rho -> rho/kappa: the scaled dual becomes kappa*U and the next x-update's
 * input W = Z - U becomes Z - kappa*U = W + (1 - kappa)*U. Runs only on iterations where the
 * adaptive rule changes rho.
 * ---------------------------------------------------------------------------------------- */
__kernel void admm_rescale(__global real *W, __global real *U, const real kappa, const int n2)
{
    const int i = get_global_id(0);
    if (i < n2) {
        real u = U[i];
        W[i] += ((real)1 - kappa) * u;
        U[i] = kappa * u;
    }
}

/* ------------------------------------------------------------------------------------------
 * FISTA step after the gradient step G = V - A^H (A V - y) (held in W):
 *   X' = soft(G, t),  V' = X' + beta (X' - X)   (X' into X, V' into W)
 * sums: 0 |X' - X|^2, 1 |X'|^2, 2 |X|^2, 3 sum |V'|, 4 |X' - T|^2 if has_truth, 5 sum |X'|.
 * ---------------------------------------------------------------------------------------- */
#define FISTA4(q)                                                                            \
    real8 gg = vload8(q, W);                                                                 \
    real8 xo = vload8(q, X);                                                                 \
    real4 f = soft_factor4(sqrt(gg.even * gg.even + gg.odd * gg.odd), t);                    \
    real4 xr = f * gg.even, xi = f * gg.odd;                                                 \
    real4 dr = xr - xo.even, di = xi - xo.odd;                                               \
    real4 vr = xr + beta * dr, vi = xi + beta * di;                                          \
    real4 x2 = xr * xr + xi * xi;                                                            \
    b[0] += dr * dr + di * di;                                                               \
    b[1] += x2;                                                                              \
    b[2] += xo.even * xo.even + xo.odd * xo.odd;                                             \
    b[3] += sqrt(vr * vr + vi * vi);                                                         \
    b[5] += sqrt(x2);                                                                        \
    if (has_truth) {                                                                         \
        real8 tt = vload8(q, T);                                                             \
        real4 er = xr - tt.even, ei = xi - tt.odd;                                           \
        b[4] += er * er + ei * ei;                                                           \
    }                                                                                        \
    vstore8(interleave(xr, xi), q, X);                                                       \
    vstore8(interleave(vr, vi), q, W);
#define FISTA1(i)                                                                            \
    {                                                                                        \
        real gr = W[2 * i], gi = W[2 * i + 1];                                               \
        real f = soft_factor1(sqrt(gr * gr + gi * gi), t);                                   \
        real xr = f * gr, xi = f * gi;                                                       \
        real dr = xr - X[2 * i], di = xi - X[2 * i + 1];                                     \
        real vr = xr + beta * dr, vi = xi + beta * di;                                       \
        real x2 = xr * xr + xi * xi;                                                         \
        s[0] += dr * dr + di * di;                                                           \
        s[1] += x2;                                                                          \
        s[2] += X[2 * i] * X[2 * i] + X[2 * i + 1] * X[2 * i + 1];                           \
        s[3] += sqrt(vr * vr + vi * vi);                                                     \
        s[5] += sqrt(x2);                                                                    \
        if (has_truth) {                                                                     \
            real er = xr - T[2 * i], ei = xi - T[2 * i + 1];                                 \
            s[4] += er * er + ei * ei;                                                       \
        }                                                                                    \
        X[2 * i] = xr;                                                                       \
        X[2 * i + 1] = xi;                                                                   \
        W[2 * i] = vr;                                                                       \
        W[2 * i + 1] = vi;                                                                   \
    }

__kernel __attribute__((reqd_work_group_size(WG, 1, 1)))
void fista_shrink(__global real *W, __global real *X, __global const real *T,
                  const real t, const real beta, const int has_truth,
                  const int n, const int nq, const int qa, const int ql, const int qs,
                  __global real *partial)
{
    __local real scratch[NSUM * WG];
    real s[NSUM];
    for (int k = 0; k < NSUM; ++k)
        s[k] = 0;
    FOR_QUADS(FISTA4)
    FOR_TAIL(FISTA1)
    store_group_sums(s, scratch, partial);
}

/* ------------------------------------------------------------------------------------------
 * OMP atom selection: the largest |C|^2 of the correlation image C (held in W) and its first
 * index, per work-group; W is cleared to zero in the same pass so the sparse image can be
 * scattered into it next. Ties go to the lowest index (as numpy.argmax).
 * ---------------------------------------------------------------------------------------- */
__kernel __attribute__((reqd_work_group_size(WG, 1, 1)))
void omp_argmax_clear(__global real *W, const int n, const int nq, const int qa, const int ql, const int qs,
                      __global real *best_val, __global int *best_idx)
{
    __local real lval[WG];
    __local int lidx[WG];
    const int g = get_global_id(0);
    const int q0 = g * qa;
    const int qend = min(nq, q0 + ql);
    real bv = -1;
    int bi = -1;
    for (int q = q0; q < qend; q += qs) {
        real8 c = vload8(q, W);
        real4 m2 = c.even * c.even + c.odd * c.odd;
        /* strict > keeps the first of equal values within a work-item's increasing indices */
        if (m2.s0 > bv) { bv = m2.s0; bi = 4 * q; }
        if (m2.s1 > bv) { bv = m2.s1; bi = 4 * q + 1; }
        if (m2.s2 > bv) { bv = m2.s2; bi = 4 * q + 2; }
        if (m2.s3 > bv) { bv = m2.s3; bi = 4 * q + 3; }
        vstore8((real8)(0), q, W);
    }
    if (g == 0) {
        for (int i = 4 * nq; i < n; ++i) {
            real m2 = W[2 * i] * W[2 * i] + W[2 * i + 1] * W[2 * i + 1];
            if (m2 > bv) { bv = m2; bi = i; }
            W[2 * i] = 0;
            W[2 * i + 1] = 0;
        }
    }
    const int lid = get_local_id(0);
    lval[lid] = bv;
    lidx[lid] = bi;
    barrier(CLK_LOCAL_MEM_FENCE);
    for (int w = WG / 2; w > 0; w >>= 1) {
        if (lid < w) {
            real ov = lval[lid + w];
            int oi = lidx[lid + w];
            if (ov > lval[lid] || (ov == lval[lid] && oi >= 0 && (lidx[lid] < 0 || oi < lidx[lid]))) {
                lval[lid] = ov;
                lidx[lid] = oi;
            }
        }
        barrier(CLK_LOCAL_MEM_FENCE);
    }
    if (lid == 0) {
        best_val[get_group_id(0)] = lval[0];
        best_idx[get_group_id(0)] = lidx[0];
    }
}

/* W[idx[k]] = vals[k] for the s atoms of the current support (W was cleared). */
__kernel void omp_scatter(__global real *W, __global const int *idx, __global const real *vals, const int s)
{
    const int k = get_global_id(0);
    if (k < s) {
        const int i = idx[k];
        W[2 * i] = vals[2 * k];
        W[2 * i + 1] = vals[2 * k + 1];
    }
}
