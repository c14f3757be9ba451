/* Range alignment and phase autofocus on (R rows, N columns) complex arrays: rows are range bins,
 * columns pulses; the FFTs between these kernels are the provider's 1-D transforms along rows
 * (clisar/imaging/autofocus.py), or on a CPU the kernels' own (AF_FUSED). Every kernel loops over its items (elements, rows or columns)
 * with a grid stride, so the host picks the launch size that suits the device: a few long-running
 * work-items on a CPU, where each work-item has a fixed cost, one item each on a GPU. Reductions
 * run per row or per column inside one work-item, so no atomics are needed; sums run in the
 * working precision per row / column and in double on the host across them.
 *
 * Defines: REAL_DOUBLE (1: double, 0: float); AF_FUSED (1: also the kernels that run their own
 * transforms along the rows, af_row_fft's users).
 */
#if REAL_DOUBLE
#pragma OPENCL EXTENSION cl_khr_fp64 : enable
#endif
#include "real.h"

/* the entropy's logarithm: the native one in single precision (on PoCL as accurate as log, 0.57 ulp,
 * at half the cost; elsewhere its accuracy is the driver's, checked against the NumPy twin where
 * the tests run), log in double */
#if REAL_DOUBLE
#define AF_LOG log
#define AF_EXPM1(x, near1) expm1(x)
#else
#define AF_LOG native_log
/* exp(x) - 1 for the Renyi terms: native_exp (half the cost of the whole evaluation, measured) unless
 * the order is near 1, where the term is small and only expm1 keeps its digits */
#define AF_EXPM1(x, near1) ((near1) ? expm1(x) : native_exp(x) - (real)1)
#endif

#define ITEMS(i, count) for (int i = get_global_id(0); i < (count); i += get_global_size(0))

inline real2 cmul(const real2 a, const real2 b) { return (real2)(a.x * b.x - a.y * b.y, a.x * b.y + a.y * b.x); }
inline real2 cmulc(const real2 a, const real2 b) { return (real2)(a.x * b.x + a.y * b.y, a.y * b.x - a.x * b.y); } /* a conj(b) */

/* The entropy terms of a unit-energy image's intensity i > 0 (clisar/imaging/autofocus.py): returns
 * the term of the row sum and sets *w to the weight of the gradient (dH/di = -s w up to a constant).
 * Shannon (renyi 0): i ln i and 1 + ln i. Renyi of order a in [0.5, 1) (renyi 1): with
 * e = expm1((a - 1) ln i) = i^(a - 1) - 1, the term i e (the sum of i^a less the energy, which keeps
 * its precision as a -> 1, where the sum itself is 1 to within rounding) and e / (a - 1), which tends
 * to ln i */
inline real af_entropy_term(const real i, const int renyi, const real order, real *w) {
    const real l = AF_LOG(i);
    if (!renyi) {
        *w = (real)1 + l;
        return i * l;
    }
    const real e = AF_EXPM1((order - (real)1) * l, fabs(order - (real)1) < (real)0.05);
    *w = e / (order - (real)1);
    return i * e;
}

/* out[r, n] = g[r, n] * v[n], a row each */
__kernel void af_scale_columns(const int R, const int N, __global const real2 *g, __global const real2 *v,
                               __global real2 *out) {
    ITEMS(r, R) {
        for (int n = 0; n < N; ++n) out[r * N + n] = cmul(g[r * N + n], v[n]);
    }
}

/* The minimum-entropy pass over a batch of images (R rows of x), per row r: sums[2r] = sum |x|^2,
 * sums[2r+1] = the sum of af_entropy_term (zero where |x| = 0), and the weighted image w x of the
 * step (x where x = 0): with the data scaled to unit energy, |x|^2 is already the normalised
 * intensity (a unit-modulus phase correction keeps every image's energy) */
