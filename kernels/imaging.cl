/* Fused elementwise kernels of the sparse imaging solvers (ADMM, adaptive ADMM, robust-loss
 * ADMM, FISTA, OMP, sparse Bayesian learning).
 *
 * Defines expected (set by clisar/imaging/problem.py):
 *   REAL_DOUBLE  1: complex128 buffers (interleaved double pairs); 0: complex64 (float pairs).
 *   WG           work-group size, a power of two; partial sums are reduced per work-group.
 *   VL           lanes per vector load or store, 4 or 8 (the device's native width in `real`).
 *
 * Complex buffers are interleaved (re, im). Each kernel is one pass over memory: it reads and
 * writes every buffer it touches once and returns the reductions the solver's stopping rule
 * needs as NSUM partial sums per work-group (partial[group * NSUM + k]), added on the host in
 * double, so the solver loop reads back only a few hundred bytes per iteration.
 *
 * Work split (runtime arguments, so one build serves CPU and GPU layouts): elements are taken
 * four at a time ("quads": one 8-wide load of interleaved pairs, split with .even/.odd);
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
#if !defined(VL) || (VL != 4 && VL != 8)
#error "VL (lanes per vector load, 4 or 8) must be defined"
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

/* Quad q of an interleaved buffer p as one real8, and its store from (re, im) parts: VL lanes
 * per load and store, the device's native vector width (AVX2: 8 floats but 4 doubles), so no
 * call takes or returns a vector wider than its registers. */
#if VL == 8
#define LOAD8(q, p) vload8(q, p)
#define STORE_RI(re, im, q, p) vstore8(interleave(re, im), q, p)
#else
#define LOAD8(q, p) ((real8)(vload4(2 * (q), p), vload4(2 * (q) + 1, p)))
#define STORE_RI(re, im, q, p)                                                               \
    do {                                                                                     \
        real4 re_ = (re), im_ = (im);                                                        \
        vstore4((real4)(re_.s0, im_.s0, re_.s1, im_.s1), 2 * (q), p);                        \
        vstore4((real4)(re_.s2, im_.s2, re_.s3, im_.s3), 2 * (q) + 1, p);                    \
    } while (0)
#endif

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

/* The body of every reducing kernel: private sums, the quad loop, the scalar tail, then the
 * work-group's NSUM partial sums (the kernel takes n, nq, qa, ql, qs and partial). */
#define REDUCING_PASS(BODY4, BODY1)                                                          \
    __local real scratch[NSUM * WG];                                                         \
    real s[NSUM];                                                                            \
    for (int k = 0; k < NSUM; ++k)                                                           \
        s[k] = 0;                                                                            \
    FOR_QUADS(BODY4)                                                                         \
    FOR_TAIL(BODY1)                                                                          \
    store_group_sums(s, scratch, partial);

/* ------------------------------------------------------------------------------------------
 * Fourier-domain update, W <- D ? a*Y + b*W : e*W   (D = 1 on observed samples, else 0)
 *   ADMM x-update numerator/denominator: a = 1/(1+rho), b = rho/(1+rho), e = 1;
 *   FISTA / projection onto the data:     a = 1, b = 0, e = 1;
 *   OMP residual D (Y - W):               a = 1, b = -1, e = 0.
 * sum 0: sum_D |W_in - Y|^2 (data misfit of the input spectrum).
 * ---------------------------------------------------------------------------------------- */
#define FOURIER4(q)                                                                          \
    real8 w = LOAD8(q, W);                                                                   \
    real8 y = LOAD8(q, Y);                                                                   \
    real4 d = CONVERT_REAL4(vload4(q, D));                                                   \
    real4 dr = w.even - y.even, di = w.odd - y.odd;                                          \
    b[0] += d * (dr * dr + di * di);                                                         \
    real4 orr = d * (a * y.even + bw * w.even) + ((real4)(1) - d) * (e * w.even);            \
    real4 oi = d * (a * y.odd + bw * w.odd) + ((real4)(1) - d) * (e * w.odd);                \
    STORE_RI(orr, oi, q, W);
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
    REDUCING_PASS(FOURIER4, FOURIER1)
}

/* ------------------------------------------------------------------------------------------
 * ADMM z- and u-updates with over-relaxation alpha (1: plain ADMM), fused with forming the next
 * x-update's input:
 *   H = alpha X + (1 - alpha) Z,  V = H + U,  Z' = soft(V, t),  U' = V - Z',  W = Z' - U'
 * (W holds X on input; the primal residual is X - Z', unrelaxed).
 * sums: 0 |X - Z'|^2 (primal), 1 |Z' - Z|^2 (dual / rho), 2 |X|^2, 3 |Z'|^2, 4 |U'|^2,
 *       5 sum |X| (l1 for the objective), 6 |Z' - T|^2 if has_truth, 7 the number of Z' != 0.
 * ---------------------------------------------------------------------------------------- */
