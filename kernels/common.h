/* Shared definitions for clisar's OpenCL kernels.
 *
 * Defines every kernel file expects (set by the host from the plan):
 *   REAL_DOUBLE   1: "double" precision: phases reduced, trig evaluated and sums accumulated
 *                    in double;
 *                 0: "single": sums and trig in float, phases reduced in float-float
 *                    arithmetic (hi + lo pairs, error-free products via fma), which is exact
 *                    enough (~2e-9 cycles) and much faster than double on most devices.
 *   USE_FP64      1: the kernel may use double (device has cl_khr_fp64), e.g. to form delays.
 *   VW            lanes per vector (4, 8 or 16): frequencies handled together by one vector op;
 *                 the device's native float width, in both precisions (see below).
 * Never build these kernels with relaxed or unsafe math options:
 * the phase reduction relies on exact rint/fma and IEEE products.
 */
#ifndef CLISAR_COMMON_H
#define CLISAR_COMMON_H

#ifndef REAL_DOUBLE
#error "REAL_DOUBLE must be defined (0 or 1)"
#endif
#ifndef USE_FP64
#error "USE_FP64 must be defined (0 or 1)"
#endif
#if REAL_DOUBLE && !USE_FP64
#error "REAL_DOUBLE needs USE_FP64"
#endif

#if USE_FP64
#pragma OPENCL EXTENSION cl_khr_fp64 : enable
#endif

#if REAL_DOUBLE && defined(__clang__) && (defined(__x86_64__) || defined(__i386__)) && defined(__has_warning)
#if __has_warning("-Wpsabi")
/* Double precision keeps VW lanes, the device's float width, so its vectors span two registers
 * on x86 CPUs: their independent halves hide the latency of the phase, sincos and generator
 * chains (measured on AVX2: faster than vectors of the native double width, ~1.2x for the
 * noise, more for the echo). clang notes that vectors wider than 256 bits are passed
 * differently to functions built with and without AVX-512; no call here crosses such a
 * boundary (the kernel and the driver's builtins are compiled for the one device and
 * inlined), so the note does not apply. Single precision keeps every diagnostic. */
#pragma clang diagnostic ignored "-Wpsabi"
#endif
#endif

#ifndef VW
#error "VW must be defined (4, 8 or 16)"
#endif
#if VW == 4
#define V_(t) t##4
#define vloadv vload4
#define vstorev vstore4
#elif VW == 8
#define V_(t) t##8
#define vloadv vload8
#define vstorev vstore8
#elif VW == 16
#define V_(t) t##16
#define vloadv vload16
#define vstorev vstore16
#else
#error "VW must be 4, 8 or 16"
#endif
typedef V_(float) floatv;
#if USE_FP64
typedef V_(double) doublev;
#endif

#if REAL_DOUBLE
typedef double real;
typedef double2 real2;
typedef doublev realv;
#define convert_realv V_(convert_double)
#define convert_real convert_double
#else
typedef float real;
typedef float2 real2;
typedef floatv realv;
#define convert_realv V_(convert_float)
#define convert_real convert_float
#endif

#define CLISAR_TWO_PI_D 6.283185307179586476925286766559
/* 2/c in s/m as a double; its rounding (1.1e-16 relative) is far below the phase budget. */
#define CLISAR_TWO_OVER_C_D (2.0 / 299792458.0)

#if REAL_DOUBLE
/* Fraction of a cycle of u = f * x, in [-0.5, 0.5]: f in Hz, x = 2 dR / c in s.
 * |u| <= ~2.5e5 here, so the product's rounding is <= 3e-11 cycles. */
inline double phase_frac(double f, double x)
{
    double u = f * x;
    return u - rint(u);
}
inline doublev phase_fracv(doublev f, double x)
{
    doublev u = f * x;
    return u - rint(u);
}
#define PHASE_TO_REALV(fr) ((fr) * CLISAR_TWO_PI_D)
#define PHASE_TO_REAL(fr) ((fr) * CLISAR_TWO_PI_D)
#else
/* Float-float version: f = fh + fl, x = xh + xl (each pair ~48 significant bits).
 * p + e = fh * xh exactly (fma); p - rint(p) is exact because |p| < 2^23. Contraction is
 * switched off so the compiler cannot fuse p into p - rint(p) and count e twice. */
inline float phase_frac_ff(float fh, float fl, float xh, float xl)
{
#pragma OPENCL FP_CONTRACT OFF
    float p = fh * xh;
    float e = fma(fh, xh, -p);
    float t = e + (fh * xl + fl * xh);
    float r = p - rint(p);
    float u = r + t;
    return u - rint(u);
}
/* The same fraction kept as a float-float pair (hi, lo), |hi| <= 0.5, for positions that must
 * stay exact beyond float precision (NUFFT grid coordinates). */
inline float2 phase_frac_ff2(float fh, float fl, float xh, float xl)
{
#pragma OPENCL FP_CONTRACT OFF
    float p = fh * xh;
    float e = fma(fh, xh, -p);
    float t = e + (fh * xl + fl * xh);
    float r = p - rint(p);
    float u = r + t; /* TwoSum(r, t) */
    float bb = u - r;
    float lo = (r - (u - bb)) + (t - bb);
    return (float2)(u - rint(u), lo);
}
inline floatv phase_fracv_ff(floatv fh, floatv fl, float xh, float xl)
{
#pragma OPENCL FP_CONTRACT OFF
    floatv p = fh * xh;
    floatv e = fma(fh, (floatv)(xh), -p);
    floatv t = e + (fh * xl + fl * xh);
    floatv r = p - rint(p);
    floatv u = r + t;
    return u - rint(u);
}
/* Lane-wise over delays instead of frequencies: frac(f * x) for one frequency and VW delays,
 * returned as a float-float pair (hi in [-0.5, 0.5], lo). */
inline floatv phase_frac_ffx(float fh, float fl, floatv xh, floatv xl, floatv *lo)
{
#pragma OPENCL FP_CONTRACT OFF
    floatv p = fh * xh;
    floatv e = fma((floatv)(fh), xh, -p);
    floatv t = e + (fh * xl + fl * xh);
    floatv r = p - rint(p);
    floatv u = r + t;
    floatv bb = u - r;
    *lo = (r - (u - bb)) + (t - bb);
    return u - rint(u);
}
#define PHASE_TO_REALV(fr) ((fr) * (float)CLISAR_TWO_PI_D)
#define PHASE_TO_REAL(fr) ((fr) * (float)CLISAR_TWO_PI_D)
#endif

#include "turns.h"

#if REAL_DOUBLE
typedef V_(long) intv_t;
#define CONV_IV V_(convert_long)
#define CONV_IS convert_long
typedef long ints_t;
#else
typedef V_(int) intv_t;
#define CONV_IV V_(convert_int)
#define CONV_IS convert_int
typedef int ints_t;
#endif
/* returns sin(2 pi t), stores cos(2 pi t) in *c */
inline realv sincos_turnsv(realv t, realv *c)
{
    SINCOS_TURNS_BODY(realv, intv_t, t, c)
    SINCOS_TURNS_TAIL(realv, intv_t, CONV_IV, c)
}
inline real sincos_turns(real t, real *c)
{
    SINCOS_TURNS_BODY(real, ints_t, t, c)
    SINCOS_TURNS_TAIL(real, ints_t, CONV_IS, c)
}

#endif /* CLISAR_COMMON_H */
