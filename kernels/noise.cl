/* Counter-based complex noise: AWGN and Middleton Class A (Poisson mixture of Gaussians).
 *
 * Sample i (a 64-bit index into the seed's stream) is a pure function of (key, i): its random
 * words are Philox4x32-10 of the counter (lo32(i), hi32(i), draw, STREAM_TAG) under the 64-bit
 * key, so a result never depends on how the host splits the work into launches.
 * Each work-item makes VW (4 or 8) consecutive samples with vector arithmetic (PoCL vectorises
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
 * Defines: REAL_DOUBLE, USE_FP64, VW (common.h; 4 or 8 here), and
 *   PHILOX_WIDE   1: form each 32x32 product as one 64-bit multiply (CPUs whose native ulong
 *                    vectors hold VW lanes, e.g. AVX-512: one vector multiply instead of
 *                    separate high and low halves, ~1.6x faster on PoCL)
 *                 0: mul_hi and a 32-bit multiply (GPUs have a native mul_hi; on AVX2 CPUs it is
 *                    as fast as VW-lane 64-bit products split over two registers).
 * The samples do not depend on VW or PHILOX_WIDE.
 * Output: interleaved complex (re, im) in `real`, n_pad = VW * global size samples.
 */
#include "common.h"

#if VW != 4 && VW != 8
#error "noise.cl needs VW=4 or VW=8"
#endif
#ifndef PHILOX_WIDE
#error "noise.cl needs PHILOX_WIDE (0 or 1)"
#endif


#define STREAM_TAG 0x4E4F4953u /* "NOIS": keeps noise words apart from any other Philox use */

typedef V_(uint) uv;

/* Philox4x32-10 (Salmon, Moraes, Dror & Shaw, SC'11): 10 rounds of two 32x32->64 products,
 * Weyl key schedule. Lane-parallel over VW counters. */