#define SHRINK4(q)                                                                           \
    real8 x = LOAD8(q, W);                                                                   \
    real8 z0 = LOAD8(q, Z);                                                                  \
    real8 u0 = LOAD8(q, U);                                                                  \
    real4 vr = alpha * x.even + ((real)1 - alpha) * z0.even + u0.even;                       \
    real4 vi = alpha * x.odd + ((real)1 - alpha) * z0.odd + u0.odd;                          \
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
    b[7] += select((real4)(0), (real4)(1), isgreater(f, (real4)(0)));                        \
    if (has_truth) {                                                                         \
        real8 tt = LOAD8(q, T);                                                              \
        real4 er = zr - tt.even, ei = zi - tt.odd;                                           \
        b[6] += er * er + ei * ei;                                                           \
    }                                                                                        \
    STORE_RI(zr, zi, q, Z);                                                                  \
    STORE_RI(ur, ui, q, U);                                                                  \
    STORE_RI(zr - ur, zi - ui, q, W);
#define SHRINK1(i)                                                                           \
    {                                                                                        \
        real xr = W[2 * i], xi = W[2 * i + 1];                                               \
        real vr = alpha * xr + ((real)1 - alpha) * Z[2 * i] + U[2 * i];                      \
        real vi = alpha * xi + ((real)1 - alpha) * Z[2 * i + 1] + U[2 * i + 1];              \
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
        s[7] += f > 0 ? (real)1 : (real)0;                                                   \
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
                 const real t, const real alpha, const int has_truth,
                 const int n, const int nq, const int qa, const int ql, const int qs,
                 __global real *partial)
{
    REDUCING_PASS(SHRINK4, SHRINK1)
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

/* U <- kappa * U (the data-block dual of the robust ADMM when rho changes). */
__kernel void scale_buffer(__global real *U, const real kappa, const int n2)
{
    const int i = get_global_id(0);
    if (i < n2)
        U[i] *= kappa;
}

/* ------------------------------------------------------------------------------------------
 * Robust-loss ADMM, the x-update and the data block on the spectrum (D = 1 on observed samples).
 * Splits R = P.F(X) - Y (data residual) and Z = X, scaled duals U1 (spectrum) and U2 (image):
 *   FX  = (D (R + Y - U1) + W) / (D + 1)          W holds F(Z - U2) on input, FX on output
 *   H   = alpha FX + (1 - alpha) (R + Y)           over-relaxation (observed samples)
 *   V   = H - Y + U1,  R' = prox(V),  U1' = V - R'
 * prox(v) = f(|v|) v with f = p3 where |v| <= p2, else 1 - p1/|v| (and 0 if that is negative):
 *   LAD (|r|):         p1 = p2 = 1/rho, p3 = 0              (the soft threshold at 1/rho)
 *   Huber (delta):     p1 = delta/rho, p2 = delta (1 + rho)/rho, p3 = rho/(1 + rho)
 * Unobserved samples keep R = U1 = 0 and FX = W.
 * sums: 0 |FX - Y - R'|^2 (primal, data block), 1 |R' - R|^2 (dual / rho, data block),
 *       2 |FX|^2 observed, 3 |R'|^2, 4 |U1'|^2, 5 sum_obs loss(FX - Y) with loss(r) = |r| (hd < 0)
 *       or the Huber function of threshold hd, 6 |Y|^2 observed, 7 unused.
 * ---------------------------------------------------------------------------------------- */
inline real4 prox_factor4(real4 mag, real p1, real p2, real p3)
{
    real4 lin = select((real4)(0), (real4)(1) - (real4)(p1) / mag, isgreater(mag, (real4)(p1)));
    return select(lin, (real4)(p3), islessequal(mag, (real4)(p2)));
}
inline real prox_factor1(real mag, real p1, real p2, real p3)
{
    if (mag <= p2)
        return p3;
    return mag > p1 ? (real)1 - p1 / mag : (real)0;
}
inline real4 loss4(real4 mag, real hd)
{
    if (hd < 0)
        return mag;
    return select((real4)(hd) * (mag - (real4)(0.5) * (real4)(hd)), (real4)(0.5) * mag * mag,
                  islessequal(mag, (real4)(hd)));
}
inline real loss1(real mag, real hd)
{
    if (hd < 0)
        return mag;
    return mag <= hd ? (real)0.5 * mag * mag : hd * (mag - (real)0.5 * hd);
}

#define ROBUST4(q)                                                                           \
    real8 w = LOAD8(q, W);                                                                   \
    real8 y = LOAD8(q, Y);                                                                   \
    real8 r0 = LOAD8(q, R);                                                                  \
    real8 u0 = LOAD8(q, U1);                                                                 \
    real4 d = CONVERT_REAL4(vload4(q, D));                                                   \
    real4 inv = (real4)(1) / ((real4)(1) + d);                                               \
    real4 fr = (d * (r0.even + y.even - u0.even) + w.even) * inv;                            \
    real4 fi = (d * (r0.odd + y.odd - u0.odd) + w.odd) * inv;                                \
    real4 vr = d * (alpha * fr + ((real)1 - alpha) * (r0.even + y.even) - y.even + u0.even); \
    real4 vi = d * (alpha * fi + ((real)1 - alpha) * (r0.odd + y.odd) - y.odd + u0.odd);     \
    real4 g = prox_factor4(sqrt(vr * vr + vi * vi), p1, p2, p3);                             \
    real4 rr = g * vr, ri = g * vi;                                                          \
    real4 ur = vr - rr, ui = vi - ri;                                                        \
    real4 er = d * (fr - y.even), ei = d * (fi - y.odd);                                     \
    real4 pr = er - rr, pi = ei - ri;                                                        \
    real4 cr = rr - r0.even, ci = ri - r0.odd;                                               \
    b[0] += pr * pr + pi * pi;                                                               \
    b[1] += cr * cr + ci * ci;                                                               \
    b[2] += d * (fr * fr + fi * fi);                                                         \
    b[3] += rr * rr + ri * ri;                                                               \
    b[4] += ur * ur + ui * ui;                                                               \
    b[5] += d * loss4(sqrt(er * er + ei * ei), hd);                                          \
    b[6] += d * (y.even * y.even + y.odd * y.odd);                                           \
    STORE_RI(fr, fi, q, W);                                                                  \
    STORE_RI(rr, ri, q, R);                                                                  \
    STORE_RI(ur, ui, q, U1);
#define ROBUST1(i)                                                                           \
    {                                                                                        \
        real d = (real)D[i];                                                                 \
        real yr = Y[2 * i], yi = Y[2 * i + 1];                                               \
        real r0r = R[2 * i], r0i = R[2 * i + 1];                                             \
        real u0r = U1[2 * i], u0i = U1[2 * i + 1];                                           \
        real inv = (real)1 / ((real)1 + d);                                                  \
        real fr = (d * (r0r + yr - u0r) + W[2 * i]) * inv;                                   \
        real fi = (d * (r0i + yi - u0i) + W[2 * i + 1]) * inv;                               \
        real vr = d * (alpha * fr + ((real)1 - alpha) * (r0r + yr) - yr + u0r);              \
        real vi = d * (alpha * fi + ((real)1 - alpha) * (r0i + yi) - yi + u0i);              \
        real g = prox_factor1(sqrt(vr * vr + vi * vi), p1, p2, p3);                          \
        real rr = g * vr, ri = g * vi;                                                       \
        real er = d * (fr - yr), ei = d * (fi - yi);                                         \
        s[0] += (er - rr) * (er - rr) + (ei - ri) * (ei - ri);                               \
        s[1] += (rr - r0r) * (rr - r0r) + (ri - r0i) * (ri - r0i);                           \
        s[2] += d * (fr * fr + fi * fi);                                                     \
        s[3] += rr * rr + ri * ri;                                                           \
        s[4] += (vr - rr) * (vr - rr) + (vi - ri) * (vi - ri);                               \
        s[5] += d * loss1(sqrt(er * er + ei * ei), hd);                                      \
        s[6] += d * (yr * yr + yi * yi);                                                     \
        W[2 * i] = fr;                                                                       \
        W[2 * i + 1] = fi;                                                                   \
        R[2 * i] = rr;                                                                       \
        R[2 * i + 1] = ri;                                                                   \
        U1[2 * i] = vr - rr;                                                                 \
        U1[2 * i + 1] = vi - ri;                                                             \
    }

__kernel __attribute__((reqd_work_group_size(WG, 1, 1)))
void robust_update(__global real *W, __global const real *Y, __global const uchar *D,
                   __global real *R, __global real *U1,
                   const real alpha, const real p1, const real p2, const real p3, const real hd,
                   const int n, const int nq, const int qa, const int ql, const int qs,
                   __global real *partial)
{
    REDUCING_PASS(ROBUST4, ROBUST1)
}

/* ------------------------------------------------------------------------------------------
 * Gradient step of FISTA with the Huber data term (step 1, since |A| = 1 and the Huber
 * function's second derivative is at most 1), on the spectrum W = F(V):
 *   W <- W - D psi(W - Y),  psi(r) = r min(1, hd/|r|)   (the clipped residual)
 * sum 0: sum_obs huber_hd(W_in - Y) (the data term at V).
 * ---------------------------------------------------------------------------------------- */
#define HUBER4(q)                                                                            \
    real8 w = LOAD8(q, W);                                                                   \
    real8 y = LOAD8(q, Y);                                                                   \
    real4 d = CONVERT_REAL4(vload4(q, D));                                                   \
    real4 er = w.even - y.even, ei = w.odd - y.odd;                                          \
    real4 mag = sqrt(er * er + ei * ei);                                                     \
    real4 c = d * select((real4)(1), (real4)(hd) / mag, isgreater(mag, (real4)(hd)));        \
    b[0] += d * loss4(mag, hd);                                                              \
    STORE_RI(w.even - c * er, w.odd - c * ei, q, W);
#define HUBER1(i)                                                                            \
    {                                                                                        \
        real d = (real)D[i];                                                                 \
        real er = W[2 * i] - Y[2 * i], ei = W[2 * i + 1] - Y[2 * i + 1];                     \
        real mag = sqrt(er * er + ei * ei);                                                  \
        real c = d * (mag > hd ? hd / mag : (real)1);                                        \
        s[0] += d * loss1(mag, hd);                                                          \
        W[2 * i] -= c * er;                                                                  \
        W[2 * i + 1] -= c * ei;                                                              \
    }

__kernel __attribute__((reqd_work_group_size(WG, 1, 1)))
void huber_gradient(__global real *W, __global const real *Y, __global const uchar *D, const real hd,
                    const int n, const int nq, const int qa, const int ql, const int qs,
                    __global real *partial)
{
    REDUCING_PASS(HUBER4, HUBER1)
}

/* ------------------------------------------------------------------------------------------
 * FISTA step after the gradient step G = V - A^H (A V - y) (held in W):
 *   X' = soft(G, t),  V' = X' + beta (X' - X)   (X' into X, V' into W)
 * sums: 0 |X' - X|^2, 1 |X'|^2, 2 |X|^2, 3 sum |V'|, 4 |X' - T|^2 if has_truth, 5 sum |X'|.
 * ---------------------------------------------------------------------------------------- */
#define FISTA4(q)                                                                            \
    real8 gg = LOAD8(q, W);                                                                  \
    real8 xo = LOAD8(q, X);                                                                  \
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
        real8 tt = LOAD8(q, T);                                                              \
        real4 er = xr - tt.even, ei = xi - tt.odd;                                           \
        b[4] += er * er + ei * ei;                                                           \
    }                                                                                        \
    STORE_RI(xr, xi, q, X);                                                                  \
    STORE_RI(vr, vi, q, W);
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
    REDUCING_PASS(FISTA4, FISTA1)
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
        real8 c = LOAD8(q, W);
        real4 m2 = c.even * c.even + c.odd * c.odd;
        /* strict > keeps the first of equal values within a work-item's increasing indices */
        if (m2.s0 > bv) { bv = m2.s0; bi = 4 * q; }
        if (m2.s1 > bv) { bv = m2.s1; bi = 4 * q + 1; }
        if (m2.s2 > bv) { bv = m2.s2; bi = 4 * q + 2; }
        if (m2.s3 > bv) { bv = m2.s3; bi = 4 * q + 3; }
        STORE_RI((real4)(0), (real4)(0), q, W);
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

