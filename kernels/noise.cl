/* Counter-based complex noise: AWGN and Middleton Class A (Poisson mixture of Gaussians).
 *
 * Sample i (a 64-bit index into the seed's stream) is a pure function of (key, i): its random
 * words are Philox4x32-10 of the counter (lo32(i), hi32(i), draw, STREAM_TAG) under the 64-bit
 * key, so a result never depends on how the host splits the work into launches.
 * Each work-item makes VW = 8 consecutive samples with vector arithmetic (PoCL vectorises
 * explicit vector types; GPUs just see more instruction-level parallelism).
 *
 * Words per sample (single: one Philox call, draw 0; double: draw 0, plus draw 1 for Class A):
 *   radius uniform u in (0, 1]  -> r = sqrt(-2 ln u)     (u > 0: Box-Muller never takes log 0)
 *   angle uniform t in [-1/2, 1/2) turns                 (g1 + j g2 = r e^{j 2 pi t})
 *   Poisson uniform V, an integer in [0, 2^64)           (Class A only)
 * single: words 0 / 1 / 2+3 (32-bit radius and angle uniforms); double: draw 0 words 0+1 and
 * 2+3 (53-bit uniforms), draw 1 words 0+1.
 *
 * Class A index m ~ Poisson(A) by inverse CDF on a host-made table (kernel arguments):
 *   thr[j] = round(F(jlo + j) * 2^64), j = 0..L-1 (F the Poisson CDF), ascending, so
 *   m = jlo + #{j : thr[j] <= V}: each probability within ~1e-13 relative + 2^-57 absolute of
 *   the exact Poisson weight (values rarer than 2^-64 never occur). The search starts at
 *   guide[V >> guide_shift] (indexed search): O(1) expected steps for any A.
 * The sample is then sqrt(c1 * m + c0) * (g1 + j g2) with c1 = P / (2 A (1 + G)),
 * c0 = P G / (2 (1 + G)): per-component variance P W_m / 2, W_m = (m/A + G)/(1 + G).
 *
 * Defines: REAL_DOUBLE, USE_FP64, VW (common.h; VW must be 8 here), and
 *   PHILOX_WIDE   1: form each 32x32 product as one 64-bit multiply (CPUs: one vector
 *                    multiply instead of separate high and low halves, ~1.6x faster on PoCL)
 *                 0: mul_hi and a 32-bit multiply (GPUs have a native mul_hi).
 * Output: interleaved complex (re, im) in `real`, n_pad = 8 * global size samples.
 */
#include "common.h"

#if VW != 8
#error "noise.cl needs VW=8"
#endif
#ifndef PHILOX_WIDE
#error "noise.cl needs PHILOX_WIDE (0 or 1)"
#endif

#define STREAM_TAG 0x4E4F4953u /* "NOIS": keeps noise words apart from any other Philox use */

typedef uint8 uv;
typedef ulong8 ulv;

/* Philox4x32-10 (Salmon, Moraes, Dror & Shaw, SC'11): 10 rounds of two 32x32->64 products,
 * Weyl key schedule. Lane-parallel over VW counters. */
inline void philox4x32_10(uv *x0, uv *x1, uv *x2, uv *x3, uint k0, uint k1)
{
    uv c0 = *x0, c1 = *x1, c2 = *x2, c3 = *x3;
    for (int r = 0; r < 10; r++) {
#if PHILOX_WIDE
        ulv p0 = convert_ulong8(c0) * (ulv)0xD2511F53ul;
        ulv p1 = convert_ulong8(c2) * (ulv)0xCD9E8D57ul;
        uv hi0 = convert_uint8(p0 >> 32), lo0 = convert_uint8(p0);
        uv hi1 = convert_uint8(p1 >> 32), lo1 = convert_uint8(p1);
#else
        uv hi0 = mul_hi((uv)0xD2511F53u, c0);
        uv lo0 = (uv)0xD2511F53u * c0;
        uv hi1 = mul_hi((uv)0xCD9E8D57u, c2);
        uv lo1 = (uv)0xCD9E8D57u * c2;
#endif
        c0 = hi1 ^ c1 ^ (uv)k0;
        c1 = lo1;
        c2 = hi0 ^ c3 ^ (uv)k1;
        c3 = lo0;
        k0 += 0x9E3779B9u;
        k1 += 0xBB67AE85u;
    }
    *x0 = c0; *x1 = c1; *x2 = c2; *x3 = c3;
}

/* Raw generator words for arbitrary counters, for known-answer tests of the round function. */
__kernel void philox_raw(__global const uint *ctr, const uint k0, const uint k1, __global uint *out)
{
    size_t g = get_global_id(0);
    uv c0 = vload8(0, ctr + 32 * g), c1 = vload8(1, ctr + 32 * g);
    uv c2 = vload8(2, ctr + 32 * g), c3 = vload8(3, ctr + 32 * g);
    philox4x32_10(&c0, &c1, &c2, &c3, k0, k1);
    vstore8(c0, 0, out + 32 * g); vstore8(c1, 1, out + 32 * g);
    vstore8(c2, 2, out + 32 * g); vstore8(c3, 3, out + 32 * g);
}

