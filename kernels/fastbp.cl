/* Range-compressed back-projection and its transpose (clisar/imaging/fastbp.py).
 *
 * backproject_interpolated: I[p] = sum over observed pulses n of
 *     exp(+j 2 pi k2c dR_n(p)) * Q_n(dR_n(p) K dk),
 * Q_n the pulse's baseband range profile (K samples per unambiguous range 1/dk, periodic),
 * interpolated at the pixel's range offset dR_n(p) = |l_n + q| - |l_n|, q = r_p a_n + x_p b_n.
 * project_interpolated: the exact transpose, each pixel's x_p exp(-j 2 pi k2c dR_n(p)) added
 * into the profile with the same taps (an FFT of the profile then gives the pixels' echo).
 *
 * Pixels come in blocks of 8 NB along one image row (range r0), in NB 8-wide vectors (dvec.h).
 * TAYLOR 1: per pulse, the block's reference pixel (r0, x0) gets the exact range
 * dR0 = |l + q0| - |l| in float64 without cancellation, and each pixel x0 + dx of the block
 *     dR = dR0 + dx (g + h dx / 2),  g = u.b,  h = (1 - g^2) / |l + q0|,  u = (l + q0) / |l + q0|,
 * the range's Taylor expansion along the row (b a unit vector; the host takes this form only where
 * the third-order term, <= |dx|^3 / (2 |l + q0|^2), is below 1e-6 cycles of the highest frequency).
 * The profile position t = dR K dk and the carrier phase k2c dR are split into their float64
 * reference parts (reduced exactly: an integer sample and a fraction of a cycle) and the pixels'
 * small increments, formed in the working precision. TAYLOR 0: every pixel's dR exactly, as
 * backprojection.cl does. The weights and the trigonometry run in the working precision, the
 * back-projection's sum over pulses in float64.
 *
 * Defines: REAL_DOUBLE 1 or 0 (working precision); DL, SPLIT_SINCOS (dvec.h); NB (2) vectors per
 * block; TAYLOR; LANE_GATHER (optional: the profile taps gathered lane by lane, for Oclgrind);
 * TAPS 4 (Lagrange cubic, taps floor(t)-1 .. floor(t)+2) or 8 (windowed sinc, taps floor(t)-3 ..
 * floor(t)+4, window exp(BETA (sqrt(1 - (x/4)^2) - 1))).
 * Common arguments: pose (NP, 10) double: l (3), a (3), b (3), |l|; rref, xref (NWI) double: each
 * block's reference pixel; dx (8 NB NWI) real: each pixel's cross-range offset from its block's
 * reference (metres); KDK = K dk (samples per metre of range); K2C the band centre's 2f/c (1/m).
 */
#pragma OPENCL EXTENSION cl_khr_fp64 : enable
#include "real.h"

#include "dvec.h"

#define TWO_PI 6.283185307179586
#define HALF_TAPS (TAPS / 2)
#if REAL_DOUBLE
#define VLOAD_R(g, p) VLOAD_DV(g, p)
#else
#define VLOAD_R(g, p) vload8(g, p)
#endif

#if TAPS != 4 && TAPS != 8
#error "TAPS must be 4 or 8"
#endif
/* TAYLOR: the block's reference for pulse pose P: exact range, the row's slope and curvature, and
 * the reduced reference parts of the profile position and the carrier phase */
#define BLOCK_REFERENCE(P, r0, x0)                                                          \
    const double qx_ = (r0) * (P)[3] + (x0) * (P)[6], qy_ = (r0) * (P)[4] + (x0) * (P)[7];  \
    const double qz_ = (r0) * (P)[5] + (x0) * (P)[8];                                       \
    const double ex_ = (P)[0] + qx_, ey_ = (P)[1] + qy_, ez_ = (P)[2] + qz_;                \
    const double e_ = sqrt(ex_ * ex_ + ey_ * ey_ + ez_ * ez_);                              \
    const double dr0_ = (2.0 * ((P)[0] * qx_ + (P)[1] * qy_ + (P)[2] * qz_) + (qx_ * qx_ + qy_ * qy_ + qz_ * qz_)) / (e_ + (P)[9]); \
    const double gx_ = (ex_ * (P)[6] + ey_ * (P)[7] + ez_ * (P)[8]) / e_;                   \
    const real slope = (real)gx_, half_curv = (real)(0.5 * (1.0 - gx_ * gx_) / e_);         \
    double t0_ = dr0_ * KDK;                                                                \
    t0_ -= K * floor(t0_ * inv_k);                                                          \
    const double i0d_ = floor(t0_);                                                         \
    const int i0 = (int)i0d_ - (HALF_TAPS - 1);                                             \
    const real f0 = (real)(t0_ - i0d_), kdk = (real)KDK, k2c = (real)K2C;                   \
    double c0_ = K2C * dr0_;                                                                \
    c0_ -= rint(c0_);                                                                       \
    const real cyc0 = (real)c0_;