/* W[idx[k]] = vals[k] for the s atoms of the current support (W was cleared). Launched with
 * one fixed global size whatever s (a grid-stride loop): a launch geometry that changed with
 * s would make PoCL compile a work-group function per support size. */
__kernel void omp_scatter(__global real *W, __global const int *idx, __global const real *vals, const int s)
{
    for (int k = get_global_id(0); k < s; k += get_global_size(0)) {
        const int i = idx[k];
        W[2 * i] = vals[2 * k];
        W[2 * i + 1] = vals[2 * k + 1];
    }
}

/* ------------------------------------------------------------------------------------------
 * Inverse-free sparse Bayesian learning (clisar/imaging/sbl.py), one pass after the gradient
 * step G = Z - A^H (A Z - y) (held in W; the Lipschitz constant of A^H A is 1), with Z the
 * previous posterior mean (held in X) and the per-pixel prior precisions Alpha (real, n):
 *   Sigma = 1 / (beta + Alpha),  M = beta Sigma G,  Alpha' = a1 / (|M|^2 + Sigma + hb)
 * (M into X and W, Alpha' into Alpha; a1 = a + 1 with a the Gamma hyperprior's shape, hb its
 * rate b, named hb since b[] are the block accumulators of FOR_QUADS).
 * sums: 0 |M - Z|^2, 1 |M|^2, 2 sum Sigma, 3 Re sum conj(M - Z) (Z - G) (the majorant's linear
 *       term, (M - Z)^H A^H (A Z - y)), 4 |M - T|^2 if has_truth, 5 sum log(|M|^2 + Sigma + hb),
 *       6 sum log Sigma, 7 unused.
 * ---------------------------------------------------------------------------------------- */
