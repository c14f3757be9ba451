/* Shared by common.h and dvec.h: the polynomial sin and cos of a phase in turns. The includer
 * defines REAL_DOUBLE. */
#ifndef CLISAR_TURNS_H
#define CLISAR_TURNS_H
#ifndef CLISAR_TWO_PI_D
#define CLISAR_TWO_PI_D 6.283185307179586476925286766559
#endif
/* sin and cos of 2*pi*t for t in [-0.5, 0.5] cycles, as inline polynomials.
 * Why not the built-in sincos: on CPU drivers a vector sincos is often evaluated lane by lane
 * (~18 cycles per lane on PoCL), which would dominate the echo. The argument is already reduced
 * to a fraction of a cycle, so one more exact step (quarter turns: r = t - q/4 is exact) leaves
 * |x| = 2*pi*|r| <= pi/4, where Taylor series of modest degree reach the working precision:
 * truncation 2e-9 (float, degree 9/10) and 2e-17 (double, degree 15/16). Everything here is
 * plain arithmetic and select(), so it vectorises fully. */
#if REAL_DOUBLE
#define SINCOS_TURNS_BODY(T, IT, t, c)                                                         \
    T q = rint((T)4 * (t));                                                                     \
    T x = ((t) - (T)0.25 * q) * (T)CLISAR_TWO_PI_D;                                             \
    T x2 = x * x;                                                                               \
    T sp = x * ((T)1 + x2 * ((T)(-1.0 / 6) + x2 * ((T)(1.0 / 120) + x2 * ((T)(-1.0 / 5040)       \
           + x2 * ((T)(1.0 / 362880) + x2 * ((T)(-1.0 / 39916800) + x2 * ((T)(1.0 / 6227020800.0) \
           + x2 * (T)(-1.0 / 1307674368000.0))))))));                                           \
    T cp = (T)1 + x2 * ((T)(-0.5) + x2 * ((T)(1.0 / 24) + x2 * ((T)(-1.0 / 720)                 \
           + x2 * ((T)(1.0 / 40320) + x2 * ((T)(-1.0 / 3628800) + x2 * ((T)(1.0 / 479001600.0)   \
           + x2 * ((T)(-1.0 / 87178291200.0) + x2 * (T)(1.0 / 20922789888000.0))))))));
#else
#define SINCOS_TURNS_BODY(T, IT, t, c)                                                         \
    T q = rint((T)4 * (t));                                                                     \
    T x = ((t) - (T)0.25f * q) * (T)6.2831853071795865f;                                        \
    T x2 = x * x;                                                                               \
    T sp = x * ((T)1 + x2 * ((T)(-1.0f / 6) + x2 * ((T)(1.0f / 120) + x2 * ((T)(-1.0f / 5040)    \
           + x2 * (T)(1.0f / 362880)))));                                                       \
    T cp = (T)1 + x2 * ((T)(-0.5f) + x2 * ((T)(1.0f / 24) + x2 * ((T)(-1.0f / 720)              \
           + x2 * ((T)(1.0f / 40320) + x2 * (T)(-1.0f / 3628800)))));
#endif
/* quadrant q (mod 4): 0: (cos, sin) = (cp, sp); 1: (-sp, cp); 2: (-cp, -sp); 3: (sp, -cp).
 * select() takes the lane's integer type; for scalars it tests != 0, for vectors the sign bit,
 * and comparisons give 1 and -1 respectively, so one body serves both. */
#define SINCOS_TURNS_TAIL(T, IT, CONV, c)                                                       \
    IT qi = CONV(q) & 3;                                                                        \
    IT odd = (IT)((qi & 1) != 0);                                                               \
    T cs = select(cp, sp, odd);                                                                 \
    T sn = select(sp, cp, odd);                                                                 \
    cs = select(cs, -cs, (IT)((qi == 1) | (qi == 2)));                                          \
    sn = select(sn, -sn, (IT)(qi >= 2));                                                        \
    *(c) = cs;                                                                                  \
    return sn;

#endif /* CLISAR_TURNS_H */