__kernel void af_entropy_pass(const int R, const int N, const int renyi, const real order,
                              __global const real2 *x, __global real *sums, __global real2 *w) {
    ITEMS(r, R) {
        real s = 0, t = 0;
        for (int n = 0; n < N; ++n) {
            const real2 a = x[r * N + n];
            const real i = a.x * a.x + a.y * a.y;
            real wi = 1;
            if (i > 0) t += af_entropy_term(i, renyi, order, &wi);
            s += i;
            w[r * N + n] = a * wi;
        }
        sums[2 * r] = s;
        sums[2 * r + 1] = t;
    }
}

#if AF_FUSED  /* the kernels that transform their rows themselves (a CPU's path) */
/* A row's unitary DFT in place, radix 2 (N a power of two, at most AF_MAX_ROW): tw[k] =
 * exp(-2 pi j k / N) for k < N/2 (formed in double on the host); inverse: the conjugate kernel */
#define AF_MAX_ROW 2048
inline void af_row_fft(real2 *a, const int N, __global const real2 *tw, const int inverse) {
    for (int i = 1, j = 0; i < N; ++i) {
        int bit = N >> 1;
        for (; j & bit; bit >>= 1) j ^= bit;
        j ^= bit;
        if (i < j) {
            const real2 t = a[i];
            a[i] = a[j];
            a[j] = t;
        }
    }
    for (int len = 2; len <= N; len <<= 1) {
        const int hl = len >> 1, stride = N / len;
        for (int i = 0; i < N; i += len)
            for (int k = 0; k < hl; ++k) {
                real2 w = tw[k * stride];
                if (inverse) w.y = -w.y;
                const real2 u = a[i + k], v = cmul(a[i + k + hl], w);
                a[i + k] = u + v;
                a[i + k + hl] = u - v;
            }
    }
    const real scale = rsqrt((real)N);
    for (int n = 0; n < N; ++n) a[n] *= scale;
}

/* A minimum-entropy evaluation in one pass over the rows (for a CPU, where a launch costs more
 * than these transforms): row r images profile r with the phasors v, x = F^H(g[r] v), sums its
 * entropy terms (as af_entropy_pass) and transforms the weighted row w x back into b: what
 * af_scale_columns, an inverse FFT, af_entropy_pass and a forward FFT do in four launches */
__kernel void af_me_rows(const int R, const int N, const int renyi, const real order,
                         __global const real2 *g, __global const real2 *v, __global const real2 *tw,
                         __global real *sums, __global real2 *b) {
    real2 a[AF_MAX_ROW];
    ITEMS(r, R) {
        __global const real2 *gr = g + r * N;
        for (int n = 0; n < N; ++n) a[n] = cmul(gr[n], v[n]);
        af_row_fft(a, N, tw, 1);
        real s = 0, t = 0;
        for (int n = 0; n < N; ++n) {
            const real i = a[n].x * a[n].x + a[n].y * a[n].y;
            real wi = 1;
            if (i > 0) t += af_entropy_term(i, renyi, order, &wi);
            s += i;
            a[n] *= wi;
        }
        sums[2 * r] = s;
        sums[2 * r + 1] = t;
        af_row_fft(a, N, tw, 0);
        for (int n = 0; n < N; ++n) b[r * N + n] = a[n];
    }
}

#endif

/* per column n: z[n] = sum_r b[r, n] conj(g[r, n]), b the transformed weighted image: the
 * entropy's gradient along the phases is -2 s Im(v[n] conj(z[n])) (clisar/imaging/autofocus.py) */
__kernel void af_me_z(const int R, const int N, __global const real2 *g, __global const real2 *b,
                      __global real2 *z) {
    ITEMS(n, N) {
        real2 acc = (real2)(0, 0);
        for (int r = 0; r < R; ++r) acc += cmulc(b[r * N + n], g[r * N + n]);
        z[n] = acc;
    }
}

