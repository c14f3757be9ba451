/* Polar-format imaging: a 2-D non-uniform FFT between the polar k-space samples of an ISAR
 * aperture and a uniform image grid (docs/numerics.md §7), and the Toeplitz form of its normal
 * operator for the sparse solvers.
 *
 * Type 1 (samples -> image):  f[i', j'] = sum_k c_k exp(+j (i' tr_k + j' tx_k)),
 * type 2 (image -> samples):  c_k       = sum_{i', j'} f[i', j'] exp(-j (i' tr_k + j' tx_k)),
 * modes i' in [-R/2, R - R/2), j' in [-C/2, C - C/2), angles t in [-pi, pi). Both go through a
 * GR x GC fine grid (powers of two >= 2R, 2C): spreading / interpolation with the separable
 * exponential-of-semicircle kernel phi(z) = exp(BETA (sqrt(1 - (2z/W)^2) - 1)), |z| <= W/2, a
 * unitary FFT (the provider's, between the kernels here), and division by phi's transform.
 *
 * Sample positions come from the host (formed in float64 there): the first grid cell of each
 * sample's support, base_k = (row, col) (any integers; the grid wraps), and the offsets
 * z0_k = base_k - u_k of that cell from the sample's grid position u_k, so that tap j sits at
 * z = z0 + j without float rounding of large grid coordinates.
 *
 * Spreading without atomics: one work-item owns a TILE x TILE block of the fine grid and sums
 * every sample whose support meets the block (the host lists them per block), so each grid cell
 * is written once.
 *
 * Defines: REAL_DOUBLE (1: double, 0: float), W (kernel width, cells), TILE.
 */
#if REAL_DOUBLE
#pragma OPENCL EXTENSION cl_khr_fp64 : enable
#endif
#include "real.h"

inline real phi(const real z, const real beta) {
    const real t = (real)2 * z / (real)W;
    const real arg = (real)1 - t * t;
    return arg > (real)0 ? exp(beta * (sqrt(arg) - (real)1)) : (real)0;
}

/* Type-1 spreading: grid (GR, GC) real2 row-major. Work-item = tile (tr, tc) of
 * (GR/TILE) x (GC/TILE); its samples are entry[start[t] .. start[t+1]). */
__kernel void polar_spread(const int GR, const int GC, const real beta, __global const int *start,
                           __global const int *entry, __global const int2 *base, __global const real2 *z0,
                           __global const real2 *strength, __global real2 *grid) {
    const int tiles_c = GC / TILE;
    const int t = get_global_id(0);
    if (t >= (GR / TILE) * tiles_c) return;
    /* tiles_c is a power of two (GC is): the column by a mask, not t % tiles_c, whose pairing with
     * t / tiles_c the compiler may rewrite with a `freeze` instruction some simulators lack */
    const int r0 = (t / tiles_c) * TILE, c0 = (t & (tiles_c - 1)) * TILE;
    real2 acc[TILE * TILE];
    for (int i = 0; i < TILE * TILE; ++i) acc[i] = (real2)(0, 0);
    for (int e = start[t]; e < start[t + 1]; ++e) {
        const int k = entry[e];
        const int2 b = base[k];
        const real2 z = z0[k];
        const real2 c = strength[k];
        real wr[W], wc[W];
        for (int j = 0; j < W; ++j) {
            wr[j] = phi(z.x + (real)j, beta);
            wc[j] = phi(z.y + (real)j, beta);
        }
        for (int j = 0; j < W; ++j) {
            const int lr = ((b.x + j) & (GR - 1)) - r0;
            if (lr < 0 || lr >= TILE) continue;
            const real2 cr = c * wr[j];
            for (int l = 0; l < W; ++l) {
                const int lc = ((b.y + l) & (GC - 1)) - c0;
                if (lc < 0 || lc >= TILE) continue;
                acc[lr * TILE + lc] += cr * wc[l];
            }
        }
    }
    for (int i = 0; i < TILE; ++i)
        for (int j = 0; j < TILE; ++j) grid[(r0 + i) * GC + c0 + j] = acc[i * TILE + j];
}

/* Type-2 interpolation: out[k] = sum of the grid over sample k's support, weighted. */
__kernel void polar_interp(const int GR, const int GC, const int K, const real beta, __global const int2 *base,
                           __global const real2 *z0, __global const real2 *grid, __global real2 *out) {
    const int k = get_global_id(0);
    if (k >= K) return;
    const int2 b = base[k];
    const real2 z = z0[k];
    real wc[W];
    for (int l = 0; l < W; ++l) wc[l] = phi(z.y + (real)l, beta);
    real2 acc = (real2)(0, 0);
    for (int j = 0; j < W; ++j) {
        const int row = ((b.x + j) & (GR - 1)) * GC;
        real2 racc = (real2)(0, 0);
        for (int l = 0; l < W; ++l) racc += grid[row + ((b.y + l) & (GC - 1))] * wc[l];
        acc += racc * phi(z.x + (real)j, beta);
    }
    out[k] = acc;
}

/* Type 1, after the inverse FFT: image (R, C) from the fine grid, mode i' = i - R/2 at grid row
 * i' mod GR, scaled by dr[i] dc[j] (1/phi_hat per axis and the FFT's normalisation). */
__kernel void polar_crop(const int GR, const int GC, const int R, const int C, __global const real2 *grid,
                         __global const real *dr, __global const real *dc, __global real2 *image) {
    const int i = get_global_id(0), j = get_global_id(1);
    if (i >= R || j >= C) return;
    const int gr = (i - R / 2) & (GR - 1), gc = (j - C / 2) & (GC - 1);
    image[i * C + j] = grid[gr * GC + gc] * (dr[i] * dc[j]);
}

/* Type 2, before the forward FFT: the fine grid from the image (the transpose of polar_crop),
 * zero on cells that hold no mode. */
__kernel void polar_pad(const int GR, const int GC, const int R, const int C, __global const real2 *image,
                        __global const real *dr, __global const real *dc, __global real2 *grid) {
    const int gr = get_global_id(0), gc = get_global_id(1);
    if (gr >= GR || gc >= GC) return;
    const int mr = gr < GR / 2 ? gr : gr - GR, mc = gc < GC / 2 ? gc : gc - GC;
    const int i = mr + R / 2, j = mc + C / 2;
    real2 v = (real2)(0, 0);
    if (i >= 0 && i < R && j >= 0 && j < C) v = image[i * C + j] * (dr[i] * dc[j]);
    grid[gr * GC + gc] = v;
}

/* Toeplitz normal operator: the image (R, C) into the top-left corner of a zeroed (2R, 2C)
 * grid, the product with the circulant's eigenvalues (real), and the crop back. */
__kernel void toeplitz_pad(const int R, const int C, __global const real2 *image, __global real2 *grid) {
    const int i = get_global_id(0), j = get_global_id(1);
    if (i >= 2 * R || j >= 2 * C) return;
    grid[i * 2 * C + j] = (i < R && j < C) ? image[i * C + j] : (real2)(0, 0);
}

__kernel void toeplitz_scale(const int N, __global const real *eig, __global real2 *grid) {
    const int i = get_global_id(0);
    if (i < N) grid[i] *= eig[i];
}

__kernel void toeplitz_crop(const int R, const int C, __global const real2 *grid, __global real2 *image) {
    const int i = get_global_id(0), j = get_global_id(1);
    if (i >= R || j >= C) return;
    image[i * C + j] = grid[i * 2 * C + j];
}