inline void philox4x32_10(uv *x0, uv *x1, uv *x2, uv *x3, uint k0, uint k1)
{
    uv c0 = *x0, c1 = *x1, c2 = *x2, c3 = *x3;
    for (int r = 0; r < 10; r++) {
#if PHILOX_WIDE
        V_(ulong) p0 = V_(convert_ulong)(c0) * 0xD2511F53ul;
        V_(ulong) p1 = V_(convert_ulong)(c2) * 0xCD9E8D57ul;
        uv hi0 = V_(convert_uint)(p0 >> 32), lo0 = V_(convert_uint)(p0);
        uv hi1 = V_(convert_uint)(p1 >> 32), lo1 = V_(convert_uint)(p1);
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
    __global const uint *c = ctr + 4 * VW * g;
    uv c0 = vloadv(0, c), c1 = vloadv(1, c), c2 = vloadv(2, c), c3 = vloadv(3, c);
    philox4x32_10(&c0, &c1, &c2, &c3, k0, k1);
    __global uint *o = out + 4 * VW * g;
    vstorev(c0, 0, o); vstorev(c1, 1, o); vstorev(c2, 2, o); vstorev(c3, 3, o);
}

#if VW == 8
#define LANE_IDS (0, 1, 2, 3, 4, 5, 6, 7)
#else
#define LANE_IDS (0, 1, 2, 3)
#endif
/* Counters of the VW samples first + 0..VW-1: 64-bit add with carry per lane, in 32-bit lanes. */
inline void sample_counters(ulong first, uv *lo, uv *hi)
{
    uint f0 = (uint)first;
    uv l = (uv)(f0) + (uv)LANE_IDS;
    *lo = l;
    *hi = (uv)((uint)(first >> 32)) - V_(as_uint)(l < (uv)(f0)); /* comparisons give -1: carry */
}

/* Interleave re/im lanes and store VW complex samples at sample offset VW*g. */
#if REAL_DOUBLE
#define MASK_T V_(ulong)
#else
#define MASK_T V_(uint)
#endif
#if VW == 8
#define MASK_A (MASK_T)(0, 8, 1, 9, 2, 10, 3, 11)
#define MASK_B (MASK_T)(4, 12, 5, 13, 6, 14, 7, 15)
#else
#define MASK_A (MASK_T)(0, 4, 1, 5)
#define MASK_B (MASK_T)(2, 6, 3, 7)
#endif
inline void storev_c(__global real *out, size_t g, realv re, realv im)
{
    realv a = shuffle2(re, im, MASK_A);
    realv b = shuffle2(re, im, MASK_B);
    vstorev(a, 2 * g, out);
    vstorev(b, 2 * g + 1, out);
}

/* Unit-variance-per-component complex Gaussians g1 + j g2 (E|g|^2 = 2) for samples
 * first..first+VW-1; with pv_lo non-null also the 64-bit Poisson words (low, high halves). */
inline void gaussians(ulong first, uint k0, uint k1, realv *g1, realv *g2, uv *pv_lo, uv *pv_hi)
{
    uv lo, hi;
    sample_counters(first, &lo, &hi);
    uv w0 = lo, w1 = hi, w2 = (uv)0u, w3 = (uv)STREAM_TAG;
    philox4x32_10(&w0, &w1, &w2, &w3, k0, k1);
#if REAL_DOUBLE
    /* 53-bit uniforms: u in (0, 1] for the radius, t in [-1/2, 1/2) turns for the angle */
    V_(ulong) ur = (V_(convert_ulong)(w0) << 21) ^ V_(convert_ulong)(w1 >> 11);
    V_(ulong) ut = (V_(convert_ulong)(w2) << 21) ^ V_(convert_ulong)(w3 >> 11);
    realv u = (convert_realv(ur) + 1.0) * 0x1.0p-53;
    realv t = convert_realv(ut) * 0x1.0p-53 - 0.5;
    if (pv_lo) {
        uv v0 = lo, v1 = hi, v2 = (uv)1u, v3 = (uv)STREAM_TAG;
        philox4x32_10(&v0, &v1, &v2, &v3, k0, k1);
        *pv_lo = v0;
        *pv_hi = v1;
    }
#else
    /* (x + 1) 2^-32 rounded to float lies in [2^-32, 1]; x 2^-32 - 1/2 in [-1/2, 1/2] */
    realv u = fma(convert_realv(w0), (realv)0x1.0p-32f, (realv)0x1.0p-32f);
    realv t = fma(convert_realv(w1), (realv)0x1.0p-32f, (realv)-0.5f);
    if (pv_lo) {
        *pv_lo = w2;
        *pv_hi = w3;
    }
#endif
    realv r = sqrt((realv)(-2) * log(u));
    realv c;
    realv s = sincos_turnsv(t, &c);
    *g1 = r * c;
    *g2 = r * s;
}

/* out[i] = scale * (g1 + j g2), i = 0 .. VW * global size - 1, stream index first + i. */
__kernel void awgn(const ulong first, const uint k0, const uint k1, const real scale, __global real *out)
{
    size_t g = get_global_id(0);
    realv g1, g2;
    gaussians(first + VW * (ulong)g, k0, k1, &g1, &g2, 0, 0);
    storev_c(out, g, scale * g1, scale * g2);
}

/* Class A: see the header. counts (int, one per sample) is written when write_counts != 0. */
__kernel void class_a(const ulong first, const uint k0, const uint k1, const real c1, const real c0,
                      __global const ulong *thr, const int n_thr, const int jlo,
                      __global const int *guide, const int guide_shift,
                      __global real *out, __global int *counts, const int write_counts)
{
    size_t g = get_global_id(0);
    realv g1, g2;
    uv pv_lo, pv_hi;
    gaussians(first + VW * (ulong)g, k0, k1, &g1, &g2, &pv_lo, &pv_hi);
    uint vlo[VW], vhi[VW];
    vstorev(pv_lo, 0, vlo);
    vstorev(pv_hi, 0, vhi);
    int ms[VW];
    for (int l = 0; l < VW; l++) {
        ulong v = ((ulong)vhi[l] << 32) | vlo[l];
        int j = guide[(int)(v >> guide_shift)]; /* 1 <= guide_shift <= 63 */
        while (j < n_thr && thr[j] <= v)
            j++;
        ms[l] = jlo + j;
    }
    V_(int) m = vloadv(0, ms);
    realv sd = sqrt(c1 * convert_realv(m) + c0);
    storev_c(out, g, sd * g1, sd * g2);
    if (write_counts)
        vstorev(m, g, counts);
}
