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
 * frequency list (one sincos per term); DL 8 or 4: double lanes per builtin call (dvec.h).
 * Arguments: S (NP, M) real2 pulse-major, zero where unobserved; pose (NP, 10) double:
 * l (3), a (3), b (3), |l|; k2 (M) double; rpix, xpix (NPIX, a multiple of 8) each pixel's range
 * and cross-range, double; dk (UNIFORM); out (2 NPIX) double: real parts, then imaginary parts.
 */
#pragma OPENCL EXTENSION cl_khr_fp64 : enable
#include "real.h"

#include "dvec.h"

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
        dv dr;
        DELTA_RANGE_DV(dr, r, x, P);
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