/* the 8 lanes' profile position (first tap i, wrapped into [0, K), fraction f) and carrier
 * (c + j sn) for pixels at cross-range offsets d from the block's reference (pose P, reference
 * (r0, x0)): TAYLOR, from BLOCK_REFERENCE; otherwise each pixel's exact range */
#if TAYLOR
#define LANE_POSITIONS(d, P, r0, x0)                                                        \
    const realv inc_ = (d) * (slope + half_curv * (d)); /* dR - dR0 */                      \
    const realv t_ = f0 + inc_ * kdk;                                                       \
    const realv fl_ = RCALL(floor, t_);                                                     \
    const realv f = t_ - fl_;                                                               \
    int8 i = i0 + RTOI(fl_);                                                                \
    realv cyc_ = cyc0 + inc_ * k2c;                                                         \
    cyc_ -= RCALL(rint, cyc_);                                                              \
    realv c, sn;                                                                            \
    CARRIER_R(cyc_, sn, c);                                                 \
    i += select((int8)(0), (int8)(K), i < 0);                                               \
    i -= select((int8)(0), (int8)(K), i >= K);
#else
#define LANE_POSITIONS(d, P, r0, x0)                                                        \
    const dv xb_ = (x0) + TO_DV(d);                                                         \
    dv dr_;                                                                                 \
    DELTA_RANGE_DV(dr_, (dv)(r0), xb_, P);                                                  \
    dv t_ = dr_ * KDK;                                                                      \
    t_ -= K * FLOOR_DV(t_ * inv_k);                                                         \
    const dv fl_ = FLOOR_DV(t_);                                                            \
    const realv f = TO_REALV(t_ - fl_);                                                     \
    int8 i = D2I(fl_) - (HALF_TAPS - 1);                                                    \
    dv cyc_ = K2C * dr_;                                                                    \
    cyc_ -= RINT_DV(cyc_);                                                                  \
    realv c, sn;                                                                            \
    CARRIER_R(TO_REALV(cyc_), sn, c);                                               \
    i += select((int8)(0), (int8)(K), i < 0);                                               \
    i -= select((int8)(0), (int8)(K), i >= K);
#endif
/* the 8 lanes' tap weights w[0 .. TAPS-1] at fractions f */
#if TAPS == 4
#define LANE_WEIGHTS(f)                                                                     \
    realv w[4];                                                                             \
    w[0] = -(f) * ((f) - 1) * ((f) - 2) / 6;                                                \
    w[1] = ((f) + 1) * ((f) - 1) * ((f) - 2) / 2;                                           \
    w[2] = -((f) + 1) * (f) * ((f) - 2) / 2;                                                \
    w[3] = ((f) + 1) * (f) * ((f) - 1) / 6;
#else
/* sinc(j - f) = sin(pi (j - f)) / (pi (j - f)), sin(pi (j - f)) = (-1)^(j+1) sin(pi f): one sine
 * (sinpi: accurate as f -> 1) for all taps; the tap at x = 0 (f = 0) takes 1 */
#define LANE_WEIGHTS(f)                                                                     \
    realv w[8];                                                                             \
    {                                                                                       \
        const realv sf_ = RCALL(sinpi, f);                                                  \
        for (int j = 0; j < 8; ++j) {                                                       \
            const realv xj = (realv)(j - 3) - (f);                                          \
            const realv sinc = (xj == (realv)(0)) ? (realv)(1)                              \
                               : ((j & 1) ? (realv)(-1) : (realv)(1)) * sf_ / ((realv)(M_PI) * xj); \
            const realv u = xj * (realv)(0.25), m = (realv)(1) - u * u;                     \
            w[j] = sinc * RCALL(exp, (realv)(BETA) * (RCALL(sqrt, (m < (realv)(0)) ? (realv)(0) : m) - (realv)(1))); \
        }                                                                                   \
    }
#endif
/* GATHER: vr + j vi = sum over taps j of w[j] s[i + j] (indices wrapped into [0, K)), the 8 lanes'
 * samples loaded into vectors (whole-vector arithmetic, no per-lane extraction); SCATTER(k) adds
 * w[j] (cr + j ci) of lane k to its taps */
#if defined(LANE_GATHER) && LANE_GATHER
/* the same sum lane by lane (set for the Oclgrind simulator only, whose uninitialised-value
 * check crashes on the vectors built from eight loads) */
#define GATHER_LANE(k)                                                                      \
    for (int j = 0; j < TAPS; ++j) {                                                        \
        const real2 a_ = s[TAP_INDEX(k, j)];                                                \
        vr.s##k += w[j].s##k * a_.x;                                                        \
        vi.s##k += w[j].s##k * a_.y;                                                        \
    }