#define SBL4(q)                                                                              \
    real8 gg = LOAD8(q, W);                                                                  \
    real8 zo = LOAD8(q, X);                                                                  \
    real4 al = vload4(q, Alpha);                                                             \
    real4 sg = (real4)(1) / ((real4)(beta) + al);                                            \
    real4 mr = (beta * sg) * gg.even, mi = (beta * sg) * gg.odd;                             \
    real4 dr = mr - zo.even, di = mi - zo.odd;                                               \
    real4 m2 = mr * mr + mi * mi;                                                            \
    real4 den = m2 + sg + (real4)(hb);                                                       \
    b[0] += dr * dr + di * di;                                                               \
    b[1] += m2;                                                                              \
    b[2] += sg;                                                                              \
    b[3] += dr * (zo.even - gg.even) + di * (zo.odd - gg.odd);                               \
    b[5] += log(den);                                                                        \
    b[6] += log(sg);                                                                         \
    if (has_truth) {                                                                         \
        real8 tt = LOAD8(q, T);                                                              \
        real4 er = mr - tt.even, ei = mi - tt.odd;                                           \
        b[4] += er * er + ei * ei;                                                           \
    }                                                                                        \
    vstore4((real4)(a1) / den, q, Alpha);                                                    \
    STORE_RI(mr, mi, q, X);                                                                  \
    STORE_RI(mr, mi, q, W);