/* Counters of the 8 samples first + 0..7 (64-bit add with carry per lane). */
inline void sample_counters(ulong first, uv *lo, uv *hi)
{
    ulv idx = (ulv)(first) + (ulv)(0, 1, 2, 3, 4, 5, 6, 7);
    *lo = convert_uint8(idx & (ulv)0xFFFFFFFFul);
    *hi = convert_uint8(idx >> 32);
}

/* Interleave re/im lanes and store 8 complex samples at sample offset 8*g. */
#if REAL_DOUBLE
#define MASK_T ulong8
#else
#define MASK_T uint8
#endif
inline void store8(__global real *out, size_t g, realv re, realv im)
{
    realv a = shuffle2(re, im, (MASK_T)(0, 8, 1, 9, 2, 10, 3, 11));
    realv b = shuffle2(re, im, (MASK_T)(4, 12, 5, 13, 6, 14, 7, 15));
    vstore8(a, 2 * g, out);
    vstore8(b, 2 * g + 1, out);
}

/* Unit-variance-per-component complex Gaussians g1 + j g2 (E|g|^2 = 2) for samples
 * first..first+7; in single precision also returns the 64-bit Poisson words. */
inline void gaussians8(ulong first, uint k0, uint k1, realv *g1, realv *g2, ulv *pv)
{
    uv lo, hi;
    sample_counters(first, &lo, &hi);
    uv w0 = lo, w1 = hi, w2 = (uv)0u, w3 = (uv)STREAM_TAG;
    philox4x32_10(&w0, &w1, &w2, &w3, k0, k1);
#if REAL_DOUBLE
    /* 53-bit uniforms: u in (0, 1] for the radius, t in [-1/2, 1/2) turns for the angle */
    ulv ur = (convert_ulong8(w0) << 21) ^ convert_ulong8(w1 >> 11);
    ulv ut = (convert_ulong8(w2) << 21) ^ convert_ulong8(w3 >> 11);
    realv u = (convert_double8(ur) + 1.0) * 0x1.0p-53;
    realv t = convert_double8(ut) * 0x1.0p-53 - 0.5;
    if (pv) {
        uv v0 = lo, v1 = hi, v2 = (uv)1u, v3 = (uv)STREAM_TAG;
        philox4x32_10(&v0, &v1, &v2, &v3, k0, k1);
        *pv = (convert_ulong8(v1) << 32) | convert_ulong8(v0);
    }
#else
    /* (x + 1) 2^-32 rounded to float lies in [2^-32, 1]; x 2^-32 - 1/2 in [-1/2, 1/2] */
    realv u = fma(convert_float8(w0), (realv)0x1.0p-32f, (realv)0x1.0p-32f);
    realv t = fma(convert_float8(w1), (realv)0x1.0p-32f, (realv)-0.5f);
    if (pv)
        *pv = (convert_ulong8(w3) << 32) | convert_ulong8(w2);
#endif
    realv r = sqrt((realv)(-2) * log(u));
    realv c;
    realv s = sincos_turnsv(t, &c);
    *g1 = r * c;
    *g2 = r * s;
}

/* out[i] = scale * (g1 + j g2), i = 0 .. 8 * global size - 1, stream index first + i. */
__kernel void awgn(const ulong first, const uint k0, const uint k1, const real scale, __global real *out)
{
    size_t g = get_global_id(0);
    realv g1, g2;
    gaussians8(first + 8 * (ulong)g, k0, k1, &g1, &g2, 0);
    store8(out, g, scale * g1, scale * g2);
}

/* Class A: see the header. counts (int, one per sample) is written when write_counts != 0. */
__kernel void class_a(const ulong first, const uint k0, const uint k1, const real c1, const real c0,
                      __global const ulong *thr, const int n_thr, const int jlo,
                      __global const int *guide, const int guide_shift,
                      __global real *out, __global int *counts, const int write_counts)
{
    size_t g = get_global_id(0);
    realv g1, g2;
    ulv pv;
    gaussians8(first + 8 * (ulong)g, k0, k1, &g1, &g2, &pv);
    ulong vs[8];
    vstore8(pv, 0, vs);
    int ms[8];
    for (int l = 0; l < 8; l++) {
        ulong v = vs[l];
        int j = guide[(int)(v >> guide_shift)]; /* 1 <= guide_shift <= 63 */
        while (j < n_thr && thr[j] <= v)
            j++;
        ms[l] = jlo + j;
    }
    int8 m = vload8(0, ms);
    realv sd = sqrt(c1 * convert_realv(m) + c0);
    store8(out, g, sd * g1, sd * g2);
    if (write_counts)
        vstore8(m, g, counts);
}