/* per row r: the column of its largest |x|^2 and that value */
__kernel void af_row_peak(const int R, const int N, __global const real2 *x, __global int *peak,
                          __global real *strength) {
    ITEMS(r, R) {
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
}

/* PGA's rows: keep[r] = 1 for the K rows of largest strength (ties: the lower row first) */
__kernel void af_pga_keep(const int R, const int K, __global const real *strength, __global int *keep) {
    ITEMS(r, R) {
        const real s = strength[r];
        int rank = 0;
        for (int q = 0; q < R; ++q) {
            const real t = strength[q];
            rank += (t > s) || (t == s && q < r);
        }
        keep[r] = rank < K;
    }
}

/* PGA's averaged intensity of the kept rows, each circularly shifted to put its peak at N/2:
 * out[k] = sum_r keep[r] |x[r, (k + peak[r] - N/2) mod N]|^2 */
__kernel void af_centred_power(const int R, const int N, __global const real2 *x, __global const int *peak,
                               __global const int *keep, __global real *out) {
    ITEMS(k, N) {
        real s = 0;
        for (int r = 0; r < R; ++r) {
            if (!keep[r]) continue;
            int src = (k + peak[r] - N / 2) % N;
            if (src < 0) src += N;
            const real2 a = x[r * N + src];
            s += a.x * a.x + a.y * a.y;
        }
        out[k] = s;
    }
}

/* PGA's window (one work-item): width[0] = N at iteration 1, else the -10 dB extent of avg
 * (2 max(d, 2) + 1, d the farthest such column from N/2), at most width[1] and at least 5;
 * width[1] = max(width[0] / 2, 5), the next iteration's bound */
__kernel void af_pga_width(const int N, const int it, __global const real *avg, __global int *width) {
    if (get_global_id(0) != 0) return;
    int w = N;
    if (it > 1) {
        real top = 0;
        for (int k = 0; k < N; ++k) top = fmax(top, avg[k]);
        int d = 2;
        for (int k = 0; k < N; ++k) {
            const int e = k - N / 2;
            if (avg[k] >= top * (real)0.1) d = max(d, (int)abs(e)); /* the builtin: a select the compiler may turn into an intrinsic some devices lack */
        }
        w = max(min(width[1], 2 * d + 1), 5);
    }
    width[0] = w;
    width[1] = max(w / 2, 5);
}

/* PGA's centring: y[r, k] = x[r, (k + peak[r] - N/2) mod N] for the kept rows, inside the window
 * |k - N/2| <= width[0] / 2; zero elsewhere and on the other rows (a row each) */
__kernel void af_center_window(const int R, const int N, __global const int *width, __global const real2 *x,
                               __global const int *peak, __global const int *keep, __global real2 *y) {
    const int halfw = width[0] / 2;
    ITEMS(r, R) {
        int src = (peak[r] - N / 2) % N;  /* the source of column 0 */
        if (src < 0) src += N;
        for (int k = 0; k < N; ++k, src = src + 1 == N ? 0 : src + 1)
            y[r * N + k] = keep[r] && abs(k - N / 2) <= halfw ? x[r * N + src] : (real2)(0, 0);
    }
}

#if AF_FUSED
/* PGA in one pass over the rows (a CPU's path, N a power of two up to AF_MAX_ROW): the image row
 * x[r] = F^H(g[r] v) with its peak column and intensity (af_scale_columns, an inverse FFT and
 * af_row_peak in one launch) */
__kernel void af_pga_image_rows(const int R, const int N, __global const real2 *g, __global const real2 *v,
                                __global const real2 *tw, __global real2 *x, __global int *peak,
                                __global real *strength) {
    real2 a[AF_MAX_ROW];
    ITEMS(r, R) {
        for (int n = 0; n < N; ++n) a[n] = cmul(g[r * N + n], v[n]);
        af_row_fft(a, N, tw, 1);
        int best = 0;
        real top = -1;
        for (int n = 0; n < N; ++n) {
            const real i = a[n].x * a[n].x + a[n].y * a[n].y;
            if (i > top) { top = i; best = n; }
            x[r * N + n] = a[n];
        }
        peak[r] = best;
        strength[r] = top;
    }
}

/* ... and the kept rows centred, windowed (af_center_window) and transformed back (a forward FFT)
 * into y, in one launch */
__kernel void af_pga_back_rows(const int R, const int N, __global const int *width, __global const real2 *x,
                               __global const int *peak, __global const int *keep, __global const real2 *tw,
                               __global real2 *y) {
    real2 a[AF_MAX_ROW];
    const int halfw = width[0] / 2;
    ITEMS(r, R) {
        int src = (peak[r] - N / 2) % N;
        if (src < 0) src += N;
        for (int k = 0; k < N; ++k, src = src + 1 == N ? 0 : src + 1)
            a[k] = keep[r] && abs(k - N / 2) <= halfw ? x[r * N + src] : (real2)(0, 0);
        af_row_fft(a, N, tw, 0);
        for (int k = 0; k < N; ++k) y[r * N + k] = a[k];
    }
}

#endif

/* PGA's phase differences between consecutive observed pulses: out[j] = sum_r y[r, idx[j+1]] conj(y[r, idx[j]]) */
__kernel void af_column_lag(const int R, const int N, const int J, __global const int *idx, __global const real2 *y,
                            __global real2 *out) {
    ITEMS(j, J) {
        const int a = idx[j + 1], b = idx[j];
        real2 acc = (real2)(0, 0);
        for (int r = 0; r < R; ++r) acc += cmulc(y[r * N + a], y[r * N + b]);
        out[j] = acc;
    }
}

/* Range alignment: the spectrum of the summed intensity profile of P pulses, each moved s[p] bins,
 * from the pulses' intensity autocorrelations lags[p, nu] (nu = 0..M-1, the only non-zero lags of
 * a profile with M frequencies): out[nu] = sum_p lags[p, nu] exp(+j 2 pi nu s[p] / M), out[L - nu]
 * its conjugate (the profile is real), zero elsewhere; an inverse FFT of length L gives the
 * profile oversampled L / M times. An item is a run of AF_RUN lags: along it the exponential
 * advances by one complex product, from an exact value at the run's start (so the recurrence's
 * rounding never grows past AF_RUN steps). */
#define AF_RUN 32
__kernel void af_profile_spectrum(const int M, const int P, const int L, __global const real2 *lags,
                                  __global const real *s, __global real2 *out) {
    ITEMS(c, (M + AF_RUN - 1) / AF_RUN) {
        const int nu0 = c * AF_RUN, len = min(AF_RUN, M - nu0);
        real2 acc[AF_RUN];
        for (int j = 0; j < AF_RUN; ++j) acc[j] = (real2)(0, 0);
        for (int p = 0; p < P; ++p) {
            real step_cyc = s[p] / (real)M, cyc = (real)nu0 * step_cyc;  /* |cyc| < M: a few ulps of a cycle */
            step_cyc -= rint(step_cyc);
            cyc -= rint(cyc);
            /* sin and cos, not sincos with a private pointer: two per run and pulse, and portable to
             * the simulator (Oclgrind's uninitialised-value check aborts on sincos into private memory) */
            const real a0 = (real)(2 * M_PI_F) * cyc, a1 = (real)(2 * M_PI_F) * step_cyc;
            real2 e = (real2)(cos(a0), sin(a0));
            const real2 turn = (real2)(cos(a1), sin(a1));
            __global const real2 *lp = lags + p * M + nu0;
            for (int j = 0; j < len; ++j) {
                acc[j] += cmul(lp[j], e);
                e = cmul(e, turn);
            }
        }
        for (int j = 0; j < len; ++j) {
            out[nu0 + j] = acc[j];
            if (nu0 + j > 0) out[L - nu0 - j] = (real2)(acc[j].x, -acc[j].y);
        }
    }
    ITEMS(k, L - 2 * M + 1) out[M + k] = (real2)(0, 0);
}