#define SBL1(i)                                                                              \
    {                                                                                        \
        real gr = W[2 * i], gi = W[2 * i + 1];                                               \
        real zr = X[2 * i], zi = X[2 * i + 1];                                               \
        real sg = (real)1 / (beta + Alpha[i]);                                               \
        real mr = (beta * sg) * gr, mi = (beta * sg) * gi;                                   \
        real dr = mr - zr, di = mi - zi;                                                     \
        real m2 = mr * mr + mi * mi;                                                         \
        real den = m2 + sg + hb;                                                              \
        s[0] += dr * dr + di * di;                                                           \
        s[1] += m2;                                                                          \
        s[2] += sg;                                                                          \
        s[3] += dr * (zr - gr) + di * (zi - gi);                                             \
        s[5] += log(den);                                                                    \
        s[6] += log(sg);                                                                     \
        if (has_truth) {                                                                     \
            real er = mr - T[2 * i], ei = mi - T[2 * i + 1];                                 \
            s[4] += er * er + ei * ei;                                                       \
        }                                                                                    \
        Alpha[i] = a1 / den;                                                                 \
        X[2 * i] = mr;                                                                       \
        X[2 * i + 1] = mi;                                                                   \
        W[2 * i] = mr;                                                                       \
        W[2 * i + 1] = mi;                                                                   \
    }

__kernel __attribute__((reqd_work_group_size(WG, 1, 1)))
void sbl_update(__global real *W, __global real *X, __global real *Alpha, __global const real *T,
                const real beta, const real a1, const real hb, const int has_truth,
                const int n, const int nq, const int qa, const int ql, const int qs,
                __global real *partial)
{
    REDUCING_PASS(SBL4, SBL1)
}

/* ==========================================================================================
 * Batched solves (clisar/imaging/batch.py): B problems of one grid side by side. Launched with
 * global size (gsize, B) and local size (WG, 1): problem p = get_global_id(1) works on offset
 * p*n of every grid buffer (the mask at p*dstride: 0 when one mask serves every problem), takes
 * its scalars from kp[p*NKP + ...] and writes its NSUM partial sums per work-group at
 * partial[(p*G + group)*NSUM] (G = get_num_groups(0)). The bodies are the single kernels'.
 *
 * A problem whose state[p*NSTATE + ST_ACTIVE] is 0 returns at once: converged problems stop
 * changing while the others continue. The control kernels (one work-item per problem) reduce
 * the partial sums in `acc` (double where the device has it, as the host does for a single
 * solve), record the history row, apply the stopping test and the penalty rule, and write the
 * next iteration's scalars: an iteration is launches only, and the host reads the small state
 * array back every few iterations.
 * ======================================================================================== */
#ifdef cl_khr_fp64
#pragma OPENCL EXTENSION cl_khr_fp64 : enable
typedef double acc;
#define ACC_NAN ((double)NAN)
#else
typedef float acc;
#define ACC_NAN NAN
#endif

#define NKP 12
#define KP_A 0      /* fourier_update: a (ADMM 1/(1+rho); FISTA 1) */
#define KP_B 1      /* fourier_update: bw (ADMM rho/(1+rho); FISTA 0) */
#define KP_T 2      /* soft threshold */
#define KP_ALPHA 3  /* over-relaxation */
#define KP_KAPPA 4  /* penalty change rho_old/rho_new (1: none) */
#define KP_P1 5     /* robust prox parameters p1, p2, p3, hd (see robust_update) */
#define KP_P2 6
#define KP_P3 7
#define KP_HD 8
#define KP_BETA 9   /* FISTA momentum */

#define NSTATE 4
#define ST_ACTIVE 0
#define ST_ITER 1
#define ST_CONVERGED 2