#define GATHER LANES(GATHER_LANE)
#else
#define GATHER                                                                              \
    for (int j = 0; j < TAPS; ++j) {                                                        \
        int8 ij_ = i + j;                                                                   \
        ij_ -= select((int8)(0), (int8)(K), ij_ >= K);                                      \
        const real2 a0_ = s[ij_.s0], a1_ = s[ij_.s1], a2_ = s[ij_.s2], a3_ = s[ij_.s3];     \
        const real2 a4_ = s[ij_.s4], a5_ = s[ij_.s5], a6_ = s[ij_.s6], a7_ = s[ij_.s7];     \
        vr += w[j] * (realv)(a0_.x, a1_.x, a2_.x, a3_.x, a4_.x, a5_.x, a6_.x, a7_.x);       \
        vi += w[j] * (realv)(a0_.y, a1_.y, a2_.y, a3_.y, a4_.y, a5_.y, a6_.y, a7_.y);       \
    }
#endif
#define TAP_INDEX(k, j) (i.s##k + (j) - ((i.s##k + (j) >= K) ? K : 0))
#define SCATTER(k)                                                                          \
    for (int j = 0; j < TAPS; ++j)                                                          \
        s[TAP_INDEX(k, j)] += w[j].s##k * (real2)(cr.s##k, ci.s##k);
#define LANES(OP) OP(0) OP(1) OP(2) OP(3) OP(4) OP(5) OP(6) OP(7)

/* one 8-pixel half of a block for pose P: (re, im) += the carrier times the interpolated profile
 * s at the lanes' ranges */
#define ACCUMULATE(d, re, im)                                                               \
    {                                                                                       \
        LANE_POSITIONS(d, P, r0, x0)                                                        \
        LANE_WEIGHTS(f)                                                                     \
        realv vr = (realv)(0), vi = (realv)(0);                                             \
        GATHER                                                                              \
        re += TO_DV(vr * c - vi * sn);                                                      \
        im += TO_DV(vr * sn + vi * c);                                                      \
    }
#if NB != 2
#error "NB must be 2 (the block's two halves)"
#endif

/* Q (NP, K) real2 profiles; out (2 NPIX) double: real parts, then imaginary parts. One block per
 * work-item. */
__kernel void backproject_interpolated(__global const real2 *Q, __global const double *pose,
                                       __global const double *rref, __global const double *xref,
                                       __global const real *dx, const int NWI, const int NP, const int K,
                                       const double KDK, const double K2C, __global double *out)
{
    const int g = get_global_id(0);
    if (g >= NWI)
        return;
    const int npix = 8 * NB * NWI;
    const double r0 = rref[g], x0 = xref[g];
    const double inv_k = 1.0 / K;
    /* the two 8-pixel halves of the block as named variables, not private arrays of vectors */
    const realv d0 = VLOAD_R(NB * g, dx), d1 = VLOAD_R(NB * g + 1, dx);
    dv re0 = (dv)(0.0), im0 = (dv)(0.0), re1 = (dv)(0.0), im1 = (dv)(0.0);
    for (int n = 0; n < NP; ++n) {
        __global const double *P = pose + 10 * n;
        __global const real2 *s = Q + (size_t)n * (size_t)K;
#if TAYLOR
        BLOCK_REFERENCE(P, r0, x0)
#endif
        ACCUMULATE(d0, re0, im0)
        ACCUMULATE(d1, re1, im1)
    }
    VSTORE_DV(re0, NB * g, out);
    VSTORE_DV(re1, NB * g + 1, out);
    VSTORE_DV(im0, NB * g, out + npix);
    VSTORE_DV(im1, NB * g + 1, out + npix);
}

/* The transpose: each work-item owns one pulse's profile (P_n, K samples, zeroed by the caller)
 * and adds every pixel's x_p exp(-j 2 pi k2c dR_n(p)) times each tap weight at its taps, so that
 * an FFT of the profile gives the interpolated echo of the pixels (clisar/imaging/fastbp.py).
 * Arguments: X (2 NPIX) real: the pixels' real parts, then imaginary parts, in the blocks'
 * layout; pose, rref, xref, dx as above; Pn (NP, K) real2. */
__kernel void project_interpolated(__global const real *X, __global const double *pose,
                                   __global const double *rref, __global const double *xref,
                                   __global const real *dx, const int NWI, const int NP, const int K,
                                   const double KDK, const double K2C, __global real2 *Pn)
{
    const int n = get_global_id(0);
    if (n >= NP)
        return;
    const int npix = 8 * NB * NWI;
    const double inv_k = 1.0 / K;
    __global const double *P = pose + 10 * n;
    __global real2 *s = Pn + (size_t)n * (size_t)K;
    for (int g = 0; g < NWI; ++g) {
        const double r0 = rref[g], x0 = xref[g];
#if TAYLOR
        BLOCK_REFERENCE(P, r0, x0)
#endif
        for (int b = 0; b < NB; ++b) {
            const realv d = VLOAD_R(NB * g + b, dx);
            LANE_POSITIONS(d, P, r0, x0)
            LANE_WEIGHTS(f)
            const realv xr = VLOAD_R(NB * g + b, X), xi = VLOAD_R(NB * g + b, X + npix);
            const realv cr = xr * c + xi * sn, ci = xi * c - xr * sn;
            LANES(SCATTER)
        }
    }
}
