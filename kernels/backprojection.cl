/* Back-projection: I[p] = sum over observed pulses n and frequencies m of
 *     S[n, m] * exp(+j * 2*pi * k2[m] * dR_n(p)),   k2[m] = 2 f_m / c (1/m),
 *     dR_n(p) = |l_n + q| - |l_n|,  q = r_p * a_n + x_p * b_n  (a_n = R_n u_r, b_n = R_n u_x),
 * the matched filter of the echo model for a pixel at range r_p, cross-range x_p in the image
 * plane (docs/numerics.md §7). Each work-item images 8 pixels in the lanes of 8-wide vectors
 * (the data sample of a term is the same for every pixel: one scalar load feeds 8 lanes).
 *
 * Exact-phase care (as in the echo engine): dR is formed in float64 without cancellation,
 * (2 l.q + q.q) / (|l + q| + |l|), and each phase k2[m] dR (up to ~1e5 cycles at W band) is
 * reduced to a fraction of a cycle in float64 before the trigonometry, which runs in the working
 * precision. Each pulse's M terms are summed in the working precision, pulses in float64.
 *
 * Defines: REAL_DOUBLE 1 (trig and per-pulse sums in double) or 0 (float); UNIFORM 1 for
 * uniformly spaced frequencies (k2[m] = k2[0] + m dk): exact seeds every SEED frequencies and
 * phasor steps between them (M then a multiple of SEED, the data zero-padded), 0 for any
 * frequency list (one sincos per term); DL 8 or 4: double lanes per builtin call, the device's
 * native double width (AVX2: 4, so 8-wide double vectors go to sqrt, rint, conversions and
 * loads as two halves; the arithmetic on them is the same either way).
 * Arguments: S (NP, M) real2 pulse-major, zero where unobserved; pose (NP, 10) double:
 * l (3), a (3), b (3), |l|; k2 (M) double; rpix, xpix (NPIX, a multiple of 8) each pixel's range
 * and cross-range, double; dk (UNIFORM); out (2 NPIX) double: real parts, then imaginary parts.
 */
#pragma OPENCL EXTENSION cl_khr_fp64 : enable
#include "real.h"

typedef double8 dv;
#if DL == 8
#define VLOAD_DV(g, p) vload8(g, p)
#define VSTORE_DV(v, g, p) vstore8(v, g, p)
#define SQRT_DV(v) sqrt(v)
#define RINT_DV(v) rint(v)
#define F2D(v) convert_double8(v)
#define D2F(v) convert_float8(v)
#elif DL == 4
#define VLOAD_DV(g, p) ((dv)(vload4(2 * (g), p), vload4(2 * (g) + 1, p)))
#define VSTORE_DV(v, g, p) (vstore4((v).lo, 2 * (g), p), vstore4((v).hi, 2 * (g) + 1, p))
#define SQRT_DV(v) ((dv)(sqrt((v).lo), sqrt((v).hi)))
#define RINT_DV(v) ((dv)(rint((v).lo), rint((v).hi)))
#define F2D(v) ((dv)(convert_double4((v).lo), convert_double4((v).hi)))
#define D2F(v) ((float8)(convert_float4((v).lo), convert_float4((v).hi)))
#else
#error "DL (double lanes per builtin call, 4 or 8) must be defined"
#endif
/* sn = sin(t), c = cos(t) for a realv t. SPLIT_SINCOS (set for the Oclgrind simulator only, whose
 * uninitialised-value check aborts on a sincos storing through a private pointer): sin and cos. */
#if defined(SPLIT_SINCOS) && SPLIT_SINCOS
#define SINCOS_R(t, sn, c)                                                                  \
    {                                                                                       \
        const realv t_ = (t);                                                               \
        sn = sin(t_);                                                                       \
        c = cos(t_);                                                                        \
    }
#elif REAL_DOUBLE && DL == 4
#define SINCOS_R(t, sn, c)                                                                  \
    {                                                                                       \
        const dv t_ = (t);                                                                  \
        double4 cl_, ch_;                                                                   \
        const double4 sl_ = sincos(t_.lo, &cl_), sh_ = sincos(t_.hi, &ch_);                 \
        sn = (dv)(sl_, sh_);                                                                \
        c = (dv)(cl_, ch_);                                                                 \
    }
#else
#define SINCOS_R(t, sn, c) sn = sincos(t, &c)
#endif
#if REAL_DOUBLE
typedef double8 realv;
#define TO_REALV(x) (x)
#define TO_DV(x) (x)
#else
typedef float8 realv;
#define TO_REALV(x) D2F(x)
#define TO_DV(x) F2D(x)
#endif
#define TWO_PI 6.283185307179586

__kernel void backproject(__global const real2 *S, __global const double *pose, __global const double *k2,
                          __global const double *rpix, __global const double *xpix, const int NPIX,
                          const int NP, const int M, const double dk, __global double *out)
{
    const int g = get_global_id(0);
    if (8 * g >= NPIX)
        return;
    const dv r = VLOAD_DV(g, rpix), x = VLOAD_DV(g, xpix);
    dv acc_re = (dv)(0.0), acc_im = (dv)(0.0);
    for (int n = 0; n < NP; ++n) {
        __global const double *P = pose + 10 * n;
        const dv qx = r * P[3] + x * P[6], qy = r * P[4] + x * P[7], qz = r * P[5] + x * P[8];
        const dv ex = P[0] + qx, ey = P[1] + qy, ez = P[2] + qz;
        const dv num = 2.0 * (P[0] * qx + P[1] * qy + P[2] * qz) + (qx * qx + qy * qy + qz * qz);
        const dv dr = num / (SQRT_DV(ex * ex + ey * ey + ez * ez) + P[9]);
        __global const real2 *s = S + (size_t)n * (size_t)M;
        realv sr = (realv)(0), si = (realv)(0);
#if UNIFORM
        dv ds = dk * dr;
        ds -= RINT_DV(ds);
        realv step_c, step_s;
        SINCOS_R(TO_REALV(TWO_PI * ds), step_s, step_c);
        for (int m0 = 0; m0 < M; m0 += SEED) {
            dv cyc = k2[m0] * dr;
            cyc -= RINT_DV(cyc);
            realv c, sn;
            SINCOS_R(TO_REALV(TWO_PI * cyc), sn, c);
            for (int mm = 0; mm < SEED; ++mm) {
                const real2 v = s[m0 + mm];
                sr += v.x * c - v.y * sn;
                si += v.x * sn + v.y * c;
                const realv c2 = c * step_c - sn * step_s;
                sn = c * step_s + sn * step_c;
                c = c2;
            }
        }
#else
        for (int m = 0; m < M; ++m) {
            dv cyc = k2[m] * dr;
            cyc -= RINT_DV(cyc);
            realv c, sn;
            SINCOS_R(TO_REALV(TWO_PI * cyc), sn, c);
            const real2 v = s[m];
            sr += v.x * c - v.y * sn;
            si += v.x * sn + v.y * c;
        }
#endif
        acc_re += TO_DV(sr);
        acc_im += TO_DV(si);
    }
    VSTORE_DV(acc_re, g, out);
    VSTORE_DV(acc_im, g, out + NPIX);
}