#define NCTL 32
#define C_RHO 0
#define C_LAM 1
#define C_TOL 2
#define C_FLOOR 3
#define C_SCALE 4
#define C_TNORM2 5
#define C_MU 6
#define C_TAU 7
#define C_RHO_MIN 8
#define C_RHO_MAX 9
#define C_ADAPTIVE 10
#define C_FREEZE 11
#define C_FLOOR_AT 12
#define C_EVERY 13
#define C_RELATIVE 14
#define C_NOBS 15
#define C_NALL 16
#define C_ALPHA 17
#define C_DELTA 18
#define C_LOSS_UNIT 19
#define C_PEN_UNIT 20
#define C_FT 21
#define C_VL1 22
#define C_MAXIT 23

#define NHIST 5     /* objective, primal, dual, penalty, nmse (the solver's units) */

#define BATCH_PROLOGUE                                                                       \
    const int p = get_global_id(1);                                                          \
    if (state[p * NSTATE + ST_ACTIVE] == 0)                                                  \
        return;                                                                              \
    const size_t off = 2 * (size_t)n * p;                                                    \
    partial += (size_t)p * get_num_groups(0) * NSUM;                                         \
    kp += p * NKP;

__kernel __attribute__((reqd_work_group_size(WG, 1, 1)))
void batch_fourier_update(__global real *W, __global const real *Y, __global const uchar *D, const int dstride,
                          __global const real *kp, __global const int *state,
                          const int n, const int nq, const int qa, const int ql, const int qs,
                          __global real *partial)
{
    BATCH_PROLOGUE
    W += off;
    Y += off;
    D += (size_t)dstride * p;
    const real a = kp[KP_A], bw = kp[KP_B], e = 1;
    REDUCING_PASS(FOURIER4, FOURIER1)
}

__kernel __attribute__((reqd_work_group_size(WG, 1, 1)))
void batch_admm_shrink(__global real *W, __global real *Z, __global real *U, __global const real *T,
                       const int has_truth, __global const real *kp, __global const int *state,
                       const int n, const int nq, const int qa, const int ql, const int qs,
                       __global real *partial)
{
    BATCH_PROLOGUE
    W += off;
    Z += off;
    U += off;
    T += has_truth ? off : 0;
    const real t = kp[KP_T], alpha = kp[KP_ALPHA];
    REDUCING_PASS(SHRINK4, SHRINK1)
}

__kernel __attribute__((reqd_work_group_size(WG, 1, 1)))
void batch_robust_update(__global real *W, __global const real *Y, __global const uchar *D, const int dstride,
                         __global real *R, __global real *U1, __global const real *kp, __global const int *state,
                         const int n, const int nq, const int qa, const int ql, const int qs,
                         __global real *partial)
{
    BATCH_PROLOGUE
    W += off;
    Y += off;
    R += off;
    U1 += off;
    D += (size_t)dstride * p;
    const real alpha = kp[KP_ALPHA], p1 = kp[KP_P1], p2 = kp[KP_P2], p3 = kp[KP_P3], hd = kp[KP_HD];
    REDUCING_PASS(ROBUST4, ROBUST1)
}

__kernel __attribute__((reqd_work_group_size(WG, 1, 1)))
void batch_huber_gradient(__global real *W, __global const real *Y, __global const uchar *D, const int dstride,
                          __global const real *kp, __global const int *state,
                          const int n, const int nq, const int qa, const int ql, const int qs,
                          __global real *partial)
{
    BATCH_PROLOGUE
    W += off;
    Y += off;
    D += (size_t)dstride * p;
    const real hd = kp[KP_HD];
    REDUCING_PASS(HUBER4, HUBER1)
}

__kernel __attribute__((reqd_work_group_size(WG, 1, 1)))
void batch_fista_shrink(__global real *W, __global real *X, __global const real *T, const int has_truth,
                        __global const real *kp, __global const int *state,
                        const int n, const int nq, const int qa, const int ql, const int qs,
                        __global real *partial)
{
    BATCH_PROLOGUE
    W += off;
    X += off;
    T += has_truth ? off : 0;
    const real t = kp[KP_T], beta = kp[KP_BETA];
    REDUCING_PASS(FISTA4, FISTA1)
}

/* The penalty change of every problem whose rule changed rho in the last control pass
 * (kappa != 1): W += (1 - kappa) U, U *= kappa, and U1 *= kappa when has_u1 (robust ADMM).
 * Launched like the reducing kernels (global (gsize, B)); work-item g handles the reals
 * e = g*ea, g*ea + es, ... below min(n2, g*ea + el), and a problem with kappa = 1 returns at
 * once, so the pass costs nothing on the (most) iterations where no penalty changes. */
