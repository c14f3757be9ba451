/* Back-projection: I[p] = sum over observed pulses n and frequencies m of
 *     S[n, m] * exp(+j * 2*pi * k2[m] * dR_n(p)),   k2[m] = 2 f_m / c (1/m),
 *     dR_n(p) = |l_n + q| - |l_n|,  q = r_p * a_n + x_p * b_n  (a_n = R_n u_r, b_n = R_n u_x),
 * the matched filter of the echo model for a pixel at range r_p, cross-range x_p in the image
 * plane (docs/numerics.md §7). One work-item per pixel.
 *
 * Exact-phase care (as in the echo engine): dR is formed in float64 without cancellation,
 * (2 l.q + q.q) / (|l + q| + |l|), and each phase k2[m] dR (up to ~1e5 cycles at W band) is
 * reduced to a fraction of a cycle in float64 before the trigonometry, which runs in the working
 * precision. Each pulse's M terms are summed in the working precision, pulses in float64.
 *
 * Defines: REAL_DOUBLE 1 (trig and per-pulse sums in double) or 0 (float); UNIFORM 1 for
 * uniformly spaced frequencies (k2[m] = k2[0] + m dk): exact seeds every SEED frequencies and
 * phasor steps between them, 0 for any frequency list (one sincos per term).
 * Arguments: S (NP, M) real2 pulse-major, zero where unobserved; pose (NP, 10) double:
 * l (3), a (3), b (3), |l|; k2 (M) double; rax (R), xax (C) double; dk (UNIFORM); out (R*C)
 * double2.
 */
#pragma OPENCL EXTENSION cl_khr_fp64 : enable
#include "real.h"

__kernel void backproject(__global const real2 *S, __global const double *pose, __global const double *k2,
                          __global const double *rax, __global const double *xax, const int R, const int C,
                          const int NP, const int M, const double dk, __global double2 *out)
{
    const int gid = get_global_id(0);
    if (gid >= R * C)
        return;
    const double r = rax[gid / C], x = xax[gid % C];
    double acc_re = 0.0, acc_im = 0.0;
    for (int n = 0; n < NP; ++n) {
        __global const double *P = pose + 10 * n;
        const double qx = r * P[3] + x * P[6], qy = r * P[4] + x * P[7], qz = r * P[5] + x * P[8];
        const double ex = P[0] + qx, ey = P[1] + qy, ez = P[2] + qz;
        const double num = 2.0 * (P[0] * qx + P[1] * qy + P[2] * qz) + (qx * qx + qy * qy + qz * qz);
        const double dr = num / (sqrt(ex * ex + ey * ey + ez * ez) + P[9]);
        __global const real2 *s = S + (size_t)n * (size_t)M;
        real sr = 0, si = 0;
#if UNIFORM
        /* uniform spacing dk: an exact seed every SEED frequencies, phasor steps in between
         * (one complex multiply per term instead of a sincos) */
        double ds = dk * dr;
        ds -= rint(ds);
        real step_c;
        const real step_s = sincos((real)(6.283185307179586 * ds), &step_c);
        for (int m0 = 0; m0 < M; m0 += SEED) {
            double cyc = k2[m0] * dr;
            cyc -= rint(cyc);
            real c;
            real sn = sincos((real)(6.283185307179586 * cyc), &c);
            const int m1 = min(m0 + SEED, M);
            for (int m = m0; m < m1; ++m) {
                const real2 v = s[m];
                sr += v.x * c - v.y * sn;
                si += v.x * sn + v.y * c;
                const real c2 = c * step_c - sn * step_s;
                sn = c * step_s + sn * step_c;
                c = c2;
            }
        }
#else
        for (int m = 0; m < M; ++m) {
            double cyc = k2[m] * dr;
            cyc -= rint(cyc);
            real cs;
            const real sn = sincos((real)(6.283185307179586 * cyc), &cs);
            const real2 v = s[m];
            sr += v.x * cs - v.y * sn;
            si += v.x * sn + v.y * cs;
        }
#endif
        acc_re += (double)sr;
        acc_im += (double)si;
    }
    out[gid] = (double2)(acc_re, acc_im);
}
