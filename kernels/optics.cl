/* Physical-optics amplitudes of flat facets (clisar/optics.py has the derivation and the NumPy twin).
 *
 * Defines expected (set by clisar/optics.py):
 *   REAL_DOUBLE  1: double arithmetic and complex128 output; 0: float and complex64.
 *
 * One work-item per (facet k = get_global_id(0), pulse n = get_global_id(1)):
 *   q = -2k l,  alpha = q.e1,  beta = q.e2,  shift = q.(v0 - r_c),  lit = max(0, -n.l)
 *   a[n, k] = c0 * lit * 2A * exp(j shift) * S(alpha, beta)
 *   S(a, b) = j (phi(a) - phi(b)) / (b - a),  phi(x) = (e^{jx} - 1)/(jx)
 * with Taylor series where x or a - b is small. facets[k] holds 13 reals: v0 - r_c (3), e1 (3),
 * e2 (3), the outward unit normal (3), the area (1); los[n] the unit line of sight (3), body
 * frame. Inputs are offsets from the facet's centroid, so the phases stay small numbers.
 */
#if REAL_DOUBLE
#pragma OPENCL EXTENSION cl_khr_fp64 : enable
#endif
#include "real.h"

#define SMALL ((real)1e-3)
#define CLOSE ((real)1e-2)

inline real2 cmul(real2 a, real2 b) { return (real2)(a.x * b.x - a.y * b.y, a.x * b.y + a.y * b.x); }

/* phi(x) = (e^{jx} - 1)/(jx) = sin(x)/x + j 2 sin^2(x/2)/x */
inline real2 phi(real x)
{
    if (fabs(x) < SMALL)
        return (real2)(1 - x * x / 6, x / 2 - x * x * x / 24);
    real h = sin(x / 2);
    return (real2)(sin(x) / x, 2 * h * h / x);
}

/* phi'(x) = ((x cos x - sin x) + j (x sin x + cos x - 1)) / x^2 */
inline real2 dphi(real x)
{
    if (fabs(x) < 10 * SMALL)
        return (real2)(-x / 3 + x * x * x / 30, (real)0.5 - x * x / 8);
    real c = cos(x), s = sin(x);
    return (real2)((x * c - s) / (x * x), (x * s + c - 1) / (x * x));
}

inline real2 simplex(real a, real b)
{
    if (fabs(a - b) < CLOSE) { /* the midpoint's error (a - b)^2/24 is absolute, as the quotient's loss */
        real2 d = dphi((real)0.5 * (a + b)); /* -j phi'(m) */
        return (real2)(d.y, -d.x);
    }
    real2 diff = phi(a) - phi(b);
    real inv = 1 / (b - a);
    return (real2)(-diff.y * inv, diff.x * inv); /* j diff / (b - a) */
}

__kernel void po_amplitudes(__global const real *facets, __global const real *los, __global real *out,
                            const real k2, const real c0, const int n_facets, const int n_pulses)
{
    const int k = get_global_id(0);
    const int n = get_global_id(1);
    if (k >= n_facets || n >= n_pulses)
        return;
    __global const real *f = facets + 13 * k;
    const real lx = los[3 * n], ly = los[3 * n + 1], lz = los[3 * n + 2];
    const real lit = fmax((real)0, -(f[9] * lx + f[10] * ly + f[11] * lz));
    real2 a = (real2)(0, 0);
    if (lit > 0) {
        const real qx = -k2 * lx, qy = -k2 * ly, qz = -k2 * lz;
        const real shift = qx * f[0] + qy * f[1] + qz * f[2];
        const real alpha = qx * f[3] + qy * f[4] + qz * f[5];
        const real beta = qx * f[6] + qy * f[7] + qz * f[8];
        const real2 rot = (real2)(cos(shift), sin(shift));
        a = cmul(rot, simplex(alpha, beta)) * (c0 * lit * 2 * f[12]);
    }
    const long i = (long)n * n_facets + k;
    out[2 * i] = a.x;
    out[2 * i + 1] = a.y;
}