__kernel __attribute__((reqd_work_group_size(WG, 1, 1)))
void batch_rescale(__global real *W, __global real *U, __global real *U1, const int has_u1,
                   __global const real *kp, __global const int *state,
                   const int n2, const int ea, const int el, const int es)
{
    const int p = get_global_id(1);
    const real kappa = kp[p * NKP + KP_KAPPA];
    if (kappa == (real)1 || state[p * NSTATE + ST_ACTIVE] == 0)
        return;
    const size_t off = (size_t)n2 * p;
    W += off;
    U += off;
    U1 += has_u1 ? off : 0;
    const int e0 = get_global_id(0) * ea;
    const int eend = min(n2, e0 + el);
    for (int e = e0; e < eend; e += es) {
        real u = U[e];
        W[e] += ((real)1 - kappa) * u;
        U[e] = kappa * u;
        if (has_u1)
            U1[e] *= kappa;
    }
}

/* The control kernels repeat the host's float64 arithmetic of a single solve operation by
 * operation: no contraction of a multiply and an add into one fused operation here. */
#pragma OPENCL FP_CONTRACT OFF

/* Problem p's NSUM sums of one slot, added over its work-groups in order (as the host adds them). */
inline void group_sums(__global const real *partial, const int groups, const int p, acc *out)
{
    for (int k = 0; k < NSUM; ++k)
        out[k] = 0;
    __global const real *q = partial + (size_t)p * groups * NSUM;
    for (int g = 0; g < groups; ++g)
        for (int k = 0; k < NSUM; ++k)
            out[k] += (acc)q[g * NSUM + k];
}

/* The adaptive penalty rule of AdmmOptions.next_rho (clisar/imaging/admm.py). */
inline acc next_rho(__global const acc *c, const int k, const acc rho, acc r, acc s, const acc r_scale,
                    const acc s_scale, const acc floor)
{
    if (c[C_ADAPTIVE] == 0 || k > (int)c[C_FREEZE])
        return rho;
    if (k == (int)c[C_FLOOR_AT])
        return fmin(fmax(rho, floor), c[C_RHO_MAX]);
    if (k % (int)c[C_EVERY])
        return rho;
    if (c[C_RELATIVE] != 0) {
        r = r / fmax(r_scale, (acc)1e-300);
        s = s / fmax(s_scale, (acc)1e-300);
    }
    if (r > c[C_MU] * s)
        return fmin(rho * c[C_TAU], c[C_RHO_MAX]);
    if (s > c[C_MU] * r)
        return fmax(rho / c[C_TAU], c[C_RHO_MIN]);
    return rho;
}

/* Iteration k's bookkeeping common to every control kernel: the history row, then stop
 * (converged, or the last iteration). Returns 1 when the problem goes on. */
inline int record_and_test(__global acc *hist, __global int *st, __global const acc *c, const int p, const int k,
                           const acc obj, const acc pri, const acc dual, const acc pen, const acc nm,
                           const int converged)
{
    __global acc *h = hist + ((size_t)p * (int)c[C_MAXIT] + (k - 1)) * NHIST;
    h[0] = obj;
    h[1] = pri;
    h[2] = dual;
    h[3] = pen;
    h[4] = nm;
    st[ST_ITER] = k;
    if (converged) {
        st[ST_CONVERGED] = 1;
        st[ST_ACTIVE] = 0;
        return 0;
    }
    if (k >= (int)c[C_MAXIT]) {
        st[ST_ACTIVE] = 0;
        return 0;
    }
    return 1;
}

/* Problem p of a control kernel: its control row c, state st, kernel scalars q, the sums fs
 * and ss of the two passes, and the iteration k it has just run (inactive problems return). */
#define CONTROL_PROLOGUE                                                                     \
    const int p = get_global_id(0);                                                          \
    if (p >= nb || state[p * NSTATE + ST_ACTIVE] == 0)                                       \
        return;                                                                              \
    __global acc *c = ctl + p * NCTL;                                                        \
    __global int *st = state + p * NSTATE;                                                   \
    __global real *q = kp + p * NKP;                                                         \
    acc fs[NSUM], ss[NSUM];                                                                  \
    group_sums(partial0, groups, p, fs);                                                     \
    group_sums(partial1, groups, p, ss);                                                     \
    const int k = st[ST_ITER] + 1;

/* The penalty rho -> nr for the next iteration, and the duals' rescale factor when it changes. */
inline void set_rho(__global acc *c, __global real *q, const acc rho, const acc nr)
{
    if (nr != rho) {
        q[KP_KAPPA] = (real)(rho / nr);
        c[C_RHO] = nr;
    }
}

/* ADMM (l2) after batch_fourier_update (slot 0) and batch_admm_shrink (slot 1), as
 * admm.solve_device does on the host. */
