/* dv: 8 pixels' doubles in the lanes of a double8, for kernels that image 8 pixels per work-item
 * (backprojection.cl, fastbp.cl); realv: the same lanes in the working precision (REAL_DOUBLE).
 * DL 8 or 4: double lanes per builtin call, the device's native double width (AVX2: 4, so 8-wide
 * double vectors go to sqrt, rint, floor, conversions and loads as two halves; the arithmetic on
 * them is the same either way). The includer enables cl_khr_fp64 and defines REAL_DOUBLE and DL. */
#ifndef CLISAR_DVEC_H
#define CLISAR_DVEC_H
typedef double8 dv;
#if DL == 8
#define VLOAD_DV(g, p) vload8(g, p)
#define VSTORE_DV(v, g, p) vstore8(v, g, p)
#define SQRT_DV(v) sqrt(v)
#define RINT_DV(v) rint(v)
#define FLOOR_DV(v) floor(v)
#define D2I(v) convert_int8(v)
#define F2D(v) convert_double8(v)
#define D2F(v) convert_float8(v)
#elif DL == 4
#define VLOAD_DV(g, p) ((dv)(vload4(2 * (g), p), vload4(2 * (g) + 1, p)))
#define VSTORE_DV(v, g, p) (vstore4((v).lo, 2 * (g), p), vstore4((v).hi, 2 * (g) + 1, p))
#define SQRT_DV(v) ((dv)(sqrt((v).lo), sqrt((v).hi)))
#define RINT_DV(v) ((dv)(rint((v).lo), rint((v).hi)))
#define FLOOR_DV(v) ((dv)(floor((v).lo), floor((v).hi)))
#define D2I(v) ((int8)(convert_int4((v).lo), convert_int4((v).hi)))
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
/* sn = sin(2 pi cyc), c = cos(2 pi cyc) for realv cycles cyc in [-1/2, 1/2]. Single precision:
 * the polynomials of turns.h (plain arithmetic and select(), fully vectorised), cheaper than the
 * builtin sincos on CPU drivers, within float32's rounding. Double: the builtin (a double8
 * function argument would change the ABI without AVX-512). BUILTIN_CARRIER: the builtin in
 * single precision too. */
#include "turns.h"
#if REAL_DOUBLE || (defined(BUILTIN_CARRIER) && BUILTIN_CARRIER)
#define CARRIER_R(cyc, sn, c) SINCOS_R((real)(CLISAR_TWO_PI_D) * (cyc), sn, c)
#else
#define CARRIER_R(cyc, sn, c)                                                               \
    {                                                                                       \
        SINCOS_TURNS_BODY(float8, int8, cyc, c)                                             \
        const int8 qi_ = convert_int8(q) & 3, odd_ = (qi_ & 1) != 0;                        \
        const float8 c0_ = select(cp, sp, odd_), s0_ = select(sp, cp, odd_);                \
        c = select(c0_, -c0_, (qi_ == 1) | (qi_ == 2));                                     \
        sn = select(s0_, -s0_, qi_ >= 2);                                                   \
    }
#endif
/* dr = |l + q| - |l| for the lanes' pixels q = r a + x b, pose P = l (3), a (3), b (3), |l| (body
 * frame rotated to the pulse; metres), formed in float64 without cancellation as
 * (2 l.q + q.q) / (|l + q| + |l|): exact to ~1e-15 m at any range, GEO included. A macro, not a
 * function: double8 arguments of non-builtin functions change the ABI without AVX-512. */
#define DELTA_RANGE_DV(dr, r, x, P)                                                         \
    {                                                                                       \
        const dv qx_ = (r) * (P)[3] + (x) * (P)[6], qy_ = (r) * (P)[4] + (x) * (P)[7];     \
        const dv qz_ = (r) * (P)[5] + (x) * (P)[8];                                         \
        const dv ex_ = (P)[0] + qx_, ey_ = (P)[1] + qy_, ez_ = (P)[2] + qz_;                \
        const dv num_ = 2.0 * ((P)[0] * qx_ + (P)[1] * qy_ + (P)[2] * qz_) + (qx_ * qx_ + qy_ * qy_ + qz_ * qz_); \
        dr = num_ / (SQRT_DV(ex_ * ex_ + ey_ * ey_ + ez_ * ez_) + (P)[9]);                \
    }
/* fn(v) for a one-argument builtin on a realv, in halves where doubles are 4 lanes wide; RTOI: a
 * realv's lanes as int8 (truncation) */
#if REAL_DOUBLE && DL == 4
#define RCALL(fn, v) ((realv)(fn((v).lo), fn((v).hi)))
#else
#define RCALL(fn, v) fn(v)
#endif
#if REAL_DOUBLE
#define RTOI(v) D2I(v)
#else
#define RTOI(v) convert_int8(v)
#endif
#endif
