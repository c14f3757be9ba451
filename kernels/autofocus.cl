/* Range alignment and phase autofocus on (R rows, N columns) complex arrays: rows are range bins
 * (or, for alignment, pulses), columns pulses (or profile bins); the FFTs between these kernels
 * are the provider's 1-D transforms along rows (clisar/imaging/autofocus.py). Reductions are
 * written per row or per column, one work-item each, so no atomics are needed; sums run in the
 * working precision per row / column and in double on the host across them.
 *
 * Defines: REAL_DOUBLE (1: double, 0: float).
 */
#if REAL_DOUBLE
#pragma OPENCL EXTENSION cl_khr_fp64 : enable
#endif
#include "real.h"

inline real2 cmul(const real2 a, const real2 b) { return (real2)(a.x * b.x - a.y * b.y, a.x * b.y + a.y * b.x); }
inline real2 cmulc(const real2 a, const real2 b) { return (real2)(a.x * b.x + a.y * b.y, a.y * b.x - a.x * b.y); } /* a conj(b) */

/* out[r, n] = g[r, n] * v[n] */
__kernel void af_scale_columns(const int R, const int N, __global const real2 *g, __global const real2 *v,
                               __global real2 *out) {
    const int n = get_global_id(0), r = get_global_id(1);
    if (n >= N || r >= R) return;
    out[r * N + n] = cmul(g[r * N + n], v[n]);
}

/* per row r: sums[2r] = sum |x|^2, sums[2r+1] = sum |x|^2 ln |x|^2 (zero where |x| = 0) */
__kernel void af_intensity_sums(const int R, const int N, __global const real2 *x, __global real *sums) {
    const int r = get_global_id(0);
    if (r >= R) return;
    real s = 0, t = 0;
    for (int n = 0; n < N; ++n) {
        const real2 a = x[r * N + n];
        const real i = a.x * a.x + a.y * a.y;
        s += i;
        if (i > 0) t += i * log(i);
    }
    sums[2 * r] = s;
    sums[2 * r + 1] = t;
}

/* w = (1 + ln(|x|^2 / S)) x: the weighted image of the minimum-entropy step (x where x = 0) */
__kernel void af_entropy_weight(const int total, const real inv_s, __global const real2 *x, __global real2 *w) {
    const int i = get_global_id(0);
    if (i >= total) return;
    const real2 a = x[i];
    const real p = (a.x * a.x + a.y * a.y) * inv_s;
    w[i] = p > 0 ? a * ((real)1 + log(p)) : a;
}

/* per column n: z[n] = sum_r conj(g[r, n]) b[r, n] */
__kernel void af_column_dot(const int R, const int N, __global const real2 *g, __global const real2 *b,
                            __global real2 *z) {
    const int n = get_global_id(0);
    if (n >= N) return;
    real2 acc = (real2)(0, 0);
    for (int r = 0; r < R; ++r) acc += cmulc(b[r * N + n], g[r * N + n]);
    z[n] = acc;
}

/* per row r: the column of its largest |x|^2 and that value */
__kernel void af_row_peak(const int R, const int N, __global const real2 *x, __global int *peak,
                          __global real *strength) {
    const int r = get_global_id(0);
    if (r >= R) return;
    int best = 0;
    real top = -1;
    for (int n = 0; n < N; ++n) {
        const real2 a = x[r * N + n];
        const real i = a.x * a.x + a.y * a.y;
        if (i > top) { top = i; best = n; }
    }
    peak[r] = best;
    strength[r] = top;
}

/* PGA's centring: y[r, k] = x[r, (k + peak[r] - N/2) mod N] for the kept rows, inside the window
 * |k - N/2| <= halfw; zero elsewhere and on the other rows */
__kernel void af_center_window(const int R, const int N, const int halfw, __global const real2 *x,
                               __global const int *peak, __global const int *keep, __global real2 *y) {
    const int k = get_global_id(0), r = get_global_id(1);
    if (k >= N || r >= R) return;
    real2 v = (real2)(0, 0);
    if (keep[r] && abs(k - N / 2) <= halfw) {
        int src = (k + peak[r] - N / 2) % N;
        if (src < 0) src += N;
        v = x[r * N + src];
    }
    y[r * N + k] = v;
}

/* per column k: out[k] = sum_r |y[r, k]|^2 */
__kernel void af_column_power(const int R, const int N, __global const real2 *y, __global real *out) {
    const int k = get_global_id(0);
    if (k >= N) return;
    real s = 0;
    for (int r = 0; r < R; ++r) {
        const real2 a = y[r * N + k];
        s += a.x * a.x + a.y * a.y;
    }
    out[k] = s;
}

/* PGA's phase differences between consecutive observed pulses: out[j] = sum_r y[r, idx[j+1]] conj(y[r, idx[j]]) */
__kernel void af_column_lag(const int R, const int N, const int J, __global const int *idx, __global const real2 *y,
                            __global real2 *out) {
    const int j = get_global_id(0);
    if (j >= J) return;
    const int a = idx[j + 1], b = idx[j];
    real2 acc = (real2)(0, 0);
    for (int r = 0; r < R; ++r) acc += cmulc(y[r * N + a], y[r * N + b]);
    out[j] = acc;
}

/* Range alignment: row p (a pulse, M frequencies) times exp(+j 2 pi m s[p] / M), zero-padded to
 * L >= M columns (the oversampled profile's spectrum) */
__kernel void af_ramp_rows(const int P, const int M, const int L, __global const real2 *d, __global const real *s,
                           __global real2 *out) {
    const int m = get_global_id(0), p = get_global_id(1);
    if (m >= L || p >= P) return;
    real2 v = (real2)(0, 0);
    if (m < M) {
        real cyc = (real)m * s[p] / (real)M;  /* |cyc| < M: a few ulps of a cycle in float */
        cyc -= rint(cyc);
        real c;
        const real sn = sincos((real)(2 * M_PI_F) * cyc, &c);
        v = cmul(d[p * M + m], (real2)(c, sn));
    }
    out[p * L + m] = v;
}