__kernel void batch_admm_control(__global const real *partial0, __global const real *partial1, const int groups,
                                 __global acc *ctl, __global real *kp, __global int *state, __global acc *hist,
                                 const int nb)
{
    CONTROL_PROLOGUE
    const acc rho = c[C_RHO], lam = c[C_LAM], tol = c[C_TOL], fl = c[C_FLOOR], sc = c[C_SCALE];
    const acc c2 = rho / ((acc)1 + rho);
    const acc r = sqrt(ss[0]), s = rho * sqrt(ss[1]);
    const acc nx = sqrt(ss[2]), nz = sqrt(ss[3]), nu = sqrt(ss[4]);
    const acc obj = (acc)0.5 * c2 * c2 * fs[0] + lam * ss[5];
    const acc nm = c[C_TNORM2] > 0 ? ss[6] / c[C_TNORM2] : ACC_NAN;
    const int conv = r <= tol * fmax(nx, nz) + fl && s <= tol * rho * nu + fl;
    q[KP_KAPPA] = 1;
    if (!record_and_test(hist, st, c, p, k, obj * (sc * sc), r * sc, s * sc, rho, nm, conv))
        return;
    const acc nobs = c[C_NOBS], nall = c[C_NALL];
    const acc floor = (nobs / nall) * fmax((acc)1 - ss[7] / fmax(nobs, (acc)1), (acc)0.02);
    const acc nr = next_rho(c, k, rho, r, s, fmax(nx, nz), rho * nu, floor);
    set_rho(c, q, rho, nr);
    q[KP_A] = (real)((acc)1 / ((acc)1 + nr));
    q[KP_B] = (real)(nr / ((acc)1 + nr));
    q[KP_T] = (real)(lam / nr);
}

/* The robust ADMM (LAD: C_DELTA < 0; Huber: its delta) after batch_robust_update (slot 0) and
 * batch_admm_shrink (slot 1), as robust.solve_device does on the host. */
__kernel void batch_robust_control(__global const real *partial0, __global const real *partial1, const int groups,
                                   __global acc *ctl, __global real *kp, __global int *state, __global acc *hist,
                                   const int nb)
{
    CONTROL_PROLOGUE
    const acc rho = c[C_RHO], lam = c[C_LAM], tol = c[C_TOL], fl = c[C_FLOOR], sc = c[C_SCALE];
    const acc pu = c[C_PEN_UNIT];
    const acc r = sqrt(fs[0] + ss[0]), s = rho * sqrt(fs[1] + ss[1]);
    const acc r_scale = fmax(fmax(sqrt(fs[2] + ss[2]), sqrt(fs[3] + ss[3])), sqrt(fs[6]));
    const acc s_scale = rho * sqrt(fs[4] + ss[4]);
    const acc nm = c[C_TNORM2] > 0 ? ss[6] / c[C_TNORM2] : ACC_NAN;
    const int conv = r <= tol * r_scale + fl && s <= tol * s_scale + rho * fl;
    q[KP_KAPPA] = 1;
    if (!record_and_test(hist, st, c, p, k, (fs[5] + lam * ss[5]) * c[C_LOSS_UNIT], r * sc, s * sc * pu, rho * pu,
                         nm, conv))
        return;
    const acc nr = next_rho(c, k, rho, r, s, r_scale, s_scale, (acc)0);
    set_rho(c, q, rho, nr);
    const acc dn = c[C_DELTA];
    if (dn < 0) {
        q[KP_P1] = (real)((acc)1 / nr);
        q[KP_P2] = (real)((acc)1 / nr);
        q[KP_P3] = 0;
        q[KP_HD] = -1;
    } else {
        q[KP_P1] = (real)(dn / nr);
        q[KP_P2] = (real)(dn * ((acc)1 + nr) / nr);
        q[KP_P3] = (real)(nr / ((acc)1 + nr));
        q[KP_HD] = (real)dn;
    }
    q[KP_T] = (real)(lam / nr);
}

/* FISTA (l2: C_DELTA < 0; Huber: its delta) after the data step (slot 0) and
 * batch_fista_shrink (slot 1), as fista.solve_device does on the host. */
__kernel void batch_fista_control(__global const real *partial0, __global const real *partial1, const int groups,
                                  __global acc *ctl, __global real *kp, __global int *state, __global acc *hist,
                                  const int nb)
{
    CONTROL_PROLOGUE
    const acc lam = c[C_LAM], sc = c[C_SCALE];
    const acc step = sqrt(ss[0]);
    const acc data_term = c[C_DELTA] < 0 ? (acc)0.5 * fs[0] : fs[0];
    const acc obj = (data_term + lam * c[C_VL1]) * (sc * sc);
    const acc nm = c[C_TNORM2] > 0 ? ss[4] / c[C_TNORM2] : ACC_NAN;
    c[C_VL1] = ss[3];
    const int conv = step <= c[C_TOL] * sqrt(ss[1]) + c[C_FLOOR];
    if (!record_and_test(hist, st, c, p, k, obj, step * sc, ACC_NAN, (acc)1, nm, conv))
        return;
    const acc t = c[C_FT];
    const acc t_next = (acc)0.5 * ((acc)1 + sqrt((acc)1 + (acc)4 * t * t));
    q[KP_BETA] = (real)((t - (acc)1) / t_next);
    c[C_FT] = t_next;
}
